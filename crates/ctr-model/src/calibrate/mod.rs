//! Model calibration: fit tube parameters (and optionally the pose of the robot in the
//! measurement frame) to measured tip positions and backbone points.
//!
//! ## The problem
//! The data ([`CalibrationData`]) are configurations `q_j`, each optionally with a tip force
//! `f_j` (N, robot frame, at the tip of tube 1), with a measured tip position and/or a set of
//! unordered measured backbone points, all in the measurement (tracker) frame. A model point `p`
//! (robot frame) is seen at `R_b p + t_b`: `t_b` is the robot's entry point and `R_b` the
//! orientation of the robot frame in the measurement frame
//! ([`BaseFrameConfig`]; `R_b = R_0 R_x(a) R_y(b) R_z(c)` with the nominal `R_0` and three small
//! angles that can be fitted).
//!
//! Weighted residuals, stacked over the configurations in order:
//! - tip: `(t_meas - (R_b p_tip + t_b)) / tip_sigma_m` (3 per measured tip);
//! - backbone point `b`: `(b - (R_b c(s*) + t_b)) / backbone_sigma_m` (3 per point), where `c`
//!   is the model backbone (a cubic Hermite interpolation of samples at most `backbone_step_m`
//!   apart, with their exact tangents) and `s*` its point nearest to `b`. Its length is the
//!   point-to-curve distance; away from the curve's ends it is normal to the curve.
//!
//! ## The fit
//! Bounded Levenberg-Marquardt ([`CalibrationSettings`]): projected steps on the box of the
//! bounds, Marquardt's diagonal scaling and Nielsen's damping update. Each residual needs the
//! equilibrium `psi*(p)` of its configuration (warm-started from the previous iterate). The
//! Jacobian is exact: one forward-mode pass of dual numbers through the integrator in the
//! directions `[psi (or psi and the entry moment when loaded), model parameters]` gives
//! `dX/dp|psi` and `dX/dpsi` for every output `X` (tip, backbone samples); the implicit
//! function theorem on the boundary conditions `e = 0` gives
//! `dX/dp = dX/dp|psi - dX/dpsi (de/dpsi)^-1 de/dp`. The base-frame columns are analytic.
//!
//! ## Equilibrium branches
//! Several stable equilibria exist in parts of the workspace of a robot like Table I's, and
//! which one the robot was on depends on the path it came by. Each configuration starts on the
//! cold solution; configurations that fit far worse than the rest (RMS weighted residual over
//! 5 times the median, and over 5) are put on the stable equilibrium that fits their
//! measurement best ([`crate::equilibria`] from 24 starts). Those that still fit far worse are
//! left out of the fit, reported in [`ConfigurationResidual::used`] and the warnings. After a
//! fit, the same again at the fitted parameters (at most twice).
//!
//! ## Statistics
//! Over the parameters that do not end at a bound: covariance `s^2 (J^T J)^+` with the residual
//! variance `s^2 = |r|^2 / dof` (so the sigmas set only the relative weights), standard errors
//! and Student-t confidence intervals. Identifiability: the singular values of the Jacobian with
//! normalised columns; those below `rank_tolerance` times the largest span directions of
//! parameter changes that leave the fit unchanged. The parameters in them are reported as not
//! identifiable (no standard error) with the direction, and [`Calibration::warnings`] says so.
//! Without tip loads, for example, scaling every E and G by one factor changes no shape.
//!
//! The result ([`Calibration`]) carries the fitted values, standard errors, intervals,
//! per-configuration residuals before and after, and the calibrated robot description
//! ([`Calibration::robot_toml`]).

mod data;
mod fit;
mod lm;
mod model;
mod report;
mod settings;
mod simulate;
mod stats;

pub use data::{CalibrationData, MAX_COORDINATE_M, MAX_FORCE_N, Measurement, RejectedRow};
pub use fit::{Linearization, calibrate, linearize};
pub use report::{
    Calibration, CalibrationStatus, ConfigurationResidual, FittedParameter, Identifiability,
    NullDirection,
};
pub use settings::{BaseFrameConfig, CalibrationSettings, FreeParameter, ParameterKind};
pub use simulate::{SimulationOptions, equilibrium_backbone, simulate};
pub use stats::student_t_quantile;
