//! The command line's own pieces of `adsim live`, `adsim emulate` and `adsim replay`: status
//! line, signal handling. The live session and its configuration file are the library's
//! (`adsim_io::engine::session`), device detection (`adsim_io::engine::detect`) and the emulated
//! devices (`adsim_io::sim::emulator`) too.

pub mod signals;
pub mod status;

pub use adsim_io::engine::detect;
