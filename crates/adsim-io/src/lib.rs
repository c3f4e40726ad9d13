//! # adsim-io
//!
//! Everything between the wire and the numbers: push-style decoders and byte-exact encoders for
//! the three devices of an adsim table (Honeywell HMR2300 magnetometer, Crossbow IMU400-family
//! IMU, Ashtech Z-12 GPS), their set-up commands, serial ports, and the MCAP run file.
//!
//! **Design decision:** bytes are pushed in and frames come out; errors are items of the
//! stream, never its end, and every byte is accounted for ([`decode::DecodeStats`]). Decoders do
//! not tell time: the caller stamps each chunk with its arrival time.
//!
//! Conventions (frames, units, time) are those of `adsim-core`.
//!
//! ## Rooms
//!
//! | module | what | may use |
//! | --- | --- | --- |
//! | [`protocol`] | the device grammars, host and device side (`no_std`) | `adsim-core` only |
//! | `run` | the MCAP run file: channels, schemas, reader, writer, recovery, recording decoded streams, the truth record | `protocol` |
//! | `engine` | alignment, attitude pipeline, calibration files, whole-run jobs | `protocol`, `run`, `serial` |
//! | `sim` | the simulator, trajectories, device models, the emulator | `protocol`, `run` |
//! | `serial` | serial ports | nothing of this crate |
//!
//! `scripts/check-rooms.py` (CI) fails on an import through a door not in this table. The old
//! top-level paths (`adsim_io::hmr2300`, `adsim_io::offline`, …) remain as aliases.
//!
//! ## Using a decoder
//!
//! Create it, [`decode::Decoder::feed`] it every chunk read from a port, and run the returned
//! iterator to its end; it yields `Ok(frame)` for each frame completed and `Err(e)` for each
//! stretch of bytes dropped, with `e.kind()` saying why.
//!
//! ## Adding a protocol
//!
//! A module `protocol/<proto>/` with `decode.rs` (a [`decode::Decoder`]), `encode.rs` (frame → bytes),
//! `command.rs` and an error enum implementing [`decode::ProtocolError`]; a property test and a
//! fuzz target.
#![cfg_attr(not(feature = "std"), no_std)]
#![forbid(unsafe_code)]
#![deny(missing_docs)]

pub mod protocol;

#[cfg(feature = "std")]
pub mod engine;
#[cfg(feature = "sim")]
pub mod fuzzing;
#[cfg(feature = "mcap")]
pub mod run;
#[cfg(feature = "serial")]
pub mod serial;
#[cfg(feature = "sim")]
pub mod sim;
pub mod testing;

// The paths before the rooms (issue 12): code outside the crate keeps compiling unchanged.
#[cfg(feature = "std")]
#[doc(hidden)]
pub use engine::{align, calfile, pipeline};
#[cfg(feature = "mcap")]
#[doc(hidden)]
pub use engine::{offline, runcal};
#[cfg(feature = "std")]
#[doc(hidden)]
pub use protocol::z12;
#[doc(hidden)]
pub use protocol::{decode, hmr2300, xbow};
#[cfg(feature = "mcap")]
#[doc(hidden)]
pub use run::record;
