//! # adsim-py
//!
//! The `_adsim` extension module behind `import adsim`: converts numpy arrays to slices and
//! delegates to `adsim-core` and `adsim-io`. No algorithm lives here.
//!
//! **Design decision:** a thin layer with one error mapping ([`error`]), one GIL-release door
//! ([`detach`]) and one conversion module ([`convert`]); one file per Python topic
//! (`attitude`, `geomag`, `calib`, `io`). The hand-written stub `python/adsim/_adsim.pyi` is the
//! API reference, checked against this module by `mypy.stubtest` in CI.
#![allow(unsafe_code)] // pyo3's macros expand to unsafe code; none is written by hand here.

use pyo3::prelude::*;

pub(crate) mod convert;
pub(crate) mod detach;
pub(crate) mod error;

pub(crate) mod attitude;
pub(crate) mod calib;
pub(crate) mod emulator;
pub(crate) mod geomag;
pub(crate) mod io;
pub(crate) mod live;
pub(crate) mod track;

/// Cargo's version in PEP 440 form (`0.1.0-alpha.1` → `0.1.0a1`).
fn pep440_version() -> String {
    env!("CARGO_PKG_VERSION")
        .replace("-alpha.", "a")
        .replace("-beta.", "b")
        .replace("-rc.", "rc")
}

/// The extension module.
#[pymodule]
mod _adsim {
    use super::*;

    #[pymodule_init]
    fn init(m: &Bound<'_, PyModule>) -> PyResult<()> {
        // --- metadata
        m.add("__version__", pep440_version())?;
        m.add(
            "build_profile",
            if cfg!(debug_assertions) {
                "debug"
            } else {
                "release"
            },
        )?;
        // --- exceptions
        error::register(m)?;
        // --- attitude: QUEST, Euler angles
        attitude::register(m)?;
        // --- reference models: IGRF-14, WGS-84 gravity
        geomag::register(m)?;
        // --- calibration and cal.json
        calib::register(m)?;
        // --- device decoders and run files
        io::register(m)?;
        // --- gyro-aided attitude: filter and smoother
        track::register(m)?;
        // --- emulated devices on pseudo-terminals
        emulator::register(m)?;
        // --- the live session: ports, recording, attitude while it records
        live::register(m)?;
        Ok(())
    }
}
