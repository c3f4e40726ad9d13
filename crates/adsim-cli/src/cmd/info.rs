//! `adsim info run.mcap`: what a run holds — channels with message counts and rates, duration,
//! gaps (silences longer than a channel's sample period plus the host's receive jitter; `/log`
//! and the bytes sent to the devices have no period and show `-`), decode errors (from `/log`)
//! and whether the file was cut.

use std::collections::BTreeMap;
use std::io::Write;
use std::path::PathBuf;

use adsim_io::run::{Device, RawMessage, RunMessage, RunReader, topic};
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
    #[arg(long, default_value_t = 0.1)]
    pub receive_jitter: f64,
}

/// The sample period a channel's silences are judged by, s: its own mean period for sampled
/// channels; the device's sample period for its raw bytes (a burst of reads per sample, as the
/// Z-12's once-a-second sentences, is not a series of gaps); none for `/log` and the bytes sent
/// to the devices (events and commands, with no period).
fn judged_period_s(name: &str, rates: &BTreeMap<&str, f64>) -> Option<f64> {
    if name == topic::LOG || name.ends_with("/tx") {
        return None;
    }
    let sampled = match Device::ALL.into_iter().find(|d| d.raw_topic() == name) {
        Some(Device::Mag) => topic::MAG,
        Some(Device::Imu) => topic::IMU,
        Some(Device::Gps) => topic::GPS_FIX,
        None => name,
    };
    rates
        .get(sampled)
        .copied()
        .filter(|r| r.is_finite() && *r > 0.0)
        .map(|r| 1.0 / r)
}

#[derive(Default)]
struct ChannelStats {
    schema: String,
    count: u64,
    first_ns: i64,
    last_ns: i64,
    prev_ns: Option<i64>,
    /// All spacings, ns: needed once the mean rate is known (8 bytes per message).
    spacings_ns: Vec<i64>,
    bad: u64,
}

struct Gap {
    at_ns: i64,
    length_ns: i64,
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
    let mut reader =
        RunReader::open(path).with_context(|| format!("opening run {}", path.display()))?;
    let mut channels: BTreeMap<String, ChannelStats> = BTreeMap::new();
    let mut decode_errors: BTreeMap<(String, String), u64> = BTreeMap::new();
    while let Some(item) = reader.next_raw() {
        let raw = match item {
            Ok(raw) => raw,
            Err(e) => {
                eprintln!("adsim info: {e}");
                continue;
            }
        };
        let c = channels
            .entry(raw.topic.clone())
            .or_insert_with(|| ChannelStats {
                schema: raw.schema_name.clone().unwrap_or_default(),
                first_ns: raw.log_time_ns,
                ..ChannelStats::default()
            });
        c.count += 1;
        if let Some(p) = c.prev_ns {
            c.spacings_ns.push(raw.log_time_ns - p);
        }
        c.prev_ns = Some(raw.log_time_ns);
        c.first_ns = c.first_ns.min(raw.log_time_ns);
        c.last_ns = c.last_ns.max(raw.log_time_ns);
        if raw.topic == topic::LOG {
            count_decode_error(&raw, &mut decode_errors, c);
        }
    }

    let truncated = reader.truncated();
    let start = channels.values().map(|c| c.first_ns).min();
    let end = channels.values().map(|c| c.last_ns).max();
    let rates: BTreeMap<&str, f64> = channels
        .iter()
        .map(|(name, c)| {
            let span_s = (c.last_ns - c.first_ns) as f64 * 1e-9;
            let rate_hz = if c.count > 1 && span_s > 0.0 {
                (c.count - 1) as f64 / span_s
            } else {
                f64::NAN
            };
            (name.as_str(), rate_hz)
        })
        .collect();
    let mut report = Vec::new();
    for (name, c) in &channels {
        let rate_hz = rates.get(name.as_str()).copied().unwrap_or(f64::NAN);
        let mut gaps = Vec::new();
        let limit_s = judged_period_s(name, &rates).map(|p| p + args.receive_jitter);
        if let Some(limit_s) = limit_s {
            let limit_ns = limit_s * 1e9;
            let mut t = c.first_ns;
            for &dt in &c.spacings_ns {
                if dt as f64 > limit_ns {
                    gaps.push(Gap {
                        at_ns: t,
                        length_ns: dt,
                    });
                }
                t += dt;
            }
        }
        report.push((name, c, rate_hz, gaps, limit_s));
    }

    if args.format == Format::Json {
        let chans: Vec<serde_json::Value> = report
            .iter()
            .map(|(name, c, rate, gaps, limit_s)| {
                let mut largest: Vec<&Gap> = gaps.iter().collect();
                largest.sort_by_key(|g| std::cmp::Reverse(g.length_ns));
                serde_json::json!({
                    "topic": name,
                    "schema": c.schema,
                    "messages": c.count,
                    "bad_messages": c.bad,
                    "first_log_time_ns": c.first_ns,
                    "last_log_time_ns": c.last_ns,
                    "rate_hz": rate.is_finite().then_some(*rate),
                    "gaps": gaps.len(),
                    "gap_limit_s": limit_s,
                    "largest_gaps": largest.iter().take(args.max_gaps).map(|g| serde_json::json!({
                        "log_time_ns": g.at_ns, "length_s": g.length_ns as f64 * 1e-9})).collect::<Vec<_>>(),
                })
            })
            .collect();
        let errors: Vec<serde_json::Value> = decode_errors
            .iter()
            .map(|((name, kind), n)| serde_json::json!({"name": name, "kind": kind, "count": n}))
            .collect();
        let out = serde_json::json!({
            "file": path.display().to_string(),
            "bytes": reader.file_len(),
            "messages": reader.messages_read(),
            "start_log_time_ns": start,
            "end_log_time_ns": end,
            "duration_s": start.zip(end).map(|(s, e)| (e - s) as f64 * 1e-9),
            "channels": chans,
            "decode_errors": errors,
            "truncated": truncated,
        });
        return print_json(&out);
    }

    let mut out = std::io::stdout().lock();
    writeln!(
        out,
        "file      {} ({} bytes)",
        path.display(),
        reader.file_len()
    )?;
    writeln!(out, "messages  {}", reader.messages_read())?;
    if let (Some(s), Some(e)) = (start, end) {
        writeln!(out, "start     {} (log time)", iso(s))?;
        writeln!(out, "end       {}", iso(e))?;
        writeln!(out, "duration  {:.3} s", (e - s) as f64 * 1e-9)?;
    }
    writeln!(out)?;
    writeln!(
        out,
        "{:<26} {:<24} {:>9} {:>9} {:>6}",
        "topic", "schema", "messages", "rate_hz", "gaps"
    )?;
    for (name, c, rate, gaps, limit_s) in &report {
        let gaps = match limit_s {
            Some(_) => gaps.len().to_string(),
            None => "-".to_string(),
        };
        let rate = if rate.is_finite() {
            format!("{rate:.2}")
        } else {
            "-".into()
        };
        writeln!(
            out,
            "{:<26} {:<24} {:>9} {:>9} {:>6}",
            name, c.schema, c.count, rate, gaps
        )?;
    }
    let any_gaps = report.iter().any(|r| !r.3.is_empty());
    if any_gaps {
        writeln!(
            out,
            "\ngaps (silences longer than the sample period + {:.3} s receive jitter), largest first:",
            args.receive_jitter
        )?;
        for (name, _, _, gaps, _) in &report {
            let mut largest: Vec<&Gap> = gaps.iter().collect();
            largest.sort_by_key(|g| std::cmp::Reverse(g.length_ns));
            for g in largest.iter().take(args.max_gaps) {
                let at = start.map_or(0.0, |s| (g.at_ns - s) as f64 * 1e-9);
                writeln!(
                    out,
                    "  {name:<24} {:>9.3} s long at +{at:.3} s",
                    g.length_ns as f64 * 1e-9
                )?;
            }
        }
    }
    writeln!(out)?;
    if decode_errors.is_empty() {
        writeln!(out, "decode errors: none in /log")?;
    } else {
        writeln!(out, "decode errors (from /log):")?;
        for ((name, kind), n) in &decode_errors {
            writeln!(out, "  {name:<12} {kind:<12} {n}")?;
        }
    }
    let bad: u64 = channels.values().map(|c| c.bad).sum();
    if bad > 0 {
        writeln!(out, "bad /log messages: {bad}")?;
    }
    match &truncated {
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

fn count_decode_error(
    raw: &RawMessage,
    errors: &mut BTreeMap<(String, String), u64>,
    c: &mut ChannelStats,
) {
    match raw.decode() {
        Ok(RunMessage::Log { name, message, .. }) if name.starts_with("decode/") => {
            let kind = message
                .split_once(':')
                .map_or("other", |(k, _)| k.trim())
                .to_owned();
            *errors.entry((name, kind)).or_default() += 1;
        }
        Ok(_) => {}
        Err(_) => c.bad += 1,
    }
}

/// `2026-12-12T14:15:00.000Z`.
fn iso(t_ns: i64) -> String {
    let (y, mo, d, h, mi, s) = adsim_core::time::civil_from_unix_ns(t_ns);
    format!("{y:04}-{mo:02}-{d:02}T{h:02}:{mi:02}:{s:06.3}Z")
}
