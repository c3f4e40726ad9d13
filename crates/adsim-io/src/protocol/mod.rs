//! The device protocols: for each device, the host side (decode the device's frames, encode the
//! host's commands) and the device side (parse a host command, encode a reply), as `no_std`
//! streaming code over byte slices.
//!
//! **Room rule** (`scripts/check-rooms.py`): nothing here imports another module of the crate;
//! only `adsim-core` and this room's own helpers (the decoders' ring buffer).

pub mod decode;
pub mod hmr2300;
mod ring;
pub mod xbow;
#[cfg(feature = "std")]
pub mod z12;
