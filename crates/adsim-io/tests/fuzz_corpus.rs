//! Replays the committed fuzz seed corpus (fuzz/corpus/<target>/) through the same checks the
//! fuzz targets run, on stable Rust (CI has no nightly). A long campaign: see the README.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::PathBuf;

use adsim_io::testing::{Violation, check_hmr2300_stream, check_xbow_stream};

fn replay(target: &str, check: fn(&[u8]) -> Result<u64, Violation>) -> (usize, u64) {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../fuzz/corpus")
        .join(target);
    let mut files = 0;
    let mut frames = 0;
    for entry in std::fs::read_dir(&dir).unwrap_or_else(|e| panic!("{dir:?}: {e}")) {
        let path = entry.unwrap().path();
        let data = std::fs::read(&path).unwrap();
        match check(&data) {
            Ok(n) => frames += n,
            Err(v) => panic!("{}: {v}", path.display()),
        }
        files += 1;
    }
    (files, frames)
}

#[test]
fn hmr2300_corpus() {
    let (files, frames) = replay("hmr2300", check_hmr2300_stream);
    assert!(files >= 9, "seed corpus missing: {files} files");
    // Each seed adds 8 known frames; the seeds themselves hold more.
    assert!(frames > 8 * files as u64, "{frames}");
}

#[test]
fn xbow_corpus() {
    let (files, frames) = replay("xbow", check_xbow_stream);
    assert!(files >= 8, "seed corpus missing: {files} files");
    assert!(frames > 3 * files as u64, "{frames}");
}

#[test]
fn the_checks_catch_a_broken_stream() {
    // Sanity of the harness itself: empty input still has to decode the recovery frames
    // (the HMR2300's eight and its ASCII lead-in line).
    assert_eq!(check_hmr2300_stream(&[]), Ok(9));
    assert_eq!(check_xbow_stream(&[]), Ok(5));
}

/// The corpora of the targets in `adsim_io::fuzzing`: every committed input (seeds and the
/// named regression inputs of findings, `regress-*`) must pass.
fn replay_fn(target: &str, check: fn(&[u8])) -> usize {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../fuzz/corpus")
        .join(target);
    let mut files = 0;
    for entry in std::fs::read_dir(&dir).unwrap_or_else(|e| panic!("{dir:?}: {e}")) {
        let path = entry.unwrap().path();
        let data = std::fs::read(&path).unwrap();
        let run = std::panic::catch_unwind(|| check(&data));
        assert!(run.is_ok(), "{}: the target's check failed", path.display());
        files += 1;
    }
    assert!(files > 0, "{target}: empty corpus");
    files
}

#[test]
fn std_target_corpora() {
    use adsim_io::fuzzing;
    // (corpus directory, the target's check)
    type Target = (&'static str, fn(&[u8]));
    let targets: [Target; 10] = [
        ("z12_line", fuzzing::z12_line),
        ("fix_tracker", fuzzing::fix_tracker),
        ("align", fuzzing::align),
        ("run_reader", fuzzing::run_reader),
        ("mcap_writer", |d| {
            let _ = fuzzing::mcap_writer(d);
        }),
        ("calfile", fuzzing::calfile),
        ("calib", fuzzing::calib),
        ("gyro_accel", |d| {
            let _ = fuzzing::gyro_accel(d);
        }),
        ("quest", fuzzing::quest),
        ("filter", |d| {
            let _ = fuzzing::filter(d);
        }),
    ];
    for (name, check) in targets {
        eprintln!("{name}: {} inputs", replay_fn(name, check));
    }
}

#[test]
fn the_filter_seeds_reach_the_initialised_filter() {
    // Else the filter target would only ever check the uninitialised filter.
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../fuzz/corpus/filter");
    for name in ["seed-still-ref", "seed-still-noref", "seed-turn-gap"] {
        let data = std::fs::read(dir.join(name)).unwrap();
        let rows = adsim_io::fuzzing::filter(&data);
        assert!(
            rows > 20,
            "{name}: the filter was initialised at {rows} rows"
        );
    }
}

#[test]
fn the_writer_seed_writes_a_run_of_chunks() {
    // Else the mcap_writer target would only ever compare empty files.
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../fuzz/corpus/mcap_writer");
    let data = std::fs::read(dir.join("seed-run")).unwrap();
    let messages = adsim_io::fuzzing::mcap_writer(&data);
    // Four seconds of six magnetometer and two IMU messages, and one message past the chunk size.
    assert_eq!(messages, 4 * 8 + 1);
}

#[test]
fn the_gyro_accel_seed_turns() {
    // Else the gyro_accel target would only ever see runs without a turn.
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../fuzz/corpus/gyro_accel");
    let data = std::fs::read(dir.join("seed-half-turn")).unwrap();
    assert!(adsim_io::fuzzing::gyro_accel(&data) >= 1);
}
