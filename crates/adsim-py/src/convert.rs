//! numpy ↔ Rust conversions. No numerics here: shapes, dtypes and copies only.
//!
//! - A C-contiguous `float64` array becomes a slice **without a copy**; an (…, 3) array becomes
//!   `&[[f64; 3]]` through `as_chunks` (still no copy).
//! - Other numeric inputs (integer or `float32` arrays, lists, scalars) are converted once with
//!   `numpy.asarray(x, dtype=float64, order="C")`, as numpy functions do.
//! - Non-numeric dtypes (complex, strings, objects) raise `TypeError`; a wrong shape raises
//!   `ValueError`. Both messages name the argument and the shape expected.
//! - Results go back as owned numpy arrays built from `Vec`s (no second copy).

use numpy::ndarray::{ArrayD, IxDyn};
use numpy::{
    PyArrayDescrMethods, PyArrayDyn, PyArrayMethods, PyReadonlyArrayDyn, PyUntypedArray,
    PyUntypedArrayMethods,
};
use pyo3::intern;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyString};

use crate::error::{BindError, BindResult};

/// A read-only float64 view of a Python argument, contiguous, with the argument's name.
pub(crate) struct FloatArg<'py> {
    array: PyReadonlyArrayDyn<'py, f64>,
    name: &'static str,
}

impl<'py> FloatArg<'py> {
    /// Extracts `obj` as a float64 array. `expected` is the shape for the error message, e.g.
    /// `"(N, 3)"`.
    pub(crate) fn extract(
        obj: &Bound<'py, PyAny>,
        name: &'static str,
        expected: &str,
    ) -> PyResult<Self> {
        if let Ok(a) = obj.cast::<PyArrayDyn<f64>>()
            && a.is_c_contiguous()
        {
            return Ok(FloatArg {
                array: a.readonly(),
                name,
            });
        }
        let py = obj.py();
        let numpy = py.import(intern!(py, "numpy"))?;
        let array = asarray_named(&numpy, obj, name, expected)?;
        let untyped = array.cast::<PyUntypedArray>()?;
        let kind = untyped.dtype().kind();
        if !matches!(kind, b'b' | b'i' | b'u' | b'f') {
            let dtype = untyped.dtype().str()?.to_string();
            return Err(BindError::type_(format!(
                "{name}: expected a real (float64) array of shape {expected}, got dtype {dtype}"
            ))
            .into());
        }
        // `asarray(order="C")`, not `ascontiguousarray`, which turns 0-d arrays into (1,)
        let kwargs = PyDict::new(py);
        kwargs.set_item(intern!(py, "dtype"), intern!(py, "float64"))?;
        kwargs.set_item(intern!(py, "order"), intern!(py, "C"))?;
        let converted = numpy
            .call_method(intern!(py, "asarray"), (array,), Some(&kwargs))?
            .cast_into::<PyArrayDyn<f64>>()?;
        Ok(FloatArg {
            array: converted.readonly(),
            name,
        })
    }

    pub(crate) fn name(&self) -> &'static str {
        self.name
    }

    pub(crate) fn shape(&self) -> &[usize] {
        self.array.shape()
    }

    /// All elements in C order.
    pub(crate) fn as_slice(&self) -> BindResult<&[f64]> {
        self.array
            .as_slice()
            .map_err(|e| BindError::value(format!("{}: {e}", self.name)))
    }

    /// The elements as 3-vectors; the last axis must have length 3.
    pub(crate) fn as_vec3s(&self, expected: &str) -> BindResult<&[[f64; 3]]> {
        if self.shape().last() != Some(&3) {
            return Err(shape_error(self.name, expected, self.shape()));
        }
        let (vectors, rest) = self.as_slice()?.as_chunks::<3>();
        debug_assert!(rest.is_empty());
        Ok(vectors)
    }

    /// The elements as 4-vectors; the last axis must have length 4.
    pub(crate) fn as_vec4s(&self, expected: &str) -> BindResult<&[[f64; 4]]> {
        if self.shape().last() != Some(&4) {
            return Err(shape_error(self.name, expected, self.shape()));
        }
        let (vectors, rest) = self.as_slice()?.as_chunks::<4>();
        debug_assert!(rest.is_empty());
        Ok(vectors)
    }

    /// (N, 3) (or (3,) when `allow_single`): the vectors, and whether the input was one vector.
    pub(crate) fn as_vec3_rows(&self, allow_single: bool) -> BindResult<(&[[f64; 3]], bool)> {
        let expected = if allow_single {
            "(N, 3) or (3,)"
        } else {
            "(N, 3)"
        };
        match self.shape() {
            [_, 3] => Ok((self.as_vec3s(expected)?, false)),
            [3] if allow_single => Ok((self.as_vec3s(expected)?, true)),
            other => Err(shape_error(self.name, expected, other)),
        }
    }
}

/// `ValueError` naming the argument, the expected shape and the shape given.
pub(crate) fn shape_error(name: &str, expected: &str, got: &[usize]) -> BindError {
    BindError::value(format!(
        "{name}: expected an array of shape {expected}, got shape {}",
        shape_str(got)
    ))
}

/// `(2, 3)`, `(3,)`, `()`: numpy's spelling of a shape.
pub(crate) fn shape_str(shape: &[usize]) -> String {
    match shape {
        [] => "()".to_string(),
        [n] => format!("({n},)"),
        _ => {
            let parts: Vec<String> = shape.iter().map(usize::to_string).collect();
            format!("({})", parts.join(", "))
        }
    }
}

/// A float argument that is one number for all or one per element.
#[derive(Copy, Clone)]
pub(crate) enum PerItem<'a> {
    All(f64),
    Each(&'a [f64]),
}

impl PerItem<'_> {
    #[inline]
    pub(crate) fn get(&self, i: usize) -> f64 {
        match self {
            PerItem::All(v) => *v,
            PerItem::Each(v) => v[i],
        }
    }
}

/// One argument to [`broadcast`]: its name, shape and values in C order.
pub(crate) struct Broadcastable<'a> {
    pub(crate) name: &'a str,
    pub(crate) shape: &'a [usize],
    pub(crate) values: &'a [f64],
}

/// Broadcasts scalar-or-array arguments to one shape, numpy-style but restricted to "a scalar
/// (or one element) or the common shape". Returns the common shape (`()` when all are scalars)
/// and one [`PerItem`] per argument.
pub(crate) fn broadcast<'a>(
    args: &[Broadcastable<'a>],
) -> BindResult<(Vec<usize>, Vec<PerItem<'a>>)> {
    let is_scalar = |a: &Broadcastable<'_>| a.values.len() == 1 && a.shape.len() <= 1;
    let mut common: Option<&[usize]> = None;
    for arg in args.iter().filter(|a| !is_scalar(a)) {
        match common {
            None => common = Some(arg.shape),
            Some(c) if c == arg.shape => {}
            Some(c) => {
                return Err(BindError::value(format!(
                    "{}: shape {} does not match the shape {} of the other arguments \
                     (each must be a scalar or have the same shape)",
                    arg.name,
                    shape_str(arg.shape),
                    shape_str(c)
                )));
            }
        }
    }
    let shape = match common {
        Some(c) => c.to_vec(),
        None if args.iter().any(|a| a.shape.len() == 1) => vec![1],
        None => Vec::new(),
    };
    let per = args
        .iter()
        .map(|a| {
            if is_scalar(a) {
                PerItem::All(a.values[0])
            } else {
                PerItem::Each(a.values)
            }
        })
        .collect();
    Ok((shape, per))
}

/// A numpy float64 array of `shape` owning `data` (moved, not copied).
pub(crate) fn to_numpy<'py>(
    py: Python<'py>,
    shape: &[usize],
    data: Vec<f64>,
) -> PyResult<Bound<'py, PyAny>> {
    array_of(py, shape, data)
}

/// A numpy array of any element type owning `data`.
pub(crate) fn array_of<'py, T: numpy::Element>(
    py: Python<'py>,
    shape: &[usize],
    data: Vec<T>,
) -> PyResult<Bound<'py, PyAny>> {
    let array = ArrayD::from_shape_vec(IxDyn(shape), data)
        .map_err(|e| BindError::value(format!("internal shape error: {e}")))?;
    Ok(PyArrayDyn::from_owned_array(py, array).into_any())
}

/// Times as decimal years, from `numpy.datetime64` arrays (any unit), `datetime`/`date`
/// objects (naive ones are UTC; aware ones are converted to UTC), ISO 8601 strings, or decimal
/// years (floats or ints). Returns the values and the input's shape.
/// `numpy.asarray(obj)`. numpy's own message (a ragged list, an object it cannot convert) does
/// not say which argument it was about: this says it, keeping numpy's exception type.
fn asarray_named<'py>(
    numpy: &Bound<'py, PyModule>,
    obj: &Bound<'py, PyAny>,
    name: &str,
    expected: &str,
) -> PyResult<Bound<'py, PyAny>> {
    let py = obj.py();
    numpy
        .call_method1(intern!(py, "asarray"), (obj,))
        .map_err(|e| {
            let message = format!(
                "{name}: expected a real array of shape {expected}: {}",
                e.value(py)
            );
            if e.is_instance_of::<pyo3::exceptions::PyTypeError>(py) {
                PyErr::from(BindError::type_(message))
            } else {
                PyErr::from(BindError::value(message))
            }
        })
}

pub(crate) fn decimal_years(obj: &Bound<'_, PyAny>) -> PyResult<(Vec<f64>, Vec<usize>)> {
    let py = obj.py();
    if let Ok(s) = obj.cast::<PyString>() {
        let text = s.to_cow()?;
        let year = adsim_core::time::parse_time(&text)
            .map_err(|e| BindError::value(format!("time: cannot parse {text:?}: {e}")))?;
        return Ok((vec![year], Vec::new()));
    }
    let numpy = py.import(intern!(py, "numpy"))?;
    let array = asarray_named(&numpy, obj, "time", "(N,)")?;
    let untyped = array.cast::<PyUntypedArray>()?;
    let shape = untyped.shape().to_vec();
    match untyped.dtype().kind() {
        b'M' => {
            let ns = array
                .call_method1(intern!(py, "astype"), (intern!(py, "datetime64[ns]"),))?
                .call_method1(intern!(py, "astype"), (intern!(py, "int64"),))?;
            let ns = numpy
                .call_method1(intern!(py, "ascontiguousarray"), (ns,))?
                .cast_into::<PyArrayDyn<i64>>()?;
            let ns = ns.readonly();
            let ns = ns
                .as_slice()
                .map_err(|e| BindError::value(format!("time: {e}")))?;
            let years = ns
                .iter()
                .enumerate()
                .map(|(i, &t)| {
                    if t == i64::MIN {
                        Err(BindError::value(format!(
                            "time: NaT (not a time) at index {i}"
                        )))
                    } else {
                        Ok(adsim_core::time::decimal_year_from_unix_ns(t))
                    }
                })
                .collect::<BindResult<Vec<f64>>>()?;
            Ok((years, shape))
        }
        b'b' | b'i' | b'u' | b'f' => {
            let arg = FloatArg::extract(&array, "time", "(N,)")?;
            Ok((arg.as_slice()?.to_vec(), shape))
        }
        b'O' | b'U' | b'S' => {
            let flat = array.call_method0(intern!(py, "ravel"))?;
            let mut years = Vec::new();
            for (i, item) in flat.try_iter()?.enumerate() {
                years.push(decimal_year_of_object(&item?).map_err(|e| {
                    let message = format!("time[{i}]: {}", e.value(py));
                    if e.is_instance_of::<pyo3::exceptions::PyTypeError>(py) {
                        BindError::type_(message)
                    } else {
                        BindError::value(message)
                    }
                })?);
            }
            Ok((years, shape))
        }
        other => Err(BindError::type_(format!(
            "time: expected numpy.datetime64, datetime, ISO 8601 strings or decimal years, \
             got dtype kind {:?}",
            other as char
        ))
        .into()),
    }
}

fn decimal_year_of_object(item: &Bound<'_, PyAny>) -> PyResult<f64> {
    let py = item.py();
    if let Ok(s) = item.cast::<PyString>() {
        let text = s.to_cow()?;
        return adsim_core::time::parse_time(&text)
            .map_err(|e| BindError::value(format!("cannot parse {text:?}: {e}")).into());
    }
    if let Ok(bytes) = item.extract::<Vec<u8>>()
        && let Ok(text) = std::str::from_utf8(&bytes)
    {
        return adsim_core::time::parse_time(text)
            .map_err(|e| BindError::value(format!("cannot parse {text:?}: {e}")).into());
    }
    if let Ok(year) = item.extract::<f64>() {
        return Ok(year);
    }
    let datetime = py.import(intern!(py, "datetime"))?;
    let date_type = datetime.getattr(intern!(py, "date"))?;
    if !item.is_instance(&date_type)? {
        return Err(BindError::type_(format!(
            "expected a datetime, date, ISO 8601 string or decimal year, got {}",
            item.get_type().name()?
        ))
        .into());
    }
    let mut naive_utc = item.clone();
    if item.hasattr(intern!(py, "tzinfo"))? && !item.getattr(intern!(py, "tzinfo"))?.is_none() {
        let utc = datetime
            .getattr(intern!(py, "timezone"))?
            .getattr(intern!(py, "utc"))?;
        let kwargs = PyDict::new(py);
        kwargs.set_item("tzinfo", py.None())?;
        naive_utc = item
            .call_method1(intern!(py, "astimezone"), (utc,))?
            .call_method(intern!(py, "replace"), (), Some(&kwargs))?;
    }
    let numpy = py.import(intern!(py, "numpy"))?;
    let ns: i64 = numpy
        .call_method1(intern!(py, "datetime64"), (naive_utc, intern!(py, "ns")))?
        .call_method1(intern!(py, "astype"), (intern!(py, "int64"),))?
        .extract()?;
    Ok(adsim_core::time::decimal_year_from_unix_ns(ns))
}
