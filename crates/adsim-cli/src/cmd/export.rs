//! `adsim export run.mcap --topic T --format csv|jsonl`: one channel as a table.
//!
//! CSV: columns `log_time_ns`, `publish_time_ns`, then the message's JSON fields flattened
//! (`a.b` for objects, `a[i]` for arrays, the Foxglove message-path spelling), sorted; empty
//! cells where a message has no value. JSON lines: the message object with the two times added.
//! Raw and tx channels (and non-JSON channels) give one `data` column, hex or base64.

use std::collections::{BTreeMap, BTreeSet};
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::PathBuf;

use adsim_io::run::{RawMessage, RunReader, TopicKind};
use anyhow::{Context, bail};
use base64::Engine as _;
use serde_json::Value;

/// Output format.
#[derive(Copy, Clone, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Format {
    /// Comma-separated values with a header row.
    Csv,
    /// One JSON object per line.
    Jsonl,
}

/// How bytes of raw channels are written.
#[derive(Copy, Clone, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Bytes {
    /// Lower-case hex, two digits a byte.
    Hex,
    /// Base64 (standard alphabet, padded), as stored.
    Base64,
}

/// Arguments of `adsim export`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The run file (.mcap).
    pub run: PathBuf,
    /// The channel to export (e.g. /imu, /mag/raw, /attitude/calibrated).
    #[arg(long)]
    pub topic: String,
    /// Output format.
    #[arg(long, value_enum, default_value_t = Format::Csv)]
    pub format: Format,
    /// Encoding of raw bytes.
    #[arg(long, value_enum, default_value_t = Bytes::Hex)]
    pub bytes: Bytes,
    /// Write to this file instead of stdout.
    #[arg(short, long)]
    pub output: Option<PathBuf>,
}

/// Writes the table.
pub fn run(args: Args) -> anyhow::Result<()> {
    let columns = match args.format {
        // CSV needs its columns before the first row: a first pass collects them.
        Format::Csv => Some(scan_columns(&args)?),
        Format::Jsonl => None,
    };
    if columns.as_ref().is_some_and(Vec::is_empty) {
        bail!(
            "{}: no message on topic {}{}",
            args.run.display(),
            args.topic,
            topics_hint(&args)
        );
    }
    let sink: Box<dyn Write> = match &args.output {
        Some(p) => Box::new(File::create(p).with_context(|| format!("creating {}", p.display()))?),
        None => Box::new(std::io::stdout().lock()),
    };
    let mut out = BufWriter::new(sink);
    let mut reader = open(&args)?;
    let mut rows = 0u64;
    if let Some(cols) = &columns {
        let header: Vec<String> = ["log_time_ns", "publish_time_ns"]
            .iter()
            .map(|s| s.to_string())
            .chain(cols.iter().cloned())
            .collect();
        write_csv_row(&mut out, header.iter().map(String::as_str))?;
    }
    while let Some(item) = reader.next_raw() {
        let Some(raw) = keep(item, &args.topic) else {
            continue;
        };
        let Some(value) = payload(&raw, args.bytes) else {
            continue;
        };
        match &columns {
            Some(cols) => {
                let mut cells = BTreeMap::new();
                flatten("", &value, &mut cells);
                let times = [raw.log_time_ns.to_string(), raw.publish_time_ns.to_string()];
                let row: Vec<String> = times
                    .into_iter()
                    .chain(cols.iter().map(|c| cells.remove(c).unwrap_or_default()))
                    .collect();
                write_csv_row(&mut out, row.iter().map(String::as_str))?;
            }
            None => {
                let mut obj = serde_json::Map::new();
                obj.insert("log_time_ns".into(), raw.log_time_ns.into());
                obj.insert("publish_time_ns".into(), raw.publish_time_ns.into());
                match value {
                    Value::Object(m) => obj.extend(m),
                    other => {
                        obj.insert("value".into(), other);
                    }
                }
                serde_json::to_writer(&mut out, &Value::Object(obj))
                    .map_err(std::io::Error::from)?;
                out.write_all(b"\n")?;
            }
        }
        rows += 1;
    }
    out.flush()?;
    if rows == 0 {
        bail!(
            "{}: no message on topic {}{}",
            args.run.display(),
            args.topic,
            topics_hint(&args)
        );
    }
    if let Some(why) = reader.truncated() {
        eprintln!("adsim export: warning: the run is truncated: {why}");
    }
    eprintln!("adsim export: {rows} messages of {}", args.topic);
    Ok(())
}

fn open(args: &Args) -> anyhow::Result<RunReader> {
    RunReader::open(&args.run).with_context(|| format!("opening run {}", args.run.display()))
}

/// The raw message if it is on `topic`; bad ones are reported on stderr and skipped.
fn keep(item: Result<RawMessage, adsim_io::run::RunError>, topic: &str) -> Option<RawMessage> {
    match item {
        Ok(raw) if raw.topic == topic => Some(raw),
        Ok(_) => None,
        Err(e) => {
            eprintln!("adsim export: skipping: {e}");
            None
        }
    }
}

/// The message as a JSON value, with raw bytes as `{"data": hex|base64}`.
fn payload(raw: &RawMessage, bytes: Bytes) -> Option<Value> {
    let is_bytes = TopicKind::of(&raw.topic).is_bytes();
    let data = if is_bytes {
        match raw.bytes() {
            Ok(b) => Some(b),
            Err(e) => {
                eprintln!("adsim export: skipping: {e}");
                return None;
            }
        }
    } else if raw.message_encoding != "json" {
        Some(raw.data.clone())
    } else {
        None
    };
    if let Some(b) = data {
        let text = match bytes {
            Bytes::Hex => b.iter().map(|x| format!("{x:02x}")).collect::<String>(),
            Bytes::Base64 => base64::engine::general_purpose::STANDARD.encode(&b),
        };
        return Some(serde_json::json!({ "data": text }));
    }
    match serde_json::from_slice(&raw.data) {
        Ok(v) => Some(v),
        Err(e) => {
            eprintln!(
                "adsim export: skipping: bad JSON on {} at log time {} ns: {e}",
                raw.topic, raw.log_time_ns
            );
            None
        }
    }
}

/// The union of the flattened columns of every message on the topic.
fn scan_columns(args: &Args) -> anyhow::Result<Vec<String>> {
    let mut reader = open(args)?;
    let mut leaves = BTreeSet::new();
    let mut nulls = BTreeSet::new();
    while let Some(item) = reader.next_raw() {
        let Some(raw) = keep(item, &args.topic) else {
            continue;
        };
        let Some(value) = payload(&raw, args.bytes) else {
            continue;
        };
        let mut cells = BTreeMap::new();
        flatten("", &value, &mut cells);
        for (k, v) in cells {
            if v.is_empty() {
                nulls.insert(k);
            } else {
                leaves.insert(k);
            }
        }
    }
    // A field that is null in some messages and an array or object in others is its elements.
    for n in nulls {
        let nested = leaves
            .iter()
            .any(|l| l.starts_with(&format!("{n}[")) || l.starts_with(&format!("{n}.")));
        if !nested {
            leaves.insert(n);
        }
    }
    Ok(leaves.into_iter().collect())
}

/// Flattens a JSON value to `path → cell text` (null → empty).
fn flatten(prefix: &str, v: &Value, out: &mut BTreeMap<String, String>) {
    match v {
        Value::Object(m) => {
            for (k, x) in m {
                let p = if prefix.is_empty() {
                    k.clone()
                } else {
                    format!("{prefix}.{k}")
                };
                flatten(&p, x, out);
            }
        }
        Value::Array(a) => {
            for (i, x) in a.iter().enumerate() {
                flatten(&format!("{prefix}[{i}]"), x, out);
            }
        }
        Value::Null => {
            out.insert(prefix.to_owned(), String::new());
        }
        Value::String(s) => {
            out.insert(prefix.to_owned(), s.clone());
        }
        other => {
            out.insert(prefix.to_owned(), other.to_string());
        }
    }
}

fn write_csv_row<'a>(
    out: &mut impl Write,
    cells: impl Iterator<Item = &'a str>,
) -> anyhow::Result<()> {
    let mut first = true;
    for c in cells {
        if !first {
            out.write_all(b",")?;
        }
        first = false;
        if c.contains([',', '"', '\n', '\r']) {
            write!(out, "\"{}\"", c.replace('"', "\"\""))?;
        } else {
            out.write_all(c.as_bytes())?;
        }
    }
    out.write_all(b"\n")?;
    Ok(())
}

/// ", topics: /a, /b" (a cheap second look at the run, only on error).
fn topics_hint(args: &Args) -> String {
    let Ok(mut reader) = open(args) else {
        return String::new();
    };
    let mut topics = BTreeSet::new();
    while let Some(item) = reader.next_raw() {
        if let Ok(raw) = item {
            topics.insert(raw.topic);
        }
    }
    if topics.is_empty() {
        return " (the run has no messages)".into();
    }
    format!(
        "; topics in the run: {}",
        topics.into_iter().collect::<Vec<_>>().join(", ")
    )
}
