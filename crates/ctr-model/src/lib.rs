//! # ctr-model: kinematics of concentric tube robots
//!
//! The quasi-static Cosserat-rod model of concentric tube robots (Dupont et al. 2010,
//! Rucker et al. 2010) as used by Khadem et al. (T-RO 2020), for N = 1..=6 tubes.
//!
//! ## Conventions
//! - Tube 1 is the innermost. SI units everywhere (m, rad, N, Pa).
//! - Joints `q = [beta_1..beta_N, theta_1..theta_N]`: `beta_i <= 0` is the arc-length position
//!   of tube i's base relative to the entry point s = 0; `theta_i` the rotation applied at the
//!   base. Valid: `beta_1 <= .. <= beta_N <= 0`, `beta_1 + L_1 >= .. >= beta_N + L_N > 0`.
//! - World frame: origin at the entry point, z along the insertion axis;
//!   `R(0) = R_z(theta_1(0))` with `theta_i(0) = theta_i - beta_i psi_i` (straight transmission).
//! - Unknowns of the BVP: base torsions `psi_i = u_iz(0)` (1/m). Distal residuals
//!   `e_i = u_iz(beta_i + L_i)`.
//!
//! ## Layout
//! A [`Robot`] is validated once and immutable. The algorithms are free functions over
//! `(&Robot, &ModelSettings, inputs)` that keep their scratch data on the stack (fixed-size
//! arrays sized for 6 tubes): [`ivp()`], [`ivp_derivatives`], [`solve`], [`follow`],
//! [`equilibria`], [`tip_jacobian`], [`compliance`]. Nothing in them allocates except
//! [`backbone`] (into a caller's `Vec`) and [`equilibria`] (its result list).
//!
//! [`calibrate()`] (module [`calibrate`](mod@calibrate)) fits tube parameters to measured tips and backbone
//! points, with exact Jacobians, standard errors and an identifiability check.
#![warn(missing_docs)]

pub mod bvp;
pub mod calibrate;
pub mod config;
mod dual;
pub mod error;
pub mod ivp;
mod integrator;
pub mod robot;
pub mod sample;
pub mod settings;

pub use bvp::{
    ColdStart, Equilibrium, PATH_STEP, PathStep, SolveStatus, Stability, compliance, equilibria,
    follow, follow_or_solve, solve, solve_from, tip_jacobian,
};
pub use calibrate::{Calibration, CalibrationData, CalibrationSettings, calibrate};
pub use config::{LimitsConfig, RobotConfig, TubeConfig};
pub use error::{ModelError, Result, SourceLocation};
pub use ivp::{
    BackbonePoint, IvpDerivatives, IvpSolution, MAX_BACKBONE_POINTS, MAX_IVP_INPUTS, MAX_JOINTS,
    Wrench, backbone, backbone_step_limit, ivp, ivp_derivatives, residual,
};
pub use robot::{JointLimits, Limit, LimitViolation, MAX_TUBES, Robot, Tube};
pub use settings::ModelSettings;
