//! The command line's own pieces of `adsim live`, `adsim emulate` and `adsim replay`: device
//! detection, emulated devices, status line, signal handling. The live session itself and its
//! configuration file are in the library (`adsim_io::engine::session`).

pub mod detect;
pub mod emulator;
pub mod signals;
pub mod status;
