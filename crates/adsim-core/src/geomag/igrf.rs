//! IGRF-14 synthesis: time interpolation of the Gauss coefficients and the spherical-harmonic
//! sum of docs/geomag.md §1.1, evaluated in geocentric coordinates and rotated into geodetic NED.

use super::coeffs::{self, EPOCH_COUNT, EPOCHS, MAX_DEGREE, SLOTS, slot};
use super::geodetic::{Geocentric, GeocentricTrig, Geodetic, WGS84_A_M};
use super::legendre::SchmidtLegendre;
use super::{
    GeomagError, IGRF_MAX_HEIGHT_M, IGRF_MIN_HEIGHT_M, IGRF_MIN_RADIUS_M, check_height,
    check_latitude, check_time,
};
use crate::float;
use crate::math::Vector3;

/// The IGRF reference radius a = 6371.2 km (not the WGS-84 semi-major axis), m.
pub const IGRF_REFERENCE_RADIUS_M: f64 = 6_371_200.0;

/// Below this sin θ the position is treated as on the polar axis and the east component uses
/// the limit P_n^m / sin θ → cos θ · dP_n^m/dθ (docs/geomag.md §1.5.4). The neglected terms are
/// O(sin² θ) relative, i.e. < 1e-20.
const POLE_SIN_THETA: f64 = 1e-10;

/// The geomagnetic field at a point, in the local geodetic NED frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MagneticField {
    /// The field vector (north X, east Y, down Z), nT.
    pub in_ned_nt: Vector3<f64>,
    /// Total intensity F, nT.
    pub total_nt: f64,
    /// Horizontal intensity H = sqrt(X² + Y²), nT.
    pub horizontal_nt: f64,
    /// Declination D = atan2(Y, X): angle of the horizontal field east of true north, rad.
    pub declination_rad: f64,
    /// Inclination I = atan2(Z, H): dip below the horizontal (negative when the field points
    /// up, as in the southern hemisphere), rad.
    pub inclination_rad: f64,
}

impl MagneticField {
    /// The derived quantities of a NED field vector (nT).
    pub fn from_ned_nt(in_ned_nt: Vector3<f64>) -> MagneticField {
        // Plain sqrt, not hypot: field components in nT cannot overflow a square.
        let (x, y, z) = (in_ned_nt.x, in_ned_nt.y, in_ned_nt.z);
        let horizontal_nt = float::sqrt(x * x + y * y);
        MagneticField {
            in_ned_nt,
            total_nt: float::sqrt(x * x + y * y + z * z),
            horizontal_nt,
            declination_rad: float::atan2(in_ned_nt.y, in_ned_nt.x),
            inclination_rad: float::atan2(in_ned_nt.z, horizontal_nt),
        }
    }

    /// Declination, degrees.
    pub fn declination_deg(&self) -> f64 {
        self.declination_rad.to_degrees()
    }

    /// Inclination, degrees.
    pub fn inclination_deg(&self) -> f64 {
        self.inclination_rad.to_degrees()
    }
}

/// The IGRF-14 main field at a WGS-84 geodetic position and time, in geodetic NED (nT).
///
/// `decimal_year` is in the convention of [`crate::time`] (`2011-06-01T00:00Z` is
/// 2011.413698…; use [`crate::time::decimal_year_from_unix_ns`] or
/// [`crate::time::parse_time`]); valid 1900.0..=2030.0.
///
/// Errors: latitude outside ±90°, a non-finite input, a height outside
/// [`IGRF_MIN_HEIGHT_M`]..=[`IGRF_MAX_HEIGHT_M`], a time outside the model.
///
/// ```
/// use adsim_core::geomag::{Geodetic, igrf};
/// let inpe = Geodetic::new(-23.20845, -45.86138, 609.0);
/// let field = igrf(&inpe, 2011.413698630).unwrap();
/// assert!((field.total_nt - 23_044.55).abs() < 0.05);
/// ```
pub fn igrf(position: &Geodetic, decimal_year: f64) -> Result<MagneticField, GeomagError> {
    position.validate()?;
    check_height(position.height_m, IGRF_MIN_HEIGHT_M, IGRF_MAX_HEIGHT_M)?;
    let (g, h) = coefficients_at(decimal_year)?;
    let t = GeocentricTrig::from_geodetic(position);
    let xyz = synthesize(
        &g,
        &h,
        t.radius_m,
        t.cos_theta,
        t.sin_theta,
        position.lon_deg.to_radians(),
    );
    // Rotate geocentric (X_c, Y_c, Z_c) about east by ψ into geodetic NED.
    let north = xyz.x * t.cos_psi + xyz.z * t.sin_psi;
    let down = -xyz.x * t.sin_psi + xyz.z * t.cos_psi;
    Ok(MagneticField::from_ned_nt(Vector3::new(north, xyz.y, down)))
}

/// The IGRF-14 main field at a geocentric position (radius, geocentric latitude, longitude) and
/// time, in the *geocentric* north/east/down frame (X, Y, Z, nT): the form in which the official
/// IGRF test values are given.
///
/// Errors: latitude outside ±90°, non-finite input, a radius below [`IGRF_MIN_RADIUS_M`] or
/// above WGS-84 a + [`IGRF_MAX_HEIGHT_M`], a time outside the model.
pub fn igrf_geocentric(
    position: &Geocentric,
    decimal_year: f64,
) -> Result<Vector3<f64>, GeomagError> {
    check_latitude(position.lat_deg)?;
    if !position.lon_deg.is_finite() {
        return Err(GeomagError::NonFinite { input: "longitude" });
    }
    if !position.radius_m.is_finite() {
        return Err(GeomagError::NonFinite { input: "radius" });
    }
    let (min_m, max_m) = (IGRF_MIN_RADIUS_M, WGS84_A_M + IGRF_MAX_HEIGHT_M);
    if !(min_m..=max_m).contains(&position.radius_m) {
        return Err(GeomagError::RadiusOutOfRange {
            radius_m: position.radius_m,
            min_m,
            max_m,
        });
    }
    let (g, h) = coefficients_at(decimal_year)?;
    // θ = 90° − φ_c: cos θ = sin φ_c, sin θ = cos φ_c (≥ 0 for |φ_c| ≤ 90°).
    let (sin_lat, cos_lat) = float::sin_cos(position.lat_deg.to_radians());
    Ok(synthesize(
        &g,
        &h,
        position.radius_m,
        sin_lat,
        cos_lat.max(0.0),
        position.lon_deg.to_radians(),
    ))
}

/// Gauss coefficients (g, h) at `decimal_year`, by slot: linear interpolation in decimal year
/// between the 5-yearly epochs, secular variation from the last epoch to 2030.0.
pub(crate) fn coefficients_at(
    decimal_year: f64,
) -> Result<([f64; SLOTS], [f64; SLOTS]), GeomagError> {
    check_time(decimal_year)?;
    let mut g = [0.0; SLOTS];
    let mut h = [0.0; SLOTS];
    if decimal_year >= coeffs::LAST_EPOCH {
        let dt = decimal_year - coeffs::LAST_EPOCH;
        let (g0, h0) = (&coeffs::G[EPOCH_COUNT - 1], &coeffs::H[EPOCH_COUNT - 1]);
        for k in 0..SLOTS {
            g[k] = g0[k] + coeffs::SV_G[k] * dt;
            h[k] = h0[k] + coeffs::SV_H[k] * dt;
        }
    } else {
        // check_time guarantees FIRST_EPOCH ≤ t < LAST_EPOCH here, so 0 ≤ i ≤ EPOCH_COUNT − 2;
        // the `min` only guards against rounding in the division.
        let spacing = EPOCHS[1] - EPOCHS[0];
        let i = (float::floor((decimal_year - EPOCHS[0]) / spacing) as usize).min(EPOCH_COUNT - 2);
        let w = (decimal_year - EPOCHS[i]) / spacing;
        let (ga, gb) = (&coeffs::G[i], &coeffs::G[i + 1]);
        let (ha, hb) = (&coeffs::H[i], &coeffs::H[i + 1]);
        for k in 0..SLOTS {
            g[k] = ga[k] + w * (gb[k] - ga[k]);
            h[k] = ha[k] + w * (hb[k] - ha[k]);
        }
    }
    Ok((g, h))
}

/// The spherical-harmonic sum: field at radius `r_m`, colatitude θ (as cos, sin ≥ 0), east
/// longitude `lon_rad`, in geocentric (X north, Y east, Z down), nT.
pub(crate) fn synthesize(
    g: &[f64; SLOTS],
    h: &[f64; SLOTS],
    r_m: f64,
    cos_theta: f64,
    sin_theta: f64,
    lon_rad: f64,
) -> Vector3<f64> {
    let legendre = SchmidtLegendre::new(cos_theta, sin_theta);
    let (p, dp) = (&legendre.p, &legendre.dp);

    // cos mφ, sin mφ by angle addition.
    let mut cos_m = [0.0; MAX_DEGREE + 1];
    let mut sin_m = [0.0; MAX_DEGREE + 1];
    let (s1, c1) = float::sin_cos(lon_rad);
    cos_m[0] = 1.0;
    for m in 1..=MAX_DEGREE {
        cos_m[m] = cos_m[m - 1] * c1 - sin_m[m - 1] * s1;
        sin_m[m] = sin_m[m - 1] * c1 + cos_m[m - 1] * s1;
    }

    let on_axis = sin_theta < POLE_SIN_THETA;
    let ratio = IGRF_REFERENCE_RADIUS_M / r_m;
    let mut ratio_pow = ratio * ratio; // (a/r)^(n+2), starting at n = 0
    let (mut b_r, mut b_theta, mut b_phi) = (0.0, 0.0, 0.0);
    for n in 1..=MAX_DEGREE {
        ratio_pow *= ratio;
        let (mut sum_r, mut sum_theta, mut sum_phi) = (0.0, 0.0, 0.0);
        for m in 0..=n {
            let k = slot(n, m);
            let gc = g[k] * cos_m[m] + h[k] * sin_m[m];
            sum_r += gc * p[k];
            sum_theta += gc * dp[k];
            if m > 0 {
                let gs = m as f64 * (g[k] * sin_m[m] - h[k] * cos_m[m]);
                // On the axis, P_n^m / sin θ → cos θ · dP_n^m/dθ (non-zero only for m = 1).
                sum_phi += gs * if on_axis { cos_theta * dp[k] } else { p[k] };
            }
        }
        b_r += (n as f64 + 1.0) * ratio_pow * sum_r;
        b_theta -= ratio_pow * sum_theta;
        b_phi += ratio_pow * sum_phi;
    }
    if !on_axis {
        b_phi /= sin_theta;
    }
    Vector3::new(-b_theta, b_phi, -b_r)
}
