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
mod lm;
mod model;
mod stats;

use std::fmt::Write as _;

use nalgebra::{DMatrix, DVector, Matrix3, Rotation3, Vector3};
use serde::{Deserialize, Serialize};

use crate::config::{RobotConfig, describe_toml_error};
use crate::error::{ModelError, Result};
use crate::robot::{MAX_CURVATURE_1_M, MAX_TUBE_LENGTH_M, MODULUS_RANGE_PA, Robot};
use crate::settings::ModelSettings;

pub use data::{CalibrationData, MAX_COORDINATE_M, MAX_FORCE_N, Measurement, RejectedRow};
pub use stats::student_t_quantile;

/// A robot parameter that calibration can fit.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ParameterKind {
    /// Young's modulus of a tube (Pa).
    YoungsModulus,
    /// Shear modulus of a tube (Pa).
    ShearModulus,
    /// Precurvature of a tube (1/m): the length of `[curvature_x, curvature_y]`, along its
    /// direction in the description (x when the description has none).
    Curvature,
    /// Straight length of a tube (m): a length offset of the tube (its curved part is kept).
    StraightLength,
    /// x of the robot's entry point in the measurement frame (m).
    BasePositionX,
    /// y of the robot's entry point in the measurement frame (m).
    BasePositionY,
    /// z of the robot's entry point in the measurement frame (m).
    BasePositionZ,
    /// Rotation `a` of the robot frame about the nominal frame's x axis (rad).
    BaseRotationX,
    /// Rotation `b` about the nominal frame's y axis, after `a` (rad).
    BaseRotationY,
    /// Rotation `c` about the nominal frame's z axis, after `a` and `b` (rad).
    BaseRotationZ,
}

impl ParameterKind {
    /// True for the per-tube parameters (E, G, curvature, straight length).
    pub fn is_tube_parameter(self) -> bool {
        matches!(
            self,
            ParameterKind::YoungsModulus
                | ParameterKind::ShearModulus
                | ParameterKind::Curvature
                | ParameterKind::StraightLength
        )
    }

    /// The name used in settings files and reports (`youngs_modulus`, `base_rotation_x`, ...).
    pub fn as_str(self) -> &'static str {
        match self {
            ParameterKind::YoungsModulus => "youngs_modulus",
            ParameterKind::ShearModulus => "shear_modulus",
            ParameterKind::Curvature => "curvature",
            ParameterKind::StraightLength => "straight_length",
            ParameterKind::BasePositionX => "base_position_x",
            ParameterKind::BasePositionY => "base_position_y",
            ParameterKind::BasePositionZ => "base_position_z",
            ParameterKind::BaseRotationX => "base_rotation_x",
            ParameterKind::BaseRotationY => "base_rotation_y",
            ParameterKind::BaseRotationZ => "base_rotation_z",
        }
    }

    /// The SI unit of the parameter's values and bounds.
    pub fn unit(self) -> &'static str {
        match self {
            ParameterKind::YoungsModulus | ParameterKind::ShearModulus => "Pa",
            ParameterKind::Curvature => "1/m",
            ParameterKind::StraightLength
            | ParameterKind::BasePositionX
            | ParameterKind::BasePositionY
            | ParameterKind::BasePositionZ => "m",
            _ => "rad",
        }
    }

    /// Index 0..3 of a base-position or base-rotation parameter.
    fn axis(self) -> usize {
        match self {
            ParameterKind::BasePositionY | ParameterKind::BaseRotationY => 1,
            ParameterKind::BasePositionZ | ParameterKind::BaseRotationZ => 2,
            _ => 0,
        }
    }
}

/// One parameter to fit, with optional bounds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FreeParameter {
    /// Which parameter.
    pub parameter: ParameterKind,
    /// 1-based tube index (1 = innermost); required for tube parameters, absent for the base
    /// frame.
    #[serde(default)]
    pub tube: Option<usize>,
    /// Lower bound in the parameter's unit ([`ParameterKind::unit`]). Default: E and G a tenth
    /// of the nominal value, curvature 0, straight length nominal - 0.02 m (at least 0), base
    /// position nominal - 0.05 m, base rotation -0.5 rad.
    #[serde(default)]
    pub min: Option<f64>,
    /// Upper bound in the parameter's unit. Default: E and G ten times the nominal value,
    /// curvature three times the nominal (at least 3 1/m), straight length nominal + 0.02 m,
    /// base position nominal + 0.05 m, base rotation 0.5 rad.
    #[serde(default)]
    pub max: Option<f64>,
}

impl FreeParameter {
    /// A tube parameter (`tube` 1-based) with the default bounds.
    pub fn tube(parameter: ParameterKind, tube: usize) -> FreeParameter {
        FreeParameter {
            parameter,
            tube: Some(tube),
            min: None,
            max: None,
        }
    }

    /// A base-frame parameter with the default bounds.
    pub fn base(parameter: ParameterKind) -> FreeParameter {
        FreeParameter {
            parameter,
            tube: None,
            min: None,
            max: None,
        }
    }
}

/// The nominal pose of the robot frame in the measurement frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BaseFrameConfig {
    /// Position of the robot's entry point in the measurement frame (m). Default `[0, 0, 0]`.
    pub position_m: [f64; 3],
    /// Orientation of the robot frame in the measurement frame as a rotation vector (axis
    /// times angle, rad; `|.| < pi`). Default `[0, 0, 0]` (the frames are parallel).
    pub rotation_rad: [f64; 3],
}

impl Default for BaseFrameConfig {
    fn default() -> Self {
        BaseFrameConfig {
            position_m: [0.0; 3],
            rotation_rad: [0.0; 3],
        }
    }
}

/// What to fit and how.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CalibrationSettings {
    /// The parameters to fit. Default (`None`): Young's modulus of tubes 2..N and shear modulus
    /// and curvature of every tube, which tip positions without loads can identify (tube 1's E
    /// sets the scale: only ratios of the moduli change shapes without loads).
    pub free: Option<Vec<FreeParameter>>,
    /// The nominal pose of the robot in the measurement frame (fixed unless base parameters
    /// are free).
    pub base_frame: BaseFrameConfig,
    /// Standard deviation of a tip measurement per axis (m), > 0: the weight of tip
    /// residuals. Default 0.0005.
    pub tip_sigma_m: f64,
    /// Standard deviation of a backbone point measurement (m), > 0: the weight of
    /// point-to-curve residuals. Default 0.001.
    pub backbone_sigma_m: f64,
    /// Largest spacing of the model backbone samples for point-to-curve distances (m), in
    /// (0, 0.05]. Default 0.005 (the Hermite interpolation between samples is then within
    /// 0.1 um of the curve for the Table I robot).
    pub backbone_step_m: f64,
    /// Levenberg-Marquardt iterations, 1..=1000. Default 100.
    pub max_iterations: usize,
    /// Stop when an accepted step changes the cost (and its prediction) by less than this
    /// fraction, in (0, 0.1). Default 1e-10.
    pub cost_tolerance: f64,
    /// Stop when a step changes no scaled parameter by more than this (relative), in (0, 0.1).
    /// Default 1e-9.
    pub step_tolerance: f64,
    /// Stop when the cosine between the residual and every free Jacobian column is below
    /// this, in (0, 0.1). Default 1e-9.
    pub gradient_tolerance: f64,
    /// Singular values of the column-normalised Jacobian below this fraction of the largest
    /// mark parameters as not identifiable, in (0, 0.1). Default 1e-6.
    pub rank_tolerance: f64,
    /// Level of the confidence intervals, in (0, 1). Default 0.95.
    pub confidence_level: f64,
    /// Model settings of the BVP solves and integration. Default: the model defaults with a
    /// BVP tolerance of 1e-11 1/m (so that the cost is smooth to well below the noise).
    pub model: ModelSettings,
}

impl Default for CalibrationSettings {
    fn default() -> Self {
        CalibrationSettings {
            free: None,
            base_frame: BaseFrameConfig::default(),
            tip_sigma_m: 0.0005,
            backbone_sigma_m: 0.001,
            backbone_step_m: 0.005,
            max_iterations: 100,
            cost_tolerance: 1e-10,
            step_tolerance: 1e-9,
            gradient_tolerance: 1e-9,
            rank_tolerance: 1e-6,
            confidence_level: 0.95,
            model: ModelSettings {
                bvp_tolerance: 1e-11,
                ..ModelSettings::default()
            },
        }
    }
}

fn setting_err(field: impl Into<String>, value: impl ToString, c: impl Into<String>) -> ModelError {
    ModelError::InvalidCalibrationSetting {
        field: field.into(),
        value: value.to_string(),
        constraint: c.into(),
    }
}

impl CalibrationSettings {
    /// The default free parameters for a robot with `n_tubes` tubes: E of tubes 2..N, G and
    /// curvature of every tube.
    pub fn default_free(n_tubes: usize) -> Vec<FreeParameter> {
        let mut v = Vec::new();
        for t in 1..=n_tubes {
            if t > 1 {
                v.push(FreeParameter::tube(ParameterKind::YoungsModulus, t));
            }
            v.push(FreeParameter::tube(ParameterKind::ShearModulus, t));
            v.push(FreeParameter::tube(ParameterKind::Curvature, t));
        }
        v
    }

    /// Checks every field that can be checked without the robot (ranges, bounds in order,
    /// no parameter twice, tube index given exactly for tube parameters); [`calibrate`] also
    /// checks tube indices and bounds against the robot.
    ///
    /// # Errors
    /// [`ModelError::InvalidCalibrationSetting`] naming the field and the allowed range.
    pub fn validate(&self) -> Result<()> {
        let range = |field: &str, v: f64, lo: f64, hi: f64, c: &str| -> Result<()> {
            if v.is_finite() && v > lo && v < hi {
                Ok(())
            } else {
                Err(setting_err(field, v, c))
            }
        };
        range(
            "tip_sigma_m",
            self.tip_sigma_m,
            0.0,
            f64::INFINITY,
            "finite and > 0 m",
        )?;
        range(
            "backbone_sigma_m",
            self.backbone_sigma_m,
            0.0,
            f64::INFINITY,
            "finite and > 0 m",
        )?;
        if !(self.backbone_step_m > 0.0 && self.backbone_step_m <= 0.05) {
            return Err(setting_err(
                "backbone_step_m",
                self.backbone_step_m,
                "in (0, 0.05] m",
            ));
        }
        if !(1..=1000).contains(&self.max_iterations) {
            return Err(setting_err(
                "max_iterations",
                self.max_iterations,
                "in 1..=1000",
            ));
        }
        range(
            "cost_tolerance",
            self.cost_tolerance,
            0.0,
            0.1,
            "in (0, 0.1)",
        )?;
        range(
            "step_tolerance",
            self.step_tolerance,
            0.0,
            0.1,
            "in (0, 0.1)",
        )?;
        range(
            "gradient_tolerance",
            self.gradient_tolerance,
            0.0,
            0.1,
            "in (0, 0.1)",
        )?;
        range(
            "rank_tolerance",
            self.rank_tolerance,
            0.0,
            0.1,
            "in (0, 0.1)",
        )?;
        range(
            "confidence_level",
            self.confidence_level,
            0.0,
            1.0,
            "in (0, 1)",
        )?;
        for (k, v) in self.base_frame.position_m.iter().enumerate() {
            if !v.is_finite() {
                return Err(setting_err(
                    format!("base_frame.position_m[{k}]"),
                    v,
                    "must be finite",
                ));
            }
        }
        let rv = Vector3::from(self.base_frame.rotation_rad);
        if !(rv.iter().all(|v| v.is_finite()) && rv.norm() < std::f64::consts::PI) {
            return Err(setting_err(
                "base_frame.rotation_rad",
                format!("{:?}", self.base_frame.rotation_rad),
                "a finite rotation vector of length < pi rad",
            ));
        }
        self.model.validate()?;
        if let Some(free) = &self.free {
            for (k, f) in free.iter().enumerate() {
                let field = |s: &str| format!("free[{k}].{s}");
                match (f.parameter.is_tube_parameter(), f.tube) {
                    (true, None) => {
                        return Err(setting_err(
                            field("tube"),
                            "none",
                            format!("`{}` needs a 1-based tube index", f.parameter.as_str()),
                        ));
                    }
                    (false, Some(t)) => {
                        return Err(setting_err(
                            field("tube"),
                            t,
                            format!("`{}` is not a tube parameter", f.parameter.as_str()),
                        ));
                    }
                    (true, Some(0)) => {
                        return Err(setting_err(field("tube"), 0, "tubes are numbered from 1"));
                    }
                    _ => {}
                }
                for (name, v) in [("min", f.min), ("max", f.max)] {
                    if let Some(v) = v
                        && !v.is_finite()
                    {
                        return Err(setting_err(field(name), v, "must be finite"));
                    }
                }
                if let (Some(lo), Some(hi)) = (f.min, f.max)
                    && lo >= hi
                {
                    return Err(setting_err(
                        field("max"),
                        hi,
                        format!("must be > min = {lo}"),
                    ));
                }
                if matches!(
                    f.parameter,
                    ParameterKind::BaseRotationX
                        | ParameterKind::BaseRotationY
                        | ParameterKind::BaseRotationZ
                ) {
                    for (name, v) in [("min", f.min), ("max", f.max)] {
                        if let Some(v) = v
                            && v.abs() > 1.5
                        {
                            return Err(setting_err(
                                field(name),
                                v,
                                "base rotations are small corrections: |bound| <= 1.5 rad",
                            ));
                        }
                    }
                }
                if let Some(j) = free[..k]
                    .iter()
                    .position(|g| g.parameter == f.parameter && g.tube == f.tube)
                {
                    return Err(setting_err(
                        field("parameter"),
                        f.parameter.as_str(),
                        format!("is already free as free[{j}]"),
                    ));
                }
            }
            if free.is_empty() {
                return Err(setting_err("free", "[]", "needs at least one parameter"));
            }
        }
        Ok(())
    }

    /// Parses settings from TOML; errors name the line, column and field.
    ///
    /// # Errors
    /// [`ModelError::Parse`] (syntax, unknown field, wrong type); the values are not checked
    /// here (see [`CalibrationSettings::validate`]).
    pub fn from_toml_str(text: &str, source_name: &str) -> Result<Self> {
        toml::from_str(text).map_err(|e| ModelError::Parse {
            what: "calibration settings",
            source_name: source_name.to_string(),
            message: describe_toml_error(text, &e),
        })
    }

    /// Reads and parses a settings file (see [`CalibrationSettings::from_toml_str`]).
    ///
    /// # Errors
    /// [`ModelError::Io`] or [`ModelError::Parse`].
    pub fn from_toml_file(path: impl AsRef<std::path::Path>) -> Result<Self> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|e| ModelError::Io {
            what: "calibration settings",
            path: path.display().to_string(),
            message: e.to_string(),
        })?;
        Self::from_toml_str(&text, &path.display().to_string())
    }
}

/// A free parameter resolved against the robot: physical value `nominal + scale * x`.
#[derive(Debug, Clone)]
pub(crate) struct Spec {
    pub kind: ParameterKind,
    /// 0-based tube index (0 for base parameters).
    pub tube: usize,
    pub name: String,
    pub nominal: f64,
    pub scale: f64,
    pub lo: f64,
    pub hi: f64,
}

fn resolve(robot: &Robot, settings: &CalibrationSettings) -> Result<Vec<Spec>> {
    let n = robot.n_tubes();
    let free = settings
        .free
        .clone()
        .unwrap_or_else(|| CalibrationSettings::default_free(n));
    let mut out = Vec::with_capacity(free.len());
    for (k, f) in free.iter().enumerate() {
        let kind = f.parameter;
        let tube = match f.tube {
            Some(t) if t > n => {
                return Err(setting_err(
                    format!("free[{k}].tube"),
                    t,
                    format!("this robot has tubes 1..={n}"),
                ));
            }
            Some(t) => t - 1,
            None => 0,
        };
        let tc = &robot.config().tubes[tube];
        let axis = kind.axis();
        let (nominal, scale, lo, hi) = match kind {
            ParameterKind::YoungsModulus => {
                let v = tc.youngs_modulus_pa;
                (v, v, 0.1 * v, 10.0 * v)
            }
            ParameterKind::ShearModulus => {
                let v = tc.shear_modulus_pa;
                (v, v, 0.1 * v, 10.0 * v)
            }
            ParameterKind::Curvature => {
                let v = tc.curvature_x_1_m.hypot(tc.curvature_y_1_m);
                (v, v.max(1.0), 0.0, 3.0 * v.max(1.0))
            }
            ParameterKind::StraightLength => {
                let v = tc.straight_length_m;
                (v, 1e-3, (v - 0.02).max(0.0), v + 0.02)
            }
            ParameterKind::BasePositionX
            | ParameterKind::BasePositionY
            | ParameterKind::BasePositionZ => {
                let v = settings.base_frame.position_m[axis];
                (v, 1e-3, v - 0.05, v + 0.05)
            }
            _ => (0.0, 1e-2, -0.5, 0.5),
        };
        // the default bounds stay inside the range Robot::new accepts; given bounds must
        let (plausible_lo, plausible_hi) = match kind {
            ParameterKind::YoungsModulus | ParameterKind::ShearModulus => {
                (MODULUS_RANGE_PA[0], MODULUS_RANGE_PA[1])
            }
            ParameterKind::Curvature => (0.0, MAX_CURVATURE_1_M),
            ParameterKind::StraightLength => (0.0, MAX_TUBE_LENGTH_M - tc.curved_length_m),
            _ => (f64::NEG_INFINITY, f64::INFINITY),
        };
        let lo = f.min.unwrap_or(lo.max(plausible_lo));
        let hi = f.max.unwrap_or(hi.min(plausible_hi));
        for (which, v) in [("min", lo), ("max", hi)] {
            if !(plausible_lo..=plausible_hi).contains(&v) {
                return Err(setting_err(
                    format!("free[{k}].{which}"),
                    v,
                    format!(
                        "must be in [{plausible_lo:e}, {plausible_hi:e}] {} (the range a robot \
                         description accepts)",
                        kind.unit()
                    ),
                ));
            }
        }
        let name = match f.tube {
            Some(t) => format!("{}[{t}]", kind.as_str()),
            None => kind.as_str().to_string(),
        };
        if !(lo <= nominal && nominal <= hi) || lo >= hi {
            return Err(setting_err(
                format!("free[{k}]"),
                format!("{name} = {nominal}"),
                format!("the nominal value must lie in the bounds [{lo}, {hi}]"),
            ));
        }
        if kind == ParameterKind::StraightLength && lo < 0.0 {
            return Err(setting_err(
                format!("free[{k}].min"),
                lo,
                "a straight length is >= 0 m",
            ));
        }
        if matches!(
            kind,
            ParameterKind::YoungsModulus | ParameterKind::ShearModulus
        ) && lo <= 0.0
        {
            return Err(setting_err(
                format!("free[{k}].min"),
                lo,
                "moduli are > 0 Pa",
            ));
        }
        out.push(Spec {
            kind,
            tube,
            name,
            nominal,
            scale,
            lo,
            hi,
        });
    }
    Ok(out)
}

/// Outcome of the least-squares iterations.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum CalibrationStatus {
    /// A convergence test was met (gradient, step or cost change below its tolerance), or no
    /// step reduces the cost while a Gauss-Newton step would gain less than 1e-6 of it (the
    /// resolution of the model evaluations).
    Converged,
    /// No step could reduce the cost any more: the fit is at a minimum to within the model's
    /// numerical resolution (or the model is not smooth there).
    Stalled,
    /// The iteration limit was reached first.
    MaxIterations,
}

impl CalibrationStatus {
    /// `converged`, `stalled` or `max_iterations`.
    pub fn as_str(&self) -> &'static str {
        match self {
            CalibrationStatus::Converged => "converged",
            CalibrationStatus::Stalled => "stalled",
            CalibrationStatus::MaxIterations => "max_iterations",
        }
    }
}

/// One fitted parameter.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FittedParameter {
    /// Which parameter.
    pub parameter: ParameterKind,
    /// 1-based tube index (tube parameters).
    pub tube: Option<usize>,
    /// Name for reports, e.g. `youngs_modulus[2]`.
    pub name: String,
    /// Unit of the values ([`ParameterKind::unit`]).
    pub unit: String,
    /// The nominal (initial) value.
    pub initial: f64,
    /// The fitted value.
    pub value: f64,
    /// `[min, max]` bounds used.
    pub bounds: [f64; 2],
    /// Standard error (same unit); `None` when not identifiable, at a bound, or without
    /// redundancy in the data.
    pub standard_error: Option<f64>,
    /// Confidence interval at [`CalibrationSettings::confidence_level`]; `None` as for
    /// `standard_error`.
    pub confidence_interval: Option<[f64; 2]>,
    /// The fit ended at a bound (the bound, not the data, determines the value).
    pub at_bound: bool,
    /// False when the parameter takes part in a direction that does not change the residuals.
    pub identifiable: bool,
}

/// A combination of parameter changes that leaves the residuals unchanged (to within
/// `rank_tolerance`).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct NullDirection {
    /// Relative singular value (smallest singular value over largest).
    pub relative_singular_value: f64,
    /// The parameters that take part, with their weights: the change of each as a fraction of
    /// its fitted value for E, G and curvature, in mm for lengths and positions and in 10 mrad
    /// for angles; largest magnitude 1; parameters with weights below 0.05 are left out.
    pub parameters: Vec<(String, f64)>,
}

/// Identifiability of the free parameters from the data.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Identifiability {
    /// Numerical rank of the Jacobian (parameters not at a bound).
    pub rank: usize,
    /// Number of parameters not at a bound.
    pub n_parameters: usize,
    /// Singular values of the column-normalised Jacobian over the largest, descending.
    pub relative_singular_values: Vec<f64>,
    /// Directions that do not change the residuals (empty when identifiable).
    pub null_directions: Vec<NullDirection>,
}

impl Identifiability {
    /// True when every parameter not at a bound is identifiable.
    pub fn is_full_rank(&self) -> bool {
        self.rank == self.n_parameters
    }
}

/// Residuals of one configuration (unweighted, measurement frame).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ConfigurationResidual {
    /// The configuration's label in the data.
    pub label: String,
    /// Its first line in the data file.
    pub line: usize,
    /// Tip error `|measured - model|` with the fitted parameters (m), if the tip was measured.
    pub tip_error_m: Option<f64>,
    /// Tip error with the nominal parameters (m).
    pub initial_tip_error_m: Option<f64>,
    /// RMS point-to-curve distance of the backbone points, fitted (m).
    pub backbone_rms_m: Option<f64>,
    /// The same with the nominal parameters (m).
    pub initial_backbone_rms_m: Option<f64>,
    /// Largest point-to-curve distance, fitted (m).
    pub backbone_max_m: Option<f64>,
    /// Stability measure of the fitted equilibrium ([`crate::Stability::measure`]).
    pub stability: f64,
    /// Part of the fit; false when it was left out because it fits far worse than the others
    /// (see [`Calibration::warnings`]).
    pub used: bool,
}

/// The result of [`calibrate`].
#[derive(Debug, Clone, Serialize)]
pub struct Calibration {
    /// How the iterations ended.
    pub status: CalibrationStatus,
    /// Levenberg-Marquardt iterations.
    pub iterations: usize,
    /// Model evaluations (residuals at trial points and Jacobians at accepted ones).
    pub evaluations: usize,
    /// The fitted parameters, in the order of the settings.
    pub parameters: Vec<FittedParameter>,
    /// Fitted position of the robot's entry point in the measurement frame (m).
    pub base_position_m: [f64; 3],
    /// Fitted orientation of the robot frame in the measurement frame, rotation vector (rad).
    pub base_rotation_rad: [f64; 3],
    /// Per-configuration residuals, in the order of the data.
    pub residuals: Vec<ConfigurationResidual>,
    /// RMS tip error over the configurations with a measured tip, fitted (m).
    pub rms_tip_error_m: Option<f64>,
    /// The same with the nominal parameters (m).
    pub initial_rms_tip_error_m: Option<f64>,
    /// RMS point-to-curve distance over all backbone points, fitted (m).
    pub rms_backbone_m: Option<f64>,
    /// The same with the nominal parameters (m).
    pub initial_rms_backbone_m: Option<f64>,
    /// Residual scale `s = sqrt(|r|^2 / dof)` of the weighted residuals (1 when the sigmas
    /// match the noise).
    pub residual_scale: f64,
    /// Degrees of freedom: independent residuals (3 per tip, 2 per backbone point away from the
    /// curve's ends, else 3) minus the rank.
    pub degrees_of_freedom: usize,
    /// Identifiability analysis.
    pub identifiability: Identifiability,
    /// Warnings for a person to read (not identifiable, at bounds, not converged, strong
    /// correlations).
    pub warnings: Vec<String>,
    /// Rows of the data that were skipped (with their reasons).
    pub rejected_rows: Vec<RejectedRow>,
    /// The calibrated robot description.
    pub config: RobotConfig,
}

impl Calibration {
    /// The calibrated robot (validated).
    ///
    /// # Errors
    /// As [`Robot::new`] (cannot happen for a fit within valid bounds).
    pub fn robot(&self) -> Result<Robot> {
        Robot::new(self.config.clone())
    }

    /// The calibrated robot description as TOML, ready for the controller, headed by comments
    /// that summarise the fit (loads with [`Robot::from_toml_str`]).
    pub fn robot_toml(&self) -> String {
        let mut s = String::new();
        let _ = writeln!(
            s,
            "# Calibrated robot description (ctr-model {}): status {}, {} iterations.",
            env!("CARGO_PKG_VERSION"),
            self.status.as_str(),
            self.iterations
        );
        let _ = writeln!(
            s,
            "# {} configurations; RMS tip error {} -> {}; RMS backbone distance {} -> {}.",
            self.residuals.len(),
            fmt_mm(self.initial_rms_tip_error_m),
            fmt_mm(self.rms_tip_error_m),
            fmt_mm(self.initial_rms_backbone_m),
            fmt_mm(self.rms_backbone_m)
        );
        let _ = writeln!(s, "# Fitted (value, standard error, confidence interval):");
        for p in &self.parameters {
            let se = match (p.standard_error, p.confidence_interval) {
                (Some(e), Some([a, b])) => format!("+- {e:.4e}, [{a:.6e}, {b:.6e}]"),
                _ if p.at_bound => "at a bound".to_string(),
                _ if !p.identifiable => "NOT IDENTIFIABLE".to_string(),
                _ => "no standard error".to_string(),
            };
            let _ = writeln!(
                s,
                "#   {} = {:.6e} {} ({se}; initial {:.6e})",
                p.name, p.value, p.unit, p.initial
            );
        }
        let _ = writeln!(
            s,
            "# Robot frame in the measurement frame: position_m = [{:.6e}, {:.6e}, {:.6e}], rotation_rad = [{:.6e}, {:.6e}, {:.6e}]",
            self.base_position_m[0],
            self.base_position_m[1],
            self.base_position_m[2],
            self.base_rotation_rad[0],
            self.base_rotation_rad[1],
            self.base_rotation_rad[2]
        );
        for w in &self.warnings {
            let _ = writeln!(s, "# WARNING: {w}");
        }
        s.push('\n');
        s.push_str(&self.config.to_toml_string());
        s
    }

    /// The whole result (parameters, statistics, per-configuration residuals, warnings) as
    /// TOML, for records and scripts.
    pub fn report_toml(&self) -> String {
        #[derive(Serialize)]
        struct Report<'a> {
            status: &'a str,
            iterations: usize,
            evaluations: usize,
            base_position_m: [f64; 3],
            base_rotation_rad: [f64; 3],
            rms_tip_error_m: Option<f64>,
            initial_rms_tip_error_m: Option<f64>,
            rms_backbone_m: Option<f64>,
            initial_rms_backbone_m: Option<f64>,
            residual_scale: f64,
            degrees_of_freedom: usize,
            warnings: &'a [String],
            identifiability: &'a Identifiability,
            parameters: &'a [FittedParameter],
            residuals: &'a [ConfigurationResidual],
            rejected_rows: &'a [RejectedRow],
        }
        let r = Report {
            status: self.status.as_str(),
            iterations: self.iterations,
            evaluations: self.evaluations,
            base_position_m: self.base_position_m,
            base_rotation_rad: self.base_rotation_rad,
            rms_tip_error_m: self.rms_tip_error_m,
            initial_rms_tip_error_m: self.initial_rms_tip_error_m,
            rms_backbone_m: self.rms_backbone_m,
            initial_rms_backbone_m: self.initial_rms_backbone_m,
            residual_scale: self.residual_scale,
            degrees_of_freedom: self.degrees_of_freedom,
            warnings: &self.warnings,
            identifiability: &self.identifiability,
            parameters: &self.parameters,
            residuals: &self.residuals,
            rejected_rows: &self.rejected_rows,
        };
        toml::to_string_pretty(&r).unwrap_or_else(|e| format!("# serialisation failed: {e}\n"))
    }
}

fn rms_of(d: &[f64]) -> Option<f64> {
    (!d.is_empty()).then(|| (d.iter().map(|v| v * v).sum::<f64>() / d.len() as f64).sqrt())
}

fn fmt_mm(v: Option<f64>) -> String {
    match v {
        Some(v) => format!("{:.3} mm", v * 1e3),
        None => "-".to_string(),
    }
}

/// The residuals and their exact Jacobian at given parameter values (see the module docs for
/// the residuals and their order).
#[derive(Debug, Clone, PartialEq)]
pub struct Linearization {
    /// Parameter names, in the order of the settings (the Jacobian's columns).
    pub names: Vec<String>,
    /// Weighted residuals.
    pub residuals: DVector<f64>,
    /// d(residuals)/d(parameter values), in the parameters' SI units.
    pub jacobian: DMatrix<f64>,
}

/// The weighted residuals and their exact Jacobian with respect to the free parameters at
/// `values` (SI units, in the order of the settings' free parameters), each configuration on
/// the stable equilibrium of a cold solve. For studies (experiment design, sensitivity) and
/// tests.
///
/// # Errors
/// As [`calibrate`]; [`ModelError::Dimension`] for `values` of the wrong length, and
/// [`ModelError::CalibrationModel`] where a configuration has no equilibrium at `values`.
pub fn linearize(
    robot: &Robot,
    data: &CalibrationData,
    settings: &CalibrationSettings,
    values: &[f64],
) -> Result<Linearization> {
    settings.validate()?;
    data.validate(robot)?;
    let specs = resolve(robot, settings)?;
    if values.len() != specs.len() {
        return Err(ModelError::Dimension {
            argument: "values",
            expected: specs.len(),
            actual: values.len(),
        });
    }
    crate::robot::check_finite("values", values)?;
    let x = DVector::from_iterator(
        specs.len(),
        specs
            .iter()
            .zip(values)
            .map(|(s, v)| (v - s.nominal) / s.scale),
    );
    let mut prob = model::Problem::new(robot, data, settings, &specs);
    let ev = prob.evaluate_cold(&x)?;
    let mut jac = ev.jacobian.unwrap_or_else(|| DMatrix::zeros(0, 0));
    for (k, s) in specs.iter().enumerate() {
        jac.column_mut(k).unscale_mut(s.scale);
    }
    Ok(Linearization {
        names: specs.iter().map(|s| s.name.clone()).collect(),
        residuals: ev.residuals,
        jacobian: jac,
    })
}

/// Fits the free parameters of `robot` to `data` (see the module docs).
///
/// Returns the fit with its statistics and the calibrated description; a fit that did not
/// converge is a [`CalibrationStatus`] in the result, with a warning, not an error. Allocates.
///
/// # Errors
/// Invalid settings ([`ModelError::InvalidCalibrationSetting`], also for tube indices and
/// bounds that do not fit the robot), invalid data ([`ModelError::InvalidData`]), or a
/// configuration without an equilibrium at the nominal parameters
/// ([`ModelError::CalibrationModel`]).
pub fn calibrate(
    robot: &Robot,
    data: &CalibrationData,
    settings: &CalibrationSettings,
) -> Result<Calibration> {
    settings.validate()?;
    data.validate(robot)?;
    let specs = resolve(robot, settings)?;
    let np = specs.len();
    let mut prob = model::Problem::new(robot, data, settings, &specs);
    let x0 = DVector::zeros(np);
    let initial = prob.evaluate_cold(&x0)?;
    let lo = DVector::from_iterator(np, specs.iter().map(|s| (s.lo - s.nominal) / s.scale));
    let hi = DVector::from_iterator(np, specs.iter().map(|s| (s.hi - s.nominal) / s.scale));
    let lm_settings = lm::LmSettings {
        max_iterations: settings.max_iterations,
        cost_tolerance: settings.cost_tolerance,
        step_tolerance: settings.step_tolerance,
        gradient_tolerance: settings.gradient_tolerance,
    };
    // Several stable equilibria exist in parts of the workspace, and the robot was on one that
    // depends on its path. Configurations that fit far worse than the rest are put on the stable
    // equilibrium that fits their measurement best; those that still do are left out of the fit
    // (and reported). After a fit, the same again at the fitted parameters, until nothing
    // changes (at most twice).
    let worse = |ev: &model::Evaluation, active: &[bool]| -> Vec<bool> {
        let rms: Vec<f64> = ev.configs.iter().map(|c| config_rms(c, settings)).collect();
        let mut used: Vec<f64> = rms
            .iter()
            .zip(active)
            .filter(|(_, a)| **a)
            .map(|(r, _)| *r)
            .collect();
        used.sort_by(f64::total_cmp);
        let median = used.get(used.len() / 2).copied().unwrap_or(0.0);
        rms.iter().map(|r| *r > 5.0 * median.max(1.0)).collect()
    };
    let all = vec![true; data.measurements.len()];
    let mut initial = initial;
    let bad = worse(&initial, &all);
    if bad.iter().any(|b| *b) {
        prob.reselect(&x0, &bad)?;
        initial = prob.evaluate_at_accepted(&x0)?;
    }
    prob.active = worse(&initial, &all).iter().map(|b| !b).collect();
    let mut start = (
        initial.residuals.clone(),
        initial.jacobian.clone().unwrap_or_default(),
    );
    if prob.active.iter().any(|a| !a) {
        start = relinearize(&mut prob, &x0)?;
    }
    let mut out = lm::minimize(&mut prob, x0.clone(), start, &lo, &hi, &lm_settings);
    for _ in 0..2 {
        let was = prob.active.clone();
        prob.active = all.clone();
        let now = prob.evaluate_at_accepted(&out.x)?;
        let bad = worse(&now, &was);
        let changed = if bad.iter().any(|b| *b) {
            prob.reselect(&out.x, &bad)?
        } else {
            0
        };
        let now = if changed > 0 {
            prob.evaluate_at_accepted(&out.x)?
        } else {
            now
        };
        prob.active = worse(&now, &was).iter().map(|b| !b).collect();
        if changed == 0 && prob.active == was {
            break;
        }
        let start = relinearize(&mut prob, &out.x)?;
        let (it, ev) = (out.iterations, out.evaluations);
        out = lm::minimize(&mut prob, out.x.clone(), start, &lo, &hi, &lm_settings);
        out.iterations += it;
        out.evaluations += ev;
    }
    let fin = prob.evaluate_at_accepted(&out.x)?;
    let jac = fin.jacobian.clone().unwrap_or_default();
    let st = statistics(&specs, &out.x, &lo, &hi, &fin, &jac, settings);

    let values: Vec<f64> = specs
        .iter()
        .zip(out.x.iter())
        .map(|(s, x)| s.nominal + s.scale * x)
        .collect();
    let config = model::config_at(robot, &specs, &values);
    let (rot, pos) = model::base_at(settings, &specs, &values);
    let base_rotation = Rotation3::from_matrix_unchecked(rot).scaled_axis();

    let mut warnings = st.warnings;
    match out.status {
        CalibrationStatus::MaxIterations => warnings.push(format!(
            "the fit did not converge in {} iterations (max_iterations)",
            settings.max_iterations
        )),
        CalibrationStatus::Stalled => warnings.push(
            "no step reduced the cost further: the fit is at a minimum to within the model's \
             numerical resolution, or the model is not smooth there"
                .to_string(),
        ),
        CalibrationStatus::Converged => {}
    }
    let residuals = per_configuration(data, &initial, &fin);
    for (m, c) in data.measurements.iter().zip(&fin.configs) {
        if !c.used {
            warnings.push(format!(
                "configuration `{}`{} was left out of the fit: it fits far worse than the \
                 others (tip error {}, backbone RMS {}): a bad measurement, or the robot was on \
                 an equilibrium branch the model does not reach there",
                m.label,
                crate::error::at_line(" (line ", m.line, ")"),
                fmt_mm(c.tip_error),
                fmt_mm(rms_of(&c.point_distances))
            ));
        }
    }
    let rms = |f: fn(&model::ConfigEval) -> (f64, usize), ev: &model::Evaluation| {
        let (sum, count) = ev
            .configs
            .iter()
            .map(f)
            .fold((0.0, 0), |a, b| (a.0 + b.0, a.1 + b.1));
        (count > 0).then(|| (sum / count as f64).sqrt())
    };
    let tip_sq = |c: &model::ConfigEval| match c.tip_error {
        Some(e) => (e * e, 1),
        None => (0.0, 0),
    };
    let bb_sq = |c: &model::ConfigEval| {
        (
            c.point_distances.iter().map(|d| d * d).sum(),
            c.point_distances.len(),
        )
    };
    Ok(Calibration {
        status: out.status,
        iterations: out.iterations,
        evaluations: out.evaluations,
        parameters: st.parameters,
        base_position_m: [pos.x, pos.y, pos.z],
        base_rotation_rad: [base_rotation.x, base_rotation.y, base_rotation.z],
        residuals,
        rms_tip_error_m: rms(tip_sq, &fin),
        initial_rms_tip_error_m: rms(tip_sq, &initial),
        rms_backbone_m: rms(bb_sq, &fin),
        initial_rms_backbone_m: rms(bb_sq, &initial),
        residual_scale: st.residual_scale,
        degrees_of_freedom: st.dof,
        identifiability: st.identifiability,
        warnings,
        rejected_rows: data.rejected.clone(),
        config,
    })
}

/// RMS of a configuration's weighted residual components (3 per tip, 2 per backbone point).
fn config_rms(c: &model::ConfigEval, settings: &CalibrationSettings) -> f64 {
    let tip = c
        .tip_error
        .map_or(0.0, |e| (e / settings.tip_sigma_m).powi(2));
    let bb: f64 = c
        .point_distances
        .iter()
        .map(|d| (d / settings.backbone_sigma_m).powi(2))
        .sum();
    let count = 3 * c.tip_error.is_some() as usize + 2 * c.point_distances.len();
    ((tip + bb) / count.max(1) as f64).sqrt()
}

fn relinearize(
    prob: &mut model::Problem,
    x: &DVector<f64>,
) -> Result<(DVector<f64>, DMatrix<f64>)> {
    let ev = prob.evaluate_at_accepted(x)?;
    Ok((ev.residuals, ev.jacobian.unwrap_or_default()))
}

fn per_configuration(
    data: &CalibrationData,
    initial: &model::Evaluation,
    fin: &model::Evaluation,
) -> Vec<ConfigurationResidual> {
    let rms = rms_of;
    data.measurements
        .iter()
        .zip(initial.configs.iter().zip(&fin.configs))
        .map(|(m, (a, b))| ConfigurationResidual {
            label: m.label.clone(),
            line: m.line,
            tip_error_m: b.tip_error,
            initial_tip_error_m: a.tip_error,
            backbone_rms_m: rms(&b.point_distances),
            initial_backbone_rms_m: rms(&a.point_distances),
            backbone_max_m: b.point_distances.iter().copied().reduce(f64::max),
            stability: b.stability,
            used: b.used,
        })
        .collect()
}

struct Stats {
    parameters: Vec<FittedParameter>,
    identifiability: Identifiability,
    residual_scale: f64,
    dof: usize,
    warnings: Vec<String>,
}

fn statistics(
    specs: &[Spec],
    x: &DVector<f64>,
    lo: &DVector<f64>,
    hi: &DVector<f64>,
    fin: &model::Evaluation,
    jac: &DMatrix<f64>,
    settings: &CalibrationSettings,
) -> Stats {
    let np = specs.len();
    let mut warnings = Vec::new();
    let at_bound: Vec<bool> = (0..np)
        .map(|k| {
            let tol = 1e-9 * (hi[k] - lo[k]);
            x[k] <= lo[k] + tol || x[k] >= hi[k] - tol
        })
        .collect();
    let free: Vec<usize> = (0..np).filter(|&k| !at_bound[k]).collect();
    let nf = free.len();
    let m = jac.nrows();
    // column-normalised Jacobian of the parameters not at a bound, padded to at least nf rows
    let norms: Vec<f64> = free.iter().map(|&k| jac.column(k).norm()).collect();
    let mut js = DMatrix::<f64>::zeros(m.max(nf), nf);
    for (c, &k) in free.iter().enumerate() {
        let s = if norms[c] > 0.0 { 1.0 / norms[c] } else { 0.0 };
        for i in 0..m {
            js[(i, c)] = jac[(i, k)] * s;
        }
    }
    let mut rank = 0;
    let mut rel_sv = Vec::new();
    let mut null_dirs = Vec::new();
    let mut identifiable = vec![true; np];
    let mut cov = DMatrix::<f64>::zeros(nf, nf);
    if nf > 0 {
        let svd = js.clone().svd(false, true);
        let sv = svd.singular_values.clone();
        let v_t = svd.v_t.clone().unwrap_or_else(|| DMatrix::identity(nf, nf));
        let smax = sv.iter().copied().fold(0.0, f64::max);
        for i in 0..nf {
            let rel = if smax > 0.0 { sv[i] / smax } else { 0.0 };
            rel_sv.push(rel);
            let v = v_t.row(i).transpose();
            if rel > settings.rank_tolerance {
                rank += 1;
                // covariance (of x) contribution of this direction: w w^T / sigma^2, w = v / norm
                let w = DVector::from_iterator(
                    nf,
                    (0..nf).map(|c| if norms[c] > 0.0 { v[c] / norms[c] } else { 0.0 }),
                );
                cov += &w * w.transpose() / (sv[i] * sv[i]);
            } else {
                // the direction as relative changes (E, G, curvature) or in scaled units,
                // largest weight 1
                let dx: Vec<f64> = (0..nf)
                    .map(|c| {
                        let s = &specs[free[c]];
                        let dx = if norms[c] > 0.0 {
                            v[c] / norms[c]
                        } else {
                            v[c]
                        };
                        let value = s.nominal + s.scale * x[free[c]];
                        let relative = matches!(
                            s.kind,
                            ParameterKind::YoungsModulus
                                | ParameterKind::ShearModulus
                                | ParameterKind::Curvature
                        );
                        if relative && value != 0.0 {
                            dx * s.scale / value.abs()
                        } else {
                            dx
                        }
                    })
                    .collect();
                let big = dx.iter().fold(0.0f64, |a, b| a.max(b.abs())).max(1e-300);
                let mut parameters = Vec::new();
                for c in 0..nf {
                    if v[c].abs() >= 0.05 {
                        identifiable[free[c]] = false;
                    }
                    let w = dx[c] / big;
                    if w.abs() >= 0.05 || v[c].abs() >= 0.05 {
                        parameters.push((specs[free[c]].name.clone(), w));
                    }
                }
                null_dirs.push(NullDirection {
                    relative_singular_value: rel,
                    parameters,
                });
            }
        }
    }
    let dof = fin.independent_residuals.saturating_sub(rank);
    let ssr = fin.residuals.norm_squared();
    let s2 = if dof > 0 { ssr / dof as f64 } else { f64::NAN };
    let tq = if dof > 0 {
        student_t_quantile(0.5 + 0.5 * settings.confidence_level, dof as f64)
    } else {
        f64::NAN
    };
    if dof == 0 {
        warnings.push(
            "the data have no redundancy (no more independent residuals than parameters): no \
             standard errors"
                .to_string(),
        );
    }
    let mut parameters = Vec::with_capacity(np);
    for (k, s) in specs.iter().enumerate() {
        let value = s.nominal + s.scale * x[k];
        let c = free.iter().position(|&f| f == k);
        let se = match c {
            Some(c) if identifiable[k] && s2.is_finite() => {
                Some(s.scale * (s2 * cov[(c, c)]).max(0.0).sqrt())
            }
            _ => None,
        };
        if at_bound[k] {
            warnings.push(format!(
                "{} ended at a bound ({:.6e} {}): widen the bounds or fix it",
                s.name,
                value,
                s.kind.unit()
            ));
        }
        parameters.push(FittedParameter {
            parameter: s.kind,
            tube: s.kind.is_tube_parameter().then_some(s.tube + 1),
            name: s.name.clone(),
            unit: s.kind.unit().to_string(),
            initial: s.nominal,
            value,
            bounds: [s.lo, s.hi],
            standard_error: se,
            confidence_interval: se.map(|e| [value - tq * e, value + tq * e]),
            at_bound: at_bound[k],
            identifiable: identifiable[k],
        });
    }
    for d in &null_dirs {
        let combo: Vec<String> = d
            .parameters
            .iter()
            .map(|(n, w)| format!("{w:+.3} {n}"))
            .collect();
        warnings.push(format!(
            "parameters not identifiable from these data: changing them together as ({}) does \
             not change the residuals (relative singular value {:.1e}); fix one of them, or add \
             data that separate them (e.g. tip loads for a common scale of E and G)",
            combo.join(", "),
            d.relative_singular_value
        ));
    }
    // strong correlations between identifiable parameters
    for a in 0..nf {
        for b in (a + 1)..nf {
            let (ka, kb) = (free[a], free[b]);
            if !(identifiable[ka] && identifiable[kb]) {
                continue;
            }
            let rho = cov[(a, b)] / (cov[(a, a)] * cov[(b, b)]).sqrt();
            if rho.abs() > 0.999 {
                warnings.push(format!(
                    "{} and {} are strongly correlated (correlation {rho:.4}): the data hardly \
                     separate them",
                    specs[ka].name, specs[kb].name
                ));
            }
        }
    }
    Stats {
        parameters,
        identifiability: Identifiability {
            rank,
            n_parameters: nf,
            relative_singular_values: rel_sv,
            null_directions: null_dirs,
        },
        residual_scale: s2.sqrt(),
        dof,
        warnings,
    }
}

/// How [`simulate`] makes synthetic measurements.
#[derive(Debug, Clone, PartialEq)]
pub struct SimulationOptions {
    /// Standard deviation of the noise on each tip coordinate (m).
    pub tip_noise_m: f64,
    /// Backbone points per configuration, evenly spread over the arc length (0: none).
    pub backbone_points: usize,
    /// Standard deviation of the noise on each backbone point coordinate (m).
    pub backbone_noise_m: f64,
    /// Where the robot is in the measurement frame.
    pub base_frame: BaseFrameConfig,
    /// Model settings of the solves.
    pub model: ModelSettings,
}

impl Default for SimulationOptions {
    /// 0.2 mm tip noise, no backbone points, parallel frames, default model settings.
    fn default() -> Self {
        SimulationOptions {
            tip_noise_m: 2e-4,
            backbone_points: 0,
            backbone_noise_m: 5e-4,
            base_frame: BaseFrameConfig::default(),
            model: ModelSettings::default(),
        }
    }
}

/// Synthetic calibration data: the stable equilibria (cold solves) of `truth` at the given
/// configurations (joints, optional tip force in N, robot frame), seen from the measurement
/// frame of `options.base_frame`, with Gaussian noise from `normal` (standard normal samples:
/// pass a seeded generator). Labels are `c1`, `c2`, ...; backbone points sit at arc lengths
/// `(k + 1/2) / P` of the way from the entry point to the tip. For tests, studies of what a
/// planned experiment can identify, and the shipped sample data. Allocates.
///
/// # Errors
/// Invalid joints ([`ModelError::InvalidData`] with the 1-based configuration index), or a
/// configuration without a stable equilibrium ([`ModelError::CalibrationModel`]).
pub fn simulate(
    truth: &Robot,
    configs: &[(Vec<f64>, Option<[f64; 3]>)],
    options: &SimulationOptions,
    mut normal: impl FnMut() -> f64,
) -> Result<CalibrationData> {
    let r0 = Rotation3::new(Vector3::from(options.base_frame.rotation_rad)).into_inner();
    let t0 = Vector3::from(options.base_frame.position_m);
    let mut noisy = |v: Vector3<f64>, sd: f64| {
        let n = Vector3::new(normal(), normal(), normal());
        let w = r0 * v + t0 + n * sd;
        [w.x, w.y, w.z]
    };
    let mut out = Vec::with_capacity(configs.len());
    for (j, (q, force)) in configs.iter().enumerate() {
        let label = format!("c{}", j + 1);
        truth.check_joints(q).map_err(|e| ModelError::InvalidData {
            source_name: "<simulation>".to_string(),
            line: j + 1,
            message: e.to_string(),
        })?;
        let mut m = Measurement {
            label: label.clone(),
            line: 0,
            q: q.clone(),
            force: *force,
            tip: None,
            backbone: Vec::new(),
        };
        let tip_s = truth.tip_arclength(q);
        let nb = options.backbone_points;
        let at: Vec<f64> = (0..nb)
            .map(|k| tip_s * (k as f64 + 0.5) / nb as f64)
            .collect();
        let (tip, pts) = model::model_points(truth, &options.model, &m, &at).map_err(|e| {
            ModelError::CalibrationModel {
                label,
                line: 0,
                message: e,
            }
        })?;
        m.tip = Some(noisy(tip, options.tip_noise_m));
        m.backbone = pts
            .into_iter()
            .map(|p| noisy(p, options.backbone_noise_m))
            .collect();
        out.push(m);
    }
    Ok(CalibrationData {
        measurements: out,
        rejected: Vec::new(),
    })
}

/// Backbone samples of an equilibrium of `robot`, with or without a tip wrench: from the entry
/// point (s = 0) to the tip, at most `step` metres apart and at every segment boundary, with
/// the frame of tube 1 and every tube's torsion and twist (as [`crate::backbone`], which
/// covers the load-free case from `(q, psi)` only). With a wrench, the integration carries the
/// internal moment from the solution's entry moment [`Equilibrium::moment0`], as the loaded
/// BVP and the calibration's point-to-curve residuals do; the last sample is the tip of `eq`
/// (with a wrench, to the integrator's accuracy: the samples split its steps).
/// Clears `out` and appends; allocates only if `out` lacks capacity.
///
/// # Errors
/// [`ModelError::Dimension`] for a solution of a robot with another number of tubes, the
/// joint checks of [`Robot::check_joints`], and [`ModelError::InvalidSetting`] for a step that
/// is not finite and > 0.
pub fn equilibrium_backbone(
    robot: &Robot,
    settings: &ModelSettings,
    eq: &crate::Equilibrium,
    step: f64,
    out: &mut Vec<crate::BackbonePoint>,
) -> Result<()> {
    let n = robot.n_tubes();
    if eq.n != n {
        return Err(ModelError::Dimension {
            argument: "equilibrium tubes",
            expected: n,
            actual: eq.n,
        });
    }
    robot.check_joints(eq.q())?;
    crate::ivp::check_backbone_step(step, robot.tip_arclength(eq.q()))?;
    let mut x = crate::kinematics::Inputs::zeros();
    x.beta[..n].copy_from_slice(&eq.q()[..n]);
    x.theta[..n].copy_from_slice(&eq.q()[n..2 * n]);
    x.psi[..n].copy_from_slice(eq.psi());
    let mode = if eq.loaded() {
        x.m0 = eq.moment0;
        for k in 0..3 {
            x.force[k] = eq.wrench.force[k];
            x.moment[k] = eq.wrench.moment[k];
        }
        crate::kinematics::Mode::Loaded
    } else {
        crate::kinematics::Mode::Full
    };
    out.clear();
    crate::kinematics::integrate(
        &robot.consts,
        &crate::ivp::controls(settings),
        mode,
        &x,
        Some(step),
        |s, y| out.push(crate::ivp::point(crate::kinematics::re(s), y)),
    );
    Ok(())
}

/// `R_0 R_x(a) R_y(b) R_z(c)` and its derivatives with respect to `(a, b, c)`.
pub(crate) fn base_rotation(r0: &Matrix3<f64>, abc: [f64; 3]) -> (Matrix3<f64>, [Matrix3<f64>; 3]) {
    let rx = Rotation3::from_axis_angle(&Vector3::x_axis(), abc[0]).into_inner();
    let ry = Rotation3::from_axis_angle(&Vector3::y_axis(), abc[1]).into_inner();
    let rz = Rotation3::from_axis_angle(&Vector3::z_axis(), abc[2]).into_inner();
    let hat = |v: Vector3<f64>| v.cross_matrix();
    // d/da R_x(a) = R_x(a) hat(e_x), and likewise for y and z
    let dx = rx * hat(Vector3::x());
    let dy = ry * hat(Vector3::y());
    let dz = rz * hat(Vector3::z());
    (
        r0 * rx * ry * rz,
        [r0 * dx * ry * rz, r0 * rx * dy * rz, r0 * rx * ry * dz],
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn equilibrium_backbone_load_free_and_loaded() {
        let robot = Robot::khadem2020();
        let ms = ModelSettings::default();
        let q = [-0.25, -0.2, -0.1, 0.3, -0.5, 1.0];
        // load-free: the samples of `backbone` from (q, psi)
        let eq = crate::solve(&robot, &ms, &q, None).unwrap();
        let mut a = Vec::new();
        equilibrium_backbone(&robot, &ms, &eq, 2e-3, &mut a).unwrap();
        let mut b = Vec::new();
        crate::backbone(&robot, &ms, &q, eq.psi(), 2e-3, &mut b).unwrap();
        assert_eq!(a, b);
        // loaded: ends at the loaded tip, and a tiny load barely moves the curve
        let w = crate::Wrench {
            force: Vector3::new(0.05, -0.03, 0.02),
            moment: Vector3::new(0.0, 0.0, 1e-4),
        };
        let eq = crate::solve(&robot, &ms, &q, Some(&w)).unwrap();
        assert!(eq.status.is_solution() && eq.loaded());
        equilibrium_backbone(&robot, &ms, &eq, 2e-3, &mut a).unwrap();
        let last = a.last().unwrap();
        // (to the integrator's accuracy: the samples are extra step boundaries)
        assert!((last.position - eq.tip.position).norm() < 1e-6, "{last:?}");
        assert!((last.rotation - eq.tip.rotation).norm() < 1e-5);
        assert_eq!(a[0].s, 0.0);
        assert!(
            a.windows(2)
                .all(|p| p[1].s > p[0].s && p[1].s - p[0].s <= 2e-3 + 1e-12)
        );
        let free_tip = b.last().unwrap().position;
        assert!(
            (last.position - free_tip).norm() > 1e-4,
            "the load moves the tip"
        );
        let tiny = crate::Wrench::force(Vector3::new(1e-7, 0.0, 0.0));
        let eq = crate::solve(&robot, &ms, &q, Some(&tiny)).unwrap();
        equilibrium_backbone(&robot, &ms, &eq, 2e-3, &mut a).unwrap();
        assert_eq!(a.len(), b.len());
        for (p, r) in a.iter().zip(&b) {
            assert!((p.position - r.position).norm() < 1e-6);
        }
        // errors: another robot's solution, a bad step
        let e = equilibrium_backbone(&robot, &ms, &eq, 0.0, &mut a).unwrap_err();
        assert!(e.to_string().contains("backbone_step"), "{e}");
        let two = Robot::new(RobotConfig {
            tubes: robot.config().tubes[..2].to_vec(),
            ..robot.config().clone()
        });
        if let Ok(two) = two {
            let e = equilibrium_backbone(&two, &ms, &eq, 1e-3, &mut a).unwrap_err();
            assert!(matches!(e, ModelError::Dimension { .. }), "{e}");
        }
    }

    #[test]
    fn base_rotation_derivatives_match_finite_differences() {
        let r0 = Rotation3::new(Vector3::new(0.3, -0.2, 0.9)).into_inner();
        let abc = [0.1, -0.3, 0.2];
        let (_, d) = base_rotation(&r0, abc);
        for k in 0..3 {
            let h = 1e-6;
            let mut p = abc;
            p[k] += h;
            let mut m = abc;
            m[k] -= h;
            let fd = (base_rotation(&r0, p).0 - base_rotation(&r0, m).0) / (2.0 * h);
            assert!((fd - d[k]).norm() < 1e-8, "{k}: {fd} {}", d[k]);
        }
    }

    #[test]
    fn settings_validation_names_the_field() {
        let bad = |f: fn(&mut CalibrationSettings)| {
            let mut s = CalibrationSettings::default();
            f(&mut s);
            s.validate().unwrap_err().to_string()
        };
        assert!(bad(|s| s.tip_sigma_m = 0.0).contains("tip_sigma_m"));
        assert!(bad(|s| s.confidence_level = 1.0).contains("confidence_level"));
        assert!(bad(|s| s.backbone_step_m = 0.2).contains("backbone_step_m"));
        assert!(bad(|s| s.max_iterations = 0).contains("max_iterations"));
        assert!(bad(|s| s.base_frame.rotation_rad = [4.0, 0.0, 0.0]).contains("rotation_rad"));
        let e = bad(|s| s.free = Some(vec![FreeParameter::base(ParameterKind::YoungsModulus)]));
        assert!(
            e.contains("free[0].tube") && e.contains("tube index"),
            "{e}"
        );
        let e = bad(|s| {
            s.free = Some(vec![FreeParameter {
                tube: Some(1),
                ..FreeParameter::base(ParameterKind::BasePositionX)
            }])
        });
        assert!(e.contains("not a tube parameter"), "{e}");
        let e = bad(|s| {
            s.free = Some(vec![
                FreeParameter::tube(ParameterKind::Curvature, 2),
                FreeParameter::tube(ParameterKind::Curvature, 2),
            ])
        });
        assert!(
            e.contains("free[1].parameter") && e.contains("free[0]"),
            "{e}"
        );
        let e = bad(|s| {
            s.free = Some(vec![FreeParameter {
                min: Some(2.0),
                max: Some(1.0),
                ..FreeParameter::tube(ParameterKind::Curvature, 1)
            }])
        });
        assert!(e.contains("free[0].max") && e.contains("> min"), "{e}");
        assert!(CalibrationSettings::default().validate().is_ok());
    }

    #[test]
    fn resolve_checks_tubes_and_bounds_against_the_robot() {
        let robot = Robot::khadem2020();
        let mut s = CalibrationSettings {
            free: Some(vec![FreeParameter::tube(ParameterKind::ShearModulus, 4)]),
            ..Default::default()
        };
        let e = resolve(&robot, &s).unwrap_err().to_string();
        assert!(e.contains("free[0].tube") && e.contains("1..=3"), "{e}");
        s.free = Some(vec![FreeParameter {
            min: Some(30e9),
            ..FreeParameter::tube(ParameterKind::ShearModulus, 1)
        }]);
        let e = resolve(&robot, &s).unwrap_err().to_string();
        assert!(e.contains("must lie in the bounds"), "{e}");
        let specs = resolve(&robot, &CalibrationSettings::default()).unwrap();
        let names: Vec<&str> = specs.iter().map(|s| s.name.as_str()).collect();
        assert_eq!(
            names,
            [
                "shear_modulus[1]",
                "curvature[1]",
                "youngs_modulus[2]",
                "shear_modulus[2]",
                "curvature[2]",
                "youngs_modulus[3]",
                "shear_modulus[3]",
                "curvature[3]"
            ]
        );
    }

    #[test]
    fn settings_parse_from_toml_and_refuse_unknown_fields() {
        let text = r#"
tip_sigma_m = 0.001
[[free]]
parameter = "youngs_modulus"
tube = 2
min = 1e10
[[free]]
parameter = "base_rotation_z"
[base_frame]
position_m = [0.01, 0.0, -0.02]
"#;
        let s = CalibrationSettings::from_toml_str(text, "<s>").unwrap();
        s.validate().unwrap();
        let free = s.free.as_ref().unwrap();
        assert_eq!(free[0].parameter, ParameterKind::YoungsModulus);
        assert_eq!(free[0].min, Some(1e10));
        assert_eq!(free[1].parameter, ParameterKind::BaseRotationZ);
        assert_eq!(s.base_frame.position_m, [0.01, 0.0, -0.02]);
        let e = CalibrationSettings::from_toml_str("tip_sigma = 1\n", "<s>")
            .unwrap_err()
            .to_string();
        assert!(e.contains("line 1") && e.contains("tip_sigma"), "{e}");
    }
}
