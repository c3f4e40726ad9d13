//! The MCAP run file: one `.mcap` per run, with the fixed channels of DESIGN.md.
//!
//! **Design decision:** every byte read from a device is kept (`/…/raw`, one message per read),
//! and every decoded channel is a function of those bytes, so a decoder fix can be applied to an
//! old run ([`regenerate_decoded`]). Messages are JSON with `jsonschema` schemas (listed in
//! `crates/adsim-io/SCHEMAS.md`); the Foxglove ones are the published Foxglove schemas, so
//! Foxglove's Map, 3D and Log panels work on a run as it is.
//!
//! Writing: [`RunWriter`] closes a chunk at least once a second, by log time and by wall clock,
//! so a killed logger loses at most about one second ([`RunWriter::poll_flush`] lets an idle
//! loop keep that promise). Reading: [`RunReader`] streams in bounded memory, in file order,
//! reads a truncated file up to the cut and says so ([`RunReader::truncated`]); a bad message is
//! an error item naming its topic and log time, and the iteration goes on.
//!
//! Time: `log_time` is the host receive time of a frame's last byte, ns since the Unix epoch
//! (UTC); `publish_time` is the device's own time where it has one (GPS UTC), else `log_time`.

mod channel;
pub(crate) mod fastjson;
mod mcap_file;
#[cfg(feature = "sim")]
pub(crate) use mcap_file::{Calls, McapFile};
mod reader;
pub mod record;
mod recover;
mod regenerate;
pub mod schema;
pub mod truth;
mod writer;

pub use channel::{AttitudeKind, Device, TopicKind, frame, topic};
pub use reader::{
    KeptPayload, ProgressFn, RawMessage, ReadProgress, RunAttachment, RunMessage, RunMetadata,
    RunReader, StoredMessage,
};
pub use recover::{RecoverSummary, recover};
pub use regenerate::{
    Decoded, FrameDecoder, GpsRawDecoder, ImuRawDecoder, MagRawDecoder, RawDecoder,
    RegenerateOptions, RegenerateSummary, regenerate_decoded, regenerate_decoded_with,
};
pub use schema::{
    AttitudeFlags, AttitudeMessage, FixMessage, ImuMessage, LogLevel, MagMessage, SchemaDef,
};
pub use truth::{Truth, TruthSensor, TruthSource};
pub use writer::{FLUSH_INTERVAL_NS, RunWriter, WRITE_QUEUE_BATCHES, WRITER_LOG_NAME, WriteTap};

/// The GPS fix of the run API (`/gps/fix`) is the Z-12 tracker's fix.
pub use crate::protocol::z12::GpsFix;

/// What went wrong with a run file.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum RunError {
    /// Opening, reading or writing the file.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The MCAP layer refused a record.
    #[error("{path}: MCAP: {source}")]
    Mcap {
        /// The file.
        path: String,
        /// The MCAP error.
        source: mcap::McapError,
    },
    /// The file does not start with the MCAP magic.
    #[error("{path}: not an MCAP file (bad magic)")]
    NotMcap {
        /// The file.
        path: String,
    },
    /// A message whose payload does not decode; the iteration goes on after it.
    #[error("bad message on {topic} at log time {log_time_ns} ns: {reason}")]
    BadMessage {
        /// Its topic.
        topic: String,
        /// Its log time, ns since the Unix epoch.
        log_time_ns: i64,
        /// What was wrong.
        reason: String,
    },
    /// A time before the Unix epoch (MCAP times are unsigned).
    #[error("time {t_ns} ns is before the Unix epoch")]
    NegativeTime {
        /// The time given.
        t_ns: i64,
    },
    /// A truth topic suffix that is empty or not a plain path.
    #[error("bad truth topic suffix {suffix:?}")]
    BadTopic {
        /// The suffix given.
        suffix: String,
    },
    /// The writer was already finished or failed.
    #[error("{path}: the run writer is finished")]
    Finished {
        /// The file.
        path: String,
    },
    /// Writing the file failed mid-run (disk full, storage removed) and the writer went on
    /// without it ([`RunWriter::keep_going_on_storage_failure`]): the file reads back up to the
    /// last chunk written before the failure; it has no summary.
    #[error(
        "{path}: recording stopped at log time {failed_at_ns} ns: {reason}; {lost_messages} messages after it were not recorded (the file reads back up to the failure)"
    )]
    StorageFailed {
        /// The file.
        path: String,
        /// The first error, as the OS or the MCAP layer said it.
        reason: String,
        /// Log time of the first message that could not be written, ns since the Unix epoch.
        failed_at_ns: i64,
        /// Messages given to the writer after the failure.
        lost_messages: u64,
    },
}

#[cfg(test)]
#[allow(clippy::expect_used, clippy::panic)]
mod tests {
    /// The Python bindings keep readers and writers in `Mutex`es inside `#[pyclass]`es.
    #[test]
    fn reader_and_writer_are_send() {
        fn send<T: Send>() {}
        send::<super::RunReader>();
        send::<super::RunWriter>();
        send::<super::RunMessage>();
    }

    /// `/dev/full` fails every write with ENOSPC: a full disk from the first byte.
    #[test]
    fn a_writer_told_to_keep_going_survives_a_full_disk_and_says_so_at_finish() {
        use super::{Device, LogLevel, RunError, RunWriter};
        let full = std::path::Path::new("/dev/full");
        if !full.exists() {
            return;
        }
        let mut w = RunWriter::create(full).expect("/dev/full opens");
        w.keep_going_on_storage_failure();
        let t0 = 1_700_000_000_000_000_000i64;
        // Enough messages, over more than a second of log time, to force chunk flushes.
        for i in 0..5000i64 {
            let t = t0 + i * 1_000_000;
            w.write_raw(Device::Mag, t, b"+  1234 -  5678 + 9012\r")
                .expect("a kept-going write never fails");
            w.write_log(t, LogLevel::Info, "test", "line")
                .expect("nor a log");
        }
        w.flush().expect("nor a flush");
        let (reason, at) = w.storage_failure().expect("the failure is kept");
        assert!(reason.contains("No space left"), "{reason}");
        assert!(at >= t0);
        assert!(w.lost_messages() > 0);
        match w.finish() {
            Err(RunError::StorageFailed { lost_messages, .. }) => assert!(lost_messages > 0),
            other => panic!("finish after a storage failure: {other:?}"),
        }
    }

    /// A burst faster than the writing thread: an offline writer waits and records all of it;
    /// a live one (keep going) may drop, and then every message given is either in the file or
    /// counted as dropped, and `/log` says so.
    #[test]
    fn a_burst_is_recorded_whole_offline_and_what_a_live_writer_drops_is_counted_and_logged() {
        use super::{Device, RunMessage, RunReader, RunWriter, WRITER_LOG_NAME};
        let dir = std::env::temp_dir().join(format!("adsim-writer-burst-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("temp dir");
        let t0 = 1_700_000_000_000_000_000i64;
        let n = 30_000i64;
        for keep_going in [false, true] {
            let path = dir.join(format!("burst-{keep_going}.mcap"));
            let mut w = RunWriter::create(&path).expect("create");
            if keep_going {
                w.keep_going_on_storage_failure();
            }
            // 10 kHz of log time: a flush (chunk compression) every 10 000 messages.
            for i in 0..n {
                w.write_raw(Device::Mag, t0 + i * 100_000, b"+  1234 -  5678 + 9012\r")
                    .expect("write");
            }
            let dropped = w.dropped_messages();
            w.finish().expect("finish");
            let mut raw = 0u64;
            let mut said = None;
            let mut tf = 0u64;
            for m in RunReader::open(&path).expect("open") {
                match m.expect("message") {
                    RunMessage::Raw { .. } => raw += 1,
                    RunMessage::Transform { .. } => tf += 1,
                    RunMessage::Log { name, message, .. } if name == WRITER_LOG_NAME => {
                        said = Some(message);
                    }
                    other => panic!("unexpected {other:?}"),
                }
            }
            if !keep_going {
                assert_eq!((raw, dropped, said), (n as u64, 0, None));
                continue;
            }
            // The static /tf (once a second of log time) is dropped like any message.
            assert_eq!(raw + tf + dropped, n as u64 + 3, "{raw} {tf} {dropped}");
            if dropped > 0 {
                let said = said.expect("the drops are said on /log");
                assert!(said.contains("messages from log time"), "{said}");
            }
        }
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_writer_not_told_to_keep_going_fails_on_a_full_disk() {
        use super::{Device, RunWriter};
        let full = std::path::Path::new("/dev/full");
        if !full.exists() {
            return;
        }
        let mut w = RunWriter::create(full).expect("/dev/full opens");
        let t0 = 1_700_000_000_000_000_000i64;
        let failed = (0..5000i64)
            .map(|i| w.write_raw(Device::Mag, t0 + i * 1_000_000, b"+  1234 -  5678\r"))
            .any(|r| r.is_err())
            || w.flush().is_err();
        assert!(failed, "an offline writer reports the full disk");
    }
}
