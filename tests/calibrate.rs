//! `adsim calibrate`: CSV in, tables and cal.json out, clear failures.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use adsim_core::calib::CalibrationParams;
use adsim_core::math::Vector3;
use adsim_io::calfile::CalFile;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use rand_distr::{Distribution, Normal};

use crate::util::{Adsim, test_dir};

fn truth_mg() -> CalibrationParams {
    CalibrationParams {
        bias: Vector3::new(-25.93094, 2.61724, -33.46204),
        scale: Vector3::new(1.03, 0.98, 1.01),
        misalignment_rad: Vector3::new(0.02, -0.015, 0.03),
    }
}

/// CSV of `n` samples: yaw uniform, roll/pitch uniform in ±tilt, field 230.4 mG at −35°.
fn write_csv(path: &std::path::Path, n: usize, tilt_deg: f64, sigma: f64, seed: u64) {
    let mut rng = StdRng::seed_from_u64(seed);
    let noise = Normal::new(0.0, sigma).unwrap();
    let incl = (-35f64).to_radians();
    let h_ned = Vector3::new(230.4 * incl.cos(), 0.0, 230.4 * incl.sin());
    let t = tilt_deg.to_radians();
    let mut text = String::from("x,y,z\n");
    for _ in 0..n {
        let yaw = rng.random_range(0.0..std::f64::consts::TAU);
        let (roll, pitch) = (rng.random_range(-t..=t), rng.random_range(-t..=t));
        let r = adsim_core::math::UnitQuaternion::from_euler_angles(roll, pitch, yaw);
        let m = truth_mg().distort(&(r.inverse() * h_ned));
        text.push_str(&format!(
            "{},{},{}\n",
            m.x + noise.sample(&mut rng),
            m.y + noise.sample(&mut rng),
            m.z + noise.sample(&mut rng)
        ));
    }
    std::fs::write(path, text).unwrap();
}

#[test]
fn table_coverage_gives_a_full_calibration_file() {
    let dir = test_dir("calibrate_full");
    let csv = dir.join("mag.csv");
    write_csv(&csv, 3000, 60.0, 0.1, 1);
    let cal = dir.join("cal.json");
    let common = [
        "calibrate",
        csv.to_str().unwrap(),
        "--unit",
        "mG",
        "--reference-magnitude",
        "230.4",
        "--sigma",
        "0.1",
    ];
    let text = Adsim::new(common.iter().copied().chain(["-o", cal.to_str().unwrap()])).ok();
    assert!(text.contains("model full"), "{text}");
    for row in [
        "value (mG)",
        "scale z",
        "lambda (deg)",
        "Cramér–Rao",
        "all nine parameters observable",
        "before",
    ] {
        assert!(text.contains(row), "{row} missing:\n{text}");
    }
    let file = CalFile::load(&cal).unwrap();
    let m = file.magnetometer.as_ref().unwrap();
    assert_eq!((m.model.as_str(), m.unit.as_str()), ("full", "mG"));
    assert!(file.accelerometer.is_none());
    let t = truth_mg().to_array();
    let p = m.params().to_array();
    let sd = [m.bias_std, m.scale_std, m.misalignment_std_rad].concat();
    for i in 0..9 {
        assert!(
            (p[i] - t[i]).abs() < 3.0 * sd[i],
            "parameter {i}: {} vs {} (σ {})",
            p[i],
            t[i],
            sd[i]
        );
    }
    // nT conversion for the data streams.
    assert!((m.params_nt_or_mps2().bias.x - 100.0 * p[0]).abs() < 1e-9);
    // JSON on stdout is the same file.
    let json = Adsim::new(common.iter().copied().chain(["--format", "json"])).ok();
    let v: serde_json::Value = serde_json::from_str(&json).unwrap();
    assert_eq!(v["version"], 1);
    assert_eq!(v["magnetometer"]["covariance"].as_array().unwrap().len(), 9);
    assert_eq!(
        v["magnetometer"]["estimated"]["misalignment"],
        serde_json::json!([true, true, true])
    );
}

#[test]
fn flat_road_is_planar_and_says_what_it_cannot_see() {
    let dir = test_dir("calibrate_flat");
    let csv = dir.join("road.csv");
    write_csv(&csv, 4000, 2.0, 0.1, 2);
    let text = Adsim::new([
        "calibrate",
        csv.to_str().unwrap(),
        "--unit",
        "mG",
        "--reference-magnitude",
        "230.4",
        "--inclination-deg",
        "-35",
        "--reference-sigma",
        "1%",
    ])
    .ok();
    assert!(text.contains("model planar"), "{text}");
    assert!(
        text.contains("unobservable:") && text.contains("scale z"),
        "{text}"
    );
    assert!(text.contains("held"), "{text}");
    // Forcing the full model is refused, naming the unobservable combinations.
    let err = Adsim::new([
        "calibrate",
        csv.to_str().unwrap(),
        "--unit",
        "mG",
        "--reference-magnitude",
        "230.4",
        "--model",
        "full",
    ])
    .fails(1);
    assert!(
        err.contains("do not support the full model") && err.contains("↔"),
        "{err}"
    );
}

#[test]
fn unusable_input_fails_clearly() {
    let dir = test_dir("calibrate_errors");
    let missing = dir.join("nope.csv");
    let err = Adsim::new([
        "calibrate",
        missing.to_str().unwrap(),
        "--reference-magnitude",
        "1",
    ])
    .fails(1);
    assert!(err.contains("nope.csv"), "{err}");

    let few = dir.join("few.csv");
    write_csv(&few, 10, 60.0, 0.1, 3);
    let err = Adsim::new([
        "calibrate",
        few.to_str().unwrap(),
        "--reference-magnitude",
        "230",
    ])
    .fails(1);
    assert!(err.contains("too few") && err.contains("few.csv"), "{err}");

    let bad = dir.join("bad.csv");
    std::fs::write(&bad, "x,y,z\n1,2,3\n4,five,6\n").unwrap();
    let err = Adsim::new([
        "calibrate",
        bad.to_str().unwrap(),
        "--reference-magnitude",
        "230",
    ])
    .fails(1);
    assert!(err.contains("line 3") && err.contains("five"), "{err}");

    let nan = dir.join("nan.csv");
    write_csv(&nan, 200, 60.0, 0.1, 4);
    let mut t = std::fs::read_to_string(&nan).unwrap();
    t.push_str("NaN,1,2\n");
    std::fs::write(&nan, t).unwrap();
    let err = Adsim::new([
        "calibrate",
        nan.to_str().unwrap(),
        "--reference-magnitude",
        "230",
    ])
    .fails(1);
    assert!(err.contains("not finite"), "{err}");

    let header = dir.join("header.csv");
    std::fs::write(&header, "a,b,c\n1,2,3\n").unwrap();
    let err = Adsim::new([
        "calibrate",
        header.to_str().unwrap(),
        "--reference-magnitude",
        "230",
    ])
    .fails(1);
    assert!(err.contains("x, y, z"), "{err}");

    let ok = dir.join("ok.csv");
    write_csv(&ok, 200, 60.0, 0.1, 5);
    let err = Adsim::new([
        "calibrate",
        ok.to_str().unwrap(),
        "--unit",
        "furlong",
        "--reference-magnitude",
        "1",
    ])
    .fails(1);
    assert!(err.contains("furlong"), "{err}");
    let err = Adsim::new([
        "calibrate",
        ok.to_str().unwrap(),
        "--sensor",
        "accel",
        "--unit",
        "mG",
        "--reference-magnitude",
        "1",
    ])
    .fails(1);
    assert!(err.contains("not a unit"), "{err}");
    let err = Adsim::new(["calibrate", ok.to_str().unwrap()]).fails(1);
    assert!(err.contains("reference magnitude"), "{err}");
    let err = Adsim::new(["calibrate", ok.to_str().unwrap(), "--model", "nine"]).fails(2);
    assert!(err.contains("nine"), "{err}");
}

#[test]
fn reference_from_igrf_at_the_inpe_site() {
    let dir = test_dir("calibrate_igrf");
    let csv = dir.join("mag.csv");
    write_csv(&csv, 3000, 60.0, 0.1, 6);
    // The generator's 230.4 mG is the INPE field to ~0.1 %; the IGRF reference must give a
    // calibration whose scale factors are within that of the truth.
    let json = Adsim::new([
        "calibrate",
        csv.to_str().unwrap(),
        "--unit",
        "mG",
        "--lat",
        "-23.20845",
        "--lon",
        "-45.8576",
        "--height",
        "609",
        "--time",
        "2008-06-01",
        "--format",
        "json",
    ])
    .ok();
    let v: serde_json::Value = serde_json::from_str(&json).unwrap();
    let m = &v["magnetometer"];
    assert_eq!(m["reference"]["source"], "igrf");
    let h = m["reference"]["magnitude"].as_f64().unwrap();
    assert!((h / 230.4 - 1.0).abs() < 0.02, "IGRF total {h} mG");
    let scale_x = m["scale"][0].as_f64().unwrap();
    assert!(
        (scale_x / (1.03 * 230.4 / h) - 1.0).abs() < 1e-3,
        "{scale_x}"
    );
}

/// One BROAD trial (tests/data/broad, real IMU data of a myon aktos-t in a lab at TU Berlin) as
/// the decoded streams of a run: each row's magnetometer (nT) and accelerometer/gyro samples in
/// the IMU's own frame, at the row's time.
fn broad_run(name: &str) -> adsim_io::offline::RunSamples {
    use adsim_io::offline::{RunSamples, Sample};
    let path = format!("{}/tests/data/broad/{name}.f64", env!("CARGO_MANIFEST_DIR"));
    let bytes = std::fs::read(&path).unwrap_or_else(|e| panic!("{path}: {e}"));
    assert_eq!(&bytes[..8], b"BROADF64", "{path}: magic");
    let rows = u64::from_le_bytes(bytes[16..24].try_into().unwrap()) as usize;
    assert_eq!(bytes.len(), 40 + rows * 15 * 8, "{path}: length");
    let values: Vec<f64> = bytes[40..]
        .chunks_exact(8)
        .map(|c| f64::from_le_bytes(c.try_into().unwrap()))
        .collect();
    // 2020-01-01T00:00:00Z (BROAD was recorded before its 2021 publication).
    let t0: i64 = 1_577_836_800_000_000_000;
    let mut samples = Vec::new();
    for r in values.chunks_exact(15) {
        let t = t0 + (r[0] * 1e9) as i64;
        samples.push(Sample::Mag(t, [r[4], r[5], r[6]]));
        samples.push(Sample::Imu(
            t + 1_000_000,
            [r[1], r[2], r[3]],
            [r[7], r[8], r[9]],
        ));
    }
    RunSamples {
        counts: [rows, rows, 0],
        samples,
        ..RunSamples::default()
    }
}

/// Real data: the self-check does not reject the three BROAD trials' magnetometers. Indoors
/// the field is not IGRF's (42–44 µT measured against 49.8 µT), so the local magnitude is given,
/// as a lab user gives it (`--reference-magnitude`): here the median raw |m| of the trial.
///
/// The translation trial (15) carries the IMU through the lab with little rotation, and the
/// lab's field is not one magnitude along the path (the trial's |m| differs by 3 µT between its
/// first and middle quarters): each time block's bias absorbs its own stretch of the field, so
/// the blocks disagree by about 10 of their own σ. That scatter is an error that does not
/// average out: carried into σ, it leaves the bias undetermined, and the calibration holds
/// every parameter at its prior (the lesser model) instead of being refused.
#[test]
fn broad_trials_pass_the_self_check() {
    use adsim_io::offline::{RunCalOptions, Sample, calibrate_run};
    for name in [
        "02_undisturbed_slow_rotation_B",
        "07_undisturbed_fast_rotation_B",
        "15_undisturbed_fast_translation_A",
    ] {
        let run = broad_run(name);
        let mut norms: Vec<f64> = run
            .samples
            .iter()
            .filter_map(|s| match s {
                Sample::Mag(_, m) => Some(Vector3::from(*m).norm()),
                _ => None,
            })
            .collect();
        norms.sort_by(f64::total_cmp);
        let opts = RunCalOptions {
            align: adsim_io::align::AlignConfig {
                site: Some(adsim_core::geomag::Geodetic {
                    lat_deg: 52.512,
                    lon_deg: 13.327,
                    height_m: 80.0,
                }),
                ..adsim_io::align::AlignConfig::default()
            },
            // BROAD README: 0.8–1.05° per axis per sample at rest, ≈ 800 nT of 44 µT.
            mag_noise_nt: 800.0,
            reference_magnitude_nt: Some(norms[norms.len() / 2]),
            // The lab's field is not one magnitude: BROAD's README measures 42–44 µT at the
            // trials' rest positions (±1 µT), where outdoors IGRF is within 150 nT.
            reference_sigma_nt: 1000.0,
            reference_sigma_ned_nt: None,
            ..RunCalOptions::default()
        };
        let r = calibrate_run(&run, &opts).unwrap_or_else(|e| panic!("{name}: {e}"));
        let mag = r
            .mag
            .as_ref()
            .unwrap_or_else(|e| panic!("{name}: magnetometer not calibrated: {e}"));
        let c = &mag.calibration;
        let sc = &r.self_check;
        eprintln!(
            "{name}: mag model {}, |h| residual {:.0} -> {:.0} nT, dip std {:?} -> {:?} deg over {} epochs, blocks {:?}, problems {:?}",
            c.model,
            sc.mag_residual_rms_before.unwrap_or(f64::NAN),
            sc.mag_residual_rms_after.unwrap_or(f64::NAN),
            sc.dip_std_deg_before,
            sc.dip_std_deg_after,
            sc.dip_epochs,
            sc.block_disagreement_sigmas,
            sc.problems
        );
        let mag_problems: Vec<&String> = sc
            .problems
            .iter()
            .filter(|p| !p.starts_with("accelerometer"))
            .collect();
        assert!(
            mag_problems.is_empty(),
            "{name}: the self-check rejects the magnetometer: {mag_problems:?}"
        );
        if name.starts_with("15_") {
            assert!(
                c.stability.scatter_in_sigma && !c.estimated.iter().any(|e| *e),
                "{name}: the blocks' scatter should leave the bias undetermined: {:?}",
                c.stability
            );
            // Held at the prior: σ is the prior's, not the blocks'.
            assert!(
                c.std[..3].iter().all(|s| *s >= 4000.0),
                "{name}: {:?}",
                c.std
            );
            continue;
        }
        assert!(
            !c.stability.scatter_in_sigma,
            "{name}: the rotation trial's blocks should agree: {:?}",
            c.stability
        );
        assert!(
            sc.mag_residual_rms_after < sc.mag_residual_rms_before,
            "{name}"
        );
    }
}
