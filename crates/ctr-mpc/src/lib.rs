//! `ctr-mpc`: steering a concentric tube robot's tip along a trajectory.
//!
//! - [`Mpc`]: the nonlinear MPC of Khadem et al. (T-RO 2020) by sequential quadratic
//!   programming with Clarabel (shooting: base torsions as decision variables, distal boundary
//!   conditions as equality constraints, joint and rate limits as linear inequalities),
//!   in real-time-iteration or converged mode, with an optional stability-margin constraint.
//! - [`JacobianController`]: the paper's resolved-rate baselines (pseudo-inverse, eq. 19, and
//!   damped least squares).
//! - [`Estimator`]: the tip-state estimator every controller gets its tip from (a Kalman filter
//!   of the model-to-plant disturbance with delay compensation and innovation gating).
//! - [`simulate`]: the closed-loop simulator on a plant as a lab has it ([`Plant`]: parameter
//!   errors, drive lag, backlash, twist deadband; [`Tracker`]: frame rate, latency, noise,
//!   dropouts, registration error) that follows its equilibrium branch (and snaps when it
//!   ends), with the paper's metrics and joint chatter.
//! - [`ReachEnv`]: goal-conditioned reaching on that plant, the core of the Python Gymnasium
//!   environments (`ctr.envs`).
//!
//! Conventions (those of `ctr-model`): SI units; joints `q = [beta_1..beta_N, theta_1..theta_N]`
//! (m, rad), tube 1 innermost; base torsions `psi` (1/m); tip positions in the world frame
//! (entry point at the origin, z along the insertion axis). Every controller's command is
//! checked against every joint and rate limit right before it is returned; a step that cannot
//! produce a safe command returns a hold ([`StepStatus::Hold`]) with its reason.
//!
//! ## Example: one NMPC step toward a tip 1 mm away
//! ```
//! use ctr_model::{ModelSettings, Robot, solve};
//! use ctr_mpc::{Controller, Mpc, MpcSettings};
//! use nalgebra::Vector3;
//!
//! let robot = Robot::khadem2020();
//! let model = ModelSettings::default();
//! let q = [-0.33, -0.25, -0.12, 0.3, -0.2, 0.1];
//! let tip = solve(&robot, &model, &q, None)?.tip.position;
//! let mut mpc = Mpc::new(robot, model, MpcSettings::default())?;
//! // the desired tip at t0, t0 + Ts, ..., t0 + K Ts
//! let goal = tip + Vector3::new(1e-3, 0.0, 0.0);
//! let reference = vec![goal; mpc.horizon() + 1];
//! let step = mpc.step(&q, &tip, &reference)?;
//! assert!(!step.status.is_hold(), "{}", step.status);
//! let command = step.command(); // 2N joints within every joint and rate limit
//! assert_eq!(command.len(), 6);
//! mpc.prepare()?; // after the command is out: the next step's preparation
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```
#![warn(missing_docs)]

mod active_set;
pub mod baseline;
pub mod closed_loop;
pub mod constraints;
pub mod controller;
pub mod error;
pub mod estimator;
pub mod mpc;
pub mod plant;
mod qp;
pub mod reach;
pub mod scenario;
pub mod settings;
pub mod trajectory;

pub use baseline::JacobianController;
pub use closed_loop::{
    ControllerKind, ControllerName, DEFAULT_STABILITY_MARGIN, Sample, SimResult, StepMetrics,
    Summary, UnknownController, percentile, simulate, simulate_observed,
};
pub use constraints::{JointConstraints, RowKind, Violation};
pub use controller::{ControlStep, Controller, HoldReason, StepStatus};
pub use error::{MpcError, Result};
pub use estimator::{Estimator, EstimatorSettings, EstimatorStats, Update};
pub use mpc::{Mpc, stability_measure, stability_measure_psi};
pub use plant::{Measurement, Perturbation, Plant, PlantConfig, Tracker, TrackerConfig};
pub use reach::{ReachConfig, ReachEnv, ReachObservation, RewardKind, StepOutcome};
pub use scenario::{Origin, RandomSteps, Scenario, ScenarioConfig, ScenarioParts};
pub use settings::{JacobianLaw, JacobianSettings, MpcSettings, SolveMode};
pub use trajectory::Trajectory;
