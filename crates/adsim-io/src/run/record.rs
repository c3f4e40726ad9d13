//! The recording path: bytes read from a port → `/…/raw`, decoded → `/mag`, `/imu`, `/gps/fix`,
//! decode errors → `/log`. The simulator records through it exactly as a live logger does, so a
//! simulated run is byte-for-byte what the live path would have written for the same bytes.

use std::collections::BTreeMap;

use crate::protocol::decode::{DecodeErrorKind, Decoder, ProtocolError};
use crate::protocol::hmr2300::Hmr2300Decoder;
use crate::protocol::xbow::{Imu400Decoder, ImuConfig};
use crate::protocol::z12::{Date, FixTracker, GpsFix, Z12Decoder};
use crate::run::{Device, ImuMessage, MagMessage, RunError, RunWriter};
use adsim_core::time::civil_from_unix_ns;

/// A decoded item, as written, for callers that also feed an attitude pipeline (`engine::pipeline`).
#[derive(Clone, Debug, PartialEq)]
pub enum Recorded {
    /// A magnetometer sample.
    Mag {
        /// Receive time (ns).
        t_ns: i64,
        /// The message written to `/mag`.
        msg: MagMessage,
    },
    /// An IMU sample.
    Imu {
        /// Receive time (ns).
        t_ns: i64,
        /// The message written to `/imu`.
        msg: ImuMessage,
    },
    /// A GPS fix.
    Fix {
        /// Receive time (ns).
        t_ns: i64,
        /// The fix written to `/gps/fix`.
        fix: GpsFix,
    },
}

/// Counters of a recording.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct RecordStats {
    /// Raw bytes per device (mag, imu, gps).
    pub raw_bytes: [u64; 3],
    /// Raw messages (reads) per device.
    pub raw_messages: [u64; 3],
    /// Decoded messages per device.
    pub decoded: [u64; 3],
    /// Decode errors per device.
    pub decode_errors: [u64; 3],
    /// Drops per device that are not decode errors: the device's answers to set-up commands
    /// (see [`Recorder::expect_setup_replies`]) and the tail of a frame it was sending when the
    /// port opened (see [`Recorder::port_opened`]). Logged at info level, not as `decode/…`.
    pub not_errors: [u64; 3],
}

/// Decoders for the three devices plus the run writer.
pub struct Recorder {
    writer: RunWriter,
    mag: Hmr2300Decoder,
    imu: Imu400Decoder,
    imu_config: ImuConfig,
    gps: Z12Decoder,
    tracker: FixTracker,
    stats: RecordStats,
    out: Vec<Recorded>,
    date_set: bool,
    /// Receive time of the last GPS bytes: the stamp of the fix the end of the stream closes.
    last_gps_ns: Option<i64>,
    /// Per device: no frame decoded since the port (re)opened.
    before_first_frame: [bool; 3],
    /// Per device: reads stamped up to this time may carry answers to set-up commands.
    replies_until_ns: [Option<i64>; 3],
    /// Receive time of the HMR2300's last read: a pause before the next one widens its
    /// plausibility bound (`Hmr2300Decoder::stream_paused`).
    last_mag_rx_ns: Option<i64>,
}

/// The `/log` name of drops that are not decode errors.
pub const NOT_AN_ERROR_LOG_NAME: &str = "adsim.record";

/// Key of the `run` metadata record holding the HMR2300's sample rate (samples/s) its decoder
/// was told ([`Recorder::set_mag_sample_rate`]), so that re-decoding the raw channel
/// (`regenerate`) judges plausibility as the recording did. Absent: not known.
pub const MAG_RATE_METADATA_KEY: &str = "mag_rate_sps";

impl Recorder {
    /// Records into `writer`; IMU packets are scaled with `imu_config`; fixes are usable below
    /// `pdop_limit`.
    pub fn new(writer: RunWriter, imu_config: ImuConfig, pdop_limit: f64) -> Recorder {
        Recorder {
            writer,
            mag: Hmr2300Decoder::new(),
            imu: Imu400Decoder::new(),
            imu_config,
            gps: Z12Decoder::new(),
            tracker: FixTracker::new(pdop_limit),
            stats: RecordStats::default(),
            out: Vec::new(),
            date_set: false,
            last_gps_ns: None,
            before_first_frame: [false; 3],
            replies_until_ns: [None; 3],
            last_mag_rx_ns: None,
        }
    }

    /// The HMR2300's sample rate, when the unit was set up to stream at it (see
    /// [`crate::protocol::hmr2300::Hmr2300Decoder::set_sample_rate`]); `None`: not known.
    pub fn set_mag_sample_rate(&mut self, rate_sps: Option<u16>) {
        self.mag.set_sample_rate(rate_sps);
    }

    /// The port of `device` was (re)opened: the first run of bytes dropped before its first
    /// decoded frame is the tail of a frame the device was sending at that moment, not a
    /// decode error.
    pub fn port_opened(&mut self, device: Device) {
        self.before_first_frame[device.index()] = true;
    }

    /// Reads of `device` stamped at or before `until_ns` may carry the device's answers to
    /// set-up commands (the HMR2300's `OK`, the IMU400's `H` and `C`): bytes the decoder drops
    /// in them are not decode errors. `Some(i64::MAX)` while the set-up is being sent, the end
    /// of the reply window once it is, `None` after.
    pub fn expect_setup_replies(&mut self, device: Device, until_ns: Option<i64>) {
        self.replies_until_ns[device.index()] = until_ns;
    }

    /// The writer (metadata, attachments, truth, attitude).
    pub fn writer(&mut self) -> &mut RunWriter {
        &mut self.writer
    }

    /// The writer, to read its counters.
    pub fn run_writer(&self) -> &RunWriter {
        &self.writer
    }

    /// Counters so far.
    pub fn stats(&self) -> &RecordStats {
        &self.stats
    }

    /// Frames the device's decoder has found so far, valid or not as samples: HMR2300 lines
    /// and frames, IMU400 packets, Z-12 sentences that passed their checksum (a stretch of
    /// them proves the baud rate right even when noise keeps a fix from completing).
    pub fn frames(&self, device: Device) -> u64 {
        match device {
            Device::Mag => self.mag.stats().frames,
            Device::Imu => self.imu.stats().frames,
            Device::Gps => self.gps.stats().frames,
        }
    }

    /// Bytes sent to a device.
    pub fn tx(&mut self, device: Device, t_ns: i64, bytes: &[u8]) -> Result<(), RunError> {
        self.writer.write_tx(device, t_ns, bytes)
    }

    /// Bytes read from a device at `t_ns`: written raw, decoded, the decoded items written and
    /// returned.
    pub fn rx(&mut self, device: Device, t_ns: i64, bytes: &[u8]) -> Result<&[Recorded], RunError> {
        let i = device.index();
        let in_replies = self.replies_until_ns[i].is_some_and(|until| t_ns <= until);
        self.stats.raw_bytes[i] += bytes.len() as u64;
        self.stats.raw_messages[i] += 1;
        self.writer.write_raw(device, t_ns, bytes)?;
        self.out.clear();
        // (kind, detail, a decode error rather than a set-up reply or the start of the stream)
        let mut errors: Vec<(DecodeErrorKind, String, bool)> = Vec::new();
        let mut first = self.before_first_frame[i];
        // One drop before the first frame is forgiven (a partial frame is dropped as one run of
        // bytes); a port that never yields a frame still shows its errors.
        let forgive = |first: &mut bool| in_replies || std::mem::replace(first, false);
        match device {
            Device::Mag => {
                if let Some(before) = self.last_mag_rx_ns.replace(t_ns) {
                    self.mag
                        .stream_paused(super::regenerate::pause_s(before, t_ns));
                }
                for item in self.mag.feed(bytes) {
                    match item {
                        Ok(frame) => {
                            first = false;
                            let msg = MagMessage {
                                field_nt: frame.sample.field_in_sensor_nt(),
                                counts: frame.sample.counts_raw(),
                                saturated: frame.saturated,
                            };
                            self.out.push(Recorded::Mag { t_ns, msg });
                        }
                        Err(e) => errors.push((e.kind(), e.to_string(), !forgive(&mut first))),
                    }
                }
            }
            Device::Imu => {
                for item in self.imu.feed(bytes) {
                    match item {
                        Ok(packet) => {
                            first = false;
                            let s = self.imu_config.to_sample(&packet);
                            let msg = ImuMessage {
                                rate_rps: s.rate_rps,
                                specific_force_mps2: s.specific_force_mps2,
                                temperature_c: s.temperature_c,
                                counter: s.counter,
                            };
                            self.out.push(Recorded::Imu { t_ns, msg });
                        }
                        Err(e) => errors.push((e.kind(), e.to_string(), !forgive(&mut first))),
                    }
                }
            }
            Device::Gps => {
                if !self.date_set {
                    // A Z-12 sends no date (no RMC/ZDA): take it from the host clock.
                    let (y, mo, d, h, mi, sec) = civil_from_unix_ns(t_ns);
                    let ms = ((f64::from(h * 3600 + mi * 60) + sec) * 1000.0) as u32;
                    self.tracker.set_date(
                        Date {
                            year: y,
                            month: mo,
                            day: d,
                        },
                        ms,
                    );
                    self.date_set = true;
                }
                self.last_gps_ns = Some(t_ns);
                for item in self.gps.feed(bytes) {
                    match item {
                        Ok(sentence) => {
                            first = false;
                            if let Some(fix) = self.tracker.update(&sentence) {
                                self.out.push(Recorded::Fix { t_ns, fix });
                            }
                        }
                        Err(e) => errors.push((e.kind(), e.to_string(), !forgive(&mut first))),
                    }
                }
            }
        }
        self.before_first_frame[i] = first;
        for r in &self.out {
            match r {
                Recorded::Mag { t_ns, msg } => self.writer.write_mag(*t_ns, msg)?,
                Recorded::Imu { t_ns, msg } => self.writer.write_imu(*t_ns, msg)?,
                Recorded::Fix { t_ns, fix } => {
                    self.writer
                        .write_fix(*t_ns, fix.time_unix_ns.unwrap_or(*t_ns), fix)?
                }
            }
            self.stats.decoded[i] += 1;
        }
        for (kind, detail, is_error) in errors {
            if is_error {
                self.stats.decode_errors[i] += 1;
                self.writer
                    .write_decode_error(device, t_ns, kind, &detail)?;
            } else {
                self.stats.not_errors[i] += 1;
                let why = if in_replies {
                    "answer to a set-up command"
                } else {
                    "tail of a frame under way when the port opened"
                };
                self.writer.write_log(
                    t_ns,
                    crate::run::LogLevel::Info,
                    NOT_AN_ERROR_LOG_NAME,
                    &format!(
                        "{}: {why}, not a decode error: {kind}: {detail}",
                        device.name()
                    ),
                )?;
            }
        }
        Ok(&self.out)
    }

    /// Metadata entries.
    pub fn put_metadata(
        &mut self,
        name: &str,
        entries: &BTreeMap<String, String>,
    ) -> Result<(), RunError> {
        self.writer.put_metadata(name, entries)
    }

    /// Closes the run file, after the fix of the GPS epoch still open (a receiver whose cycle
    /// end is not learned yet, or a stream cut mid-epoch).
    pub fn finish(mut self) -> Result<RecordStats, RunError> {
        if let Some(t_ns) = self.last_gps_ns {
            self.gps.finish();
            while let Some(item) = self.gps.poll() {
                match item {
                    Ok(sentence) => {
                        if let Some(fix) = self.tracker.update(&sentence) {
                            self.write_final_fix(t_ns, &fix)?;
                        }
                    }
                    Err(e) => {
                        self.stats.decode_errors[2] += 1;
                        self.writer.write_decode_error(
                            Device::Gps,
                            t_ns,
                            e.kind(),
                            &e.to_string(),
                        )?;
                    }
                }
            }
            if let Some(fix) = self.tracker.finish() {
                self.write_final_fix(t_ns, &fix)?;
            }
        }
        let stats = self.stats;
        self.writer.finish()?;
        Ok(stats)
    }

    fn write_final_fix(&mut self, t_ns: i64, fix: &GpsFix) -> Result<(), RunError> {
        self.writer
            .write_fix(t_ns, fix.time_unix_ns.unwrap_or(t_ns), fix)?;
        self.stats.decoded[2] += 1;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::expect_used)]
    use super::*;

    const LINE: &[u8] = b"- 4,030    2,778    3,589  \r";

    fn recorder(name: &str) -> (Recorder, std::path::PathBuf) {
        let dir = std::env::temp_dir().join(format!("adsim-record-{}-{name}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join(name);
        let w = RunWriter::create(&path).unwrap();
        (Recorder::new(w, ImuConfig::default(), 5.0), path)
    }

    #[test]
    fn the_tail_of_a_frame_under_way_at_the_open_is_not_a_decode_error() {
        let (mut rec, path) = recorder("tail.mcap");
        // Joined mid-line, as on any open of a streaming device.
        let mut bytes = b"2,778    3,589  \r".to_vec();
        bytes.extend_from_slice(LINE);
        let t = 1_765_497_600_000_000_000;
        // Without an open (a simulated or imported stream): an error, as before.
        rec.rx(Device::Mag, t, &bytes).unwrap();
        assert_eq!(rec.stats().decode_errors[0], 1);
        rec.port_opened(Device::Mag);
        rec.rx(Device::Mag, t + 1, &bytes[..10]).unwrap();
        rec.rx(Device::Mag, t + 2, &bytes[10..]).unwrap();
        assert_eq!(rec.stats().decode_errors[0], 1, "the tail after the open");
        assert_eq!(rec.stats().not_errors[0], 1);
        assert_eq!(rec.stats().decoded[0], 2);
        // Once a frame decoded, garbage is an error again.
        rec.rx(Device::Mag, t + 3, b"garbage\r").unwrap();
        assert_eq!(rec.stats().decode_errors[0], 2);
        // A port that never yields a frame still shows its errors, after the first.
        rec.port_opened(Device::Mag);
        for k in 0..3 {
            rec.rx(Device::Mag, t + 10 + k, b"garbage\r").unwrap();
        }
        assert_eq!(rec.stats().decode_errors[0], 4);
        rec.finish().unwrap();
        let _ = std::fs::remove_dir_all(path.parent().unwrap());
    }

    #[test]
    fn answers_to_the_set_up_are_not_decode_errors_inside_their_window_only() {
        let (mut rec, path) = recorder("replies.mcap");
        let t = 1_765_497_600_000_000_000;
        rec.expect_setup_replies(Device::Mag, Some(i64::MAX));
        rec.rx(Device::Mag, t, b"OK\r").unwrap();
        rec.rx(Device::Mag, t + 1, LINE).unwrap();
        rec.rx(Device::Mag, t + 2, b"OK\r").unwrap();
        rec.expect_setup_replies(Device::Mag, Some(t + 10));
        rec.rx(Device::Mag, t + 5, b"ASCII ON\r").unwrap();
        assert_eq!(rec.stats().decode_errors[0], 0);
        assert_eq!(rec.stats().not_errors[0], 3);
        // (A drop is reported when the next frame shows where it ends.)
        rec.rx(Device::Mag, t + 11, &[b"OK\r", LINE].concat())
            .unwrap();
        assert_eq!(rec.stats().decode_errors[0], 1, "after the window");
        rec.finish().unwrap();
        let _ = std::fs::remove_dir_all(path.parent().unwrap());
    }
}
