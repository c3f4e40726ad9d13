//! The summary of a run file behind `adsim info`, `adsim.info(run)` and the report's data
//! health: channels with message counts, rates and gaps, the run's span, decode errors (from
//! `/log`), messages that could not be read, and whether the file was cut.
//!
//! **Gaps.** A gap is a silence longer than the channel's sample period plus the host's receive
//! jitter. The period is the channel's own mean period for sampled channels and the device's
//! sample period for its raw bytes (a burst of reads per sample, as the Z-12's once-a-second
//! sentences, is not a series of gaps); `/log` and the bytes sent to the devices (events and
//! commands) have no period and are not judged.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use crate::run::{Device, RawMessage, RunError, RunMessage, RunReader, topic};

/// Default host receive jitter (s): a USB adapter's latency timer (16 ms) plus scheduling, and
/// now and then a stall of tens of ms.
pub const DEFAULT_RECEIVE_JITTER_S: f64 = 0.1;

/// Options of [`summarize`].
#[derive(Copy, Clone, Debug, PartialEq)]
pub struct InfoOptions {
    /// Host receive jitter (s) added to a channel's period before a silence is a gap.
    pub receive_jitter_s: f64,
}

impl Default for InfoOptions {
    fn default() -> Self {
        InfoOptions {
            receive_jitter_s: DEFAULT_RECEIVE_JITTER_S,
        }
    }
}

/// Why a run could not be summarised.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum InfoError {
    /// The receive jitter is negative or not finite.
    #[error("receive jitter must be a non-negative number of seconds, got {0}")]
    InvalidJitter(f64),
    /// The file cannot be opened or is not MCAP (the message names the file).
    #[error("{source}")]
    Open {
        /// The file.
        path: PathBuf,
        /// Why.
        source: RunError,
    },
}

/// A silence on a channel.
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub struct Gap {
    /// Log time of the message before the silence (ns).
    pub at_ns: i64,
    /// Length of the silence (ns).
    pub length_ns: i64,
}

/// One channel of a run.
#[derive(Clone, Debug, PartialEq)]
pub struct ChannelSummary {
    /// Topic.
    pub topic: String,
    /// Schema name (empty without one).
    pub schema: String,
    /// Messages.
    pub messages: u64,
    /// `/log` messages whose payload does not decode.
    pub bad_messages: u64,
    /// Log time of the first message (ns).
    pub first_log_time_ns: i64,
    /// Log time of the last message (ns).
    pub last_log_time_ns: i64,
    /// Mean rate (Hz): messages − 1 over the span; `None` for fewer than two messages or no span.
    pub rate_hz: Option<f64>,
    /// The silence (s) beyond which a spacing is a gap; `None` for channels with no period.
    pub gap_limit_s: Option<f64>,
    /// Every gap, in time order.
    pub gaps: Vec<Gap>,
}

impl ChannelSummary {
    /// The gaps, largest first (ties in time order).
    pub fn largest_gaps(&self) -> Vec<Gap> {
        let mut g = self.gaps.clone();
        g.sort_by_key(|g| std::cmp::Reverse(g.length_ns));
        g
    }
}

/// Decode errors of one device and kind, counted from `/log`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct DecodeErrorCount {
    /// The `/log` name (`decode/mag`, …).
    pub name: String,
    /// The error kind (the message up to its first colon).
    pub kind: String,
    /// How many.
    pub count: u64,
}

/// What a run holds.
#[derive(Clone, Debug, PartialEq)]
pub struct RunSummary {
    /// The file.
    pub file: PathBuf,
    /// Its size (bytes).
    pub bytes: u64,
    /// Messages read.
    pub messages: u64,
    /// Earliest log time (ns), `None` for an empty run.
    pub start_log_time_ns: Option<i64>,
    /// Latest log time (ns).
    pub end_log_time_ns: Option<i64>,
    /// Channels by topic (sorted).
    pub channels: Vec<ChannelSummary>,
    /// Decode errors from `/log`, by name and kind (sorted).
    pub decode_errors: Vec<DecodeErrorCount>,
    /// Messages the reader could not read (each error's text), in file order.
    pub read_errors: Vec<String>,
    /// How the file ended, if it was cut.
    pub truncated: Option<String>,
    /// The receive jitter the gaps were judged with (s).
    pub receive_jitter_s: f64,
}

impl RunSummary {
    /// Duration (s) from the first to the last message.
    pub fn duration_s(&self) -> Option<f64> {
        self.start_log_time_ns
            .zip(self.end_log_time_ns)
            .map(|(s, e)| (e - s) as f64 * 1e-9)
    }

    /// The channel of a topic.
    pub fn channel(&self, topic: &str) -> Option<&ChannelSummary> {
        self.channels.iter().find(|c| c.topic == topic)
    }

    /// The summary as JSON (what `adsim info --format json` prints and `adsim.info` returns),
    /// listing at most `max_gaps` gaps per channel, the largest first.
    pub fn to_json(&self, max_gaps: usize) -> serde_json::Value {
        let channels: Vec<serde_json::Value> = self
            .channels
            .iter()
            .map(|c| {
                serde_json::json!({
                    "topic": c.topic,
                    "schema": c.schema,
                    "messages": c.messages,
                    "bad_messages": c.bad_messages,
                    "first_log_time_ns": c.first_log_time_ns,
                    "last_log_time_ns": c.last_log_time_ns,
                    "rate_hz": c.rate_hz,
                    "gaps": c.gaps.len(),
                    "gap_limit_s": c.gap_limit_s,
                    "largest_gaps": c.largest_gaps().iter().take(max_gaps).map(|g| serde_json::json!({
                        "log_time_ns": g.at_ns, "length_s": g.length_ns as f64 * 1e-9})).collect::<Vec<_>>(),
                })
            })
            .collect();
        let errors: Vec<serde_json::Value> = self
            .decode_errors
            .iter()
            .map(|e| serde_json::json!({"name": e.name, "kind": e.kind, "count": e.count}))
            .collect();
        serde_json::json!({
            "file": self.file.display().to_string(),
            "bytes": self.bytes,
            "messages": self.messages,
            "start_log_time_ns": self.start_log_time_ns,
            "end_log_time_ns": self.end_log_time_ns,
            "duration_s": self.duration_s(),
            "channels": channels,
            "decode_errors": errors,
            "truncated": self.truncated,
        })
    }
}

/// The sample period a channel's silences are judged by (s); see the module documentation.
fn judged_period_s(name: &str, rates: &BTreeMap<&str, Option<f64>>) -> Option<f64> {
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
        .flatten()
        .filter(|r| r.is_finite() && *r > 0.0)
        .map(|r| 1.0 / r)
}

#[derive(Default)]
struct Stats {
    schema: String,
    count: u64,
    first_ns: i64,
    last_ns: i64,
    prev_ns: Option<i64>,
    /// All spacings, ns: needed once the mean rate is known (8 bytes per message).
    spacings_ns: Vec<i64>,
    bad: u64,
}

/// Summarises a run in one pass over its records.
pub fn summarize(path: &Path, options: &InfoOptions) -> Result<RunSummary, InfoError> {
    summarize_with(path, options, &mut |_, _| {})
}

/// [`summarize`], handing every record read to `visit` with the reader's byte position (for
/// progress, or for a caller that collects more from the same pass, as the report does).
pub fn summarize_with(
    path: &Path,
    options: &InfoOptions,
    visit: &mut dyn FnMut(&RawMessage, u64),
) -> Result<RunSummary, InfoError> {
    let jitter = options.receive_jitter_s;
    if !(jitter.is_finite() && jitter >= 0.0) {
        return Err(InfoError::InvalidJitter(jitter));
    }
    let mut reader = RunReader::open(path).map_err(|source| InfoError::Open {
        path: path.to_path_buf(),
        source,
    })?;
    let mut channels: BTreeMap<String, Stats> = BTreeMap::new();
    let mut decode_errors: BTreeMap<(String, String), u64> = BTreeMap::new();
    let mut read_errors = Vec::new();
    while let Some(item) = reader.next_raw() {
        let raw = match item {
            Ok(raw) => raw,
            Err(e) => {
                read_errors.push(e.to_string());
                continue;
            }
        };
        let c = channels.entry(raw.topic.clone()).or_insert_with(|| Stats {
            schema: raw.schema_name.clone().unwrap_or_default(),
            first_ns: raw.log_time_ns,
            last_ns: raw.log_time_ns,
            ..Stats::default()
        });
        c.count += 1;
        if let Some(p) = c.prev_ns {
            c.spacings_ns.push(raw.log_time_ns - p);
        }
        c.prev_ns = Some(raw.log_time_ns);
        c.first_ns = c.first_ns.min(raw.log_time_ns);
        c.last_ns = c.last_ns.max(raw.log_time_ns);
        if raw.topic == topic::LOG {
            match raw.decode() {
                Ok(RunMessage::Log { name, message, .. }) if name.starts_with("decode/") => {
                    let kind = message
                        .split_once(':')
                        .map_or("other", |(k, _)| k.trim())
                        .to_owned();
                    *decode_errors.entry((name, kind)).or_default() += 1;
                }
                Ok(_) => {}
                Err(_) => c.bad += 1,
            }
        }
        visit(&raw, reader.bytes_read());
    }
    let rates: BTreeMap<&str, Option<f64>> = channels
        .iter()
        .map(|(name, c)| {
            let span_s = (c.last_ns - c.first_ns) as f64 * 1e-9;
            let rate = (c.count > 1 && span_s > 0.0).then(|| (c.count - 1) as f64 / span_s);
            (name.as_str(), rate)
        })
        .collect();
    let mut out = Vec::with_capacity(channels.len());
    for (name, c) in &channels {
        let limit_s = judged_period_s(name, &rates).map(|p| p + jitter);
        let mut gaps = Vec::new();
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
        out.push(ChannelSummary {
            topic: name.clone(),
            schema: c.schema.clone(),
            messages: c.count,
            bad_messages: c.bad,
            first_log_time_ns: c.first_ns,
            last_log_time_ns: c.last_ns,
            rate_hz: rates.get(name.as_str()).copied().flatten(),
            gap_limit_s: limit_s,
            gaps,
        });
    }
    Ok(RunSummary {
        file: path.to_path_buf(),
        bytes: reader.file_len(),
        messages: reader.messages_read(),
        start_log_time_ns: channels.values().map(|c| c.first_ns).min(),
        end_log_time_ns: channels.values().map(|c| c.last_ns).max(),
        channels: out,
        decode_errors: decode_errors
            .into_iter()
            .map(|((name, kind), count)| DecodeErrorCount { name, kind, count })
            .collect(),
        read_errors,
        truncated: reader.truncated(),
        receive_jitter_s: jitter,
    })
}
