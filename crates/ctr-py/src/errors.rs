//! The one place where Rust errors become Python exceptions.
//!
//! The exception classes are defined in Python (`python/ctr/_errors.py`) so that they can derive
//! from two bases (`InvalidJointError(CtrError, ValueError)`); this module imports them once and
//! builds instances carrying the Rust error's message and its data as attributes.
//!
//! | Rust                                               | Python                        |
//! |----------------------------------------------------|-------------------------------|
//! | `ModelError::{Parse, Io, TubeCount, InvalidTube, InvalidLimit, InvalidSetting, InvalidCalibrationSetting}` | `ctr.ConfigError` |
//! | `ModelError::InvalidJoint`                         | `ctr.InvalidJointError`       |
//! | `ModelError::OutsideLimits`                        | `ctr.JointLimitError` (an `InvalidJointError`) |
//! | `ModelError::NotFinite`, `MpcError::NotFinite`     | `ctr.NotFiniteError`          |
//! | `ModelError::Dimension`, `MpcError::Dimension`     | `ctr.DimensionError`          |
//! | an array argument of the wrong shape (`convert`)   | `ctr.DimensionError`          |
//! | `ModelError::InvalidData`                          | `ctr.CalibrationDataError`    |
//! | `ModelError::CalibrationModel`                     | `ctr.CalibrationError`        |
//! | `MpcError::{Parse, Io, InvalidSetting}`            | `ctr.ConfigError`             |
//! | `MpcError::Model(e)`                               | as `e`                        |
//! | `MpcError::InvalidStart`                           | `ctr.InvalidStartError`       |
//! | `MpcError::Qp`                                     | `ctr.SolverError`             |
//! | `MpcError::Output`                                 | `ctr.OutputError`             |
//! | anything added later (`#[non_exhaustive]`)         | `ctr.CtrError`                |
//! | an unconverged solve where a solution is required  | `ctr.ConvergenceError`        |
//! | `ModelError::Overflow` (a non-finite integration)  | `ctr.ConvergenceError`        |

use ctr_model::ModelError;
use ctr_mpc::MpcError;
use pyo3::prelude::*;
use pyo3::sync::PyOnceLock;
use pyo3::types::{PyDict, PyTuple, PyType};

/// The Python module that defines the exception classes.
const ERRORS_MODULE: &str = "ctr._errors";

/// A failure inside the binding, converted to a Python exception once the interpreter is held
/// again (so that it can be produced inside `Python::detach`).
#[derive(Debug)]
pub enum Error {
    /// An error of the model crate.
    Model(ModelError),
    /// An error of the model crate for one row of a batch (0-based row index).
    Row(usize, ModelError),
    /// A solve did not converge where a converged solution is required (message, row of a
    /// batch if any).
    Convergence(String, Option<usize>),
    /// An error of the MPC crate (controllers, scenarios, the simulator).
    Mpc(MpcError),
}

impl From<ModelError> for Error {
    fn from(e: ModelError) -> Self {
        Error::Model(e)
    }
}

impl From<MpcError> for Error {
    fn from(e: MpcError) -> Self {
        match e {
            MpcError::Model(m) => Error::Model(m),
            other => Error::Mpc(other),
        }
    }
}

/// Result of a binding call before conversion to Python.
pub type Result<T> = std::result::Result<T, Error>;

/// Tags a model error with the batch row it occurred in.
pub fn at_row(row: usize) -> impl Fn(ModelError) -> Error {
    move |e| Error::Row(row, e)
}

fn class<'py>(
    py: Python<'py>,
    cell: &'static PyOnceLock<Py<PyType>>,
    name: &str,
) -> PyResult<&'py Bound<'py, PyType>> {
    cell.import(py, ERRORS_MODULE, name)
}

macro_rules! exception_class {
    ($fn_name:ident, $py_name:literal) => {
        fn $fn_name(py: Python<'_>) -> PyResult<&Bound<'_, PyType>> {
            static CELL: PyOnceLock<Py<PyType>> = PyOnceLock::new();
            class(py, &CELL, $py_name)
        }
    };
}

exception_class!(ctr_error, "CtrError");
exception_class!(config_error, "ConfigError");
exception_class!(invalid_joint_error, "InvalidJointError");
exception_class!(joint_limit_error, "JointLimitError");
exception_class!(not_finite_error, "NotFiniteError");
exception_class!(dimension_error, "DimensionError");
exception_class!(convergence_error, "ConvergenceError");
exception_class!(calibration_data_error, "CalibrationDataError");
exception_class!(calibration_error, "CalibrationError");
exception_class!(invalid_start_error, "InvalidStartError");
exception_class!(solver_error, "SolverError");
exception_class!(output_error, "OutputError");

/// The field a parse error's message names, for `ConfigError.field`: the path of a dict's
/// error (`field `tubes[0].inner_radius_mm`: ...`, the prefix `convert::from_python` writes), else
/// the name serde gives an unknown or missing field of a TOML file (`unknown field `horizn``,
/// `missing field `tubes``); None when the message names none (a syntax error).
fn parse_field(message: &str) -> Option<String> {
    let quoted = |rest: &str| rest.split_once('`').map(|(name, _)| name.to_string());
    if let Some(rest) = message.strip_prefix("field `") {
        return quoted(rest);
    }
    ["unknown field `", "missing field `"]
        .iter()
        .find_map(|p| message.split_once(p).and_then(|(_, rest)| quoted(rest)))
}

/// The `ctr.DimensionError` of an array argument of the wrong shape: `argument`, the allowed
/// shapes as text (`expected_shape`, e.g. `(M, 6)`) and the given shape (`actual_shape`, a
/// tuple); `expected` and `actual` stay None (they are lengths, for vectors).
pub fn shape_error(
    py: Python<'_>,
    argument: &str,
    expected_shape: &str,
    actual_shape: &[usize],
    message: String,
) -> PyErr {
    let build = || -> PyResult<PyErr> {
        let attrs = PyDict::new(py);
        attrs.set_item("argument", argument)?;
        attrs.set_item("expected_shape", expected_shape)?;
        attrs.set_item("actual_shape", PyTuple::new(py, actual_shape)?)?;
        Ok(instance(dimension_error(py)?, message, &attrs))
    };
    build().unwrap_or_else(|failure| failure)
}

/// Builds `cls(message)` with the given attributes set on the instance.
fn instance(cls: &Bound<'_, PyType>, message: String, attrs: &Bound<'_, PyDict>) -> PyErr {
    let built = cls.call1((message,)).and_then(|exc| {
        for (k, v) in attrs.iter() {
            exc.setattr(k.cast_into::<pyo3::types::PyString>()?, v)?;
        }
        Ok(exc)
    });
    match built {
        Ok(exc) => PyErr::from_value(exc),
        Err(e) => e,
    }
}

fn model_error(py: Python<'_>, e: &ModelError, row: Option<usize>) -> PyResult<PyErr> {
    let attrs = PyDict::new(py);
    attrs.set_item("row", row)?;
    let cls = match e {
        ModelError::Parse {
            source_name,
            message,
            ..
        } => {
            attrs.set_item("source", source_name)?;
            attrs.set_item("field", parse_field(message))?;
            config_error(py)?
        }
        ModelError::Io { path, .. } => {
            attrs.set_item("source", path)?;
            attrs.set_item("field", py.None())?;
            config_error(py)?
        }
        ModelError::TubeCount { .. } => {
            attrs.set_item("field", "tubes")?;
            config_error(py)?
        }
        ModelError::InvalidTube {
            tube, field, value, ..
        } => {
            attrs.set_item("tube", tube)?;
            attrs.set_item("field", field)?;
            attrs.set_item("value", value)?;
            config_error(py)?
        }
        ModelError::InvalidLimit { field, value, .. } => {
            attrs.set_item("field", field)?;
            attrs.set_item("value", value)?;
            config_error(py)?
        }
        ModelError::InvalidSetting { field, value, .. } => {
            attrs.set_item("field", field)?;
            attrs.set_item("value", value)?;
            config_error(py)?
        }
        ModelError::InvalidJoint {
            constraint,
            violation,
        } => {
            attrs.set_item("constraint", constraint)?;
            attrs.set_item("violation", violation)?;
            invalid_joint_error(py)?
        }
        ModelError::OutsideLimits(v) => {
            use ctr_model::robot::Limit;
            let tube = match v.limit {
                Limit::MinBase { tube }
                | Limit::CollarGap { tube }
                | Limit::TipGap { tube }
                | Limit::RotationMin { tube }
                | Limit::RotationMax { tube } => Some(tube),
                // the entry margin, and limits added later
                _ => None,
            };
            attrs.set_item("constraint", v.to_string())?;
            attrs.set_item("violation", v.amount)?;
            attrs.set_item("limit", v.limit.field())?;
            attrs.set_item("tube", tube)?;
            attrs.set_item("value", v.value)?;
            attrs.set_item("bound", v.bound)?;
            joint_limit_error(py)?
        }
        ModelError::NotFinite {
            argument,
            index,
            value,
        } => {
            attrs.set_item("argument", argument)?;
            attrs.set_item("index", index)?;
            attrs.set_item("value", value)?;
            not_finite_error(py)?
        }
        ModelError::Dimension {
            argument,
            expected,
            actual,
        } => {
            attrs.set_item("argument", argument)?;
            attrs.set_item("expected", expected)?;
            attrs.set_item("actual", actual)?;
            dimension_error(py)?
        }
        ModelError::InvalidCalibrationSetting { field, value, .. } => {
            attrs.set_item("source", "calibration settings")?;
            attrs.set_item("field", field)?;
            attrs.set_item("value", value)?;
            config_error(py)?
        }
        ModelError::InvalidData {
            source_name, line, ..
        } => {
            attrs.set_item("source", source_name)?;
            attrs.set_item("line", (*line > 0).then_some(*line))?;
            calibration_data_error(py)?
        }
        ModelError::CalibrationModel { label, line, .. } => {
            attrs.set_item("label", label)?;
            attrs.set_item("line", (*line > 0).then_some(*line))?;
            calibration_error(py)?
        }
        ModelError::Overflow { quantity, .. } => {
            attrs.set_item("quantity", quantity)?;
            convergence_error(py)?
        }
        _ => ctr_error(py)?,
    };
    let message = match row {
        Some(r) => format!("row {r}: {e}"),
        None => e.to_string(),
    };
    Ok(instance(cls, message, &attrs))
}

/// `name[i][j]` to `("name", i)` or `("name", (i, j))`; `(text, None)` without an index.
fn split_index<'py>(py: Python<'py>, text: &str) -> PyResult<(String, Bound<'py, PyAny>)> {
    let Some(open) = text.find('[') else {
        return Ok((text.to_string(), py.None().into_bound(py)));
    };
    let idx: Vec<usize> = text[open..]
        .split(['[', ']'])
        .filter(|p| !p.is_empty())
        .filter_map(|p| p.parse().ok())
        .collect();
    let index = match idx.as_slice() {
        [i] => i.into_pyobject(py)?.into_any(),
        _ => pyo3::types::PyTuple::new(py, &idx)?.into_any(),
    };
    Ok((text[..open].to_string(), index))
}

fn mpc_error(py: Python<'_>, e: &MpcError) -> PyResult<PyErr> {
    let attrs = PyDict::new(py);
    attrs.set_item("row", py.None())?;
    let cls = match e {
        MpcError::Model(m) => return model_error(py, m, None),
        MpcError::Parse {
            source_name,
            message,
        } => {
            attrs.set_item("source", source_name)?;
            attrs.set_item("field", parse_field(message))?;
            config_error(py)?
        }
        MpcError::Io { path, .. } => {
            attrs.set_item("source", path)?;
            attrs.set_item("field", py.None())?;
            config_error(py)?
        }
        MpcError::InvalidSetting {
            section,
            field,
            value,
            ..
        } => {
            attrs.set_item("source", section)?;
            attrs.set_item("field", field)?;
            attrs.set_item("value", value)?;
            config_error(py)?
        }
        MpcError::Dimension {
            argument,
            expected,
            actual,
        } => {
            attrs.set_item("argument", argument)?;
            attrs.set_item("expected", expected)?;
            attrs.set_item("actual", actual)?;
            dimension_error(py)?
        }
        MpcError::NotFinite { argument, value } => {
            let (name, index) = split_index(py, argument)?;
            attrs.set_item("argument", name)?;
            attrs.set_item("index", index)?;
            attrs.set_item("value", value)?;
            not_finite_error(py)?
        }
        MpcError::InvalidStart(_) => invalid_start_error(py)?,
        MpcError::Qp(_) => solver_error(py)?,
        MpcError::Output { path, .. } => {
            attrs.set_item("path", path)?;
            output_error(py)?
        }
        _ => ctr_error(py)?,
    };
    Ok(instance(cls, e.to_string(), &attrs))
}

fn to_pyerr(py: Python<'_>, e: Error) -> PyResult<PyErr> {
    match e {
        Error::Mpc(e) => mpc_error(py, &e),
        Error::Model(e) => model_error(py, &e, None),
        Error::Row(row, e) => model_error(py, &e, Some(row)),
        Error::Convergence(msg, row) => {
            let attrs = PyDict::new(py);
            attrs.set_item("row", row)?;
            let message = match row {
                Some(r) => format!("row {r}: {msg}"),
                None => msg,
            };
            Ok(instance(convergence_error(py)?, message, &attrs))
        }
    }
}

/// The Python exception instance of `e` (for a batch row that keeps its error,
/// `on_error="nan"`).
pub fn to_exception(py: Python<'_>, e: Error) -> PyResult<Py<PyAny>> {
    Ok(to_pyerr(py, e)?.into_value(py).into_any())
}

impl From<Error> for PyErr {
    fn from(e: Error) -> PyErr {
        Python::attach(|py| to_pyerr(py, e).unwrap_or_else(|failure| failure))
    }
}

/// Raises the Python exception of one example of each Rust error variant (for the tests of the
/// mapping, including the variants no input of the Python API can reach, such as `Qp`).
/// `variant`: `model.<Variant>` or `mpc.<Variant>`; `ValueError` for an unknown name.
#[pyfunction]
pub fn _raise_error(variant: &str) -> PyResult<()> {
    let model = |v: &str| -> Option<ModelError> {
        Some(match v {
            "InvalidCalibrationSetting" => ModelError::InvalidCalibrationSetting {
                field: "free[0].max".into(),
                value: "1".into(),
                constraint: "must be > min".into(),
            },
            "InvalidData" => ModelError::InvalidData {
                source_name: "data.csv".into(),
                line: 7,
                message: "column `x`: not a number".into(),
            },
            "CalibrationModel" => ModelError::CalibrationModel {
                label: "c3".into(),
                line: 9,
                message: "no equilibrium".into(),
            },
            "NotFinite" => ModelError::NotFinite {
                argument: "q",
                index: 2,
                value: f64::NAN,
            },
            "Overflow" => ModelError::Overflow {
                quantity: "position",
                q: vec![-0.25, -0.2, -0.1, 0.0, 0.0, 0.0],
                psi: vec![1e6, 0.0, 0.0],
            },
            _ => return None,
        })
    };
    let mpc = |v: &str| -> Option<MpcError> {
        Some(match v {
            "Model" => MpcError::Model(model("NotFinite")?),
            "Parse" => MpcError::Parse {
                source_name: "s.toml".into(),
                message: "line 1".into(),
            },
            "Io" => MpcError::Io {
                path: "s.toml".into(),
                message: "not found".into(),
            },
            "InvalidSetting" => MpcError::InvalidSetting {
                section: "mpc",
                field: "horizon".into(),
                value: "1".into(),
                constraint: "must be in 2..=50".into(),
            },
            "Dimension" => MpcError::Dimension {
                argument: "q_meas",
                expected: 6,
                actual: 5,
            },
            "NotFinite" => MpcError::NotFinite {
                argument: "reference[3][1]".into(),
                value: f64::INFINITY,
            },
            "InvalidStart" => MpcError::InvalidStart("start_q breaks a joint limit".into()),
            "Qp" => MpcError::Qp("bad pattern".into()),
            "Output" => MpcError::Output {
                path: "/out/x.csv".into(),
                message: "denied".into(),
            },
            _ => return None,
        })
    };
    let err = match variant.split_once('.') {
        Some(("model", v)) => model(v).map(Error::Model),
        Some(("mpc", v)) => mpc(v).map(Error::from),
        _ => None,
    };
    match err {
        Some(e) => Err(e.into()),
        None => Err(pyo3::exceptions::PyValueError::new_err(format!(
            "`variant`: unknown error variant {variant:?}"
        ))),
    }
}
