//! [`regenerate_decoded`]: re-decodes a run's raw channels with the current decoders.
//!
//! The output run holds the input's raw and tx channels, truth, `/log` (less the old decode
//! errors, which are regenerated), metadata and attachments, and freshly decoded `/mag`, `/imu`,
//! `/gps/fix` and `/gps/location`. Attitude and `/tf` are not copied: they depend on the decoded
//! channels and are recomputed by the attitude pipeline.

use std::path::Path;

use super::channel::Device;
use super::schema::{ImuMessage, LogLevel, MagMessage};
use super::{GpsFix, RunError, RunMessage, RunReader, RunWriter};
use crate::protocol::decode::{DecodeErrorKind, Decoder, ProtocolError};

/// What a raw decoder makes of the bytes.
#[derive(Clone, Debug, PartialEq)]
pub enum Decoded {
    /// A magnetometer sample, written to `/mag`.
    Mag(MagMessage),
    /// An IMU sample, written to `/imu`.
    Imu(ImuMessage),
    /// A GPS fix, written to `/gps/fix` and `/gps/location`.
    Fix {
        /// The fix's UTC time, ns (`None`: the log time is used).
        publish_time_ns: Option<i64>,
        /// The fix.
        fix: GpsFix,
    },
    /// Bytes dropped, written to `/log` as a decode warning.
    Error {
        /// The shared kind.
        kind: DecodeErrorKind,
        /// The protocol's description.
        detail: String,
    },
}

/// A decoder that turns one device's raw byte chunks into run messages.
pub trait RawDecoder {
    /// The device whose `…/raw` channel it reads.
    fn device(&self) -> Device;
    /// Decodes one chunk (one raw message), appending what completes to `out`.
    fn decode(&mut self, bytes: &[u8], out: &mut Vec<Decoded>);
    /// End of the run: delivers what is still held (a last frame without its terminator), or
    /// reports it as dropped. The default holds nothing back.
    fn finish(&mut self, out: &mut Vec<Decoded>) {
        let _ = out;
    }
    /// The raw channel had no message for `seconds` before the next one (its receive times
    /// say so). The default ignores it; the HMR2300's plausibility check widens its bound
    /// (`Hmr2300Decoder::stream_paused`), as the recording did.
    fn paused(&mut self, seconds: f64) {
        let _ = seconds;
    }
}

/// A [`RawDecoder`] from a protocol [`Decoder`] and a function from its frames to messages
/// (`None`: a frame that makes no message, e.g. a GPS sentence inside an epoch).
pub struct FrameDecoder<D, F> {
    device: Device,
    decoder: D,
    convert: F,
}

impl<D, F> FrameDecoder<D, F>
where
    D: Decoder,
    F: FnMut(D::Frame) -> Option<Decoded>,
{
    /// Wraps `decoder` for `device`.
    pub fn new(device: Device, decoder: D, convert: F) -> Self {
        FrameDecoder {
            device,
            decoder,
            convert,
        }
    }

    /// The wrapped decoder (its statistics).
    pub fn decoder(&self) -> &D {
        &self.decoder
    }
}

impl<D, F> RawDecoder for FrameDecoder<D, F>
where
    D: Decoder,
    F: FnMut(D::Frame) -> Option<Decoded>,
{
    fn device(&self) -> Device {
        self.device
    }

    fn decode(&mut self, bytes: &[u8], out: &mut Vec<Decoded>) {
        for item in self.decoder.feed(bytes) {
            match item {
                Ok(frame) => {
                    if let Some(d) = (self.convert)(frame) {
                        out.push(d);
                    }
                }
                Err(e) => out.push(Decoded::Error {
                    kind: e.kind(),
                    detail: e.to_string(),
                }),
            }
        }
    }
}

// ---------------------------------------------------------------------------------------------
// adsim's device decoders

/// `/mag` from an HMR2300 frame.
impl From<&crate::protocol::hmr2300::MagFrame> for MagMessage {
    fn from(f: &crate::protocol::hmr2300::MagFrame) -> MagMessage {
        MagMessage {
            field_nt: f.sample.field_in_sensor_nt(),
            counts: f.sample.counts,
            saturated: f.saturated,
        }
    }
}

/// `/imu` from an IMU400 sample (see [`crate::protocol::xbow::ImuConfig::to_sample`]).
impl From<&crate::protocol::xbow::ImuSample> for ImuMessage {
    fn from(s: &crate::protocol::xbow::ImuSample) -> ImuMessage {
        ImuMessage {
            rate_rps: s.rate_rps,
            specific_force_mps2: s.specific_force_mps2,
            temperature_c: s.temperature_c,
            counter: s.counter,
        }
    }
}

fn push<F, E: ProtocolError>(
    item: Result<F, E>,
    out: &mut Vec<Decoded>,
    mut convert: impl FnMut(F) -> Option<Decoded>,
) {
    match item {
        Ok(frame) => out.extend(convert(frame)),
        Err(e) => out.push(Decoded::Error {
            kind: e.kind(),
            detail: e.to_string(),
        }),
    }
}

/// The HMR2300 decoder as a [`RawDecoder`] of `/mag/raw`.
pub struct MagRawDecoder(pub crate::protocol::hmr2300::Hmr2300Decoder);

impl RawDecoder for MagRawDecoder {
    fn device(&self) -> Device {
        Device::Mag
    }
    fn decode(&mut self, bytes: &[u8], out: &mut Vec<Decoded>) {
        for item in self.0.feed(bytes) {
            push(item, out, |f| Some(Decoded::Mag(MagMessage::from(&f))));
        }
    }
    fn finish(&mut self, out: &mut Vec<Decoded>) {
        for item in self.0.finish() {
            push(item, out, |f| Some(Decoded::Mag(MagMessage::from(&f))));
        }
    }
    fn paused(&mut self, seconds: f64) {
        self.0.stream_paused(seconds);
    }
}

/// The IMU400 decoder and its scaling as a [`RawDecoder`] of `/imu/raw`.
pub struct ImuRawDecoder {
    /// The decoder.
    pub decoder: crate::protocol::xbow::Imu400Decoder,
    /// The scaling (mode, ranges, accelerometer sign).
    pub config: crate::protocol::xbow::ImuConfig,
}

impl RawDecoder for ImuRawDecoder {
    fn device(&self) -> Device {
        Device::Imu
    }
    fn decode(&mut self, bytes: &[u8], out: &mut Vec<Decoded>) {
        let config = self.config;
        for item in self.decoder.feed(bytes) {
            push(item, out, |p| {
                Some(Decoded::Imu(ImuMessage::from(&config.to_sample(&p))))
            });
        }
    }
    fn finish(&mut self, out: &mut Vec<Decoded>) {
        let config = self.config;
        for item in self.decoder.finish() {
            push(item, out, |p| {
                Some(Decoded::Imu(ImuMessage::from(&config.to_sample(&p))))
            });
        }
    }
}

/// The Z-12 decoder and fix tracker as a [`RawDecoder`] of `/gps/raw`.
pub struct GpsRawDecoder {
    /// The decoder.
    pub decoder: crate::protocol::z12::Z12Decoder,
    /// Merges an epoch's sentences into a fix.
    pub tracker: crate::protocol::z12::FixTracker,
}

impl GpsRawDecoder {
    fn take(
        &mut self,
        item: Result<crate::protocol::z12::Sentence, crate::protocol::z12::Z12Error>,
        out: &mut Vec<Decoded>,
    ) {
        let tracker = &mut self.tracker;
        push(item, out, |s| {
            tracker.update(&s).map(|fix| Decoded::Fix {
                publish_time_ns: fix.time_unix_ns,
                fix,
            })
        });
    }
}

impl RawDecoder for GpsRawDecoder {
    fn device(&self) -> Device {
        Device::Gps
    }
    fn decode(&mut self, bytes: &[u8], out: &mut Vec<Decoded>) {
        let mut items = Vec::new();
        items.extend(self.decoder.feed(bytes));
        for item in items {
            self.take(item, out);
        }
    }
    fn finish(&mut self, out: &mut Vec<Decoded>) {
        self.decoder.finish();
        while let Some(item) = self.decoder.poll() {
            self.take(item, out);
        }
    }
}

/// Options of [`regenerate_decoded`].
#[derive(Clone, Debug, Default)]
#[non_exhaustive]
pub struct RegenerateOptions {
    /// The IMU's scaling (mode, ranges, accelerometer sign); the default is DESIGN.md's.
    pub imu: crate::protocol::xbow::ImuConfig,
    /// Fixes with PDOP at or above this are not usable (DESIGN.md: 5).
    pub pdop_limit: Option<f64>,
}

/// What [`regenerate_decoded`] did.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct RegenerateSummary {
    /// Raw and tx messages copied.
    pub raw_messages: u64,
    /// Decoded messages written (`/mag`, `/imu`, `/gps/fix`).
    pub decoded_messages: u64,
    /// Decode errors written to `/log`.
    pub decode_errors: u64,
    /// Messages copied unchanged (truth, other `/log` entries).
    pub copied_messages: u64,
    /// Messages dropped (old decoded channels, attitude, `/tf`, unknown topics).
    pub dropped_messages: u64,
    /// Bad messages of the input, skipped.
    pub bad_messages: u64,
    /// How the input ended, if it was cut.
    pub truncated: Option<String>,
}

/// Re-decodes the raw channels of `input` with adsim's device decoders into a new run at
/// `output`.
///
/// Decoders: HMR2300 ([`MagRawDecoder`], ASCII or binary detected from the bytes) and IMU400
/// ([`ImuRawDecoder`] with `options.imu`) and Z-12 ([`GpsRawDecoder`]: sentences merged into
/// fixes by the fix tracker).
pub fn regenerate_decoded(
    input: &Path,
    output: &Path,
    options: RegenerateOptions,
) -> Result<RegenerateSummary, RunError> {
    let RegenerateOptions { imu, pdop_limit } = options;
    let mut mag = crate::protocol::hmr2300::Hmr2300Decoder::new();
    // The rate the recording's decoder was told, so plausibility is judged as it was.
    let rate = RunReader::metadata(input)?
        .iter()
        .filter(|m| m.name == "run")
        .find_map(|m| {
            m.entries
                .get(super::record::MAG_RATE_METADATA_KEY)?
                .parse()
                .ok()
        });
    mag.set_sample_rate(rate);
    let mut decoders: Vec<Box<dyn RawDecoder>> = vec![
        Box::new(MagRawDecoder(mag)),
        Box::new(ImuRawDecoder {
            decoder: crate::protocol::xbow::Imu400Decoder::new(),
            config: imu,
        }),
        Box::new(GpsRawDecoder {
            decoder: crate::protocol::z12::Z12Decoder::new(),
            tracker: crate::protocol::z12::FixTracker::new(
                pdop_limit.unwrap_or(crate::protocol::z12::fix::DEFAULT_PDOP_LIMIT),
            ),
        }),
    ];
    regenerate_decoded_with(input, output, &mut decoders)
}

/// [`regenerate_decoded`] with the given decoders (one per device; a device without a decoder
/// keeps its raw channel only).
pub fn regenerate_decoded_with(
    input: &Path,
    output: &Path,
    decoders: &mut [Box<dyn RawDecoder>],
) -> Result<RegenerateSummary, RunError> {
    let mut summary = RegenerateSummary::default();
    let metadata = RunReader::metadata(input)?;
    let attachments = RunReader::attachments(input)?;
    let mut reader = RunReader::open(input)?;
    let mut writer = RunWriter::create(output)?;
    for m in &metadata {
        writer.put_metadata(&m.name, &m.entries)?;
    }
    for a in &attachments {
        match a.json() {
            Ok(value) => writer.attach_json(&a.name, a.log_time_ns, &value)?,
            Err(_) => summary.dropped_messages += 1,
        }
    }
    let mut decoded = Vec::new();
    let mut noted = false;
    let mut last_raw_ns = std::collections::BTreeMap::new();
    while let Some(item) = reader.next_raw() {
        let raw = match item {
            Ok(raw) => raw,
            Err(_) => {
                summary.bad_messages += 1;
                continue;
            }
        };
        let message = match raw.decode() {
            Ok(m) => m,
            Err(_) => {
                summary.bad_messages += 1;
                continue;
            }
        };
        if !noted {
            noted = true;
            let note = format!(
                "decoded channels regenerated from the raw channels of {}",
                input.display()
            );
            writer.write_log(message.log_time_ns(), LogLevel::Info, "regenerate", &note)?;
        }
        match message {
            RunMessage::Raw {
                device,
                log_time_ns,
                bytes,
            } => {
                writer.write_raw(device, log_time_ns, &bytes)?;
                summary.raw_messages += 1;
                let before = last_raw_ns.insert(device, log_time_ns);
                let Some(dec) = decoders.iter_mut().find(|d| d.device() == device) else {
                    continue;
                };
                if let Some(before) = before {
                    dec.paused(pause_s(before, log_time_ns));
                }
                decoded.clear();
                dec.decode(&bytes, &mut decoded);
                for d in decoded.drain(..) {
                    write_decoded(&mut writer, device, log_time_ns, d, &mut summary)?;
                }
            }
            RunMessage::Tx {
                device,
                log_time_ns,
                bytes,
            } => {
                writer.write_tx(device, log_time_ns, &bytes)?;
                summary.raw_messages += 1;
            }
            RunMessage::Truth {
                topic_suffix,
                log_time_ns,
                value,
            } => {
                writer.write_truth_json(&topic_suffix, log_time_ns, &value)?;
                summary.copied_messages += 1;
            }
            RunMessage::Log {
                log_time_ns,
                level,
                name,
                message,
            } => {
                if Device::ALL.iter().any(|d| d.decode_log_name() == name) {
                    summary.dropped_messages += 1;
                } else {
                    writer.write_log(log_time_ns, level, &name, &message)?;
                    summary.copied_messages += 1;
                }
            }
            _ => summary.dropped_messages += 1,
        }
    }
    for dec in decoders.iter_mut() {
        let Some(t) = last_raw_ns.get(&dec.device()).copied() else {
            continue;
        };
        decoded.clear();
        dec.finish(&mut decoded);
        for d in decoded.drain(..) {
            write_decoded(&mut writer, dec.device(), t, d, &mut summary)?;
        }
    }
    summary.truncated = reader.truncated();
    writer.finish()?;
    Ok(summary)
}

/// Seconds from one receive time to the next (negative when the host clock stepped back).
pub(crate) fn pause_s(before_ns: i64, now_ns: i64) -> f64 {
    now_ns.saturating_sub(before_ns) as f64 * 1e-9
}

fn write_decoded(
    writer: &mut RunWriter,
    device: Device,
    log_time_ns: i64,
    d: Decoded,
    summary: &mut RegenerateSummary,
) -> Result<(), RunError> {
    match d {
        Decoded::Mag(m) => writer.write_mag(log_time_ns, &m)?,
        Decoded::Imu(m) => writer.write_imu(log_time_ns, &m)?,
        Decoded::Fix {
            publish_time_ns,
            fix,
        } => writer.write_fix(log_time_ns, publish_time_ns.unwrap_or(log_time_ns), &fix)?,
        Decoded::Error { kind, detail } => {
            writer.write_decode_error(device, log_time_ns, kind, &detail)?;
            summary.decode_errors += 1;
            return Ok(());
        }
    }
    summary.decoded_messages += 1;
    Ok(())
}
