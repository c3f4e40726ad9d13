//! # adsim-py
//!
//! The `_adsim` extension module behind `import adsim`: converts numpy arrays to slices and
//! delegates to `adsim-core` and `adsim-io`. No algorithm lives here.
#![allow(unsafe_code)] // pyo3's macros expand to unsafe code; none is written by hand here.

use pyo3::prelude::*;

/// The extension module.
#[pymodule]
mod _adsim {
    use super::*;

    #[pymodule_init]
    fn init(m: &Bound<'_, PyModule>) -> PyResult<()> {
        m.add("__version__", env!("CARGO_PKG_VERSION"))?;
        Ok(())
    }
}
