//! Progress on stderr for long work (`indicatif`): a bar for each run file read, wherever the
//! reading happens (calibration, attitude replay, report, export, info: through the process-wide
//! observer of [`RunReader`]), and [`Counter`] for other counted work (import).
//!
//! Drawn only when stderr is a terminal and `--quiet` is not given, and only for work still
//! going after [`SHOW_AFTER`] (a quick command shows nothing; the environment variable
//! `ADSIM_PROGRESS_AFTER_MS` sets another delay, 0 for at once); otherwise nothing at all is
//! written. Results go to stdout, so a bar never mixes with them.

use std::io::IsTerminal;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, PoisonError};
use std::time::{Duration, Instant};

use adsim_io::run::{ReadProgress, RunReader};
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};

/// Work shorter than this shows no bar.
pub const SHOW_AFTER: Duration = Duration::from_millis(300);

static ENABLED: AtomicBool = AtomicBool::new(false);

/// The delay before a bar shows, ms (`ADSIM_PROGRESS_AFTER_MS`, else [`SHOW_AFTER`]).
static SHOW_AFTER_MS: AtomicU64 = AtomicU64::new(300);

fn show_after() -> Duration {
    Duration::from_millis(SHOW_AFTER_MS.load(Ordering::Relaxed))
}

/// The bar of the run file being read: reader id, when it started, the bar once shown.
static READING: Mutex<Option<(u64, Instant, Option<ProgressBar>)>> = Mutex::new(None);

/// Whether progress is shown: stderr is a terminal and `--quiet` was not given.
pub fn enabled() -> bool {
    ENABLED.load(Ordering::Relaxed)
}

/// Turns progress on for this process if stderr is a terminal and not `quiet`. Bars end when
/// the returned guard is dropped (at the end of `main`).
pub fn install(quiet: bool) -> Guard {
    let on = !quiet && std::io::stderr().is_terminal();
    ENABLED.store(on, Ordering::Relaxed);
    let after = std::env::var("ADSIM_PROGRESS_AFTER_MS")
        .ok()
        .and_then(|v| v.trim().parse::<u64>().ok());
    SHOW_AFTER_MS.store(
        after.unwrap_or(SHOW_AFTER.as_millis() as u64),
        Ordering::Relaxed,
    );
    if on {
        RunReader::set_progress_observer(Some(Arc::new(on_read)));
    }
    Guard { installed: on }
}

/// Ends the bars and removes the observer when dropped.
pub struct Guard {
    installed: bool,
}

impl Drop for Guard {
    fn drop(&mut self) {
        if self.installed {
            RunReader::set_progress_observer(None);
            let mut reading = READING.lock().unwrap_or_else(PoisonError::into_inner);
            if let Some((_, _, Some(bar))) = reading.take() {
                bar.finish_and_clear();
            }
        }
    }
}

fn style(template: &str) -> ProgressStyle {
    ProgressStyle::with_template(template)
        .unwrap_or_else(|_| ProgressStyle::default_bar())
        .progress_chars("=> ")
}

fn on_read(p: &ReadProgress<'_>) {
    let mut reading = READING.lock().unwrap_or_else(PoisonError::into_inner);
    match reading.as_ref() {
        // An earlier reader still reporting while a newer one reads: the newer one has the bar.
        Some((id, _, _)) if p.reader_id < *id => return,
        Some((id, _, _)) if p.reader_id == *id => {}
        _ => {
            if let Some((_, _, Some(bar))) = reading.take() {
                bar.finish_and_clear();
            }
            *reading = Some((p.reader_id, Instant::now(), None));
        }
    }
    let Some((_, started, bar)) = reading.as_mut() else {
        return;
    };
    if p.finished {
        if let Some(bar) = bar.take() {
            bar.finish_and_clear();
        }
        *reading = None;
        return;
    }
    if bar.is_none() && started.elapsed() >= show_after() {
        let name = p
            .path
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_else(|| p.path.display().to_string());
        let b = ProgressBar::with_draw_target(Some(p.file_len), ProgressDrawTarget::stderr())
            .with_style(style(
                "{prefix} [{bar:30}] {binary_bytes}/{binary_total_bytes} {percent:>3}% eta {eta}",
            ))
            .with_prefix(format!("reading {name}"));
        *bar = Some(b);
    }
    if let Some(bar) = bar {
        bar.set_position(p.bytes_read);
    }
}

/// A bar over `total` steps of other work, shown like the read bars (terminal, not quiet,
/// after [`SHOW_AFTER`]); ends when dropped.
pub struct Counter {
    bar: Option<ProgressBar>,
    label: String,
    total: u64,
    started: Instant,
    done: u64,
}

impl Counter {
    /// A counter for `total` steps of `label` (`importing run.mcap`).
    pub fn new(label: impl Into<String>, total: u64) -> Counter {
        Counter {
            bar: None,
            label: label.into(),
            total,
            started: Instant::now(),
            done: 0,
        }
    }

    /// One more step done.
    pub fn inc(&mut self) {
        self.done += 1;
        if !enabled() {
            return;
        }
        if self.bar.is_none() && self.started.elapsed() >= show_after() {
            let b = ProgressBar::with_draw_target(Some(self.total), ProgressDrawTarget::stderr())
                .with_style(style(
                    "{prefix} [{bar:30}] {pos}/{len} {percent:>3}% eta {eta}",
                ))
                .with_prefix(self.label.clone());
            self.bar = Some(b);
        }
        if let Some(b) = &self.bar {
            b.set_position(self.done);
        }
    }
}

impl Drop for Counter {
    fn drop(&mut self) {
        if let Some(b) = self.bar.take() {
            b.finish_and_clear();
        }
    }
}
