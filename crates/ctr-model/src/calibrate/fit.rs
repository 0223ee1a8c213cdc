//! The fit driver: the residuals and Jacobian at given values ([`linearize`]) and the bounded
//! Levenberg-Marquardt fit with the equilibrium-branch selection ([`calibrate`]).

use nalgebra::{DMatrix, DVector, Rotation3};

use super::data::CalibrationData;
use super::lm;
use super::model;
use super::report::{Calibration, CalibrationStatus, ConfigurationResidual, fmt_mm};
use super::settings::{CalibrationSettings, resolve};
use super::stats::statistics;
use crate::error::{ModelError, Result};
use crate::robot::Robot;

/// What to try when a fit does not explain the data (the end of its warnings).
const POOR_FIT_ADVICE: &str = ": parameters left fixed are off (free more of them: the \
     default free set is E of tubes 2..N, G and curvature of every tube), the data are in \
     another frame or unit (free base_position_*/base_rotation_*, check that coordinates are \
     in metres), or tip_sigma_m/backbone_sigma_m understate the noise";

fn rms_of(d: &[f64]) -> Option<f64> {
    (!d.is_empty()).then(|| (d.iter().map(|v| v * v).sum::<f64>() / d.len() as f64).sqrt())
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

    let status = calibration_status(out.status);
    let mut warnings = st.warnings;
    match status {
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
    let rms_tip_error_m = rms(tip_sq, &fin);
    let limit = settings.max_residual_scale;
    let mut explained = true;
    if st.residual_scale > limit {
        explained = false;
        warnings.push(format!(
            "the model does not explain the data: the weighted residuals are {:.2} times the \
             stated measurement noise (residual scale; about 1 when the model fits and the \
             sigmas match the noise; max_residual_scale = {limit}){}",
            st.residual_scale, POOR_FIT_ADVICE
        ));
    }
    if let Some(tip) = rms_tip_error_m {
        let expected = 3f64.sqrt() * settings.tip_sigma_m;
        if tip > limit * expected {
            explained = false;
            warnings.push(format!(
                "the fitted tips are {} from the measured ones (RMS), {:.1} times the {} \
                 expected from tip_sigma_m = {} m{}",
                fmt_mm(Some(tip)),
                tip / expected,
                fmt_mm(Some(expected)),
                settings.tip_sigma_m,
                POOR_FIT_ADVICE
            ));
        }
    }
    // without redundancy (dof 0) the residual scale is NaN: nothing says the data are explained
    let redundant = st.dof > 0 && st.residual_scale.is_finite();
    let reliable = status == CalibrationStatus::Converged
        && redundant
        && st.identifiability.is_full_rank()
        && !st.parameters.iter().any(|p| p.at_bound)
        && explained;
    Ok(Calibration {
        status,
        iterations: out.iterations,
        evaluations: out.evaluations,
        parameters: st.parameters,
        base_position_m: [pos.x, pos.y, pos.z],
        base_rotation_rad: [base_rotation.x, base_rotation.y, base_rotation.z],
        residuals,
        rms_tip_error_m,
        initial_rms_tip_error_m: rms(tip_sq, &initial),
        rms_backbone_m: rms(bb_sq, &fin),
        initial_rms_backbone_m: rms(bb_sq, &initial),
        residual_scale: st.residual_scale,
        degrees_of_freedom: st.dof,
        identifiability: st.identifiability,
        warnings,
        reliable,
        rejected_rows: data.rejected.clone(),
        config,
    })
}

/// How the Levenberg-Marquardt iterations ended, as the calibration reports it.
fn calibration_status(status: lm::LmStatus) -> CalibrationStatus {
    match status {
        lm::LmStatus::Converged => CalibrationStatus::Converged,
        lm::LmStatus::Stalled => CalibrationStatus::Stalled,
        lm::LmStatus::MaxIterations => CalibrationStatus::MaxIterations,
    }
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
