//! Test harness: [`Adsim`] runs the built binary; on failure it prints the command, stdout and
//! stderr, so a red test explains itself.

#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// The project's root (where `data/` is).
pub fn project_root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// A fresh, empty directory for one test, under the target directory.
pub fn test_dir(name: &str) -> PathBuf {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join(name);
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap_or_else(|e| panic!("creating {dir:?}: {e}"));
    dir
}

/// A command line for the `adsim` binary.
pub struct Adsim {
    cmd: Command,
    line: String,
}

impl Adsim {
    /// `adsim ARGS...`
    pub fn new<I, S>(args: I) -> Adsim
    where
        I: IntoIterator<Item = S>,
        S: AsRef<std::ffi::OsStr>,
    {
        let mut cmd = Command::new(env!("CARGO_BIN_EXE_adsim"));
        let mut line = String::from("adsim");
        for a in args {
            line.push(' ');
            line.push_str(&a.as_ref().to_string_lossy());
            cmd.arg(a);
        }
        cmd.current_dir(project_root());
        Adsim { cmd, line }
    }

    /// Runs in `dir`.
    pub fn current_dir(mut self, dir: &Path) -> Adsim {
        self.cmd.current_dir(dir);
        self
    }

    /// Runs it, whatever the outcome.
    pub fn output(mut self) -> Output {
        self.cmd
            .output()
            .unwrap_or_else(|e| panic!("could not run `{}`: {e}", self.line))
    }

    /// Runs it and requires success; returns stdout.
    pub fn ok(self) -> String {
        let line = self.line.clone();
        let out = self.output();
        if !out.status.success() {
            panic!("`{line}` failed ({}):\n{}", out.status, context(&out));
        }
        String::from_utf8_lossy(&out.stdout).into_owned()
    }

    /// Runs it and requires failure with exit code `code`; returns stderr.
    pub fn fails(self, code: i32) -> String {
        let line = self.line.clone();
        let out = self.output();
        if out.status.code() != Some(code) {
            panic!(
                "`{line}` should have exited with {code}, got {}:\n{}",
                out.status,
                context(&out)
            );
        }
        String::from_utf8_lossy(&out.stderr).into_owned()
    }
}

fn context(out: &Output) -> String {
    format!(
        "--- stdout\n{}\n--- stderr\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    )
}
