//! The one error mapping of the bindings: every failure of core, io or of the conversions becomes
//! a [`BindError`], and one `From<BindError> for PyErr` turns it into a Python exception.
//!
//! Exception classes (module `adsim`): `AdsimError(Exception)` is the base; `AttitudeError`,
//! `GeomagError`, `CalibrationError`, `DecodeError` and `RunFileError` derive from it *and* from
//! `ValueError`, so `except ValueError` catches bad input whatever its origin. I/O errors map by
//! kind to `FileNotFoundError`, `PermissionError`, `IsADirectoryError` or `OSError` (polars'
//! rule). A Python exception that travelled through Rust comes out unchanged.

use std::fmt::Display;
use std::path::{Path, PathBuf};

use pyo3::exceptions::{
    PyException, PyFileNotFoundError, PyIsADirectoryError, PyOSError, PyPermissionError,
    PyTypeError, PyValueError,
};
use pyo3::prelude::*;
use pyo3::sync::PyOnceLock;
use pyo3::types::{PyDict, PyTuple, PyType};

/// The exception classes of the `adsim` module.
#[derive(Copy, Clone, Debug)]
pub(crate) enum Exc {
    /// `AdsimError`: the base of every adsim-specific exception.
    Adsim,
    /// `AttitudeError`: an attitude problem that has no solution (parallel vectors, bad weights).
    Attitude,
    /// `GeomagError`: a position or time outside the field or gravity model.
    Geomag,
    /// `CalibrationError`: the calibration solver could not produce a calibration, or a
    /// calibration file is malformed.
    Calibration,
    /// `DecodeError`: bytes that are not what the device protocol says.
    Decode,
    /// `RunFileError`: a run file that is not a readable MCAP adsim run.
    RunFile,
}

impl Exc {
    pub(crate) const ALL: [Exc; 6] = [
        Exc::Adsim,
        Exc::Attitude,
        Exc::Geomag,
        Exc::Calibration,
        Exc::Decode,
        Exc::RunFile,
    ];

    pub(crate) fn name(self) -> &'static str {
        match self {
            Exc::Adsim => "AdsimError",
            Exc::Attitude => "AttitudeError",
            Exc::Geomag => "GeomagError",
            Exc::Calibration => "CalibrationError",
            Exc::Decode => "DecodeError",
            Exc::RunFile => "RunFileError",
        }
    }

    fn doc(self) -> &'static str {
        match self {
            Exc::Adsim => "Base class of the exceptions raised by adsim.",
            Exc::Attitude => {
                "An attitude problem without a solution: too few or parallel observations, \
                 zero or non-finite vectors, non-positive weights or sigmas."
            }
            Exc::Geomag => {
                "A position or time outside the IGRF-14 / WGS-84 models (e.g. a date outside \
                 1900-2030, a latitude beyond +-90 deg, a non-finite input)."
            }
            Exc::Calibration => {
                "The calibration solver failed (too few or degenerate samples, no convergence), \
                 or a calibration file is malformed."
            }
            Exc::Decode => "Bytes that do not follow the device protocol.",
            Exc::RunFile => "A file that is not a readable adsim MCAP run.",
        }
    }

    fn cell(self) -> &'static PyOnceLock<Py<PyType>> {
        static CELLS: [PyOnceLock<Py<PyType>>; 6] = [
            PyOnceLock::new(),
            PyOnceLock::new(),
            PyOnceLock::new(),
            PyOnceLock::new(),
            PyOnceLock::new(),
            PyOnceLock::new(),
        ];
        &CELLS[self as usize]
    }

    /// The class object, created on first use with `type(name, bases, ns)`: pyo3's
    /// `create_exception!` takes one base, and these need two.
    pub(crate) fn type_object(self, py: Python<'_>) -> PyResult<Bound<'_, PyType>> {
        let ty = self
            .cell()
            .get_or_try_init(py, || -> PyResult<Py<PyType>> {
                let bases = match self {
                    Exc::Adsim => PyTuple::new(py, [py.get_type::<PyException>()])?,
                    _ => PyTuple::new(
                        py,
                        [Exc::Adsim.type_object(py)?, py.get_type::<PyValueError>()],
                    )?,
                };
                let ns = PyDict::new(py);
                ns.set_item("__module__", "adsim")?;
                ns.set_item("__doc__", self.doc())?;
                let created = py
                    .get_type::<PyType>()
                    .call1((self.name(), bases, ns))?
                    .cast_into::<PyType>()?;
                Ok(created.unbind())
            })?;
        Ok(ty.bind(py).clone())
    }

    pub(crate) fn err(self, py: Python<'_>, message: String) -> PyErr {
        match self.type_object(py) {
            Ok(ty) => PyErr::from_type(ty, message),
            Err(e) => e,
        }
    }
}

/// Every failure of a binding call, before it becomes a Python exception.
#[derive(Debug)]
pub(crate) enum BindError {
    /// Bad argument value or shape: `ValueError`.
    Value(String),
    /// Bad argument type or dtype: `TypeError`.
    Type(String),
    /// An adsim-specific failure, with its class and message.
    Adsim(Exc, String),
    /// An I/O failure on a file, mapped by kind.
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    /// A Python exception passing through unchanged.
    Python(PyErr),
}

pub(crate) type BindResult<T> = Result<T, BindError>;

impl BindError {
    pub(crate) fn value(message: impl Into<String>) -> Self {
        BindError::Value(message.into())
    }

    pub(crate) fn type_(message: impl Into<String>) -> Self {
        BindError::Type(message.into())
    }

    pub(crate) fn adsim(exc: Exc, message: impl Display) -> Self {
        BindError::Adsim(exc, message.to_string())
    }
}

impl From<PyErr> for BindError {
    fn from(e: PyErr) -> Self {
        BindError::Python(e)
    }
}

impl From<BindError> for PyErr {
    fn from(e: BindError) -> PyErr {
        match e {
            BindError::Value(m) => PyValueError::new_err(m),
            BindError::Type(m) => PyTypeError::new_err(m),
            BindError::Adsim(exc, m) => Python::attach(|py| exc.err(py, m)),
            BindError::Io { path, source } => io_to_py(&path, &source),
            BindError::Python(e) => e,
        }
    }
}

/// An `std::io::Error` on `path` as the Python exception of its kind. The `filename` attribute
/// is set, as Python's own `open` does.
pub(crate) fn io_to_py(path: &Path, source: &std::io::Error) -> PyErr {
    use std::io::ErrorKind;
    let errno = source.raw_os_error().unwrap_or(0);
    let args = (errno, source.to_string(), path.display().to_string());
    match source.kind() {
        ErrorKind::NotFound => PyFileNotFoundError::new_err(args),
        ErrorKind::PermissionDenied => PyPermissionError::new_err(args),
        ErrorKind::IsADirectory => PyIsADirectoryError::new_err(args),
        _ => PyOSError::new_err(args),
    }
}

/// `map_err(to_py_err)` for any displayable error that should become a plain `ValueError`.
#[allow(dead_code)]
pub(crate) fn to_py_err(e: impl Display) -> PyErr {
    PyValueError::new_err(e.to_string())
}

/// Adds the exception classes to the module.
pub(crate) fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    for exc in Exc::ALL {
        m.add(exc.name(), exc.type_object(m.py())?)?;
    }
    Ok(())
}
