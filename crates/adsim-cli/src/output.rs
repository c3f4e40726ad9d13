//! Shared output helpers: the `--format` choice (results go to stdout only) and progress on
//! stderr.

use std::io::IsTerminal;
use std::time::{Duration, Instant};

/// How a command prints its result.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum Format {
    /// Aligned `name  value  unit` lines, for people.
    #[default]
    Text,
    /// One JSON object on one line, for programs.
    Json,
}

/// Prints a JSON value as one line on stdout.
pub fn print_json(value: &serde_json::Value) -> anyhow::Result<()> {
    use std::io::Write as _;
    let mut out = std::io::stdout().lock();
    serde_json::to_writer(&mut out, value)?;
    writeln!(out)?;
    Ok(())
}

/// Percent of the file read, on stderr when it is a terminal and the work takes a while.
pub struct Progress {
    label: &'static str,
    total: u64,
    started: Instant,
    last: Instant,
    shown: bool,
    tty: bool,
}

impl Progress {
    /// A bar for `total` bytes of work.
    pub fn new(label: &'static str, total: u64) -> Progress {
        let now = Instant::now();
        Progress {
            label,
            total,
            started: now,
            last: now,
            shown: false,
            tty: std::io::stderr().is_terminal(),
        }
    }

    /// Reports `done` bytes (drawn at most twice a second, after the first second).
    pub fn tick(&mut self, done: u64) {
        if !self.tty || self.last.elapsed() < Duration::from_millis(500) {
            return;
        }
        if self.started.elapsed() < Duration::from_secs(1) {
            return;
        }
        self.last = Instant::now();
        self.shown = true;
        let pct = 100.0 * done as f64 / self.total.max(1) as f64;
        eprint!("\r{}: {pct:5.1} %", self.label);
    }

    /// Ends the line, if anything was drawn.
    pub fn done(&self) {
        if self.shown {
            eprintln!("\r{}: done   ", self.label);
        }
    }
}
