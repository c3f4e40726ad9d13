//! [`RunReader`]: streams a run in bounded memory, up to a truncation.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufReader, Read};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, sync_channel};
use std::sync::{Arc, RwLock};
use std::thread::JoinHandle;

use std::borrow::Cow;

use base64::Engine as _;
use serde::Deserialize;

use super::channel::{AttitudeKind, Device, TopicKind};
use super::schema::{
    AttitudeMessage, FrameTransform, ImuMessage, LocationFix, Log, LogLevel, MagMessage,
};
use super::{GpsFix, RunError, fastjson};

const MCAP_MAGIC: &[u8; 8] = b"\x89MCAP0\r\n";
const READ_BUFFER_BYTES: usize = 1 << 16;
/// No record of a run comes near this; a damaged length field must not make the reader try
/// to allocate it.
const RECORD_LENGTH_LIMIT_BYTES: usize = 256 << 20;

/// The most the reading loops hand the `mcap` crate's sans-io reader for one read. It asks for
/// a whole record at once and zero-fills what it asks for before the read, so a damaged length
/// field (a cut or corrupt file) would make it allocate and clear up to the record limit for
/// bytes the file does not have; a bounded request grows its buffer only by what is read.
const READ_REQUEST_BYTES: usize = READ_BUFFER_BYTES;

pub(crate) fn reader_options() -> mcap::sans_io::LinearReaderOptions {
    mcap::sans_io::LinearReaderOptions::default()
        .with_validate_chunk_crcs(true)
        .with_record_length_limit(RECORD_LENGTH_LIMIT_BYTES)
}

/// One message of a run, decoded by topic.
#[derive(Clone, Debug, PartialEq)]
#[non_exhaustive]
pub enum RunMessage {
    /// Bytes read from a device.
    Raw {
        /// The device.
        device: Device,
        /// Host receive time of the read's last byte, ns since the Unix epoch.
        log_time_ns: i64,
        /// The bytes.
        bytes: Vec<u8>,
    },
    /// Bytes sent to a device.
    Tx {
        /// The device.
        device: Device,
        /// Host time of the write, ns.
        log_time_ns: i64,
        /// The bytes.
        bytes: Vec<u8>,
    },
    /// `/mag`.
    Mag {
        /// Log time, ns.
        log_time_ns: i64,
        /// The sample.
        msg: MagMessage,
    },
    /// `/imu`.
    Imu {
        /// Log time, ns.
        log_time_ns: i64,
        /// The sample.
        msg: ImuMessage,
    },
    /// `/gps/fix`.
    Fix {
        /// Log time, ns.
        log_time_ns: i64,
        /// The fix's UTC time (or the log time), ns.
        publish_time_ns: i64,
        /// The fix.
        fix: GpsFix,
    },
    /// `/gps/location`.
    Location {
        /// Log time, ns.
        log_time_ns: i64,
        /// The Foxglove location.
        location: LocationFix,
    },
    /// `/attitude/…`.
    Attitude {
        /// Which channel.
        kind: AttitudeKind,
        /// Log time, ns.
        log_time_ns: i64,
        /// The solution.
        msg: AttitudeMessage,
    },
    /// `/tf`.
    Transform {
        /// Log time, ns.
        log_time_ns: i64,
        /// The transform.
        transform: FrameTransform,
    },
    /// `/log`.
    Log {
        /// Log time, ns.
        log_time_ns: i64,
        /// Severity.
        level: LogLevel,
        /// Who logged it.
        name: String,
        /// The text.
        message: String,
    },
    /// `/truth/<topic_suffix>`.
    Truth {
        /// The part after `/truth/`.
        topic_suffix: String,
        /// Log time, ns.
        log_time_ns: i64,
        /// The payload.
        value: serde_json::Value,
    },
    /// A topic adsim does not know (kept, never an error).
    Other {
        /// Its topic.
        topic: String,
        /// Log time, ns.
        log_time_ns: i64,
    },
}

impl RunMessage {
    /// The log time of any message, ns.
    pub fn log_time_ns(&self) -> i64 {
        match self {
            RunMessage::Raw { log_time_ns, .. }
            | RunMessage::Tx { log_time_ns, .. }
            | RunMessage::Mag { log_time_ns, .. }
            | RunMessage::Imu { log_time_ns, .. }
            | RunMessage::Fix { log_time_ns, .. }
            | RunMessage::Location { log_time_ns, .. }
            | RunMessage::Attitude { log_time_ns, .. }
            | RunMessage::Transform { log_time_ns, .. }
            | RunMessage::Log { log_time_ns, .. }
            | RunMessage::Truth { log_time_ns, .. }
            | RunMessage::Other { log_time_ns, .. } => *log_time_ns,
        }
    }
}

/// A message as stored: topic, schema, times and payload bytes, not yet decoded.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RawMessage {
    /// The topic.
    pub topic: String,
    /// The schema name, if the channel has one.
    pub schema_name: Option<String>,
    /// The message encoding (`json` for adsim's channels).
    pub message_encoding: String,
    /// Log time, ns since the Unix epoch.
    pub log_time_ns: i64,
    /// Publish time, ns since the Unix epoch.
    pub publish_time_ns: i64,
    /// The payload.
    pub data: Vec<u8>,
}

impl RawMessage {
    /// Decodes the payload by topic. Unknown topics give [`RunMessage::Other`].
    pub fn decode(&self) -> Result<RunMessage, RunError> {
        Payload {
            kind: &TopicKind::of(&self.topic),
            topic: &self.topic,
            message_encoding: &self.message_encoding,
            log_time_ns: self.log_time_ns,
            publish_time_ns: self.publish_time_ns,
            data: &self.data,
        }
        .decode()
    }

    /// The bytes of a `…/raw` or `…/tx` message.
    pub fn bytes(&self) -> Result<Vec<u8>, RunError> {
        Payload {
            kind: &TopicKind::Other,
            topic: &self.topic,
            message_encoding: &self.message_encoding,
            log_time_ns: self.log_time_ns,
            publish_time_ns: self.publish_time_ns,
            data: &self.data,
        }
        .bytes()
    }
}

/// A message of a run borrowed from the reader ([`RunReader::next_stored`]): its channel,
/// classified once per channel rather than per message, its times, and the payload as stored,
/// not yet decoded and not copied. Decode it, parse a part of it, or skip it.
#[derive(Clone, Copy, Debug)]
pub struct StoredMessage<'r> {
    channel: &'r ChannelInfo,
    log_time_ns: i64,
    publish_time_ns: i64,
    data: &'r [u8],
}

impl<'r> StoredMessage<'r> {
    /// What its topic holds.
    pub fn kind(&self) -> &'r TopicKind {
        &self.channel.kind
    }

    /// Its topic.
    pub fn topic(&self) -> &'r str {
        &self.channel.topic
    }

    /// Log time, ns since the Unix epoch.
    pub fn log_time_ns(&self) -> i64 {
        self.log_time_ns
    }

    /// Publish time, ns since the Unix epoch.
    pub fn publish_time_ns(&self) -> i64 {
        self.publish_time_ns
    }

    /// The channel's message encoding (`json` for adsim's channels).
    pub fn message_encoding(&self) -> &'r str {
        &self.channel.message_encoding
    }

    /// The payload as stored (JSON for adsim's channels).
    pub fn data(&self) -> &'r [u8] {
        self.data
    }

    /// Decodes the payload by topic, as [`RawMessage::decode`].
    pub fn decode(&self) -> Result<RunMessage, RunError> {
        self.payload().decode()
    }

    /// The payload as text when it is JSON (what serde_json reads as a value) in UTF-8, for a
    /// caller that hands the text on (Python's truth channels); `None` otherwise. The writer's
    /// compact JSON is checked by a cursor (`fastjson::plain_json`), anything else by
    /// serde_json.
    pub fn json_text(&self) -> Option<&'r str> {
        json_text(self.data)
    }

    /// Parses the JSON payload as `T` (which may borrow from it), for a caller that needs one
    /// part of a message; errors as [`RunMessage`] decoding gives them.
    pub fn json<T: Deserialize<'r>>(&self) -> Result<T, RunError> {
        self.payload().json()
    }

    /// The bytes of a `…/raw` or `…/tx` message (what [`RunMessage::Raw`] and
    /// [`RunMessage::Tx`] hold), appended to `out` instead of put in a vector of their own:
    /// a reader that keeps every chunk keeps them in one buffer. Errors as
    /// [`decode`](Self::decode) gives them (a message encoding other than JSON, bad JSON, bad
    /// base64); on an error `out` is left as it was.
    pub fn append_bytes(&self, out: &mut Vec<u8>) -> Result<(), RunError> {
        self.payload().append_json_bytes(out)
    }

    /// An owned copy, as [`RunReader::next_raw`] gives it.
    pub fn to_raw(&self) -> RawMessage {
        RawMessage {
            topic: self.channel.topic.clone(),
            schema_name: self.channel.schema_name.clone(),
            message_encoding: self.channel.message_encoding.clone(),
            log_time_ns: self.log_time_ns,
            publish_time_ns: self.publish_time_ns,
            data: self.data.to_vec(),
        }
    }

    fn payload(&self) -> Payload<'r> {
        Payload {
            kind: &self.channel.kind,
            topic: &self.channel.topic,
            message_encoding: &self.channel.message_encoding,
            log_time_ns: self.log_time_ns,
            publish_time_ns: self.publish_time_ns,
            data: self.data,
        }
    }
}

/// A message's payload kept out of the reader (a copy of [`StoredMessage::data`]), with its
/// channel's kind, topic and encoding and its times: decoded later exactly as the reader's
/// message would have been ([`StoredMessage::decode`], [`json_text`](StoredMessage::json_text),
/// [`append_bytes`](StoredMessage::append_bytes): the same code, the same values and errors).
/// Python's `read_run` keeps the raw, tx and truth payloads so and decodes them on the first
/// look, since most callers never look.
#[derive(Clone, Copy, Debug)]
pub struct KeptPayload<'a> {
    /// What its topic holds.
    pub kind: &'a TopicKind,
    /// Its topic.
    pub topic: &'a str,
    /// Its channel's message encoding.
    pub message_encoding: &'a str,
    /// Log time, ns since the Unix epoch.
    pub log_time_ns: i64,
    /// Publish time, ns since the Unix epoch.
    pub publish_time_ns: i64,
    /// The payload as stored.
    pub data: &'a [u8],
}

impl<'a> KeptPayload<'a> {
    /// As [`StoredMessage::decode`].
    pub fn decode(&self) -> Result<RunMessage, RunError> {
        self.payload().decode()
    }

    /// As [`StoredMessage::json_text`].
    pub fn json_text(&self) -> Option<&'a str> {
        json_text(self.data)
    }

    /// As [`StoredMessage::append_bytes`].
    pub fn append_bytes(&self, out: &mut Vec<u8>) -> Result<(), RunError> {
        self.payload().append_json_bytes(out)
    }

    fn payload(&self) -> Payload<'a> {
        Payload {
            kind: self.kind,
            topic: self.topic,
            message_encoding: self.message_encoding,
            log_time_ns: self.log_time_ns,
            publish_time_ns: self.publish_time_ns,
            data: self.data,
        }
    }
}

/// The payload as text when it is JSON in UTF-8 ([`StoredMessage::json_text`]).
fn json_text(data: &[u8]) -> Option<&str> {
    let json =
        fastjson::plain_json(data) || serde_json::from_slice::<serde::de::IgnoredAny>(data).is_ok();
    json.then(|| std::str::from_utf8(data).ok()).flatten()
}

/// The payload of `adsim.RawBytes` as it lies in the message: the base64 text borrowed (JSON
/// strings of base64 have no escapes, so nothing is copied before decoding).
#[derive(Deserialize)]
struct RawBytesRef<'a> {
    #[serde(borrow)]
    data: Cow<'a, str>,
}

/// One payload with what decoding it needs, borrowed from a [`RawMessage`] or the reader.
struct Payload<'a> {
    kind: &'a TopicKind,
    topic: &'a str,
    message_encoding: &'a str,
    log_time_ns: i64,
    publish_time_ns: i64,
    data: &'a [u8],
}

impl<'a> Payload<'a> {
    fn decode(&self) -> Result<RunMessage, RunError> {
        let kind = self.kind;
        let t = self.log_time_ns;
        if *kind != TopicKind::Other && self.message_encoding != "json" {
            return Err(self.bad(format!(
                "message encoding {:?}, expected \"json\"",
                self.message_encoding
            )));
        }
        Ok(match kind {
            TopicKind::Raw(device) => RunMessage::Raw {
                device: *device,
                log_time_ns: t,
                bytes: self.bytes()?,
            },
            TopicKind::Tx(device) => RunMessage::Tx {
                device: *device,
                log_time_ns: t,
                bytes: self.bytes()?,
            },
            // The writer's shape by the fast path; anything else (and every error) by serde.
            TopicKind::Mag => RunMessage::Mag {
                log_time_ns: t,
                msg: match fastjson::mag(self.data) {
                    Some(msg) => msg,
                    None => self.json()?,
                },
            },
            TopicKind::Imu => RunMessage::Imu {
                log_time_ns: t,
                msg: match fastjson::imu(self.data) {
                    Some(msg) => msg,
                    None => self.json()?,
                },
            },
            TopicKind::Fix => RunMessage::Fix {
                log_time_ns: t,
                publish_time_ns: self.publish_time_ns,
                fix: self.json()?,
            },
            TopicKind::Location => RunMessage::Location {
                log_time_ns: t,
                location: self.json()?,
            },
            TopicKind::Attitude(kind) => RunMessage::Attitude {
                kind: *kind,
                log_time_ns: t,
                msg: self.json()?,
            },
            TopicKind::Transform => RunMessage::Transform {
                log_time_ns: t,
                transform: self.json()?,
            },
            TopicKind::Log => {
                let log: Log = self.json()?;
                RunMessage::Log {
                    log_time_ns: t,
                    level: log.level,
                    name: log.name,
                    message: log.message,
                }
            }
            TopicKind::Truth(topic_suffix) => RunMessage::Truth {
                topic_suffix: topic_suffix.clone(),
                log_time_ns: t,
                value: self.json()?,
            },
            TopicKind::Other => RunMessage::Other {
                topic: self.topic.to_owned(),
                log_time_ns: t,
            },
        })
    }

    /// The base64 text of a raw or tx message: the writer's shape by the fast path, anything
    /// else (and every error) by serde.
    fn base64_text(&self) -> Result<Cow<'a, [u8]>, RunError> {
        if let Some(text) = fastjson::raw_base64(self.data) {
            return Ok(Cow::Borrowed(text));
        }
        let raw: RawBytesRef<'_> = self.json()?;
        Ok(match raw.data {
            Cow::Borrowed(s) => Cow::Borrowed(s.as_bytes()),
            Cow::Owned(s) => Cow::Owned(s.into_bytes()),
        })
    }

    fn bytes(&self) -> Result<Vec<u8>, RunError> {
        let text = self.base64_text()?;
        base64::engine::general_purpose::STANDARD
            .decode(&*text)
            .map_err(|e| self.bad(format!("base64: {e}")))
    }

    /// [`Payload::append_bytes`] for a JSON message; any other encoding is refused.
    fn append_json_bytes(&self, out: &mut Vec<u8>) -> Result<(), RunError> {
        if self.message_encoding != "json" {
            return Err(self.bad(format!(
                "message encoding {:?}, expected \"json\"",
                self.message_encoding
            )));
        }
        self.append_bytes(out)
    }

    fn append_bytes(&self, out: &mut Vec<u8>) -> Result<(), RunError> {
        let text = self.base64_text()?;
        let before = out.len();
        base64::engine::general_purpose::STANDARD
            .decode_vec(&*text, out)
            .map_err(|e| {
                out.truncate(before);
                self.bad(format!("base64: {e}"))
            })
    }

    fn json<T: Deserialize<'a>>(&self) -> Result<T, RunError> {
        serde_json::from_slice(self.data).map_err(|e| self.bad(format!("JSON: {e}")))
    }

    fn bad(&self, reason: String) -> RunError {
        RunError::BadMessage {
            topic: self.topic.to_owned(),
            log_time_ns: self.log_time_ns,
            reason,
        }
    }
}

/// What the reader keeps of a channel: its names and its classification, made once when the
/// channel is first seen, so a message costs no string copy or topic comparison.
#[derive(Debug)]
pub(crate) struct ChannelInfo {
    kind: TopicKind,
    topic: String,
    schema_name: Option<String>,
    message_encoding: String,
}

impl ChannelInfo {
    fn of(channel: &mcap::Channel<'_>) -> ChannelInfo {
        ChannelInfo {
            kind: TopicKind::of(&channel.topic),
            topic: channel.topic.clone(),
            schema_name: channel.schema.as_ref().map(|s| s.name.clone()),
            message_encoding: channel.message_encoding.clone(),
        }
    }
}

/// A metadata record of a run.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RunMetadata {
    /// Its name.
    pub name: String,
    /// Its entries.
    pub entries: BTreeMap<String, String>,
}

/// An attachment of a run.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RunAttachment {
    /// Its name (`cal.json`).
    pub name: String,
    /// Its media type.
    pub media_type: String,
    /// Its log time, ns.
    pub log_time_ns: i64,
    /// Its content.
    pub data: Vec<u8>,
}

impl RunAttachment {
    /// The content parsed as JSON.
    pub fn json(&self) -> Result<serde_json::Value, RunError> {
        serde_json::from_slice(&self.data).map_err(|e| RunError::BadMessage {
            topic: format!("attachment {}", self.name),
            log_time_ns: self.log_time_ns,
            reason: format!("JSON: {e}"),
        })
    }
}

/// How far the reading of one run file is, for a progress display.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ReadProgress<'a> {
    /// The file.
    pub path: &'a Path,
    /// Tells readers apart: unique per [`RunReader::open`] in the process (one file read twice
    /// is two passes).
    pub reader_id: u64,
    /// Bytes of the file read so far.
    pub bytes_read: u64,
    /// The file's size in bytes.
    pub file_len: u64,
    /// The reader is done: at the end of the file, at a cut, or dropped.
    pub finished: bool,
}

/// A progress callback of [`RunReader`]: called as the file is read, from the reading thread.
pub type ProgressFn = Arc<dyn Fn(&ReadProgress<'_>) + Send + Sync>;

/// The process-wide observer: called for every reader opened after it is set.
static PROGRESS_OBSERVER: RwLock<Option<ProgressFn>> = RwLock::new(None);

/// Serial of the next reader (for [`ReadProgress::reader_id`]).
static NEXT_READER_ID: AtomicU64 = AtomicU64::new(1);

/// Progress is reported at most every this many bytes (and at the end): cheap per message.
const PROGRESS_STEP_BYTES: u64 = 256 << 10;

/// Counts the bytes pulled from the file, for progress and truncation reports.
struct CountingReader<R> {
    inner: R,
    count: Arc<AtomicU64>,
}

impl<R: Read> Read for CountingReader<R> {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        let n = self.inner.read(buf)?;
        self.count.fetch_add(n as u64, Ordering::Relaxed);
        Ok(n)
    }
}

/// Streams the messages of a run in file order (log-time order for adsim's own files), in
/// memory bounded by the largest chunk. As an iterator it yields `Ok(message)` for each
/// message and `Err(RunError::BadMessage)` for each payload that does not decode, then goes on;
/// it ends at the end of the file or at the first point the file cannot be read past, which
/// [`RunReader::truncated`] then describes.
pub struct RunReader {
    /// Blocks of records from the reading thread, in file order.
    blocks: Receiver<Block>,
    thread: Option<JoinHandle<()>>,
    /// The block being walked, and where in it.
    block: Vec<u8>,
    pos: usize,
    /// Schemas and channels as the file defines them (a differing redefinition is refused).
    accumulator: mcap::read::ChannelAccumulator<'static>,
    /// The channels seen so far, by id (ids are dense from 1 in adsim's files).
    channels: Vec<Option<Box<ChannelInfo>>>,
    path: PathBuf,
    file_len: u64,
    bytes_read: Arc<AtomicU64>,
    messages: u64,
    truncated: Option<String>,
    done: bool,
    reader_id: u64,
    progress: Vec<ProgressFn>,
    next_progress_at: u64,
    progress_finished: bool,
}

/// What the reading thread hands over: records framed as in MCAP (opcode, u64 length, body).
enum Block {
    /// A chunk's records, decompressed and checked, or a record outside chunks.
    Records(Vec<u8>),
    /// The end: `None` at a clean end of the file, else what stopped the reading.
    End(Option<String>),
}

/// Blocks the reading thread may be ahead by (each at most one chunk, about 1 MiB).
const BLOCKS_AHEAD: usize = 2;

/// The reading thread: reads the file, decompresses and checks each chunk, hands the records
/// on. Decompression runs beside the decoding of the previous chunk.
fn read_blocks(mut source: CountingReader<BufReader<File>>, blocks: &SyncSender<Block>) {
    let mut reader =
        mcap::sans_io::LinearReader::new_with_options(reader_options().with_emit_chunks(true));
    let mut past_data_end = false;
    let mut decompressor: Option<zstd::bulk::Decompressor<'static>> = None;
    loop {
        let block = match reader.next_event() {
            None => Block::End(None),
            Some(Err(e)) => Block::End(Some(e.to_string())),
            Some(Ok(mcap::sans_io::LinearReadEvent::ReadRequest(need))) => {
                let n = loop {
                    match source.read(reader.insert(need.min(READ_REQUEST_BYTES))) {
                        Ok(n) => break Ok(n),
                        Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
                        Err(e) => break Err(e),
                    }
                };
                match n {
                    Ok(n) => {
                        reader.notify_read(n);
                        continue;
                    }
                    Err(e) => Block::End(Some(mcap::McapError::from(e).to_string())),
                }
            }
            Some(Ok(mcap::sans_io::LinearReadEvent::Record { opcode, data })) => {
                // The summary repeats schemas and channels: what follows the data end is not
                // read again (the reader still checks the file's end).
                if past_data_end {
                    continue;
                }
                match opcode {
                    mcap::records::op::DATA_END => {
                        past_data_end = true;
                        continue;
                    }
                    mcap::records::op::CHUNK => match unchunk(data, &mut decompressor) {
                        Ok(records) => Block::Records(records),
                        Err(e) => Block::End(Some(e.to_string())),
                    },
                    mcap::records::op::SCHEMA
                    | mcap::records::op::CHANNEL
                    | mcap::records::op::MESSAGE => {
                        let mut framed = Vec::with_capacity(9 + data.len());
                        framed.push(opcode);
                        framed.extend_from_slice(&(data.len() as u64).to_le_bytes());
                        framed.extend_from_slice(data);
                        Block::Records(framed)
                    }
                    _ => continue,
                }
            }
        };
        let end = matches!(block, Block::End(_));
        if blocks.send(block).is_err() || end {
            return;
        }
    }
}

/// A chunk record's records: decompressed, their CRC checked (when the file has one).
fn unchunk(
    body: &[u8],
    decompressor: &mut Option<zstd::bulk::Decompressor<'static>>,
) -> Result<Vec<u8>, mcap::McapError> {
    let mcap::records::Record::Chunk { header, data } =
        mcap::parse_record(mcap::records::op::CHUNK, body)?
    else {
        return Err(mcap::McapError::DecompressionError(
            "not a chunk record".into(),
        ));
    };
    let size = usize::try_from(header.uncompressed_size)
        .ok()
        .filter(|&n| n <= RECORD_LENGTH_LIMIT_BYTES)
        .ok_or(mcap::McapError::RecordTooLarge {
            opcode: mcap::records::op::CHUNK,
            len: header.uncompressed_size,
        })?;
    let records = match header.compression.as_str() {
        "" => data.into_owned(),
        "zstd" => {
            let d = match decompressor {
                Some(d) => d,
                None => decompressor.insert(
                    zstd::bulk::Decompressor::new()
                        .map_err(|e| mcap::McapError::DecompressionError(e.to_string()))?,
                ),
            };
            d.decompress(&data, size)
                .map_err(|e| mcap::McapError::DecompressionError(e.to_string()))?
        }
        other => return Err(mcap::McapError::UnsupportedCompression(other.to_owned())),
    };
    if records.len() != size {
        return Err(mcap::McapError::DecompressionError(format!(
            "chunk decompressed to {} bytes, its header says {size}",
            records.len()
        )));
    }
    if header.uncompressed_crc != 0 {
        let calculated = crc32fast::hash(&records);
        if calculated != header.uncompressed_crc {
            return Err(mcap::McapError::BadChunkCrc {
                saved: header.uncompressed_crc,
                calculated,
            });
        }
    }
    Ok(records)
}

/// A message record found by [`RunReader::advance`]: channel id, log and publish times, where
/// its payload lies in the current block.
type NextMessage = (u16, u64, u64, std::ops::Range<usize>);

/// The opcode and body range of the record at `pos` of a block, if it fits.
#[inline]
fn record_at(block: &[u8], pos: usize) -> Option<(u8, std::ops::Range<usize>)> {
    let opcode = *block.get(pos)?;
    let len = block.get(pos + 1..pos + 9)?;
    let len = usize::try_from(u64::from_le_bytes(len.try_into().ok()?)).ok()?;
    let start = pos + 9;
    let end = start.checked_add(len).filter(|&e| e <= block.len())?;
    Some((opcode, start..end))
}

impl RunReader {
    /// Opens a run; fails if the file cannot be opened or is not MCAP.
    pub fn open(path: &Path) -> Result<RunReader, RunError> {
        let io_err = |source| RunError::Io {
            path: path.display().to_string(),
            source,
        };
        let mut file = File::open(path).map_err(io_err)?;
        let file_len = file.metadata().map_err(io_err)?.len();
        let mut magic = [0u8; 8];
        let mut got = 0;
        while got < magic.len() {
            match file.read(&mut magic[got..]).map_err(io_err)? {
                0 => break,
                n => got += n,
            }
        }
        if &magic[..got] != MCAP_MAGIC {
            return Err(RunError::NotMcap {
                path: path.display().to_string(),
            });
        }
        let file = File::open(path).map_err(io_err)?;
        let bytes_read = Arc::new(AtomicU64::new(0));
        let source = CountingReader {
            inner: BufReader::with_capacity(READ_BUFFER_BYTES, file),
            count: Arc::clone(&bytes_read),
        };
        let observer = PROGRESS_OBSERVER
            .read()
            .map(|o| o.clone())
            .unwrap_or_else(|poisoned| poisoned.into_inner().clone());
        let (tx, blocks) = sync_channel(BLOCKS_AHEAD);
        let thread = std::thread::Builder::new()
            .name("adsim-run-reader".into())
            .spawn(move || read_blocks(source, &tx))
            .map_err(io_err)?;
        Ok(RunReader {
            blocks,
            thread: Some(thread),
            block: Vec::new(),
            pos: 0,
            accumulator: mcap::read::ChannelAccumulator::default(),
            channels: Vec::new(),
            path: path.to_path_buf(),
            file_len,
            bytes_read,
            messages: 0,
            truncated: None,
            done: false,
            reader_id: NEXT_READER_ID.fetch_add(1, Ordering::Relaxed),
            progress: observer.into_iter().collect(),
            next_progress_at: 0,
            progress_finished: false,
        })
    }

    /// Also calls `f` as this file is read: with the bytes read at most every 256 KiB, and once
    /// with [`ReadProgress::finished`] at the end (or when the reader is dropped).
    pub fn with_progress(mut self, f: ProgressFn) -> RunReader {
        self.progress.push(f);
        self
    }

    /// Sets (or with `None` clears) the process-wide progress observer: every reader opened
    /// afterwards reports to it as [`RunReader::with_progress`] would. This is how a command
    /// line shows progress for runs read deep inside library calls (calibration, replay).
    pub fn set_progress_observer(f: Option<ProgressFn>) {
        match PROGRESS_OBSERVER.write() {
            Ok(mut o) => *o = f,
            Err(poisoned) => *poisoned.into_inner() = f,
        }
    }

    fn report_progress(&mut self, finished: bool) {
        if self.progress.is_empty() || self.progress_finished {
            return;
        }
        let bytes_read = self.bytes_read().min(self.file_len);
        if !finished && bytes_read < self.next_progress_at {
            return;
        }
        self.next_progress_at = bytes_read.saturating_add(PROGRESS_STEP_BYTES);
        self.progress_finished = finished;
        let p = ReadProgress {
            path: &self.path,
            reader_id: self.reader_id,
            bytes_read,
            file_len: self.file_len,
            finished,
        };
        for f in &self.progress {
            f(&p);
        }
    }

    /// The next message as stored, without decoding its payload. `None` at the end (see
    /// [`RunReader::truncated`]); an error only for a time that does not fit an `i64`.
    pub fn next_raw(&mut self) -> Option<Result<RawMessage, RunError>> {
        Some(self.next_stored()?.map(|m| m.to_raw()))
    }

    /// The next message borrowed from the reader, its payload not decoded (nothing copied):
    /// what [`RunReader::next_raw`] gives, for a caller that decodes only some channels or
    /// parses only part of a message. Ends and errs as [`RunReader::next_raw`].
    pub fn next_stored(&mut self) -> Option<Result<StoredMessage<'_>, RunError>> {
        let (id, log_time, publish_time, data) = match self.advance()? {
            Ok(next) => next,
            Err(e) => return Some(Err(e)),
        };
        let channel = self.channels.get(usize::from(id))?.as_deref()?;
        let times = (i64::try_from(log_time), i64::try_from(publish_time));
        let (Ok(log_time_ns), Ok(publish_time_ns)) = times else {
            return Some(Err(RunError::BadMessage {
                topic: channel.topic.clone(),
                log_time_ns: i64::MAX,
                reason: format!("time {log_time} ns does not fit an i64"),
            }));
        };
        Some(Ok(StoredMessage {
            channel,
            log_time_ns,
            publish_time_ns,
            data: &self.block[data],
        }))
    }

    /// The next message record: its channel id (known, with its [`ChannelInfo`] made), times
    /// and where its payload lies in the current block; at the end or at a point the file
    /// cannot be read past, `None` (and [`RunReader::truncated`] says why).
    #[inline]
    fn advance(&mut self) -> Option<Result<NextMessage, RunError>> {
        loop {
            if self.done {
                return None;
            }
            if self.pos >= self.block.len() {
                match self.blocks.recv() {
                    Ok(Block::Records(records)) => {
                        self.block = records;
                        self.pos = 0;
                        self.report_progress(false);
                    }
                    Ok(Block::End(why)) => {
                        self.stop(why);
                        return None;
                    }
                    Err(_) => {
                        self.stop(Some("the reading thread ended".into()));
                        return None;
                    }
                }
                continue;
            }
            let Some((opcode, body)) = record_at(&self.block, self.pos) else {
                self.stop(Some(format!(
                    "a record runs past the end of its chunk ({} bytes left)",
                    self.block.len() - self.pos
                )));
                return None;
            };
            self.pos = body.end;
            match opcode {
                mcap::records::op::MESSAGE => {
                    // channel id u16, sequence u32, log time u64, publish time u64, payload.
                    let h = &self.block[body.clone()];
                    if h.len() < 22 {
                        self.stop(Some(format!("a message record of {} bytes", h.len())));
                        return None;
                    }
                    let id = u16::from_le_bytes([h[0], h[1]]);
                    let word = |i: usize| {
                        let mut b = [0u8; 8];
                        b.copy_from_slice(&h[i..i + 8]);
                        u64::from_le_bytes(b)
                    };
                    let (log_time, publish_time) = (word(6), word(14));
                    if let Err(e) = self.channel_info(id) {
                        self.stop(Some(e.to_string()));
                        return None;
                    }
                    self.messages += 1;
                    return Some(Ok((id, log_time, publish_time, body.start + 22..body.end)));
                }
                mcap::records::op::SCHEMA | mcap::records::op::CHANNEL => {
                    if let Err(e) = self.define(opcode, body) {
                        self.stop(Some(e.to_string()));
                        return None;
                    }
                }
                _ => {}
            }
        }
    }

    /// A schema or channel record.
    fn define(&mut self, opcode: u8, body: std::ops::Range<usize>) -> Result<(), mcap::McapError> {
        match mcap::parse_record(opcode, &self.block[body])? {
            mcap::records::Record::Schema { header, data } => self
                .accumulator
                .add_schema(header, std::borrow::Cow::Owned(data.into_owned())),
            mcap::records::Record::Channel(channel) => self.accumulator.add_channel(channel),
            _ => Ok(()),
        }
    }

    /// Makes what the reader keeps of a message's channel when the channel is first seen. The
    /// channel table refuses a channel redefined differently, so an id names one channel for
    /// the whole file.
    #[inline]
    fn channel_info(&mut self, id: u16) -> Result<(), mcap::McapError> {
        let i = usize::from(id);
        if self.channels.get(i).is_some_and(Option::is_some) {
            return Ok(());
        }
        let Some(channel) = self.accumulator.get(id) else {
            return Err(mcap::McapError::UnknownChannel(0, id));
        };
        if self.channels.len() <= i {
            self.channels.resize_with(i + 1, || None);
        }
        self.channels[i] = Some(Box::new(ChannelInfo::of(&channel)));
        Ok(())
    }

    /// The end of the iteration: clean (`None`) or not (what stopped it).
    fn stop(&mut self, why: Option<String>) {
        self.done = true;
        self.block = Vec::new();
        self.pos = 0;
        if let Some(err) = why {
            self.truncated = Some(format!(
                "{}: stopped after {} messages, near byte {} of {}: {err}",
                self.path.display(),
                self.messages,
                self.bytes_read().min(self.file_len),
                self.file_len
            ));
        }
        self.report_progress(true);
    }

    /// After the iteration: how it ended, if not at a clean end of file (a cut, a killed
    /// writer, a corrupt record). `None` while reading or after a clean end.
    pub fn truncated(&self) -> Option<String> {
        self.truncated.clone()
    }

    /// Messages read so far.
    pub fn messages_read(&self) -> u64 {
        self.messages
    }

    /// Bytes of the file read so far (for progress).
    pub fn bytes_read(&self) -> u64 {
        self.bytes_read.load(Ordering::Relaxed)
    }

    /// The file's size in bytes.
    pub fn file_len(&self) -> u64 {
        self.file_len
    }

    /// The metadata records of a run, in file order (up to a truncation).
    pub fn metadata(path: &Path) -> Result<Vec<RunMetadata>, RunError> {
        let mut out = Vec::new();
        records_of(path, mcap::records::op::METADATA, |record| {
            if let mcap::records::Record::Metadata(m) = record {
                out.push(RunMetadata {
                    name: m.name,
                    entries: m.metadata,
                });
            }
        })?;
        Ok(out)
    }

    /// The attachments of a run, in file order (up to a truncation).
    pub fn attachments(path: &Path) -> Result<Vec<RunAttachment>, RunError> {
        let mut out = Vec::new();
        records_of(path, mcap::records::op::ATTACHMENT, |record| {
            if let mcap::records::Record::Attachment { header, data, .. } = record {
                out.push(RunAttachment {
                    name: header.name,
                    media_type: header.media_type,
                    log_time_ns: i64::try_from(header.log_time).unwrap_or(i64::MAX),
                    data: data.into_owned(),
                });
            }
        })?;
        Ok(out)
    }
}

/// The records of one kind (metadata or attachments) of a file, in file order: read where the
/// summary's index says they are when the file has a complete summary that indexes them all,
/// else found by walking the file ([`scan_records`]: a cut file, or one written without the
/// indexes).
fn records_of(
    path: &Path,
    opcode: u8,
    mut each: impl FnMut(mcap::records::Record<'_>),
) -> Result<(), RunError> {
    let io_err = |source| RunError::Io {
        path: path.display().to_string(),
        source,
    };
    let mut file = File::open(path).map_err(io_err)?;
    if let Some(places) = indexed(&mut file, opcode) {
        let mut records = Vec::with_capacity(places.len());
        for (offset, length) in places {
            match read_record_at(&mut file, offset, length) {
                Some(r) => records.push(r),
                // The index does not match the file: walk it instead.
                None => return scan_records(path, &mut each),
            }
        }
        let mut parsed = Vec::with_capacity(records.len());
        for (op, body) in &records {
            match mcap::parse_record(*op, body) {
                Ok(r) if *op == opcode => parsed.push(r),
                _ => return scan_records(path, &mut each),
            }
        }
        parsed.into_iter().for_each(each);
        return Ok(());
    }
    scan_records(path, |record| {
        let wanted = match &record {
            mcap::records::Record::Metadata(_) => opcode == mcap::records::op::METADATA,
            mcap::records::Record::Attachment { .. } => opcode == mcap::records::op::ATTACHMENT,
            _ => false,
        };
        if wanted {
            each(record);
        }
    })
}

/// The record at `offset` of `length` bytes (opcode, length, body), if it is one.
fn read_record_at(file: &mut File, offset: u64, length: u64) -> Option<(u8, Vec<u8>)> {
    use std::io::{Seek, SeekFrom};
    let length = usize::try_from(length)
        .ok()
        .filter(|&n| (9..=RECORD_LENGTH_LIMIT_BYTES).contains(&n))?;
    // A damaged index may point past the end: no buffer for bytes the file does not have.
    let file_len = file.metadata().ok()?.len();
    offset
        .checked_add(length as u64)
        .filter(|&end| end <= file_len)?;
    file.seek(SeekFrom::Start(offset)).ok()?;
    let mut buf = vec![0u8; length];
    file.read_exact(&mut buf).ok()?;
    let (op, range) = record_at(&buf, 0)?;
    (range.end == length).then(|| (op, buf[range].to_vec()))
}

/// Where the summary of a complete file says its records of `opcode` (metadata or
/// attachments) are: (offset, length) in file order; `None` when the file has no complete
/// summary, or its statistics count more of them than it indexes.
fn indexed(file: &mut File, opcode: u8) -> Option<Vec<(u64, u64)>> {
    use mcap::records::{Record, op};
    use std::io::{Seek, SeekFrom};
    // The file ends with the footer record (opcode, length 20, summary start, summary offset
    // start, CRC) and the magic.
    const FOOTER: usize = 1 + 8 + 20;
    let len = file.metadata().ok()?.len();
    let footer_at = len.checked_sub((FOOTER + MCAP_MAGIC.len()) as u64)?;
    file.seek(SeekFrom::Start(footer_at)).ok()?;
    let mut tail = [0u8; FOOTER + 8];
    file.read_exact(&mut tail).ok()?;
    if &tail[FOOTER..] != MCAP_MAGIC {
        return None;
    }
    let (fop, body) = record_at(&tail[..FOOTER], 0)?;
    let Ok(Record::Footer(footer)) = mcap::parse_record(fop, &tail[body]) else {
        return None;
    };
    let start = footer.summary_start;
    if start == 0 || start >= footer_at {
        return None;
    }
    let summary_len = usize::try_from(footer_at - start)
        .ok()
        .filter(|&n| n <= RECORD_LENGTH_LIMIT_BYTES)?;
    file.seek(SeekFrom::Start(start)).ok()?;
    let mut summary = vec![0u8; summary_len];
    file.read_exact(&mut summary).ok()?;
    let index_op = match opcode {
        op::METADATA => op::METADATA_INDEX,
        op::ATTACHMENT => op::ATTACHMENT_INDEX,
        _ => return None,
    };
    let mut places = Vec::new();
    let mut counted = None;
    let mut pos = 0;
    while pos < summary.len() {
        let (rop, body) = record_at(&summary, pos)?;
        pos = body.end;
        if rop != index_op && rop != op::STATISTICS {
            continue;
        }
        match mcap::parse_record(rop, &summary[body]).ok()? {
            Record::MetadataIndex(i) => places.push((i.offset, i.length)),
            Record::AttachmentIndex(i) => places.push((i.offset, i.length)),
            Record::Statistics(st) => {
                counted = Some(if opcode == op::METADATA {
                    st.metadata_count
                } else {
                    st.attachment_count
                });
            }
            _ => {}
        }
    }
    // Without statistics the index cannot be told complete.
    let counted = usize::try_from(counted?).ok()?;
    (counted == places.len()).then_some(places)
}

impl Drop for RunReader {
    fn drop(&mut self) {
        self.report_progress(true);
        // The reading thread ends at its next hand-over, which now fails.
        let (_, gone) = sync_channel(0);
        drop(std::mem::replace(&mut self.blocks, gone));
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

impl Iterator for RunReader {
    type Item = Result<RunMessage, RunError>;

    fn next(&mut self) -> Option<Self::Item> {
        Some(self.next_stored()?.and_then(|m| m.decode()))
    }
}

/// Walks the top-level records of a file (chunks are skipped, not decompressed), up to the end
/// or the first unreadable point.
pub(crate) fn scan_records(
    path: &Path,
    mut each: impl FnMut(mcap::records::Record<'_>),
) -> Result<(), RunError> {
    let io_err = |source| RunError::Io {
        path: path.display().to_string(),
        source,
    };
    let mut file = BufReader::with_capacity(READ_BUFFER_BYTES, File::open(path).map_err(io_err)?);
    let options = reader_options().with_emit_chunks(true);
    let mut reader = mcap::sans_io::LinearReader::new_with_options(options);
    while let Some(event) = reader.next_event() {
        match event {
            Ok(mcap::sans_io::LinearReadEvent::ReadRequest(need)) => {
                let n = loop {
                    match file.read(reader.insert(need.min(READ_REQUEST_BYTES))) {
                        Ok(n) => break n,
                        Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
                        Err(e) => return Err(io_err(e)),
                    }
                };
                reader.notify_read(n);
            }
            Ok(mcap::sans_io::LinearReadEvent::Record { data, opcode }) => {
                let wanted = opcode == mcap::records::op::METADATA
                    || opcode == mcap::records::op::ATTACHMENT;
                if !wanted {
                    continue;
                }
                if let Ok(record) = mcap::parse_record(opcode, data) {
                    each(record);
                }
            }
            // A cut file: what was read is what there is.
            Err(_) => break,
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::expect_used)]
    use super::*;
    use crate::run::{Device, RunWriter};

    /// Metadata and attachments read through the summary's index are what walking the file
    /// finds; a file without its summary is walked.
    #[test]
    fn metadata_and_attachments_by_the_index_are_those_of_the_walk() {
        let dir = std::env::temp_dir().join(format!("adsim-reader-index-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("run.mcap");
        let t0 = 1_700_000_000_000_000_000i64;
        let mut w = RunWriter::create(&path).unwrap();
        for k in 0..3 {
            let entries = BTreeMap::from([("k".to_string(), format!("v{k}"))]);
            w.put_metadata(&format!("m{k}"), &entries).unwrap();
            w.attach_json(&format!("a{k}.json"), t0, &serde_json::json!({ "k": k }))
                .unwrap();
            for i in 0..2000i64 {
                let t = t0 + (k * 2000 + i) * 1_000_000;
                w.write_raw(Device::Mag, t, b"+  1234 -  5678 + 9012\r")
                    .unwrap();
            }
        }
        w.finish().unwrap();
        let mut file = File::open(&path).unwrap();
        assert_eq!(
            indexed(&mut file, mcap::records::op::METADATA).map(|v| v.len()),
            Some(3)
        );
        assert_eq!(
            indexed(&mut file, mcap::records::op::ATTACHMENT).map(|v| v.len()),
            Some(3)
        );
        let mut walked_meta = Vec::new();
        let mut walked_att = Vec::new();
        scan_records(&path, |r| match r {
            mcap::records::Record::Metadata(m) => walked_meta.push((m.name, m.metadata)),
            mcap::records::Record::Attachment { header, data, .. } => {
                walked_att.push((header.name, data.into_owned()));
            }
            _ => {}
        })
        .unwrap();
        let meta = RunReader::metadata(&path).unwrap();
        let att = RunReader::attachments(&path).unwrap();
        let by_index_meta: Vec<_> = meta.into_iter().map(|m| (m.name, m.entries)).collect();
        let by_index_att: Vec<_> = att.into_iter().map(|a| (a.name, a.data)).collect();
        assert_eq!(by_index_meta, walked_meta);
        assert_eq!(by_index_att, walked_att);
        assert_eq!(by_index_meta.len(), 3);

        // Without the summary: no index, the walk finds what is before the cut.
        let bytes = std::fs::read(&path).unwrap();
        let cut = dir.join("cut.mcap");
        std::fs::write(&cut, &bytes[..bytes.len() - 100]).unwrap();
        let mut file = File::open(&cut).unwrap();
        assert_eq!(indexed(&mut file, mcap::records::op::METADATA), None);
        let cut_meta = RunReader::metadata(&cut).unwrap();
        assert_eq!(cut_meta.len(), 3);
        let _ = std::fs::remove_dir_all(&dir);
    }
}
