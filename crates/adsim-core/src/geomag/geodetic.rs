//! WGS-84 geodetic coordinates, ECEF, geocentric spherical coordinates, and the local NED frame.
//!
//! Frames:
//! - **ECEF**: Earth-centred, Earth-fixed; x through (0° N, 0° E), z through the north pole, m.
//! - **geodetic NED**: north, east, down at a point, "down" along the ellipsoid normal — the
//!   reference frame of adsim.
//! - **geocentric NED**: north, east, down with "down" towards the Earth's centre; the frame in
//!   which a spherical-harmonic model is naturally evaluated. The two differ by a rotation about
//!   east by ψ = φ_geodetic − φ_geocentric (at most 0.19°).
//!
//! Constants: NIMA TR8350.2 / NGA.STND.0036 (WGS-84).

use super::{GeomagError, check_latitude};
use crate::float;
use crate::math::{Matrix3, Vector3};

/// WGS-84 semi-major axis, m.
pub const WGS84_A_M: f64 = 6_378_137.0;
/// WGS-84 flattening.
pub const WGS84_F: f64 = 1.0 / 298.257_223_563;
/// WGS-84 semi-minor axis, m.
pub const WGS84_B_M: f64 = WGS84_A_M * (1.0 - WGS84_F);
/// WGS-84 first eccentricity squared, `f (2 − f)`.
pub const WGS84_E2: f64 = WGS84_F * (2.0 - WGS84_F);
/// WGS-84 geocentric gravitational constant GM (with the atmosphere), m³/s².
pub const WGS84_GM_M3PS2: f64 = 3.986_004_418e14;
/// WGS-84 nominal mean angular velocity of the Earth, rad/s.
pub const WGS84_OMEGA_RPS: f64 = 7.292_115e-5;

/// A position on or near the Earth: WGS-84 geodetic latitude, east longitude and height above
/// the ellipsoid (GPS height, not height above mean sea level).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Geodetic {
    /// Geodetic latitude, degrees, north positive, −90..=90.
    pub lat_deg: f64,
    /// Longitude, degrees, east positive (any finite value; periodic).
    pub lon_deg: f64,
    /// Height above the WGS-84 ellipsoid, m.
    pub height_m: f64,
}

impl Geodetic {
    /// A position from latitude (deg), longitude (deg) and ellipsoidal height (m), unchecked.
    pub const fn new(lat_deg: f64, lon_deg: f64, height_m: f64) -> Geodetic {
        Geodetic {
            lat_deg,
            lon_deg,
            height_m,
        }
    }

    /// Checks that every coordinate is finite and the latitude within ±90° (the height range is
    /// checked by each model, whose valid ranges differ).
    pub fn validate(&self) -> Result<(), GeomagError> {
        check_latitude(self.lat_deg)?;
        if !self.lon_deg.is_finite() {
            return Err(GeomagError::NonFinite { input: "longitude" });
        }
        if !self.height_m.is_finite() {
            return Err(GeomagError::NonFinite { input: "height" });
        }
        Ok(())
    }
}

/// A position in geocentric spherical coordinates.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Geocentric {
    /// Distance from the Earth's centre, m.
    pub radius_m: f64,
    /// Geocentric latitude (angle above the equatorial plane), degrees, −90..=90.
    pub lat_deg: f64,
    /// Longitude, degrees, east positive.
    pub lon_deg: f64,
}

/// The geodetic-to-geocentric conversion in the form the field model needs: no inverse trig.
#[derive(Debug, Clone, Copy)]
pub(crate) struct GeocentricTrig {
    /// Distance from the centre, m.
    pub radius_m: f64,
    /// cos and sin of the geocentric colatitude θ (cos θ = sin φ_c, sin θ = cos φ_c ≥ 0).
    pub cos_theta: f64,
    pub sin_theta: f64,
    /// cos and sin of ψ = φ_geodetic − φ_geocentric.
    pub cos_psi: f64,
    pub sin_psi: f64,
}

impl GeocentricTrig {
    /// docs/geomag.md §1.3 with the exact WGS-84 constants. Assumes a validated position.
    pub fn from_geodetic(p: &Geodetic) -> GeocentricTrig {
        let (sin_lat, cos_lat) = float::sin_cos(p.lat_deg.to_radians());
        let n = WGS84_A_M / float::sqrt(1.0 - WGS84_E2 * sin_lat * sin_lat);
        let rho = (n + p.height_m) * cos_lat;
        let z = (n * (1.0 - WGS84_E2) + p.height_m) * sin_lat;
        let radius_m = float::sqrt(rho * rho + z * z);
        // The validated height range keeps radius_m far from 0.
        let cos_theta = z / radius_m;
        let sin_theta = rho / radius_m;
        // ψ = φ_d − φ_c with cos φ_c = sin θ, sin φ_c = cos θ.
        let cos_psi = cos_lat * sin_theta + sin_lat * cos_theta;
        let sin_psi = sin_lat * sin_theta - cos_lat * cos_theta;
        GeocentricTrig {
            radius_m,
            cos_theta,
            sin_theta,
            cos_psi,
            sin_psi,
        }
    }
}

/// Geocentric radius, latitude and longitude of a geodetic position (no validation: non-finite
/// input gives non-finite output).
pub fn geocentric_from_geodetic(p: &Geodetic) -> Geocentric {
    let t = GeocentricTrig::from_geodetic(p);
    Geocentric {
        radius_m: t.radius_m,
        lat_deg: float::atan2(t.cos_theta, t.sin_theta).to_degrees(),
        lon_deg: p.lon_deg,
    }
}

/// ECEF coordinates (m) of a geodetic position (no validation: non-finite input gives
/// non-finite output).
pub fn ecef_from_geodetic(p: &Geodetic) -> Vector3<f64> {
    let (sin_lat, cos_lat) = float::sin_cos(p.lat_deg.to_radians());
    let (sin_lon, cos_lon) = float::sin_cos(p.lon_deg.to_radians());
    let n = WGS84_A_M / float::sqrt(1.0 - WGS84_E2 * sin_lat * sin_lat);
    let rho = (n + p.height_m) * cos_lat;
    Vector3::new(
        rho * cos_lon,
        rho * sin_lon,
        (n * (1.0 - WGS84_E2) + p.height_m) * sin_lat,
    )
}

/// The geodetic position of an ECEF point (m); longitude in (−180°, 180°].
///
/// Bowring's method iterated to convergence (at most 5 steps), with the height from the
/// formula that is stable at every latitude; accurate to well below a millimetre from the
/// Earth's centre region outwards to beyond GEO. At the poles the longitude is 0.
pub fn geodetic_from_ecef(ecef_m: &Vector3<f64>) -> Result<Geodetic, GeomagError> {
    let (x, y, z) = (ecef_m.x, ecef_m.y, ecef_m.z);
    if !(x.is_finite() && y.is_finite() && z.is_finite()) {
        return Err(GeomagError::NonFinite { input: "ecef" });
    }
    let p = float::hypot(x, y);
    let lon = float::atan2(y, x);
    let ep2 = WGS84_E2 / (1.0 - WGS84_E2);
    // Parametric latitude β, then geodetic latitude φ from it, repeated.
    let mut beta = float::atan2(z, (1.0 - WGS84_F) * p);
    let mut lat = 0.0;
    for _ in 0..5 {
        let (sb, cb) = float::sin_cos(beta);
        let next = float::atan2(
            z + ep2 * WGS84_B_M * sb * sb * sb,
            p - WGS84_E2 * WGS84_A_M * cb * cb * cb,
        );
        let converged = (next - lat).abs() < 1e-15;
        lat = next;
        let (sl, cl) = float::sin_cos(lat);
        beta = float::atan2((1.0 - WGS84_F) * sl, cl);
        if converged {
            break;
        }
    }
    let (sl, cl) = float::sin_cos(lat);
    let n = WGS84_A_M / float::sqrt(1.0 - WGS84_E2 * sl * sl);
    let height_m = p * cl + z * sl - WGS84_A_M * WGS84_A_M / n;
    Ok(Geodetic {
        lat_deg: lat.to_degrees(),
        lon_deg: lon.to_degrees(),
        height_m,
    })
}

/// The rotation `ned_from_ecef` at latitude `lat_deg` and longitude `lon_deg`:
/// `v_ned = ned_from_ecef(lat, lon) · v_ecef`. With a geodetic latitude it gives the geodetic NED
/// frame (adsim's reference frame); with a geocentric latitude, the geocentric one.
/// At the poles "north" is the direction of the meridian `lon_deg`.
pub fn ned_from_ecef(lat_deg: f64, lon_deg: f64) -> Matrix3<f64> {
    let (sl, cl) = float::sin_cos(lat_deg.to_radians());
    let (so, co) = float::sin_cos(lon_deg.to_radians());
    Matrix3::new(
        -sl * co,
        -sl * so,
        cl, //
        -so,
        co,
        0.0, //
        -cl * co,
        -cl * so,
        -sl,
    )
}
