//! Model calibration (`ctr_model::calibrate`): `Robot.calibrate`, its result
//! `ctr.Calibration`, and `ctr.simulate_calibration_data` (synthetic measurements).
//!
//! Data come as the CSV file of `ctr-control calibrate` or as arrays: a mapping with `q`
//! (M, 2N), optional `tip` (M, 3), `backbone` (M, P, 3) or a list of M arrays (P_j, 3),
//! `force` (M, 3) (N, robot frame; zero rows mean no force) and `labels` (M strings).

use std::path::PathBuf;
use std::sync::Arc;

use ctr_model::calibrate::{
    BaseFrameConfig, Calibration as RustCalibration, CalibrationData, CalibrationSettings,
    FreeParameter, Measurement, SimulationOptions, simulate,
};
use ctr_model::{ModelError, Robot};
use numpy::PyArrayDyn;
use pyo3::exceptions::{PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList, PyMapping, PyString};
use pythonize::{depythonize, pythonize};
use rand::SeedableRng;
use rand_distr::{Distribution, StandardNormal};

use crate::control::{SettingsArg, settings_arg};
use crate::convert::{self, Dim, out, rows};
use crate::errors::{Error, at_row};
use crate::model::{Model, PyRobot};

/// Keys of a data mapping.
const DATA_KEYS: [&str; 5] = ["q", "tip", "backbone", "force", "labels"];

fn parse_error(what: &str, e: impl std::fmt::Display) -> Error {
    Error::Model(ModelError::Parse {
        what: "calibration settings",
        source_name: what.to_string(),
        message: e.to_string(),
    })
}

/// Calibration settings from a `settings` argument (not yet validated: `calibrate` does).
fn settings_of(obj: Option<&Bound<'_, PyAny>>) -> PyResult<CalibrationSettings> {
    Ok(match settings_arg(obj, "settings")? {
        SettingsArg::Default => CalibrationSettings::default(),
        SettingsArg::Path(p) => CalibrationSettings::from_toml_file(&p).map_err(Error::from)?,
        SettingsArg::Dict(d) => convert::from_python(&d).map_err(|e| parse_error("<dict>", e))?,
    })
}

/// One entry of `free`: `"youngs_modulus[2]"`, `"base_position_x"` or a dict of
/// `FreeParameter` fields.
fn free_entry(k: usize, obj: &Bound<'_, PyAny>) -> PyResult<FreeParameter> {
    let what = format!("free[{k}]");
    if obj.cast::<PyString>().is_ok() {
        let s: String = obj.extract()?;
        let s = s.trim();
        let (name, tube) = match s.split_once('[') {
            None => (s, None),
            Some((name, rest)) => {
                let t = rest
                    .strip_suffix(']')
                    .and_then(|t| t.trim().parse::<usize>().ok())
                    .ok_or_else(|| {
                        PyValueError::new_err(format!(
                            "`{what}`: expected `parameter[tube]` with a 1-based tube number, \
                             got {s:?}"
                        ))
                    })?;
                (name.trim(), Some(t))
            }
        };
        let parameter = depythonize(&PyString::new(obj.py(), name))
            .map_err(|e| parse_error(&what, format!("{name:?}: {e}")))?;
        return Ok(FreeParameter {
            parameter,
            tube,
            min: None,
            max: None,
        });
    }
    if obj.cast::<PyMapping>().is_ok() {
        return Ok(convert::from_python(obj).map_err(|e| parse_error(&what, e))?);
    }
    Err(PyTypeError::new_err(format!(
        "`{what}`: expected a name such as \"youngs_modulus[2]\" or a dict with `parameter`, \
         `tube`, `min`, `max`, got {}",
        obj.get_type().name()?
    )))
}

fn free_of(obj: &Bound<'_, PyAny>) -> PyResult<Vec<FreeParameter>> {
    if obj.cast::<PyString>().is_ok() || obj.cast::<PyMapping>().is_ok() {
        return Err(PyTypeError::new_err(
            "`free`: expected a list of parameters (names such as \"curvature[1]\" or dicts)",
        ));
    }
    obj.try_iter()
        .map_err(|_| PyTypeError::new_err("`free`: expected a list of parameters"))?
        .enumerate()
        .map(|(k, item)| free_entry(k, &item?))
        .collect()
}

/// Errors with `NotFiniteError` naming the argument and the row for a NaN or infinity.
fn finite(argument: &'static str, row: usize, v: &[f64]) -> crate::errors::Result<()> {
    match v.iter().position(|x| !x.is_finite()) {
        None => Ok(()),
        Some(index) => Err(Error::Row(
            row,
            ModelError::NotFinite {
                argument,
                index,
                value: v[index],
            },
        )),
    }
}

/// Measurements from a data mapping, checked row by row (errors name the argument and row).
fn measurements_of(robot: &Robot, d: &Bound<'_, PyAny>) -> PyResult<Vec<Measurement>> {
    let d = d.cast::<PyMapping>()?;
    for key in d.keys()?.iter() {
        let k: String = key.extract().map_err(|_| {
            PyTypeError::new_err("`data`: keys must be str (q, tip, backbone, force, labels)")
        })?;
        if !DATA_KEYS.contains(&k.as_str()) {
            return Err(PyValueError::new_err(format!(
                "`data`: unknown key {k:?} (expected {})",
                DATA_KEYS.join(", ")
            )));
        }
    }
    let get = |k: &str| -> PyResult<Option<Bound<'_, PyAny>>> {
        if d.contains(k)? {
            let v = d.get_item(k)?;
            Ok((!v.is_none()).then_some(v))
        } else {
            Ok(None)
        }
    };
    let n = robot.n_tubes();
    let nj = 2 * n;
    let Some(q) = get("q")? else {
        return Err(PyValueError::new_err("`data`: needs `q` (M, 2N) joints"));
    };
    let (q, m) = rows(&q, "data['q']", nj)?;
    let fixed = |k: &str, name: &str| -> PyResult<Option<Vec<f64>>> {
        get(k)?
            .map(|o| convert::array(&o, name, &[&[Dim::Fixed(m), Dim::Fixed(3)]]).map(|a| a.data))
            .transpose()
    };
    let tip = fixed("tip", "data['tip']")?;
    let force = fixed("force", "data['force']")?;
    let backbone: Option<Vec<Vec<[f64; 3]>>> = match get("backbone")? {
        None => None,
        Some(b) => {
            let as_array = convert::array(
                &b,
                "data['backbone']",
                &[&[Dim::Fixed(m), Dim::Any("P"), Dim::Fixed(3)]],
            );
            match as_array {
                Ok(a) => {
                    let p = a.shape[1];
                    Some(
                        (0..m)
                            .map(|j| {
                                (0..p)
                                    .map(|k| {
                                        let i = 3 * (j * p + k);
                                        [a.data[i], a.data[i + 1], a.data[i + 2]]
                                    })
                                    .collect()
                            })
                            .collect(),
                    )
                }
                // a ragged list: one (P_j, 3) array per configuration
                Err(_)
                    if b.cast::<PyList>().is_ok() || b.cast::<pyo3::types::PyTuple>().is_ok() =>
                {
                    let items: Vec<Bound<'_, PyAny>> = b.try_iter()?.collect::<PyResult<_>>()?;
                    if items.len() != m {
                        return Err(PyValueError::new_err(format!(
                            "`data['backbone']`: expected {m} arrays of shape (P_j, 3), one per \
                             configuration, got {}",
                            items.len()
                        )));
                    }
                    let mut all = Vec::with_capacity(m);
                    for (j, it) in items.iter().enumerate() {
                        let name = format!("data['backbone'][{j}]");
                        let a = convert::array(it, &name, &[&[Dim::Any("P_j"), Dim::Fixed(3)]])?;
                        all.push(a.data.chunks(3).map(|c| [c[0], c[1], c[2]]).collect());
                    }
                    Some(all)
                }
                Err(e) => return Err(e),
            }
        }
    };
    let labels: Option<Vec<String>> = match get("labels")? {
        None => None,
        Some(l) => {
            let l: Vec<String> = l
                .extract()
                .map_err(|_| PyTypeError::new_err(format!("`data['labels']`: expected {m} str")))?;
            if l.len() != m {
                return Err(PyValueError::new_err(format!(
                    "`data['labels']`: expected {m} labels, got {}",
                    l.len()
                )));
            }
            Some(l)
        }
    };
    let mut out = Vec::with_capacity(m);
    for j in 0..m {
        let qj = q[j * nj..(j + 1) * nj].to_vec();
        finite("q", j, &qj)?;
        robot.check_joints(&qj).map_err(at_row(j))?;
        let tip_j = tip.as_ref().map(|t| [t[3 * j], t[3 * j + 1], t[3 * j + 2]]);
        if let Some(t) = &tip_j {
            finite("tip", j, t)?;
        }
        let force_j = force
            .as_ref()
            .map(|f| [f[3 * j], f[3 * j + 1], f[3 * j + 2]]);
        if let Some(f) = &force_j {
            finite("force", j, f)?;
        }
        let bb = backbone.as_ref().map(|b| b[j].clone()).unwrap_or_default();
        for p in &bb {
            finite("backbone", j, p)?;
        }
        if tip_j.is_none() && bb.is_empty() {
            return Err(PyValueError::new_err(format!(
                "`data`: row {j} has no measured point (give `tip` or backbone points)"
            )));
        }
        out.push(Measurement {
            label: labels
                .as_ref()
                .map(|l| l[j].clone())
                .unwrap_or_else(|| format!("row {j}")),
            line: 0,
            q: qj,
            force: force_j.filter(|f| f.iter().any(|v| *v != 0.0)),
            tip: tip_j,
            backbone: bb,
        });
    }
    Ok(out)
}

/// `Robot.calibrate`: see the method's documentation in `model.rs`.
pub fn calibrate(
    py: Python<'_>,
    model: &Arc<Model>,
    data: &Bound<'_, PyAny>,
    free: Option<&Bound<'_, PyAny>>,
    settings: Option<&Bound<'_, PyAny>>,
    skip_bad_rows: bool,
) -> PyResult<Calibration> {
    let mut s = settings_of(settings)?;
    if let Some(f) = free.filter(|o| !o.is_none()) {
        s.free = Some(free_of(f)?);
    }
    let robot = &model.robot;
    let data = if data.cast::<PyMapping>().is_ok() {
        if skip_bad_rows {
            return Err(PyValueError::new_err(
                "`skip_bad_rows`: only for data read from a CSV file",
            ));
        }
        CalibrationData::new(robot, measurements_of(robot, data)?).map_err(Error::from)?
    } else if let Ok(path) = data.extract::<PathBuf>() {
        py.detach(|| CalibrationData::from_csv_file(robot, &path, skip_bad_rows))
            .map_err(Error::from)?
    } else {
        return Err(PyTypeError::new_err(format!(
            "`data`: expected a CSV path or a dict with `q` (M, 2N), `tip` (M, 3), optional \
             `backbone`, `force`, `labels`; got {}",
            data.get_type().name()?
        )));
    };
    let cal = py
        .detach(|| ctr_model::calibrate(robot, &data, &s))
        .map_err(Error::from)?;
    let calibrated = Robot::new(cal.config.clone()).map_err(Error::from)?;
    // each warning of a fit that is not reliable reaches the user as a Python warning
    if !cal.reliable {
        let category = py.import("ctr._errors")?.getattr("CalibrationWarning")?;
        for w in &cal.warnings {
            let text = std::ffi::CString::new(format!("calibration not reliable: {w}"))
                .unwrap_or_else(|_| c"calibration not reliable".into());
            PyErr::warn(py, &category, &text, 1)?;
        }
    }
    Ok(Calibration {
        robot: Arc::new(Model {
            robot: calibrated,
            settings: model.settings,
        }),
        cal,
    })
}

/// Synthetic calibration data (`ctr_model::calibrate::simulate`): the stable equilibria of
/// `truth` at the configurations `q` (M, 2N), with optional tip forces `force` (M, 3) (N,
/// robot frame), seen from the measurement frame `base_frame` (a dict with `position_m`,
/// `rotation_rad`), with Gaussian noise of `tip_noise_m` on each tip coordinate and
/// `backbone_noise_m` on each of `backbone_points` points per configuration (evenly spread
/// along the arc length), drawn reproducibly from `seed`. Returns the data mapping that
/// `Robot.calibrate` takes (`q`, `tip`, `backbone` (M, P, 3), `force`, `labels`).
#[pyfunction]
#[pyo3(signature = (truth, q, force=None, tip_noise_m=2e-4, backbone_points=0, backbone_noise_m=5e-4, base_frame=None, seed=0))]
#[allow(clippy::too_many_arguments)]
pub fn simulate_calibration_data<'py>(
    py: Python<'py>,
    truth: &Bound<'py, PyRobot>,
    q: &Bound<'py, PyAny>,
    force: Option<&Bound<'py, PyAny>>,
    tip_noise_m: f64,
    #[pyo3(from_py_with = convert::int_arg::backbone_points)] backbone_points: usize,
    backbone_noise_m: f64,
    base_frame: Option<&Bound<'py, PyAny>>,
    #[pyo3(from_py_with = convert::int_arg::seed)] seed: u64,
) -> PyResult<Bound<'py, PyDict>> {
    for (name, v) in [
        ("tip_noise_m", tip_noise_m),
        ("backbone_noise_m", backbone_noise_m),
    ] {
        if !(v.is_finite() && v >= 0.0) {
            return Err(PyValueError::new_err(format!(
                "`{name}`: expected a finite value >= 0 (m), got {v}"
            )));
        }
    }
    if backbone_points > 10_000 {
        return Err(PyValueError::new_err(format!(
            "`backbone_points`: expected at most 10000 per configuration, got {backbone_points}"
        )));
    }
    let model = truth.get().model.clone();
    let nj = model.robot.n_joints();
    let (q, m) = rows(q, "q", nj)?;
    let force = force
        .filter(|o| !o.is_none())
        .map(|f| convert::array(f, "force", &[&[Dim::Fixed(m), Dim::Fixed(3)]]))
        .transpose()?
        .map(|a| a.data);
    let mut configs = Vec::with_capacity(m);
    for j in 0..m {
        let qj = q[j * nj..(j + 1) * nj].to_vec();
        finite("q", j, &qj)?;
        let fj = match &force {
            Some(f) => {
                let v = [f[3 * j], f[3 * j + 1], f[3 * j + 2]];
                finite("force", j, &v)?;
                v.iter().any(|x| *x != 0.0).then_some(v)
            }
            None => None,
        };
        configs.push((qj, fj));
    }
    let base_frame: BaseFrameConfig = match base_frame.filter(|o| !o.is_none()) {
        Some(b) => convert::from_python(b).map_err(|e| parse_error("base_frame <dict>", e))?,
        None => BaseFrameConfig::default(),
    };
    let options = SimulationOptions {
        tip_noise_m,
        backbone_points,
        backbone_noise_m,
        base_frame,
        model: model.settings,
    };
    let data = py
        .detach(|| {
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
            simulate(&model.robot, &configs, &options, || {
                StandardNormal.sample(&mut rng)
            })
        })
        .map_err(Error::from)?;
    let d = PyDict::new(py);
    let ms = &data.measurements;
    d.set_item(
        "q",
        out(py, &[m, nj], ms.iter().flat_map(|x| x.q.clone()).collect())?,
    )?;
    let tips = ms
        .iter()
        .flat_map(|x| x.tip.unwrap_or([f64::NAN; 3]))
        .collect();
    d.set_item("tip", out(py, &[m, 3], tips)?)?;
    let bb = ms
        .iter()
        .flat_map(|x| x.backbone.iter().flatten().copied().collect::<Vec<_>>())
        .collect();
    d.set_item("backbone", out(py, &[m, backbone_points, 3], bb)?)?;
    if force.is_some() {
        let f = ms
            .iter()
            .flat_map(|x| x.force.unwrap_or([0.0; 3]))
            .collect();
        d.set_item("force", out(py, &[m, 3], f)?)?;
    } else {
        d.set_item("force", py.None())?;
    }
    let labels: Vec<String> = ms.iter().map(|x| x.label.clone()).collect();
    d.set_item("labels", labels)?;
    Ok(d)
}

fn opt_nan(v: Option<f64>) -> f64 {
    v.unwrap_or(f64::NAN)
}

/// The result of `Robot.calibrate` (`ctr_model::Calibration`): fitted parameters with their
/// standard errors and confidence intervals, per-configuration residuals, the identifiability
/// analysis and warnings, and the calibrated robot. Arrays follow the order of the free
/// parameters (`names`) or of the configurations.
#[pyclass(frozen, module = "ctr._ctr", name = "Calibration")]
pub struct Calibration {
    cal: RustCalibration,
    robot: Arc<Model>,
}

#[pymethods]
impl Calibration {
    /// `converged`, `stalled` or `max_iterations`.
    #[getter]
    fn status(&self) -> &'static str {
        self.cal.status.as_str()
    }

    /// Levenberg-Marquardt iterations.
    #[getter]
    fn iterations(&self) -> usize {
        self.cal.iterations
    }

    /// Model evaluations.
    #[getter]
    fn evaluations(&self) -> usize {
        self.cal.evaluations
    }

    /// The free parameters' names (`youngs_modulus[2]`, `base_position_x`, ...).
    #[getter]
    fn names(&self) -> Vec<String> {
        self.cal.parameters.iter().map(|p| p.name.clone()).collect()
    }

    /// Fitted values (P,), SI units (Pa, 1/m, m, rad).
    #[getter]
    fn values<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
        let v = self.cal.parameters.iter().map(|p| p.value).collect();
        out(py, &[self.cal.parameters.len()], v)
    }

    /// Initial (nominal) values (P,).
    #[getter]
    fn initial<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
        let v = self.cal.parameters.iter().map(|p| p.initial).collect();
        out(py, &[self.cal.parameters.len()], v)
    }

    /// Standard errors (P,); NaN where a parameter is not identifiable, at a bound, or the
    /// data have no redundancy.
    #[getter]
    fn standard_errors<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
        let v = self
            .cal
            .parameters
            .iter()
            .map(|p| opt_nan(p.standard_error))
            .collect();
        out(py, &[self.cal.parameters.len()], v)
    }

    /// Confidence intervals (P, 2) at the settings' `confidence_level`; NaN as for
    /// `standard_errors`.
    #[getter]
    fn confidence_intervals<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
        let v = self
            .cal
            .parameters
            .iter()
            .flat_map(|p| p.confidence_interval.unwrap_or([f64::NAN; 2]))
            .collect();
        out(py, &[self.cal.parameters.len(), 2], v)
    }

    /// Per parameter: identifiable from the data (P,).
    #[getter]
    fn identifiable<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArrayDyn<bool>>> {
        let v = self.cal.parameters.iter().map(|p| p.identifiable).collect();
        out(py, &[self.cal.parameters.len()], v)
    }

    /// Per parameter: the fit ended at a bound (P,).
    #[getter]
    fn at_bound<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArrayDyn<bool>>> {
        let v = self.cal.parameters.iter().map(|p| p.at_bound).collect();
        out(py, &[self.cal.parameters.len()], v)
    }

    /// The fitted parameters as dicts (`parameter`, `tube`, `name`, `unit`, `initial`,
    /// `value`, `bounds`, `standard_error`, `confidence_interval`, `at_bound`,
    /// `identifiable`).
    #[getter]
    fn parameters<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        Ok(pythonize(py, &self.cal.parameters)?)
    }

    /// Per-configuration residuals as dicts (`label`, `line` (0 for data given as arrays),
    /// `tip_error_m`, `initial_tip_error_m`, `backbone_rms_m`, `initial_backbone_rms_m`,
    /// `backbone_max_m`, `stability`, `used`), in the order of the data.
    #[getter]
    fn residuals<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        Ok(pythonize(py, &self.cal.residuals)?)
    }

    /// Fitted tip error per configuration (M,), m; NaN without a measured tip.
    #[getter]
    fn tip_errors<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
        let v = self
            .cal
            .residuals
            .iter()
            .map(|r| opt_nan(r.tip_error_m))
            .collect();
        out(py, &[self.cal.residuals.len()], v)
    }

    /// Tip error per configuration with the nominal parameters (M,), m.
    #[getter]
    fn initial_tip_errors<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
        let v = self
            .cal
            .residuals
            .iter()
            .map(|r| opt_nan(r.initial_tip_error_m))
            .collect();
        out(py, &[self.cal.residuals.len()], v)
    }

    /// RMS tip error, fitted (m), or None without tips.
    #[getter]
    fn rms_tip_error_m(&self) -> Option<f64> {
        self.cal.rms_tip_error_m
    }

    /// RMS tip error with the nominal parameters (m).
    #[getter]
    fn initial_rms_tip_error_m(&self) -> Option<f64> {
        self.cal.initial_rms_tip_error_m
    }

    /// RMS point-to-curve distance of the backbone points, fitted (m), or None.
    #[getter]
    fn rms_backbone_m(&self) -> Option<f64> {
        self.cal.rms_backbone_m
    }

    /// The same with the nominal parameters (m).
    #[getter]
    fn initial_rms_backbone_m(&self) -> Option<f64> {
        self.cal.initial_rms_backbone_m
    }

    /// Residual scale `sqrt(|r|^2 / dof)` of the weighted residuals.
    #[getter]
    fn residual_scale(&self) -> f64 {
        self.cal.residual_scale
    }

    /// Degrees of freedom of the fit.
    #[getter]
    fn degrees_of_freedom(&self) -> usize {
        self.cal.degrees_of_freedom
    }

    /// The identifiability analysis as a dict (`rank`, `n_parameters`,
    /// `relative_singular_values`, `null_directions`).
    #[getter]
    fn identifiability<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        Ok(pythonize(py, &self.cal.identifiability)?)
    }

    /// True when every parameter not at a bound is identifiable.
    #[getter]
    fn is_identifiable(&self) -> bool {
        self.cal.identifiability.is_full_rank()
    }

    /// Whether the fit can be trusted: converged, every free parameter identifiable and inside
    /// its bounds, and the residuals explained (residual scale, and RMS tip error over
    /// `sqrt(3) tip_sigma_m`, at most the settings' `max_residual_scale`, default 2). When
    /// False, `Robot.calibrate` issues each of `warnings` as a `ctr.CalibrationWarning`.
    #[getter]
    fn reliable(&self) -> bool {
        self.cal.reliable
    }

    /// Warnings for a person to read (not identifiable, at bounds, not converged, outliers,
    /// residuals far above the stated noise).
    #[getter]
    fn warnings(&self) -> Vec<String> {
        self.cal.warnings.clone()
    }

    /// Rows of a CSV file left out with `skip_bad_rows` (dicts with `line`, `reason`).
    #[getter]
    fn rejected_rows<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        Ok(pythonize(py, &self.cal.rejected_rows)?)
    }

    /// Fitted entry point of the robot in the measurement frame (3,), m.
    #[getter]
    fn base_position_m<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
        out(py, &[3], self.cal.base_position_m.to_vec())
    }

    /// Fitted orientation of the robot frame in the measurement frame, rotation vector (3,),
    /// rad.
    #[getter]
    fn base_rotation_rad<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
        out(py, &[3], self.cal.base_rotation_rad.to_vec())
    }

    /// The calibrated robot (with the model settings of the robot that was calibrated).
    #[getter]
    fn robot(&self) -> PyRobot {
        PyRobot {
            model: self.robot.clone(),
        }
    }

    /// The calibrated description as TOML, headed by comments that summarise the fit (loads
    /// with `Robot.from_toml_str`).
    fn robot_toml(&self) -> String {
        self.cal.robot_toml()
    }

    /// The whole result as TOML (the report of `ctr-control calibrate`).
    fn report_toml(&self) -> String {
        self.cal.report_toml()
    }

    /// Writes `robot_toml()` to `path` (the calibrated robot for the controller).
    fn write_toml(&self, path: PathBuf) -> PyResult<()> {
        std::fs::write(&path, self.cal.robot_toml()).map_err(|e| {
            Error::Mpc(ctr_mpc::MpcError::Output {
                path: path.display().to_string(),
                message: e.to_string(),
            })
        })?;
        Ok(())
    }

    fn __repr__(&self) -> String {
        format!(
            "Calibration(status={:?}, reliable={}, parameters={}, rms_tip_error_m={}, \
             warnings={})",
            self.cal.status.as_str(),
            if self.cal.reliable { "True" } else { "False" },
            self.cal.parameters.len(),
            // Python's spelling of an absent value, not Rust's `Some(..)`/`None`
            self.cal
                .rms_tip_error_m
                .map_or_else(|| "None".to_string(), |v| format!("{v:?}")),
            self.cal.warnings.len()
        )
    }
}
