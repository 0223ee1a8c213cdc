//! # ctr-py: the Python module `ctr`
//!
//! PyO3 bindings of the ctr stack, built by maturin into an abi3 wheel (`pip install
//! ./crates/ctr-py`). This crate is the native part `ctr._ctr`; the Python package around it
//! (`python/ctr`: the exception classes, `ctr.sweep`, `ctr.plot`, the type stubs) re-exports it.
//!
//! The crate is thin: newtype wrappers around the Rust types, configurations through serde
//! (TOML text or Python dicts via pythonize), numpy float64 arrays in and out, the interpreter
//! released (`Python::detach`) during every solve, and one error mapping ([`errors`]).
//! No algorithm code lives here.
//!
//! ## Example
//! The package's front page (`python/ctr/__init__.py`) holds the runnable example of its main
//! use (a solve, its tip Jacobian and one NMPC step); `tests/test_doctests.py` runs it and every
//! other docstring example of the package under pytest. A Rust doctest cannot run here: the crate
//! is a `cdylib` for the interpreter.
//!
//! ## Layout
//! - [`errors`]: Rust errors to the `ctr.CtrError` hierarchy.
//! - [`convert`]: argument checking (shape, dtype) and output arrays.
//! - [`model`]: `ctr.Robot` and the model calls of `ctr_model` (single and batch).
//! - [`solution`]: result objects (`Solution`, `IvpResult`, `IvpBatch`, `Backbone`).
//! - [`batch`]: `SolutionBatch`, numpy-like (indexing, masks, pickling, `to_dict`, rows that
//!   keep their error).
//! - [`control`]: the controllers of `ctr_mpc` (`Mpc`, `JacobianController`,
//!   `DlsController`) and their `ControlStep`.
//! - [`sim`]: `simulate` (the closed-loop simulator) and `SimResult`, `read_scenario`.
//! - [`calibrate`]: `Robot.calibrate` and `Calibration`, `simulate_calibration_data`.
//! - [`envs`]: the native cores of the Gymnasium environments `ctr.envs` (`_ReachCore`,
//!   `_ReachBatch`).
#![warn(missing_docs)]

pub mod batch;
pub mod calibrate;
pub mod control;
pub mod convert;
pub mod envs;
pub mod errors;
pub mod model;
pub mod sim;
pub mod solution;

use pyo3::prelude::*;

/// Native part of the `ctr` package: concentric tube robot kinematics, calibration, control
/// and simulation from Rust.
#[pymodule]
pub mod _ctr {
    #[pymodule_export]
    use crate::batch::{_batch_from_state, SolutionBatch};
    #[pymodule_export]
    use crate::calibrate::{Calibration, simulate_calibration_data};
    #[pymodule_export]
    use crate::control::{ControlStep, PyDlsController, PyJacobianController, PyMpc};
    #[pymodule_export]
    use crate::envs::{ReachBatch, ReachCore};
    #[pymodule_export]
    use crate::errors::_raise_error;
    #[pymodule_export]
    use crate::model::PyRobot;
    #[pymodule_export]
    use crate::sim::{_sim_result_from_state, SimResult, read_scenario, simulate_py};
    #[pymodule_export]
    use crate::solution::_solution_from_state;
    #[pymodule_export]
    use crate::solution::{Backbone, IvpBatch, IvpResult, Solution};

    use pyo3::prelude::*;
    use pyo3::types::PyTuple;

    #[pymodule_init]
    fn init(m: &Bound<'_, PyModule>) -> PyResult<()> {
        m.add("__version__", env!("CARGO_PKG_VERSION"))?;
        m.add("MAX_TUBES", ctr_model::MAX_TUBES)?;
        // the words of the stubs' Literal types, from the Rust enums (tests/test_typing.py)
        let py = m.py();
        let names = ctr_mpc::ControllerName::ALL.map(|c| c.as_str());
        m.add("CONTROLLER_NAMES", PyTuple::new(py, names)?)?;
        use ctr_model::SolveStatus as S;
        let solve = [S::Converged, S::NotConverged, S::Snapped].map(|s| s.as_str());
        m.add("SOLVE_STATUSES", PyTuple::new(py, solve)?)?;
        use ctr_model::calibrate::CalibrationStatus as C;
        let cal = [C::Converged, C::Stalled, C::MaxIterations].map(|s| s.as_str());
        m.add("CALIBRATION_STATUSES", PyTuple::new(py, cal)?)?;
        Ok(())
    }
}
