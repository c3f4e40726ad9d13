//! [`RunWriter`]: writes a run, closing a chunk at least once a second.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use base64::Engine as _;
use serde::Serialize;

use super::channel::{AttitudeKind, Device, TopicKind, frame, topic};
use super::schema::{
    self, AttitudeMessage, FrameTransform, ImuMessage, LocationFix, Log, LogLevel, MagMessage,
    Quaternion, RawBytesJson, SchemaDef, Timestamp, Vector3,
};
use super::{GpsFix, RunError};

/// The longest stretch, in log time and in wall-clock time, between two chunk flushes: what a
/// killed logger can lose.
pub const FLUSH_INTERVAL_NS: i64 = 1_000_000_000;

/// The static world → ned transform is repeated this often (log time), so a Foxglove view
/// opened or seeked anywhere in the run finds it.
const STATIC_TF_INTERVAL_NS: i64 = 1_000_000_000;

/// User equivalent range error, m, used to turn DOPs into the approximate position covariance
/// of `/gps/location` (σ = DOP · UERE; a few metres for a civil receiver of the Z-12's era).
const GPS_UERE_M: f64 = 5.0;

/// Upper bound on a chunk's uncompressed size; flushes normally close chunks much earlier.
pub(crate) const CHUNK_SIZE_BYTES: u64 = 1 << 20;

/// Rotation of NED in Foxglove's z-up `world` frame (taken as east-north-up): a half turn about
/// (1, 1, 0)/√2, which maps north → y, east → x, down → −z. In x, y, z, w order.
const WORLD_FROM_NED: Quaternion = Quaternion {
    x: std::f64::consts::FRAC_1_SQRT_2,
    y: std::f64::consts::FRAC_1_SQRT_2,
    z: 0.0,
    w: 0.0,
};

/// Sees every message written to the run, after it is written: its topic, log time (ns) and
/// the message bytes (JSON, the channel's schema: [`super::TopicKind::schema`]). It runs on the
/// writer's thread, so it must not block (a live viewer hands the message to a bounded queue
/// and drops it when the queue is full).
pub type MessageTap = Box<dyn FnMut(&str, u64, &[u8]) + Send>;

struct ChannelState {
    id: u16,
    sequence: u32,
}

/// Writes one run file. See the [module docs](super) for the channels and the flush promise.
pub struct RunWriter {
    mcap: Option<mcap::Writer<BufWriter<File>>>,
    path: PathBuf,
    channels: BTreeMap<String, ChannelState>,
    schemas: BTreeMap<&'static str, u16>,
    last_flush_log_ns: Option<i64>,
    last_flush_wall: Instant,
    last_static_tf_ns: Option<i64>,
    dirty: bool,
    tap: Option<MessageTap>,
    /// A filtered attitude was written: `/tf` follows it from then on.
    tf_from_filtered: bool,
}

impl RunWriter {
    /// Creates (or truncates) the file at `path`, zstd-compressed.
    pub fn create(path: &Path) -> Result<RunWriter, RunError> {
        let file = File::create(path).map_err(|source| RunError::Io {
            path: path.display().to_string(),
            source,
        })?;
        let options = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            .compression_threads(0)
            .chunk_size(Some(CHUNK_SIZE_BYTES))
            .library(concat!("adsim ", env!("CARGO_PKG_VERSION")))
            .profile("");
        let mcap = options
            .create(BufWriter::new(file))
            .map_err(|source| RunError::Mcap {
                path: path.display().to_string(),
                source,
            })?;
        Ok(RunWriter {
            mcap: Some(mcap),
            path: path.to_path_buf(),
            channels: BTreeMap::new(),
            schemas: BTreeMap::new(),
            last_flush_log_ns: None,
            last_flush_wall: Instant::now(),
            last_static_tf_ns: None,
            dirty: false,
            tap: None,
            tf_from_filtered: false,
        })
    }

    /// Installs (or removes) a tap that sees every message written from now on.
    pub fn set_tap(&mut self, tap: Option<MessageTap>) {
        self.tap = tap;
    }

    /// The file being written.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Bytes as read from a device's port (one call per read): `/mag/raw`, `/imu/raw`, `/gps/raw`.
    pub fn write_raw(
        &mut self,
        device: Device,
        log_time_ns: i64,
        bytes: &[u8],
    ) -> Result<(), RunError> {
        let payload = raw_json(bytes);
        self.write_json(device.raw_topic(), log_time_ns, log_time_ns, &payload)
    }

    /// Bytes sent to a device (set-up commands, polls): `/mag/tx`, `/imu/tx`, `/gps/tx`.
    pub fn write_tx(
        &mut self,
        device: Device,
        log_time_ns: i64,
        bytes: &[u8],
    ) -> Result<(), RunError> {
        let payload = raw_json(bytes);
        self.write_json(device.tx_topic(), log_time_ns, log_time_ns, &payload)
    }

    /// A decoded magnetometer sample: `/mag`.
    pub fn write_mag(&mut self, log_time_ns: i64, m: &MagMessage) -> Result<(), RunError> {
        self.write_json(topic::MAG, log_time_ns, log_time_ns, m)
    }

    /// A decoded IMU sample: `/imu`.
    pub fn write_imu(&mut self, log_time_ns: i64, m: &ImuMessage) -> Result<(), RunError> {
        self.write_json(topic::IMU, log_time_ns, log_time_ns, m)
    }

    /// A GPS fix: `/gps/fix`, and the same as `foxglove.LocationFix` on `/gps/location` (when
    /// its position is finite).
    /// `publish_time_ns` is the fix's UTC time (or the log time when it has none).
    pub fn write_fix(
        &mut self,
        log_time_ns: i64,
        publish_time_ns: i64,
        f: &GpsFix,
    ) -> Result<(), RunError> {
        self.write_json(topic::GPS_FIX, log_time_ns, publish_time_ns, f)?;
        if !(f.lat_deg.is_finite() && f.lon_deg.is_finite() && f.height_m.is_finite()) {
            // foxglove.LocationFix requires numbers: a fix without a position has no place there.
            return Ok(());
        }
        let location = location_fix(publish_time_ns, f);
        self.write_json(topic::GPS_LOCATION, log_time_ns, publish_time_ns, &location)
    }

    /// An attitude epoch: `/attitude/uncalibrated`, `/attitude/calibrated` or
    /// `/attitude/filtered`. The filtered one is also written to `/tf` as the ned → body
    /// transform; the calibrated one is until the first filtered one.
    pub fn write_attitude(
        &mut self,
        kind: AttitudeKind,
        log_time_ns: i64,
        a: &AttitudeMessage,
    ) -> Result<(), RunError> {
        self.write_json(kind.topic(), log_time_ns, log_time_ns, a)?;
        if kind == AttitudeKind::Filtered {
            self.tf_from_filtered = true;
        }
        let drives_tf = match kind {
            AttitudeKind::Filtered => true,
            AttitudeKind::Calibrated => !self.tf_from_filtered,
            AttitudeKind::Uncalibrated => false,
        };
        if drives_tf {
            let tf = FrameTransform {
                timestamp: Timestamp::from_unix_ns(log_time_ns),
                parent_frame_id: frame::NED.into(),
                child_frame_id: frame::BODY.into(),
                translation: Vector3 {
                    x: 0.0,
                    y: 0.0,
                    z: 0.0,
                },
                rotation: Quaternion::from_wxyz(a.quaternion_wxyz),
            };
            self.write_json(topic::TF, log_time_ns, log_time_ns, &tf)?;
        }
        Ok(())
    }

    /// An event or warning: `/log` (`foxglove.Log`). Decode errors use the name
    /// [`Device::decode_log_name`] and a message that starts with the error kind and a colon.
    pub fn write_log(
        &mut self,
        log_time_ns: i64,
        level: LogLevel,
        name: &str,
        message: &str,
    ) -> Result<(), RunError> {
        let log = Log {
            timestamp: Timestamp::from_unix_ns(log_time_ns),
            level,
            message: message.to_owned(),
            name: name.to_owned(),
            file: String::new(),
            line: 0,
        };
        self.write_json(topic::LOG, log_time_ns, log_time_ns, &log)
    }

    /// A decode error of a device, as a `/log` warning `decode/<device>`, `"<kind>: <detail>"`.
    pub fn write_decode_error(
        &mut self,
        device: Device,
        log_time_ns: i64,
        kind: crate::decode::DecodeErrorKind,
        detail: &str,
    ) -> Result<(), RunError> {
        let message = format!("{}: {detail}", kind.name());
        self.write_log(
            log_time_ns,
            LogLevel::Warning,
            device.decode_log_name(),
            &message,
        )
    }

    /// Truth of a simulated run on `/truth/<topic_suffix>` (schema `adsim.Truth`).
    pub fn write_truth_json(
        &mut self,
        topic_suffix: &str,
        log_time_ns: i64,
        value: &serde_json::Value,
    ) -> Result<(), RunError> {
        let ok = !topic_suffix.is_empty()
            && !topic_suffix.starts_with('/')
            && !topic_suffix.ends_with('/')
            && !topic_suffix.contains("//");
        if !ok {
            return Err(RunError::BadTopic {
                suffix: topic_suffix.to_owned(),
            });
        }
        let topic = format!("{}{topic_suffix}", topic::TRUTH_PREFIX);
        self.write_json(&topic, log_time_ns, log_time_ns, value)
    }

    /// A metadata record (e.g. `"device.mag"` with the port, baud and rate).
    pub fn put_metadata(
        &mut self,
        name: &str,
        entries: &BTreeMap<String, String>,
    ) -> Result<(), RunError> {
        let record = mcap::records::Metadata {
            name: name.to_owned(),
            metadata: entries.clone(),
        };
        let path = self.path.display().to_string();
        self.mcap_mut()?
            .write_metadata(&record)
            .map_err(|source| RunError::Mcap { path, source })
    }

    /// A JSON attachment (`config.json`, `cal.json`, `truth_calibration.json`), media type
    /// `application/json`.
    pub fn attach_json(
        &mut self,
        name: &str,
        log_time_ns: i64,
        value: &serde_json::Value,
    ) -> Result<(), RunError> {
        let t = unsigned(log_time_ns)?;
        let data = serde_json::to_vec_pretty(value).map_err(|e| RunError::BadMessage {
            topic: format!("attachment {name}"),
            log_time_ns,
            reason: e.to_string(),
        })?;
        let attachment = mcap::Attachment {
            log_time: t,
            create_time: t,
            name: name.to_owned(),
            media_type: "application/json".to_owned(),
            data: data.into(),
        };
        let path = self.path.display().to_string();
        self.mcap_mut()?
            .attach(&attachment)
            .map_err(|source| RunError::Mcap { path, source })
    }

    /// Closes the current chunk and flushes it to the file: everything written so far survives
    /// a crash.
    pub fn flush(&mut self) -> Result<(), RunError> {
        let path = self.path.display().to_string();
        self.mcap_mut()?
            .flush()
            .map_err(|source| RunError::Mcap { path, source })?;
        self.last_flush_wall = Instant::now();
        self.dirty = false;
        Ok(())
    }

    /// Flushes if something is pending and the last flush is a second old (wall clock).
    /// A live loop calls this when a read times out, so an idle run still keeps the promise.
    /// Returns whether it flushed.
    pub fn poll_flush(&mut self) -> Result<bool, RunError> {
        if self.dirty && self.last_flush_wall.elapsed() >= wall_interval() {
            self.flush()?;
            return Ok(true);
        }
        Ok(false)
    }

    /// Writes the summary (indexes, statistics) and closes the file.
    pub fn finish(mut self) -> Result<(), RunError> {
        let path = self.path.display().to_string();
        let Some(mut mcap) = self.mcap.take() else {
            return Err(RunError::Finished { path });
        };
        mcap.finish()
            .map_err(|source| RunError::Mcap { path, source })?;
        Ok(())
    }

    fn mcap_mut(&mut self) -> Result<&mut mcap::Writer<BufWriter<File>>, RunError> {
        match self.mcap.as_mut() {
            Some(m) => Ok(m),
            None => Err(RunError::Finished {
                path: self.path.display().to_string(),
            }),
        }
    }

    fn write_json<T: Serialize + ?Sized>(
        &mut self,
        topic: &str,
        log_time_ns: i64,
        publish_time_ns: i64,
        value: &T,
    ) -> Result<(), RunError> {
        let log_time = unsigned(log_time_ns)?;
        let publish_time = unsigned(publish_time_ns)?;
        if topic != topic::TF {
            self.static_tf_if_due(log_time_ns)?;
        }
        let data = serde_json::to_vec(value).map_err(|e| RunError::BadMessage {
            topic: topic.to_owned(),
            log_time_ns,
            reason: e.to_string(),
        })?;
        let (channel_id, sequence) = self.channel(topic)?;
        let path = self.path.display().to_string();
        let header = mcap::records::MessageHeader {
            channel_id,
            sequence,
            log_time,
            publish_time,
        };
        self.mcap_mut()?
            .write_to_known_channel(&header, &data)
            .map_err(|source| RunError::Mcap { path, source })?;
        if let Some(tap) = self.tap.as_mut() {
            tap(topic, log_time, &data);
        }
        self.dirty = true;
        self.flush_if_due(log_time_ns)
    }

    fn flush_if_due(&mut self, log_time_ns: i64) -> Result<(), RunError> {
        let last = *self.last_flush_log_ns.get_or_insert(log_time_ns);
        if log_time_ns.saturating_sub(last) >= FLUSH_INTERVAL_NS
            || self.last_flush_wall.elapsed() >= wall_interval()
        {
            self.flush()?;
            self.last_flush_log_ns = Some(log_time_ns);
        }
        Ok(())
    }

    fn static_tf_if_due(&mut self, log_time_ns: i64) -> Result<(), RunError> {
        let due = match self.last_static_tf_ns {
            None => true,
            Some(last) => log_time_ns.saturating_sub(last) >= STATIC_TF_INTERVAL_NS,
        };
        if !due {
            return Ok(());
        }
        self.last_static_tf_ns = Some(log_time_ns);
        let tf = FrameTransform {
            timestamp: Timestamp::from_unix_ns(log_time_ns),
            parent_frame_id: frame::WORLD.into(),
            child_frame_id: frame::NED.into(),
            translation: Vector3 {
                x: 0.0,
                y: 0.0,
                z: 0.0,
            },
            rotation: WORLD_FROM_NED,
        };
        self.write_json(topic::TF, log_time_ns, log_time_ns, &tf)
    }

    fn channel(&mut self, topic: &str) -> Result<(u16, u32), RunError> {
        if let Some(c) = self.channels.get_mut(topic) {
            c.sequence = c.sequence.wrapping_add(1);
            return Ok((c.id, c.sequence));
        }
        let schema_def = TopicKind::of(topic).schema().unwrap_or(schema::TRUTH);
        let schema_id = self.schema(schema_def)?;
        let path = self.path.display().to_string();
        let id = self
            .mcap_mut()?
            .add_channel(schema_id, topic, "json", &BTreeMap::new())
            .map_err(|source| RunError::Mcap { path, source })?;
        self.channels
            .insert(topic.to_owned(), ChannelState { id, sequence: 0 });
        Ok((id, 0))
    }

    fn schema(&mut self, def: SchemaDef) -> Result<u16, RunError> {
        if let Some(&id) = self.schemas.get(def.name) {
            return Ok(id);
        }
        let path = self.path.display().to_string();
        let id = self
            .mcap_mut()?
            .add_schema(def.name, "jsonschema", def.json.as_bytes())
            .map_err(|source| RunError::Mcap { path, source })?;
        self.schemas.insert(def.name, id);
        Ok(id)
    }
}

fn wall_interval() -> Duration {
    Duration::from_nanos(FLUSH_INTERVAL_NS.unsigned_abs())
}

fn unsigned(t_ns: i64) -> Result<u64, RunError> {
    u64::try_from(t_ns).map_err(|_| RunError::NegativeTime { t_ns })
}

fn raw_json(bytes: &[u8]) -> RawBytesJson {
    RawBytesJson {
        data: base64::engine::general_purpose::STANDARD.encode(bytes),
    }
}

/// `/gps/location` from a fix: σ = DOP · UERE on the diagonal (ENU), "approximated"; unknown
/// (zeros, type 0) without DOPs.
fn location_fix(publish_time_ns: i64, f: &GpsFix) -> LocationFix {
    let mut cov = [0.0; 9];
    let mut cov_type = 0;
    if let (Some(h), Some(v)) = (f.hdop, f.vdop) {
        // HDOP covers both horizontal axes together: split it evenly between east and north.
        let horizontal = (h * GPS_UERE_M).powi(2) / 2.0;
        cov[0] = horizontal;
        cov[4] = horizontal;
        cov[8] = (v * GPS_UERE_M).powi(2);
        cov_type = 1;
    }
    LocationFix {
        timestamp: Timestamp::from_unix_ns(publish_time_ns),
        frame_id: frame::GPS.into(),
        latitude: f.lat_deg,
        longitude: f.lon_deg,
        altitude: f.height_m,
        position_covariance: cov,
        position_covariance_type: cov_type,
        velocity: f.velocity_ned_mps.map(|v| Vector3 {
            x: v[1],
            y: v[0],
            z: -v[2],
        }),
    }
}
