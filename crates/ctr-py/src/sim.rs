//! `ctr.simulate`: the closed-loop simulator of `ctr_mpc` (a controller steering the perturbed
//! plant of a scenario), its result `ctr.SimResult` (time series as numpy arrays, the summary
//! metrics as a dict), and `ctr.read_scenario`.
//!
//! The scenario and controller choices mirror `ctr-control sim`: the same scenario, seed,
//! controller and horizon give the same run.

use std::path::{Path, PathBuf};

use ctr_model::{ModelError, Robot, RobotConfig};
use ctr_mpc::scenario::MAX_DURATION_S;
use ctr_mpc::trajectory::MAX_TRAJECTORY_SAMPLES;
use ctr_mpc::{
    Controller, ControllerKind, ControllerName, DEFAULT_STABILITY_MARGIN, MpcError, Scenario,
    ScenarioConfig, ScenarioParts, SimResult as RustSim, Trajectory, simulate,
};
use numpy::PyArrayDyn;
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyMapping, PyTuple};
use pythonize::pythonize;

use crate::control::{ControllerSpec, controller_spec, over};
use crate::convert::{self, Dim, out};
use crate::errors::Error;
use crate::model::PyRobot;

/// Whether a str argument is TOML text rather than a path: it has a newline or starts with a
/// table header, or it is no existing file and has a `key = value` line.
fn looks_like_toml(text: &str) -> bool {
    text.contains('\n')
        || text.trim_start().starts_with('[')
        || (!Path::new(text).exists() && text.contains('='))
}

/// A robot given to `simulate` (`robot`, `plant`, a scenario dict's `robot`): a `ctr.Robot`
/// (its model settings are not used: the scenario's are), a dict of the TOML file's fields,
/// TOML text (anything with a newline or starting with `[`), or a path.
fn robot_value(obj: &Bound<'_, PyAny>, what: &str) -> PyResult<Robot> {
    if let Ok(r) = obj.cast::<PyRobot>() {
        return Ok(r.get().model.robot.clone());
    }
    if obj.cast::<PyMapping>().is_ok() {
        let config: RobotConfig = convert::from_python(obj).map_err(|message| {
            Error::Model(ModelError::Parse {
                what: "robot description",
                source_name: format!("`{what}` <dict>"),
                message,
            })
        })?;
        return Ok(Robot::new(config).map_err(Error::from)?);
    }
    if let Ok(text) = obj.extract::<String>()
        && looks_like_toml(&text)
    {
        return Ok(
            Robot::from_toml_str(&text, &format!("`{what}` <TOML text>")).map_err(Error::from)?,
        );
    }
    if let Ok(path) = obj.extract::<PathBuf>() {
        return Ok(Robot::from_toml_file(&path).map_err(Error::from)?);
    }
    Err(pyo3::exceptions::PyTypeError::new_err(format!(
        "`{what}`: expected a ctr.Robot, a dict of a robot description's fields, TOML text or a \
         robot TOML path, got {}",
        obj.get_type().name()?
    )))
}

/// A trajectory given to `simulate`: an array (T, 4) of rows `t, x, y, z`; a pair `(t, xyz)`
/// of arrays (T,) and (T, 3); a dict of a `[trajectory]` table; or a callable `f(t) -> (3,)`
/// sampled every `ts / 10` over `[0, duration_s]`.
fn trajectory_value(
    obj: &Bound<'_, PyAny>,
    duration_s: Option<f64>,
    ts: f64,
) -> PyResult<Trajectory> {
    let samples = |t_s: Vec<f64>, xyz: Vec<f64>| Trajectory::Samples {
        t_s,
        points_m: xyz.chunks(3).map(|c| [c[0], c[1], c[2]]).collect(),
    };
    if obj.cast::<PyMapping>().is_ok() {
        return convert::from_python(obj).map_err(|message| {
            Error::Mpc(MpcError::Parse {
                source_name: "`trajectory` <dict>".to_string(),
                message,
            })
            .into()
        });
    }
    if obj.is_callable() {
        let Some(d) = duration_s else {
            return Err(PyValueError::new_err(
                "`duration_s`: needed with a callable `trajectory` (the time over which it is \
                 sampled, s)",
            ));
        };
        if !(d.is_finite() && d > 0.0 && d <= MAX_DURATION_S) {
            return Err(PyValueError::new_err(format!(
                "`duration_s`: expected a finite time in (0, {MAX_DURATION_S}] s, got {d}"
            )));
        }
        let dt = ts / 10.0;
        // uniform steps of at most dt that end exactly at d
        let steps = ((d / dt) * (1.0 - 1e-12)).ceil().max(1.0) as usize;
        let n = steps + 1;
        if n > MAX_TRAJECTORY_SAMPLES {
            return Err(PyValueError::new_err(format!(
                "`duration_s`: {d} s sampled every {dt} s (a tenth of the sample time) is {n} \
                 samples, more than {MAX_TRAJECTORY_SAMPLES}"
            )));
        }
        let mut t_s = Vec::with_capacity(n);
        let mut xyz = Vec::with_capacity(3 * n);
        for k in 0..n {
            let t = d * k as f64 / steps as f64;
            let p = obj.call1((t,))?;
            xyz.extend(convert::vector(&p, &format!("trajectory(t={t:?})"), 3)?);
            t_s.push(t);
        }
        return Ok(samples(t_s, xyz));
    }
    // a pair (t, xyz); a tuple of two (t, x, y, z) rows is read as rows below
    let two_rows = |p: &Bound<'_, PyTuple>| -> PyResult<bool> {
        Ok(p.iter().all(|r| r.len().is_ok_and(|n| n == 4))
            && p.get_item(0)?.len().is_ok_and(|n| n != 2))
    };
    if let Ok(pair) = obj.cast::<PyTuple>()
        && pair.len() == 2
        && !two_rows(pair)?
    {
        let t = convert::array(&pair.get_item(0)?, "trajectory[0] (t)", &[&[Dim::Any("T")]])?;
        let m = t.shape[0];
        let xyz = convert::array(
            &pair.get_item(1)?,
            "trajectory[1] (xyz)",
            &[&[Dim::Fixed(m), Dim::Fixed(3)]],
        )?;
        return Ok(samples(t.data, xyz.data));
    }
    let rows = convert::array(obj, "trajectory", &[&[Dim::Any("T"), Dim::Fixed(4)]])?;
    let t_s = rows.data.chunks(4).map(|r| r[0]).collect();
    let xyz = rows.data.chunks(4).flat_map(|r| r[1..].to_vec()).collect();
    Ok(samples(t_s, xyz))
}

/// Reads a scenario (a TOML path, resolved against its folder; TOML text; or a dict, resolved
/// against `base_dir`), with the seed overridden. A dict's `robot` may also be any robot value
/// of [`robot_value`] (returned apart).
fn load(
    scenario: &Bound<'_, PyAny>,
    seed: Option<u64>,
    base_dir: Option<PathBuf>,
) -> PyResult<(ScenarioConfig, PathBuf, Option<Robot>)> {
    let mut robot = None;
    let (mut cfg, dir) = if scenario.cast::<PyMapping>().is_ok() {
        let d = PyDict::new(scenario.py());
        d.update(scenario.cast::<PyMapping>()?)?;
        if let Some(r) = d.get_item("robot")?
            && !r.is_none()
            && !(r.extract::<String>().is_ok_and(|t| !looks_like_toml(&t)))
        {
            robot = Some(robot_value(&r, "scenario[\"robot\"]")?);
            d.del_item("robot")?;
        }
        let cfg: ScenarioConfig = convert::from_python(d.as_any()).map_err(|message| {
            Error::Mpc(MpcError::Parse {
                source_name: "scenario <dict>".to_string(),
                message,
            })
        })?;
        (cfg, base_dir.unwrap_or_else(|| PathBuf::from(".")))
    } else if let Ok(text) = scenario.extract::<String>()
        && looks_like_toml(&text)
    {
        let cfg =
            ScenarioConfig::from_toml_str(&text, "scenario <TOML text>").map_err(Error::from)?;
        (cfg, base_dir.unwrap_or_else(|| PathBuf::from(".")))
    } else {
        let Ok(path) = scenario.extract::<PathBuf>() else {
            return Err(pyo3::exceptions::PyTypeError::new_err(format!(
                "`scenario`: expected a scenario TOML path, TOML text or a dict of its fields, \
                 got {}",
                scenario.get_type().name()?
            )));
        };
        if base_dir.is_some() {
            return Err(PyValueError::new_err(
                "`base_dir`: only for a scenario given as a dict or text (a file's paths are \
                 relative to its folder)",
            ));
        }
        let cfg = Scenario::from_file(&path).map_err(Error::from)?.config;
        let dir = path.parent().map(Path::to_path_buf).unwrap_or_default();
        (cfg, dir)
    };
    if let Some(s) = seed {
        cfg.plant.seed = s;
    }
    Ok((cfg, dir, robot))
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
/// `scenario`: a scenario TOML path (`config/scenarios/*.toml`), TOML text, or a dict of its
/// fields (relative paths in text or a dict against `base_dir`, default the working
/// directory; a dict's `robot` may also be any value `robot` takes). `controller`: `mpc`,
/// `mpc-stable` (with `stability_margin`, default 0.3), `jacobian` or `dls`, or a controller
/// object (`ctr.Mpc`, `ctr.JacobianController`, `ctr.DlsController`): a fresh copy of it runs,
/// with its robot (which must be the scenario's, and is the scenario's when it names none)
/// and settings (its sample time must be the scenario's; whether the NMPC stops at its
/// wall-clock deadline is the scenario's `realtime`, not the object's). `horizon` overrides the NMPC
/// horizon, `seed` the plant's seed, `mpc_settings` (a dict) any NMPC settings of the
/// scenario (neither with a controller object), and `realtime` the scenario's `realtime`
/// (true: the converged NMPC stops at its wall-clock `deadline_s` as on the robot PC, so
/// results depend on the machine; false, the scenarios' default: deterministic, steps slower
/// than the sample period counted in `summary["overruns"]`).
///
/// `robot`: the controllers' robot instead of the scenario's (a `ctr.Robot`, a dict, TOML text
/// or a path). `plant`: the simulated robot as given (same kinds), instead of the scenario's
/// drawn parameter errors (drives, transmissions, tracker and estimator as configured).
/// `trajectory`: the reference instead of the scenario's: an array (T, 4) of rows
/// `t, x, y, z` (s, m), a pair `(t, xyz)` of arrays (T,) and (T, 3), a dict of a
/// `[trajectory]` table, or a callable `f(t) -> (3,)` sampled every tenth of the sample time
/// over `[0, duration_s]`; positions relative to the scenario's origin (the start tip unless
/// `origin = "world"`), linear between samples, held after the last. Runs without the GIL
/// (a callable trajectory is sampled before).
#[pyfunction(name = "simulate")]
#[pyo3(signature = (scenario, controller=None, horizon=None, seed=None, stability_margin=None, mpc_settings=None, base_dir=None, realtime=None, *, robot=None, plant=None, trajectory=None, duration_s=None))]
#[allow(clippy::too_many_arguments)]
pub fn simulate_py(
    py: Python<'_>,
    scenario: &Bound<'_, PyAny>,
    controller: Option<&Bound<'_, PyAny>>,
    #[pyo3(from_py_with = convert::int_arg::horizon_opt)] horizon: Option<usize>,
    #[pyo3(from_py_with = convert::int_arg::seed_opt)] seed: Option<u64>,
    stability_margin: Option<f64>,
    mpc_settings: Option<&Bound<'_, PyAny>>,
    base_dir: Option<PathBuf>,
    realtime: Option<bool>,
    robot: Option<&Bound<'_, PyAny>>,
    plant: Option<&Bound<'_, PyAny>>,
    trajectory: Option<&Bound<'_, PyAny>>,
    duration_s: Option<f64>,
) -> PyResult<SimResult> {
    let (mut cfg, dir, dict_robot) = load(scenario, seed, base_dir)?;
    if let Some(r) = realtime {
        cfg.realtime = r;
    }
    fn some<'py>(o: Option<&Bound<'py, PyAny>>) -> Option<Bound<'py, PyAny>> {
        o.filter(|o| !o.is_none()).cloned()
    }
    // the controller: a name, or an object whose robot and settings are used
    let controller = some(controller);
    let object = controller.as_ref().and_then(controller_spec);
    let name = match (&controller, &object) {
        (None, _) => Some("mpc".to_string()),
        (Some(_), Some(_)) => None,
        (Some(c), None) => Some(c.extract::<String>().map_err(|_| {
            pyo3::exceptions::PyTypeError::new_err(format!(
                "`controller`: expected {} or a controller object (ctr.Mpc, \
                 ctr.JacobianController, ctr.DlsController), got {}",
                ControllerName::expected(),
                c.get_type()
                    .name()
                    .map(|n| n.to_string())
                    .unwrap_or_default()
            ))
        })?),
    };
    if object.is_some() {
        for (given, what) in [
            (horizon.is_some(), "horizon"),
            (stability_margin.is_some(), "stability_margin"),
            (some(mpc_settings).is_some(), "mpc_settings"),
        ] {
            if given {
                return Err(PyValueError::new_err(format!(
                    "`{what}`: not with a controller object (set it in the controller's \
                     settings)"
                )));
            }
        }
    }
    let mut parts = ScenarioParts {
        robot: match some(robot) {
            Some(r) => {
                if dict_robot.is_some() {
                    return Err(PyValueError::new_err(
                        "`robot`: given twice (as the argument and in the scenario dict)",
                    ));
                }
                Some(robot_value(&r, "robot")?)
            }
            None => dict_robot,
        },
        plant: some(plant).map(|p| robot_value(&p, "plant")).transpose()?,
        trajectory: some(trajectory)
            .map(|t| trajectory_value(&t, duration_s, cfg.sample_time_s))
            .transpose()?,
    };
    if duration_s.is_some() && !some(trajectory).is_some_and(|t| t.is_callable()) {
        return Err(PyValueError::new_err(
            "`duration_s`: only with a callable `trajectory`",
        ));
    }
    if let Some((m, _)) = &object
        && parts.robot.is_none()
        && cfg.robot.is_none()
    {
        parts.robot = Some(m.robot.clone());
    }
    let mut sc = py
        .detach(|| Scenario::from_parts(cfg, &dir, parts))
        .map_err(Error::from)?;
    if let Some(d) = some(mpc_settings) {
        if d.cast::<PyMapping>().is_err() {
            return Err(pyo3::exceptions::PyTypeError::new_err(format!(
                "`mpc_settings`: expected a dict of NMPC settings, got {}",
                d.get_type().name()?
            )));
        }
        sc.mpc = over("mpc settings", &sc.mpc, &d)?;
        sc.mpc.validate().map_err(Error::from)?;
    }
    // what to build (inside the detached run: a controller is not Send)
    let build = match (&name, object) {
        (Some(name), _) => Err(controller_kind(
            name,
            horizon.unwrap_or(sc.mpc.horizon),
            stability_margin,
        )?),
        (None, Some((model, spec))) => {
            let (theirs, ours) = (model.robot.config(), sc.robot.config());
            if theirs != ours {
                let what = if theirs.tubes.len() != ours.tubes.len() {
                    format!("{} tubes, not {}", theirs.tubes.len(), ours.tubes.len())
                } else if let Some(k) =
                    (0..ours.tubes.len()).find(|&k| theirs.tubes[k] != ours.tubes[k])
                {
                    format!("tube {} differs", k + 1)
                } else if theirs.limits != ours.limits {
                    "the [limits] differ".to_string()
                } else {
                    format!(
                        "the name {:?}, not {:?}",
                        model.robot.name(),
                        sc.robot.name()
                    )
                };
                return Err(PyValueError::new_err(format!(
                    "`controller`: its robot is not the scenario's ({what}); build the \
                     controller with the scenario's robot, or pass robot=controller.robot"
                )));
            }
            let ts = sc.config.sample_time_s;
            let theirs = match &spec {
                ControllerSpec::Mpc(s) => s.sample_time_s,
                ControllerSpec::Jacobian(s) => s.sample_time_s,
            };
            if theirs != ts {
                return Err(PyValueError::new_err(format!(
                    "`controller`: its sample time {theirs} s is not the scenario's \
                     sample_time_s = {ts} s (set sample_time_s in the controller's settings)"
                )));
            }
            Ok((model.settings, spec))
        }
        (None, None) => unreachable!("a controller without a name is an object"),
    };
    let result = py
        .detach(|| -> ctr_mpc::Result<RustSim> {
            let mut c: Box<dyn Controller> = match build {
                Err(kind) => sc.controller(kind)?,
                Ok((settings, ControllerSpec::Mpc(s))) => {
                    let mut m = ctr_mpc::Mpc::new(sc.robot.clone(), settings, s)?;
                    m.set_wall_clock_deadline(sc.config.realtime);
                    Box::new(m)
                }
                Ok((settings, ControllerSpec::Jacobian(s))) => Box::new(
                    ctr_mpc::JacobianController::new(sc.robot.clone(), settings, s)?,
                ),
            };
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
