//! `adsim field` and `adsim gravity`: the reference-vector commands, end to end.

use crate::util::Adsim;

fn json(out: &str) -> serde_json::Value {
    assert_eq!(out.lines().count(), 1, "one JSON object on one line: {out}");
    serde_json::from_str(out).unwrap_or_else(|e| panic!("not JSON ({e}): {out}"))
}

fn num(v: &serde_json::Value, key: &str) -> f64 {
    v[key]
        .as_f64()
        .unwrap_or_else(|| panic!("no number {key:?} in {v}"))
}

/// docs/geomag.md §2.2 prints the INPE values to 0.01 nT and 0.001°.
const TABLE_TOL_NT: f64 = 0.006;
const TABLE_TOL_DEG: f64 = 0.0006;

#[test]
fn field_json_at_inpe_matches_the_reference_table() {
    let out = Adsim::new([
        "field",
        "--lat",
        "-23.20845",
        "--lon",
        "-45.86138",
        "--height",
        "609",
        "--time",
        "2011-06-01",
        "--format",
        "json",
    ])
    .ok();
    let v = json(&out);
    for (key, want, tol) in [
        ("north_nt", 17414.09, TABLE_TOL_NT),
        ("east_nt", -6674.96, TABLE_TOL_NT),
        ("down_nt", -13536.83, TABLE_TOL_NT),
        ("total_nt", 23044.55, TABLE_TOL_NT),
        ("declination_deg", -20.972, TABLE_TOL_DEG),
        ("inclination_deg", -35.974, TABLE_TOL_DEG),
        ("decimal_year", 2011.413698630, 1e-9),
    ] {
        let got = num(&v, key);
        assert!((got - want).abs() <= tol, "{key}: {got} vs {want}\n{out}");
    }
    assert!(num(&v, "horizontal_nt") > 0.0);
}

#[test]
fn field_accepts_date_times_and_decimal_years_alike() {
    let run = |t: &str| {
        let out = Adsim::new([
            "field", "--lat", "45", "--lon", "10", "--time", t, "--format", "json",
        ])
        .ok();
        num(&json(&out), "north_nt")
    };
    let a = run("2005-01-01T00:00:00Z");
    assert_eq!(a, run("2005.0"));
    assert_eq!(a, run("2005-01-01T01:00:00+01:00"));
    // pyIGRF sample row (45° N 10° E, h = 0, 2005.0): N = 22650.2500 nT.
    assert!((a - 22650.25).abs() < 0.02, "{a}");
}

#[test]
fn field_text_names_every_component_with_units() {
    let out = Adsim::new([
        "field",
        "--lat",
        "-23.20845",
        "--lon",
        "-45.86138",
        "--height",
        "609",
        "--time",
        "2011.5",
    ])
    .ok();
    for label in [
        "north",
        "east",
        "down",
        "total",
        "declination",
        "inclination",
    ] {
        assert!(
            out.lines().any(|l| l.starts_with(label)),
            "no {label} line:\n{out}"
        );
    }
    assert!(out.contains("nT") && out.contains('°'), "{out}");
}

#[test]
fn field_rejects_bad_arguments_with_a_clear_message() {
    let err = Adsim::new(["field", "--lat", "91", "--lon", "0", "--time", "2011"]).fails(1);
    assert!(err.contains("latitude") && err.contains("91"), "{err}");
    let err = Adsim::new(["field", "--lat", "0", "--lon", "0", "--time", "2031-01-01"]).fails(1);
    assert!(err.contains("2031") && err.contains("2030"), "{err}");
    let err = Adsim::new(["field", "--lat", "0", "--lon", "0", "--time", "2011-02-30"]).fails(1);
    assert!(err.contains("--time") && err.contains("day"), "{err}");
    let err = Adsim::new(["field", "--lat", "0", "--lon", "0", "--time", "soon"]).fails(1);
    assert!(err.contains("--time") && err.contains("soon"), "{err}");
    let err = Adsim::new(["field", "--lat", "nan", "--lon", "0", "--time", "2011"]).fails(1);
    assert!(err.contains("finite"), "{err}");
    // Usage errors are clap's: exit 2.
    let err = Adsim::new(["field", "--lat", "north", "--lon", "0", "--time", "2011"]).fails(2);
    assert!(err.contains("--lat"), "{err}");
    let err = Adsim::new(["field", "--lat", "0", "--lon", "0"]).fails(2);
    assert!(err.contains("--time"), "{err}");
    Adsim::new([
        "field", "--lat", "0", "--lon", "0", "--time", "2011", "--format", "xml",
    ])
    .fails(2);
}

#[test]
fn gravity_json_and_text() {
    let out = Adsim::new([
        "gravity",
        "--lat",
        "-23.20845",
        "--height",
        "609",
        "--format",
        "json",
    ])
    .ok();
    let g = num(&json(&out), "gravity_mps2");
    // NIMA TR8350.2 second-order formula (docs/geomag.md §3): 9.7864692013 m/s².
    assert!((g - 9.786_469_201_3).abs() < 1e-9, "{g}");
    let out = Adsim::new(["gravity", "--lat", "0"]).ok();
    assert!(
        out.contains("9.7803253359") && out.contains("m/s²"),
        "{out}"
    );
}

#[test]
fn gravity_rejects_bad_arguments() {
    let err = Adsim::new(["gravity", "--lat", "-95"]).fails(1);
    assert!(err.contains("latitude") && err.contains("-95"), "{err}");
    let err = Adsim::new(["gravity", "--lat", "0", "--height", "400000"]).fails(1);
    assert!(err.contains("height") && err.contains("400000"), "{err}");
    Adsim::new(["gravity"]).fails(2);
}
