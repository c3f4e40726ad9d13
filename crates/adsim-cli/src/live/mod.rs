//! The pieces of `adsim live`, `adsim emulate` and `adsim replay`: configuration file, status
//! line, signal handling. Device detection is the library's (`adsim_io::engine::detect`), the
//! emulated devices too (`adsim_io::sim::emulator`).

pub mod config;
pub mod signals;
pub mod status;

pub use adsim_io::engine::detect;
