//! `adsim decode` on HMR2300 and IMU400 captures.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use crate::util::{Adsim, test_dir};

fn write(dir: &std::path::Path, name: &str, bytes: &[u8]) -> String {
    let path = dir.join(name);
    std::fs::write(&path, bytes).unwrap_or_else(|e| panic!("writing {path:?}: {e}"));
    path.to_string_lossy().into_owned()
}

#[test]
fn hmr2300_ascii_capture_to_csv() {
    let dir = test_dir("decode_hmr_ascii");
    // Two lines logged from a real unit near a magnet (a field a real one can step between
    // two samples: lines that jump further are dropped as implausible), one line damaged on
    // the link in between.
    let mut bytes = b" 14,970  -14,950    2,030  \r".to_vec();
    bytes.extend_from_slice(b"- 4,030   3,590  \r");
    bytes.extend_from_slice(b" 15,000  -15,000    2,000  \r");
    let file = write(&dir, "mag.txt", &bytes);
    let out = Adsim::new(["decode", "--device", "hmr2300", &file]).output();
    assert!(out.status.success());
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    let lines: Vec<&str> = stdout.lines().collect();
    assert_eq!(
        lines[0],
        "x_counts,y_counts,z_counts,x_nt,y_nt,z_nt,format,saturated"
    );
    assert_eq!(lines.len(), 3, "{stdout}");
    let first: Vec<&str> = lines[1].split(',').collect();
    assert_eq!(first[..3], ["14970", "-14950", "2030"]);
    let x_nt: f64 = first[3].parse().unwrap();
    assert!((x_nt - 14_970.0 / 15_000.0 * 1e5).abs() < 1e-6);
    assert_eq!(first[6..], ["ascii", "false"]);
    assert!(
        lines[2].starts_with("15000,-15000,2000,100000,-100000,"),
        "{}",
        lines[2]
    );
    assert!(stderr.contains("2 frames"), "{stderr}");
    assert!(stderr.contains("18 bytes dropped"), "{stderr}");
    assert!(stderr.contains("length 1"), "{stderr}");
}

#[test]
fn hmr2300_the_units_rate_tightens_the_plausibility_check() {
    let dir = test_dir("decode_hmr_rate");
    // A unit at 50 samples/s; one line 2 000 counts off its neighbours (a digit changed by
    // noise on the link, the line still well formed): beyond what the field can turn in a
    // 50/s period (1 000 counts), within one period of the slowest rate (5 000).
    let mut bytes = Vec::new();
    for x in [" 15,000", " 15,010", " 17,020", " 15,030", " 15,040"] {
        bytes.extend_from_slice(format!("{x}  -15,000    2,000  \r").as_bytes());
    }
    let file = write(&dir, "mag50.txt", &bytes);
    let rows = |extra: &[&str]| {
        let mut args = vec!["decode", "--device", "hmr2300"];
        args.extend_from_slice(extra);
        args.push(&file);
        let out = Adsim::new(args).output();
        assert!(out.status.success(), "{out:?}");
        let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
        let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
        (stdout.lines().count() - 1, stderr)
    };
    let (without, _) = rows(&[]);
    assert_eq!(without, 5);
    let (with, stderr) = rows(&["--mag-rate-sps", "50"]);
    assert_eq!(with, 4, "{stderr}");
    assert!(stderr.contains("implausible"), "{stderr}");
    // A rate is a positive whole number.
    let out = Adsim::new([
        "decode",
        "--device",
        "hmr2300",
        "--mag-rate-sps",
        "0",
        &file,
    ])
    .output();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--mag-rate-sps"));
}

#[test]
fn hmr2300_binary_capture_to_jsonl() {
    let dir = test_dir("decode_hmr_binary");
    let mut bytes = vec![0x42, 0x0D]; // joined mid-frame
    for _ in 0..5 {
        // X = 0x0D0D: a CR inside the data. Y = -15000 (C5 68), Z = -7500 (E2 B4).
        bytes.extend_from_slice(&[0x0D, 0x0D, 0xC5, 0x68, 0xE2, 0xB4, 0x0D]);
    }
    let file = write(&dir, "mag.bin", &bytes);
    let out = Adsim::new(["decode", "--device", "hmr2300", "--format", "jsonl", &file]).ok();
    let rows: Vec<serde_json::Value> = out
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(rows.len(), 5, "{out}");
    for row in &rows {
        assert_eq!(row["x_counts"], 0x0D0D);
        assert_eq!(row["y_counts"], -15_000);
        assert_eq!(row["z_counts"], -7_500);
        assert_eq!(row["y_nt"], -100_000.0);
        assert_eq!(row["format"], "binary");
    }
}

fn imu_packet(words: [u16; 8]) -> Vec<u8> {
    let mut p = vec![0xFF];
    for w in words {
        p.extend_from_slice(&w.to_be_bytes());
    }
    let sum = p[1..].iter().fold(0u8, |s, &b| s.wrapping_add(b));
    p.push(sum);
    p
}

#[test]
fn imu400_capture_to_csv_level_unit_reads_minus_g() {
    let dir = test_dir("decode_imu");
    let mut bytes = b"H".to_vec(); // the ping's answer, before the packets
    for k in 0..4u16 {
        // Level and still: +1 g (10923 at GR = 2) on the unit's z; counter counting down.
        bytes.extend(imu_packet([0, 0, 0, 0, 0, 10_923, 1587, 60_000 - 250 * k]));
    }
    let file = write(&dir, "imu.bin", &bytes);
    let out = Adsim::new(["decode", "--device", "imu400", &file]).output();
    assert!(out.status.success());
    let stdout = String::from_utf8_lossy(&out.stdout);
    let lines: Vec<&str> = stdout.lines().collect();
    assert_eq!(
        lines[0],
        "rate_x_raw,rate_y_raw,rate_z_raw,accel_x_raw,accel_y_raw,accel_z_raw,temp_raw,counter,\
         rate_x_rps,rate_y_rps,rate_z_rps,accel_x_mps2,accel_y_mps2,accel_z_mps2,temperature_c"
    );
    assert_eq!(lines.len(), 5);
    let cols: Vec<&str> = lines[1].split(',').collect();
    assert_eq!(cols[5], "10923");
    let az: f64 = cols[13].parse().unwrap();
    assert!((az + 9.80665).abs() < 2e-3, "{az}");
    let t: f64 = cols[14].parse().unwrap();
    assert!((t - 25.0).abs() < 0.05, "{t}");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("4 frames") && stderr.contains("1 bytes dropped"),
        "{stderr}"
    );
    assert!(stderr.contains("0 missing"), "{stderr}");

    // The other sign convention, and another GR.
    let out = Adsim::new([
        "decode",
        "--device",
        "imu400",
        "--accel-sign",
        "1",
        "--accel-range-g",
        "4",
        &file,
    ])
    .ok();
    let az: f64 = out
        .lines()
        .nth(1)
        .unwrap()
        .split(',')
        .nth(13)
        .unwrap()
        .parse()
        .unwrap();
    assert!((az - 2.0 * 9.80665).abs() < 4e-3, "{az}");
}

#[test]
fn bad_arguments_are_clear_errors() {
    let err = Adsim::new(["decode", "--device", "hmr2300", "no/such/file.bin"]).fails(1);
    assert!(err.contains("no/such/file.bin"), "{err}");
    let dir = test_dir("decode_bad_args");
    let file = write(&dir, "imu.bin", &imu_packet([0; 8]));
    let err = Adsim::new(["decode", "--device", "imu400", "--accel-sign", "0.5", &file]).fails(1);
    assert!(err.contains("accel_sign"), "{err}");
    let err = Adsim::new(["decode", "--device", "gyro", &file]).fails(2);
    assert!(err.contains("gyro"), "{err}");
}

/// The wrong `--device` decodes nothing: that is an error naming the device the bytes look
/// like, not an empty success.
#[test]
fn a_capture_of_another_device_is_an_error_that_names_it() {
    let dir = test_dir("decode_wrong_device");
    let mut bytes = Vec::new();
    for _ in 0..20 {
        bytes.extend_from_slice(b"- 4,030    2,778    3,589  \r");
    }
    let file = write(&dir, "mag.txt", &bytes);
    let err = Adsim::new(["decode", "--device", "imu400", &file]).fails(1);
    assert!(err.contains("nothing decoded as imu400"), "{err}");
    assert!(err.contains("look like hmr2300 output (20 frames"), "{err}");
    assert!(err.contains("--device hmr2300"), "{err}");
    let err = Adsim::new(["decode", "--device", "z12", &file]).fails(1);
    assert!(err.contains("--device hmr2300"), "{err}");
    // Bytes no decoder knows, and an empty file.
    let noise = write(&dir, "noise.bin", &[0x55u8; 300]);
    let err = Adsim::new(["decode", "--device", "hmr2300", &noise]).fails(1);
    assert!(err.contains("no other device's decoder"), "{err}");
    let empty = write(&dir, "empty.bin", b"");
    let err = Adsim::new(["decode", "--device", "hmr2300", &empty]).fails(1);
    assert!(err.contains("empty"), "{err}");
}
