//! The IGRF-14 Gauss coefficients, compiled from the official table at build time.
//!
//! **Provenance.** `data/igrf14coeffs.txt` at the repository root is the official IGRF-14
//! coefficient table, unmodified (sha256 `8f8d8840…6b0903c`), as released by IAGA Division V
//! Working Group V-MOD (doi:10.5281/zenodo.14012302; repository `IAGA-VMOD/IGRF14eval`,
//! `data/release/igrf14coeffs.txt`), licensed CC BY 4.0 (see `data/README.md`).
//! `build.rs` parses it, checks that every (n, m) up to degree 13 is present exactly once and
//! that the epochs are 5 years apart, and writes the arrays below into `OUT_DIR`: nothing is
//! retyped.
//!
//! Layout: coefficient (n, m) lives in slot `n (n + 1) / 2 + m` (slot 0, n = 0, is unused and
//! zero). `G[i]`/`H[i]` are the main-field coefficients at `EPOCHS[i]` (1900.0 … 2025.0);
//! `SV_G`/`SV_H` the secular variation (nT/yr) for 2025–2030. The epochs before 2000 are
//! degree 10 only: their n = 11..13 entries are the table's zeros, so interpolation between
//! 1995 and 2000 ramps those terms in, as the Fortran reference code does.

include!(concat!(env!("OUT_DIR"), "/igrf14_coeffs.rs"));

/// The slot of coefficient (n, m): `n (n + 1) / 2 + m`.
#[inline]
pub const fn slot(n: usize, m: usize) -> usize {
    n * (n + 1) / 2 + m
}

/// The first model epoch (decimal year).
pub const FIRST_EPOCH: f64 = EPOCHS[0];
/// The last main-field epoch; secular variation extrapolates from it.
pub const LAST_EPOCH: f64 = EPOCHS[EPOCH_COUNT - 1];
/// The end of the model's validity: the last epoch plus 5 years of secular variation.
pub const VALID_UNTIL: f64 = LAST_EPOCH + 5.0;
