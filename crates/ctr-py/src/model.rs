//! `ctr.Robot`: a validated robot description with its numerical settings, and the model calls
//! of `ctr_model` on it (single and batch). Every solve runs without the interpreter
//! (`Python::detach`), so Python threads calling into one robot run on several cores.

use std::path::PathBuf;
use std::sync::Arc;

use ctr_model::{
    Equilibrium, Frame, ModelError, ModelSettings, Robot, RobotConfig, Wrench, compliance,
    equilibria, follow_or_solve, ivp, ivp_derivatives, pose_compliance, pose_jacobian,
    sample::random_valid_q, solve, solve_from, tip_jacobian,
};
use nalgebra::Vector3;
use numpy::PyArrayDyn;
use pyo3::exceptions::{PyRuntimeError, PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList, PyTuple};
use pythonize::pythonize;
use rand::{Rng, SeedableRng};
use rayon::prelude::*;

use crate::batch::{Row, SolutionBatch};
use crate::convert::{self, Dim, broadcast_rows, out, rows, vector};
use crate::errors::{Error, Result, at_row};
use crate::solution::{Backbone, IvpBatch, IvpResult, Solution};

/// A robot and the numerical settings its solves use; shared by every object made from it.
#[derive(Debug)]
pub struct Model {
    /// The validated description.
    pub robot: Robot,
    /// Integration and BVP settings.
    pub settings: ModelSettings,
}

impl Model {
    /// Whether `other` describes the same robot (same description; settings may differ).
    pub fn same_robot(&self, other: &Model) -> bool {
        self.robot.config() == other.robot.config()
    }
}

/// Largest number of backbone samples one call may produce (guards memory against a tiny step).
pub const MAX_BACKBONE_POINTS: f64 = 1e6;

/// Largest number of joint vectors one `Robot.sample_joints` call draws (guards memory).
const MAX_SAMPLES: usize = 10_000_000;

/// Largest number of extra initial guesses of `Robot.equilibria`.
const MAX_STARTS: usize = 100_000;

/// How long a batch runs without the GIL before it looks for signals (Ctrl-C).
const SIGNAL_CHECK: std::time::Duration = std::time::Duration::from_millis(50);

/// `f(0), .., f(m - 1)` in order without the GIL, re-attaching every [`SIGNAL_CHECK`] to let
/// Python handle signals: Ctrl-C stops a long batch with `KeyboardInterrupt`.
pub(crate) fn rows_detached<T: Send>(
    py: Python<'_>,
    m: usize,
    mut f: impl FnMut(usize) -> Result<T> + Send,
) -> PyResult<Vec<T>> {
    let mut out = Vec::with_capacity(m);
    while out.len() < m {
        let chunk = py.detach(|| -> Result<()> {
            let t0 = std::time::Instant::now();
            while out.len() < m {
                let v = f(out.len())?;
                out.push(v);
                if t0.elapsed() >= SIGNAL_CHECK {
                    break;
                }
            }
            Ok(())
        });
        chunk?;
        py.check_signals()?;
    }
    Ok(out)
}

/// Largest `threads` of a batch call.
pub(crate) const MAX_THREADS: usize = 1024;

/// Largest block of rows a parallel batch runs between two looks for signals.
const MAX_BLOCK: usize = 1 << 16;

/// Stack of a worker thread: the size of a main thread, as the calling thread has (the solvers
/// keep their work arrays on the stack).
const WORKER_STACK: usize = 8 << 20;

/// The threads a batch call runs its rows on (its `threads` argument).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Threads {
    /// One per core: a pool shared by every call (`RAYON_NUM_THREADS` sets its size).
    All,
    /// This many (1: the calling thread alone, row after row).
    Exactly(usize),
}

/// Reads `threads`: None (every core) or an integer in `1..=MAX_THREADS`.
///
/// # Errors
/// `TypeError` for a value that is not an integer (booleans included), `ValueError` for an
/// integer out of range; both name `threads` and what is allowed.
pub(crate) fn threads_arg(obj: Option<&Bound<'_, PyAny>>) -> PyResult<Threads> {
    let Some(obj) = obj.filter(|o| !o.is_none()) else {
        return Ok(Threads::All);
    };
    let allowed = format!("None (one thread per core) or an integer from 1 to {MAX_THREADS}");
    let is_int = !obj.is_instance_of::<pyo3::types::PyBool>()
        && (obj.is_instance_of::<pyo3::types::PyInt>() || obj.hasattr("__index__")?);
    if !is_int {
        return Err(PyTypeError::new_err(format!(
            "`threads`: expected {allowed}, got {}",
            obj.get_type().name()?
        )));
    }
    match obj.extract::<i128>() {
        Ok(n) if (1..=MAX_THREADS as i128).contains(&n) => Ok(Threads::Exactly(n as usize)),
        _ => Err(PyValueError::new_err(format!(
            "`threads`: expected {allowed}, got {}",
            obj.repr()?
        ))),
    }
}

/// A pool of `n` worker threads (`None`: rayon's default size, one per core).
pub(crate) fn build_pool(n: Option<usize>) -> std::result::Result<rayon::ThreadPool, String> {
    rayon::ThreadPoolBuilder::new()
        .num_threads(n.unwrap_or(0))
        .stack_size(WORKER_STACK)
        .thread_name(|i| format!("ctr-batch-{i}"))
        .build()
        .map_err(|e| match n {
            Some(n) => format!("could not start {n} worker threads: {e}"),
            None => format!("could not start the worker threads: {e}"),
        })
}

/// The pool of [`Threads::All`], started by the first call that needs it in this process.
///
/// A process forked from one whose pool runs (a `ProcessPoolExecutor` with the `fork` start
/// method, `ctr.sweep`'s default on Linux) inherits the pool's state but none of its threads:
/// work handed to it would wait forever. So the pool is kept with the id of the process that
/// started it, and a forked child starts its own (the parent's is left alone: its threads do
/// not exist in the child, and it is never dropped).
pub(crate) fn shared_pool() -> PyResult<&'static rayon::ThreadPool> {
    type Started = Option<(u32, &'static rayon::ThreadPool)>;
    static POOL: std::sync::Mutex<Started> = std::sync::Mutex::new(None);
    let pid = std::process::id();
    let mut slot = POOL
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner);
    match *slot {
        Some((owner, pool)) if owner == pid => Ok(pool),
        _ => {
            let pool: &'static rayon::ThreadPool =
                Box::leak(Box::new(build_pool(None).map_err(PyRuntimeError::new_err)?));
            *slot = Some((pid, pool));
            Ok(pool)
        }
    }
}

/// `f(0), .., f(m - 1)` without the GIL on `threads` threads, the results in row order and the
/// same as [`rows_detached`]'s: the error is the first failing row's (lowest index). The rows
/// run in blocks of about [`SIGNAL_CHECK`] each; between two blocks the GIL is taken to let
/// Python handle signals, so Ctrl-C stops a long batch with `KeyboardInterrupt`.
/// `Threads::Exactly(1)` is [`rows_detached`] (on the calling thread).
pub(crate) fn rows_parallel<T: Send>(
    py: Python<'_>,
    m: usize,
    threads: Threads,
    f: impl Fn(usize) -> Result<T> + Send + Sync,
) -> PyResult<Vec<T>> {
    let own;
    let pool = match threads {
        Threads::Exactly(1) => return rows_detached(py, m, f),
        _ if m == 0 => return Ok(Vec::new()),
        Threads::Exactly(n) => {
            own = py
                .detach(|| build_pool(Some(n)))
                .map_err(PyRuntimeError::new_err)?;
            &own
        }
        Threads::All => shared_pool()?,
    };
    let workers = pool.current_num_threads().max(1);
    let mut out = Vec::with_capacity(m);
    // first block: one row per thread, then sized from the time the rows took
    let mut size = workers;
    while out.len() < m {
        let (start, end) = (out.len(), (out.len() + size).min(m));
        let t0 = std::time::Instant::now();
        let block: Vec<Result<T>> =
            py.detach(|| pool.install(|| (start..end).into_par_iter().map(&f).collect()));
        let took = t0.elapsed().as_secs_f64();
        for r in block {
            out.push(r?);
        }
        py.check_signals()?;
        let rows = (end - start) as f64;
        let fits = if took > 0.0 {
            SIGNAL_CHECK.as_secs_f64() / took * rows
        } else {
            f64::INFINITY
        };
        let most = (8 * size).min(MAX_BLOCK).max(workers);
        size = (fits as usize).clamp(workers, most);
    }
    Ok(out)
}

fn parse_settings(obj: Option<&Bound<'_, PyAny>>) -> Result<ModelSettings> {
    let Some(obj) = obj.filter(|o| !o.is_none()) else {
        return Ok(ModelSettings::default());
    };
    let settings: ModelSettings =
        convert::from_python(obj).map_err(|message| ModelError::Parse {
            what: "model settings",
            source_name: "<dict>".to_string(),
            message,
        })?;
    settings.validate()?;
    Ok(settings)
}

/// `(6,)` `[fx, fy, fz, mx, my, mz]` (N, N m, world frame) to a wrench.
pub fn wrench_of(v: &[f64]) -> Wrench {
    Wrench {
        force: Vector3::new(v[0], v[1], v[2]),
        moment: Vector3::new(v[3], v[4], v[5]),
    }
}

fn wrench_arg(obj: Option<&Bound<'_, PyAny>>) -> PyResult<Option<Wrench>> {
    match obj.filter(|o| !o.is_none()) {
        None => Ok(None),
        Some(o) => Ok(Some(wrench_of(&vector(o, "wrench", 6)?))),
    }
}

/// Errors with `NotFiniteError` naming `argument` (the Python name; the Rust solver would name
/// its own argument) for a NaN or infinite entry.
fn check_finite(argument: &'static str, v: &[f64], row: Option<usize>) -> Result<()> {
    match v.iter().position(|x| !x.is_finite()) {
        None => Ok(()),
        Some(index) => {
            let e = ModelError::NotFinite {
                argument,
                index,
                value: v[index],
            };
            Err(match row {
                Some(r) => Error::Row(r, e),
                None => Error::Model(e),
            })
        }
    }
}

/// Cold solve, or warm from `psi0`.
fn solve_one(
    m: &Model,
    q: &[f64],
    psi0: Option<&[f64]>,
    w: Option<&Wrench>,
) -> ctr_model::Result<Equilibrium> {
    match psi0 {
        Some(g) => solve_from(&m.robot, &m.settings, q, g, w),
        None => solve(&m.robot, &m.settings, q, w),
    }
}

/// Errors with `ConvergenceError` unless `eq` satisfies the boundary conditions.
pub fn require_solution(eq: &Equilibrium, row: Option<usize>) -> Result<()> {
    if eq.status.is_solution() {
        Ok(())
    } else {
        Err(Error::Convergence(
            format!(
                "the boundary value problem did not converge at q = {:?} (residual {:.3e} 1/m \
                 after {} Newton iterations); no Jacobian or compliance of a non-equilibrium",
                eq.q(),
                eq.residual_norm,
                eq.iterations
            ),
            row,
        ))
    }
}

/// The tip Jacobian (3 x 2N, row-major) at a solution.
pub fn jacobian_of(m: &Model, eq: &Equilibrium, row: Option<usize>) -> Result<Vec<f64>> {
    require_solution(eq, row)?;
    let j = tip_jacobian(&m.robot, &m.settings, eq)?;
    Ok(convert::block(&j, 3, m.robot.n_joints()))
}

/// Reads a `frame` argument: `"spatial"` (world coordinates, the hybrid convention) or
/// `"body"` (tip-frame coordinates).
pub fn frame_arg(frame: &str) -> PyResult<Frame> {
    match frame {
        "spatial" => Ok(Frame::Spatial),
        "body" => Ok(Frame::Body),
        other => Err(PyValueError::new_err(format!(
            "`frame`: expected \"spatial\" (world coordinates: the tip point's velocity and the \
             tip frame's angular velocity) or \"body\" (both in the tip frame), got {other:?}"
        ))),
    }
}

/// A `frame` argument from Python (`from_py_with`): a str naming the frame, else a
/// `TypeError` that names the argument.
pub fn frame_from_py(obj: &Bound<'_, PyAny>) -> PyResult<Frame> {
    match obj.extract::<String>() {
        Ok(s) => frame_arg(&s),
        Err(_) => Err(PyTypeError::new_err(format!(
            "`frame`: expected \"spatial\" or \"body\", got {}",
            obj.get_type().name()?
        ))),
    }
}

/// The pose Jacobian (6 x 2N, row-major: linear then angular velocity) at a solution.
pub fn pose_jacobian_of(
    m: &Model,
    eq: &Equilibrium,
    row: Option<usize>,
    frame: Frame,
) -> Result<Vec<f64>> {
    require_solution(eq, row)?;
    let j = pose_jacobian(&m.robot, &m.settings, eq, frame)?;
    Ok(convert::block(&j, 6, m.robot.n_joints()))
}

/// The 6 x 6 compliance (row-major: rows displacement then rotation, columns force then
/// moment) at a solution.
pub fn pose_compliance_of(
    m: &Model,
    eq: &Equilibrium,
    row: Option<usize>,
    frame: Frame,
) -> Result<Vec<f64>> {
    require_solution(eq, row)?;
    let c = pose_compliance(&m.robot, &m.settings, eq, frame)?;
    Ok(convert::block(&c, 6, 6))
}

/// The compliance matrix (3 x 3, row-major) at a solution.
pub fn compliance_of(m: &Model, eq: &Equilibrium, row: Option<usize>) -> Result<Vec<f64>> {
    require_solution(eq, row)?;
    let c = compliance(&m.robot, &m.settings, eq)?;
    Ok(convert::block(&c, 3, 3))
}

/// A concentric tube robot: a validated description (tubes innermost first, joint limits) and
/// the numerical settings of its solves. Immutable; safe to share between threads.
///
/// Joints are `q = [beta_1..beta_N, theta_1..theta_N]` (m, rad); wrenches
/// `[fx, fy, fz, mx, my, mz]` (N, N m) at the tip of tube 1 in the world frame.
#[pyclass(frozen, module = "ctr._ctr", name = "Robot")]
pub struct PyRobot {
    /// The shared robot and settings.
    pub model: Arc<Model>,
}

impl PyRobot {
    fn build(config: RobotConfig, settings: ModelSettings) -> Result<PyRobot> {
        Ok(PyRobot {
            model: Arc::new(Model {
                robot: Robot::new(config)?,
                settings,
            }),
        })
    }

    fn n(&self) -> usize {
        self.model.robot.n_tubes()
    }

    fn q_arg(&self, obj: &Bound<'_, PyAny>, name: &str) -> PyResult<Vec<f64>> {
        vector(obj, name, 2 * self.n())
    }

    /// `psi0` of a single solve: N entries, or N + 2 (with the moment unknowns) when loaded.
    fn psi0_arg(&self, obj: Option<&Bound<'_, PyAny>>, loaded: bool) -> PyResult<Option<Vec<f64>>> {
        let n = self.n();
        let psi0 = match obj.filter(|o| !o.is_none()) {
            None => return Ok(None),
            Some(o) if loaded => {
                convert::array(o, "psi0", &[&[Dim::Fixed(n)], &[Dim::Fixed(n + 2)]])?.data
            }
            Some(o) => vector(o, "psi0", n)?,
        };
        check_finite("psi0", &psi0, None)?;
        Ok(Some(psi0))
    }

    fn solve_arg(
        &self,
        py: Python<'_>,
        q: &Bound<'_, PyAny>,
        psi0: Option<&Bound<'_, PyAny>>,
        wrench: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<Equilibrium> {
        let q = self.q_arg(q, "q")?;
        let w = wrench_arg(wrench)?;
        let psi0 = self.psi0_arg(psi0, w.is_some_and(|w| !w.is_zero()))?;
        let model = self.model.clone();
        let eq = py
            .detach(move || solve_one(&model, &q, psi0.as_deref(), w.as_ref()))
            .map_err(Error::from)?;
        Ok(eq)
    }

    /// Solves every row of `q` (cold, or warm from `psi0`) on `threads` threads; the results
    /// in row order.
    /// Solves every row of `q`; with [`OnError::Raise`] the first failing row's error is
    /// raised, with [`OnError::Nan`] each row keeps its own result. Returns the joints read
    /// and the rows.
    fn solve_rows(
        &self,
        py: Python<'_>,
        q: &Bound<'_, PyAny>,
        psi0: Option<&Bound<'_, PyAny>>,
        wrench: Option<&Bound<'_, PyAny>>,
        threads: Threads,
        on_error: OnError,
    ) -> PyResult<(Vec<f64>, Vec<Row>)> {
        let n = self.n();
        let (q, m) = rows(q, "q", 2 * n)?;
        let psi0 = broadcast_rows(psi0, "psi0", m, n)?;
        if let (Some(p), OnError::Raise) = (&psi0, on_error) {
            for (r, row) in p.iter().enumerate() {
                check_finite("psi0", row, Some(r))?;
            }
        }
        let w = broadcast_rows(wrench, "wrench", m, 6)?;
        let model = self.model.clone();
        let qr = &q;
        let rows = rows_parallel(py, m, threads, |r| {
            let w = w.as_ref().map(|w| wrench_of(&w[r]));
            let g = psi0.as_ref().map(|p| p[r].as_slice());
            // with on_error="nan" a non-finite initial guess is that row's error
            let row = match g.map(|g| check_finite("psi0", g, Some(r))) {
                Some(Err(e)) => Err(e),
                _ => solve_one(&model, &qr[r * 2 * n..(r + 1) * 2 * n], g, w.as_ref())
                    .map_err(at_row(r)),
            };
            match on_error {
                OnError::Raise => row.map(Ok),
                OnError::Nan => Ok(row),
            }
        })?;
        Ok((q, rows))
    }

    /// The (R, K) blocks of `f` at every row of `q`, by [`Self::solve_rows`]: with
    /// [`OnError::Nan`] a row without a solution, or unconverged, is a NaN block.
    #[allow(clippy::too_many_arguments)]
    fn derivative_rows<'py>(
        &self,
        py: Python<'py>,
        q: &Bound<'py, PyAny>,
        wrench: Option<&Bound<'py, PyAny>>,
        threads: Option<&Bound<'py, PyAny>>,
        on_error: OnError,
        (nrows, cols): (usize, usize),
        f: impl Fn(&Model, &Equilibrium, Option<usize>) -> Result<Vec<f64>> + Send + Sync,
    ) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
        let threads = threads_arg(threads)?;
        let (_, rows) = self.solve_rows(py, q, None, wrench, threads, on_error)?;
        let m = rows.len();
        let model = self.model.clone();
        let blocks = rows_parallel(py, m, threads, |r| match (&rows[r], on_error) {
            (Ok(eq), OnError::Raise) => f(&model, eq, Some(r)),
            (Ok(eq), OnError::Nan) if eq.status.is_solution() => {
                Ok(f(&model, eq, Some(r)).unwrap_or_else(|_| vec![f64::NAN; nrows * cols]))
            }
            _ => Ok(vec![f64::NAN; nrows * cols]),
        })?;
        out(py, &[m, nrows, cols], blocks.concat())
    }
}

/// What a batch call does with a row that cannot be solved (its `on_error` argument).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum OnError {
    /// Raise the first failing row's error (the default).
    Raise,
    /// Keep the row: NaN numbers, status `invalid`, its exception in `errors`.
    Nan,
}

/// An `on_error` argument from Python (`from_py_with`): a str, else a `TypeError` that names
/// the argument.
pub(crate) fn on_error_from_py(obj: &Bound<'_, PyAny>) -> PyResult<OnError> {
    match obj.extract::<String>() {
        Ok(s) => OnError::parse(&s),
        Err(_) => Err(PyTypeError::new_err(format!(
            "`on_error`: expected \"raise\" or \"nan\", got {}",
            obj.get_type().name()?
        ))),
    }
}

impl OnError {
    /// Reads `on_error`: `"raise"` or `"nan"`.
    pub(crate) fn parse(s: &str) -> PyResult<OnError> {
        match s {
            "raise" => Ok(OnError::Raise),
            "nan" => Ok(OnError::Nan),
            other => Err(PyValueError::new_err(format!(
                "`on_error`: expected \"raise\" (raise the first failing row's error) or \"nan\" \
                 (keep every row; a row that cannot be solved holds NaN and its error), got {other:?}"
            ))),
        }
    }
}

#[pymethods]
impl PyRobot {
    /// Reads, parses and validates a TOML robot description file (see
    /// `config/robots/khadem2020.toml`). `settings`: a dict of `ModelSettings` fields.
    #[staticmethod]
    #[pyo3(signature = (path, settings=None))]
    fn from_toml(path: PathBuf, settings: Option<&Bound<'_, PyAny>>) -> PyResult<PyRobot> {
        let settings = parse_settings(settings)?;
        let config = RobotConfig::from_toml_file(&path).map_err(Error::from)?;
        Ok(PyRobot::build(config, settings)?)
    }

    /// Parses and validates a TOML robot description given as text.
    #[staticmethod]
    #[pyo3(signature = (text, source_name="<string>", settings=None))]
    fn from_toml_str(
        text: &str,
        source_name: &str,
        settings: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<PyRobot> {
        let settings = parse_settings(settings)?;
        let config = RobotConfig::from_toml_str(text, source_name).map_err(Error::from)?;
        Ok(PyRobot::build(config, settings)?)
    }

    /// Validates a robot description given as a dict with the fields of the TOML file
    /// (`{"tubes": [{...}, ...], "limits": {...}}`).
    #[staticmethod]
    #[pyo3(signature = (d, settings=None))]
    fn from_dict(d: &Bound<'_, PyAny>, settings: Option<&Bound<'_, PyAny>>) -> PyResult<PyRobot> {
        let settings = parse_settings(settings)?;
        let config: RobotConfig = convert::from_python(d).map_err(|message| {
            Error::from(ModelError::Parse {
                what: "robot description",
                source_name: "<dict>".to_string(),
                message,
            })
        })?;
        Ok(PyRobot::build(config, settings)?)
    }

    /// The three-tube robot of Khadem et al. (T-RO 2020), Table I, with the project's limits.
    #[staticmethod]
    #[pyo3(signature = (settings=None))]
    fn khadem2020(settings: Option<&Bound<'_, PyAny>>) -> PyResult<PyRobot> {
        let settings = parse_settings(settings)?;
        Ok(PyRobot::build(RobotConfig::khadem2020(), settings)?)
    }

    /// A copy with other numerical settings (dict of `ModelSettings` fields; missing fields
    /// take their defaults).
    fn with_settings(&self, settings: &Bound<'_, PyAny>) -> PyResult<PyRobot> {
        let settings = parse_settings(Some(settings))?;
        Ok(PyRobot::build(self.model.robot.config().clone(), settings)?)
    }

    /// A copy with each tube's Young's and shear moduli scaled by the given factors (N each).
    fn with_scaled_moduli(
        &self,
        e_scale: &Bound<'_, PyAny>,
        g_scale: &Bound<'_, PyAny>,
    ) -> PyResult<PyRobot> {
        let e = vector(e_scale, "e_scale", self.n())?;
        let g = vector(g_scale, "g_scale", self.n())?;
        let robot = self
            .model
            .robot
            .with_scaled_moduli(&e, &g)
            .map_err(Error::from)?;
        Ok(PyRobot {
            model: Arc::new(Model {
                robot,
                settings: self.model.settings,
            }),
        })
    }

    /// The robot's name.
    #[getter]
    fn name(&self) -> &str {
        self.model.robot.name()
    }

    /// Number of tubes N.
    #[getter]
    fn n_tubes(&self) -> usize {
        self.n()
    }

    /// Number of joints 2N.
    #[getter]
    fn n_joints(&self) -> usize {
        2 * self.n()
    }

    /// The validated joint limits (defaults filled in), keyed like the TOML `[limits]` table.
    #[getter]
    fn limits<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let l = self.model.robot.limits();
        let d = PyDict::new(py);
        d.set_item(
            "min_base_m",
            out(py, &[l.min_base.len()], l.min_base.clone())?,
        )?;
        d.set_item("entry_margin_m", l.entry_margin)?;
        d.set_item("collar_gap_m", l.collar_gap)?;
        d.set_item("tip_gap_m", l.tip_gap)?;
        d.set_item("max_translation_rate_m_s", l.max_translation_rate)?;
        d.set_item("max_rotation_rate_rad_s", l.max_rotation_rate)?;
        match &l.rotation_range {
            Some(r) => {
                let flat = r.iter().flatten().copied().collect();
                d.set_item("rotation_range_rad", out(py, &[r.len(), 2], flat)?)?
            }
            None => d.set_item("rotation_range_rad", py.None())?,
        }
        Ok(d)
    }

    /// The tubes, innermost first, with their derived quantities: `name`, `length_m`,
    /// `curved_length_m`, `curvature_1_m` (2,), `bending_stiffness_n_m2`,
    /// `torsional_stiffness_n_m2`.
    #[getter]
    fn tubes<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyList>> {
        let list = PyList::empty(py);
        for t in self.model.robot.tubes() {
            let d = PyDict::new(py);
            d.set_item("name", &t.name)?;
            d.set_item("length_m", t.length)?;
            d.set_item("curved_length_m", t.curved_length)?;
            d.set_item("curvature_1_m", out(py, &[2], t.curvature.to_vec())?)?;
            d.set_item("bending_stiffness_n_m2", t.bending_stiffness)?;
            d.set_item("torsional_stiffness_n_m2", t.torsional_stiffness)?;
            list.append(d)?;
        }
        Ok(list)
    }

    /// The description as a dict (the fields of the TOML file); `Robot.from_dict` accepts it.
    #[getter]
    fn config<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        Ok(pythonize(py, self.model.robot.config())?)
    }

    /// The numerical settings as a dict (`ModelSettings` fields).
    #[getter]
    fn settings<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        Ok(pythonize(py, &self.model.settings)?)
    }

    /// The description as TOML text (round-trips through `Robot.from_toml_str`).
    fn to_toml(&self) -> String {
        self.model.robot.config().to_toml_string()
    }

    /// Checks `q` (2N,) against the kinematic ordering of the tubes; raises
    /// `InvalidJointError` naming the violated inequality.
    fn check_joints(&self, q: &Bound<'_, PyAny>) -> PyResult<()> {
        let q = self.q_arg(q, "q")?;
        self.model.robot.check_joints(&q).map_err(Error::from)?;
        Ok(())
    }

    /// Checks `q` (2N,) against every joint limit, as `ctr-control fk` checks each of its rows
    /// (one implementation, `ctr_model::Robot::check_limits`): first the kinematic ordering
    /// (as `check_joints`, raising `InvalidJointError`), then the robot's `[limits]` in this
    /// order: `min_base_m` per tube, `entry_margin_m`, `collar_gap_m` and `tip_gap_m` per pair,
    /// `rotation_range_rad` per tube; the first broken one raises `JointLimitError` (a subclass
    /// of `InvalidJointError`) with the limit, the tube, the value, the bound and the amount.
    fn check_limits(&self, q: &Bound<'_, PyAny>) -> PyResult<()> {
        let q = self.q_arg(q, "q")?;
        self.model.robot.check_limits(&q).map_err(Error::from)?;
        Ok(())
    }

    /// Where `check_limits` passes: `q` (2N,) gives a bool, `q` (M, 2N) a bool array (M,)
    /// (a row with a NaN is outside). Wrong shapes raise `DimensionError`.
    fn within_limits<'py>(
        &self,
        py: Python<'py>,
        q: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let nj = 2 * self.n();
        let a = convert::array(
            q,
            "q",
            &[&[Dim::Fixed(nj)], &[Dim::Any("M"), Dim::Fixed(nj)]],
        )?;
        let robot = &self.model.robot;
        let inside: Vec<bool> = a
            .data
            .chunks(nj)
            .map(|row| robot.check_limits(row).is_ok())
            .collect();
        if a.shape.len() == 1 {
            Ok(pyo3::types::PyBool::new(py, inside[0])
                .to_owned()
                .into_any())
        } else {
            Ok(out(py, &[inside.len()], inside)?.into_any())
        }
    }

    /// `m` joint vectors (m, 2N) drawn uniformly within every joint limit (`within_limits`
    /// holds for each; rotations in the robot's `rotation_range_rad`, or in [-pi, pi) without
    /// one), reproducibly from `seed` (ChaCha8, as the Rust reference data).
    #[pyo3(signature = (m, seed=0))]
    fn sample_joints<'py>(
        &self,
        py: Python<'py>,
        #[pyo3(from_py_with = convert::int_arg::m)] m: usize,
        #[pyo3(from_py_with = convert::int_arg::seed)] seed: u64,
    ) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
        if m > MAX_SAMPLES {
            return Err(PyValueError::new_err(format!(
                "`m`: expected at most {MAX_SAMPLES} samples per call, got {m}"
            )));
        }
        let nj = 2 * self.n();
        let model = self.model.clone();
        let data = py.detach(move || {
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
            let mut data = Vec::with_capacity(m * nj);
            for _ in 0..m {
                let q = random_valid_q(&model.robot, || rng.random::<f64>())?;
                data.extend_from_slice(&q[..nj]);
            }
            Some(data)
        });
        match data {
            Some(d) => out(py, &[m, nj], d),
            None => Err(PyRuntimeError::new_err(
                "sample_joints: the joint limits leave no room for a configuration",
            )),
        }
    }

    /// Solves the boundary value problem at `q` (2N,): cold (continuation from the aligned
    /// configuration) or warm from `psi0` (N,), with an optional tip `wrench` (6,). An
    /// unconverged solve is a value (`converged` False), not an error.
    #[pyo3(signature = (q, psi0=None, wrench=None))]
    fn solve(
        &self,
        py: Python<'_>,
        q: &Bound<'_, PyAny>,
        psi0: Option<&Bound<'_, PyAny>>,
        wrench: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<Solution> {
        let eq = self.solve_arg(py, q, psi0, wrench)?;
        Ok(Solution::new(self.model.clone(), eq))
    }

    /// The load-free initial value problem for joints `q` (2N,) and base torsions `psi` (N,):
    /// tip pose, distal residuals and energy.
    fn solve_ivp(
        &self,
        py: Python<'_>,
        q: &Bound<'_, PyAny>,
        psi: &Bound<'_, PyAny>,
    ) -> PyResult<IvpResult> {
        let q = self.q_arg(q, "q")?;
        let psi = vector(psi, "psi", self.n())?;
        let model = self.model.clone();
        let sol = py
            .detach(move || ivp(&model.robot, &model.settings, &q, &psi))
            .map_err(Error::from)?;
        Ok(IvpResult::new(sol, None))
    }

    /// As `solve_ivp`, with the exact derivatives of tip and residuals with respect to
    /// `[beta, theta, psi]` (`dtip` (3, 3N), `dresidual` (N, 3N)).
    fn ivp_derivatives(
        &self,
        py: Python<'_>,
        q: &Bound<'_, PyAny>,
        psi: &Bound<'_, PyAny>,
    ) -> PyResult<IvpResult> {
        let n = self.n();
        let q = self.q_arg(q, "q")?;
        let psi = vector(psi, "psi", n)?;
        let (q_copy, psi_copy) = (q.clone(), psi.clone());
        let model = self.model.clone();
        let d = py.detach(move || {
            let mut d = ctr_model::IvpDerivatives::default();
            ivp_derivatives(&model.robot, &model.settings, &q, &psi, &mut d).map(|()| d)
        });
        let d = d.map_err(Error::from)?;
        if let Some(quantity) = d.value.non_finite() {
            return Err(Error::from(ModelError::Overflow {
                quantity,
                q: q_copy,
                psi: psi_copy,
            })
            .into());
        }
        let dtip = convert::block(&d.dtip, 3, 3 * n);
        let dres = convert::block(&d.dresidual, n, 3 * n);
        Ok(IvpResult::new(d.value, Some((dtip, dres))))
    }

    /// Samples the load-free backbone of `(q, psi)` at most `step` metres apart (and at every
    /// segment boundary): positions, frames, torsions and twists along s.
    fn backbone(
        &self,
        py: Python<'_>,
        q: &Bound<'_, PyAny>,
        psi: &Bound<'_, PyAny>,
        step: f64,
    ) -> PyResult<Backbone> {
        let q = self.q_arg(q, "q")?;
        let psi = vector(psi, "psi", self.n())?;
        Backbone::compute(py, self.model.clone(), q, psi, step)
    }

    /// The tip Jacobian d(tip)/dq (3, 2N) at the solution for `q` (see `solve`); raises
    /// `ConvergenceError` when the solve does not converge.
    #[pyo3(signature = (q, psi0=None, wrench=None))]
    fn jacobian<'py>(
        &self,
        py: Python<'py>,
        q: &Bound<'py, PyAny>,
        psi0: Option<&Bound<'py, PyAny>>,
        wrench: Option<&Bound<'py, PyAny>>,
    ) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
        let eq = self.solve_arg(py, q, psi0, wrench)?;
        let model = self.model.clone();
        let j = py.detach(move || jacobian_of(&model, &eq, None))?;
        out(py, &[3, 2 * self.n()], j)
    }

    /// The compliance d(tip)/d(tip force) (3, 3) in m/N at the solution for `q`; raises
    /// `ConvergenceError` when the solve does not converge.
    #[pyo3(signature = (q, psi0=None, wrench=None))]
    fn compliance<'py>(
        &self,
        py: Python<'py>,
        q: &Bound<'py, PyAny>,
        psi0: Option<&Bound<'py, PyAny>>,
        wrench: Option<&Bound<'py, PyAny>>,
    ) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
        let eq = self.solve_arg(py, q, psi0, wrench)?;
        let model = self.model.clone();
        let c = py.detach(move || compliance_of(&model, &eq, None))?;
        out(py, &[3, 3], c)
    }

    /// The pose Jacobian (6, 2N) at the solution for `q` (see `solve`): rows 0..3 the tip
    /// point's linear velocity, rows 3..6 the tip frame's angular velocity, per unit joint
    /// rate (columns `[beta, theta]`). `frame="spatial"`: world coordinates (the hybrid
    /// convention of CTR papers; rows 0..3 equal `jacobian`); `"body"`: tip-frame coordinates
    /// (`blockdiag(R^T, R^T)` times the spatial one, `R` = `rotation`). Exact (implicit function
    /// theorem); raises `ConvergenceError` when the solve does not converge.
    #[pyo3(signature = (q, psi0=None, wrench=None, *, frame=Frame::Spatial), text_signature = "($self, q, psi0=None, wrench=None, *, frame='spatial')")]
    fn pose_jacobian<'py>(
        &self,
        py: Python<'py>,
        q: &Bound<'py, PyAny>,
        psi0: Option<&Bound<'py, PyAny>>,
        wrench: Option<&Bound<'py, PyAny>>,
        #[pyo3(from_py_with = frame_from_py)] frame: Frame,
    ) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
        let eq = self.solve_arg(py, q, psi0, wrench)?;
        let model = self.model.clone();
        let j = py.detach(move || pose_jacobian_of(&model, &eq, None, frame))?;
        out(py, &[6, 2 * self.n()], j)
    }

    /// The 6 x 6 compliance at the solution for `q`: the tip's small displacement (m) and
    /// rotation vector (rad) per change of the tip force (N) and moment (N m), the top-left
    /// block `compliance`. `frame="spatial"`: world components (a dead load, its moment about
    /// the tip); `"body"`: displacement, rotation and wrench in the tip frame. Symmetric when
    /// the tip moment is zero. Raises `ConvergenceError` when the solve does not converge.
    #[pyo3(signature = (q, psi0=None, wrench=None, *, frame=Frame::Spatial), text_signature = "($self, q, psi0=None, wrench=None, *, frame='spatial')")]
    fn pose_compliance<'py>(
        &self,
        py: Python<'py>,
        q: &Bound<'py, PyAny>,
        psi0: Option<&Bound<'py, PyAny>>,
        wrench: Option<&Bound<'py, PyAny>>,
        #[pyo3(from_py_with = frame_from_py)] frame: Frame,
    ) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
        let eq = self.solve_arg(py, q, psi0, wrench)?;
        let model = self.model.clone();
        let c = py.detach(move || pose_compliance_of(&model, &eq, None, frame))?;
        out(py, &[6, 6], c)
    }

    /// Every equilibrium found at `q` from the cold solve and `n_starts` further initial
    /// guesses spread over `[-psi_range, psi_range]^N` (1/m), without duplicates, sorted by
    /// energy; each with its stability.
    #[pyo3(signature = (q, wrench=None, n_starts=16, psi_range=5.0))]
    fn equilibria(
        &self,
        py: Python<'_>,
        q: &Bound<'_, PyAny>,
        wrench: Option<&Bound<'_, PyAny>>,
        #[pyo3(from_py_with = convert::int_arg::n_starts)] n_starts: usize,
        psi_range: f64,
    ) -> PyResult<Vec<Solution>> {
        if !(psi_range.is_finite() && psi_range > 0.0) {
            return Err(PyValueError::new_err(format!(
                "`psi_range`: expected a finite value > 0 (1/m), got {psi_range}"
            )));
        }
        if n_starts > MAX_STARTS {
            return Err(PyValueError::new_err(format!(
                "`n_starts`: expected at most {MAX_STARTS}, got {n_starts}"
            )));
        }
        let q = self.q_arg(q, "q")?;
        let w = wrench_arg(wrench)?;
        let model = self.model.clone();
        let all = py
            .detach(move || {
                equilibria(
                    &model.robot,
                    &model.settings,
                    &q,
                    w.as_ref(),
                    n_starts,
                    psi_range,
                )
            })
            .map_err(Error::from)?;
        Ok(all
            .into_iter()
            .map(|eq| Solution::new(self.model.clone(), eq))
            .collect())
    }

    /// Branch following along the joint path `q_path` (M, 2N), as the robot moves: row 0 is
    /// solved cold (or followed from `start`, a solution of this robot), every further row by
    /// continuation from the previous solution; a row is solved cold after an unconverged row
    /// and when it is not the next point of the same motion (a step beyond
    /// `ctr_model::PATH_STEP`: 20 mm, 1 rad, 0.25 N or 0.01 N m), as `ctr-control fk` does.
    /// Snaps (the branch ends at a fold) are reported per row (`snapped`, `snap_indices`).
    /// `wrench`: (6,) for every row or (M, 6). Runs without the GIL, row after row on the
    /// calling thread (each row goes on from the one before; for many independent rows use
    /// `solve_batch`).
    #[pyo3(signature = (q_path, wrench=None, start=None))]
    fn follow(
        &self,
        py: Python<'_>,
        q_path: &Bound<'_, PyAny>,
        wrench: Option<&Bound<'_, PyAny>>,
        start: Option<&Bound<'_, Solution>>,
    ) -> PyResult<SolutionBatch> {
        let n = self.n();
        let (q, m) = rows(q_path, "q_path", 2 * n)?;
        let w = broadcast_rows(wrench, "wrench", m, 6)?;
        let start = match start {
            None => None,
            Some(s) => {
                let s = s.get();
                if !s.model.same_robot(&self.model) {
                    return Err(PyValueError::new_err(
                        "`start`: a solution of another robot",
                    ));
                }
                Some(s.eq)
            }
        };
        let model = self.model.clone();
        let (robot, settings) = (&model.robot, &model.settings);
        let mut prev = start;
        let eqs = rows_detached(py, m, |r| {
            let qr = &q[r * 2 * n..(r + 1) * 2 * n];
            let wr = w.as_ref().map(|w| wrench_of(&w[r]));
            let eq = follow_or_solve(robot, settings, prev.as_ref(), qr, wr.as_ref())
                .map_err(at_row(r))?;
            prev = Some(eq);
            Ok(eq)
        })?;
        Ok(SolutionBatch::new(self.model.clone(), eqs))
    }

    /// `solve` for every row of `q` (M, 2N), independently; `psi0` (N,) or (M, N), `wrench`
    /// (6,) or (M, 6). Equals the loop over `solve`. Runs without the GIL, the rows in
    /// parallel on `threads` threads: None (the default) uses one thread per core (a pool
    /// shared by every call; `RAYON_NUM_THREADS` sets its size), an integer from 1 to 1024
    /// that many (1: the calling thread alone). The results are in row order and the same for
    /// every thread count; Ctrl-C stops the batch. `on_error="raise"` (the default) raises the
    /// first failing row's error (its `row` attribute names it); `on_error="nan"` keeps every
    /// row: one that cannot be solved (joints that break the tube ordering, NaN) holds NaN,
    /// status `invalid`, and its exception in `errors`, so a grid keeps its shape.
    #[pyo3(signature = (q, psi0=None, wrench=None, *, threads=None, on_error=OnError::Raise), text_signature = "($self, q, psi0=None, wrench=None, *, threads=None, on_error='raise')")]
    fn solve_batch(
        &self,
        py: Python<'_>,
        q: &Bound<'_, PyAny>,
        psi0: Option<&Bound<'_, PyAny>>,
        wrench: Option<&Bound<'_, PyAny>>,
        threads: Option<&Bound<'_, PyAny>>,
        #[pyo3(from_py_with = on_error_from_py)] on_error: OnError,
    ) -> PyResult<SolutionBatch> {
        let threads = threads_arg(threads)?;
        let (q, rows) = self.solve_rows(py, q, psi0, wrench, threads, on_error)?;
        SolutionBatch::from_rows(py, self.model.clone(), &q, rows)
    }

    /// `solve_ivp` for every row of `q` (M, 2N) and `psi` (M, N); `threads` as in
    /// `solve_batch` (the rows in parallel, the results in row order and the same for every
    /// thread count).
    #[pyo3(signature = (q, psi, *, threads=None))]
    fn solve_ivp_batch(
        &self,
        py: Python<'_>,
        q: &Bound<'_, PyAny>,
        psi: &Bound<'_, PyAny>,
        threads: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<IvpBatch> {
        let threads = threads_arg(threads)?;
        let n = self.n();
        let (q, m) = rows(q, "q", 2 * n)?;
        let psi = convert::array(psi, "psi", &[&[Dim::Fixed(m), Dim::Fixed(n)]])?.data;
        let model = self.model.clone();
        let sols = rows_parallel(py, m, threads, |r| {
            ivp(
                &model.robot,
                &model.settings,
                &q[r * 2 * n..(r + 1) * 2 * n],
                &psi[r * n..(r + 1) * n],
            )
            .map_err(at_row(r))
        })?;
        Ok(IvpBatch::new(n, sols))
    }

    /// `jacobian` for every row of `q` (M, 2N): (M, 3, 2N); `threads` as in `solve_batch`.
    /// Every row is solved before the first Jacobian, so a row that cannot be solved is
    /// reported before an unconverged one. `on_error="nan"`: such rows (and unconverged ones)
    /// are NaN blocks instead of an error; `solve_batch(q, on_error="nan")` gives each row's
    /// reason (`errors`, `status`).
    #[pyo3(signature = (q, wrench=None, *, threads=None, on_error=OnError::Raise), text_signature = "($self, q, wrench=None, *, threads=None, on_error='raise')")]
    fn jacobian_batch<'py>(
        &self,
        py: Python<'py>,
        q: &Bound<'py, PyAny>,
        wrench: Option<&Bound<'py, PyAny>>,
        threads: Option<&Bound<'py, PyAny>>,
        #[pyo3(from_py_with = on_error_from_py)] on_error: OnError,
    ) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
        let cols = 2 * self.n();
        self.derivative_rows(py, q, wrench, threads, on_error, (3, cols), jacobian_of)
    }

    /// `compliance` for every row of `q` (M, 2N): (M, 3, 3) in m/N; `threads` and `on_error`
    /// as in `jacobian_batch`.
    #[pyo3(signature = (q, wrench=None, *, threads=None, on_error=OnError::Raise), text_signature = "($self, q, wrench=None, *, threads=None, on_error='raise')")]
    fn compliance_batch<'py>(
        &self,
        py: Python<'py>,
        q: &Bound<'py, PyAny>,
        wrench: Option<&Bound<'py, PyAny>>,
        threads: Option<&Bound<'py, PyAny>>,
        #[pyo3(from_py_with = on_error_from_py)] on_error: OnError,
    ) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
        self.derivative_rows(py, q, wrench, threads, on_error, (3, 3), compliance_of)
    }

    /// `pose_jacobian` for every row of `q` (M, 2N): (M, 6, 2N); `frame`, `threads` and
    /// `on_error` as in `pose_jacobian` and `jacobian_batch`.
    #[pyo3(signature = (q, wrench=None, *, frame=Frame::Spatial, threads=None, on_error=OnError::Raise), text_signature = "($self, q, wrench=None, *, frame='spatial', threads=None, on_error='raise')")]
    fn pose_jacobian_batch<'py>(
        &self,
        py: Python<'py>,
        q: &Bound<'py, PyAny>,
        wrench: Option<&Bound<'py, PyAny>>,
        #[pyo3(from_py_with = frame_from_py)] frame: Frame,
        threads: Option<&Bound<'py, PyAny>>,
        #[pyo3(from_py_with = on_error_from_py)] on_error: OnError,
    ) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
        let cols = 2 * self.n();
        self.derivative_rows(py, q, wrench, threads, on_error, (6, cols), |m, e, r| {
            pose_jacobian_of(m, e, r, frame)
        })
    }

    /// `pose_compliance` for every row of `q` (M, 2N): (M, 6, 6); `frame`, `threads` and
    /// `on_error` as in `pose_compliance` and `jacobian_batch`.
    #[pyo3(signature = (q, wrench=None, *, frame=Frame::Spatial, threads=None, on_error=OnError::Raise), text_signature = "($self, q, wrench=None, *, frame='spatial', threads=None, on_error='raise')")]
    fn pose_compliance_batch<'py>(
        &self,
        py: Python<'py>,
        q: &Bound<'py, PyAny>,
        wrench: Option<&Bound<'py, PyAny>>,
        #[pyo3(from_py_with = frame_from_py)] frame: Frame,
        threads: Option<&Bound<'py, PyAny>>,
        #[pyo3(from_py_with = on_error_from_py)] on_error: OnError,
    ) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
        self.derivative_rows(py, q, wrench, threads, on_error, (6, 6), |m, e, r| {
            pose_compliance_of(m, e, r, frame)
        })
    }

    /// Fits tube parameters (per tube E, G, precurvature, straight length; optionally the
    /// robot's pose in the measurement frame) to measured tips and unordered backbone points
    /// by bounded Levenberg-Marquardt (`ctr_model::calibrate`), starting from this robot.
    ///
    /// `data`: the CSV file of `ctr-control calibrate` (errors name the line and column; with
    /// `skip_bad_rows` bad rows are left out and listed in `rejected_rows`), or a dict with
    /// `q` (M, 2N), `tip` (M, 3), optional `backbone` ((M, P, 3) or a list of M (P_j, 3)
    /// arrays), `force` (M, 3) (N, robot frame) and `labels` (M str); errors name the
    /// argument and row. `free`: the parameters to fit, as names (`"youngs_modulus[2]"`,
    /// `"shear_modulus[1]"`, `"curvature[3]"`, `"straight_length[1]"`, `"base_position_x"`,
    /// `"base_rotation_z"`, ...) or dicts with `parameter`, `tube`, `min`, `max`; default: the
    /// settings' `free`, else E of tubes 2..N and G and curvature of every tube. `settings`: a
    /// dict of `CalibrationSettings` fields, a TOML file or None. Runs without the GIL.
    #[pyo3(signature = (data, free=None, settings=None, skip_bad_rows=false))]
    fn calibrate(
        &self,
        py: Python<'_>,
        data: &Bound<'_, PyAny>,
        free: Option<&Bound<'_, PyAny>>,
        settings: Option<&Bound<'_, PyAny>>,
        skip_bad_rows: bool,
    ) -> PyResult<crate::calibrate::Calibration> {
        crate::calibrate::calibrate(py, &self.model, data, free, settings, skip_bad_rows)
    }

    fn __eq__(&self, other: &Bound<'_, PyAny>) -> bool {
        match other.cast::<PyRobot>() {
            Ok(o) => {
                let o = &o.get().model;
                self.model.same_robot(o) && self.model.settings == o.settings
            }
            Err(_) => false,
        }
    }

    fn __repr__(&self) -> String {
        format!(
            "Robot(name={:?}, n_tubes={})",
            self.model.robot.name(),
            self.n()
        )
    }

    /// Pickles as its TOML text and settings (for process pools and Dask workers).
    fn __reduce__<'py>(slf: &Bound<'py, Self>) -> PyResult<Bound<'py, PyTuple>> {
        let py = slf.py();
        let me = slf.get();
        let ctor = py.get_type::<PyRobot>().getattr("from_toml_str")?;
        let args = PyTuple::new(
            py,
            [
                me.to_toml().into_pyobject(py)?.into_any(),
                "<pickle>".into_pyobject(py)?.into_any(),
                me.settings(py)?,
            ],
        )?;
        PyTuple::new(py, [ctor, args.into_any()])
    }

    fn __hash__(&self) -> u64 {
        use std::hash::{Hash, Hasher};
        let mut h = std::collections::hash_map::DefaultHasher::new();
        self.to_toml().hash(&mut h);
        format!("{:?}", self.model.settings).hash(&mut h);
        h.finish()
    }
}
