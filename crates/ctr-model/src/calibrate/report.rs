//! The result of a calibration ([`Calibration`]) and its parts, with its writers (the
//! calibrated robot description and the full report as TOML).

use std::fmt::Write as _;

use serde::Serialize;

use super::data::RejectedRow;
use super::settings::ParameterKind;
use crate::config::RobotConfig;
use crate::error::Result;
use crate::robot::Robot;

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
    ///
    /// [`CalibrationSettings::confidence_level`]: crate::calibrate::CalibrationSettings::confidence_level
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
///
/// [`calibrate`]: crate::calibrate::calibrate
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
    /// correlations, residuals far above the stated noise).
    pub warnings: Vec<String>,
    /// Whether the fit can be trusted: converged, with redundant data (degrees of freedom > 0),
    /// every free parameter identifiable and inside its bounds, and the residuals explained (residual scale, and RMS tip error over
    /// `sqrt(3) tip_sigma_m`, at most `max_residual_scale`). False comes with warnings that
    /// say why; `ctr-control calibrate` then exits with status 2.
    pub reliable: bool,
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
        if !self.reliable {
            let _ = writeln!(
                s,
                "# WARNING: this fit is NOT RELIABLE (see the warnings below): check before use."
            );
        }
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
            reliable: bool,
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
            reliable: self.reliable,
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

pub(super) fn fmt_mm(v: Option<f64>) -> String {
    match v {
        Some(v) => format!("{:.3} mm", v * 1e3),
        None => "-".to_string(),
    }
}
