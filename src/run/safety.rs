//! The safety layer, independent of the optimiser: every joint target is checked against the
//! robot's joint limits, its rate limits (from the measured joints, over one sample) and the
//! axes' travel right before it goes to the drives. A refused command is never clipped: the
//! sample holds the measured joints instead and the refusal is counted and logged.

use ctr_mpc::{JointConstraints, Violation};

use super::config::JointMap;

/// Why a command was refused.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Refusal {
    /// A robot limit (position, rate, or a non-finite value).
    Robot(Violation),
    /// Outside the travel of the joint's axis.
    AxisTravel {
        /// Joint index.
        joint: usize,
        /// The refused joint value.
        value: f64,
    },
}

impl std::fmt::Display for Refusal {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Refusal::Robot(v) => write!(f, "{v}"),
            Refusal::AxisTravel { joint, value } => {
                write!(f, "joint {} = {value} outside its axis travel", joint + 1)
            }
        }
    }
}

/// The pre-send check.
#[derive(Debug, Clone)]
pub struct Safety {
    limits: JointConstraints,
    travel: [(f64, f64); ctr_model::MAX_JOINTS],
    ts: f64,
    tol: f64,
    n: usize,
}

impl Safety {
    /// A check for `robot`'s limits and the axis travel `travel` (joint units, per joint), with
    /// sample period `ts` and tolerance `tol`.
    pub fn new(robot: &ctr_model::Robot, travel: &[(f64, f64)], ts: f64, tol: f64) -> Safety {
        let mut t = [(f64::NEG_INFINITY, f64::INFINITY); ctr_model::MAX_JOINTS];
        t[..travel.len()].copy_from_slice(travel);
        Safety {
            limits: JointConstraints::new(robot),
            travel: t,
            ts,
            tol,
            n: travel.len(),
        }
    }

    /// The axis travel of every joint from the hardware axes and the joint map.
    pub fn travel(hw: &ctr_hw::HardwareConfig, map: &JointMap) -> Vec<(f64, f64)> {
        (0..map.n_joints)
            .map(|j| {
                let a = &hw.axes[map.axis[j]];
                let (p, q) = (
                    map.joint(j, a.position_min_m_or_rad),
                    map.joint(j, a.position_max_m_or_rad),
                );
                (p.min(q), p.max(q))
            })
            .collect()
    }

    /// Checks `cmd` against every limit, the rate limits measured from `q_meas`. Does not
    /// allocate.
    ///
    /// # Errors
    /// The first limit broken.
    pub fn check(&self, q_meas: &[f64], cmd: &[f64]) -> Result<(), Refusal> {
        if let Some(v) = self.limits.violation(q_meas, cmd, self.ts, self.tol) {
            return Err(Refusal::Robot(v));
        }
        for j in 0..self.n {
            let (lo, hi) = self.travel[j];
            if cmd[j] < lo - self.tol || cmd[j] > hi + self.tol {
                return Err(Refusal::AxisTravel {
                    joint: j,
                    value: cmd[j],
                });
            }
        }
        Ok(())
    }

    /// The first position limit `q` breaks (start-up check of the measured joints).
    pub fn check_position(&self, q: &[f64]) -> Option<String> {
        if let Some(v) = self.limits.position_violation(q, self.tol) {
            return Some(v.to_string());
        }
        (0..self.n).find_map(|j| {
            let (lo, hi) = self.travel[j];
            (q[j] < lo - self.tol || q[j] > hi + self.tol).then(|| {
                format!(
                    "joint {} = {} outside its axis travel [{lo}, {hi}]",
                    j + 1,
                    q[j]
                )
            })
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn refuses_rate_position_nan_and_travel() {
        let robot = ctr_model::Robot::khadem2020();
        let travel = vec![
            (-0.5, -0.025),
            (-0.4, -0.015),
            (-0.28, -0.005),
            (-3.0, 3.0),
            (-3.0, 3.0),
            (-3.0, 3.0),
        ];
        let s = Safety::new(&robot, &travel, 0.1, 1e-9);
        let q = [-0.23, -0.14, -0.02, 0.0, 0.0, 0.0];
        s.check(&q, &q).unwrap();
        let mut c = q;
        c[3] = 0.05; // 0.5 rad/s over 0.1 s: fine
        s.check(&q, &c).unwrap();
        c[3] = 0.2; // 2 rad/s: rate limit
        assert!(matches!(
            s.check(&q, &c),
            Err(Refusal::Robot(Violation::Rate { joint: 3, .. }))
        ));
        let mut c = q;
        c[0] = f64::NAN;
        assert!(matches!(
            s.check(&q, &c),
            Err(Refusal::Robot(Violation::NotFinite { .. }))
        ));
        let q2 = [-0.23, -0.14, -0.02, 2.95, 0.0, 0.0];
        let mut c = q2;
        c[3] = 3.01;
        assert!(matches!(
            s.check(&q2, &c),
            Err(Refusal::AxisTravel { joint: 3, .. })
        ));
        assert!(s.check_position(&q).is_none());
        assert!(
            s.check_position(&[-0.23, -0.14, 0.0, 0.0, 0.0, 0.0])
                .is_some()
        );
    }
}
