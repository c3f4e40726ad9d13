//! # adsim-core
//!
//! The numerical heart of adsim: vector-observation attitude (QUEST with its covariance, and the
//! reference solvers), the attitude-independent ellipsoid calibration of magnetometers and
//! accelerometers, the IGRF-14 geomagnetic field model and WGS-84 normal gravity.
//!
//! **Design decision:** `#![no_std]`, no allocator, `f64` throughout. Everything works on
//! fixed-size nalgebra types and caller-owned slices, so the same code runs on the logger board,
//! offline, under Python and on a bare-metal target (`thumbv7em-none-eabihf` is built in CI).
//!
//! ## Conventions (used by every adsim crate)
//!
//! - Reference frame: local geodetic **NED** at the vehicle. Body frame: **FRD**.
//! - Attitude quaternion: Hamilton, scalar first `(w, x, y, z)`, unit norm, `w ≥ 0`; it is
//!   `ned_from_body`: `v_ned = R(q) · v_body`. The Wahba/QUEST attitude matrix is
//!   `A = R(q)ᵀ = body_from_ned`.
//! - Attitude error: `q_true = q̂ ⊗ δq(δθ)`, `δθ` a small rotation vector in the body frame;
//!   attitude covariances are of `δθ`, in rad².
//! - Euler angles: aerospace 3-2-1, `R(q) = Rz(heading)·Ry(pitch)·Rx(roll)`; heading in
//!   `[0, 2π)` clockwise from true north, pitch in `[−π/2, π/2]`, roll in `(−π, π]`.
//! - Units: magnetic field nT, specific force m/s², rates rad/s, angles rad (names say `_deg`
//!   where degrees are used), positions in degrees and metres (WGS-84 ellipsoidal height).
//! - Accelerometer reference at rest: `f_ned = (0, 0, −g)`.
//!
//! ## Features
//!
//! - `std` (default): std's float methods.
//! - `libm`: no_std float math through `libm`. One of the two must be on.
#![cfg_attr(not(feature = "std"), no_std)]
#![forbid(unsafe_code)]
#![deny(missing_docs)]

#[cfg(not(any(feature = "std", feature = "libm")))]
compile_error!("adsim-core needs the `std` or the `libm` feature");

pub mod attitude;
pub mod calib;
pub mod filter;
pub mod float;
pub mod geomag;
pub mod math;
pub mod motion;
pub mod time;

pub use attitude::{
    AttitudeError, AttitudeSolution, Euler, Observation, q_method, quest, two_observation,
};
pub use geomag::{
    Geodetic, GeomagError, MagneticField, igrf, normal_gravity_mps2, specific_force_at_rest_in_ned,
};
pub use time::{TimeParseError, parse_time};

/// The README's example, compiled and run as a doctest.
#[cfg(doctest)]
#[doc = include_str!("../README.md")]
pub struct ReadmeDoctests;
