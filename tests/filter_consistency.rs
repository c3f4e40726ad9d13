//! The gyro-aided filter's σ on calibrated runs, by Monte Carlo over seeds and scenarios:
//! simulate → calibrate → `adsim attitude --estimator filter`, each run's mean NEES of the
//! filtered attitude against the truth.
//!
//! A calibration's error is the same in every sample, so within a run the filter's error is
//! dominated by one draw of it: each run's time-mean NEES is about one χ²₃ draw, and the mean
//! over `M` runs is inside `χ²₃ₘ(0.005)/M … χ²₃ₘ(0.995)/M` when the σ is honest. Before the
//! filter carried the calibration's error as consider states it averaged it as white noise, and
//! this mean was 50–80.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use crate::util::{Adsim, test_dir};

// The reference field's σ is adsim's default (`IGRF_GROUND_RESIDUAL_68_NT`, 87/73/114 nT per
// N/E/D axis; before it, the isotropic `IGRF_LOCAL_SIGMA_NT`, 92.9 nT): the simulator draws its
// field anomaly from the site distribution that σ describes (IGRF against ground observatories,
// the same σ per axis at any point, the ripple along the path included; `sim::truth`), so the
// test tells the filter nothing the user's default does not.
// Before the simulator drew from it (a uniform 100–270 nT magnitude in a random direction plus
// a fixed-phase ripple, 112.5 nT per axis) this test passed 112.5 nT explicitly.

/// The χ²ₖ quantile for the standard normal quantile `z` (Wilson–Hilferty; within 0.1 % for
/// the k ≥ 30 used here).
fn chi2_quantile(k: f64, z: f64) -> f64 {
    let a = 2.0 / (9.0 * k);
    k * (1.0 - a + z * a.sqrt()).powi(3)
}

/// The filtered attitude's NEES mean in `adsim attitude`'s error table.
fn filtered_nees(out: &str) -> f64 {
    let lines: Vec<&str> = out.lines().collect();
    let at = lines
        .iter()
        .position(|l| l.trim_start().starts_with("filtered") && l.contains("roll"))
        .unwrap_or_else(|| panic!("no filtered rows in\n{out}"));
    let l = lines[at + 3];
    let w: Vec<&str> = l.split_whitespace().collect();
    let i = w.iter().position(|x| *x == "mean").unwrap();
    w[i + 1].parse().unwrap()
}

#[test]
fn filter_sigma_covers_the_error_on_calibrated_runs() {
    let dir = test_dir("filter_consistency");
    let mut per_run = Vec::new();
    let mut skipped = Vec::new();
    for scenario in ["table", "street", "table-slew"] {
        for seed in 1..=6u64 {
            let run = dir.join(format!("{scenario}-{seed}.mcap"));
            let cal = dir.join(format!("{scenario}-{seed}.json"));
            let (run_s, cal_s) = (run.to_str().unwrap(), cal.to_str().unwrap());
            let seed_s = seed.to_string();
            Adsim::new([
                "simulate",
                "-q",
                "--scenario",
                scenario,
                "--seed",
                &seed_s,
                "--duration",
                "120",
                "-o",
                run_s,
            ])
            .ok();
            // a calibration the solver refuses (too little geometry in 120 s) is not a
            // calibrated run
            let c = Adsim::new(["calibrate", "-q", run_s, "-o", cal_s]).output();
            if !c.status.success() {
                skipped.push(format!("{scenario} {seed}: no calibration"));
                continue;
            }
            let out = Adsim::new([
                "attitude",
                "-q",
                run_s,
                "--cal",
                cal_s,
                "--estimator",
                "filter",
            ])
            .ok();
            // without an accelerometer calibration roll and pitch are as uncalibrated: not
            // the case this test is about (the σ then has no term for the raw bias)
            if out.contains("no accelerometer calibration") {
                skipped.push(format!("{scenario} {seed}: no accelerometer calibration"));
                continue;
            }
            let nees = filtered_nees(&out);
            eprintln!("{scenario} seed {seed}: filtered NEES {nees:.2}");
            per_run.push(nees);
        }
    }
    eprintln!("skipped: {skipped:?}");
    let m = per_run.len();
    assert!(m >= 10, "only {m} calibrated runs: {skipped:?}");
    let mean = per_run.iter().sum::<f64>() / m as f64;
    let k = 3.0 * m as f64;
    let band = (
        chi2_quantile(k, -2.5758) / m as f64,
        chi2_quantile(k, 2.5758) / m as f64,
    );
    eprintln!("mean NEES {mean:.2} over {m} runs, 99 % band {band:.2?}");
    assert!(
        mean > band.0 && mean < band.1,
        "mean NEES {mean} outside {band:?}: {per_run:?}"
    );
}
