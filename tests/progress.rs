//! Progress bars on stderr: drawn when stderr is a terminal (a pseudo-terminal made by
//! `script`, as a person's shell has), never when it is a pipe or a file, nor with `--quiet`.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::process::Command;

use crate::util::{project_root, test_dir};

fn sample() -> String {
    project_root()
        .join("data/sample-street.mcap")
        .to_string_lossy()
        .into_owned()
}

/// What `adsim ARGS` writes to its terminal (stdout and stderr both on a pty).
fn on_a_terminal(args: &[&str]) -> String {
    let mut line = format!("'{}'", env!("CARGO_BIN_EXE_adsim"));
    for a in args {
        assert!(!a.contains('\''), "{a}");
        line.push_str(&format!(" '{a}'"));
    }
    let out = Command::new("script")
        .args(["-q", "-e", "-c", &line, "/dev/null"])
        // At once: a fast machine reads the sample in less than the usual delay.
        .env("ADSIM_PROGRESS_AFTER_MS", "0")
        .output()
        .expect("script(1) from util-linux runs a command on a pseudo-terminal");
    let text = String::from_utf8_lossy(&out.stdout).into_owned();
    assert!(out.status.success(), "{line}: {}\n{text}", out.status);
    text
}

fn has_bar_output(text: &str) -> bool {
    text.contains('\r') || text.contains('\u{1b}') || text.contains(" eta ")
}

#[test]
fn reading_a_run_shows_a_bar_on_a_terminal_but_not_with_quiet() {
    let shown = on_a_terminal(&["info", &sample()]);
    assert!(
        shown.contains("reading sample-street.mcap") && shown.contains(" eta "),
        "no progress bar on a terminal:\n{shown}"
    );
    assert!(shown.contains("end: complete"), "{shown}");
    let quiet = on_a_terminal(&["--quiet", "info", &sample()]);
    assert!(
        !quiet.contains("reading sample-street.mcap") && !quiet.contains(" eta "),
        "--quiet drew a bar:\n{quiet}"
    );
    // The flag is global: after the subcommand too.
    let quiet = on_a_terminal(&["info", &sample(), "-q"]);
    assert!(!quiet.contains(" eta "), "-q drew a bar:\n{quiet}");
}

#[test]
fn commands_whose_stderr_is_not_a_terminal_write_no_progress() {
    let dir = test_dir("progress_not_a_tty");
    let csv = dir.join("att.csv");
    let cal = dir.join("cal.json");
    let runs: [Vec<String>; 4] = [
        vec!["info".into(), sample()],
        vec![
            "export".into(),
            sample(),
            "--topic".into(),
            "/imu".into(),
            "-o".into(),
            dir.join("imu.csv").to_string_lossy().into_owned(),
        ],
        vec![
            "calibrate".into(),
            sample(),
            "-o".into(),
            cal.to_string_lossy().into_owned(),
        ],
        vec![
            "attitude".into(),
            sample(),
            "-o".into(),
            csv.to_string_lossy().into_owned(),
        ],
    ];
    for args in runs {
        let out = Command::new(env!("CARGO_BIN_EXE_adsim"))
            .args(&args)
            .env("ADSIM_PROGRESS_AFTER_MS", "0")
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            out.status.success(),
            "adsim {args:?}: {}\n{err}",
            out.status
        );
        assert!(
            !has_bar_output(&err) && !err.contains("reading sample-street.mcap"),
            "adsim {args:?} with stderr a pipe wrote progress:\n{err:?}"
        );
    }
    assert!(csv.exists() && cal.exists());
}
