//! `ctr.SolutionBatch`: the solutions of a batch or of a followed path, numpy-like.
//!
//! - Arrays are built once, on first access, and handed out read-only (the same object every
//!   time, so a loop over `batch.tip[k]` costs an index, not a copy of the batch).
//! - Indexing as numpy does on the first axis: an integer gives one `Solution`; a slice, a
//!   boolean mask of length M or an array of integer indices gives a new `SolutionBatch`.
//! - Rows that could not be solved (`on_error="nan"` in the batch calls) keep their place: NaN
//!   numbers, status `invalid` and the exception each would have raised (`errors`).
//! - Batches pickle (the robot, each row's numbers and the row errors), and `to_dict()` gives
//!   the columns as arrays (or, flat, as 1-D columns a `pandas.DataFrame` takes).

use std::sync::Arc;

use ctr_model::{
    ColdStart, Equilibrium, IvpSolution, MAX_JOINTS, MAX_TUBES, SolveStatus, Stability, Wrench,
};
use nalgebra::{Matrix3, Vector3};
use numpy::PyArrayDyn;
use pyo3::exceptions::{PyIndexError, PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::sync::PyOnceLock;
use pyo3::types::{PyDict, PyInt, PyIterator, PyList, PySlice, PySliceMethods, PyTuple};

use crate::convert::{mat3, out, vec3};
use crate::errors::{Error, to_exception};
use crate::model::{Model, PyRobot};
use crate::solution::{Solution, eq_from_state, start_name, state_len, state_of, wrench_vec};

/// Status of a row that could not be solved.
const INVALID: &str = "invalid";

/// The arrays a batch builds once.
#[derive(Clone, Copy)]
enum Field {
    Q,
    Psi,
    Tip,
    Rotation,
    Residual,
    Stability,
    Energy,
    Wrench,
    Iterations,
    Converged,
    Snapped,
    Snaps,
    Valid,
}

const FIELDS: usize = 13;

/// Solutions for the rows of a batch or along a followed path, as stacked arrays (first axis:
/// row), each built once and read-only. Index it as a numpy array's first axis: `batch[i]` is
/// one `Solution`; `batch[2:5]`, `batch[batch.converged]` and `batch[[0, 3]]` are batches.
/// Rows that could not be solved (`on_error="nan"`) hold NaN, status `invalid`, and their
/// exception in `errors`.
#[pyclass(frozen, module = "ctr._ctr", name = "SolutionBatch", sequence)]
pub struct SolutionBatch {
    model: Arc<Model>,
    eqs: Vec<Equilibrium>,
    /// Per row, the exception of a row that could not be solved; empty when every row was.
    errors: Vec<Option<Py<PyAny>>>,
    cache: [PyOnceLock<Py<PyAny>>; FIELDS],
}

/// One row of a batch call run with `on_error="nan"`: its solution or why it has none.
pub type Row = std::result::Result<Equilibrium, Error>;

/// The placeholder of a row that could not be solved: its joints as given, NaN elsewhere.
fn invalid_row(n: usize, q: &[f64]) -> Equilibrium {
    let nan = f64::NAN;
    let mut qa = [nan; MAX_JOINTS];
    for (a, v) in qa.iter_mut().zip(q) {
        *a = *v;
    }
    Equilibrium {
        n,
        q: qa,
        psi: [nan; MAX_TUBES],
        moment0: [nan; 2],
        wrench: Wrench {
            force: Vector3::repeat(nan),
            moment: Vector3::repeat(nan),
        },
        status: SolveStatus::NotConverged,
        start: ColdStart::Warm,
        residual_norm: nan,
        iterations: 0,
        snaps: 0,
        tip: IvpSolution {
            n,
            position: Vector3::repeat(nan),
            rotation: Matrix3::repeat(nan),
            residual: [nan; MAX_TUBES],
            energy: nan,
        },
        stability: Stability {
            det: nan,
            min_singular_value: nan,
        },
    }
}

/// A Python index of a batch: an integer, or the rows of a slice, a mask or an index array.
enum Index {
    One(usize),
    Rows(Vec<usize>),
}

fn resolve_index(index: &Bound<'_, PyAny>, m: usize) -> PyResult<Index> {
    let py = index.py();
    let out_of_range = |i: i128| {
        PyIndexError::new_err(format!(
            "index {i} is out of range for a batch of {m} rows (allowed: -{m} to {})",
            m as i64 - 1
        ))
    };
    let wrap = |i: i128| -> PyResult<usize> {
        let j = if i < 0 { i + m as i128 } else { i };
        if j < 0 || j >= m as i128 {
            Err(out_of_range(i))
        } else {
            Ok(j as usize)
        }
    };
    let type_error = || {
        PyTypeError::new_err(format!(
            "batch index: expected an int, a slice, a boolean mask of length {m} or an array \
             of integer row indices, got {}",
            index
                .get_type()
                .name()
                .map(|n| n.to_string())
                .unwrap_or_else(|_| "?".into())
        ))
    };
    if index.is_instance_of::<pyo3::types::PyBool>() {
        return Err(type_error());
    }
    if let Ok(s) = index.cast::<PySlice>() {
        let ind = s.indices(m as isize)?;
        let mut rows = Vec::with_capacity(ind.slicelength);
        let mut i = ind.start;
        for _ in 0..ind.slicelength {
            rows.push(i as usize);
            i += ind.step;
        }
        return Ok(Index::Rows(rows));
    }
    let np = crate::convert::numpy(py)?;
    let is_array = index.is_instance(&np.getattr("ndarray")?)?
        && index.getattr("ndim")?.extract::<usize>()? > 0;
    let is_sequence = is_array
        || index.is_instance_of::<PyList>()
        || index.is_instance_of::<PyTuple>()
        || index.is_instance_of::<pyo3::types::PyRange>();
    if !is_sequence {
        // an int, a numpy integer, a 0-d integer array: anything with __index__
        if !(index.is_instance_of::<PyInt>() || index.hasattr("__index__")?) {
            return Err(type_error());
        }
        // any Python int: one beyond i128 is out of range as well
        let i: i128 = match index.extract() {
            Ok(i) => i,
            Err(_) if index.is_instance_of::<PyInt>() => {
                return Err(PyIndexError::new_err(format!(
                    "index {} is out of range for a batch of {m} rows",
                    index.repr()?
                )));
            }
            Err(_) => return Err(type_error()),
        };
        return wrap(i).map(Index::One);
    }
    let a = np
        .call_method1("asarray", (index,))
        .map_err(|_| type_error())?;
    let shape: Vec<usize> = a.getattr("shape")?.extract()?;
    let kind: String = a.getattr("dtype")?.getattr("kind")?.extract()?;
    if shape.len() != 1 {
        return Err(PyIndexError::new_err(format!(
            "batch index: expected a 1-D mask or index array, got shape {shape:?}"
        )));
    }
    match kind.as_str() {
        "b" => {
            if shape[0] != m {
                return Err(PyIndexError::new_err(format!(
                    "batch index: a boolean mask of length {} for a batch of {m} rows (the \
                     lengths must match)",
                    shape[0]
                )));
            }
            let mask: Vec<bool> = a.call_method0("tolist")?.extract()?;
            Ok(Index::Rows((0..m).filter(|&i| mask[i]).collect()))
        }
        "i" | "u" => {
            let idx: Vec<i128> = a.call_method0("tolist")?.extract()?;
            idx.into_iter()
                .map(wrap)
                .collect::<PyResult<Vec<_>>>()
                .map(Index::Rows)
        }
        // an empty list converts to float64
        "f" if shape[0] == 0 => Ok(Index::Rows(Vec::new())),
        _ => Err(type_error()),
    }
}

impl SolutionBatch {
    /// Wraps solutions of `model`'s robot.
    pub fn new(model: Arc<Model>, eqs: Vec<Equilibrium>) -> SolutionBatch {
        SolutionBatch::with_errors(model, eqs, Vec::new())
    }

    fn with_errors(
        model: Arc<Model>,
        eqs: Vec<Equilibrium>,
        errors: Vec<Option<Py<PyAny>>>,
    ) -> SolutionBatch {
        let errors = if errors.iter().any(Option::is_some) {
            errors
        } else {
            Vec::new()
        };
        SolutionBatch {
            model,
            eqs,
            errors,
            cache: std::array::from_fn(|_| PyOnceLock::new()),
        }
    }

    /// Wraps the rows of an `on_error="nan"` batch call: a row without a solution keeps its
    /// place (joints `q[r]` as given, NaN elsewhere) and its exception.
    pub fn from_rows(
        py: Python<'_>,
        model: Arc<Model>,
        q: &[f64],
        rows: Vec<Row>,
    ) -> PyResult<SolutionBatch> {
        let n = model.robot.n_tubes();
        let mut eqs = Vec::with_capacity(rows.len());
        let mut errors = Vec::with_capacity(rows.len());
        for (r, row) in rows.into_iter().enumerate() {
            match row {
                Ok(eq) => {
                    eqs.push(eq);
                    errors.push(None);
                }
                Err(e) => {
                    eqs.push(invalid_row(n, &q[r * 2 * n..(r + 1) * 2 * n]));
                    errors.push(Some(to_exception(py, e)?));
                }
            }
        }
        Ok(SolutionBatch::with_errors(model, eqs, errors))
    }

    fn n(&self) -> usize {
        self.model.robot.n_tubes()
    }

    fn error(&self, r: usize) -> Option<&Py<PyAny>> {
        self.errors.get(r).and_then(Option::as_ref)
    }

    fn row_ok(&self, r: usize) -> bool {
        self.error(r).is_none()
    }

    fn status_of(&self, r: usize) -> &'static str {
        if self.row_ok(r) {
            self.eqs[r].status.as_str()
        } else {
            INVALID
        }
    }

    /// The array of `field`, built on first access and read-only.
    fn cached<'py>(&self, py: Python<'py>, field: Field) -> PyResult<Bound<'py, PyAny>> {
        let a = self.cache[field as usize].get_or_try_init(py, || -> PyResult<Py<PyAny>> {
            let a = self.build(py, field)?;
            a.getattr("flags")?.setattr("writeable", false)?;
            Ok(a.unbind())
        })?;
        Ok(a.bind(py).clone())
    }

    fn build<'py>(&self, py: Python<'py>, field: Field) -> PyResult<Bound<'py, PyAny>> {
        let m = self.eqs.len();
        let n = self.n();
        let stack = |cols: &[usize], f: &dyn Fn(&Equilibrium) -> Vec<f64>| {
            let mut shape = vec![m];
            shape.extend_from_slice(cols);
            out(py, &shape, self.eqs.iter().flat_map(f).collect()).map(Bound::into_any)
        };
        let flags = |f: &dyn Fn(usize) -> bool| {
            out(py, &[m], (0..m).map(f).collect::<Vec<bool>>()).map(Bound::into_any)
        };
        let ints = |f: &dyn Fn(usize) -> i64| {
            out(py, &[m], (0..m).map(f).collect::<Vec<i64>>()).map(Bound::into_any)
        };
        match field {
            Field::Q => stack(&[2 * n], &|e| e.q().to_vec()),
            Field::Psi => stack(&[n], &|e| e.psi().to_vec()),
            Field::Tip => stack(&[3], &|e| vec3(&e.tip.position).to_vec()),
            Field::Rotation => stack(&[3, 3], &|e| mat3(&e.tip.rotation).to_vec()),
            Field::Residual => stack(&[], &|e| vec![e.residual_norm]),
            Field::Stability => stack(&[], &|e| vec![e.stability.measure()]),
            Field::Energy => stack(&[], &|e| vec![e.tip.energy]),
            Field::Wrench => stack(&[6], &|e| wrench_vec(e)),
            Field::Iterations => ints(&|r| self.eqs[r].iterations as i64),
            Field::Converged => flags(&|r| self.row_ok(r) && self.eqs[r].status.is_solution()),
            Field::Snapped => {
                flags(&|r| self.row_ok(r) && self.eqs[r].status == SolveStatus::Snapped)
            }
            Field::Snaps => ints(&|r| self.eqs[r].snaps as i64),
            Field::Valid => flags(&|r| self.row_ok(r)),
        }
    }

    fn select(&self, py: Python<'_>, rows: &[usize]) -> SolutionBatch {
        let eqs = rows.iter().map(|&r| self.eqs[r]).collect();
        let errors = if self.errors.is_empty() {
            Vec::new()
        } else {
            rows.iter()
                .map(|&r| self.error(r).map(|e| e.clone_ref(py)))
                .collect()
        };
        SolutionBatch::with_errors(self.model.clone(), eqs, errors)
    }

    fn solution(&self, py: Python<'_>, r: usize) -> PyResult<Solution> {
        match self.error(r) {
            None => Ok(Solution::new(self.model.clone(), self.eqs[r])),
            Some(e) => Err(PyErr::from_value(e.bind(py).clone())),
        }
    }
}

/// Rebuilds a pickled `SolutionBatch` (see `SolutionBatch.__reduce__`).
#[pyfunction]
pub fn _batch_from_state(
    robot: &Bound<'_, PyRobot>,
    status: Vec<String>,
    start: Vec<String>,
    state: Vec<f64>,
    errors: Vec<Option<Py<PyAny>>>,
) -> PyResult<SolutionBatch> {
    let model = robot.get().model.clone();
    let n = model.robot.n_tubes();
    let (m, len) = (status.len(), state_len(n));
    let bad = || PyValueError::new_err("not the pickled state of a SolutionBatch of this robot");
    if start.len() != m || errors.len() != m || state.len() != m * len {
        return Err(bad());
    }
    let mut eqs = Vec::with_capacity(m);
    for r in 0..m {
        let v = &state[r * len..(r + 1) * len];
        let eq = if errors[r].is_some() {
            invalid_row(n, &v[..2 * n])
        } else {
            eq_from_state(n, &status[r], &start[r], v).ok_or_else(bad)?
        };
        eqs.push(eq);
    }
    Ok(SolutionBatch::with_errors(model, eqs, errors))
}

#[pymethods]
impl SolutionBatch {
    fn __len__(&self) -> usize {
        self.eqs.len()
    }

    /// The robot these solutions belong to.
    #[getter]
    fn robot(&self) -> PyRobot {
        PyRobot {
            model: self.model.clone(),
        }
    }

    fn __iter__<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyIterator>> {
        let items = (0..self.eqs.len())
            .map(|r| self.solution(py, r))
            .collect::<PyResult<Vec<_>>>()?;
        PyList::new(py, items)?.try_iter()
    }

    /// `batch[i]`: one `Solution` (an invalid row raises its exception); `batch[a:b:c]`,
    /// `batch[mask]` (bool, length M), `batch[indices]` (int array or list): a `SolutionBatch`
    /// of those rows, in that order.
    fn __getitem__<'py>(
        &self,
        py: Python<'py>,
        index: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyAny>> {
        match resolve_index(index, self.eqs.len())? {
            Index::One(r) => Ok(Bound::new(py, self.solution(py, r)?)?.into_any()),
            Index::Rows(rows) => Ok(Bound::new(py, self.select(py, &rows))?.into_any()),
        }
    }

    /// Joints (M, 2N), read-only.
    #[getter]
    fn q<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        self.cached(py, Field::Q)
    }

    /// Base torsions (M, N), 1/m, read-only.
    #[getter]
    fn psi<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        self.cached(py, Field::Psi)
    }

    /// Tip positions (M, 3), m, read-only.
    #[getter]
    fn tip<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        self.cached(py, Field::Tip)
    }

    /// Tip frames (M, 3, 3), read-only.
    #[getter]
    fn rotation<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        self.cached(py, Field::Rotation)
    }

    /// Residual max-norms (M,), 1/m, read-only.
    #[getter]
    fn residual<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        self.cached(py, Field::Residual)
    }

    /// Stability measures (M,), read-only.
    #[getter]
    fn stability<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        self.cached(py, Field::Stability)
    }

    /// Elastic energies (M,), J, read-only.
    #[getter]
    fn energy<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        self.cached(py, Field::Energy)
    }

    /// Tip wrenches (M, 6): force (N), moment (N m), world frame; read-only.
    #[getter]
    fn wrench<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        self.cached(py, Field::Wrench)
    }

    /// Newton iterations of each row (M,) int64, read-only.
    #[getter]
    fn iterations<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        self.cached(py, Field::Iterations)
    }

    /// Whether each row satisfies the boundary conditions (M,) bool, read-only.
    #[getter]
    fn converged<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        self.cached(py, Field::Converged)
    }

    /// Whether the branch ended (a snap) on the way to each row (M,) bool, read-only.
    #[getter]
    fn snapped<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        self.cached(py, Field::Snapped)
    }

    /// Snaps met on the way to each row (M,) int64, read-only.
    #[getter]
    fn snaps<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        self.cached(py, Field::Snaps)
    }

    /// Whether each row was solved at all (M,) bool, read-only: False for a row that could
    /// not be solved (`on_error="nan"`; its exception is in `errors`).
    #[getter]
    fn valid<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        self.cached(py, Field::Valid)
    }

    /// Rows reached by a snap (K,) int64: the snap events of a followed path.
    #[getter]
    fn snap_indices<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArrayDyn<i64>>> {
        let v: Vec<i64> = (0..self.eqs.len())
            .filter(|&i| self.row_ok(i) && self.eqs[i].status == SolveStatus::Snapped)
            .map(|i| i as i64)
            .collect();
        out(py, &[v.len()], v)
    }

    /// Status of each row (`converged`, `not_converged`, `snapped`, or `invalid` for a row that
    /// could not be solved).
    #[getter]
    fn status(&self) -> Vec<&'static str> {
        (0..self.eqs.len()).map(|r| self.status_of(r)).collect()
    }

    /// Per row, the exception a row that could not be solved would have raised
    /// (`on_error="nan"`), else None.
    #[getter]
    fn errors(&self, py: Python<'_>) -> Vec<Option<Py<PyAny>>> {
        (0..self.eqs.len())
            .map(|r| self.error(r).map(|e| e.clone_ref(py)))
            .collect()
    }

    /// The columns as a dict. `flat=False`: the arrays of the properties (`q`, `psi`, `tip`,
    /// `rotation`, `wrench`, `residual`, `stability`, `energy`, `iterations`, `snaps`,
    /// `converged`, `snapped`, `valid`) plus lists `status`, `start` and `error` (each row's
    /// message or None). `flat=True`: one 1-D column per number (`beta_1`.., `theta_1`..,
    /// `psi_1`.., `tip_x`, `tip_y`, `tip_z`, `rotation_11`..`rotation_33`, `force_x`..
    /// `moment_z`, then the rest as above), so that `pandas.DataFrame(batch.to_dict(flat=True))`
    /// is a table with one row per solution.
    #[pyo3(signature = (*, flat=false))]
    fn to_dict<'py>(&self, py: Python<'py>, flat: bool) -> PyResult<Bound<'py, PyDict>> {
        let d = PyDict::new(py);
        let n = self.n();
        let m = self.eqs.len();
        let column = |name: String, f: &dyn Fn(&Equilibrium) -> f64| -> PyResult<()> {
            d.set_item(name, out(py, &[m], self.eqs.iter().map(f).collect())?)
        };
        if flat {
            for i in 0..n {
                column(format!("beta_{}", i + 1), &|e| e.q[i])?;
            }
            for i in 0..n {
                column(format!("theta_{}", i + 1), &|e| e.q[n + i])?;
            }
            for i in 0..n {
                column(format!("psi_{}", i + 1), &|e| e.psi[i])?;
            }
            for (k, axis) in ["x", "y", "z"].into_iter().enumerate() {
                column(format!("tip_{axis}"), &|e| e.tip.position[k])?;
            }
            for i in 0..3 {
                for j in 0..3 {
                    column(format!("rotation_{}{}", i + 1, j + 1), &|e| {
                        e.tip.rotation[(i, j)]
                    })?;
                }
            }
            for (k, axis) in ["x", "y", "z"].into_iter().enumerate() {
                column(format!("force_{axis}"), &|e| e.wrench.force[k])?;
            }
            for (k, axis) in ["x", "y", "z"].into_iter().enumerate() {
                column(format!("moment_{axis}"), &|e| e.wrench.moment[k])?;
            }
        } else {
            for (name, field) in [
                ("q", Field::Q),
                ("psi", Field::Psi),
                ("tip", Field::Tip),
                ("rotation", Field::Rotation),
                ("wrench", Field::Wrench),
            ] {
                d.set_item(name, self.cached(py, field)?)?;
            }
        }
        for (name, field) in [
            ("residual", Field::Residual),
            ("stability", Field::Stability),
            ("energy", Field::Energy),
            ("iterations", Field::Iterations),
            ("snaps", Field::Snaps),
            ("converged", Field::Converged),
            ("snapped", Field::Snapped),
            ("valid", Field::Valid),
        ] {
            d.set_item(name, self.cached(py, field)?)?;
        }
        d.set_item("status", self.status())?;
        let starts: Vec<Option<&str>> = (0..m)
            .map(|r| self.row_ok(r).then(|| start_name(self.eqs[r].start)))
            .collect();
        d.set_item("start", starts)?;
        let messages = (0..m)
            .map(|r| {
                self.error(r)
                    .map(|e| e.bind(py).str().map(|s| s.to_string()))
                    .transpose()
            })
            .collect::<PyResult<Vec<Option<String>>>>()?;
        d.set_item("error", messages)?;
        Ok(d)
    }

    fn __repr__(&self) -> String {
        let m = self.eqs.len();
        let ok = (0..m)
            .filter(|&r| self.row_ok(r) && self.eqs[r].status.is_solution())
            .count();
        let snapped = (0..m)
            .filter(|&r| self.row_ok(r) && self.eqs[r].status == SolveStatus::Snapped)
            .count();
        let invalid = (0..m).filter(|&r| !self.row_ok(r)).count();
        if invalid > 0 {
            format!("SolutionBatch(len={m}, converged={ok}, snapped={snapped}, invalid={invalid})")
        } else {
            format!("SolutionBatch(len={m}, converged={ok}, snapped={snapped})")
        }
    }

    /// Pickles as the robot, each row's numbers and the row errors (for process pools and
    /// Dask workers).
    fn __reduce__<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyTuple>> {
        let ctor = py.import("ctr._ctr")?.getattr("_batch_from_state")?;
        let robot = Bound::new(
            py,
            PyRobot {
                model: self.model.clone(),
            },
        )?;
        let m = self.eqs.len();
        let status: Vec<&str> = (0..m).map(|r| self.eqs[r].status.as_str()).collect();
        let start: Vec<&str> = (0..m).map(|r| start_name(self.eqs[r].start)).collect();
        let state = out(
            py,
            &[m * state_len(self.n())],
            self.eqs.iter().flat_map(state_of).collect(),
        )?;
        let args = (robot, status, start, state, self.errors(py)).into_pyobject(py)?;
        PyTuple::new(py, [ctor, args.into_any()])
    }
}
