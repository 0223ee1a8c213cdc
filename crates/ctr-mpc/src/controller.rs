//! What every controller (NMPC and baselines) takes and returns.

use ctr_model::MAX_JOINTS;
use nalgebra::Vector3;

use serde::{Deserialize, Serialize};

use crate::constraints::Violation;
use crate::error::Result;

/// Why a step returned a safe hold (the command is the measured joint state).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum HoldReason {
    /// The QP solver did not return a usable solution.
    QpFailed(#[serde(with = "solver_status")] clarabel::solver::SolverStatus),
    /// The model could not be evaluated at the plan (invalid joints, non-finite values).
    ModelFailed,
    /// The nominal model found no equilibrium at the measured joints.
    NoEquilibrium,
    /// The tip Jacobian is singular or not finite (baselines).
    SingularJacobian,
    /// The command broke a limit when checked right before it left (never expected; the
    /// optimiser's output is checked independently).
    LimitCheck(Violation),
    /// The measured joints break a position limit by more than one sample's rate can undo, so
    /// no plan inside the limits starts from them (the NMPC's QP is infeasible): the limit and
    /// by how much.
    StartOutsideLimits(Violation),
    /// A loop around the controller held: the tip measurement was stale (no step was taken).
    MeasurementStale,
    /// A loop around the controller held: the step returned an error.
    StepError,
    /// A loop around the controller held: its safety layer refused the command.
    Refused,
}

impl std::fmt::Display for HoldReason {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            HoldReason::QpFailed(s) => write!(f, "QP failed ({s:?})"),
            HoldReason::ModelFailed => write!(f, "model evaluation failed at the plan"),
            HoldReason::NoEquilibrium => write!(f, "no equilibrium at the measured joints"),
            HoldReason::SingularJacobian => write!(f, "tip Jacobian singular or not finite"),
            HoldReason::LimitCheck(v) => write!(f, "limit check: {v}"),
            HoldReason::StartOutsideLimits(v) => {
                write!(f, "the measured joints are outside a limit: {v}")
            }
            HoldReason::MeasurementStale => write!(f, "stale tip measurement"),
            HoldReason::StepError => write!(f, "the controller step failed"),
            HoldReason::Refused => write!(f, "command refused by the safety layer"),
        }
    }
}

/// Serde of Clarabel's solver status (which has none) by its variant name.
mod solver_status {
    use clarabel::solver::SolverStatus;
    use serde::{Deserialize, Deserializer, Serializer};

    const ALL: [SolverStatus; 12] = [
        SolverStatus::Unsolved,
        SolverStatus::Solved,
        SolverStatus::PrimalInfeasible,
        SolverStatus::DualInfeasible,
        SolverStatus::AlmostSolved,
        SolverStatus::AlmostPrimalInfeasible,
        SolverStatus::AlmostDualInfeasible,
        SolverStatus::MaxIterations,
        SolverStatus::MaxTime,
        SolverStatus::NumericalError,
        SolverStatus::InsufficientProgress,
        SolverStatus::CallbackTerminated,
    ];

    pub fn serialize<S: Serializer>(v: &SolverStatus, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(&format!("{v:?}"))
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<SolverStatus, D::Error> {
        let name = String::deserialize(d)?;
        ALL.into_iter()
            .find(|v| format!("{v:?}") == name)
            .ok_or_else(|| {
                let names: Vec<String> = ALL.iter().map(|v| format!("{v:?}")).collect();
                serde::de::Error::custom(format!(
                    "unknown QP solver status {name:?}; one of {}",
                    names.join(", ")
                ))
            })
    }
}

/// Outcome of one control step. Serde writes a unit variant as its short name
/// ([`StepStatus::as_str`]) and a hold as `{"hold": reason}`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StepStatus {
    /// Converged mode: the SQP met its tolerances.
    Converged,
    /// Real-time iteration: one SQP iteration, as designed.
    Iterated,
    /// Converged mode: the iteration limit was reached first.
    MaxIterations,
    /// Converged mode: the deadline was reached first.
    Deadline,
    /// No usable SQP step (the line search found no decrease, or the QP's solution lies outside
    /// a limit by more than round-off): the previous plan's step was kept (within limits).
    NoProgress,
    /// Baselines: the raw command broke a limit and was clipped (counted as a violation).
    Clipped,
    /// Baselines: the command was inside every limit.
    Ok,
    /// No usable step: the command holds the measured joints.
    Hold(HoldReason),
}

impl StepStatus {
    /// A short lower-case name (CSV logs).
    pub fn as_str(&self) -> &'static str {
        match self {
            StepStatus::Converged => "converged",
            StepStatus::Iterated => "iterated",
            StepStatus::MaxIterations => "max_iterations",
            StepStatus::Deadline => "deadline",
            StepStatus::NoProgress => "no_progress",
            StepStatus::Clipped => "clipped",
            StepStatus::Ok => "ok",
            StepStatus::Hold(_) => "hold",
        }
    }

    /// True for a safe hold.
    pub fn is_hold(&self) -> bool {
        matches!(self, StepStatus::Hold(_))
    }

    /// Why the step held, for a safe hold.
    pub fn hold_reason(&self) -> Option<HoldReason> {
        match self {
            StepStatus::Hold(r) => Some(*r),
            _ => None,
        }
    }
}

impl std::fmt::Display for StepStatus {
    /// The short name ([`StepStatus::as_str`]); a hold adds its reason after a colon.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            StepStatus::Hold(r) => write!(f, "hold: {r}"),
            s => f.write_str(s.as_str()),
        }
    }
}

/// One step's result: the joint command for the next sample and how it was found.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ControlStep {
    /// Joints (2N used).
    pub n_joints: usize,
    /// The joint target for the next sample, inside every limit.
    pub command: [f64; MAX_JOINTS],
    /// Outcome.
    pub status: StepStatus,
    /// SQP iterations (0 for the baselines).
    pub iterations: usize,
    /// Interior-point iterations of all QPs of the step (a first QP solved from the
    /// preparation's predicted active set counts 0: see [`crate::MpcSettings::predicted_feedback`]).
    pub qp_iterations: u32,
    /// KKT residual of the last SQP iterate: max of the stationarity and the boundary-condition
    /// residuals (0 for the baselines).
    pub kkt_residual: f64,
    /// Max-norm of the distal boundary conditions at the commanded step of the plan (1/m); for
    /// the baselines, of the model's equilibrium at the measured joints.
    pub bc_residual: f64,
    /// Wall time of the step, including its preparation (s).
    pub compute_time_s: f64,
}

impl ControlStep {
    /// The command (length 2N).
    pub fn command(&self) -> &[f64] {
        &self.command[..self.n_joints]
    }
}

/// A tip-position controller.
pub trait Controller {
    /// A short name for tables (`mpc-k5`, `jacobian`, `dls`).
    fn name(&self) -> String;
    /// Sample period (s).
    fn sample_time(&self) -> f64;
    /// How many future reference samples the step reads (the horizon; 1 for the baselines).
    fn horizon(&self) -> usize;
    /// One control step: `q_meas` the measured joints (2N), `x_meas` the measured tip (m),
    /// `reference` the desired tip at `t_0, t_0 + Ts, ..., t_0 + H Ts` (H + 1 entries,
    /// H = [`Controller::horizon`]).
    ///
    /// # Errors
    /// Wrong lengths or non-finite inputs. Solver trouble is not an error: it is a
    /// [`StepStatus::Hold`].
    fn step(
        &mut self,
        q_meas: &[f64],
        x_meas: &Vector3<f64>,
        reference: &[Vector3<f64>],
    ) -> Result<ControlStep>;
    /// Work that may run after the command is out and before the next measurement (the NMPC's
    /// preparation step). Default: nothing.
    ///
    /// # Errors
    /// None by default.
    fn prepare(&mut self) -> Result<()> {
        Ok(())
    }
    /// Forgets the plan and the followed branch (e.g. after the robot was moved by hand).
    fn reset(&mut self);
    /// An equilibrium of the nominal model at the joints that the next [`Controller::step`]
    /// will get (the estimator's, followed along the same measured joints), so that the step
    /// does not solve it again. It is used only when its joints equal the step's `q_meas`
    /// exactly; otherwise the step solves its own. Default: ignored.
    fn offer_equilibrium(&mut self, eq: &ctr_model::Equilibrium) {
        let _ = eq;
    }
    /// The tips the controller predicts over its horizon as of its last step or preparation
    /// (m, base frame; the NMPC's plan: model tips plus the disturbance estimate), written into
    /// `out` from the first step on; returns how many were written (at most `out.len()`; 0 for
    /// controllers without a prediction, the default). Never allocates.
    fn predicted_tips(&self, out: &mut [[f64; 3]]) -> usize {
        let _ = out;
        0
    }

    /// Interior-point QP solves since the controller was made, in its steps and preparations
    /// (the NMPC's [`crate::Mpc::qp_solves`]; 0 for controllers without a QP, the default).
    fn qp_solves(&self) -> u64 {
        0
    }
}

pub(crate) fn check_inputs(
    n_joints: usize,
    q_meas: &[f64],
    x_meas: &Vector3<f64>,
    reference: &[Vector3<f64>],
    horizon: usize,
) -> Result<()> {
    use crate::error::MpcError;
    if q_meas.len() != n_joints {
        return Err(MpcError::Dimension {
            argument: "q_meas",
            expected: n_joints,
            actual: q_meas.len(),
        });
    }
    if reference.len() != horizon + 1 {
        return Err(MpcError::Dimension {
            argument: "reference",
            expected: horizon + 1,
            actual: reference.len(),
        });
    }
    if let Some(j) = q_meas.iter().position(|v| !v.is_finite()) {
        return Err(MpcError::NotFinite {
            argument: format!("q_meas[{j}]"),
            value: q_meas[j],
        });
    }
    if let Some(j) = x_meas.iter().position(|v| !v.is_finite()) {
        return Err(MpcError::NotFinite {
            argument: format!("x_meas[{j}]"),
            value: x_meas[j],
        });
    }
    for (k, r) in reference.iter().enumerate() {
        if let Some(j) = r.iter().position(|v| !v.is_finite()) {
            return Err(MpcError::NotFinite {
                argument: format!("reference[{k}][{j}]"),
                value: r[j],
            });
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::constraints::RowKind;
    use clarabel::solver::SolverStatus;

    #[test]
    fn statuses_serialise_by_their_log_names_and_holds_keep_their_reason() {
        let units = [
            StepStatus::Converged,
            StepStatus::Iterated,
            StepStatus::MaxIterations,
            StepStatus::Deadline,
            StepStatus::NoProgress,
            StepStatus::Clipped,
            StepStatus::Ok,
        ];
        for s in units {
            let text = serde_json::to_string(&s).unwrap();
            assert_eq!(text, format!("\"{}\"", s.as_str()));
            assert_eq!(s.to_string(), s.as_str());
            assert_eq!(serde_json::from_str::<StepStatus>(&text).unwrap(), s);
            assert!(!s.is_hold() && s.hold_reason().is_none());
        }
        let holds = [
            HoldReason::QpFailed(SolverStatus::PrimalInfeasible),
            HoldReason::QpFailed(SolverStatus::CallbackTerminated),
            HoldReason::ModelFailed,
            HoldReason::NoEquilibrium,
            HoldReason::SingularJacobian,
            HoldReason::LimitCheck(Violation::Position {
                kind: RowKind::Collar(1),
                amount: 1e-3,
            }),
            HoldReason::LimitCheck(Violation::Rate {
                joint: 4,
                amount: 0.5,
            }),
            HoldReason::LimitCheck(Violation::NotFinite { joint: 2 }),
            HoldReason::StartOutsideLimits(Violation::Position {
                kind: RowKind::Stroke(2),
                amount: 0.02,
            }),
            HoldReason::MeasurementStale,
            HoldReason::StepError,
            HoldReason::Refused,
        ];
        for r in holds {
            let s = StepStatus::Hold(r);
            let text = serde_json::to_string(&s).unwrap();
            assert!(text.starts_with("{\"hold\":"), "{text}");
            assert_eq!(serde_json::from_str::<StepStatus>(&text).unwrap(), s);
            assert!(s.is_hold());
            assert_eq!(s.hold_reason(), Some(r));
            assert_eq!(s.as_str(), "hold");
            assert_eq!(s.to_string(), format!("hold: {r}"));
        }
        let e = serde_json::from_str::<StepStatus>(r#"{"hold":{"qp_failed":"Bogus"}}"#)
            .unwrap_err()
            .to_string();
        assert!(e.contains("Bogus") && e.contains("PrimalInfeasible"), "{e}");
    }
}
