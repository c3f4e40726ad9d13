//! The Ashtech Z-12 path of `adsim decode --device z12` (called by `decode`): a raw capture →
//! one row per fix (CSV or JSON lines), and the counts for the summary on stderr (sentences by
//! type, fixes usable; `decode` adds bytes dropped and errors by kind).

use std::collections::BTreeMap;
use std::io::Write;

use adsim_io::decode::{DecodeStats, Decoder, ProtocolError};
use adsim_io::z12::fix::civil_from_days;
use adsim_io::z12::{FixTracker, GpsFix, Sentence, Z12Decoder, Z12Error};

/// The CSV header (the columns, then the NED velocity).
pub const CSV_HEADER: &str = "time_utc,lat_deg,lon_deg,height_m,pdop,hdop,vdop,satellites,usable,vel_n_mps,vel_e_mps,vel_d_mps";

/// What one decode did, for the summary.
#[derive(Debug, Default)]
pub struct Summary {
    /// Decoder accounting.
    pub stats: DecodeStats,
    /// Sentences by type name.
    pub sentences: BTreeMap<String, u64>,
    /// Fixes written.
    pub fixes: u64,
    /// Of which usable.
    pub usable: u64,
}

/// `2007-12-23T19:32:21.00Z`, or the time of day alone (`19:32:21.00`) when no date was sent.
pub fn time_utc(fix: &GpsFix) -> String {
    let (date, ms) = match (fix.time_unix_ns, fix.time_of_day_ms) {
        (Some(ns), _) => {
            let ms = ns.div_euclid(1_000_000);
            (
                Some(civil_from_days(ms.div_euclid(86_400_000))),
                ms.rem_euclid(86_400_000) as u32,
            )
        }
        (None, Some(ms)) => (None, ms),
        (None, None) => return String::new(),
    };
    let (h, m, s, cs) = (
        ms / 3_600_000,
        ms / 60_000 % 60,
        ms / 1000 % 60,
        ms % 1000 / 10,
    );
    match date {
        Some(d) => format!(
            "{:04}-{:02}-{:02}T{h:02}:{m:02}:{s:02}.{cs:02}Z",
            d.year, d.month, d.day
        ),
        None => format!("{h:02}:{m:02}:{s:02}.{cs:02}"),
    }
}

fn opt(v: Option<f64>) -> String {
    v.map_or(String::new(), |x| x.to_string())
}

/// A velocity component to the millimetre per second.
fn mps(v: Option<f64>) -> String {
    v.map_or(String::new(), |x| format!("{x:.3}"))
}

fn csv_row(fix: &GpsFix) -> String {
    let v = fix.velocity_ned_mps;
    format!(
        "{},{:.9},{:.9},{:.3},{},{},{},{},{},{},{},{}",
        time_utc(fix),
        fix.lat_deg,
        fix.lon_deg,
        fix.height_m,
        opt(fix.pdop),
        opt(fix.hdop),
        opt(fix.vdop),
        fix.satellites.map_or(String::new(), |n| n.to_string()),
        fix.usable,
        mps(v.map(|v| v[0])),
        mps(v.map(|v| v[1])),
        mps(v.map(|v| v[2])),
    )
}

fn json_row(fix: &GpsFix) -> anyhow::Result<String> {
    let mut value = serde_json::to_value(fix)?;
    if let Some(obj) = value.as_object_mut() {
        obj.insert("time_utc".into(), serde_json::Value::String(time_utc(fix)));
    }
    Ok(serde_json::to_string(&value)?)
}

fn write_fix(
    fix: &GpsFix,
    summary: &mut Summary,
    jsonl: bool,
    out: &mut dyn Write,
) -> anyhow::Result<()> {
    summary.fixes += 1;
    summary.usable += u64::from(fix.usable);
    if jsonl {
        writeln!(out, "{}", json_row(fix)?)?;
    } else {
        writeln!(out, "{}", csv_row(fix))?;
    }
    Ok(())
}

fn handle(
    item: Result<Sentence, Z12Error>,
    tracker: &mut FixTracker,
    summary: &mut Summary,
    jsonl: bool,
    out: &mut dyn Write,
    show_errors: bool,
) -> anyhow::Result<()> {
    match item {
        Ok(sentence) => {
            *summary.sentences.entry(sentence.type_name()).or_default() += 1;
            if let Some(fix) = tracker.update(&sentence) {
                write_fix(&fix, summary, jsonl, out)?;
            }
        }
        Err(e) => {
            if show_errors {
                eprintln!("{e} ({})", e.kind());
            }
        }
    }
    Ok(())
}

/// Decodes `bytes` (in 64 KiB chunks, as a port would deliver them), writing one row per fix
/// to `out`.
pub fn decode_to(
    bytes: &[u8],
    jsonl: bool,
    pdop_limit: f64,
    out: &mut dyn Write,
    show_errors: bool,
) -> anyhow::Result<Summary> {
    let mut decoder = Z12Decoder::new();
    let mut tracker = FixTracker::new(pdop_limit);
    let mut summary = Summary::default();
    if !jsonl {
        writeln!(out, "{CSV_HEADER}")?;
    }
    for chunk in bytes.chunks(64 * 1024) {
        for item in decoder.feed(chunk) {
            handle(item, &mut tracker, &mut summary, jsonl, out, show_errors)?;
        }
    }
    decoder.finish();
    while let Some(item) = decoder.poll() {
        handle(item, &mut tracker, &mut summary, jsonl, out, show_errors)?;
    }
    if let Some(fix) = tracker.finish() {
        write_fix(&fix, &mut summary, jsonl, out)?;
    }
    summary.stats = *decoder.stats();
    Ok(summary)
}

/// The Z-12 part of the summary line: sentences by type, fixes and how many are usable.
pub fn summary_extra(s: &Summary) -> String {
    let sentences: Vec<String> = s
        .sentences
        .iter()
        .map(|(k, n)| format!("{k} {n}"))
        .collect();
    format!(
        "; sentences: {}; {} fixes, {} usable",
        if sentences.is_empty() {
            "none".to_string()
        } else {
            sentences.join(", ")
        },
        s.fixes,
        s.usable
    )
}
