//! `adsim attitude` as the library run job: the gyro-aided estimator on simulated runs with
//! truth, the CSV's columns (the existing ones unchanged, `filt_…` after them), the run copy's
//! `/attitude/filtered` and `/tf`, `adsim info` on it, and read errors that are errors.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use adsim_io::run::{AttitudeKind, RunMessage, RunReader};

use crate::util::{Adsim, test_dir};

/// The CSV header `adsim attitude -o` wrote before the filter (scripts rely on it): with truth.
const QUEST_COLUMNS: &str = "t_ns,flags,roll_deg,pitch_deg,heading_deg,roll_std_deg,pitch_std_deg,heading_std_deg,cal_roll_deg,cal_pitch_deg,cal_heading_deg,cal_roll_std_deg,cal_pitch_std_deg,cal_heading_std_deg,true_roll_deg,true_pitch_deg,true_heading_deg,err_roll_deg,err_pitch_deg,err_heading_deg,cal_err_roll_deg,cal_err_pitch_deg,cal_err_heading_deg";

/// A simulated run and its calibration (`adsim calibrate RUN`).
fn run_and_cal(dir: &Path, args: &[&str]) -> (PathBuf, PathBuf) {
    let run = dir.join("run.mcap");
    let cal = dir.join("cal.json");
    let mut a: Vec<String> = vec!["simulate".into(), "-o".into(), run.display().to_string()];
    a.extend(args.iter().map(|s| s.to_string()));
    Adsim::new(a).ok();
    Adsim::new([
        "calibrate".as_ref(),
        run.as_os_str(),
        "-o".as_ref(),
        cal.as_os_str(),
    ])
    .ok();
    (run, cal)
}

/// Total rms (deg, √(roll² + pitch² + heading²)) of a solution's rows in the error table.
fn total_rms(out: &str, solution: &str) -> f64 {
    let lines: Vec<&str> = out
        .lines()
        .skip_while(|l| !l.starts_with("error against truth"))
        .collect();
    let at = lines
        .iter()
        .position(|l| l.trim_start().starts_with(solution))
        .unwrap_or_else(|| panic!("no {solution} rows in\n{out}"));
    (0..3)
        .map(|k| {
            let rms: f64 = lines[at + k]
                .split_whitespace()
                .filter_map(|w| w.parse().ok())
                .next()
                .unwrap();
            rms * rms
        })
        .sum::<f64>()
        .sqrt()
}

/// The 60 s table-slew run (seed 2) and its calibration, simulated and calibrated once for the
/// tests that share it; each test writes its outputs under its own names in the directory.
fn slew_60s() -> (&'static Path, &'static Path, &'static Path) {
    static FIXTURE: OnceLock<(PathBuf, PathBuf, PathBuf)> = OnceLock::new();
    let (dir, run, cal) = FIXTURE.get_or_init(|| {
        let dir = test_dir("jobs_slew_60s");
        let (run, cal) = run_and_cal(
            &dir,
            &[
                "--scenario",
                "table-slew",
                "--seed",
                "2",
                "--duration",
                "60",
            ],
        );
        (dir, run, cal)
    });
    (dir, run, cal)
}

fn attitude(run: &Path, cal: &Path, extra: &[&str]) -> String {
    let mut a: Vec<String> = vec![
        "attitude".into(),
        run.display().to_string(),
        "--cal".into(),
        cal.display().to_string(),
    ];
    a.extend(extra.iter().map(|s| s.to_string()));
    Adsim::new(a).ok()
}

#[test]
fn filter_and_smoother_beat_quest_on_the_slewing_table() {
    // The whole table-slew programme (slews and spins up to 30°/s, sensor head off the axis):
    // QUEST sees the centripetal acceleration; the filter propagates with the gyro.
    let dir = test_dir("jobs_slew");
    let (run, cal) = run_and_cal(&dir, &["--scenario", "table-slew", "--seed", "7"]);
    let filtered = attitude(&run, &cal, &[]);
    let quest = total_rms(&filtered, "calibrated");
    let filt = total_rms(&filtered, "filtered");
    assert!(
        filt < quest,
        "filtered {filt:.3}° vs QUEST {quest:.3}°\n{filtered}"
    );
    let smoothed = attitude(&run, &cal, &["--estimator", "smoother"]);
    let smooth = total_rms(&smoothed, "smoothed");
    assert!(
        smooth < filt,
        "smoothed {smooth:.3}° vs filtered {filt:.3}°\n{smoothed}"
    );
    // QUEST's own rows are those of `--estimator quest`, whatever the estimator.
    let quest_only = attitude(&run, &cal, &["--estimator", "quest"]);
    assert!(!quest_only.contains("filtered"), "{quest_only}");
    for line in quest_only.lines() {
        assert!(
            filtered.lines().any(|l| l == line),
            "{line:?} lost:\n{filtered}"
        );
    }
}

#[test]
fn csv_keeps_its_columns_and_adds_the_filtered_ones_after() {
    let (dir, run, cal) = slew_60s();
    let q = dir.join("quest.csv");
    let f = dir.join("filter.csv");
    attitude(
        run,
        cal,
        &["--estimator", "quest", "-o", q.to_str().unwrap()],
    );
    attitude(run, cal, &["-o", f.to_str().unwrap()]);
    let q = std::fs::read_to_string(&q).unwrap();
    let f = std::fs::read_to_string(&f).unwrap();
    let (qh, fh) = (q.lines().next().unwrap(), f.lines().next().unwrap());
    assert_eq!(qh, QUEST_COLUMNS);
    let added: Vec<&str> = fh.strip_prefix(QUEST_COLUMNS).unwrap().split(',').collect();
    assert_eq!(added[0], "", "{fh}");
    assert!(added[1..].iter().all(|c| c.starts_with("filt_")), "{fh}");
    for c in [
        "filt_heading_deg",
        "filt_qw",
        "filt_mag_rejected",
        "filt_err_heading_deg",
    ] {
        assert!(added.contains(&c), "{c} missing: {fh}");
    }
    let (qr, fr): (Vec<&str>, Vec<&str>) = (q.lines().collect(), f.lines().collect());
    assert_eq!(qr.len(), fr.len());
    assert!(qr.len() > 1000);
    let n = QUEST_COLUMNS.split(',').count();
    for (a, b) in qr.iter().zip(&fr).skip(1) {
        let cells: Vec<&str> = b.split(',').collect();
        assert_eq!(cells.len(), n + added.len() - 1, "{b}");
        assert_eq!(cells[..n].join(","), *a);
    }
}

#[test]
fn run_copy_has_the_filtered_attitude_and_tf_follows_it() {
    let (dir, run, cal) = slew_60s();
    let out = dir.join("with-attitude.mcap");
    attitude(run, cal, &["-o", out.to_str().unwrap()]);
    // In file order: once the filter has an attitude, every ned → body transform is the
    // filtered attitude just written (the calibrated one drove /tf until then).
    let mut filtered = 0usize;
    let mut calibrated = 0usize;
    let mut last_filtered: Option<(i64, [f64; 4])> = None;
    let mut followed = 0usize;
    for m in RunReader::open(&out).unwrap() {
        match m.unwrap() {
            RunMessage::Attitude {
                kind,
                log_time_ns,
                msg,
            } => match kind {
                AttitudeKind::Filtered => {
                    filtered += 1;
                    last_filtered = Some((log_time_ns, msg.quaternion_wxyz));
                }
                AttitudeKind::Calibrated => calibrated += 1,
                AttitudeKind::Uncalibrated => {}
            },
            RunMessage::Transform {
                log_time_ns,
                transform: x,
            } if x.child_frame_id == "body" => {
                let Some((t, q)) = last_filtered else {
                    continue;
                };
                assert_eq!(t, log_time_ns, "/tf without a filtered attitude");
                let r = &x.rotation;
                assert_eq!(
                    [r.w, r.x, r.y, r.z],
                    q,
                    "/tf at {t} is not the filtered attitude"
                );
                followed += 1;
            }
            _ => {}
        }
    }
    assert!(filtered > 700 && filtered <= calibrated, "{filtered}");
    assert_eq!(followed, filtered);
    // `adsim info` lists the channel with one message per filtered epoch.
    let info = Adsim::new(["info".as_ref(), out.as_os_str()]).ok();
    let line = info
        .lines()
        .find(|l| l.starts_with("/attitude/filtered "))
        .unwrap_or_else(|| panic!("{info}"));
    let cols: Vec<&str> = line.split_whitespace().collect();
    assert_eq!(cols[1], "adsim.Attitude");
    assert_eq!(cols[2], filtered.to_string());
}

#[test]
fn a_corrupt_run_is_an_error_not_fewer_epochs() {
    let (dir, run, cal) = slew_60s();
    let bytes = std::fs::read(run).unwrap();
    // A record in the first third overwritten: reading cannot go past it.
    let mut bad = bytes.clone();
    let at = bytes.len() / 3;
    for b in &mut bad[at..at + 4096] {
        *b ^= 0x5a;
    }
    let corrupt = dir.join("corrupt.mcap");
    std::fs::write(&corrupt, &bad).unwrap();
    let err = Adsim::new([
        "attitude".as_ref(),
        corrupt.as_os_str(),
        "--cal".as_ref(),
        cal.as_os_str(),
    ])
    .fails(1);
    assert!(err.contains("unreadable after byte"), "{err}");
    assert!(err.contains("silently missing"), "{err}");
    // A run cut at its end (a killed logger) is read up to the cut, and says so.
    let cut = dir.join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() - 20_000]).unwrap();
    let out = Adsim::new([
        "attitude".as_ref(),
        cut.as_os_str(),
        "--cal".as_ref(),
        cal.as_os_str(),
    ])
    .output();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    assert!(
        stderr.contains("using the messages before the cut"),
        "{stderr}"
    );
    // Without a calibration the filter is not run by default, and asking for it is an error.
    let plain = Adsim::new(["attitude".as_ref(), run.as_os_str()]).ok();
    assert!(!plain.contains("filtered"), "{plain}");
    let err = Adsim::new([
        "attitude".as_ref(),
        run.as_os_str(),
        "--estimator".as_ref(),
        "filter".as_ref(),
    ])
    .fails(1);
    assert!(
        err.contains("needs a calibration") && err.contains("--cal"),
        "{err}"
    );
}

/// The run at `run` written again to `out`, each message passed through `change` (which may
/// drop it by giving `None`), and the `/truth/attitude` messages it keeps written after all
/// the others when `truth_last`.
fn rewritten(
    run: &Path,
    out: &Path,
    truth_last: bool,
    change: impl Fn(RunMessage) -> Option<RunMessage>,
) {
    use adsim_io::run::RunWriter;
    let mut w = RunWriter::create(out).unwrap();
    for m in RunReader::metadata(run).unwrap() {
        w.put_metadata(&m.name, &m.entries).unwrap();
    }
    let mut truth = Vec::new();
    for m in RunReader::open(run).unwrap() {
        let Some(m) = change(m.unwrap()) else {
            continue;
        };
        match m {
            RunMessage::Mag { log_time_ns, msg } => w.write_mag(log_time_ns, &msg).unwrap(),
            RunMessage::Imu { log_time_ns, msg } => w.write_imu(log_time_ns, &msg).unwrap(),
            RunMessage::Fix {
                log_time_ns,
                publish_time_ns,
                fix,
            } => w.write_fix(log_time_ns, publish_time_ns, &fix).unwrap(),
            RunMessage::Truth {
                topic_suffix,
                log_time_ns,
                value,
            } if topic_suffix == "attitude" && truth_last => truth.push((log_time_ns, value)),
            RunMessage::Truth {
                topic_suffix,
                log_time_ns,
                value,
            } => w
                .write_truth_json(&topic_suffix, log_time_ns, &value)
                .unwrap(),
            _ => {}
        }
    }
    for (t, v) in truth {
        w.write_truth_json("attitude", t, &v).unwrap();
    }
    w.finish().unwrap();
}

/// `attitude_summary_of_run` (what `adsim attitude` runs: the epochs streamed, not kept) gives
/// the report and the CSV bytes of `attitude_of_run` + `write_csv`, for every estimator; and
/// where what it assumed at the first epoch turns out wrong at the end (the truth written after
/// the epochs it belongs to; a calibrated run without rates, whose estimator is then QUEST) it
/// reads the run again the collecting way, with the same result.
#[test]
fn the_streamed_report_and_csv_are_the_collected_ones() {
    use adsim_io::calfile::CalFile;
    use adsim_io::engine::attitude::{
        AttitudeJob, Estimator, attitude_of_run, attitude_summary_of_run, write_csv,
    };
    use adsim_io::pipeline::PipelineConfig;
    let (dir, run, cal) = slew_60s();
    let cal = CalFile::load(cal).unwrap();
    let late_truth = dir.join("late_truth.mcap");
    rewritten(run, &late_truth, true, Some);
    let no_rates = dir.join("no_rates.mcap");
    rewritten(run, &no_rates, false, |m| match m {
        RunMessage::Imu {
            log_time_ns,
            mut msg,
        } => {
            msg.rate_rps = [0.0; 3];
            Some(RunMessage::Imu { log_time_ns, msg })
        }
        m => Some(m),
    });
    let cases: [(&Path, Option<Estimator>, bool, bool); 8] = [
        (run, None, true, true),
        (run, Some(Estimator::Quest), true, true),
        (run, Some(Estimator::Filter), true, true),
        (run, Some(Estimator::Smoother), true, false),
        (run, None, false, true),
        (&late_truth, None, true, false),
        (&late_truth, Some(Estimator::Quest), false, false),
        (&no_rates, None, true, false),
    ];
    for (k, (path, estimator, calibrated, streamed)) in cases.into_iter().enumerate() {
        let job = AttitudeJob {
            pipeline: PipelineConfig {
                calibration: calibrated.then(|| cal.clone()),
                ..PipelineConfig::default()
            },
            estimator,
            ..AttitudeJob::default()
        };
        let collected = attitude_of_run(path, &job).unwrap();
        let a = dir.join(format!("collected_{k}.csv"));
        write_csv(&collected, &a).unwrap();
        let b = dir.join(format!("streamed_{k}.csv"));
        let summary = attitude_summary_of_run(path, &job, Some(&b)).unwrap();
        let case = format!(
            "case {k}: {} {estimator:?} calibrated {calibrated}",
            path.display()
        );
        assert_eq!(summary.streamed, streamed, "{case}");
        assert!(
            std::fs::read(&a).unwrap() == std::fs::read(&b).unwrap(),
            "{case}: the CSVs differ"
        );
        // Debug text: NaN (a NEES without epochs) is equal to itself there.
        let expected = adsim_io::engine::attitude::AttitudeSummary {
            streamed,
            ..collected.summary()
        };
        assert_eq!(format!("{summary:?}"), format!("{expected:?}"), "{case}");
        // Nothing is left beside the output.
        let left: Vec<_> = std::fs::read_dir(dir)
            .unwrap()
            .filter_map(|e| e.ok())
            .filter(|e| e.file_name().to_string_lossy().ends_with(".partial"))
            .collect();
        assert!(left.is_empty(), "{case}: {left:?}");
    }
    // An error leaves the output as it was (the CSV is renamed over it only at the end).
    let keep = dir.join("kept.csv");
    std::fs::write(&keep, b"before\n").unwrap();
    let job = AttitudeJob {
        estimator: Some(Estimator::Filter),
        ..AttitudeJob::default()
    };
    let err = attitude_summary_of_run(&no_rates, &job, Some(&keep)).unwrap_err();
    assert!(err.to_string().contains("calibration"), "{err}");
    let job = AttitudeJob {
        pipeline: PipelineConfig {
            calibration: Some(cal.clone()),
            ..PipelineConfig::default()
        },
        estimator: Some(Estimator::Filter),
        ..AttitudeJob::default()
    };
    let err = attitude_summary_of_run(&no_rates, &job, Some(&keep)).unwrap_err();
    assert!(err.to_string().contains("no angular rates"), "{err}");
    assert_eq!(std::fs::read(&keep).unwrap(), b"before\n");
}
