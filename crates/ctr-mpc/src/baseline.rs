//! The paper's baselines: resolved-rate control with the pseudo-inverse of the tip Jacobian
//! (eq. 19, `qdot = J^+ (xdot_d + Kp (x_d - x))`, Kp = 2 I) and damped least squares
//! (`J^+` replaced by `(J^T J + Lambda^2 I)^-1 J^T`, Lambda = 0.45), with the model's exact
//! tip Jacobian at the measured state, integrated over one sample and clipped to the limits.

use std::time::Instant;

use ctr_model::{Equilibrium, MAX_JOINTS, ModelSettings, Robot, follow, solve, tip_jacobian};
use nalgebra::{Matrix3, Vector3};

use crate::constraints::JointConstraints;
use crate::controller::{ControlStep, Controller, HoldReason, StepStatus, check_inputs};
use crate::error::Result;
use crate::settings::{JacobianLaw, JacobianSettings};

/// A resolved-rate tip controller (pseudo-inverse or damped least squares).
#[derive(Debug, Clone)]
pub struct JacobianController {
    robot: Robot,
    model: ModelSettings,
    settings: JacobianSettings,
    limits: JointConstraints,
    meas: Option<Equilibrium>,
    /// An equilibrium offered for the next step ([`Controller::offer_equilibrium`]).
    offered: Option<Equilibrium>,
}

impl JacobianController {
    /// A controller for the nominal `robot`.
    ///
    /// # Errors
    /// Invalid settings.
    pub fn new(robot: Robot, model: ModelSettings, settings: JacobianSettings) -> Result<Self> {
        settings.validate()?;
        model.validate()?;
        Ok(JacobianController {
            limits: JointConstraints::new(&robot),
            robot,
            model,
            settings,
            meas: None,
            offered: None,
        })
    }

    /// The settings.
    pub fn settings(&self) -> &JacobianSettings {
        &self.settings
    }

    fn hold(&self, q_meas: &[f64], reason: HoldReason, t0: Instant) -> ControlStep {
        let mut command = [0.0; MAX_JOINTS];
        command[..q_meas.len()].copy_from_slice(q_meas);
        ControlStep {
            n_joints: q_meas.len(),
            command,
            status: StepStatus::Hold(reason),
            iterations: 0,
            qp_iterations: 0,
            kkt_residual: 0.0,
            bc_residual: f64::NAN,
            compute_time_s: t0.elapsed().as_secs_f64(),
        }
    }
}

impl Controller for JacobianController {
    fn name(&self) -> String {
        match self.settings.law {
            JacobianLaw::PseudoInverse => "jacobian".into(),
            JacobianLaw::DampedLeastSquares => "dls".into(),
        }
    }

    fn sample_time(&self) -> f64 {
        self.settings.sample_time_s
    }

    fn horizon(&self) -> usize {
        1
    }

    fn step(
        &mut self,
        q_meas: &[f64],
        x_meas: &Vector3<f64>,
        reference: &[Vector3<f64>],
    ) -> Result<ControlStep> {
        let t0 = Instant::now();
        let nj = 2 * self.robot.n_tubes();
        check_inputs(nj, q_meas, x_meas, reference, 1)?;
        self.robot.check_joints(q_meas)?;
        let eq = match (self.offered.take(), &self.meas) {
            (Some(e), _) if e.q() == q_meas => e,
            (_, Some(prev)) => follow(&self.robot, &self.model, prev, q_meas, None)?,
            (_, None) => solve(&self.robot, &self.model, q_meas, None)?,
        };
        if !eq.status.is_solution() {
            self.meas = None;
            return Ok(self.hold(q_meas, HoldReason::NoEquilibrium, t0));
        }
        self.meas = Some(eq);
        let mut j = tip_jacobian(&self.robot, &self.model, &eq)?;
        let ts = self.settings.sample_time_s;
        // in the unit of length u of the settings: tip in u, translations in u, rotations in rad
        let u = self.settings.length_unit_m;
        let n = nj / 2;
        for r in 0..3 {
            for k in n..nj {
                j[(r, k)] /= u;
            }
        }
        let v = ((reference[1] - reference[0]) / ts
            + self.settings.gain_1_s * (reference[0] - x_meas))
            / u;
        // J J^T (+ Lambda^2 I), 3 x 3
        let mut jjt = Matrix3::zeros();
        for r in 0..3 {
            for c in 0..3 {
                for k in 0..nj {
                    jjt[(r, c)] += j[(r, k)] * j[(c, k)];
                }
            }
        }
        if self.settings.law == JacobianLaw::DampedLeastSquares {
            // (J^T J + L^2 I)^-1 J^T = J^T (J J^T + L^2 I)^-1
            let l2 = self.settings.damping * self.settings.damping;
            for r in 0..3 {
                jjt[(r, r)] += l2;
            }
        }
        let Some(y) = jjt.try_inverse().map(|inv| inv * v) else {
            return Ok(self.hold(q_meas, HoldReason::SingularJacobian, t0));
        };
        let mut command = [0.0; MAX_JOINTS];
        for k in 0..nj {
            let qdot = j[(0, k)] * y[0] + j[(1, k)] * y[1] + j[(2, k)] * y[2];
            let to_si = if k < n { u } else { 1.0 };
            command[k] = q_meas[k] + ts * qdot * to_si;
        }
        if command[..nj].iter().any(|v| !v.is_finite()) {
            return Ok(self.hold(q_meas, HoldReason::SingularJacobian, t0));
        }
        let clipped = self.limits.clip(q_meas, &mut command[..nj], ts);
        if let Some(v) = self.limits.violation(q_meas, &command[..nj], ts, 0.0) {
            return Ok(self.hold(q_meas, HoldReason::LimitCheck(v), t0));
        }
        Ok(ControlStep {
            n_joints: nj,
            command,
            status: if clipped {
                StepStatus::Clipped
            } else {
                StepStatus::Ok
            },
            iterations: 0,
            qp_iterations: 0,
            kkt_residual: 0.0,
            bc_residual: eq.residual_norm,
            compute_time_s: t0.elapsed().as_secs_f64(),
        })
    }

    fn reset(&mut self) {
        self.meas = None;
        self.offered = None;
    }

    fn offer_equilibrium(&mut self, eq: &Equilibrium) {
        self.offered = Some(*eq);
    }
}
