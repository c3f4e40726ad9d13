//! The offline pipeline end to end through the CLI: simulate → calibrate → attitude, on seeded
//! street and table runs, against the runs' truth.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::Path;

use serde_json::Value;

use crate::util::{Adsim, test_dir};

/// A parameter is consistent with the truth when |estimate − truth| ≤ 3σ (99.7 % for a
/// Gaussian; with ~20 estimated parameters over the tests a 3σ miss is a real failure).
const Z_MAX: f64 = 3.0;

fn simulate(dir: &Path, name: &str, args: &[&str]) -> String {
    let out = dir.join(name);
    let mut a: Vec<String> = vec!["simulate".into(), "-o".into(), out.display().to_string()];
    a.extend(args.iter().map(|s| s.to_string()));
    Adsim::new(a).ok();
    out.display().to_string()
}

fn json(path: &Path) -> Value {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{path:?}: {e}"));
    serde_json::from_str(&text).unwrap()
}

fn arr(v: &Value) -> Vec<f64> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect()
}

fn flags(v: &Value) -> Vec<bool> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_bool().unwrap())
        .collect()
}

/// Checks every estimated parameter of one sensor of cal.json against the truth attachment;
/// returns how many were estimated.
fn check_against_truth(cal: &Value, truth: &Value, sensor: &str) -> usize {
    let c = &cal[sensor];
    let t = &truth[sensor];
    let est = &c["estimated"];
    let mut n = 0;
    for (group, std) in [
        ("bias", "bias_std"),
        ("scale", "scale_std"),
        ("misalignment_rad", "misalignment_std_rad"),
    ] {
        let key = if group == "misalignment_rad" {
            "misalignment"
        } else {
            group
        };
        let value = arr(&c[group]);
        let sigma = arr(&c[std]);
        let truth = arr(&t[group]);
        for (i, e) in flags(&est[key]).into_iter().enumerate() {
            if !e {
                continue;
            }
            n += 1;
            let z = (value[i] - truth[i]) / sigma[i];
            assert!(
                z.abs() <= Z_MAX,
                "{sensor} {group}[{i}]: estimate {} truth {} σ {} → {z:.2}σ",
                value[i],
                truth[i],
                sigma[i]
            );
        }
    }
    n
}

fn truth_of(run: &str) -> Value {
    let samples = adsim_io::offline::load_run(Path::new(run)).unwrap();
    serde_json::to_value(samples.truth.expect("truth attachment")).unwrap()
}

/// Parses the "error against truth" table of `adsim attitude`: (rms, min, max) per angle for
/// the named solution.
fn error_lines(out: &str) -> Vec<&str> {
    out.lines()
        .skip_while(|l| !l.starts_with("error against truth"))
        .collect()
}

fn error_rows(out: &str, solution: &str) -> [[f64; 3]; 3] {
    let lines = error_lines(out);
    let at = lines
        .iter()
        .position(|l| l.trim_start().starts_with(solution))
        .unwrap_or_else(|| panic!("no {solution} rows in\n{out}"));
    let mut rows = [[0.0; 3]; 3];
    for (k, row) in rows.iter_mut().enumerate() {
        let nums: Vec<f64> = lines[at + k]
            .split_whitespace()
            .filter_map(|w| w.parse().ok())
            .collect();
        *row = [nums[0], nums[1], nums[2]];
    }
    rows
}

fn nees_mean(out: &str, solution: &str) -> f64 {
    let lines = error_lines(out);
    let at = lines
        .iter()
        .position(|l| l.trim_start().starts_with(solution))
        .unwrap();
    let l = lines[at + 3];
    let w: Vec<&str> = l.split_whitespace().collect();
    let i = w.iter().position(|x| *x == "mean").unwrap();
    w[i + 1].parse().unwrap()
}

#[test]
fn street_run_calibrates_within_3_sigma_and_calibration_fixes_the_heading() {
    let dir = test_dir("pipeline_street");
    let run = simulate(&dir, "street.mcap", &["--seed", "11"]);
    let cal = dir.join("cal.json");
    let out = Adsim::new(["calibrate", &run, "-o", cal.to_str().unwrap()]).ok();
    assert!(out.contains("truth"), "{out}");
    let c = json(&cal);
    let truth = truth_of(&run);
    assert!(check_against_truth(&c, &truth, "magnetometer") >= 3);
    assert!(check_against_truth(&c, &truth, "accelerometer") >= 1);

    let att = Adsim::new(["attitude", &run, "--cal", cal.to_str().unwrap()]).ok();
    let unc = error_rows(&att, "uncalibrated");
    let calr = error_rows(&att, "calibrated");
    // Paper, Fig. 6: raw minus calibrated roughly −5…3° roll, −7…1° pitch, −7…5° heading.
    let span = |r: [f64; 3]| r[2] - r[1];
    assert!(
        span(unc[2]) > 5.0,
        "uncalibrated heading errors should span several degrees:\n{att}"
    );
    assert!(
        unc[0][0].max(unc[1][0]) > 1.0,
        "uncalibrated roll/pitch errors of degrees:\n{att}"
    );
    assert!(
        unc[2][0] >= 5.0 * calr[2][0],
        "heading rms must drop ≥ 5×:\n{att}"
    );
    let nees = nees_mean(&att, "calibrated");
    // NEES of 3 is honest; the errors are dominated by a few shared systematic terms (one draw
    // of the held accelerometer biases and of the field anomaly), so the mean over one run
    // scatters widely around 3: accept an order of magnitude, reject overconfidence.
    assert!(nees < 9.0 && nees > 0.1, "calibrated NEES {nees}:\n{att}");
    assert!(nees_mean(&att, "uncalibrated") > 3.0 * nees, "{att}");
    assert!(
        att.contains("roll/pitch limited by the accelerometer"),
        "{att}"
    );
}

#[test]
fn table_run_estimates_all_nine_magnetometer_parameters_within_3_sigma() {
    let dir = test_dir("pipeline_table");
    let run = simulate(&dir, "table.mcap", &["--scenario", "table", "--seed", "5"]);
    let cal = dir.join("cal.json");
    Adsim::new(["calibrate", &run, "-o", cal.to_str().unwrap()]).ok();
    let c = json(&cal);
    let truth = truth_of(&run);
    assert_eq!(check_against_truth(&c, &truth, "magnetometer"), 9, "{c:#}");
    // Twelve poses: at least the three biases (the solver decides whether the scale factors
    // are supported).
    assert!(
        check_against_truth(&c, &truth, "accelerometer") >= 3,
        "{c:#}"
    );
    let att = Adsim::new(["attitude", &run, "--cal", cal.to_str().unwrap()]).ok();
    let calr = error_rows(&att, "calibrated");
    assert!(
        calr.iter().all(|r| r[0] < 1.0),
        "table: calibrated rms below 1°:\n{att}"
    );
    assert!(nees_mean(&att, "calibrated") < 9.0, "{att}");
}

#[test]
fn truncated_run_still_calibrates() {
    let dir = test_dir("pipeline_truncated");
    let run = simulate(&dir, "street.mcap", &["--seed", "3", "--duration", "200"]);
    let bytes = std::fs::read(&run).unwrap();
    let cut = dir.join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() * 7 / 10]).unwrap();
    let out = Adsim::new([
        "calibrate",
        cut.to_str().unwrap(),
        "-o",
        dir.join("cal.json").to_str().unwrap(),
    ])
    .output();
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stdout}\n{stderr}");
    assert!(
        format!("{stdout}{stderr}").contains("truncated")
            || format!("{stdout}{stderr}").contains("stopped after"),
        "{stdout}\n{stderr}"
    );
    assert!(json(&dir.join("cal.json"))["magnetometer"].is_object());
}

#[test]
fn run_without_gps_needs_and_uses_the_site() {
    let dir = test_dir("pipeline_nogps");
    let run = simulate(
        &dir,
        "nogps.mcap",
        &["--seed", "4", "--duration", "120", "--no-gps"],
    );
    let err = Adsim::new(["attitude", &run]).fails(1);
    assert!(err.contains("--site"), "{err}");
    let site = "-23.2084,-45.8614,609";
    let out = Adsim::new(["attitude", &run, "--site", site]).ok();
    assert!(out.contains("configured site"), "{out}");
    let out = Adsim::new(["calibrate", &run, "--site", site]).ok();
    assert!(out.contains("site"), "{out}");
}

#[test]
fn attitude_writes_csv_and_mcap() {
    let dir = test_dir("pipeline_outputs");
    let run = simulate(&dir, "short.mcap", &["--seed", "2", "--duration", "60"]);
    let csv = dir.join("att.csv");
    Adsim::new(["attitude", &run, "-o", csv.to_str().unwrap()]).ok();
    let text = std::fs::read_to_string(&csv).unwrap();
    let mut lines = text.lines();
    assert!(lines.next().unwrap().starts_with("t_ns,flags,roll_deg"));
    // 20 Hz for 60 s, less the few epochs before the first magnetometer sample and fix.
    let rows = lines.count();
    assert!((1100..=1200).contains(&rows), "{rows}");
    let mcap = dir.join("att.mcap");
    Adsim::new(["attitude", &run, "-o", mcap.to_str().unwrap()]).ok();
    let samples = adsim_io::offline::load_run(&mcap).unwrap();
    assert!(samples.counts[0] > 2900 && samples.truth.is_some());
}

#[test]
fn import_of_bare_captures_and_of_a_host_log_gives_the_same_samples() {
    use adsim_io::run::{Device, RunMessage, RunReader};
    use std::fmt::Write as _;
    let dir = test_dir("pipeline_import");
    let run = simulate(&dir, "orig.mcap", &["--seed", "6", "--duration", "40"]);
    let mut bare: [Vec<u8>; 3] = Default::default();
    let mut log = String::from("# adsim host log: T_NS DEVICE rx|tx HEX\n");
    for m in RunReader::open(Path::new(&run)).unwrap().flatten() {
        let (device, t, bytes, dir) = match m {
            RunMessage::Raw {
                device,
                log_time_ns,
                bytes,
            } => (device, log_time_ns, bytes, "rx"),
            RunMessage::Tx {
                device,
                log_time_ns,
                bytes,
            } => (device, log_time_ns, bytes, "tx"),
            _ => continue,
        };
        let (i, name) = match device {
            Device::Mag => (0, "mag"),
            Device::Imu => (1, "imu"),
            Device::Gps => (2, "gps"),
        };
        if dir == "rx" {
            bare[i].extend_from_slice(&bytes);
        }
        let hex: String = bytes.iter().fold(String::new(), |mut s, b| {
            let _ = write!(s, "{b:02x}");
            s
        });
        let _ = writeln!(log, "{t} {name} {dir} {hex}");
    }
    for (i, name) in ["mag.txt", "imu.bin", "gps.txt"].iter().enumerate() {
        std::fs::write(dir.join(name), &bare[i]).unwrap();
    }
    std::fs::write(dir.join("host.log"), &log).unwrap();
    let d = |n: &str| dir.join(n).display().to_string();

    // Host log: the same reads at the same times, so the same decoded samples.
    Adsim::new(["import", "--log", &d("host.log"), "-o", &d("from_log.mcap")]).ok();
    let a = adsim_io::offline::load_run(Path::new(&run)).unwrap();
    let b = adsim_io::offline::load_run(Path::new(&d("from_log.mcap"))).unwrap();
    assert_eq!(a.samples, b.samples);

    // Bare captures: the samples, with reconstructed times, and the epochs say so.
    let out = Adsim::new([
        "import",
        "--mag",
        &d("mag.txt"),
        "--imu",
        &d("imu.bin"),
        "--gps",
        &d("gps.txt"),
        "--start",
        "2011-09-28T14:14:15Z",
        "-o",
        &d("bare.mcap"),
    ])
    .ok();
    assert!(out.contains("reconstructed"), "{out}");
    let c = adsim_io::offline::load_run(Path::new(&d("bare.mcap"))).unwrap();
    assert_eq!(c.counts[..2], a.counts[..2]);
    assert!(c.reconstructed_time());
    let att = Adsim::new(["attitude", &d("bare.mcap")]).ok();
    assert!(att.contains("reconstructed"), "{att}");
    // A bad line in a host log is an error naming the line.
    std::fs::write(dir.join("bad.log"), "123 mag rx 0g\n").unwrap();
    let err = Adsim::new(["import", "--log", &d("bad.log"), "-o", &d("bad.mcap")]).fails(1);
    assert!(err.contains("bad.log:1"), "{err}");
}
