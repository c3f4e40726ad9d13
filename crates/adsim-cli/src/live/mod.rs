//! The pieces of `adsim live`, `adsim emulate` and `adsim replay`: configuration file, device
//! detection, emulated devices, status line, signal handling.

pub mod config;
pub mod detect;
pub mod emulator;
pub mod signals;
pub mod status;
