//! Tip-measurement delay compensation. The tracker's tip sample is older than the joints the
//! drives report at the sample's SYNC: the camera's frame interval (33 ms at 30 Hz), its
//! processing latency and the wait for the next sample. Paired with the current joints, the
//! controller's output-disturbance estimate `d = x_meas - tip(q_meas)` then takes the robot's
//! own motion over that age for model error and feeds it back: at a 10 ms sample that is several
//! samples of motion, and the loop rings.
//!
//! [`TipDelay`] keeps the joints of the last samples, finds the joints at the tip's capture time
//! and moves the measured tip along by the nominal model's motion since then:
//! `x = x_meas + tip(q_meas) - tip(q(t_capture))`. The disturbance estimate becomes
//! `x_meas - tip(q(t_capture))`: measurement and model at the same instant.

use std::time::Instant;

use ctr_model::{Equilibrium, MAX_JOINTS, ModelSettings, Robot, follow, solve};
use nalgebra::Vector3;

/// Samples of joint history kept (320 ms at 10 ms; older tips are stale anyway).
const HISTORY: usize = 32;

/// The compensator: joint history and the two equilibria it follows. Does not allocate after
/// [`TipDelay::new`].
pub struct TipDelay {
    robot: Robot,
    model: ModelSettings,
    n: usize,
    /// Oldest first.
    hist: [(Instant, [f64; MAX_JOINTS]); HISTORY],
    len: usize,
    now: Option<Equilibrium>,
    then: Option<Equilibrium>,
}

impl TipDelay {
    /// A compensator for the nominal `robot` with `n` joints.
    pub fn new(robot: Robot, model: ModelSettings, n: usize, origin: Instant) -> TipDelay {
        TipDelay {
            robot,
            model,
            n,
            hist: [(origin, [0.0; MAX_JOINTS]); HISTORY],
            len: 0,
            now: None,
            then: None,
        }
    }

    /// Records the joints measured at `at` (call once per sample, in time order).
    pub fn record(&mut self, at: Instant, q: &[f64]) {
        if self.len == HISTORY {
            self.hist.copy_within(1.., 0);
            self.len -= 1;
        }
        let mut e = [0.0; MAX_JOINTS];
        e[..self.n].copy_from_slice(&q[..self.n]);
        self.hist[self.len] = (at, e);
        self.len += 1;
    }

    /// The joints at `t`, linearly interpolated between the recorded samples; `false` (and
    /// `out` untouched) when `t` is older than the history or nothing is recorded.
    pub fn joints_at(&self, t: Instant, out: &mut [f64]) -> bool {
        if self.len == 0 || t < self.hist[0].0 {
            return false;
        }
        let n = self.n;
        let (t_new, q_new) = &self.hist[self.len - 1];
        if t >= *t_new {
            out[..n].copy_from_slice(&q_new[..n]);
            return true;
        }
        // the last sample at or before t, and the one after it
        let i = (0..self.len - 1)
            .rev()
            .find(|&i| self.hist[i].0 <= t)
            .unwrap_or(0);
        let ((t0, q0), (t1, q1)) = (&self.hist[i], &self.hist[i + 1]);
        let span = (*t1 - *t0).as_secs_f64();
        let a = if span > 0.0 {
            ((t - *t0).as_secs_f64() / span).clamp(0.0, 1.0)
        } else {
            1.0
        };
        for j in 0..n {
            out[j] = q0[j] + a * (q1[j] - q0[j]);
        }
        true
    }

    /// The tip `x_meas` captured at `captured` moved to the joints `q_meas` of now. Returns
    /// `x_meas` unchanged when the capture time is outside the history or the model finds no
    /// equilibrium (then the next call starts cold).
    pub fn compensate(
        &mut self,
        x_meas: Vector3<f64>,
        captured: Instant,
        q_meas: &[f64],
    ) -> Vector3<f64> {
        let mut q_then = [0.0; MAX_JOINTS];
        if !self.joints_at(captured, &mut q_then) {
            return x_meas;
        }
        let n = self.n;
        let solution =
            |r: ctr_model::Result<Equilibrium>| r.ok().filter(|e| e.status.is_solution());
        let now = solution(match &self.now {
            Some(e) => follow(&self.robot, &self.model, e, &q_meas[..n], None),
            None => solve(&self.robot, &self.model, &q_meas[..n], None),
        });
        let Some(now) = now else {
            self.reset();
            return x_meas;
        };
        let from = self.then.as_ref().unwrap_or(&now);
        let Some(then) = solution(follow(&self.robot, &self.model, from, &q_then[..n], None))
        else {
            self.reset();
            return x_meas;
        };
        self.now = Some(now);
        self.then = Some(then);
        x_meas + (now.tip.position - then.tip.position)
    }

    /// Forgets the equilibria (the next call starts with a cold solve).
    pub fn reset(&mut self) {
        self.now = None;
        self.then = None;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    #[test]
    fn joints_are_interpolated_between_samples_and_old_times_are_refused() {
        let t0 = Instant::now();
        let mut d = TipDelay::new(Robot::khadem2020(), ModelSettings::default(), 6, t0);
        let mut out = [9.0; 6];
        assert!(!d.joints_at(t0, &mut out));
        for k in 0..40u32 {
            let q = [f64::from(k); 6];
            d.record(t0 + Duration::from_millis(10 * u64::from(k)), &q);
        }
        // only the last 32 samples are kept: 70 ms is gone, 75 ms too, 80 ms is the oldest
        assert!(!d.joints_at(t0 + Duration::from_millis(75), &mut out));
        assert_eq!(out, [9.0; 6]);
        assert!(d.joints_at(t0 + Duration::from_millis(80), &mut out));
        assert_eq!(out, [8.0; 6]);
        assert!(d.joints_at(t0 + Duration::from_micros(123_500), &mut out));
        assert!((out[0] - 12.35).abs() < 1e-12, "{out:?}");
        assert!(d.joints_at(t0 + Duration::from_secs(5), &mut out));
        assert_eq!(out, [39.0; 6]);
    }

    /// A tip measured at the joints of 30 ms ago comes out as the model's tip at the joints of
    /// now (the nominal model as the plant: exact up to the BVP tolerance).
    #[test]
    fn a_delayed_tip_is_moved_to_the_current_joints() {
        let robot = Robot::khadem2020();
        let model = ModelSettings::default();
        let t0 = Instant::now();
        let mut d = TipDelay::new(robot.clone(), model, 6, t0);
        let q_at = |k: u32| {
            let s = f64::from(k) * 0.01;
            [-0.33 + 0.1 * s, -0.25, -0.12, 0.3 + s, -0.2 - s, 0.1]
        };
        let mut worst = 0.0f64;
        let mut moved = 0.0f64;
        for k in 0..30u32 {
            let at = t0 + Duration::from_millis(10 * u64::from(k));
            d.record(at, &q_at(k));
            if k < 3 {
                continue;
            }
            let then = solve(&robot, &model, &q_at(k - 3), None)
                .unwrap()
                .tip
                .position;
            let now = solve(&robot, &model, &q_at(k), None).unwrap().tip.position;
            let x = d.compensate(then, at - Duration::from_millis(30), &q_at(k));
            worst = worst.max((x - now).norm());
            moved = moved.max((then - now).norm());
        }
        assert!(moved > 1e-4, "the robot did not move ({moved})");
        assert!(worst < 1e-8, "{worst}");
    }
}
