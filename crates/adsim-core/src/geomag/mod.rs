//! Reference vectors for attitude determination: the IGRF-14 geomagnetic field and WGS-84 normal
//! gravity, in the local geodetic NED frame, plus the geodetic ↔ ECEF ↔ NED helpers they need.
//!
//! - [`igrf()`]: the International Geomagnetic Reference Field, 14th generation, degree 13, from the
//!   official coefficient table (compiled in at build time, see [`coeffs`]), valid 1900.0–2030.0.
//!   Input: WGS-84 geodetic latitude, east longitude and *ellipsoidal* height (GPS height);
//!   output: the field in geodetic NED, nT, with total intensity, horizontal intensity,
//!   declination and inclination. [`igrf_geocentric`] takes geocentric input and returns the
//!   field in the geocentric frame, as the official IGRF test values are given.
//! - [`normal_gravity_mps2`]: WGS-84 normal gravity (Somigliana on the ellipsoid, second-order
//!   height correction), and the specific force a resting accelerometer measures,
//!   [`specific_force_at_rest_in_ned`].
//!
//! **Time convention.** Between the 5-yearly epochs the Gauss coefficients are interpolated
//! linearly in *decimal year*, `t = Y + (day_of_year − 1 + fraction_of_day) / days_in_year`
//! (the convention of the IAGA Fortran `igrf14syn` and of pyIGRF; see [`crate::time`]); from 2025.0
//! to 2030.0 they are extrapolated with the secular variation. Libraries that interpolate in
//! elapsed seconds (ppigrf) differ by up to ~0.3 nT.
//!
//! **Accuracy.** The numbers reproduce the reference implementations to ~0.01 nT; the *model*
//! is good to ~100–300 nT against the real field (crustal and external fields are not in IGRF).
//!
//! Every function validates its input and returns a [`GeomagError`] instead of a NaN: latitude
//! outside ±90°, a non-finite number, a height outside the supported range, a time outside the
//! model's validity.

pub mod coeffs;
pub mod geodetic;
pub mod gravity;
pub mod igrf;
pub mod legendre;

pub use geodetic::{
    Geocentric, Geodetic, ecef_from_geodetic, geocentric_from_geodetic, geodetic_from_ecef,
    ned_from_ecef,
};
pub use gravity::STANDARD_GRAVITY_MPS2;
pub use gravity::{
    normal_gravity_mps2, normal_gravity_on_ellipsoid_mps2, specific_force_at_rest_in_ned,
};
pub use igrf::{MagneticField, igrf, igrf_geocentric};

use core::fmt;

/// The first decimal year the model covers (IGRF-14's first epoch).
pub const IGRF_FIRST_YEAR: f64 = coeffs::FIRST_EPOCH;
/// The last decimal year the model covers (last epoch + 5 years of secular variation).
pub const IGRF_LAST_YEAR: f64 = coeffs::VALID_UNTIL;

/// Lowest ellipsoidal height [`igrf()`] accepts, m (below the deepest ocean trench).
pub const IGRF_MIN_HEIGHT_M: f64 = -20_000.0;
/// Highest ellipsoidal height [`igrf()`] accepts, m: about 15.7 Earth radii, well beyond GEO
/// (35 786 km). Further out the magnetosphere, not the internal field, dominates.
pub const IGRF_MAX_HEIGHT_M: f64 = 1.0e8;

/// Smallest geocentric radius [`igrf_geocentric`] accepts, m: the core–mantle boundary. The
/// field's sources are inside it; the potential expansion only describes the field outside.
pub const IGRF_MIN_RADIUS_M: f64 = 3_480_000.0;

/// How far the real field at the ground departs from IGRF, per NED axis (north, east, down), nT:
/// the half-widths of the 68.3 % intervals of IGRF's residuals against ground observatory
/// data (Beggan et al. 2022, Earth, Planets and Space 74:68, doi:10.1186/s40623-022-01572-y:
/// 87 nT in X, 73 nT in Y, 114 nT in Z). The model omits the crustal field (degree > 13) and
/// the external fields. The residuals are heavy-tailed (their standard deviations are 144, 136
/// and 293 nT, from a few anomalous sites), so the 68.3 % half-width is the σ of a typical
/// site; a site next to steel or buildings can be far worse and is configured by hand.
pub const IGRF_GROUND_RESIDUAL_68_NT: [f64; 3] = [87.0, 73.0, 114.0];

/// One per-axis σ of the local field against IGRF, nT: the rms over the three axes of
/// [`IGRF_GROUND_RESIDUAL_68_NT`], √((87² + 73² + 114²)/3) = 92.9 nT: the mean over directions
/// of a projection of the per-axis error. The attitude and the run calibration take the per-axis
/// σ as the reference field's shared (not per-sample) error; this one is what a magnitude's σ is
/// where the field's direction is not known, and the isotropic σ before the per-axis one.
pub const IGRF_LOCAL_SIGMA_NT: f64 = 92.9;

/// Lowest ellipsoidal height [`normal_gravity_mps2`] accepts, m.
pub const GRAVITY_MIN_HEIGHT_M: f64 = -20_000.0;
/// Highest ellipsoidal height [`normal_gravity_mps2`] accepts, m. The second-order height
/// expansion errs by ~4·10⁻⁷ m/s² at 10 km, ~2·10⁻⁵ at 50 km and 8·10⁻³ at 400 km
/// (docs/geomag.md §3): it is a near-surface formula, not an orbit model.
pub const GRAVITY_MAX_HEIGHT_M: f64 = 50_000.0;

/// Why a geomagnetic-field or gravity evaluation was refused.
#[derive(Debug, Clone, Copy, PartialEq)]
#[non_exhaustive]
pub enum GeomagError {
    /// The time is outside the model's validity, [`IGRF_FIRST_YEAR`]..=[`IGRF_LAST_YEAR`].
    TimeOutOfRange {
        /// The decimal year asked for.
        decimal_year: f64,
    },
    /// The geodetic (or, for [`igrf_geocentric`], geocentric) latitude is outside −90°..=90°.
    LatitudeOutOfRange {
        /// The latitude given, degrees.
        lat_deg: f64,
    },
    /// The ellipsoidal height is outside the range the model supports.
    HeightOutOfRange {
        /// The ellipsoidal height given, m.
        height_m: f64,
        /// The lowest accepted height, m.
        min_m: f64,
        /// The highest accepted height, m.
        max_m: f64,
    },
    /// The geocentric radius is outside the range [`igrf_geocentric`] supports.
    RadiusOutOfRange {
        /// The radius given, m.
        radius_m: f64,
        /// The smallest accepted radius, m.
        min_m: f64,
        /// The largest accepted radius, m.
        max_m: f64,
    },
    /// An input is NaN or infinite.
    NonFinite {
        /// Which input: `"latitude"`, `"longitude"`, `"height"`, `"radius"`, `"time"`, `"ecef"`.
        input: &'static str,
    },
}

impl fmt::Display for GeomagError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            GeomagError::TimeOutOfRange { decimal_year } => write!(
                f,
                "time {decimal_year} (decimal year) is outside IGRF-14's validity \
                 {IGRF_FIRST_YEAR:.1}..={IGRF_LAST_YEAR:.1}"
            ),
            GeomagError::LatitudeOutOfRange { lat_deg } => {
                write!(f, "latitude {lat_deg}° is outside -90°..=90°")
            }
            GeomagError::HeightOutOfRange {
                height_m,
                min_m,
                max_m,
            } => {
                write!(
                    f,
                    "height {height_m} m is outside the supported range {min_m} m..={max_m} m"
                )
            }
            GeomagError::RadiusOutOfRange {
                radius_m,
                min_m,
                max_m,
            } => write!(
                f,
                "geocentric radius {radius_m} m is outside the supported range {min_m} m..={max_m} m"
            ),
            GeomagError::NonFinite { input } => write!(f, "{input} is not a finite number"),
        }
    }
}

impl core::error::Error for GeomagError {}

/// Checks a decimal year against the model's validity.
pub(crate) fn check_time(decimal_year: f64) -> Result<(), GeomagError> {
    if !decimal_year.is_finite() {
        return Err(GeomagError::NonFinite { input: "time" });
    }
    if !(IGRF_FIRST_YEAR..=IGRF_LAST_YEAR).contains(&decimal_year) {
        return Err(GeomagError::TimeOutOfRange { decimal_year });
    }
    Ok(())
}

/// Checks a latitude (finite, within ±90°).
pub(crate) fn check_latitude(lat_deg: f64) -> Result<(), GeomagError> {
    if !lat_deg.is_finite() {
        return Err(GeomagError::NonFinite { input: "latitude" });
    }
    if !(-90.0..=90.0).contains(&lat_deg) {
        return Err(GeomagError::LatitudeOutOfRange { lat_deg });
    }
    Ok(())
}

/// Checks a height (finite, within `min_m..=max_m`).
pub(crate) fn check_height(height_m: f64, min_m: f64, max_m: f64) -> Result<(), GeomagError> {
    if !height_m.is_finite() {
        return Err(GeomagError::NonFinite { input: "height" });
    }
    if !(min_m..=max_m).contains(&height_m) {
        return Err(GeomagError::HeightOutOfRange {
            height_m,
            min_m,
            max_m,
        });
    }
    Ok(())
}
