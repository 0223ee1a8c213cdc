//! `ctr.simulate`: the closed-loop simulator of `ctr_mpc` (a controller steering the perturbed
//! plant of a scenario), its result `ctr.SimResult` (time series as numpy arrays, the summary
//! metrics as a dict), and `ctr.read_scenario`.
//!
//! The scenario and controller choices mirror `ctr-control sim`: the same scenario, seed,
//! controller and horizon give the same run.

use std::path::{Path, PathBuf};

use ctr_mpc::{
    ControllerKind, ControllerName, DEFAULT_STABILITY_MARGIN, MpcError, Scenario, ScenarioConfig,
    SimResult as RustSim, simulate,
};
use numpy::PyArrayDyn;
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::{PyMapping, PyTuple};
use pythonize::pythonize;

use crate::control::over;
use crate::convert::{self, out};
use crate::errors::Error;

/// Reads a scenario (a TOML path, resolved against its folder) or takes a dict (resolved
/// against `base_dir`), with the seed overridden.
fn load(
    scenario: &Bound<'_, PyAny>,
    seed: Option<u64>,
    base_dir: Option<PathBuf>,
) -> PyResult<(ScenarioConfig, PathBuf)> {
    if scenario.cast::<PyMapping>().is_ok() {
        let mut cfg: ScenarioConfig = convert::from_python(scenario).map_err(|message| {
            Error::Mpc(MpcError::Parse {
                source_name: "scenario <dict>".to_string(),
                message,
            })
        })?;
        if let Some(s) = seed {
            cfg.plant.seed = s;
        }
        return Ok((cfg, base_dir.unwrap_or_else(|| PathBuf::from("."))));
    }
    let Ok(path) = scenario.extract::<PathBuf>() else {
        return Err(pyo3::exceptions::PyTypeError::new_err(format!(
            "`scenario`: expected a scenario TOML path or a dict of its fields, got {}",
            scenario.get_type().name()?
        )));
    };
    if base_dir.is_some() {
        return Err(PyValueError::new_err(
            "`base_dir`: only for a scenario given as a dict (a file's paths are relative to \
             its folder)",
        ));
    }
    let sc = Scenario::from_file(&path).map_err(Error::from)?;
    let mut cfg = sc.config;
    if let Some(s) = seed {
        cfg.plant.seed = s;
    }
    let dir = path.parent().map(Path::to_path_buf).unwrap_or_default();
    Ok((cfg, dir))
}

fn controller_kind(name: &str, horizon: usize, margin: Option<f64>) -> PyResult<ControllerKind> {
    let margin = margin.unwrap_or(DEFAULT_STABILITY_MARGIN);
    if !(margin.is_finite() && margin > 0.0) {
        return Err(PyValueError::new_err(format!(
            "`stability_margin`: expected a finite value > 0, got {margin}"
        )));
    }
    let which: ControllerName = name.parse().map_err(|_| {
        PyValueError::new_err(format!(
            "`controller`: expected {}, got {name:?}",
            ControllerName::expected()
        ))
    })?;
    Ok(which.kind(horizon, margin))
}

/// Simulates `controller` steering the scenario's perturbed plant along its trajectory (as
/// `ctr-control sim SCENARIO --controller C [--horizon K] [--seed S]`).
///
/// `scenario`: a scenario TOML path (`config/scenarios/*.toml`) or a dict of its fields
/// (relative paths in it against `base_dir`, default the working directory). `controller`:
/// `mpc`, `mpc-stable` (with `stability_margin`, default 0.3), `jacobian` or `dls`. `horizon`
/// overrides the NMPC horizon, `seed` the plant's seed, `mpc_settings` (a dict) any NMPC
/// settings of the scenario, and `realtime` the scenario's `realtime` (true: the converged NMPC
/// stops at its wall-clock `deadline_s` as on the robot PC, so results depend on the machine;
/// false, the scenarios' default: deterministic, steps slower than the sample period counted in
/// `summary["overruns"]`). Runs without the GIL.
#[pyfunction(name = "simulate")]
#[pyo3(signature = (scenario, controller="mpc", horizon=None, seed=None, stability_margin=None, mpc_settings=None, base_dir=None, realtime=None))]
#[allow(clippy::too_many_arguments)]
pub fn simulate_py(
    py: Python<'_>,
    scenario: &Bound<'_, PyAny>,
    controller: &str,
    #[pyo3(from_py_with = convert::int_arg::horizon_opt)] horizon: Option<usize>,
    #[pyo3(from_py_with = convert::int_arg::seed_opt)] seed: Option<u64>,
    stability_margin: Option<f64>,
    mpc_settings: Option<&Bound<'_, PyAny>>,
    base_dir: Option<PathBuf>,
    realtime: Option<bool>,
) -> PyResult<SimResult> {
    let (mut cfg, dir) = load(scenario, seed, base_dir)?;
    if let Some(r) = realtime {
        cfg.realtime = r;
    }
    let mut sc = py
        .detach(|| Scenario::from_config(cfg, &dir))
        .map_err(Error::from)?;
    if let Some(d) = mpc_settings.filter(|o| !o.is_none()) {
        if d.cast::<PyMapping>().is_err() {
            return Err(pyo3::exceptions::PyTypeError::new_err(format!(
                "`mpc_settings`: expected a dict of NMPC settings, got {}",
                d.get_type().name()?
            )));
        }
        sc.mpc = over("mpc settings", &sc.mpc, d)?;
        sc.mpc.validate().map_err(Error::from)?;
    }
    let kind = controller_kind(
        controller,
        horizon.unwrap_or(sc.mpc.horizon),
        stability_margin,
    )?;
    let result = py
        .detach(|| -> ctr_mpc::Result<RustSim> {
            let mut c = sc.controller(kind)?;
            simulate(&sc, c.as_mut(), &mut |_, _| {})
        })
        .map_err(Error::from)?;
    Ok(SimResult {
        result,
        sample_time_s: sc.config.sample_time_s,
        start_q: sc.config.start_q.clone(),
    })
}

/// Reads and validates a scenario file and returns its fields as a dict, with the paths in it
/// (`robot`, `mpc_settings`) made absolute, so that it can be changed and passed to
/// `simulate`.
#[pyfunction]
pub fn read_scenario<'py>(py: Python<'py>, path: PathBuf) -> PyResult<Bound<'py, PyAny>> {
    let sc = py
        .detach(|| Scenario::from_file(&path))
        .map_err(Error::from)?;
    let dir = path.parent().map(Path::to_path_buf).unwrap_or_default();
    let dir = std::path::absolute(&dir).unwrap_or(dir);
    let mut cfg = sc.config;
    let abs = |p: &Option<String>| {
        p.as_ref().map(|p| {
            let p = Path::new(p);
            if p.is_absolute() {
                p.display().to_string()
            } else {
                dir.join(p).display().to_string()
            }
        })
    };
    cfg.robot = abs(&cfg.robot);
    cfg.mpc_settings = abs(&cfg.mpc_settings);
    Ok(pythonize(py, &cfg)?)
}

/// A closed-loop run: per-sample time series (first axis: sample; sample j is the state after
/// the command of sample j - 1, at `t[j] = (j + 1) Ts`) and the summary metrics.
#[pyclass(frozen, module = "ctr._ctr", name = "SimResult")]
pub struct SimResult {
    result: RustSim,
    sample_time_s: f64,
    start_q: Vec<f64>,
}

impl SimResult {
    fn col<'py>(
        &self,
        py: Python<'py>,
        f: impl Fn(&ctr_mpc::Sample) -> f64,
    ) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
        let v = self.result.samples.iter().map(f).collect();
        out(py, &[self.result.samples.len()], v)
    }

    fn xyz<'py>(
        &self,
        py: Python<'py>,
        f: impl Fn(&ctr_mpc::Sample) -> [f64; 3],
    ) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
        let v = self.result.samples.iter().flat_map(f).collect();
        out(py, &[self.result.samples.len(), 3], v)
    }

    fn flags<'py>(
        &self,
        py: Python<'py>,
        f: impl Fn(&ctr_mpc::Sample) -> bool,
    ) -> PyResult<Bound<'py, PyArrayDyn<bool>>> {
        let v = self.result.samples.iter().map(f).collect();
        out(py, &[self.result.samples.len()], v)
    }
}

/// Rebuilds a `SimResult` from its pickled state (`SimResult.__reduce__`).
#[pyfunction]
pub fn _sim_result_from_state(state: &Bound<'_, PyAny>) -> PyResult<SimResult> {
    let (result, sample_time_s, start_q): (RustSim, f64, Vec<f64>) = convert::from_python(state)
        .map_err(|e| PyValueError::new_err(format!("not the pickled state of a SimResult: {e}")))?;
    Ok(SimResult {
        result,
        sample_time_s,
        start_q,
    })
}

#[pymethods]
impl SimResult {
    fn __len__(&self) -> usize {
        self.result.samples.len()
    }

    /// Pickles as its time series and summary (for process pools and Dask workers).
    fn __reduce__<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyTuple>> {
        let ctor = py.import("ctr._ctr")?.getattr("_sim_result_from_state")?;
        let state = pythonize(py, &(&self.result, self.sample_time_s, &self.start_q))?;
        PyTuple::new(py, [ctor, PyTuple::new(py, [state])?.into_any()])
    }

    /// The summary metrics as a dict with the keys of `ctr_mpc::Summary` (`mean_error_mm`,
    /// `rmse_mm`, `max_error_mm`, `rmse_u`, `e_u_max`, `violations`, `snaps`, `holds`,
    /// `step_ms_mean`, `step_ms_p99`, `step_ms_max`, `min_stability`, `steps`, ...), as the
    /// JSON of `ctr-control sim`.
    #[getter]
    fn summary<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        Ok(pythonize(py, &self.result.summary)?)
    }

    /// Scenario name.
    #[getter]
    fn scenario(&self) -> &str {
        &self.result.summary.scenario
    }

    /// Controller name (`mpc-k5`, `jacobian`, ...).
    #[getter]
    fn controller(&self) -> &str {
        &self.result.summary.controller
    }

    /// Sample period Ts (s).
    #[getter]
    fn sample_time(&self) -> f64 {
        self.sample_time_s
    }

    /// Start joints (2N,) at t = 0.
    #[getter]
    fn start_q<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
        out(py, &[self.start_q.len()], self.start_q.clone())
    }

    /// Times (M,), s.
    #[getter]
    fn t<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
        self.col(py, |s| s.t_s)
    }

    /// Desired tips (M, 3), m.
    #[getter]
    fn desired<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
        self.xyz(py, |s| s.desired)
    }

    /// Actual tips of the plant (M, 3), m.
    #[getter]
    fn actual<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
        self.xyz(py, |s| s.actual)
    }

    /// The latest tip measurement that had reached the controller at the start of the previous
    /// sample (M, 3), m (with the tracker's noise, delay and registration error).
    #[getter]
    fn measured<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
        self.xyz(py, |s| s.measured)
    }

    /// Tips the estimator handed the controller at the start of the previous sample (M, 3), m.
    #[getter]
    fn estimated<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
        self.xyz(py, |s| s.estimated)
    }

    /// The estimator's model-to-plant tip disturbance then (M, 3), m.
    #[getter]
    fn disturbance<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
        self.xyz(py, |s| s.disturbance)
    }

    /// Its standard deviation per axis (M, 3), m (NaN before the first measurement).
    #[getter]
    fn disturbance_std<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
        self.xyz(py, |s| s.disturbance_std)
    }

    /// Encoder joints at `t` (M, 2N), m and rad: the commands applied, for ideal drives.
    #[getter]
    fn q<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
        let nj = self.start_q.len();
        let v = self
            .result
            .samples
            .iter()
            .flat_map(|s| s.q.iter().copied())
            .collect();
        out(py, &[self.result.samples.len(), nj], v)
    }

    /// The controller's commands of the previous sample (M, 2N), m and rad.
    #[getter]
    fn command<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
        let nj = self.start_q.len();
        let v = self
            .result
            .samples
            .iter()
            .flat_map(|s| s.command.iter().copied())
            .collect();
        out(py, &[self.result.samples.len(), nj], v)
    }

    /// Tip errors |actual - desired| (M,), m.
    #[getter]
    fn error<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
        self.col(py, |s| s.error_m)
    }

    /// Controller statuses (M strings, as `ControlStep.status`).
    #[getter]
    fn status(&self) -> Vec<String> {
        self.result
            .samples
            .iter()
            .map(|s| s.status.as_str().to_string())
            .collect()
    }

    /// SQP iterations per sample (M,).
    #[getter]
    fn iterations<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArrayDyn<i64>>> {
        let v = self
            .result
            .samples
            .iter()
            .map(|s| s.iterations as i64)
            .collect();
        out(py, &[self.result.samples.len()], v)
    }

    /// KKT residuals (M,).
    #[getter]
    fn kkt_residual<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
        self.col(py, |s| s.kkt_residual)
    }

    /// Boundary-condition residuals of the controller's model at its commands (M,), 1/m.
    #[getter]
    fn bc_residual<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
        self.col(py, |s| s.bc_residual)
    }

    /// Compute time of each step with its preparation (M,), s.
    #[getter]
    fn compute_time_s<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
        self.col(py, |s| s.compute_s)
    }

    /// The plant snapped during the sample's motion (M,).
    #[getter]
    fn snapped<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArrayDyn<bool>>> {
        self.flags(py, |s| s.snapped)
    }

    /// The controller's raw command broke a limit (clipped or held) (M,).
    #[getter]
    fn violation<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArrayDyn<bool>>> {
        self.flags(py, |s| s.violation)
    }

    /// Elastic stability measure of the plant's equilibrium (M,).
    #[getter]
    fn stability<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
        self.col(py, |s| s.stability)
    }

    /// Joint limits for plots (2N, 2): `[min, max]` per joint, NaN where there is none (m,
    /// rad).
    #[getter]
    fn joint_bounds<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
        let b = &self.result.joint_bounds;
        let v = b
            .iter()
            .flat_map(|(lo, hi)| [lo.unwrap_or(f64::NAN), hi.unwrap_or(f64::NAN)])
            .collect();
        out(py, &[b.len(), 2], v)
    }

    /// Writes the time series as CSV, as `ctr-control sim` does.
    fn write_csv(&self, path: PathBuf) -> PyResult<()> {
        self.result.write_csv(&path).map_err(Error::from)?;
        Ok(())
    }

    /// Writes the summary as JSON, as `ctr-control sim` does.
    fn write_json(&self, path: PathBuf) -> PyResult<()> {
        self.result.write_json(&path).map_err(Error::from)?;
        Ok(())
    }

    fn __repr__(&self) -> String {
        let s = &self.result.summary;
        format!(
            "SimResult(scenario={:?}, controller={:?}, samples={}, mean_error_mm={:.4})",
            s.scenario, s.controller, s.samples, s.mean_error_mm
        )
    }
}
