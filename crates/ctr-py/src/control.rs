//! The controllers of `ctr_mpc`: `ctr.Mpc` (the NMPC), `ctr.JacobianController` and
//! `ctr.DlsController` (the resolved-rate baselines), and their step result `ctr.ControlStep`.
//!
//! Settings are a dict of the Rust settings' fields, a TOML file path, or None (defaults);
//! they go through serde (pythonize or the Rust TOML reader) and the Rust validation. Every
//! step runs without the interpreter.

use std::path::PathBuf;
use std::sync::Arc;

use ctr_mpc::{
    ControlStep as RustStep, Controller, JacobianController as RustJacobian, JacobianLaw,
    JacobianSettings, Mpc as RustMpc, MpcError, MpcSettings, StepStatus,
};
use nalgebra::Vector3;
use numpy::PyArrayDyn;
use pyo3::exceptions::PyTypeError;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyMapping};
use pythonize::pythonize;
use serde::Serialize;
use serde::de::DeserializeOwned;

use crate::convert::{self, Dim, out, vector};
use crate::errors::Error;
use crate::model::{Model, PyRobot};

/// Settings as given from Python.
pub enum SettingsArg<'py> {
    /// None: the defaults.
    Default,
    /// A TOML file.
    Path(PathBuf),
    /// A mapping of field names to values.
    Dict(Bound<'py, PyAny>),
}

/// Sorts a `settings` argument into None, a mapping or a path.
///
/// # Errors
/// `TypeError` naming `name` for anything else.
pub fn settings_arg<'py>(
    obj: Option<&Bound<'py, PyAny>>,
    name: &str,
) -> PyResult<SettingsArg<'py>> {
    let Some(obj) = obj.filter(|o| !o.is_none()) else {
        return Ok(SettingsArg::Default);
    };
    if obj.cast::<PyMapping>().is_ok() {
        return Ok(SettingsArg::Dict(obj.clone()));
    }
    match obj.extract::<PathBuf>() {
        Ok(p) => Ok(SettingsArg::Path(p)),
        Err(_) => Err(PyTypeError::new_err(format!(
            "`{name}`: expected a dict of settings, a TOML file path or None, got {}",
            obj.get_type().name()?
        ))),
    }
}

/// A parse error of settings given as a dict, as the Rust crate reports TOML errors.
fn dict_error(what: &str, e: impl std::fmt::Display) -> Error {
    Error::Mpc(MpcError::Parse {
        source_name: format!("{what} <dict>"),
        message: e.to_string(),
    })
}

/// `base` with the entries of the mapping `d` put over it (missing fields keep `base`'s
/// values), through serde. A value the settings refuse is reported with its field.
pub fn over<T: Serialize + DeserializeOwned>(
    what: &str,
    base: &T,
    d: &Bound<'_, PyAny>,
) -> PyResult<T> {
    let py = d.py();
    let base_dict = pythonize(py, base)?.cast_into::<PyDict>()?;
    let merged = base_dict.copy()?;
    merged.update(d.cast::<PyMapping>()?)?;
    crate::convert::from_python::<T>(merged.as_any()).map_err(|e| dict_error(what, e).into())
}

/// NMPC settings from a `settings` argument, validated.
pub fn mpc_settings(obj: Option<&Bound<'_, PyAny>>) -> PyResult<MpcSettings> {
    let s = match settings_arg(obj, "settings")? {
        SettingsArg::Default => MpcSettings::default(),
        SettingsArg::Path(p) => MpcSettings::from_toml_file(&p).map_err(Error::from)?,
        SettingsArg::Dict(d) => over("mpc settings", &MpcSettings::default(), &d)?,
    };
    s.validate().map_err(Error::from)?;
    Ok(s)
}

/// Baseline settings over `base` from a `settings` argument, validated.
fn jacobian_settings(
    obj: Option<&Bound<'_, PyAny>>,
    base: &JacobianSettings,
) -> PyResult<JacobianSettings> {
    let s = match settings_arg(obj, "settings")? {
        SettingsArg::Default => base.clone(),
        SettingsArg::Path(p) => {
            JacobianSettings::from_toml_file_over(&p, base).map_err(Error::from)?
        }
        SettingsArg::Dict(d) => over("jacobian settings", base, &d)?,
    };
    s.validate().map_err(Error::from)?;
    Ok(s)
}

/// The NMPC's plan after a step (row-major).
struct Plan {
    /// Horizon K.
    k: usize,
    /// Tubes N.
    n: usize,
    /// Planned joints, K x 2N.
    q: Vec<f64>,
    /// Planned base torsions, K x N.
    psi: Vec<f64>,
    /// Predicted tips, K x 3.
    tips: Vec<f64>,
}

/// The result of one control step (`ctr_mpc::ControlStep`), with the NMPC's plan after it.
#[pyclass(frozen, module = "ctr._ctr", name = "ControlStep")]
pub struct ControlStep {
    step: RustStep,
    hold_reason: Option<String>,
    /// NMPC only.
    plan: Option<Plan>,
}

impl ControlStep {
    fn new(step: RustStep, mpc: Option<&RustMpc>) -> ControlStep {
        let hold_reason = match step.status {
            StepStatus::Hold(r) => Some(r.to_string()),
            _ => None,
        };
        let plan = mpc.map(|m| {
            let k = m.settings().horizon;
            let n = m.robot().n_tubes();
            let q = (0..k).flat_map(|i| m.plan_q(i).to_vec()).collect();
            let psi = (0..k).flat_map(|i| m.plan_psi(i).to_vec()).collect();
            let tips = (0..k)
                .flat_map(|i| convert::vec3(&m.predicted_tip(i)))
                .collect();
            Plan { k, n, q, psi, tips }
        });
        ControlStep {
            step,
            hold_reason,
            plan,
        }
    }
}

#[pymethods]
impl ControlStep {
    /// The joint target for the next sample (2N,), inside every limit (m, rad).
    #[getter]
    fn command<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
        out(py, &[self.step.n_joints], self.step.command().to_vec())
    }

    /// `converged`, `iterated`, `max_iterations`, `deadline`, `no_progress`, `clipped`, `ok`
    /// or `hold`.
    #[getter]
    fn status(&self) -> &'static str {
        self.step.status.as_str()
    }

    /// Why the step held the measured joints (status `hold`), else None.
    #[getter]
    fn hold_reason(&self) -> Option<&str> {
        self.hold_reason.as_deref()
    }

    /// SQP iterations (0 for the baselines).
    #[getter]
    fn iterations(&self) -> usize {
        self.step.iterations
    }

    /// Interior-point iterations of all QPs of the step.
    #[getter]
    fn qp_iterations(&self) -> u32 {
        self.step.qp_iterations
    }

    /// KKT residual of the last SQP iterate (0 for the baselines, NaN for a hold).
    #[getter]
    fn kkt_residual(&self) -> f64 {
        self.step.kkt_residual
    }

    /// Max-norm of the distal boundary conditions at the commanded step (1/m).
    #[getter]
    fn bc_residual(&self) -> f64 {
        self.step.bc_residual
    }

    /// Wall time of the step, including its preparation (s).
    #[getter]
    fn compute_time_s(&self) -> f64 {
        self.step.compute_time_s
    }

    /// NMPC: the planned joints after the step (K, 2N); row 0 is the command. None for the
    /// baselines.
    #[getter]
    fn plan_q<'py>(&self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyArrayDyn<f64>>>> {
        self.plan
            .as_ref()
            .map(|p| out(py, &[p.k, 2 * p.n], p.q.clone()))
            .transpose()
    }

    /// NMPC: the planned base torsions (K, N), 1/m. None for the baselines.
    #[getter]
    fn plan_psi<'py>(&self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyArrayDyn<f64>>>> {
        self.plan
            .as_ref()
            .map(|p| out(py, &[p.k, p.n], p.psi.clone()))
            .transpose()
    }

    /// NMPC: the predicted tips of the plan (K, 3), m (model tip plus the disturbance
    /// estimate, as of the last linearisation). None for the baselines.
    #[getter]
    fn predicted_tip<'py>(&self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyArrayDyn<f64>>>> {
        self.plan
            .as_ref()
            .map(|p| out(py, &[p.k, 3], p.tips.clone()))
            .transpose()
    }

    fn __repr__(&self) -> String {
        format!(
            "ControlStep(status={:?}, iterations={}, kkt_residual={:.2e}, compute_time_s={:.2e})",
            self.step.status.as_str(),
            self.step.iterations,
            self.step.kkt_residual,
            self.step.compute_time_s
        )
    }
}

/// The inputs of a step, checked for shape and dtype (lengths and finiteness are checked by
/// the Rust controller).
struct StepInputs {
    q: Vec<f64>,
    x: Vector3<f64>,
    reference: Vec<Vector3<f64>>,
}

fn step_inputs(
    n_joints: usize,
    horizon: usize,
    q_meas: &Bound<'_, PyAny>,
    x_meas: &Bound<'_, PyAny>,
    reference: &Bound<'_, PyAny>,
) -> PyResult<StepInputs> {
    let q = vector(q_meas, "q_meas", n_joints)?;
    let x = vector(x_meas, "x_meas", 3)?;
    let r = convert::array(
        reference,
        "reference",
        &[&[Dim::Fixed(horizon + 1), Dim::Fixed(3)]],
    )?;
    Ok(StepInputs {
        q,
        x: Vector3::new(x[0], x[1], x[2]),
        reference: r
            .data
            .chunks(3)
            .map(|c| Vector3::new(c[0], c[1], c[2]))
            .collect(),
    })
}

/// A controller object's configuration, for `simulate` to build its own copy of it.
pub(crate) enum ControllerSpec {
    /// A `ctr.Mpc`: its settings.
    Mpc(ctr_mpc::MpcSettings),
    /// A `ctr.JacobianController` or `ctr.DlsController`: its settings.
    Jacobian(JacobianSettings),
}

/// The robot and configuration of a controller object (`ctr.Mpc`, `ctr.JacobianController`,
/// `ctr.DlsController`), or None for anything else.
pub(crate) fn controller_spec(obj: &Bound<'_, PyAny>) -> Option<(Arc<Model>, ControllerSpec)> {
    if let Ok(m) = obj.cast::<PyMpc>() {
        let m = m.borrow();
        return Some((
            m.model.clone(),
            ControllerSpec::Mpc(m.inner.settings().clone()),
        ));
    }
    if let Ok(j) = obj.cast::<PyJacobianController>() {
        let j = j.borrow();
        return Some((
            j.model.clone(),
            ControllerSpec::Jacobian(j.inner.settings().clone()),
        ));
    }
    if let Ok(j) = obj.cast::<PyDlsController>() {
        let j = j.borrow();
        return Some((
            j.model.clone(),
            ControllerSpec::Jacobian(j.inner.settings().clone()),
        ));
    }
    None
}

/// The `robot` argument of a controller: a `ctr.Robot`, with an error that names the argument
/// and says how to make one from what was given (a path or a dict).
pub(crate) fn robot_arg(robot: &Bound<'_, PyAny>) -> PyResult<Arc<Model>> {
    match robot.cast::<PyRobot>() {
        Ok(r) => Ok(r.get().model.clone()),
        Err(_) => Err(PyTypeError::new_err(format!(
            "`robot`: expected a ctr.Robot (ctr.Robot.from_toml(path) reads a robot file, \
             ctr.Robot.from_dict(d) takes a dict), got {}",
            robot.get_type().name()?
        ))),
    }
}

/// The nonlinear MPC of Khadem et al. (T-RO 2020) by SQP (`ctr_mpc::Mpc`) for the nominal
/// `robot` (with its model settings). `settings`: a dict of `MpcSettings` fields, a TOML
/// file (`config/controllers/paper.toml`) or None for the defaults. `realtime`: the converged
/// mode stops at the settings' wall-clock `deadline_s`, as a real-time loop must (default);
/// False iterates to convergence or `max_iterations` only, so that results do not depend on the
/// machine's speed (as `simulate` does unless asked for real time).
#[pyclass(module = "ctr._ctr", name = "Mpc")]
pub struct PyMpc {
    model: Arc<Model>,
    inner: RustMpc,
}

#[pymethods]
impl PyMpc {
    #[new]
    #[pyo3(signature = (robot, settings=None, *, realtime=true))]
    fn new(
        robot: &Bound<'_, PyAny>,
        settings: Option<&Bound<'_, PyAny>>,
        realtime: bool,
    ) -> PyResult<PyMpc> {
        let model = robot_arg(robot)?;
        let settings = mpc_settings(settings)?;
        let mut inner =
            RustMpc::new(model.robot.clone(), model.settings, settings).map_err(Error::from)?;
        inner.set_wall_clock_deadline(realtime);
        Ok(PyMpc { model, inner })
    }

    /// Whether the converged mode stops at its wall-clock deadline (the `realtime` argument).
    #[getter]
    fn realtime(&self) -> bool {
        self.inner.wall_clock_deadline()
    }

    /// One control step (preparation, if not done, and feedback): `q_meas` (2N,) the measured
    /// joints, `x_meas` (3,) the measured tip (m), `reference` (K + 1, 3) the desired tip at
    /// `t_0, t_0 + Ts, .., t_0 + K Ts` (row 0 is not used by the NMPC). Solver trouble is a
    /// `hold` status, not an exception. Runs without the GIL.
    fn step(
        &mut self,
        py: Python<'_>,
        q_meas: &Bound<'_, PyAny>,
        x_meas: &Bound<'_, PyAny>,
        reference: &Bound<'_, PyAny>,
    ) -> PyResult<ControlStep> {
        let k = self.inner.settings().horizon;
        let inp = step_inputs(self.model.robot.n_joints(), k, q_meas, x_meas, reference)?;
        let inner = &mut self.inner;
        let step = py
            .detach(|| inner.feedback(&inp.q, &inp.x, &inp.reference))
            .map_err(Error::from)?;
        Ok(ControlStep::new(step, Some(&self.inner)))
    }

    /// The preparation step (shift the plan, linearise, assemble the QP) that may run after a
    /// command is out and before the next measurement; `step` runs it itself when it was not
    /// called. Runs without the GIL.
    fn prepare(&mut self, py: Python<'_>) -> PyResult<()> {
        let inner = &mut self.inner;
        py.detach(|| inner.prepare()).map_err(Error::from)?;
        Ok(())
    }

    /// Forgets the plan and the followed branch (e.g. after the robot was moved by hand).
    fn reset(&mut self) {
        Controller::reset(&mut self.inner);
    }

    /// A short name (`mpc-k5`, `mpc-k5-stable`).
    #[getter]
    fn name(&self) -> String {
        Controller::name(&self.inner)
    }

    /// Prediction horizon K (samples); `reference` has K + 1 rows.
    #[getter]
    fn horizon(&self) -> usize {
        Controller::horizon(&self.inner)
    }

    /// Sample period Ts (s).
    #[getter]
    fn sample_time(&self) -> f64 {
        Controller::sample_time(&self.inner)
    }

    /// The validated settings as a dict (`MpcSettings` fields).
    #[getter]
    fn settings<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        Ok(pythonize(py, self.inner.settings())?)
    }

    /// The nominal robot.
    #[getter]
    fn robot(&self) -> PyRobot {
        PyRobot {
            model: self.model.clone(),
        }
    }

    /// The current output-disturbance estimate (3,), m: measured minus model tip.
    #[getter]
    fn disturbance<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
        out(py, &[3], convert::vec3(&self.inner.disturbance()).to_vec())
    }

    fn __repr__(&self) -> String {
        format!(
            "Mpc(name={:?}, horizon={}, sample_time={})",
            Controller::name(&self.inner),
            self.inner.settings().horizon,
            self.inner.settings().sample_time_s
        )
    }
}

/// The step of a baseline: shape checks, then the Rust step without the GIL.
fn baseline_step(
    py: Python<'_>,
    model: &Model,
    inner: &mut RustJacobian,
    q_meas: &Bound<'_, PyAny>,
    x_meas: &Bound<'_, PyAny>,
    reference: &Bound<'_, PyAny>,
) -> PyResult<ControlStep> {
    let inp = step_inputs(model.robot.n_joints(), 1, q_meas, x_meas, reference)?;
    let step = py
        .detach(|| inner.step(&inp.q, &inp.x, &inp.reference))
        .map_err(Error::from)?;
    Ok(ControlStep::new(step, None))
}

macro_rules! baseline_class {
    ($rust:ident, $py:literal, $law:expr, $base:expr, $doc:literal) => {
        #[doc = $doc]
        #[pyclass(module = "ctr._ctr", name = $py)]
        pub struct $rust {
            model: Arc<Model>,
            inner: RustJacobian,
        }

        #[pymethods]
        impl $rust {
            #[new]
            #[pyo3(signature = (robot, settings=None))]
            fn new(
                robot: &Bound<'_, PyAny>,
                settings: Option<&Bound<'_, PyAny>>,
            ) -> PyResult<$rust> {
                let model = robot_arg(robot)?;
                let s = jacobian_settings(settings, &$base)?;
                if s.law != $law {
                    return Err(Error::Mpc(MpcError::InvalidSetting {
                        section: "jacobian",
                        field: "law".into(),
                        value: format!("{:?}", s.law),
                        constraint: format!(
                            "{} uses {:?}; use the other class for the other law",
                            $py, $law
                        ),
                    })
                    .into());
                }
                let inner = RustJacobian::new(model.robot.clone(), model.settings, s)
                    .map_err(Error::from)?;
                Ok($rust { model, inner })
            }

            /// One control step: `q_meas` (2N,) the measured joints, `x_meas` (3,) the
            /// measured tip (m), `reference` (2, 3) the desired tip now and one sample ahead.
            /// The command is clipped to the limits (status `clipped`). Runs without the GIL.
            fn step(
                &mut self,
                py: Python<'_>,
                q_meas: &Bound<'_, PyAny>,
                x_meas: &Bound<'_, PyAny>,
                reference: &Bound<'_, PyAny>,
            ) -> PyResult<ControlStep> {
                baseline_step(py, &self.model, &mut self.inner, q_meas, x_meas, reference)
            }

            /// Nothing to prepare for a baseline (for the same interface as `Mpc`).
            fn prepare(&mut self) -> PyResult<()> {
                Controller::prepare(&mut self.inner).map_err(Error::from)?;
                Ok(())
            }

            /// Forgets the followed branch.
            fn reset(&mut self) {
                Controller::reset(&mut self.inner);
            }

            /// `jacobian` or `dls`.
            #[getter]
            fn name(&self) -> String {
                Controller::name(&self.inner)
            }

            /// 1: `reference` has 2 rows.
            #[getter]
            fn horizon(&self) -> usize {
                Controller::horizon(&self.inner)
            }

            /// Sample period Ts (s).
            #[getter]
            fn sample_time(&self) -> f64 {
                Controller::sample_time(&self.inner)
            }

            /// The validated settings as a dict (`JacobianSettings` fields).
            #[getter]
            fn settings<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
                Ok(pythonize(py, self.inner.settings())?)
            }

            /// The nominal robot.
            #[getter]
            fn robot(&self) -> PyRobot {
                PyRobot {
                    model: self.model.clone(),
                }
            }

            fn __repr__(&self) -> String {
                format!(
                    "{}(sample_time={}, gain_1_s={})",
                    $py,
                    self.inner.settings().sample_time_s,
                    self.inner.settings().gain_1_s
                )
            }
        }
    };
}

baseline_class!(
    PyJacobianController,
    "JacobianController",
    JacobianLaw::PseudoInverse,
    JacobianSettings::default(),
    "The paper's resolved-rate baseline (eq. 19: the pseudo-inverse of the tip Jacobian, Kp = \
     2) for the nominal `robot`. `settings`: a dict of `JacobianSettings` fields (`law` must be \
     `pseudo-inverse`), a TOML file, or None for the defaults."
);

baseline_class!(
    PyDlsController,
    "DlsController",
    JacobianLaw::DampedLeastSquares,
    JacobianSettings::dls(),
    "The damped-least-squares baseline (Lambda = 0.45, Kp = 2) for the nominal `robot`. \
     `settings`: a dict of `JacobianSettings` fields over the DLS defaults (`law` must be \
     `damped-least-squares`), a TOML file, or None."
);
