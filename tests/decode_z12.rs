//! `adsim decode --device z12`: the AC12 capture to fixes, CSV and JSON lines, with gpsd's
//! values (ac12.log.chk) as the reference.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use crate::util::Adsim;

const AC12: &str = "crates/adsim-io/tests/data/z12/ac12.log";
const AC12_BINARY: &str = "crates/adsim-io/tests/data/z12/ac12_binary.log";
/// gpsd takes lat/lon from RMC's 4-decimal minutes; we take GGA's 5 decimals.
const LATLON_TOL_DEG: f64 = 2e-6;

#[test]
fn csv_has_one_row_per_fix_with_gpsd_values() {
    let out = Adsim::new(["decode", "--device", "z12", AC12]).ok();
    let lines: Vec<&str> = out.lines().collect();
    assert!(
        lines[0].starts_with("time_utc,lat_deg,lon_deg,height_m,pdop,hdop,vdop,satellites,usable")
    );
    assert_eq!(lines.len(), 1 + 7, "{out}");
    // gpsd: 2007-12-23T19:32:21Z, lat 20.628798333, lon -87.068080000, altHAE -44.3,
    // pdop 3.4, hdop 1.7, vdop 3.0, uSat 4.
    let f: Vec<&str> = lines[1].split(',').collect();
    assert_eq!(f[0], "2007-12-23T19:32:21.00Z");
    assert!((f[1].parse::<f64>().unwrap() - 20.628798333).abs() < LATLON_TOL_DEG);
    assert!((f[2].parse::<f64>().unwrap() + 87.068080000).abs() < LATLON_TOL_DEG);
    assert_eq!(f[3], "-44.300");
    assert_eq!(&f[4..9], ["3.4", "1.7", "3", "4", "true"]);
}

#[test]
fn jsonl_and_the_summary_on_stderr() {
    let out = Adsim::new([
        "decode",
        "--device",
        "z12",
        AC12_BINARY,
        "--format",
        "jsonl",
    ])
    .output();
    assert!(out.status.success());
    let stdout = String::from_utf8(out.stdout).unwrap();
    let stderr = String::from_utf8(out.stderr).unwrap();
    let fixes: Vec<serde_json::Value> = stdout
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(fixes.len(), 5, "{stdout}");
    let first = &fixes[0];
    assert_eq!(first["time_utc"], "2007-12-23T18:35:30.00Z");
    assert_eq!(first["pdop"], 2.2);
    assert_eq!(first["vdop"], 0.0);
    assert_eq!(first["satellites"], 3);
    assert_eq!(first["usable"], true);
    // The PBN record gives a 3-D velocity.
    assert_eq!(first["velocity_down_known"], true);
    for expected in [
        "PASHR,PBN 4",
        "PASHR,MCA 12",
        "PASHR,POS 5",
        "GGA 5",
        "framing 3",
        "5 fixes, 5 usable",
    ] {
        assert!(stderr.contains(expected), "{expected:?} not in {stderr}");
    }
}

#[test]
fn a_missing_file_is_named_in_the_error() {
    let err = Adsim::new(["decode", "--device", "z12", "no/such/file.log"]).fails(1);
    assert!(err.contains("no/such/file.log"), "{err}");
}
