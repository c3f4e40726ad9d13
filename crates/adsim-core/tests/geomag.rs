//! IGRF-14, WGS-84 gravity, the geodetic helpers and the time conversions against values nobody
//! here computed: the official IGRF-14 test values, pyIGRF / ppigrf reference samples, NIMA
//! TR8350.2 / boule gravity (sources in docs/geomag.md §2–§3).
#![allow(clippy::unwrap_used, clippy::expect_used)]

use adsim_core::geomag::{
    self, Geocentric, Geodetic, GeomagError, IGRF_LAST_YEAR, MagneticField, ecef_from_geodetic,
    geocentric_from_geodetic, geodetic_from_ecef, igrf, igrf_geocentric, ned_from_ecef,
    normal_gravity_mps2, normal_gravity_on_ellipsoid_mps2, specific_force_at_rest_in_ned,
};
use adsim_core::math::Vector3;
use adsim_core::time::{
    TimeParseError, civil_from_unix_ns, decimal_year_from_civil, decimal_year_from_unix_ns,
    parse_time, unix_ns_from_civil, unix_ns_from_decimal_year,
};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

/// The official test values are printed to 0.01 nT (rounding ≤ 0.005 nT); the reference
/// implementations reproduce them within 0.010 nT (docs/geomag.md §2.1).
const OFFICIAL_TOL_NT: f64 = 0.0105;
/// Against pyIGRF (same decimal-year convention): its only difference is the Fortran's rounded
/// b² constant, ≤ 0.011 nT (docs/geomag.md §2.3).
const PYIGRF_TOL_NT: f64 = 0.02;
/// Against ppigrf at an arbitrary time: it interpolates in elapsed seconds, ≤ 0.26 nT (§2.4).
const PPIGRF_TOL_NT: f64 = 0.3;
/// Against ppigrf exactly at an epoch (both time conventions coincide there): ≤ 0.0004 nT (§2.4).
const PPIGRF_AT_EPOCH_TOL_NT: f64 = 0.001;
/// The INPE table of §2.2 is printed to 0.01 nT and 0.001°.
const INPE_TABLE_TOL_NT: f64 = 0.006;
const INPE_TABLE_TOL_DEG: f64 = 0.0006;
/// Pure floating-point identities (rotations, linearity, periodicity) on fields of ~5e4 nT.
const FLOAT_TOL_NT: f64 = 1e-8;

const INPE: Geodetic = Geodetic::new(-23.20845, -45.86138, 609.0);

fn assert_close(got: f64, want: f64, tol: f64, what: &str) {
    assert!(
        (got - want).abs() <= tol,
        "{what}: got {got}, want {want} (diff {:.6}, tol {tol})",
        got - want
    );
}

fn assert_vec_close(got: &Vector3<f64>, want: &Vector3<f64>, tol: f64, what: &str) {
    for (i, axis) in ["north", "east", "down"].iter().enumerate() {
        assert_close(got[i], want[i], tol, &format!("{what} {axis}"));
    }
}

// ---------------------------------------------------------------------------------------------
// Official IGRF-14 test values (geocentric input), ciaranbe/pyIGRF tests/tests_igrf14.py.

#[test]
fn official_igrf14_test_values() {
    // year, colatitude deg, east longitude deg, radius km, X, Y, Z nT (geocentric).
    let rows: [(f64, f64, f64, f64, f64, f64, f64); 12] = [
        (1900.0, 175.0, -150.0, 6300.0, -5072.93, 10620.34, -67233.55),
        (1915.0, 155.0, -120.0, 6350.0, 14692.62, 12387.97, -59640.81),
        (1930.0, 135.0, -90.0, 6400.0, 23925.47, 10358.94, -30640.98),
        (1945.0, 115.0, -60.0, 6450.0, 23642.86, -200.29, -7607.92),
        (1960.0, 95.0, -30.0, 6500.0, 23647.00, -9302.27, -3610.73),
        (1975.0, 75.0, 0.0, 6550.0, 30050.59, -3367.82, 6332.69),
        (1990.0, 55.0, 30.0, 6600.0, 25224.81, 1058.25, 30965.61),
        (2005.0, 35.0, 60.0, 6650.0, 14718.37, 2842.99, 46050.88),
        (2010.0, 170.0, 0.0, 6371.0, 17529.48, -7143.78, -42722.46),
        (2020.0, 15.0, 90.0, 6700.0, 3734.07, 1294.17, 50833.13),
        (2025.0, 56.0, -3.0, 6375.0, 28927.56, 261.98, 30910.08),
        (2030.0, 45.0, -5.0, 6375.0, 22959.82, 224.80, 40764.14),
    ];
    for (year, colat, lon, r_km, x, y, z) in rows {
        let p = Geocentric {
            radius_m: r_km * 1000.0,
            lat_deg: 90.0 - colat,
            lon_deg: lon,
        };
        let b = igrf_geocentric(&p, year).unwrap();
        assert_vec_close(
            &b,
            &Vector3::new(x, y, z),
            OFFICIAL_TOL_NT,
            &format!("official {year}"),
        );
    }
}

// ---------------------------------------------------------------------------------------------
// The reference sample (tests/data/igrf_sample.csv, from docs/geomag.md §2.3).

struct SampleRow {
    decimal_year: f64,
    datetime_utc: String,
    position: Geodetic,
    ppigrf_nedf: [f64; 4],
    pyigrf_nedf: [f64; 4],
}

fn sample_rows() -> Vec<SampleRow> {
    let text = include_str!("data/igrf_sample.csv");
    let mut lines = text.lines();
    let header = lines.next().unwrap();
    assert!(
        header.starts_with("decimal_year,datetime_utc,lat_geodetic_deg,lon_deg,height_km,N_nT")
    );
    let rows: Vec<SampleRow> = lines
        .filter(|l| !l.trim().is_empty())
        .map(|line| {
            let f: Vec<&str> = line.split(',').collect();
            assert_eq!(f.len(), 13, "{line}");
            let num = |i: usize| f[i].parse::<f64>().unwrap();
            SampleRow {
                decimal_year: num(0),
                datetime_utc: f[1].to_string(),
                position: Geodetic::new(num(2), num(3), num(4) * 1000.0),
                ppigrf_nedf: [num(5), num(6), num(7), num(8)],
                pyigrf_nedf: [num(9), num(10), num(11), num(12)],
            }
        })
        .collect();
    assert_eq!(rows.len(), 10, "the sample has 10 rows");
    rows
}

fn nedf(f: &MagneticField) -> [f64; 4] {
    [f.in_ned_nt.x, f.in_ned_nt.y, f.in_ned_nt.z, f.total_nt]
}

#[test]
fn every_sample_row_matches_pyigrf_and_ppigrf() {
    for row in sample_rows() {
        // The time column is derived from the datetime with the IGRF convention, to 1e-9 yr.
        let t = parse_time(&row.datetime_utc).unwrap();
        assert_close(
            t,
            row.decimal_year,
            1e-9,
            &format!("decimal year of {}", row.datetime_utc),
        );
        let field = igrf(&row.position, t).unwrap();
        let got = nedf(&field);
        for (i, name) in ["N", "E", "D", "F"].iter().enumerate() {
            let what = format!("{} {:?} {name}", row.datetime_utc, row.position);
            assert_close(
                got[i],
                row.pyigrf_nedf[i],
                PYIGRF_TOL_NT,
                &format!("pyIGRF {what}"),
            );
            assert_close(
                got[i],
                row.ppigrf_nedf[i],
                PPIGRF_TOL_NT,
                &format!("ppigrf {what}"),
            );
        }
    }
}

// ---------------------------------------------------------------------------------------------
// The experiment's site (docs/geomag.md §2.2).

#[test]
fn inpe_site_table() {
    // UTC date, N, E, D, F nT, declination, inclination deg.
    let rows = [
        (
            "2010-01-01T00:00Z",
            17554.29,
            -6674.10,
            -13399.07,
            23070.15,
            -20.817,
            -35.507,
        ),
        (
            "2011-06-01T00:00Z",
            17414.09,
            -6674.96,
            -13536.83,
            23044.55,
            -20.972,
            -35.974,
        ),
        (
            "2012-01-01T00:00Z",
            17355.94,
            -6675.32,
            -13593.96,
            23034.42,
            -21.037,
            -36.168,
        ),
    ];
    for (date, n, e, d, f, dec, inc) in rows {
        let field = igrf(&INPE, parse_time(date).unwrap()).unwrap();
        assert_vec_close(
            &field.in_ned_nt,
            &Vector3::new(n, e, d),
            INPE_TABLE_TOL_NT,
            date,
        );
        assert_close(field.total_nt, f, INPE_TABLE_TOL_NT, &format!("{date} F"));
        assert_close(
            field.declination_deg(),
            dec,
            INPE_TABLE_TOL_DEG,
            &format!("{date} declination"),
        );
        assert_close(
            field.inclination_deg(),
            inc,
            INPE_TABLE_TOL_DEG,
            &format!("{date} inclination"),
        );
    }
}

#[test]
fn inpe_total_intensity_is_about_23045_nt_and_230_mg() {
    let field = igrf(&INPE, parse_time("2011-06-01").unwrap()).unwrap();
    assert_close(field.total_nt, 23_045.0, 1.0, "F at INPE 2011-06-01");
    // 1 mG = 100 nT: the experiment's "≈ 230 mG".
    assert_close(field.total_nt / 100.0, 230.0, 1.0, "F in mG");
    // Southern hemisphere near the South Atlantic Anomaly: the field points up, west of north.
    assert!(field.in_ned_nt.z < 0.0 && field.declination_rad < 0.0 && field.inclination_rad < 0.0);
    assert_close(
        field.horizontal_nt,
        field.in_ned_nt.xy().norm(),
        FLOAT_TOL_NT,
        "H",
    );
}

// ---------------------------------------------------------------------------------------------
// Geometry: the geodetic rotation, poles, longitude wrap, heights.

#[test]
fn geodetic_field_equals_geocentric_field_rotated_through_ecef() {
    // An independent path for the ψ rotation: geocentric NED → ECEF → geodetic NED.
    let mut rng = StdRng::seed_from_u64(20_111);
    for _ in 0..200 {
        let p = Geodetic::new(
            rng.random_range(-89.9..89.9),
            rng.random_range(-180.0..180.0),
            rng.random_range(-400.0..40_000e3),
        );
        let t = rng.random_range(1900.0..2030.0);
        let g = geocentric_from_geodetic(&p);
        let in_gc_ned = igrf_geocentric(&g, t).unwrap();
        let in_ecef = ned_from_ecef(g.lat_deg, g.lon_deg).transpose() * in_gc_ned;
        let want = ned_from_ecef(p.lat_deg, p.lon_deg) * in_ecef;
        let got = igrf(&p, t).unwrap().in_ned_nt;
        assert_vec_close(&got, &want, 1e-7, &format!("{p:?} {t}"));
    }
}

#[test]
fn reference_points_at_an_epoch_match_ppigrf() {
    // ppigrf 2.1.0, igrf(lon, lat, h_km, datetime(2020, 1, 1)) → (Bn, Be, −Bu); at an epoch both
    // time conventions coincide. Heights −0.4 km to GEO, ±180° longitude, near the poles.
    let rows = [
        (
            -23.20845,
            -45.86138,
            -0.4,
            16573.6164082441,
            -6644.786501100036,
            -14440.678766708443,
        ),
        (
            0.0,
            -75.0,
            35786.0,
            98.47084661844352,
            -0.7545369350945416,
            33.19864557785969,
        ),
        (
            -23.20845,
            -45.86138,
            35786.0,
            94.70664776633711,
            -9.005042600787597,
            -50.261388452095375,
        ),
        (
            89.5,
            180.0,
            0.0,
            -1553.9492256777414,
            -134.35157719464223,
            56812.862810478895,
        ),
        (
            -89.5,
            -180.0,
            0.0,
            -14175.245525180884,
            8617.860492118007,
            -52477.2050675405,
        ),
        (
            10.0,
            180.0,
            100.0,
            29985.313686093807,
            4704.854627201384,
            7811.645642618449,
        ),
        (
            72.0,
            -40.0,
            400.0,
            6678.524629994176,
            -2975.176888288036,
            45738.85327352396,
        ),
    ];
    for (lat, lon, h_km, n, e, d) in rows {
        let p = Geodetic::new(lat, lon, h_km * 1000.0);
        let field = igrf(&p, 2020.0).unwrap();
        assert_vec_close(
            &field.in_ned_nt,
            &Vector3::new(n, e, d),
            PPIGRF_AT_EPOCH_TOL_NT,
            &format!("{p:?}"),
        );
    }
}

#[test]
fn poles_give_a_finite_field_that_is_the_same_vector_for_every_meridian() {
    for lat in [90.0, -90.0] {
        let mut first_in_ecef: Option<Vector3<f64>> = None;
        for lon in [-180.0, -97.3, 0.0, 45.0, 180.0] {
            let field = igrf(&Geodetic::new(lat, lon, 0.0), 2011.5).unwrap();
            assert!(
                field.in_ned_nt.iter().all(|v| v.is_finite()),
                "{lat} {lon}: {field:?}"
            );
            // NED at a pole depends on the meridian chosen; the vector in ECEF must not.
            let in_ecef = ned_from_ecef(lat, lon).transpose() * field.in_ned_nt;
            match first_in_ecef {
                None => first_in_ecef = Some(in_ecef),
                Some(v) => assert_vec_close(&in_ecef, &v, 1e-6, &format!("pole {lat}, lon {lon}")),
            }
        }
    }
}

#[test]
fn field_is_continuous_onto_the_poles() {
    // The on-axis limit (sin θ ≈ 0) and the general formula must meet: 1e-7° is ~1 cm, over
    // which the field changes by ~1e-4 nT.
    for (lat, near) in [(90.0, 90.0 - 1e-7), (-90.0, -90.0 + 1e-7)] {
        for lon in [-180.0, 12.0, 100.0] {
            let at = igrf(&Geodetic::new(lat, lon, 0.0), 2001.3)
                .unwrap()
                .in_ned_nt;
            let by = igrf(&Geodetic::new(near, lon, 0.0), 2001.3)
                .unwrap()
                .in_ned_nt;
            assert_vec_close(&at, &by, 1e-3, &format!("pole {lat} lon {lon}"));
        }
    }
    // ppigrf at 89.9999° N, 0° E, 2020-01-01 (6 m from the pole, ~0.06 nT/m): N, E, D.
    let near = igrf(&Geodetic::new(89.9999, 0.0, 0.0), 2020.0)
        .unwrap()
        .in_ned_nt;
    assert_vec_close(
        &near,
        &Vector3::new(1816.7651673939065, 126.55766011334418, 56727.85893030067),
        0.03,
        "89.9999°",
    );
}

#[test]
fn longitude_wraps() {
    for lat in [-60.0, 0.0, 33.3] {
        let a = igrf(&Geodetic::new(lat, 180.0, 500.0), 1999.0)
            .unwrap()
            .in_ned_nt;
        let b = igrf(&Geodetic::new(lat, -180.0, 500.0), 1999.0)
            .unwrap()
            .in_ned_nt;
        let c = igrf(&Geodetic::new(lat, 540.0, 500.0), 1999.0)
            .unwrap()
            .in_ned_nt;
        assert_vec_close(&a, &b, FLOAT_TOL_NT, "180 vs -180");
        assert_vec_close(&a, &c, FLOAT_TOL_NT, "180 vs 540");
    }
}

#[test]
fn heights_from_below_sea_level_to_geo() {
    // The dipole falls off as r⁻³: from the surface (~23 000–60 000 nT) to GEO (~100 nT).
    let mut previous = f64::INFINITY;
    for h_m in [-400.0, 0.0, 609.0, 10e3, 400e3, 2000e3, 20_200e3, 35_786e3] {
        let f = igrf(&Geodetic::new(-23.20845, -45.86138, h_m), 2011.5)
            .unwrap()
            .total_nt;
        assert!(f < previous, "F must fall with height: {f} at {h_m} m");
        previous = f;
    }
    assert!((60.0..200.0).contains(&previous), "F at GEO {previous}");
}

// ---------------------------------------------------------------------------------------------
// Time: interpolation between epochs, secular variation to 2030, boundaries.

#[test]
fn field_is_linear_in_time_within_a_segment_and_continuous_across_epochs() {
    let p = Geodetic::new(45.0, 10.0, 0.0);
    let at = |t: f64| igrf(&p, t).unwrap().in_ned_nt;
    for epoch in (0..=25).map(|i| 1900.0 + 5.0 * i as f64) {
        if epoch < IGRF_LAST_YEAR {
            let mid = at(epoch + 2.5);
            let ends = (at(epoch) + at(epoch + 5.0)) / 2.0;
            assert_vec_close(
                &mid,
                &ends,
                FLOAT_TOL_NT * 10.0,
                &format!("midpoint after {epoch}"),
            );
        }
        if epoch > 1900.0 {
            // ≲ 200 nT/yr · 1e-9 yr on each side.
            assert_vec_close(
                &at(epoch - 1e-9),
                &at(epoch),
                1e-5,
                &format!("continuity at {epoch}"),
            );
        }
    }
    // The last segment is the secular variation: linear from 2025 to 2030 as well.
    let sv = (at(2030.0) - at(2025.0)) / 5.0;
    assert_vec_close(
        &at(2027.3),
        &(at(2025.0) + sv * 2.3),
        FLOAT_TOL_NT * 10.0,
        "SV linear",
    );
}

#[test]
fn degree_11_to_13_terms_ramp_in_between_1995_and_2000() {
    // ppigrf / pyIGRF rows at 1994.999 and 2005 both pass in every_sample_row…; here: the
    // 1995–2000 segment is the straight line between its ends (the zeros of n = 11..13 in the
    // 1995 column are interpolated, not skipped).
    let p = Geodetic::new(-10.0, 120.0, 0.0);
    let at = |t: f64| igrf(&p, t).unwrap().in_ned_nt;
    let quarter = at(1995.0) * 0.75 + at(2000.0) * 0.25;
    assert_vec_close(&at(1996.25), &quarter, FLOAT_TOL_NT * 10.0, "1996.25");
}

#[test]
fn time_limits_are_inclusive_and_enforced() {
    let p = Geodetic::new(0.0, 0.0, 0.0);
    assert!(igrf(&p, 1900.0).is_ok());
    assert!(igrf(&p, 2030.0).is_ok());
    for t in [1899.999999, 2030.000001, -1.0e9, 1.0e9] {
        assert_eq!(
            igrf(&p, t),
            Err(GeomagError::TimeOutOfRange { decimal_year: t })
        );
    }
    for t in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
        assert_eq!(igrf(&p, t), Err(GeomagError::NonFinite { input: "time" }));
    }
}

#[test]
fn bad_positions_are_typed_errors() {
    let t = 2011.5;
    for lat in [90.000_001, -90.5, 1e9] {
        assert_eq!(
            igrf(&Geodetic::new(lat, 0.0, 0.0), t),
            Err(GeomagError::LatitudeOutOfRange { lat_deg: lat })
        );
    }
    assert_eq!(
        igrf(&Geodetic::new(f64::NAN, 0.0, 0.0), t),
        Err(GeomagError::NonFinite { input: "latitude" })
    );
    assert_eq!(
        igrf(&Geodetic::new(0.0, f64::INFINITY, 0.0), t),
        Err(GeomagError::NonFinite { input: "longitude" })
    );
    assert_eq!(
        igrf(&Geodetic::new(0.0, 0.0, f64::NAN), t),
        Err(GeomagError::NonFinite { input: "height" })
    );
    for h in [-20_001.0, 1.0e8 + 1.0] {
        assert!(
            matches!(igrf(&Geodetic::new(0.0, 0.0, h), t), Err(GeomagError::HeightOutOfRange { height_m, .. }) if height_m == h)
        );
    }
    let inside_core = Geocentric {
        radius_m: 3.0e6,
        lat_deg: 0.0,
        lon_deg: 0.0,
    };
    assert!(matches!(
        igrf_geocentric(&inside_core, t),
        Err(GeomagError::RadiusOutOfRange { .. })
    ));
    let nan_radius = Geocentric {
        radius_m: f64::NAN,
        lat_deg: 0.0,
        lon_deg: 0.0,
    };
    assert_eq!(
        igrf_geocentric(&nan_radius, t),
        Err(GeomagError::NonFinite { input: "radius" })
    );
    // Messages say what was wrong.
    let msg = igrf(&Geodetic::new(0.0, 0.0, 0.0), 2031.0)
        .unwrap_err()
        .to_string();
    assert!(msg.contains("2031") && msg.contains("2030"), "{msg}");
    let msg = igrf(&Geodetic::new(95.0, 0.0, 0.0), t)
        .unwrap_err()
        .to_string();
    assert!(msg.contains("95"), "{msg}");
}

// ---------------------------------------------------------------------------------------------
// WGS-84 normal gravity (docs/geomag.md §3: TR8350.2 second-order formula; boule exact).

/// The formula column of §3 is printed to 1e-10 m/s².
const GRAVITY_FORMULA_TOL_MPS2: f64 = 1e-9;
/// The issue's requirement against the exact closed form (the second-order expansion errs by
/// ≤ 4e-7 m/s² up to 10 km).
const GRAVITY_EXACT_TOL_MPS2: f64 = 1e-6;

#[test]
fn normal_gravity_reference_values() {
    // lat, h m, second-order formula, boule 0.6.0 exact closed form.
    let rows = [
        (0.0, 0.0, 9.7803253359, 9.7803253359),
        (90.0, 0.0, 9.8321849378, 9.8321849379),
        (-90.0, 0.0, 9.8321849378, 9.8321849379),
        (45.0, 0.0, 9.8061977693, 9.8061977694),
        (-23.20845, 0.0, 9.7883489333, 9.7883489333),
        (-23.20845, 609.0, 9.7864692013, 9.7864691493),
        (0.0, 1000.0, 9.7772383665, 9.7772382646),
        (45.0, 10_000.0, 9.7754145955, 9.7754141873),
    ];
    for (lat, h, formula, exact) in rows {
        let g = normal_gravity_mps2(lat, h).unwrap();
        assert_close(
            g,
            formula,
            GRAVITY_FORMULA_TOL_MPS2,
            &format!("γ({lat}°, {h} m) vs TR8350.2 formula"),
        );
        assert_close(
            g,
            exact,
            GRAVITY_EXACT_TOL_MPS2,
            &format!("γ({lat}°, {h} m) vs boule exact"),
        );
    }
    assert_close(
        normal_gravity_on_ellipsoid_mps2(-23.20845).unwrap(),
        9.7883489333,
        GRAVITY_FORMULA_TOL_MPS2,
        "γ₀ INPE",
    );
}

#[test]
fn specific_force_at_rest_points_up() {
    let f = specific_force_at_rest_in_ned(INPE.lat_deg, INPE.height_m).unwrap();
    assert_eq!((f.x, f.y), (0.0, 0.0));
    assert_close(
        f.z,
        -9.7864692013,
        GRAVITY_FORMULA_TOL_MPS2,
        "f_down at INPE",
    );
}

#[test]
fn gravity_errors() {
    assert_eq!(
        normal_gravity_mps2(90.1, 0.0),
        Err(GeomagError::LatitudeOutOfRange { lat_deg: 90.1 })
    );
    assert_eq!(
        normal_gravity_mps2(f64::NAN, 0.0),
        Err(GeomagError::NonFinite { input: "latitude" })
    );
    assert_eq!(
        normal_gravity_mps2(0.0, f64::INFINITY),
        Err(GeomagError::NonFinite { input: "height" })
    );
    assert!(matches!(
        normal_gravity_mps2(0.0, 400e3),
        Err(GeomagError::HeightOutOfRange { .. })
    ));
    assert!(specific_force_at_rest_in_ned(-91.0, 0.0).is_err());
}

// ---------------------------------------------------------------------------------------------
// Geodetic ↔ ECEF ↔ NED.

#[test]
fn ecef_of_known_points() {
    let a = geomag::geodetic::WGS84_A_M;
    let b = geomag::geodetic::WGS84_B_M;
    assert_close(b, 6_356_752.314_245, 1e-6, "b");
    let e = ecef_from_geodetic(&Geodetic::new(0.0, 0.0, 0.0));
    assert_vec_close(&e, &Vector3::new(a, 0.0, 0.0), 1e-9, "0,0");
    let e = ecef_from_geodetic(&Geodetic::new(0.0, 90.0, 100.0));
    assert_vec_close(&e, &Vector3::new(0.0, a + 100.0, 0.0), 1e-8, "0,90");
    let e = ecef_from_geodetic(&Geodetic::new(-90.0, 0.0, 0.0));
    assert_vec_close(&e, &Vector3::new(0.0, 0.0, -b), 1e-8, "south pole");
    // INPE geocentric radius and latitude, docs/geomag.md §1.3.
    let g = geocentric_from_geodetic(&INPE);
    assert_close(g.radius_m, 6_375_448.5, 0.05, "INPE r");
    assert_close(g.lat_deg, -23.069398, 1e-6, "INPE geocentric latitude");
}

#[test]
fn geodetic_ecef_round_trip() {
    let mut rng = StdRng::seed_from_u64(84);
    for _ in 0..2000 {
        let p = Geodetic::new(
            rng.random_range(-90.0..=90.0),
            rng.random_range(-180.0..180.0),
            rng.random_range(-20e3..40_000e3),
        );
        let q = geodetic_from_ecef(&ecef_from_geodetic(&p)).unwrap();
        assert_close(q.lat_deg, p.lat_deg, 1e-11, &format!("lat {p:?}"));
        assert_close(q.height_m, p.height_m, 1e-6, &format!("height {p:?}"));
        if p.lat_deg.abs() < 89.9999 {
            assert_close(q.lon_deg, p.lon_deg, 1e-11, &format!("lon {p:?}"));
        }
    }
    assert_eq!(
        geodetic_from_ecef(&Vector3::new(f64::NAN, 0.0, 0.0)),
        Err(GeomagError::NonFinite { input: "ecef" })
    );
    // The centre of the Earth is degenerate but must not panic or give NaN.
    let c = geodetic_from_ecef(&Vector3::zeros()).unwrap();
    assert!(c.lat_deg.is_finite() && c.height_m.is_finite(), "{c:?}");
}

#[test]
fn ned_from_ecef_is_a_proper_rotation_with_down_along_the_normal() {
    let p = Geodetic::new(37.0, -122.0, 0.0);
    let r = ned_from_ecef(p.lat_deg, p.lon_deg);
    assert!((r * r.transpose() - adsim_core::math::Matrix3::identity()).norm() < 1e-15);
    assert!((r.determinant() - 1.0).abs() < 1e-15);
    // Moving up along the normal moves −down.
    let up = ecef_from_geodetic(&Geodetic { height_m: 1.0, ..p }) - ecef_from_geodetic(&p);
    assert_vec_close(&(r * up), &Vector3::new(0.0, 0.0, -1.0), 1e-8, "up");
    // Moving north increases the first component.
    let north = ecef_from_geodetic(&Geodetic {
        lat_deg: 37.0001,
        ..p
    }) - ecef_from_geodetic(&p);
    let n = r * north;
    assert!(n.x > 10.0 && n.y.abs() < 1e-6 && n.z.abs() < 1e-3, "{n:?}");
}

// ---------------------------------------------------------------------------------------------
// Time conversions and parsing.

#[test]
fn decimal_year_convention() {
    // Jan 1 00:00 is exactly the year; 2011-06-01 is day 152 of 365.
    assert_eq!(decimal_year_from_civil(2011, 1, 1, 0, 0, 0.0), Some(2011.0));
    assert_close(
        decimal_year_from_civil(2011, 6, 1, 0, 0, 0.0).unwrap(),
        2011.0 + 151.0 / 365.0,
        1e-12,
        "2011-06-01",
    );
    // 2012 is a leap year: July 1 is day 183 of 366.
    assert_close(
        decimal_year_from_civil(2012, 7, 1, 0, 0, 0.0).unwrap(),
        2012.0 + 182.0 / 366.0,
        1e-12,
        "2012-07-01",
    );
    let t = unix_ns_from_civil(2011, 6, 1, 0, 0, 0.0).unwrap();
    assert_eq!(t, 1_306_886_400_000_000_000);
    assert_close(
        decimal_year_from_unix_ns(t),
        2011.413698630,
        1e-9,
        "2011-06-01 from ns",
    );
    assert_eq!(decimal_year_from_unix_ns(0), 1970.0);
    // Before 1970 (negative ns) too.
    assert_close(
        decimal_year_from_unix_ns(unix_ns_from_civil(1965, 7, 2, 12, 0, 0.0).unwrap()),
        1965.0 + 182.5 / 365.0,
        1e-12,
        "1965",
    );
}

#[test]
fn civil_unix_round_trips() {
    assert_eq!(civil_from_unix_ns(0), (1970, 1, 1, 0, 0, 0.0));
    assert_eq!(
        civil_from_unix_ns(-1_000_000_000),
        (1969, 12, 31, 23, 59, 59.0)
    );
    assert_eq!(
        civil_from_unix_ns(951_782_400_000_000_000),
        (2000, 2, 29, 0, 0, 0.0)
    );
    let mut rng = StdRng::seed_from_u64(7);
    for _ in 0..10_000 {
        let t: i64 = rng.random_range(-2_208_988_800_000_000_000..4_102_444_800_000_000_000); // 1900..2100
        let (y, mo, d, h, mi, s) = civil_from_unix_ns(t);
        assert_eq!(unix_ns_from_civil(y, mo, d, h, mi, s), Some(t), "{t}");
        let back = unix_ns_from_decimal_year(decimal_year_from_unix_ns(t)).unwrap();
        // f64 decimal years near 2000 resolve ~2.3e-13 yr ≈ 7 µs.
        assert!((back - t).abs() < 20_000, "{t} -> {back}");
    }
    // Invalid fields.
    assert_eq!(unix_ns_from_civil(1900, 2, 29, 0, 0, 0.0), None);
    assert!(unix_ns_from_civil(2000, 2, 29, 0, 0, 0.0).is_some());
    assert_eq!(unix_ns_from_civil(2011, 13, 1, 0, 0, 0.0), None);
    assert_eq!(unix_ns_from_civil(2011, 4, 31, 0, 0, 0.0), None);
    assert_eq!(unix_ns_from_civil(2011, 1, 1, 24, 0, 0.0), None);
    assert_eq!(unix_ns_from_civil(2011, 1, 1, 0, 60, 0.0), None);
    assert_eq!(unix_ns_from_civil(2011, 1, 1, 0, 0, f64::NAN), None);
    assert_eq!(unix_ns_from_civil(2011, 1, 1, 0, 0, -0.5), None);
    // Outside the i64 ns range.
    assert_eq!(unix_ns_from_civil(1600, 1, 1, 0, 0, 0.0), None);
    assert_eq!(unix_ns_from_civil(2300, 1, 1, 0, 0, 0.0), None);
    assert_eq!(unix_ns_from_decimal_year(f64::NAN), None);
    // A leap second counts into the next day, as in POSIX time.
    assert_eq!(
        unix_ns_from_civil(2016, 12, 31, 23, 59, 60.0),
        unix_ns_from_civil(2017, 1, 1, 0, 0, 0.0)
    );
}

#[test]
fn parse_time_forms() {
    let d = |s: &str| parse_time(s).unwrap();
    assert_eq!(d("2011-01-01"), 2011.0);
    assert_eq!(d("  2011-01-01T00:00:00Z "), 2011.0);
    assert_eq!(d("2011"), 2011.0);
    assert_eq!(d("2011.5"), 2011.5);
    let june = 2011.0 + 151.0 / 365.0;
    for s in [
        "2011-06-01",
        "2011-06-01T00:00",
        "2011-06-01T00:00:00",
        "2011-06-01t00:00:00z",
        "2011-06-01 00:00:00.000Z",
        "2011-06-01T02:00:00+02:00",
        "2011-05-31T19:00-0500",
        "2011-06-01T01:00:00+01",
    ] {
        assert_close(d(s), june, 1e-12, s);
    }
    let noon = 2011.0 + 151.5 / 365.0;
    assert_close(d("2011-06-01T12:00:00.000000Z"), noon, 1e-12, "noon");
    assert_close(
        d("2011-06-01T11:59:59,5Z"),
        noon - 0.5 / 86_400.0 / 365.0,
        1e-12,
        "comma fraction",
    );
    // The sample's boundary row.
    assert_close(d("1994-12-31T15:14:24"), 1994.999, 1e-9, "1994.999");
    // Leap second and an offset crossing the year.
    assert_close(d("2016-12-31T23:59:60Z"), 2017.0, 1e-12, "leap second");
    assert_close(
        d("2017-01-01T01:00:00+01:00"),
        2017.0,
        1e-12,
        "offset across the year",
    );
}

#[test]
fn parse_time_errors_say_where() {
    assert_eq!(parse_time("   "), Err(TimeParseError::Empty));
    assert_eq!(
        parse_time("2011-02-29"),
        Err(TimeParseError::OutOfRange {
            field: "day",
            value: 29.0
        })
    );
    assert_eq!(
        parse_time("2011-13-01"),
        Err(TimeParseError::OutOfRange {
            field: "month",
            value: 13.0
        })
    );
    assert_eq!(
        parse_time("2011-06-01T24:00"),
        Err(TimeParseError::OutOfRange {
            field: "hour",
            value: 24.0
        })
    );
    assert_eq!(
        parse_time("2011-06-01T12:60"),
        Err(TimeParseError::OutOfRange {
            field: "minute",
            value: 60.0
        })
    );
    assert_eq!(
        parse_time("2011-06-01T12:00:61"),
        Err(TimeParseError::OutOfRange {
            field: "second",
            value: 61.0
        })
    );
    assert!(matches!(
        parse_time("2011-6-01"),
        Err(TimeParseError::Syntax { position: 6, .. })
    ));
    assert!(matches!(
        parse_time("2011-06-01X"),
        Err(TimeParseError::Syntax { position: 10, .. })
    ));
    assert!(matches!(
        parse_time("2011-06-01T12"),
        Err(TimeParseError::Syntax { position: 13, .. })
    ));
    assert!(matches!(
        parse_time("2011-06-01T12:00Q"),
        Err(TimeParseError::Syntax { position: 16, .. })
    ));
    assert!(matches!(
        parse_time("2011-06-01T12:00+2"),
        Err(TimeParseError::Syntax { position: 18, .. })
    ));
    for bad in [
        "yesterday",
        "2011.",
        ".5",
        "2011.5.1",
        "-2011",
        "nan",
        "inf",
        "1e3",
        "2011,5",
    ] {
        assert!(
            matches!(parse_time(bad), Err(TimeParseError::Syntax { .. })),
            "{bad}: {:?}",
            parse_time(bad)
        );
    }
    let msg = parse_time("2011-06-01T12").unwrap_err().to_string();
    assert!(msg.contains("':'") && msg.contains("13"), "{msg}");
}

// ---------------------------------------------------------------------------------------------
// Robustness: any input gives a finite result or a typed error, never a panic or a NaN.

#[test]
fn parse_time_never_panics_and_round_trips_formatted_times() {
    let mut rng = StdRng::seed_from_u64(8601);
    let alphabet: Vec<char> = "0123456789-T:Z.+, tz\u{e9}".chars().collect();
    for _ in 0..50_000 {
        let len = rng.random_range(0..28);
        let s: String = (0..len)
            .map(|_| alphabet[rng.random_range(0..alphabet.len())])
            .collect();
        if let Ok(t) = parse_time(&s) {
            assert!(t.is_finite(), "{s:?} -> {t}");
        }
    }
    for _ in 0..5_000 {
        let (y, mo) = (rng.random_range(1900..2031), rng.random_range(1..=12));
        let d = rng.random_range(1..=adsim_core::time::days_in_month(y, mo).unwrap());
        let (h, mi, s) = (
            rng.random_range(0..24),
            rng.random_range(0..60),
            rng.random_range(0..60),
        );
        let text = format!("{y:04}-{mo:02}-{d:02}T{h:02}:{mi:02}:{s:02}Z");
        let want = decimal_year_from_civil(y, mo, d, h, mi, f64::from(s)).unwrap();
        assert_close(parse_time(&text).unwrap(), want, 1e-12, &text);
        let ns = unix_ns_from_civil(y, mo, d, h, mi, f64::from(s)).unwrap();
        assert_close(decimal_year_from_unix_ns(ns), want, 1e-12, &text);
    }
}

#[test]
fn igrf_and_gravity_give_finite_values_or_typed_errors_for_any_input() {
    let specials = [
        0.0,
        -0.0,
        90.0,
        -90.0,
        180.0,
        -180.0,
        1e308,
        -1e308,
        f64::MIN_POSITIVE,
        f64::NAN,
        f64::INFINITY,
    ];
    let mut rng = StdRng::seed_from_u64(1);
    let mut pick = |range: core::ops::Range<f64>| {
        if rng.random_bool(0.2) {
            specials[rng.random_range(0..specials.len())]
        } else {
            rng.random_range(range)
        }
    };
    for _ in 0..20_000 {
        let p = Geodetic::new(pick(-100.0..100.0), pick(-720.0..720.0), pick(-30e3..2e8));
        let t = pick(1890.0..2040.0);
        match igrf(&p, t) {
            Ok(f) => {
                let all = [
                    f.in_ned_nt.x,
                    f.in_ned_nt.y,
                    f.in_ned_nt.z,
                    f.total_nt,
                    f.horizontal_nt,
                    f.declination_rad,
                    f.inclination_rad,
                ];
                assert!(all.iter().all(|v| v.is_finite()), "{p:?} {t}: {f:?}");
                assert!(f.total_nt < 70_000.0, "{p:?} {t}: {f:?}");
            }
            Err(e) => assert!(!e.to_string().is_empty()),
        }
        if let Ok(g) = normal_gravity_mps2(p.lat_deg, p.height_m) {
            assert!((9.6..9.9).contains(&g), "{p:?}: {g}");
        }
    }
}
