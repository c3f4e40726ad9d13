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
mod reader;
mod recover;
mod regenerate;
pub mod schema;
mod writer;

pub use channel::{AttitudeKind, Device, TopicKind, frame, topic};
pub use reader::{RawMessage, RunAttachment, RunMessage, RunMetadata, RunReader, StoredMessage};
pub use recover::{RecoverSummary, recover};
pub use regenerate::{
    Decoded, FrameDecoder, GpsRawDecoder, ImuRawDecoder, MagRawDecoder, RawDecoder,
    RegenerateOptions, RegenerateSummary, regenerate_decoded, regenerate_decoded_with,
};
pub use schema::{
    AttitudeFlags, AttitudeMessage, FixMessage, ImuMessage, LogLevel, MagMessage, SchemaDef,
};
pub use writer::{FLUSH_INTERVAL_NS, RunWriter};

/// The GPS fix of the run API (`/gps/fix`) is the Z-12 tracker's fix.
pub use crate::z12::GpsFix;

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
}

#[cfg(test)]
mod tests {
    /// The Python bindings keep readers and writers in `Mutex`es inside `#[pyclass]`es.
    #[test]
    fn reader_and_writer_are_send() {
        fn send<T: Send>() {}
        send::<super::RunReader>();
        send::<super::RunWriter>();
        send::<super::RunMessage>();
    }
}
