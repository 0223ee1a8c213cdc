//! The native cores of the Gymnasium environments `ctr.envs` (`ctr_mpc::ReachEnv`): one
//! environment (`_ReachCore`, stepped by `ctr.envs.ReachEnv`) and a vector of them
//! (`_ReachBatch`, stepped by `ctr.envs.ReachVectorEnv` across cores with rayon, without the
//! GIL, with Gymnasium's next-step autoreset). The Python classes own the spaces, the info
//! dictionaries and the seeding; these return arrays.

use ctr_mpc::{ReachConfig, ReachEnv, ReachObservation, StepOutcome};
use numpy::{PyArray1, PyArrayDyn, PyArrayMethods, PyUntypedArrayMethods};
use pyo3::exceptions::PyRuntimeError;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyTuple};
use pythonize::pythonize;
use rayon::prelude::*;

use crate::control::{SettingsArg, over, robot_arg, settings_arg};
use crate::convert::{self, out};
use crate::errors::Error;
use crate::model::{Threads, build_pool, shared_pool, threads_arg};

/// The reaching settings from a `config` argument (dict of `ReachConfig` fields, TOML file or
/// None), validated against the robot by `ReachEnv::new`.
fn reach_config(obj: Option<&Bound<'_, PyAny>>) -> PyResult<ReachConfig> {
    Ok(match settings_arg(obj, "config")? {
        SettingsArg::Default => ReachConfig::default(),
        SettingsArg::Dict(d) => over("reach settings", &ReachConfig::default(), &d)?,
        SettingsArg::Path(p) => {
            let text = std::fs::read_to_string(&p).map_err(|e| {
                Error::Mpc(ctr_mpc::MpcError::Io {
                    path: p.display().to_string(),
                    message: e.to_string(),
                })
            })?;
            toml::from_str(&text).map_err(|e| {
                Error::Mpc(ctr_mpc::MpcError::Parse {
                    source_name: p.display().to_string(),
                    message: e.to_string(),
                })
            })?
        }
    })
}

/// The environment of `robot` (a `ctr.Robot`: its description and model settings).
fn make_env(robot: &Bound<'_, PyAny>, config: Option<&Bound<'_, PyAny>>) -> PyResult<ReachEnv> {
    let model = robot_arg(robot)?;
    let cfg = reach_config(config)?;
    Ok(ReachEnv::new(model.robot.clone(), model.settings, cfg).map_err(Error::from)?)
}

/// The action: a float64 1-D numpy array is read in place; anything else goes through the
/// package's checked conversion (other dtypes, lists; errors name `action` and the shape).
fn action_of(obj: &Bound<'_, PyAny>, n: usize, buf: &mut Vec<f64>) -> PyResult<()> {
    buf.clear();
    if let Ok(a) = obj.cast::<PyArray1<f64>>()
        && obj.get_type().name()? == "ndarray"
        && a.len() == n
        && let Ok(ro) = a.try_readonly()
        && let Ok(s) = ro.as_slice()
    {
        buf.extend_from_slice(s);
        return Ok(());
    }
    buf.extend(convert::vector(obj, "action", n)?);
    Ok(())
}

/// Settings and sizes the Python classes build their spaces from.
fn describe<'py>(py: Python<'py>, env: &ReachEnv) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    let robot = env.robot();
    let nt = robot.n_tubes();
    d.set_item("n_tubes", nt)?;
    d.set_item("n_joints", env.n_joints())?;
    d.set_item("feature_len", ReachObservation::feature_len(nt))?;
    let inc: Vec<f64> = (0..env.n_joints()).map(|j| env.max_increment(j)).collect();
    d.set_item("max_increment", inc)?;
    d.set_item("min_base_m", robot.limits().min_base[..nt].to_vec())?;
    let longest = robot.tubes().iter().map(|t| t.length).fold(0.0, f64::max);
    // room for the tracker's noise: 20 standard deviations
    let noise = env.config().noise_std_m;
    d.set_item("tip_bound_m", 1.5 * longest + 0.05 + 20.0 * noise)?;
    d.set_item("config", pythonize(py, env.config())?)?;
    Ok(d)
}

fn features(env: &ReachEnv, obs: &ReachObservation) -> Vec<f64> {
    let nt = env.robot().n_tubes();
    let mut f = vec![0.0; ReachObservation::feature_len(nt)];
    obs.features(nt, &mut f);
    f
}

/// One reaching environment (`ctr_mpc::ReachEnv`); `ctr.envs.ReachEnv` wraps it.
#[pyclass(module = "ctr._ctr", name = "_ReachCore")]
pub struct ReachCore {
    env: ReachEnv,
    action: Vec<f64>,
}

#[pymethods]
impl ReachCore {
    #[new]
    #[pyo3(signature = (robot, config=None))]
    fn new(robot: &Bound<'_, PyAny>, config: Option<&Bound<'_, PyAny>>) -> PyResult<ReachCore> {
        Ok(ReachCore {
            env: make_env(robot, config)?,
            action: Vec::new(),
        })
    }

    /// Sizes, bounds and the settings (a dict).
    fn describe<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        describe(py, &self.env)
    }

    /// True once the stream of episode seeds was started.
    fn has_seed_stream(&self) -> bool {
        self.env.has_seed_stream()
    }

    /// Next episode of the seed stream (`seed` restarts it): `(observation, achieved, goal)`.
    #[pyo3(signature = (seed=None))]
    fn reset<'py>(&mut self, py: Python<'py>, seed: Option<u64>) -> PyResult<Bound<'py, PyTuple>> {
        let env = &mut self.env;
        let obs = py.detach(|| env.reset_next(seed)).map_err(Error::from)?;
        let f = features(&self.env, &obs);
        (
            PyArray1::from_vec(py, f),
            PyArray1::from_slice(py, &obs.tip),
            PyArray1::from_slice(py, &obs.goal),
        )
            .into_pyobject(py)
    }

    /// One step: `(observation, achieved, goal, reward, terminated, truncated, is_success,
    /// snapped, clipped, distance_m, true_distance_m)`.
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        action: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyTuple>> {
        action_of(action, self.env.n_joints(), &mut self.action)?;
        let (env, a) = (&mut self.env, &self.action);
        let (obs, s) = py.detach(|| env.step(a)).map_err(Error::from)?;
        let f = features(&self.env, &obs);
        (
            PyArray1::from_vec(py, f),
            PyArray1::from_slice(py, &obs.tip),
            PyArray1::from_slice(py, &obs.goal),
            s.reward,
            s.terminated,
            s.truncated,
            s.is_success,
            s.snapped,
            s.clipped,
            s.distance_m,
            s.true_distance_m,
        )
            .into_pyobject(py)
    }

    /// The plant's joints that put the tip on the goal (2N,).
    fn goal_joints<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        PyArray1::from_slice(py, self.env.goal_joints())
    }

    /// The encoders (2N,): the joints as the agent observes them.
    fn joints<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        let n = self.env.n_joints();
        PyArray1::from_slice(py, &self.env.observation().joints[..n])
    }

    /// The plant's true tip (3,), or None before the first reset.
    fn true_tip<'py>(&self, py: Python<'py>) -> Option<Bound<'py, PyArray1<f64>>> {
        self.env
            .plant()
            .map(|p| PyArray1::from_slice(py, &<[f64; 3]>::from(p.tip())))
    }
}

/// The threads of a batch: its own pool, or the process's shared one.
enum Pool {
    Own(rayon::ThreadPool),
    Shared,
}

/// A vector of reaching environments stepped in parallel; `ctr.envs.ReachVectorEnv` wraps it.
#[pyclass(module = "ctr._ctr", name = "_ReachBatch")]
pub struct ReachBatch {
    envs: Vec<ReachEnv>,
    /// Sub-environments whose last step ended the episode: the next step resets them.
    pending: Vec<bool>,
    pool: Pool,
    threads: usize,
}

/// What one sub-environment did in a batch step.
struct Slot {
    obs: ReachObservation,
    outcome: Option<StepOutcome>,
}

#[pymethods]
impl ReachBatch {
    #[new]
    #[pyo3(signature = (robot, num_envs, config=None, threads=None))]
    fn new(
        py: Python<'_>,
        robot: &Bound<'_, PyAny>,
        num_envs: &Bound<'_, PyAny>,
        config: Option<&Bound<'_, PyAny>>,
        threads: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<ReachBatch> {
        let m = convert::count(num_envs, "num_envs")?;
        if m == 0 {
            return Err(pyo3::exceptions::PyValueError::new_err(
                "`num_envs`: expected at least 1 sub-environment, got 0",
            ));
        }
        let env = make_env(robot, config)?;
        let (pool, threads) = match threads_arg(threads)? {
            Threads::All => (Pool::Shared, shared_pool()?.current_num_threads()),
            Threads::Exactly(n) => (
                Pool::Own(
                    py.detach(|| build_pool(Some(n)))
                        .map_err(PyRuntimeError::new_err)?,
                ),
                n,
            ),
        };
        Ok(ReachBatch {
            envs: vec![env; m],
            pending: vec![false; m],
            pool,
            threads,
        })
    }

    /// Sizes, bounds and the settings (a dict).
    fn describe<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        describe(py, &self.envs[0])
    }

    /// Number of sub-environments.
    #[getter]
    fn num_envs(&self) -> usize {
        self.envs.len()
    }

    /// Worker threads.
    #[getter]
    fn threads(&self) -> usize {
        self.threads
    }

    /// Which sub-environments have started their seed stream.
    fn has_seed_stream(&self) -> Vec<bool> {
        self.envs.iter().map(ReachEnv::has_seed_stream).collect()
    }

    /// Resets every sub-environment (`seeds`: one per sub-environment, each an int or None
    /// to continue its stream): `(observations, achieved, goals)`.
    fn reset<'py>(
        &mut self,
        py: Python<'py>,
        seeds: Vec<Option<u64>>,
    ) -> PyResult<Bound<'py, PyTuple>> {
        let m = self.envs.len();
        if seeds.len() != m {
            return Err(pyo3::exceptions::PyValueError::new_err(format!(
                "`seed`: expected {m} seeds (one per sub-environment), got {}",
                seeds.len()
            )));
        }
        let res = self.each(py, |i, e, _| {
            Ok(Slot {
                obs: e.reset_next(seeds[i])?,
                outcome: None,
            })
        })?;
        // a sub-environment that failed keeps its pending reset; the others start afresh
        for (p, r) in self.pending.iter_mut().zip(&res) {
            *p = r.is_err();
        }
        let slots = first_error(py, res)?;
        self.arrays(py, &slots)
    }

    /// One step of every sub-environment with `actions` (num_envs, 2N); a sub-environment whose
    /// previous step ended its episode is reset instead (its action ignored): `(observations,
    /// achieved, goals, rewards, terminated, truncated, is_success, snapped, clipped,
    /// distance_m, true_distance_m, was_reset)`.
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        actions: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyTuple>> {
        let m = self.envs.len();
        let n = self.envs[0].n_joints();
        let a = convert::array(
            actions,
            "actions",
            &[&[convert::Dim::Fixed(m), convert::Dim::Fixed(n)]],
        )?
        .data;
        // every action checked before any sub-environment moves
        for (i, row) in a.chunks(n).enumerate() {
            if let Some(j) = row.iter().position(|v| !v.is_finite()) {
                if self.pending[i] {
                    continue; // ignored: this sub-environment is reset instead
                }
                return Err(Error::Mpc(ctr_mpc::MpcError::NotFinite {
                    argument: format!("actions[{i}, {j}]"),
                    value: row[j],
                })
                .into());
            }
        }
        let res = self.each(py, |i, e, reset| {
            if reset {
                Ok(Slot {
                    obs: e.reset_next(None)?,
                    outcome: None,
                })
            } else {
                let (obs, s) = e.step(&a[i * n..(i + 1) * n])?;
                Ok(Slot {
                    obs,
                    outcome: Some(s),
                })
            }
        })?;
        // every sub-environment's next step, also when another one failed: after an end or an
        // error it is reset
        for (p, r) in self.pending.iter_mut().zip(&res) {
            *p = match r {
                Ok(s) => s.outcome.is_some_and(|o| o.terminated || o.truncated),
                Err(_) => true,
            };
        }
        let slots = first_error(py, res)?;
        let base = self.arrays(py, &slots)?;
        let col = |f: fn(&StepOutcome) -> f64| -> Vec<f64> {
            slots
                .iter()
                .map(|s| s.outcome.as_ref().map_or(0.0, f))
                .collect()
        };
        let flag = |f: fn(&StepOutcome) -> bool| -> Vec<bool> {
            slots
                .iter()
                .map(|s| s.outcome.as_ref().is_some_and(f))
                .collect()
        };
        let mut items: Vec<Bound<'py, PyAny>> = base.iter().collect();
        items.push(PyArray1::from_vec(py, col(|o| o.reward)).into_any());
        items.push(PyArray1::from_vec(py, flag(|o| o.terminated)).into_any());
        items.push(PyArray1::from_vec(py, flag(|o| o.truncated)).into_any());
        items.push(PyArray1::from_vec(py, flag(|o| o.is_success)).into_any());
        items.push(PyArray1::from_vec(py, flag(|o| o.snapped)).into_any());
        items.push(PyArray1::from_vec(py, flag(|o| o.clipped)).into_any());
        items.push(PyArray1::from_vec(py, col(|o| o.distance_m)).into_any());
        items.push(PyArray1::from_vec(py, col(|o| o.true_distance_m)).into_any());
        let was_reset: Vec<bool> = slots.iter().map(|s| s.outcome.is_none()).collect();
        items.push(PyArray1::from_vec(py, was_reset).into_any());
        PyTuple::new(py, items)
    }

    /// The plant's joints that put each sub-environment's tip on its goal (num_envs, 2N).
    fn goal_joints<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
        let n = self.envs[0].n_joints();
        let data = self
            .envs
            .iter()
            .flat_map(|e| e.goal_joints().to_vec())
            .collect();
        out(py, &[self.envs.len(), n], data)
    }
}

impl ReachBatch {
    /// `f(i, sub-environment i, its pending reset)` for every sub-environment, in parallel on
    /// the batch's threads without the GIL; the results in order (an error only when the
    /// shared pool cannot start, before any sub-environment ran).
    fn each(
        &mut self,
        py: Python<'_>,
        f: impl Fn(usize, &mut ReachEnv, bool) -> ctr_mpc::Result<Slot> + Sync,
    ) -> PyResult<Vec<ctr_mpc::Result<Slot>>> {
        let pool = match &self.pool {
            Pool::Own(p) => p,
            Pool::Shared => shared_pool()?,
        };
        let (envs, pending) = (&mut self.envs, &self.pending);
        Ok(py.detach(|| {
            pool.install(|| {
                // The resets first, one sub-environment per task: a reset costs as much as
                // about 40 steps, and taken last it leaves the other threads idle while it
                // runs; taken first, work stealing spreads the steps after it.
                let mut order: Vec<(usize, &mut ReachEnv)> = envs.iter_mut().enumerate().collect();
                order.sort_by_key(|(i, _)| !pending[*i]);
                let mut done: Vec<(usize, ctr_mpc::Result<Slot>)> = order
                    .into_par_iter()
                    .with_max_len(1)
                    .map(|(i, e)| (i, f(i, e, pending[i])))
                    .collect();
                done.sort_by_key(|(i, _)| *i);
                done.into_iter().map(|(_, r)| r).collect()
            })
        }))
    }

    /// `(observations (m, 3N+3), achieved (m, 3), goals (m, 3))`.
    fn arrays<'py>(&self, py: Python<'py>, slots: &[Slot]) -> PyResult<Bound<'py, PyTuple>> {
        let m = slots.len();
        let nt = self.envs[0].robot().n_tubes();
        let fl = ReachObservation::feature_len(nt);
        let mut f = vec![0.0; m * fl];
        let mut tips = Vec::with_capacity(3 * m);
        let mut goals = Vec::with_capacity(3 * m);
        for (i, s) in slots.iter().enumerate() {
            s.obs.features(nt, &mut f[i * fl..(i + 1) * fl]);
            tips.extend_from_slice(&s.obs.tip);
            goals.extend_from_slice(&s.obs.goal);
        }
        (
            out(py, &[m, fl], f)?,
            out(py, &[m, 3], tips)?,
            out(py, &[m, 3], goals)?,
        )
            .into_pyobject(py)
    }
}

/// The slots, or the first failing sub-environment's error (its index in the message).
fn first_error(py: Python<'_>, res: Vec<ctr_mpc::Result<Slot>>) -> PyResult<Vec<Slot>> {
    let mut slots = Vec::with_capacity(res.len());
    for (i, r) in res.into_iter().enumerate() {
        slots.push(r.map_err(|e| sub_env_error(py, i, e))?);
    }
    Ok(slots)
}

/// A sub-environment's error, with its index in the message.
fn sub_env_error(py: Python<'_>, i: usize, e: ctr_mpc::MpcError) -> PyErr {
    let err: PyErr = Error::from(e).into();
    let msg = format!("sub-environment {i}: {}", err.value(py));
    match err.value(py).get_type().call1((msg,)) {
        Ok(v) => PyErr::from_value(v),
        Err(_) => err,
    }
}
