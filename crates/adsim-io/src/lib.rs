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
//! ## Using a decoder
//!
//! Create it, [`decode::Decoder::feed`] it every chunk read from a port, and run the returned
//! iterator to its end; it yields `Ok(frame)` for each frame completed and `Err(e)` for each
//! stretch of bytes dropped, with `e.kind()` saying why.
//!
//! ## Adding a protocol
//!
//! A module `<proto>/` with `decode.rs` (a [`decode::Decoder`]), `encode.rs` (frame → bytes),
//! `command.rs` and an error enum implementing [`decode::ProtocolError`]; a property test and a
//! fuzz target.
#![cfg_attr(not(feature = "std"), no_std)]
#![forbid(unsafe_code)]
#![deny(missing_docs)]

#[cfg(feature = "std")]
pub mod align;
#[cfg(feature = "std")]
pub mod calfile;
pub mod decode;
#[cfg(feature = "std")]
pub mod engine;
#[cfg(feature = "sim")]
pub mod fuzzing;
pub mod hmr2300;
#[cfg(feature = "sim")]
pub mod offline;
#[cfg(feature = "std")]
pub mod pipeline;
#[cfg(feature = "mcap")]
pub mod record;
mod ring;
#[cfg(feature = "mcap")]
pub mod run;
#[cfg(feature = "sim")]
pub mod runcal;
#[cfg(feature = "serial")]
pub mod serial;
#[cfg(feature = "sim")]
pub mod sim;
pub mod testing;
pub mod xbow;
#[cfg(feature = "std")]
pub mod z12;
