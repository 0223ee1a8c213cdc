//! The tip-state estimator shared by every controller (the NMPC and the baselines get the same
//! estimate, so their comparison stays fair) and by the robot PC's loop.
//!
//! The controllers' model is not the robot: the difference between the measured tip and the
//! model's tip at the measured joints, the output disturbance `d`, is what feedback corrects.
//! Taking `d` raw from each measurement (a dead-beat correction) feeds the tracker's noise
//! straight into the commands, and pairing a tip captured 30-300 ms ago with the joints of now
//! takes the robot's own motion over that age for model error, so a delayed loop rings.
//!
//! [`Estimator`] keeps
//! - the joints measured at every sample and the nominal model's tip there (one warm
//!   equilibrium per sample), so a measurement is compared with the model's tip at its own
//!   capture time (delay compensation: linear interpolation between the two samples around
//!   the capture);
//! - a Kalman filter of `d` per axis that also learns how the model's error changes as the
//!   robot moves: the state of axis `i` is `[d_i, m_i1, m_i2, m_i3]`, with
//!   `d_i <- d_i + m_i . dx_model` over each sample (the row `m_i` of the tip Jacobian's
//!   mismatch `M`, `J_plant ~ (I + M) J_model`, as a random walk along the path), plus a
//!   random walk of `d` whose intensity grows with the motion,
//!   `Q_d = walk^2 dt + (motion_fraction |dx_model|)^2` (what `M` does not explain). Without
//!   `M` a filter that smooths the tracker's noise lags every smooth motion by the model's error
//!   over its time constant; with it, the disturbance follows the motion and the filter can
//!   average the noise over many samples. A delayed measurement sees `d` of its capture time,
//!   `d_c = d - M (x_model - x_model(t_c))`: the measurement row carries the motion since;
//!   the measurement noise is the measurement's own standard deviation (a CTRP datagram's
//!   covariance, the simulated tracker's) or the configured one;
//! - an innovation gate on the normalised innovation squared (3 degrees of freedom):
//!   a measurement beyond `gate_sigma` is rejected and counted, and after `max_rejections`
//!   rejections in a row the filter starts again from the measurement (the robot really moved:
//!   a snap, a push).
//!
//! The estimate handed to a controller is the model's tip at the current joints plus `d`, the
//! tip of now. Nothing allocates after [`Estimator::new`].

use ctr_model::{Equilibrium, ModelSettings, Robot, follow, solve};
use nalgebra::{Matrix4, RowVector4, Vector3, Vector4};
use serde::{Deserialize, Serialize};

use crate::error::{MpcError, Result, check_range, invalid};
use crate::plant::Measurement;

/// Samples of joint history kept (9.6 s at the paper's 0.15 s, 0.64 s at 10 ms); older
/// measurements are refused as out of history.
pub const HISTORY: usize = 64;

/// Smallest measurement standard deviation the filter uses (m): a tracker that reports 0.
pub const MIN_MEASUREMENT_STD_M: f64 = 1e-6;

/// Settings of the estimator (`[estimator]` of a scenario or a run configuration).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EstimatorSettings {
    /// Filter the disturbance (true) or take it raw from each measurement, as the paper does
    /// (false; the delay compensation still applies). Default true.
    pub filter: bool,
    /// Standard deviation of the tip measurement per axis (m), in [1e-6, 0.01]. Default: the
    /// measurement's own (a CTRP datagram's covariance, the simulated tracker's), or 0.1 mm
    /// (the project's stereo tracker) when it has none.
    pub measurement_std_m: Option<f64>,
    /// Random-walk intensity of the disturbance while the robot stands (m/sqrt(s)), in
    /// [0, 0.01]. Default 2e-5: temperature and creep move a nitinol robot's tip by tens of
    /// micrometres over seconds.
    pub walk_m_per_sqrt_s: f64,
    /// How much of the model tip's motion in a sample the disturbance may change by beyond
    /// what the learned Jacobian mismatch explains (one standard deviation), in [0, 1].
    /// Default 0.02.
    pub motion_fraction: f64,
    /// Prior standard deviation of each entry of the Jacobian mismatch `M`, in [0, 1]; 0 turns
    /// the mismatch states off (a random walk of `d` alone). Default 0.2: the moduli and
    /// precurvature errors of a lab robot (10-20%) change the tip's motion by about that
    /// fraction.
    pub jacobian_error: f64,
    /// Random walk of each entry of `M` along the model tip's path (1/sqrt(m)), in [0, 100].
    /// Default 1: the mismatch changes by about 0.1 over 10 mm of path.
    pub jacobian_walk_1_sqrt_m: f64,
    /// Innovation gate on the normalised innovation (standard deviations, 3 degrees of
    /// freedom), 0 (off) or in [3, 100]. Default 6: a Gaussian measurement is rejected about
    /// once in 10^7.
    pub gate_sigma: f64,
    /// Rejections in a row after which the filter starts again from the measurement, 1..=100.
    /// Default 2 (a snap is believed after the third sample).
    pub max_rejections: usize,
    /// Compare each measurement with the model's tip at its capture time (true) or at the
    /// latest joints (false, the paper's pairing). Default true.
    pub delay_compensation: bool,
}

impl Default for EstimatorSettings {
    fn default() -> Self {
        EstimatorSettings {
            filter: true,
            measurement_std_m: None,
            walk_m_per_sqrt_s: 2e-5,
            motion_fraction: 0.02,
            jacobian_error: 0.2,
            jacobian_walk_1_sqrt_m: 1.0,
            gate_sigma: 6.0,
            max_rejections: 2,
            delay_compensation: true,
        }
    }
}

impl EstimatorSettings {
    /// The paper's correction: the raw disturbance of each measurement, paired with the latest
    /// joints, no gate.
    pub fn raw() -> Self {
        EstimatorSettings {
            filter: false,
            gate_sigma: 0.0,
            delay_compensation: false,
            ..EstimatorSettings::default()
        }
    }

    /// Checks every field against its range.
    ///
    /// # Errors
    /// [`MpcError::InvalidSetting`] naming the field (`estimator`, `<field>`).
    pub fn validate(&self) -> Result<()> {
        if let Some(s) = self.measurement_std_m
            && !(s.is_finite() && (MIN_MEASUREMENT_STD_M..=0.01).contains(&s))
        {
            return Err(invalid(
                "estimator",
                "measurement_std_m",
                s,
                "must be in [1e-6, 0.01] m (leave it out to use the measurements' own)",
            ));
        }
        let e = "estimator";
        check_range(
            e,
            "walk_m_per_sqrt_s",
            self.walk_m_per_sqrt_s,
            0.0,
            0.01,
            " m/sqrt(s)",
        )?;
        check_range(e, "motion_fraction", self.motion_fraction, 0.0, 1.0, "")?;
        check_range(
            e,
            "jacobian_error",
            self.jacobian_error,
            0.0,
            1.0,
            " (0: no mismatch states)",
        )?;
        check_range(
            e,
            "jacobian_walk_1_sqrt_m",
            self.jacobian_walk_1_sqrt_m,
            0.0,
            100.0,
            " 1/sqrt(m)",
        )?;
        if !(self.gate_sigma == 0.0 || (3.0..=100.0).contains(&self.gate_sigma)) {
            return Err(invalid(
                "estimator",
                "gate_sigma",
                self.gate_sigma,
                "must be 0 (no gate) or in [3, 100]",
            ));
        }
        if !(1..=100).contains(&self.max_rejections) {
            return Err(invalid(
                "estimator",
                "max_rejections",
                self.max_rejections,
                "must be in 1..=100",
            ));
        }
        Ok(())
    }
}

/// What became of one measurement.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Update {
    /// Used by the filter.
    Accepted,
    /// The first measurement, or one after too many rejections: the filter starts from it.
    Initialised,
    /// Beyond the innovation gate: not used.
    Rejected,
    /// Captured before the oldest joints kept, or with no joints recorded: not used.
    OutOfHistory,
}

/// Counters of the estimator since it was made or reset.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct EstimatorStats {
    /// Measurements used.
    pub accepted: usize,
    /// Measurements beyond the gate.
    pub rejected: usize,
    /// Starts from a measurement (the first, and after rejections in a row).
    pub initialised: usize,
    /// Measurements older than the joint history.
    pub out_of_history: usize,
    /// Samples at which the nominal model found no equilibrium at the joints.
    pub model_failures: usize,
}

#[derive(Debug, Clone, Copy)]
struct Entry {
    t: f64,
    tip: Vector3<f64>,
}

/// The estimator. See the module documentation.
#[derive(Debug, Clone)]
pub struct Estimator {
    robot: Robot,
    model: ModelSettings,
    settings: EstimatorSettings,
    n: usize,
    /// Ring of the last samples' times and model tips; `head` is the oldest.
    hist: [Entry; HISTORY],
    head: usize,
    len: usize,
    eq: Option<Equilibrium>,
    /// Per axis i: `[d_i, m_i1, m_i2, m_i3]` and its covariance (the same for every axis but
    /// for the measurement noise, kept per axis for clarity).
    x: [Vector4<f64>; 3],
    p: [Matrix4<f64>; 3],
    has_d: bool,
    in_row: usize,
    last_raw: Option<Vector3<f64>>,
    stats: EstimatorStats,
}

impl Estimator {
    /// An estimator on the nominal `robot` with validated settings.
    ///
    /// # Errors
    /// Invalid settings.
    pub fn new(robot: Robot, model: ModelSettings, settings: EstimatorSettings) -> Result<Self> {
        settings.validate()?;
        model.validate()?;
        let n = robot.n_joints();
        Ok(Estimator {
            robot,
            model,
            settings,
            n,
            hist: [Entry {
                t: 0.0,
                tip: Vector3::zeros(),
            }; HISTORY],
            head: 0,
            len: 0,
            eq: None,
            x: [Vector4::zeros(); 3],
            p: [Matrix4::zeros(); 3],
            has_d: false,
            in_row: 0,
            last_raw: None,
            stats: EstimatorStats::default(),
        })
    }

    /// The settings.
    pub fn settings(&self) -> &EstimatorSettings {
        &self.settings
    }

    /// The nominal model's equilibrium at the last sample's joints (`None` where it failed):
    /// offer it to the controller ([`crate::Controller::offer_equilibrium`]) so that the step
    /// does not solve it again.
    pub fn equilibrium(&self) -> Option<&Equilibrium> {
        self.eq.as_ref()
    }

    /// Counters.
    pub fn stats(&self) -> EstimatorStats {
        self.stats
    }

    /// The disturbance estimate `d` (m; zero before the first measurement).
    pub fn disturbance(&self) -> Vector3<f64> {
        Vector3::new(self.x[0][0], self.x[1][0], self.x[2][0])
    }

    /// The learned Jacobian mismatch `M` (row i: how the disturbance of axis i changes per
    /// metre of model tip motion along each axis).
    pub fn jacobian_mismatch(&self) -> nalgebra::Matrix3<f64> {
        nalgebra::Matrix3::from_fn(|i, j| self.x[i][1 + j])
    }

    /// Standard deviation of the disturbance estimate per axis (m; NaN before the first
    /// measurement).
    pub fn disturbance_std(&self) -> [f64; 3] {
        if self.has_d {
            [0, 1, 2].map(|i| self.p[i][(0, 0)].max(0.0).sqrt())
        } else {
            [f64::NAN; 3]
        }
    }

    /// Forgets everything (history, filter, counters).
    pub fn reset(&mut self) {
        self.head = 0;
        self.len = 0;
        self.eq = None;
        self.has_d = false;
        self.x = [Vector4::zeros(); 3];
        self.in_row = 0;
        self.last_raw = None;
        self.stats = EstimatorStats::default();
    }

    fn entry(&self, i: usize) -> &Entry {
        &self.hist[(self.head + i) % HISTORY]
    }

    /// A sample: the joints `q` measured at time `t` (s, increasing). Follows the nominal
    /// model's equilibrium to them, records its tip and lets the disturbance's uncertainty
    /// grow. Call once per sample, before the measurements that arrived by then.
    ///
    /// # Errors
    /// Wrong length or non-finite joints (named). A model that finds no equilibrium is not an
    /// error: it is counted, and the estimate falls back to the latest raw measurement.
    pub fn predict(&mut self, t: f64, q: &[f64]) -> Result<()> {
        if q.len() != self.n {
            return Err(MpcError::Dimension {
                argument: "q",
                expected: self.n,
                actual: q.len(),
            });
        }
        if let Some(j) = q.iter().position(|v| !v.is_finite()) {
            return Err(MpcError::NotFinite {
                argument: format!("q[{j}]"),
                value: q[j],
            });
        }
        if !t.is_finite() {
            return Err(MpcError::NotFinite {
                argument: "t".into(),
                value: t,
            });
        }
        let solved = match &self.eq {
            Some(prev) => follow(&self.robot, &self.model, prev, q, None),
            None => solve(&self.robot, &self.model, q, None),
        };
        let Some(eq) = solved.ok().filter(|e| e.status.is_solution()) else {
            self.stats.model_failures += 1;
            self.eq = None;
            return Ok(());
        };
        let tip = eq.tip.position;
        self.eq = Some(eq);
        // the disturbance over the sample: d <- d + M dx, and the random walks
        if self.len > 0 && self.has_d {
            let last = *self.entry(self.len - 1);
            let dt = (t - last.t).max(0.0);
            let dx = tip - last.tip;
            let s = dx.norm();
            let mut f = Matrix4::identity();
            if self.settings.jacobian_error > 0.0 {
                for j in 0..3 {
                    f[(0, 1 + j)] = dx[j];
                }
            }
            let w = self.settings.walk_m_per_sqrt_s;
            let moved = s * self.settings.motion_fraction;
            let mut q = Matrix4::zeros();
            q[(0, 0)] = w * w * dt + moved * moved;
            if self.settings.jacobian_error > 0.0 {
                let rho = self.settings.jacobian_walk_1_sqrt_m;
                for j in 1..4 {
                    q[(j, j)] = rho * rho * s;
                }
            }
            for i in 0..3 {
                self.x[i] = f * self.x[i];
                self.p[i] = f * self.p[i] * f.transpose() + q;
            }
        }
        let e = Entry { t, tip };
        if self.len == HISTORY {
            self.hist[self.head] = e;
            self.head = (self.head + 1) % HISTORY;
        } else {
            let i = (self.head + self.len) % HISTORY;
            self.hist[i] = e;
            self.len += 1;
        }
        Ok(())
    }

    /// The model's tip at time `t`, interpolated between the samples around it; the newest
    /// for a time after it (or without delay compensation); `None` before the oldest.
    fn model_tip_at(&self, t: f64) -> Option<Vector3<f64>> {
        if self.len == 0 {
            return None;
        }
        let newest = self.entry(self.len - 1);
        if !self.settings.delay_compensation || t >= newest.t {
            return Some(newest.tip);
        }
        if t < self.entry(0).t - 1e-12 {
            return None;
        }
        let i = (0..self.len - 1)
            .rev()
            .find(|&i| self.entry(i).t <= t)
            .unwrap_or(0);
        let (a, b) = (self.entry(i), self.entry(i + 1));
        let span = b.t - a.t;
        let w = if span > 0.0 {
            ((t - a.t) / span).clamp(0.0, 1.0)
        } else {
            1.0
        };
        Some(a.tip + (b.tip - a.tip) * w)
    }

    /// A measurement (in the robot's frame, with its capture time on the samples' clock).
    /// Returns what became of it.
    ///
    /// # Errors
    /// A non-finite position or capture time (named).
    pub fn update(&mut self, m: &Measurement) -> Result<Update> {
        if let Some(j) = m.position.iter().position(|v| !v.is_finite()) {
            return Err(MpcError::NotFinite {
                argument: format!("measurement.position[{j}]"),
                value: m.position[j],
            });
        }
        if !m.captured_s.is_finite() {
            return Err(MpcError::NotFinite {
                argument: "measurement.captured_s".into(),
                value: m.captured_s,
            });
        }
        self.last_raw = Some(m.position);
        let Some(model_tip) = self.model_tip_at(m.captured_s) else {
            self.stats.out_of_history += 1;
            return Ok(Update::OutOfHistory);
        };
        let newest = self.entry(self.len - 1).tip;
        // the motion since the capture: d_c = d - M (x_now - x_c)
        let since = newest - model_tip;
        let y = m.position - model_tip;
        let mut r = [0.0; 3];
        for (k, rk) in r.iter_mut().enumerate() {
            let s = self
                .settings
                .measurement_std_m
                .or(m.std_m.map(|s| s[k]).filter(|s| s.is_finite()))
                .unwrap_or(1e-4)
                .max(MIN_MEASUREMENT_STD_M);
            *rk = s * s;
        }
        if !self.has_d {
            return Ok(self.start(y, r));
        }
        if !self.settings.filter {
            for k in 0..3 {
                self.x[k] = Vector4::new(y[k], 0.0, 0.0, 0.0);
                self.p[k] = Matrix4::from_diagonal(&Vector4::new(r[k], 0.0, 0.0, 0.0));
            }
            self.stats.accepted += 1;
            return Ok(Update::Accepted);
        }
        let mut h = RowVector4::new(1.0, 0.0, 0.0, 0.0);
        if self.settings.jacobian_error > 0.0 {
            for j in 0..3 {
                h[1 + j] = -since[j];
            }
        }
        let mut nis = 0.0;
        let mut innov = [0.0; 3];
        let mut var = [0.0; 3];
        for k in 0..3 {
            innov[k] = y[k] - (h * self.x[k])[0];
            var[k] = (h * self.p[k] * h.transpose())[0] + r[k];
            nis += innov[k] * innov[k] / var[k];
        }
        let g = self.settings.gate_sigma;
        if g > 0.0 && nis > g * g {
            if self.in_row >= self.settings.max_rejections {
                return Ok(self.start(y, r));
            }
            self.stats.rejected += 1;
            self.in_row += 1;
            return Ok(Update::Rejected);
        }
        for k in 0..3 {
            let gain: Vector4<f64> = self.p[k] * h.transpose() / var[k];
            self.x[k] += gain * innov[k];
            // Joseph form: stays symmetric and positive semi-definite
            let a = Matrix4::identity() - gain * h;
            self.p[k] = a * self.p[k] * a.transpose() + gain * gain.transpose() * r[k];
        }
        self.in_row = 0;
        self.stats.accepted += 1;
        Ok(Update::Accepted)
    }

    /// The filter starts from the disturbance `y` (of now: the history is too short to say
    /// better) with the measurement's variance `r` and the mismatch's prior.
    fn start(&mut self, y: Vector3<f64>, r: [f64; 3]) -> Update {
        let m0 = self.settings.jacobian_error * self.settings.jacobian_error;
        for k in 0..3 {
            self.x[k] = Vector4::new(y[k], 0.0, 0.0, 0.0);
            self.p[k] = Matrix4::from_diagonal(&Vector4::new(r[k], m0, m0, m0));
        }
        self.has_d = true;
        self.in_row = 0;
        self.stats.initialised += 1;
        Update::Initialised
    }

    /// The estimated tip of now: the model's tip at the last sample's joints plus the
    /// disturbance. Before any measurement, the model's tip; where the model failed at the
    /// joints, the latest raw measurement; `None` when there is neither.
    pub fn estimate(&self) -> Option<Vector3<f64>> {
        match &self.eq {
            Some(eq) => Some(eq.tip.position + self.disturbance()),
            None => self.last_raw,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;
    use rand_distr::{Distribution, Normal};

    fn meas(t: f64, p: Vector3<f64>, s: f64) -> Measurement {
        Measurement {
            captured_s: t,
            position: p,
            std_m: Some([s; 3]),
        }
    }

    /// Standing still with a constant model error under 0.1 mm of noise: the estimate's error
    /// falls to a fraction of the noise and the filter's own standard deviation says so.
    #[test]
    fn a_constant_disturbance_under_noise_is_estimated_well_below_the_noise() {
        let robot = Robot::khadem2020();
        let model = ModelSettings::default();
        let q = [-0.33, -0.25, -0.12, 0.3, -0.2, 0.1];
        let tip = solve(&robot, &model, &q, None).unwrap().tip.position;
        let bias = Vector3::new(1e-3, -2e-3, 0.5e-3);
        let mut e = Estimator::new(robot, model, EstimatorSettings::default()).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let nd = Normal::new(0.0, 1e-4).unwrap();
        let mut sq = 0.0;
        let mut count = 0;
        for k in 0..400 {
            let t = k as f64 * 0.15;
            e.predict(t, &q).unwrap();
            let noise = Vector3::new(
                nd.sample(&mut rng),
                nd.sample(&mut rng),
                nd.sample(&mut rng),
            );
            let u = e.update(&meas(t, tip + bias + noise, 1e-4)).unwrap();
            assert_ne!(u, Update::Rejected, "sample {k}");
            if k >= 200 {
                sq += (e.estimate().unwrap() - tip - bias).norm_squared();
                count += 1;
            }
        }
        let rms = (sq / count as f64).sqrt();
        // raw: sqrt(3) x 0.1 mm = 0.17 mm
        assert!(rms < 0.03e-3, "{rms}");
        assert!(e.disturbance_std()[0] < 0.03e-3);
        assert_eq!(e.stats().initialised, 1);
    }

    /// A tip captured three samples ago is compared with the model's tip of three samples ago:
    /// on the nominal model as the plant the disturbance stays zero while the robot moves, where
    /// the raw pairing sees the motion as error.
    #[test]
    fn a_delayed_measurement_is_compared_with_the_model_at_its_capture_time() {
        let robot = Robot::khadem2020();
        let model = ModelSettings::default();
        let q_at = |k: usize| {
            let s = k as f64 * 0.01;
            [-0.33 + 0.1 * s, -0.25, -0.12, 0.3 + s, -0.2 - s, 0.1]
        };
        let tip_at = |k: usize| solve(&robot, &model, &q_at(k), None).unwrap().tip.position;
        let mut comp = Estimator::new(robot.clone(), model, EstimatorSettings::default()).unwrap();
        let mut raw = Estimator::new(robot.clone(), model, EstimatorSettings::raw()).unwrap();
        let (mut worst, mut worst_raw) = (0.0f64, 0.0f64);
        for k in 0..30 {
            let t = k as f64 * 0.01;
            for e in [&mut comp, &mut raw] {
                e.predict(t, &q_at(k)).unwrap();
                if k >= 3 {
                    e.update(&meas(t - 0.03, tip_at(k - 3), 0.0)).unwrap();
                }
            }
            if k >= 3 {
                worst = worst.max((comp.estimate().unwrap() - tip_at(k)).norm());
                worst_raw = worst_raw.max((raw.estimate().unwrap() - tip_at(k)).norm());
            }
        }
        assert!(worst_raw > 1e-4, "the robot did not move ({worst_raw})");
        assert!(worst < 1e-8, "{worst}");
        // a capture older than the history is refused and counted
        assert_eq!(
            comp.update(&meas(-10.0, tip_at(0), 0.0)).unwrap(),
            Update::OutOfHistory
        );
        assert_eq!(comp.stats().out_of_history, 1);
    }

    /// An outlier is rejected and counted; a jump that persists is believed after
    /// `max_rejections` rejections in a row.
    #[test]
    fn outliers_are_gated_and_a_persistent_jump_restarts_the_filter() {
        let robot = Robot::khadem2020();
        let model = ModelSettings::default();
        let q = [-0.33, -0.25, -0.12, 0.3, -0.2, 0.1];
        let tip = solve(&robot, &model, &q, None).unwrap().tip.position;
        let mut e = Estimator::new(robot, model, EstimatorSettings::default()).unwrap();
        let mut t = 0.0;
        let mut step = |e: &mut Estimator, p: Vector3<f64>| {
            t += 0.15;
            e.predict(t, &q).unwrap();
            e.update(&meas(t, p, 1e-4)).unwrap()
        };
        for _ in 0..20 {
            step(&mut e, tip);
        }
        let far = tip + Vector3::new(5e-3, 0.0, 0.0);
        assert_eq!(step(&mut e, far), Update::Rejected);
        assert!((e.estimate().unwrap() - tip).norm() < 1e-5);
        assert_eq!(step(&mut e, tip), Update::Accepted);
        assert_eq!(step(&mut e, far), Update::Rejected);
        assert_eq!(step(&mut e, far), Update::Rejected);
        assert_eq!(step(&mut e, far), Update::Initialised);
        assert!((e.estimate().unwrap() - far).norm() < 1e-9);
        let s = e.stats();
        assert_eq!((s.rejected, s.initialised), (3, 2));
        assert_eq!(s.accepted, 20);
        // bad input is an error naming the argument, and changes nothing
        let before = e.estimate();
        let bad = meas(t, Vector3::new(f64::NAN, 0.0, 0.0), 1e-4);
        let msg = e.update(&bad).unwrap_err().to_string();
        assert!(msg.contains("measurement.position[0]"), "{msg}");
        assert_eq!(e.estimate(), before);
    }

    #[test]
    fn settings_out_of_range_are_refused_naming_the_field() {
        let e = EstimatorSettings {
            gate_sigma: 1.0,
            ..EstimatorSettings::default()
        }
        .validate()
        .unwrap_err()
        .to_string();
        assert!(e.contains("gate_sigma"), "{e}");
        let e = EstimatorSettings {
            measurement_std_m: Some(0.0),
            ..EstimatorSettings::default()
        }
        .validate()
        .unwrap_err()
        .to_string();
        assert!(e.contains("measurement_std_m"), "{e}");
    }
}
