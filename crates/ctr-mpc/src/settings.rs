//! Controller settings (`config/controllers/*.toml`), validated with errors that name the field.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::error::{Result, invalid, parse_toml, read_file};

/// How many SQP iterations a sample gets (the settings' `mode`, the run file's `mode` and
/// `ctr-control run --mode`, a clap `ValueEnum` with the `clap` feature).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[serde(rename_all = "kebab-case")]
pub enum SolveMode {
    /// Real-time iteration: one SQP iteration per sample, split into a preparation step
    /// (linearisation at the shifted plan, before the measurement) and a feedback step.
    Rti,
    /// Iterate to `step_tolerance` / `bc_tolerance_1_m`, to `max_iterations`, or to `deadline_s`.
    Converged,
}

/// Settings of the nonlinear MPC. Every field has a default (the values used in the project's
/// simulation study); TOML files may give any subset.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MpcSettings {
    /// Prediction horizon K (samples), 2..=50. Default 5 (the paper's).
    pub horizon: usize,
    /// Sample period Ts (s), in (0, 10]. Default 0.15 (the paper's).
    pub sample_time_s: f64,
    /// `rti` or `converged`. Default `converged`.
    pub mode: SolveMode,
    /// Diagonal of the tip-error weight W (1/m^2), each > 0. Default 1e6 each (1 mm error costs 1).
    pub tip_weight_1_m2: [f64; 3],
    /// Joint-step weight R of the translations (1/m^2), > 0. Default 1e3.
    pub translation_step_weight_1_m2: f64,
    /// Joint-step weight R of the rotations (1/rad^2), > 0. Default 0.1.
    pub rotation_step_weight_1_rad2: f64,
    /// Levenberg damping added to the Gauss-Newton Hessian's diagonal, >= 0. Default 1e-6.
    pub levenberg_damping: f64,
    /// SQP iterations per sample in `converged` mode, 1..=200. Default 20.
    pub max_iterations: usize,
    /// Convergence: max-norm of the SQP step (joint units and 1/m), > 0. Default 1e-9.
    pub step_tolerance: f64,
    /// Convergence: the QP's predicted decrease of the merit function is at most this fraction
    /// of the merit function, or a full step changed the objective by at most this fraction of
    /// it, in (0, 1). Default 1e-4.
    pub objective_tolerance: f64,
    /// Convergence: max-norm of the distal boundary conditions of the plan (1/m), > 0.
    /// Default 1e-9.
    pub bc_tolerance_1_m: f64,
    /// Time budget of one `converged` step (s), > 0; the iteration stops when the next one
    /// would not fit. Default 0.1.
    pub deadline_s: f64,
    /// l1 penalty of the elastic slacks on the boundary-condition rows and of the merit
    /// function, > 0; must exceed the rows' multipliers. Default 1e4.
    pub bc_penalty: f64,
    /// Backtracking l1-merit line search (true) or full SQP steps (false). Default true.
    pub line_search: bool,
    /// Beyond the paper: keep the plan's elastic stability measure
    /// `sign(det) * sigma_min(de/dpsi)` at or above this margin (dimensionless, >= 0; 0 turns
    /// it off). A soft constraint with the l1 penalty below. Default 0.
    pub stability_margin: f64,
    /// l1 penalty per unit of stability-margin shortfall, > 0. Default 1e3.
    pub stability_penalty: f64,
    /// Tolerance of the QP solver (Clarabel's gap and feasibility tolerances), in [1e-12, 1e-4].
    /// Default 1e-9.
    pub qp_tolerance: f64,
    /// Interior-point iterations of one QP, 5..=500. Default 100.
    pub qp_max_iterations: u32,
    /// Beyond the paper, in `rti` mode: the preparation also solves the next feedback's QP for the predicted
    /// measurement (the command that went out, the current disturbance, the reference one
    /// sample on) and keeps its active set factorised; the feedback then solves the QP of that
    /// active set for the real measurement and checks it against every row, falling back to
    /// the interior-point solve when a limit started or stopped binding. The same solution
    /// (to the QP's tolerance), with the interior-point work moved from the measurement's path
    /// to the preparation. (`converged` mode, whose feedback runs several QPs, always solves
    /// its first QP at the feedback.) Default true.
    pub predicted_feedback: bool,
    /// Beyond the paper, in `converged` mode without a stability margin: a full SQP step that
    /// the line search refuses gets a second-order correction first (one Newton step on each
    /// stage's base torsions from the trial plan, with the linearisation's `de/dpsi`), taken
    /// when it passes the Armijo test. Without it the Maratos effect (the boundary conditions'
    /// curvature raising the l1 penalty at the full step) cut every second step to 1/16 and
    /// the SQP crept: on the lab scenarios 67-76 % of lab-drives' samples and 14-20 % of
    /// lab-noise-0.3's ended at the iteration cap, 0-3 % with it. Off with a stability margin:
    /// there the converged plan drove snap-steps' seed-4 plant through its fold (3 snaps, 0
    /// without). Default true.
    pub second_order_correction: bool,
}

impl Default for MpcSettings {
    fn default() -> Self {
        MpcSettings {
            horizon: 5,
            sample_time_s: 0.15,
            mode: SolveMode::Converged,
            tip_weight_1_m2: [1e6; 3],
            translation_step_weight_1_m2: 1e3,
            rotation_step_weight_1_rad2: 0.1,
            levenberg_damping: 1e-6,
            max_iterations: 20,
            step_tolerance: 1e-9,
            objective_tolerance: 1e-4,
            bc_tolerance_1_m: 1e-9,
            deadline_s: 0.1,
            bc_penalty: 1e4,
            line_search: true,
            stability_margin: 0.0,
            stability_penalty: 1e3,
            qp_tolerance: 1e-9,
            qp_max_iterations: 100,
            predicted_feedback: true,
            second_order_correction: true,
        }
    }
}

fn positive(field: &str, v: f64) -> Result<()> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(invalid("mpc", field, v, "must be finite and > 0"))
    }
}

impl MpcSettings {
    /// Parses settings from TOML text and validates them.
    ///
    /// # Errors
    /// [`crate::MpcError::Parse`] with line, column and field, or the error of [`Self::validate`].
    pub fn from_toml_str(text: &str, source_name: &str) -> Result<Self> {
        let s: MpcSettings = parse_toml(text, source_name)?;
        s.validate()?;
        Ok(s)
    }

    /// Reads, parses and validates a settings file.
    ///
    /// # Errors
    /// [`crate::MpcError::Io`], or as [`Self::from_toml_str`].
    pub fn from_toml_file(path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref();
        Self::from_toml_str(&read_file(path)?, &path.display().to_string())
    }

    /// Checks every field against its allowed range.
    ///
    /// # Errors
    /// [`crate::MpcError::InvalidSetting`] naming the field, its value and the allowed range.
    pub fn validate(&self) -> Result<()> {
        if !(2..=50).contains(&self.horizon) {
            return Err(invalid("mpc", "horizon", self.horizon, "must be in 2..=50"));
        }
        if !(self.sample_time_s.is_finite()
            && self.sample_time_s > 0.0
            && self.sample_time_s <= 10.0)
        {
            return Err(invalid(
                "mpc",
                "sample_time_s",
                self.sample_time_s,
                "must be in (0, 10] s",
            ));
        }
        for (i, w) in self.tip_weight_1_m2.iter().enumerate() {
            positive(&format!("tip_weight_1_m2[{i}]"), *w)?;
        }
        positive(
            "translation_step_weight_1_m2",
            self.translation_step_weight_1_m2,
        )?;
        positive(
            "rotation_step_weight_1_rad2",
            self.rotation_step_weight_1_rad2,
        )?;
        if !(self.levenberg_damping.is_finite() && self.levenberg_damping >= 0.0) {
            return Err(invalid(
                "mpc",
                "levenberg_damping",
                self.levenberg_damping,
                "must be finite and >= 0",
            ));
        }
        if !(1..=200).contains(&self.max_iterations) {
            return Err(invalid(
                "mpc",
                "max_iterations",
                self.max_iterations,
                "must be in 1..=200",
            ));
        }
        positive("step_tolerance", self.step_tolerance)?;
        positive("bc_tolerance_1_m", self.bc_tolerance_1_m)?;
        if !(self.objective_tolerance > 0.0 && self.objective_tolerance < 1.0) {
            return Err(invalid(
                "mpc",
                "objective_tolerance",
                self.objective_tolerance,
                "must be in (0, 1)",
            ));
        }
        positive("deadline_s", self.deadline_s)?;
        positive("bc_penalty", self.bc_penalty)?;
        if !(self.stability_margin.is_finite() && self.stability_margin >= 0.0) {
            return Err(invalid(
                "mpc",
                "stability_margin",
                self.stability_margin,
                "must be finite and >= 0 (0 turns the constraint off)",
            ));
        }
        positive("stability_penalty", self.stability_penalty)?;
        if !(self.qp_tolerance >= 1e-12 && self.qp_tolerance <= 1e-4) {
            return Err(invalid(
                "mpc",
                "qp_tolerance",
                self.qp_tolerance,
                "must be in [1e-12, 1e-4]",
            ));
        }
        if !(5..=500).contains(&self.qp_max_iterations) {
            return Err(invalid(
                "mpc",
                "qp_max_iterations",
                self.qp_max_iterations,
                "must be in 5..=500",
            ));
        }
        Ok(())
    }
}

/// Which resolved-rate law a [`crate::JacobianController`] uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum JacobianLaw {
    /// Moore-Penrose pseudo-inverse of the tip Jacobian (the paper's eq. 19).
    PseudoInverse,
    /// Damped least squares: `(J^T J + Lambda^2 I)^-1 J^T`.
    DampedLeastSquares,
}

/// Settings of the resolved-rate baselines.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct JacobianSettings {
    /// Pseudo-inverse or damped least squares. Default pseudo-inverse.
    pub law: JacobianLaw,
    /// Sample period Ts (s), in (0, 10]. Default 0.15.
    pub sample_time_s: f64,
    /// Proportional gain Kp (1/s, times the identity), >= 0. Default 2 (the paper's).
    pub gain_1_s: f64,
    /// DLS damping Lambda, > 0, in the units of the Jacobian set by `length_unit_m`.
    /// Default 0.45 (the paper's).
    pub damping: f64,
    /// Unit of length (m) in which tip positions and tube translations enter the
    /// pseudo-inverse and the damping, in [1e-6, 1]. Default 1e-3: millimetres, the units in
    /// which the paper's Lambda = 0.45 and its "DLS tracks like the Jacobian controller" hold
    /// (in metres the lateral singular values of J are about 0.03 m/rad, so Lambda = 0.45
    /// would all but stop lateral motion). It also weights the pseudo-inverse's minimum-norm
    /// choice between translating and rotating the tubes.
    pub length_unit_m: f64,
}

impl Default for JacobianSettings {
    fn default() -> Self {
        JacobianSettings {
            law: JacobianLaw::PseudoInverse,
            sample_time_s: 0.15,
            gain_1_s: 2.0,
            damping: 0.45,
            length_unit_m: 1e-3,
        }
    }
}

impl JacobianSettings {
    /// The paper's damped-least-squares baseline (Lambda = 0.45, Kp = 2).
    pub fn dls() -> Self {
        JacobianSettings {
            law: JacobianLaw::DampedLeastSquares,
            ..Default::default()
        }
    }

    /// Parses settings from TOML text and validates them; fields the text leaves out take
    /// the values of [`JacobianSettings::default`].
    ///
    /// # Errors
    /// As [`JacobianSettings::from_toml_str_over`].
    pub fn from_toml_str(text: &str, source_name: &str) -> Result<Self> {
        Self::from_toml_str_over(text, source_name, &JacobianSettings::default())
    }

    /// Parses settings from TOML text over `base` (fields the text leaves out keep `base`'s
    /// values, e.g. over [`JacobianSettings::dls`]) and validates them.
    ///
    /// # Errors
    /// [`crate::MpcError::Parse`] with line, column and field (syntax, unknown field, wrong
    /// type), or the error of [`Self::validate`].
    pub fn from_toml_str_over(
        text: &str,
        source_name: &str,
        base: &JacobianSettings,
    ) -> Result<Self> {
        // syntax, unknown fields and types first, so that errors carry their line
        let _: JacobianSettings = parse_toml(text, source_name)?;
        let given: toml::Table = parse_toml(text, source_name)?;
        let internal = |e: &dyn std::fmt::Display| crate::MpcError::Parse {
            source_name: source_name.to_string(),
            message: e.to_string(),
        };
        let mut table = toml::Table::try_from(base).map_err(|e| internal(&e))?;
        table.extend(given);
        let s: JacobianSettings = table.try_into().map_err(|e| internal(&e))?;
        s.validate()?;
        Ok(s)
    }

    /// Reads, parses and validates a settings file over `base` (see
    /// [`JacobianSettings::from_toml_str_over`]).
    ///
    /// # Errors
    /// [`crate::MpcError::Io`], or as [`JacobianSettings::from_toml_str_over`].
    pub fn from_toml_file_over(path: impl AsRef<Path>, base: &JacobianSettings) -> Result<Self> {
        let path = path.as_ref();
        Self::from_toml_str_over(&read_file(path)?, &path.display().to_string(), base)
    }

    /// Checks every field against its allowed range.
    ///
    /// # Errors
    /// [`crate::MpcError::InvalidSetting`] naming the field.
    pub fn validate(&self) -> Result<()> {
        if !(self.sample_time_s.is_finite()
            && self.sample_time_s > 0.0
            && self.sample_time_s <= 10.0)
        {
            return Err(invalid(
                "jacobian",
                "sample_time_s",
                self.sample_time_s,
                "must be in (0, 10] s",
            ));
        }
        if !(self.gain_1_s.is_finite() && self.gain_1_s >= 0.0) {
            return Err(invalid(
                "jacobian",
                "gain_1_s",
                self.gain_1_s,
                "must be finite and >= 0",
            ));
        }
        if !(self.damping.is_finite() && self.damping > 0.0) {
            return Err(invalid(
                "jacobian",
                "damping",
                self.damping,
                "must be finite and > 0",
            ));
        }
        if !(self.length_unit_m >= 1e-6 && self.length_unit_m <= 1.0) {
            return Err(invalid(
                "jacobian",
                "length_unit_m",
                self.length_unit_m,
                "must be in [1e-6, 1] m",
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_valid_and_the_paper_values() {
        let s = MpcSettings::default();
        s.validate().unwrap();
        assert_eq!(s.horizon, 5);
        assert_eq!(s.sample_time_s, 0.15);
        let j = JacobianSettings::dls();
        j.validate().unwrap();
        assert_eq!(j.damping, 0.45);
        assert_eq!(j.gain_1_s, 2.0);
    }

    #[test]
    fn jacobian_settings_from_toml_over_a_base() {
        let s = JacobianSettings::from_toml_str("gain_1_s = 3.0\n", "<t>").unwrap();
        assert_eq!(s.law, JacobianLaw::PseudoInverse);
        assert_eq!(s.gain_1_s, 3.0);
        let s = JacobianSettings::from_toml_str_over(
            "gain_1_s = 3.0\n",
            "<t>",
            &JacobianSettings::dls(),
        )
        .unwrap();
        assert_eq!(s.law, JacobianLaw::DampedLeastSquares);
        assert_eq!((s.gain_1_s, s.damping), (3.0, 0.45));
        let s = JacobianSettings::from_toml_str_over(
            "law = \"pseudo-inverse\"\n",
            "<t>",
            &JacobianSettings::dls(),
        )
        .unwrap();
        assert_eq!(s.law, JacobianLaw::PseudoInverse);
        let e = JacobianSettings::from_toml_str("\ngain = 1\n", "<t>")
            .unwrap_err()
            .to_string();
        assert!(e.contains("line 2") && e.contains("gain"), "{e}");
        let e = JacobianSettings::from_toml_str("damping = -1.0\n", "<t>")
            .unwrap_err()
            .to_string();
        assert!(e.contains("damping") && e.contains("> 0"), "{e}");
        let e =
            JacobianSettings::from_toml_file_over("/nonexistent/j.toml", &JacobianSettings::dls())
                .unwrap_err()
                .to_string();
        assert!(e.contains("/nonexistent/j.toml"), "{e}");
    }

    #[test]
    fn errors_name_the_field_and_the_range() {
        let e = MpcSettings::from_toml_str("horizon = 1\n", "<t>")
            .unwrap_err()
            .to_string();
        assert!(e.contains("horizon") && e.contains("2..=50"), "{e}");
        let e = MpcSettings::from_toml_str("tip_weight_1_m2 = [1.0, -1.0, 1.0]\n", "<t>")
            .unwrap_err()
            .to_string();
        assert!(e.contains("tip_weight_1_m2[1]"), "{e}");
        let e = MpcSettings::from_toml_str("mode = \"fast\"\n", "<t>")
            .unwrap_err()
            .to_string();
        assert!(e.contains("line 1") && e.contains("mode"), "{e}");
        let e = MpcSettings::from_toml_str("horizonn = 3\n", "<t>")
            .unwrap_err()
            .to_string();
        assert!(e.contains("horizonn"), "{e}");
    }
}
