//! The command line itself.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use crate::util::Adsim;

#[test]
fn unknown_subcommand_is_a_usage_error() {
    let err = Adsim::new(["no-such-command"]).fails(2);
    assert!(err.contains("no-such-command"), "{err}");
}

#[test]
fn version_prints_the_crate_version() {
    let out = Adsim::new(["--version"]).ok();
    assert!(out.contains(env!("CARGO_PKG_VERSION")), "{out}");
}

/// Each cause once: the library errors show their source and also return it, which anyhow's
/// `{:#}` printed twice or three times (`x.mcap: No such file…: x.mcap: No such file…: No such
/// file…`).
#[test]
fn an_error_says_each_cause_once() {
    let dir = crate::util::test_dir("cli_error_once");
    let missing = dir.join("no-such-dir").join("x.mcap");
    let missing = missing.to_str().unwrap();
    for args in [
        vec!["simulate", "--duration", "5", "-o", missing],
        vec!["info", missing],
        vec!["attitude", missing],
        vec!["export", missing, "--topic", "/imu"],
        vec!["decode", "--device", "hmr2300", missing],
    ] {
        let err = Adsim::new(&args).fails(1);
        let line = err
            .lines()
            .find(|l| l.starts_with("adsim: error:"))
            .unwrap_or_else(|| panic!("{args:?}: no error line in {err}"));
        assert_eq!(
            line.matches("No such file or directory").count(),
            1,
            "{args:?}: {line}"
        );
        assert_eq!(line.matches(missing).count(), 1, "{args:?}: {line}");
    }
}

/// `--reference-sigma-nt X` is one σ on every axis, the same as `--reference-sigma-ned-nt
/// X,X,X`; not given, the reference σ is the per-axis 87/73/114 nT, whose east component is
/// what heading sees: a smaller heading σ than the isotropic 92.9 nT. Both given, or a σ that
/// is not a number ≥ 0, is a usage error.
#[test]
fn the_reference_sigma_is_per_axis_unless_one_sigma_is_given() {
    let dir = crate::util::test_dir("cli_reference_sigma");
    let run = dir.join("table.mcap");
    let cal = dir.join("cal.json");
    let (run, cal) = (run.to_str().unwrap(), cal.to_str().unwrap());
    Adsim::new([
        "simulate",
        "-q",
        "--scenario",
        "table",
        "--seed",
        "105",
        "--duration",
        "60",
        "-o",
        run,
    ])
    .ok();
    Adsim::new(["calibrate", "-q", run, "-o", cal]).ok();
    let mean_sigma = |extra: &[&str]| -> Vec<f64> {
        let mut args = vec!["attitude", run, "--cal", cal, "--estimator", "quest"];
        args.extend_from_slice(extra);
        let out = Adsim::new(&args).ok();
        let line = out
            .lines()
            .find(|l| {
                // the mean σ row (`calibrated 0.362 0.349 …`), not the error table's
                let mut w = l.split_whitespace();
                w.next() == Some("calibrated") && w.next().is_some_and(|v| v.parse::<f64>().is_ok())
            })
            .unwrap_or_else(|| panic!("no calibrated mean σ in\n{out}"));
        line.split_whitespace()
            .skip(1)
            .take(3)
            .map(|v| v.parse().unwrap())
            .collect()
    };
    let default = mean_sigma(&[]);
    let iso = mean_sigma(&["--reference-sigma-nt", "92.9"]);
    let iso_ned = mean_sigma(&["--reference-sigma-ned-nt", "92.9,92.9,92.9"]);
    let per_axis = mean_sigma(&["--reference-sigma-ned-nt", "87,73,114"]);
    assert_eq!(iso, iso_ned);
    assert_eq!(default, per_axis);
    assert!(default[2] < iso[2], "heading σ {default:?} against {iso:?}");
    let both = Adsim::new([
        "attitude",
        run,
        "--reference-sigma-nt",
        "92.9",
        "--reference-sigma-ned-nt",
        "1,2,3",
    ])
    .fails(2);
    assert!(both.contains("cannot be used with"), "{both}");
    for bad in ["1,2", "1,x,3", "1,-2,3"] {
        let err = Adsim::new(["attitude", run, "--reference-sigma-ned-nt", bad]).fails(2);
        assert!(err.contains("--reference-sigma-ned-nt"), "{bad}: {err}");
    }
}
