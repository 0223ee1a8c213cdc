//! What calibration fits and how: the free parameters ([`ParameterKind`], [`FreeParameter`]),
//! the nominal base frame ([`BaseFrameConfig`]) and the fit settings ([`CalibrationSettings`]),
//! their validation, and their resolution against a robot ([`Spec`]).

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use crate::config::describe_toml_error;
use crate::error::{ModelError, Result};
use crate::robot::{MAX_CURVATURE_1_M, MAX_TUBE_LENGTH_M, MODULUS_RANGE_PA, Robot};
use crate::settings::ModelSettings;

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
    pub(super) fn axis(self) -> usize {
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
    /// The largest residual scale of a fit that explains the data, >= 1 (finite): above it,
    /// and when the RMS tip error exceeds it times the expected `sqrt(3) tip_sigma_m`, the
    /// fit is not [`Calibration::reliable`] and a warning says so. With sigmas that match the
    /// noise a fit that explains the data has a scale near 1 (the paper robot's sample:
    /// 1.04). Default 2.
    ///
    /// [`Calibration::reliable`]: crate::calibrate::Calibration::reliable
    pub max_residual_scale: f64,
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
            max_residual_scale: 2.0,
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
    ///
    /// [`calibrate`]: crate::calibrate::calibrate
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
        if !(self.max_residual_scale.is_finite() && self.max_residual_scale >= 1.0) {
            return Err(setting_err(
                "max_residual_scale",
                self.max_residual_scale,
                "finite and >= 1 (1: residuals as large as the stated noise)",
            ));
        }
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

pub(super) fn resolve(robot: &Robot, settings: &CalibrationSettings) -> Result<Vec<Spec>> {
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn settings_validation_names_the_field() {
        let bad = |f: fn(&mut CalibrationSettings)| {
            let mut s = CalibrationSettings::default();
            f(&mut s);
            s.validate().unwrap_err().to_string()
        };
        assert!(bad(|s| s.tip_sigma_m = 0.0).contains("tip_sigma_m"));
        assert!(bad(|s| s.confidence_level = 1.0).contains("confidence_level"));
        assert!(bad(|s| s.max_residual_scale = 0.9).contains("max_residual_scale"));
        assert!(bad(|s| s.max_residual_scale = f64::NAN).contains(">= 1"));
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
