//! `adsim info run.mcap`: what a run holds — channels with message counts and rates, duration,
//! gaps, decode errors (from `/log`) and whether the file was cut. The summary is the library's
//! run job ([`adsim_io::engine::info`]); this prints it.

use std::io::Write;
use std::path::PathBuf;

use adsim_io::engine::info::{DEFAULT_RECEIVE_JITTER_S, InfoOptions, summarize_with};
use anyhow::Context;

use crate::output::{Format, print_json};

/// Arguments of `adsim info`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The run file (.mcap).
    pub run: PathBuf,
    /// Output format.
    #[arg(long, value_enum, default_value_t = Format::Text)]
    pub format: Format,
    /// Gaps listed per channel (the largest first).
    #[arg(long, default_value_t = 5)]
    pub max_gaps: usize,
    /// Host receive jitter, seconds: a silence longer than a channel's sample period plus this
    /// is a gap. Reads are late by a USB adapter's latency timer (16 ms) plus scheduling, and
    /// now and then a stall of tens of ms; a busy board may need more.
    #[arg(long, default_value_t = DEFAULT_RECEIVE_JITTER_S)]
    pub receive_jitter: f64,
}

/// Prints the report.
pub fn run(args: Args) -> anyhow::Result<()> {
    let path = &args.run;
    if !(args.receive_jitter.is_finite() && args.receive_jitter >= 0.0) {
        anyhow::bail!(
            "--receive-jitter must be a non-negative number of seconds, got {}",
            args.receive_jitter
        );
    }
    let options = InfoOptions {
        receive_jitter_s: args.receive_jitter,
    };
    // Progress comes from the run reader's observer (crate::progress), as for every command.
    let s = summarize_with(path, &options, &mut |_, _| {})
        .with_context(|| format!("opening run {}", path.display()))?;
    for e in &s.read_errors {
        eprintln!("adsim info: {e}");
    }
    if args.format == Format::Json {
        return print_json(&s.to_json(args.max_gaps));
    }

    let mut out = std::io::stdout().lock();
    writeln!(out, "file      {} ({} bytes)", path.display(), s.bytes)?;
    writeln!(out, "messages  {}", s.messages)?;
    let start = s.start_log_time_ns;
    if let (Some(st), Some(e)) = (start, s.end_log_time_ns) {
        writeln!(out, "start     {} (log time)", iso(st))?;
        writeln!(out, "end       {}", iso(e))?;
        writeln!(out, "duration  {:.3} s", (e - st) as f64 * 1e-9)?;
    }
    writeln!(out)?;
    writeln!(
        out,
        "{:<26} {:<24} {:>9} {:>9} {:>6}",
        "topic", "schema", "messages", "rate_hz", "gaps"
    )?;
    for c in &s.channels {
        let gaps = match c.gap_limit_s {
            Some(_) => c.gaps.len().to_string(),
            None => "-".to_string(),
        };
        let rate = c.rate_hz.map_or_else(|| "-".into(), |r| format!("{r:.2}"));
        writeln!(
            out,
            "{:<26} {:<24} {:>9} {:>9} {:>6}",
            c.topic, c.schema, c.messages, rate, gaps
        )?;
    }
    if s.channels.iter().any(|c| !c.gaps.is_empty()) {
        writeln!(
            out,
            "\ngaps (silences longer than the sample period + {:.3} s receive jitter), largest first:",
            s.receive_jitter_s
        )?;
        for c in &s.channels {
            for g in c.largest_gaps().iter().take(args.max_gaps) {
                let at = start.map_or(0.0, |st| (g.at_ns - st) as f64 * 1e-9);
                writeln!(
                    out,
                    "  {:<24} {:>9.3} s long at +{at:.3} s",
                    c.topic,
                    g.length_ns as f64 * 1e-9
                )?;
            }
        }
    }
    writeln!(out)?;
    if s.decode_errors.is_empty() {
        writeln!(out, "decode errors: none in /log")?;
    } else {
        writeln!(out, "decode errors (from /log):")?;
        for e in &s.decode_errors {
            writeln!(out, "  {:<12} {:<12} {}", e.name, e.kind, e.count)?;
        }
    }
    let bad: u64 = s.channels.iter().map(|c| c.bad_messages).sum();
    if bad > 0 {
        writeln!(out, "bad /log messages: {bad}")?;
    }
    match &s.truncated {
        None => writeln!(out, "end: complete (the file ends cleanly)")?,
        Some(why) => {
            writeln!(out, "end: TRUNCATED: {why}")?;
            writeln!(
                out,
                "hint: `adsim recover {} -o fixed.mcap` rebuilds a complete, indexed file",
                path.display()
            )?;
        }
    }
    Ok(())
}

/// `2026-12-12T14:15:00.000Z`.
fn iso(t_ns: i64) -> String {
    let (y, mo, d, h, mi, s) = adsim_core::time::civil_from_unix_ns(t_ns);
    format!("{y:04}-{mo:02}-{d:02}T{h:02}:{mi:02}:{s:06.3}Z")
}
