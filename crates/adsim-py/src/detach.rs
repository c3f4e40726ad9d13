//! The one door for long-running calls (polars' `enter_polars`): release the GIL, run plain Rust
//! on plain data, take the GIL back and convert the error.
//!
//! Inputs are extracted into slices and owned values *before* the closure; no `Bound` value goes
//! inside (the `Send` bound of `py.detach` enforces it). Every batch call of the bindings goes
//! through [`Detach::detached`], so other Python threads run while adsim computes.

use pyo3::prelude::*;

use crate::error::BindResult;

/// Runs closures without the GIL.
pub(crate) trait Detach {
    /// Runs `f` with the GIL released and converts its error to a Python exception.
    fn detached<T, F>(self, f: F) -> PyResult<T>
    where
        T: Send,
        F: FnOnce() -> BindResult<T> + Send;
}

impl Detach for Python<'_> {
    fn detached<T, F>(self, f: F) -> PyResult<T>
    where
        T: Send,
        F: FnOnce() -> BindResult<T> + Send,
    {
        self.detach(f).map_err(PyErr::from)
    }
}
