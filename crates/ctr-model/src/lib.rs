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
//! - Tip frame `R` (columns: material x, y and tangent of tube 1 at its tip). Tip twists and
//!   wrenches are `[linear (3), angular (3)]`: [`Frame::Spatial`] is the hybrid convention
//!   (velocity of the tip point and angular velocity, world coordinates; world [`Wrench`]),
//!   [`Frame::Body`] the same in tip coordinates.
//!
//! ## Layout
//! A [`Robot`] is validated once and immutable. The algorithms are free functions over
//! `(&Robot, &ModelSettings, inputs)` that keep their scratch data on the stack (fixed-size
//! arrays sized for 6 tubes): [`ivp()`], [`ivp_derivatives`], [`solve`], [`follow`],
//! [`equilibria`], [`tip_jacobian`], [`compliance`], [`pose_jacobian`], [`pose_compliance`].
//! Nothing in them allocates except [`backbone`] (into a caller's `Vec`) and [`equilibria`]
//! (its result list).
//!
//! On x86-64 the integrator runs with AVX2 where the CPU has it, with the same bits as the
//! baseline code. The `portable` feature keeps to the baseline code: for profilers that cannot
//! decode AVX2 (valgrind 3.19's callgrind, whose instruction counts are the one timing figure
//! that does not move with the load of a shared machine).
//!
//! [`calibrate()`] (module [`calibrate`](mod@calibrate)) fits tube parameters to measured tips and backbone
//! points, with exact Jacobians, standard errors and an identifiability check.
//!
//! ## Example: the paper's robot under a tip force
//! ```
//! use ctr_model::{
//!     Frame, ModelSettings, Robot, Wrench, compliance, follow, pose_compliance, pose_jacobian,
//!     solve, tip_jacobian,
//! };
//! use nalgebra::Vector3;
//!
//! let robot = Robot::khadem2020(); // Table I of Khadem et al. (2020)
//! let settings = ModelSettings::default();
//! let q = [-0.25, -0.2, -0.1, 0.3, -0.5, 1.0]; // beta (m), theta (rad)
//! let free = solve(&robot, &settings, &q, None)?; // cold BVP solve
//! assert_eq!(free.status, ctr_model::SolveStatus::Converged);
//!
//! // 0.1 N along x at the tip: the tip moves with the force
//! let load = Wrench::force(Vector3::new(0.1, 0.0, 0.0));
//! let loaded = solve(&robot, &settings, &q, Some(&load))?;
//! assert!(loaded.tip.position.x > free.tip.position.x);
//!
//! // exact derivatives at the loaded equilibrium: d tip / d q (3 x 2N used) and d tip / d force
//! let j = tip_jacobian(&robot, &settings, &loaded)?;
//! let c = compliance(&robot, &settings, &loaded)?;
//! assert!(j.column(0).norm() > 0.0 && c[(0, 0)] > 0.0);
//!
//! // and of the whole tip pose: 6 x 2N (velocity of the tip point, then angular velocity) and
//! // 6 x 6 (displacement and rotation per force and moment), world or tip coordinates
//! let jp = pose_jacobian(&robot, &settings, &loaded, Frame::Spatial)?;
//! let cp = pose_compliance(&robot, &settings, &loaded, Frame::Body)?;
//! assert_eq!(jp.fixed_rows::<3>(0), j);
//! assert!(cp[(3, 3)] > 0.0 && cp[(5, 5)] > 0.0); // bending and torsion about the tip axes
//!
//! // a small joint step, warm-started from the last equilibrium (the control loop's call)
//! let mut q2 = q;
//! q2[3] += 0.01;
//! let next = follow(&robot, &settings, &loaded, &q2, Some(&load))?;
//! assert!((next.tip.position - loaded.tip.position).norm() < 1e-3);
//! # Ok::<(), ctr_model::ModelError>(())
//! ```
#![warn(missing_docs)]

pub mod bvp;
pub mod calibrate;
pub mod config;
mod dual;
pub mod error;
mod integrator;
pub mod ivp;
pub mod robot;
pub mod sample;
pub mod settings;

pub use bvp::{
    ColdStart, Equilibrium, FollowCache, Frame, PATH_STEP, PathStep, SolveStatus, Stability,
    compliance, equilibria, follow, follow_cached, follow_or_solve, follow_without_snap,
    pose_compliance, pose_jacobian, solve, solve_from, tip_jacobian,
};
pub use calibrate::{Calibration, CalibrationData, CalibrationSettings, calibrate};
pub use config::{LimitsConfig, RobotConfig, TubeConfig};
pub use error::{ModelError, Result, SourceLocation};
pub use ivp::{
    BackbonePoint, IvpDerivatives, IvpSolution, MAX_BACKBONE_POINTS, MAX_IVP_INPUTS, MAX_JOINTS,
    Wrench, backbone, backbone_step_limit, ivp, ivp_derivatives, residual, residual_jacobian,
    residual_psi_jacobian,
};
pub use robot::{JointLimits, Limit, LimitViolation, MAX_TUBES, Robot, Tube};
pub use settings::ModelSettings;
