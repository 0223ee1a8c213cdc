//! The one place where Rust errors become Python exceptions.
//!
//! The exception classes are defined in Python (`python/ctr/_errors.py`) so that they can derive
//! from two bases (`InvalidJointError(CtrError, ValueError)`); this module imports them once and
//! builds instances carrying the Rust error's message and its data as attributes.
//!
//! | Rust (`ctr_model::ModelError`)                     | Python                        |
//! |----------------------------------------------------|-------------------------------|
//! | `Parse`, `Io`, `TubeCount`, `InvalidTube`, `InvalidLimit`, `InvalidSetting` | `ctr.ConfigError` |
//! | `InvalidJoint`                                     | `ctr.InvalidJointError`       |
//! | `NotFinite`                                        | `ctr.NotFiniteError`          |
//! | `Dimension`                                        | `ctr.DimensionError`          |
//! | anything added later (`#[non_exhaustive]`)         | `ctr.CtrError`                |
//! | an unconverged solve where a solution is required  | `ctr.ConvergenceError`        |

use ctr_model::ModelError;
use pyo3::prelude::*;
use pyo3::sync::PyOnceLock;
use pyo3::types::{PyDict, PyType};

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
}

impl From<ModelError> for Error {
    fn from(e: ModelError) -> Self {
        Error::Model(e)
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
exception_class!(not_finite_error, "NotFiniteError");
exception_class!(dimension_error, "DimensionError");
exception_class!(convergence_error, "ConvergenceError");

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
        ModelError::Parse { source_name, .. } => {
            attrs.set_item("source", source_name)?;
            attrs.set_item("field", py.None())?;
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
        _ => ctr_error(py)?,
    };
    let message = match row {
        Some(r) => format!("row {r}: {e}"),
        None => e.to_string(),
    };
    Ok(instance(cls, message, &attrs))
}

fn to_pyerr(py: Python<'_>, e: Error) -> PyResult<PyErr> {
    match e {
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

impl From<Error> for PyErr {
    fn from(e: Error) -> PyErr {
        Python::attach(|py| to_pyerr(py, e).unwrap_or_else(|failure| failure))
    }
}
