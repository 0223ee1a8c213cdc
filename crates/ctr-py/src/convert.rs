//! numpy in and out: argument checking with messages that name the argument and the expected
//! shape, and float64 output arrays.
//!
//! Inputs may be numpy arrays or nested sequences of real numbers (float32/64 or integer dtypes,
//! which are converted to float64); anything else (float16, masked entries, strings, objects)
//! raises `TypeError` or `ValueError`, a wrong shape `ValueError`. The
//! data is copied into Rust memory, so that solves can run without the interpreter.

use nalgebra::{Matrix3, SMatrix, Vector3};
use numpy::ndarray::{ArrayD, IxDyn};
use numpy::{Element, IntoPyArray, PyArrayDyn, PyArrayMethods, PyUntypedArrayMethods};
use pyo3::exceptions::{PyOverflowError, PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::sync::PyOnceLock;
use pyo3::types::{PyDict, PyList, PyMapping, PyModule, PyTuple};
use serde::de::DeserializeOwned;

/// One dimension of an expected shape.
#[derive(Debug, Clone, Copy)]
pub enum Dim {
    /// Exactly this many entries.
    Fixed(usize),
    /// Any number of entries, shown with this letter in messages (e.g. `M`).
    Any(&'static str),
}

fn shape_text(shape: &[Dim]) -> String {
    let parts: Vec<String> = shape
        .iter()
        .map(|d| match d {
            Dim::Fixed(n) => n.to_string(),
            Dim::Any(name) => (*name).to_string(),
        })
        .collect();
    if parts.len() == 1 {
        format!("({},)", parts[0])
    } else {
        format!("({})", parts.join(", "))
    }
}

fn actual_text(shape: &[usize]) -> String {
    if shape.len() == 1 {
        format!("({},)", shape[0])
    } else {
        let parts: Vec<String> = shape.iter().map(|n| n.to_string()).collect();
        format!("({})", parts.join(", "))
    }
}

/// The `numpy` module, imported once.
pub(crate) fn numpy(py: Python<'_>) -> PyResult<&Bound<'_, PyModule>> {
    static NUMPY: PyOnceLock<Py<PyModule>> = PyOnceLock::new();
    NUMPY
        .get_or_try_init(py, || Ok(py.import("numpy")?.unbind()))
        .map(|m| m.bind(py))
}

/// An input array: its float64 data in C order and its shape.
pub struct Array {
    /// The values, row-major.
    pub data: Vec<f64>,
    /// The shape.
    pub shape: Vec<usize>,
}

/// Converts `obj` to float64 data of one of the allowed `shapes` (tried in order; the first
/// whose number of dimensions matches decides).
///
/// # Errors
/// `TypeError` for data that is not real numbers, `ValueError` for a wrong shape; both name
/// `name` and the expected shapes.
pub fn array(obj: &Bound<'_, PyAny>, name: &str, shapes: &[&[Dim]]) -> PyResult<Array> {
    let py = obj.py();
    let expected = shapes
        .iter()
        .map(|s| shape_text(s))
        .collect::<Vec<_>>()
        .join(" or ");
    let np = numpy(py)?;
    // a masked entry is a missing value: `asarray` would pass the value under the mask on
    if np
        .getattr("ma")?
        .call_method1("is_masked", (obj,))?
        .is_truthy()?
    {
        return Err(PyValueError::new_err(format!(
            "`{name}`: expected a float64 array of shape {expected}, got a masked array with \
             masked entries (fill them, e.g. numpy.ma.filled, or leave those rows out)"
        )));
    }
    let arr = np.call_method1("asarray", (obj,)).map_err(|e| {
        PyValueError::new_err(format!(
            "`{name}`: expected a float64 array of shape {expected}, got an object numpy cannot \
             convert ({})",
            e.value(py)
        ))
    })?;
    let dtype = arr.getattr("dtype")?;
    let kind: String = dtype.getattr("kind")?.extract()?;
    if !matches!(kind.as_str(), "f" | "i" | "u") {
        let what = if obj.is_none() {
            "None".to_string()
        } else {
            format!("dtype {}", dtype.str()?)
        };
        return Err(PyTypeError::new_err(format!(
            "`{name}`: expected a float64 array of shape {expected}, got {what}"
        )));
    }
    let itemsize: usize = dtype.getattr("itemsize")?.extract()?;
    if kind == "f" && itemsize < 4 {
        return Err(PyTypeError::new_err(format!(
            "`{name}`: expected a float64 array of shape {expected}, got dtype {} (about 3 \
             significant digits: convert it to float64 where the data were measured)",
            dtype.str()?
        )));
    }
    // C order and float64 (`ascontiguousarray` would turn a 0-d array into a 1-d one)
    let kwargs = pyo3::types::PyDict::new(py);
    kwargs.set_item("dtype", np.getattr("float64")?)?;
    kwargs.set_item("order", "C")?;
    let arr = np
        .call_method("asarray", (arr,), Some(&kwargs))?
        .cast_into::<PyArrayDyn<f64>>()?;
    let shape = arr.shape().to_vec();
    let fits = shapes.iter().any(|s| {
        s.len() == shape.len()
            && s.iter().zip(&shape).all(|(d, &n)| match d {
                Dim::Fixed(k) => *k == n,
                Dim::Any(_) => true,
            })
    });
    if !fits {
        return Err(crate::errors::shape_error(
            py,
            name,
            &expected,
            &shape,
            format!(
                "`{name}`: expected a float64 array of shape {expected}, got shape {}",
                actual_text(&shape)
            ),
        ));
    }
    let ro = arr.readonly();
    let data = ro.as_array().iter().copied().collect();
    Ok(Array { data, shape })
}

/// A vector of exactly `n` entries.
pub fn vector(obj: &Bound<'_, PyAny>, name: &str, n: usize) -> PyResult<Vec<f64>> {
    Ok(array(obj, name, &[&[Dim::Fixed(n)]])?.data)
}

/// A 2-D array `(M, cols)`; returns the row-major data and `M`.
pub fn rows(obj: &Bound<'_, PyAny>, name: &str, cols: usize) -> PyResult<(Vec<f64>, usize)> {
    let a = array(obj, name, &[&[Dim::Any("M"), Dim::Fixed(cols)]])?;
    Ok((a.data, a.shape[0]))
}

/// An optional per-row input that may also be given once for all rows: `(cols,)` or `(m, cols)`.
/// Returns `None` for `None`, else one `cols`-vector per row.
pub fn broadcast_rows(
    obj: Option<&Bound<'_, PyAny>>,
    name: &str,
    m: usize,
    cols: usize,
) -> PyResult<Option<Vec<Vec<f64>>>> {
    let Some(obj) = obj.filter(|o| !o.is_none()) else {
        return Ok(None);
    };
    let a = array(
        obj,
        name,
        &[&[Dim::Fixed(cols)], &[Dim::Fixed(m), Dim::Fixed(cols)]],
    )?;
    Ok(Some(if a.shape.len() == 1 {
        vec![a.data; m]
    } else {
        a.data.chunks(cols).map(<[f64]>::to_vec).collect()
    }))
}

/// A numpy array of the given shape (`data` row-major, of matching length).
pub fn out<'py, T: Element>(
    py: Python<'py>,
    shape: &[usize],
    data: Vec<T>,
) -> PyResult<Bound<'py, PyArrayDyn<T>>> {
    let a = ArrayD::from_shape_vec(IxDyn(shape), data)
        .map_err(|e| PyValueError::new_err(format!("internal shape error: {e}")))?;
    Ok(a.into_pyarray(py))
}

/// Row-major entries of a 3x3 matrix.
pub fn mat3(m: &Matrix3<f64>) -> [f64; 9] {
    let mut v = [0.0; 9];
    for i in 0..3 {
        for j in 0..3 {
            v[3 * i + j] = m[(i, j)];
        }
    }
    v
}

/// Row-major entries of the leading `rows x cols` block of a matrix.
pub fn block<const R: usize, const C: usize>(
    m: &SMatrix<f64, R, C>,
    rows: usize,
    cols: usize,
) -> Vec<f64> {
    let mut v = Vec::with_capacity(rows * cols);
    for i in 0..rows {
        for j in 0..cols {
            v.push(m[(i, j)]);
        }
    }
    v
}

/// The entries of a 3-vector.
pub fn vec3(v: &Vector3<f64>) -> [f64; 3] {
    [v.x, v.y, v.z]
}

/// `obj` with every numpy array and numpy scalar inside it (at any depth of dicts, mappings,
/// lists and tuples) replaced by its `tolist()`: nested lists of Python numbers, which serde
/// reads as sequences and numbers.
fn plain<'py>(obj: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyAny>> {
    let py = obj.py();
    if let Ok(m) = obj.cast::<PyMapping>() {
        let out = PyDict::new(py);
        for item in m.items()?.iter() {
            let (k, v): (Bound<'py, PyAny>, Bound<'py, PyAny>) = item.extract()?;
            out.set_item(k, plain(&v)?)?;
        }
        return Ok(out.into_any());
    }
    if obj.cast::<PyList>().is_ok() || obj.cast::<PyTuple>().is_ok() {
        let items: Vec<Bound<'py, PyAny>> = obj
            .try_iter()?
            .map(|v| plain(&v?))
            .collect::<PyResult<_>>()?;
        return Ok(PyList::new(py, items)?.into_any());
    }
    if obj.hasattr("dtype")? && obj.hasattr("tolist")? {
        return plain(&obj.call_method0("tolist")?);
    }
    Ok(obj.clone())
}

/// Reads `obj` (a dict with the fields of a configuration file, or any Python value mirroring
/// `T`) through serde. numpy arrays and scalars inside it count as lists and numbers. The
/// error names the field where reading failed (`` field `tubes[1].outer_radius_m`: ... ``).
///
/// # Errors
/// The message of the first field that `T` refuses, or the Python error of a mapping or
/// sequence that cannot be iterated.
pub fn from_python<T: DeserializeOwned>(obj: &Bound<'_, PyAny>) -> Result<T, String> {
    let obj = plain(obj).map_err(|e| e.to_string())?;
    let mut de = pythonize::Depythonizer::from_object(&obj);
    serde_path_to_error::deserialize(&mut de).map_err(|e| {
        let path = e.path().to_string();
        let inner = e.into_inner();
        if path == "." || path.is_empty() {
            inner.to_string()
        } else {
            format!("field `{path}`: {inner}")
        }
    })
}

/// A count or seed: a Python integer in `0..=u64::MAX` (booleans and floats refused).
///
/// # Errors
/// `TypeError` for a non-integer, `ValueError` for a negative or too large one; both name
/// `name`.
pub fn unsigned(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<u64> {
    let py = obj.py();
    // Python and numpy integers (`__index__`), not booleans
    let is_int = !obj.is_instance_of::<pyo3::types::PyBool>()
        && (obj.is_instance_of::<pyo3::types::PyInt>() || obj.hasattr("__index__")?);
    if !is_int {
        return Err(PyTypeError::new_err(format!(
            "`{name}`: expected an integer >= 0, got {}",
            obj.get_type().name()?
        )));
    }
    match obj.extract::<u64>() {
        Ok(v) => Ok(v),
        Err(e) if e.is_instance_of::<PyOverflowError>(py) => {
            let negative = obj.lt(0)?;
            Err(PyValueError::new_err(if negative {
                format!("`{name}`: expected an integer >= 0, got {}", obj.repr()?)
            } else {
                format!(
                    "`{name}`: expected an integer below 2**64, got {}",
                    obj.repr()?
                )
            }))
        }
        Err(e) => Err(e),
    }
}

/// As [`unsigned`], for a count that must fit in memory (`usize`).
///
/// # Errors
/// As [`unsigned`].
pub fn count(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<usize> {
    let v = unsigned(obj, name)?;
    usize::try_from(v).map_err(|_| {
        PyValueError::new_err(format!(
            "`{name}`: expected an integer in 0..={}, got {v}",
            usize::MAX
        ))
    })
}

/// `from_py_with` extractors of the integer arguments, named in their errors.
pub mod int_arg {
    use super::*;

    /// `seed`.
    pub fn seed(obj: &Bound<'_, PyAny>) -> PyResult<u64> {
        unsigned(obj, "seed")
    }

    /// `m` (a number of samples).
    pub fn m(obj: &Bound<'_, PyAny>) -> PyResult<usize> {
        count(obj, "m")
    }

    /// `n_starts`.
    pub fn n_starts(obj: &Bound<'_, PyAny>) -> PyResult<usize> {
        count(obj, "n_starts")
    }

    /// `backbone_points`.
    pub fn backbone_points(obj: &Bound<'_, PyAny>) -> PyResult<usize> {
        count(obj, "backbone_points")
    }

    /// An optional `seed` (None: the scenario's).
    pub fn seed_opt(obj: &Bound<'_, PyAny>) -> PyResult<Option<u64>> {
        (!obj.is_none()).then(|| unsigned(obj, "seed")).transpose()
    }

    /// An optional `horizon` (None: the settings').
    pub fn horizon_opt(obj: &Bound<'_, PyAny>) -> PyResult<Option<usize>> {
        (!obj.is_none()).then(|| count(obj, "horizon")).transpose()
    }
}
