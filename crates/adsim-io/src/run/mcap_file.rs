//! [`McapFile`]: an MCAP writer whose memory does not grow with the length of the run.
//!
//! **Design decision.** An indexed MCAP file ends with a summary that lists every chunk
//! (a `ChunkIndex` record: offsets, times, compression, and the offset of each channel's
//! message index). The `mcap` crate's writer keeps one `ChunkIndex` per chunk in memory until
//! it writes that summary (about 270 B each, a `BTreeMap` per chunk), and the flush promise of
//! [`super::RunWriter`] (a killed logger loses at most about one second) closes a chunk every
//! second: ~1 MiB per hour, without bound on a board that logs for days. The crate's options
//! only choose what goes into the summary, not what is kept (`emit_chunk_indexes(false)` still
//! keeps them, and would leave the file without its index).
//!
//! This writer keeps nothing per chunk. The chunk indexes are not remembered: [`McapFile::finish`]
//! rebuilds them in one streaming pass over the file it wrote (through a second handle on it,
//! opened with the first): the pass reads each record's opcode and length, the fixed fields of
//! each chunk record and the channel id of each message index, and seeks over the rest, so it
//! reads ~60 bytes per chunk (an hour's 3 600 chunks in milliseconds) in a fixed buffer. What the
//! writer does keep is bounded by what the run *has*, not by how long it runs: the schema and
//! channel records (for the summary), a message count per channel, the open chunk (≤ 1 MiB plus
//! its message index) and one index entry per metadata record and attachment (a handful per run).
//!
//! The file is the one the `mcap` crate writes, byte for byte, for the calls [`super::RunWriter`]
//! makes (zstd chunks, chunk CRCs, message indexes, the data-section and summary CRCs,
//! schemas, channels, statistics, chunk, attachment and metadata indexes, summary offsets;
//! `tests::the_file_is_byte_for_byte_the_mcap_crates`): every MCAP reader reads it as before,
//! and a killed writer leaves the same readable prefix (a chunk is written whole, with its
//! message indexes, when it closes).

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{self, BufReader, BufWriter, Read, Seek, SeekFrom, Write};

use mcap::records::{MessageHeader, Metadata, op};
use mcap::{Attachment, McapError, McapResult};
use zstd::stream::raw::{Encoder, Operation as _};
use zstd::stream::zio;

/// The fixed part of a message record's body before its data.
const MESSAGE_HEADER_LEN: u64 = 2 + 4 + 8 + 8;

/// Read-back buffer of the summary pass.
const PASS_BUFFER_BYTES: usize = 64 * 1024;

/// Where the bytes go: the file (buffered), the position and a CRC of everything written
/// since the CRC was last taken.
struct Out {
    w: BufWriter<File>,
    pos: u64,
    crc: crc32fast::Hasher,
}

impl Out {
    fn put(&mut self, bytes: &[u8]) -> io::Result<()> {
        self.w.write_all(bytes)?;
        self.crc.update(bytes);
        self.pos += bytes.len() as u64;
        Ok(())
    }

    /// A whole record: opcode, length, body.
    fn record(&mut self, opcode: u8, body: &[u8]) -> io::Result<()> {
        let mut head = [0u8; 9];
        head[0] = opcode;
        head[1..].copy_from_slice(&(body.len() as u64).to_le_bytes());
        self.put(&head)?;
        self.put(body)
    }

    fn take_crc(&mut self) -> u32 {
        std::mem::take(&mut self.crc).finalize()
    }
}

/// An MCAP file being written: zstd chunks, indexed, its memory bounded (see the module docs).
pub(crate) struct McapFile {
    out: Out,
    /// A second handle on the file, for the pass of [`McapFile::finish`].
    read_back: File,
    /// Where the data section's records begin (after the magic and the header).
    data_start: u64,
    chunk_size: u64,
    /// The open chunk's records, uncompressed; `chunk_open` once a record is in it (a chunk may
    /// hold only schema and channel records).
    chunk: Vec<u8>,
    chunk_open: bool,
    chunk_bounds: Option<(u64, u64)>,
    /// Per channel, the open chunk's (log time, offset in the chunk) of each message; kept
    /// (emptied) between chunks so the vectors are reused.
    index: BTreeMap<u16, Vec<(u64, u64)>>,
    encoder: Option<Encoder<'static>>,
    compressed: Vec<u8>,
    scratch: Vec<u8>,
    /// Schema and channel records as written, by id, for the summary.
    schemas: BTreeMap<u16, Vec<u8>>,
    channels: BTreeMap<u16, Vec<u8>>,
    message_counts: BTreeMap<u16, u64>,
    bounds: Option<(u64, u64)>,
    chunk_count: u32,
    /// Attachment and metadata index records (serialized): one per call, not per chunk.
    attachment_indexes: Vec<Vec<u8>>,
    metadata_indexes: Vec<Vec<u8>>,
    /// The magic and header were flushed (when the first chunk opened): a run killed before
    /// its first chunk closes is still an MCAP file. Not at creation, so that a disk full from
    /// the first byte is a failure of the writing thread, which a live writer survives.
    header_on_disk: bool,
    failed: bool,
    finished: bool,
}

impl McapFile {
    /// Starts the file: `file` is written, `read_back` must be a handle on the same file opened
    /// for reading (its own position). Writes the magic and the header.
    pub(crate) fn create(
        file: File,
        read_back: File,
        library: &str,
        chunk_size: u64,
    ) -> McapResult<McapFile> {
        let mut out = Out {
            w: BufWriter::new(file),
            pos: 0,
            crc: crc32fast::Hasher::new(),
        };
        out.put(mcap::MAGIC)?;
        let mut header = Vec::new();
        put_str(&mut header, "")?;
        put_str(&mut header, library)?;
        out.record(op::HEADER, &header)?;
        Ok(McapFile {
            header_on_disk: false,
            data_start: out.pos,
            out,
            read_back,
            chunk_size,
            chunk: Vec::new(),
            chunk_open: false,
            chunk_bounds: None,
            index: BTreeMap::new(),
            encoder: None,
            compressed: Vec::new(),
            scratch: Vec::new(),
            schemas: BTreeMap::new(),
            channels: BTreeMap::new(),
            message_counts: BTreeMap::new(),
            bounds: None,
            chunk_count: 0,
            attachment_indexes: Vec::new(),
            metadata_indexes: Vec::new(),
            failed: false,
            finished: false,
        })
    }

    /// Flushes the magic and header once, before the first chunk (see `header_on_disk`).
    fn header_to_disk(&mut self) -> McapResult<()> {
        if !self.header_on_disk {
            self.guarded(|w| Ok(w.out.w.flush()?))?;
            self.header_on_disk = true;
        }
        Ok(())
    }

    fn refuse_after_end(&self) -> McapResult<()> {
        if self.failed || self.finished {
            return Err(McapError::AttemptedWriteAfterFailure);
        }
        Ok(())
    }

    /// Runs `f` unless the writer has failed or finished; a failure of `f` stops all writing.
    fn guarded<T>(&mut self, f: impl FnOnce(&mut Self) -> McapResult<T>) -> McapResult<T> {
        self.refuse_after_end()?;
        let r = f(self);
        if r.is_err() {
            self.failed = true;
        }
        r
    }

    /// Adds a schema (ids from 1, in order), written into the open chunk.
    pub(crate) fn add_schema(
        &mut self,
        name: &str,
        encoding: &str,
        data: &[u8],
    ) -> McapResult<u16> {
        self.refuse_after_end()?;
        self.header_to_disk()?;
        let id = next_id(&self.schemas).ok_or(McapError::TooManySchemas)?;
        let mut body = Vec::with_capacity(16 + name.len() + encoding.len() + data.len());
        body.extend_from_slice(&id.to_le_bytes());
        put_str(&mut body, name)?;
        put_str(&mut body, encoding)?;
        put_bytes(&mut body, data)?;
        let record = record_bytes(op::SCHEMA, &body);
        self.chunk.extend_from_slice(&record);
        self.chunk_open = true;
        self.schemas.insert(id, record);
        Ok(id)
    }

    /// Adds a channel (ids from 1, in order), written into the open chunk.
    pub(crate) fn add_channel(
        &mut self,
        schema_id: u16,
        topic: &str,
        message_encoding: &str,
        metadata: &BTreeMap<String, String>,
    ) -> McapResult<u16> {
        self.refuse_after_end()?;
        self.header_to_disk()?;
        if schema_id != 0 && !self.schemas.contains_key(&schema_id) {
            return Err(McapError::UnknownSchema(topic.into(), schema_id));
        }
        let id = next_id(&self.channels).ok_or(McapError::TooManyChannels)?;
        let mut body = Vec::with_capacity(16 + topic.len() + message_encoding.len());
        body.extend_from_slice(&id.to_le_bytes());
        body.extend_from_slice(&schema_id.to_le_bytes());
        put_str(&mut body, topic)?;
        put_str(&mut body, message_encoding)?;
        put_string_map(&mut body, metadata)?;
        let record = record_bytes(op::CHANNEL, &body);
        self.chunk.extend_from_slice(&record);
        self.chunk_open = true;
        self.channels.insert(id, record);
        Ok(id)
    }

    /// A message on a channel added before. A chunk that has grown past the chunk size is
    /// closed first.
    pub(crate) fn write_to_known_channel(
        &mut self,
        header: &MessageHeader,
        data: &[u8],
    ) -> McapResult<()> {
        if !self.channels.contains_key(&header.channel_id) {
            return Err(McapError::UnknownChannel(
                header.sequence,
                header.channel_id,
            ));
        }
        self.header_to_disk()?;
        self.guarded(|w| {
            let t = header.log_time;
            w.bounds = Some(widen(w.bounds, t));
            *w.message_counts.entry(header.channel_id).or_insert(0) += 1;
            if w.chunk_open && w.chunk.len() as u64 > w.chunk_size {
                w.finish_chunk()?;
            }
            w.chunk_bounds = Some(widen(w.chunk_bounds, t));
            let offset = w.chunk.len() as u64;
            w.index
                .entry(header.channel_id)
                .or_default()
                .push((t, offset));
            let c = &mut w.chunk;
            c.push(op::MESSAGE);
            c.extend_from_slice(&(MESSAGE_HEADER_LEN + data.len() as u64).to_le_bytes());
            c.extend_from_slice(&header.channel_id.to_le_bytes());
            c.extend_from_slice(&header.sequence.to_le_bytes());
            c.extend_from_slice(&header.log_time.to_le_bytes());
            c.extend_from_slice(&header.publish_time.to_le_bytes());
            c.extend_from_slice(data);
            w.chunk_open = true;
            Ok(())
        })
    }

    /// A metadata record (after closing the open chunk).
    pub(crate) fn write_metadata(&mut self, metadata: &Metadata) -> McapResult<()> {
        self.guarded(|w| {
            w.finish_chunk()?;
            let offset = w.out.pos;
            let mut body = Vec::new();
            put_str(&mut body, &metadata.name)?;
            put_string_map(&mut body, &metadata.metadata)?;
            w.out.record(op::METADATA, &body)?;
            let length = w.out.pos - offset;
            let mut index = Vec::new();
            index.extend_from_slice(&offset.to_le_bytes());
            index.extend_from_slice(&length.to_le_bytes());
            put_str(&mut index, &metadata.name)?;
            w.metadata_indexes
                .push(record_bytes(op::METADATA_INDEX, &index));
            Ok(())
        })
    }

    /// An attachment (after closing the open chunk), with its CRC.
    pub(crate) fn attach(&mut self, a: &Attachment<'_>) -> McapResult<()> {
        self.guarded(|w| {
            w.finish_chunk()?;
            let offset = w.out.pos;
            let mut body = Vec::with_capacity(64 + a.data.len());
            body.extend_from_slice(&a.log_time.to_le_bytes());
            body.extend_from_slice(&a.create_time.to_le_bytes());
            put_str(&mut body, &a.name)?;
            put_str(&mut body, &a.media_type)?;
            body.extend_from_slice(&(a.data.len() as u64).to_le_bytes());
            body.extend_from_slice(&a.data);
            let crc = crc32fast::hash(&body);
            body.extend_from_slice(&crc.to_le_bytes());
            w.out.record(op::ATTACHMENT, &body)?;
            let length = w.out.pos - offset;
            let mut index = Vec::new();
            index.extend_from_slice(&offset.to_le_bytes());
            index.extend_from_slice(&length.to_le_bytes());
            index.extend_from_slice(&a.log_time.to_le_bytes());
            index.extend_from_slice(&a.create_time.to_le_bytes());
            index.extend_from_slice(&(a.data.len() as u64).to_le_bytes());
            put_str(&mut index, &a.name)?;
            put_str(&mut index, &a.media_type)?;
            w.attachment_indexes
                .push(record_bytes(op::ATTACHMENT_INDEX, &index));
            Ok(())
        })
    }

    /// Closes the open chunk and flushes the file: everything so far is readable.
    pub(crate) fn flush(&mut self) -> McapResult<()> {
        self.guarded(|w| {
            w.finish_chunk()?;
            w.out.w.flush()?;
            Ok(())
        })
    }

    /// Closes the open chunk (if any record is in it): compressed, written whole, then its
    /// message indexes.
    fn finish_chunk(&mut self) -> McapResult<()> {
        if !self.chunk_open {
            return Ok(());
        }
        let uncompressed_crc = crc32fast::hash(&self.chunk);
        let encoder = match self.encoder.take() {
            Some(mut e) => {
                e.reinit()?;
                e
            }
            None => Encoder::with_dictionary(0, &[])?,
        };
        self.compressed.clear();
        let mut z = zio::Writer::new(std::mem::take(&mut self.compressed), encoder);
        z.write_all(&self.chunk)?;
        z.finish()?;
        let (compressed, encoder) = z.into_inner();
        self.compressed = compressed;
        self.encoder = Some(encoder);

        let (start, end) = self.chunk_bounds.unwrap_or((0, 0));
        let h = &mut self.scratch;
        h.clear();
        h.extend_from_slice(&start.to_le_bytes());
        h.extend_from_slice(&end.to_le_bytes());
        h.extend_from_slice(&(self.chunk.len() as u64).to_le_bytes());
        h.extend_from_slice(&uncompressed_crc.to_le_bytes());
        put_str(h, "zstd")?;
        h.extend_from_slice(&(self.compressed.len() as u64).to_le_bytes());
        let mut head = [0u8; 9];
        head[0] = op::CHUNK;
        head[1..].copy_from_slice(&((h.len() + self.compressed.len()) as u64).to_le_bytes());
        self.out.put(&head)?;
        self.out.put(&self.scratch)?;
        self.out.put(&self.compressed)?;
        for (channel, entries) in &mut self.index {
            if entries.is_empty() {
                continue;
            }
            let b = &mut self.scratch;
            b.clear();
            b.extend_from_slice(&channel.to_le_bytes());
            b.extend_from_slice(&len32(entries.len() * 16)?.to_le_bytes());
            for &(t, offset) in entries.iter() {
                b.extend_from_slice(&t.to_le_bytes());
                b.extend_from_slice(&offset.to_le_bytes());
            }
            entries.clear();
            self.out.record(op::MESSAGE_INDEX, &self.scratch)?;
        }
        self.chunk_count = self
            .chunk_count
            .checked_add(1)
            .ok_or_else(|| bad_file("more than 2³² chunks"))?;
        self.chunk.clear();
        self.chunk_open = false;
        self.chunk_bounds = None;
        Ok(())
    }

    /// Closes the open chunk and writes the data end, the summary (its chunk indexes rebuilt
    /// by one pass over the file), the footer and the closing magic. Once only.
    pub(crate) fn finish(&mut self) -> McapResult<()> {
        if self.finished {
            return Ok(());
        }
        self.guarded(|w| {
            w.finish_chunk()?;
            let statistics = w.statistics()?;
            let data_end = w.out.pos;
            let data_crc = w.out.take_crc();
            w.out.record(op::DATA_END, &data_crc.to_le_bytes())?;
            // The pass reads, through the other handle, what the buffer still holds.
            w.out.w.flush()?;
            let summary_start = w.out.pos;
            // From here the CRC is the summary's.
            let _ = w.out.take_crc();
            let out = &mut w.out;
            let mut offsets: Vec<(u8, u64, u64)> = Vec::new();
            if !w.schemas.is_empty() {
                offsets.push(put_group(out, op::SCHEMA, w.schemas.values())?);
            }
            if !w.channels.is_empty() {
                offsets.push(put_group(out, op::CHANNEL, w.channels.values())?);
            }
            offsets.push(put_group(out, op::STATISTICS, [&statistics])?);
            if w.chunk_count > 0 {
                let start = out.pos;
                let found = chunk_index_pass(&w.read_back, out, w.data_start, data_end)?;
                if found != u64::from(w.chunk_count) {
                    return Err(bad_file(&format!(
                        "the file holds {found} chunks where {} were written",
                        w.chunk_count
                    )));
                }
                offsets.push((op::CHUNK_INDEX, start, out.pos - start));
            }
            if !w.attachment_indexes.is_empty() {
                let records = w.attachment_indexes.iter();
                offsets.push(put_group(out, op::ATTACHMENT_INDEX, records)?);
            }
            if !w.metadata_indexes.is_empty() {
                let records = w.metadata_indexes.iter();
                offsets.push(put_group(out, op::METADATA_INDEX, records)?);
            }
            let summary_offset_start = out.pos;
            for (opcode, start, length) in offsets {
                let mut body = Vec::with_capacity(17);
                body.push(opcode);
                body.extend_from_slice(&start.to_le_bytes());
                body.extend_from_slice(&length.to_le_bytes());
                out.record(op::SUMMARY_OFFSET, &body)?;
            }
            let mut footer = [0u8; 9 + 16];
            footer[0] = op::FOOTER;
            footer[1..9].copy_from_slice(&20u64.to_le_bytes());
            footer[9..17].copy_from_slice(&summary_start.to_le_bytes());
            footer[17..25].copy_from_slice(&summary_offset_start.to_le_bytes());
            out.put(&footer)?;
            let summary_crc = out.take_crc();
            out.put(&summary_crc.to_le_bytes())?;
            out.put(mcap::MAGIC)?;
            out.w.flush()?;
            w.finished = true;
            Ok(())
        })
    }

    fn statistics(&self) -> McapResult<Vec<u8>> {
        let (start, end) = self.bounds.unwrap_or((0, 0));
        let mut b = Vec::new();
        b.extend_from_slice(&self.message_counts.values().sum::<u64>().to_le_bytes());
        let schemas = u16::try_from(self.schemas.len()).map_err(|_| McapError::TooManySchemas)?;
        b.extend_from_slice(&schemas.to_le_bytes());
        b.extend_from_slice(&len32(self.channels.len())?.to_le_bytes());
        b.extend_from_slice(&len32(self.attachment_indexes.len())?.to_le_bytes());
        b.extend_from_slice(&len32(self.metadata_indexes.len())?.to_le_bytes());
        b.extend_from_slice(&self.chunk_count.to_le_bytes());
        b.extend_from_slice(&start.to_le_bytes());
        b.extend_from_slice(&end.to_le_bytes());
        b.extend_from_slice(&len32(self.message_counts.len() * 10)?.to_le_bytes());
        for (id, n) in &self.message_counts {
            b.extend_from_slice(&id.to_le_bytes());
            b.extend_from_slice(&n.to_le_bytes());
        }
        Ok(record_bytes(op::STATISTICS, &b))
    }
}

impl Drop for McapFile {
    /// Dropped unfinished, the file is finished as the `mcap` crate's writer does (errors
    /// ignored); after a failure it is left as it is (readable up to the last whole chunk).
    fn drop(&mut self) {
        if !self.failed {
            let _ = self.finish();
        }
    }
}

/// A group of the summary: its records one after the other; (opcode, start, length) for its
/// summary offset.
fn put_group<'a>(
    out: &mut Out,
    opcode: u8,
    records: impl IntoIterator<Item = &'a Vec<u8>>,
) -> io::Result<(u8, u64, u64)> {
    let start = out.pos;
    for r in records {
        out.put(r)?;
    }
    Ok((opcode, start, out.pos - start))
}

/// The summary's chunk indexes, rebuilt from the data section `[from, to)` of the file behind
/// `read_back` and written to `out` one by one; returns how many.
///
/// A chunk's index is its record's offset and length, the fixed fields of its header, and the
/// offset of each message index record that follows it (up to the next record of another kind).
fn chunk_index_pass(read_back: &File, out: &mut Out, from: u64, to: u64) -> McapResult<u64> {
    let mut r = BufReader::with_capacity(PASS_BUFFER_BYTES, read_back);
    r.seek(SeekFrom::Start(from))?;
    let mut pos = from;
    let mut open: Option<ChunkIndex> = None;
    let mut found = 0u64;
    let mut record = Vec::new();
    while pos < to {
        let mut head = [0u8; 9];
        r.read_exact(&mut head)?;
        let len = u64::from_le_bytes(head[1..].try_into().unwrap_or_default());
        let end = pos
            .checked_add(9)
            .and_then(|p| p.checked_add(len))
            .filter(|&e| e <= to)
            .ok_or_else(|| bad_file(&format!("the record at {pos} runs past the data end")))?;
        let mut read = 0u64;
        match head[0] {
            op::CHUNK => {
                if let Some(c) = open.take() {
                    c.write(&mut record, out)?;
                    found += 1;
                }
                let mut fixed = [0u8; 8 + 8 + 8 + 4 + 4];
                r.read_exact(&mut fixed)?;
                let name_len = u32::from_le_bytes(fixed[28..32].try_into().unwrap_or_default());
                if u64::from(name_len) + 40 > len {
                    return Err(bad_file(&format!("the chunk at {pos} is too short")));
                }
                let mut compression = vec![0u8; name_len as usize];
                r.read_exact(&mut compression)?;
                let mut size = [0u8; 8];
                r.read_exact(&mut size)?;
                read = 40 + u64::from(name_len);
                let field =
                    |i: usize| u64::from_le_bytes(fixed[i..i + 8].try_into().unwrap_or_default());
                open = Some(ChunkIndex {
                    start_time: field(0),
                    end_time: field(8),
                    offset: pos,
                    length: end - pos,
                    message_indexes: BTreeMap::new(),
                    message_index_length: 0,
                    compression,
                    compressed_size: u64::from_le_bytes(size),
                    uncompressed_size: field(16),
                });
            }
            op::MESSAGE_INDEX => {
                if len < 2 {
                    return Err(bad_file(&format!(
                        "the message index at {pos} is too short"
                    )));
                }
                let mut channel = [0u8; 2];
                r.read_exact(&mut channel)?;
                read = 2;
                if let Some(c) = open.as_mut() {
                    c.message_indexes.insert(u16::from_le_bytes(channel), pos);
                    c.message_index_length += end - pos;
                }
            }
            _ => {
                if let Some(c) = open.take() {
                    c.write(&mut record, out)?;
                    found += 1;
                }
            }
        }
        let skip = i64::try_from(len - read)
            .map_err(|_| bad_file(&format!("the record at {pos} is too long")))?;
        r.seek_relative(skip)?;
        pos = end;
    }
    if let Some(c) = open.take() {
        c.write(&mut record, out)?;
        found += 1;
    }
    Ok(found)
}

/// One chunk's index as the pass finds it.
struct ChunkIndex {
    start_time: u64,
    end_time: u64,
    offset: u64,
    length: u64,
    message_indexes: BTreeMap<u16, u64>,
    message_index_length: u64,
    compression: Vec<u8>,
    compressed_size: u64,
    uncompressed_size: u64,
}

impl ChunkIndex {
    fn write(&self, b: &mut Vec<u8>, out: &mut Out) -> McapResult<()> {
        b.clear();
        b.extend_from_slice(&self.start_time.to_le_bytes());
        b.extend_from_slice(&self.end_time.to_le_bytes());
        b.extend_from_slice(&self.offset.to_le_bytes());
        b.extend_from_slice(&self.length.to_le_bytes());
        b.extend_from_slice(&len32(self.message_indexes.len() * 10)?.to_le_bytes());
        for (channel, offset) in &self.message_indexes {
            b.extend_from_slice(&channel.to_le_bytes());
            b.extend_from_slice(&offset.to_le_bytes());
        }
        b.extend_from_slice(&self.message_index_length.to_le_bytes());
        put_bytes(b, &self.compression)?;
        b.extend_from_slice(&self.compressed_size.to_le_bytes());
        b.extend_from_slice(&self.uncompressed_size.to_le_bytes());
        out.record(op::CHUNK_INDEX, b)?;
        Ok(())
    }
}

fn widen(bounds: Option<(u64, u64)>, t: u64) -> (u64, u64) {
    match bounds {
        None => (t, t),
        Some((a, b)) => (a.min(t), b.max(t)),
    }
}

/// The next id after the largest (from 1), `None` past `u16::MAX`.
fn next_id<T>(ids: &BTreeMap<u16, T>) -> Option<u16> {
    match ids.last_key_value() {
        None => Some(1),
        Some((&last, _)) => last.checked_add(1),
    }
}

fn record_bytes(opcode: u8, body: &[u8]) -> Vec<u8> {
    let mut r = Vec::with_capacity(9 + body.len());
    r.push(opcode);
    r.extend_from_slice(&(body.len() as u64).to_le_bytes());
    r.extend_from_slice(body);
    r
}

fn bad_file(what: &str) -> McapError {
    McapError::Io(io::Error::new(io::ErrorKind::InvalidData, what.to_owned()))
}

fn len32(n: usize) -> McapResult<u32> {
    u32::try_from(n).map_err(|_| bad_file("a record field longer than 4 GiB"))
}

/// An MCAP string: u32 length, UTF-8 bytes.
fn put_str(b: &mut Vec<u8>, s: &str) -> McapResult<()> {
    put_bytes(b, s.as_bytes())
}

/// u32 length, then the bytes.
fn put_bytes(b: &mut Vec<u8>, data: &[u8]) -> McapResult<()> {
    b.extend_from_slice(&len32(data.len())?.to_le_bytes());
    b.extend_from_slice(data);
    Ok(())
}

/// An MCAP map of strings: u32 byte length, then key and value strings.
fn put_string_map(b: &mut Vec<u8>, map: &BTreeMap<String, String>) -> McapResult<()> {
    let bytes: usize = map.iter().map(|(k, v)| 8 + k.len() + v.len()).sum();
    b.extend_from_slice(&len32(bytes)?.to_le_bytes());
    for (k, v) in map {
        put_str(b, k)?;
        put_str(b, v)?;
    }
    Ok(())
}

/// The calls [`super::RunWriter`] makes, on this writer or the `mcap` crate's, so one driver
/// runs both: the byte-for-byte comparison of the tests and of the `mcap_writer` fuzz target
/// ([`crate::fuzzing::mcap_writer`]).
#[cfg(any(test, feature = "sim"))]
pub(crate) trait Calls {
    fn schema(&mut self, name: &str, data: &[u8]) -> McapResult<u16>;
    fn channel(&mut self, schema: u16, topic: &str) -> McapResult<u16>;
    fn message(&mut self, h: &MessageHeader, data: &[u8]) -> McapResult<()>;
    fn metadata(&mut self, m: &Metadata) -> McapResult<()>;
    fn attachment(&mut self, a: &Attachment<'_>) -> McapResult<()>;
    fn flush(&mut self) -> McapResult<()>;
    fn finish(&mut self) -> McapResult<()>;
}

/// The two writers have the same methods; one body for both.
#[cfg(any(test, feature = "sim"))]
macro_rules! impl_calls {
    ($t:ty $(; $($g:tt)+)?) => {
        impl$(<$($g)+>)? Calls for $t {
            fn schema(&mut self, name: &str, data: &[u8]) -> McapResult<u16> {
                self.add_schema(name, "jsonschema", data)
            }
            fn channel(&mut self, schema: u16, topic: &str) -> McapResult<u16> {
                self.add_channel(schema, topic, "json", &BTreeMap::new())
            }
            fn message(&mut self, h: &MessageHeader, data: &[u8]) -> McapResult<()> {
                self.write_to_known_channel(h, data)
            }
            fn metadata(&mut self, m: &Metadata) -> McapResult<()> {
                self.write_metadata(m)
            }
            fn attachment(&mut self, a: &Attachment<'_>) -> McapResult<()> {
                self.attach(a)
            }
            fn flush(&mut self) -> McapResult<()> {
                <$t>::flush(self)
            }
            fn finish(&mut self) -> McapResult<()> {
                <$t>::finish(self).map(|_| ())
            }
        }
    };
}
#[cfg(any(test, feature = "sim"))]
impl_calls!(McapFile);
#[cfg(any(test, feature = "sim"))]
impl_calls!(mcap::Writer<W>; W: Write + Seek);

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::expect_used)]

    use std::borrow::Cow;

    use super::*;

    /// A run's shape: schemas and channels added as they come, messages of several sizes
    /// on several channels, flushes every "second", a chunk that outgrows the chunk size,
    /// metadata and attachments between chunks, a chunk of a channel record alone, and
    /// channels silent in some chunks.
    fn drive(w: &mut dyn Calls, seconds: u64) -> McapResult<()> {
        let t0 = 1_700_000_000_000_000_000u64;
        let raw = w.schema("adsim.RawBytes", br#"{"type":"object"}"#)?;
        let mag = w.channel(raw, "/mag/raw")?;
        w.metadata(&Metadata {
            name: "device.mag".into(),
            metadata: BTreeMap::from([("port".into(), "/dev/ttyUSB0".into())]),
        })?;
        let mut imu = None;
        let mut seq = 0u32;
        for s in 0..seconds {
            for i in 0..50u64 {
                let t = t0 + s * 1_000_000_000 + i * 20_000_000;
                seq += 1;
                let h = MessageHeader {
                    channel_id: mag,
                    sequence: seq,
                    log_time: t,
                    publish_time: t,
                };
                w.message(&h, format!(r#"{{"data":"{s}-{i}"}}"#).as_bytes())?;
                if s % 3 != 1 && i % 5 == 0 {
                    let id = match imu {
                        Some(id) => id,
                        None => {
                            let schema = w.schema("adsim.Imu", br#"{"type":"object","x":1}"#)?;
                            *imu.insert(w.channel(schema, "/imu")?)
                        }
                    };
                    let h = MessageHeader {
                        channel_id: id,
                        sequence: seq,
                        // Out of order within a chunk, as a late frame is.
                        log_time: t - 5_000_000,
                        publish_time: t + 1,
                    };
                    w.message(&h, &vec![b'x'; 100 + (i as usize) * 7])?;
                }
            }
            if s == 4 {
                // Past the chunk size: the chunk closes in the middle of the second.
                for i in 0..40u64 {
                    let h = MessageHeader {
                        channel_id: mag,
                        sequence: seq,
                        log_time: t0 + s * 1_000_000_000 + i,
                        publish_time: 0,
                    };
                    let noise: Vec<u8> = (0..40_000u64).map(|k| (k * 7919 + i) as u8).collect();
                    w.message(&h, &noise)?;
                }
            }
            if s == 6 {
                w.attachment(&Attachment {
                    log_time: t0,
                    create_time: t0 + 1,
                    name: "cal.json".into(),
                    media_type: "application/json".into(),
                    data: Cow::Borrowed(br#"{"version":1}"#),
                })?;
                // A chunk holding only a channel record.
                w.channel(raw, "/gps/raw")?;
            }
            w.flush()?;
        }
        w.finish()
    }

    /// A file of this test process in the temp directory (each test removes its own; a
    /// directory per process would stay behind).
    fn scratch(name: &str) -> std::path::PathBuf {
        std::env::temp_dir().join(format!("adsim-mcap-file-{}-{name}", std::process::id()))
    }

    fn ours(path: &std::path::Path, seconds: u64) -> Vec<u8> {
        let file = File::create(path).unwrap();
        let read_back = File::open(path).unwrap();
        let mut w = McapFile::create(file, read_back, "adsim test", 1 << 20).unwrap();
        drive(&mut w, seconds).unwrap();
        drop(w);
        std::fs::read(path).unwrap()
    }

    /// The `mcap` crate's writer with the options `RunWriter` used before this writer.
    fn theirs(seconds: u64) -> Vec<u8> {
        let mut out = std::io::Cursor::new(Vec::new());
        {
            let mut w = mcap::WriteOptions::new()
                .compression(Some(mcap::Compression::Zstd))
                .compression_threads(0)
                .chunk_size(Some(1 << 20))
                .library("adsim test")
                .profile("")
                .create(&mut out)
                .unwrap();
            drive(&mut w, seconds).unwrap();
        }
        out.into_inner()
    }

    #[test]
    fn the_file_is_byte_for_byte_the_mcap_crates() {
        let path = scratch("same.mcap");
        let a = ours(&path, 12);
        let b = theirs(12);
        assert_eq!(a.len(), b.len());
        let first = a.iter().zip(&b).position(|(x, y)| x != y);
        assert_eq!(first, None, "first differing byte");
        // And the crate reads it whole, through its summary.
        let summary = mcap::Summary::read(&a).unwrap().unwrap();
        // 12 seconds, one chunk past the size, one closed by the attachment, one of a channel alone.
        assert_eq!(summary.chunk_indexes.len(), 15);
        assert_eq!(summary.attachment_indexes.len(), 1);
        assert_eq!(summary.metadata_indexes.len(), 1);
        let messages = mcap::MessageStream::new(&a).unwrap().count();
        assert_eq!(
            u64::try_from(messages).unwrap(),
            summary.stats.unwrap().message_count
        );
        std::fs::remove_file(&path).unwrap();
    }

    #[test]
    fn an_empty_file_is_the_mcap_crates_too() {
        let path = scratch("empty.mcap");
        let file = File::create(&path).unwrap();
        let read_back = File::open(&path).unwrap();
        let mut w = McapFile::create(file, read_back, "adsim test", 1 << 20).unwrap();
        w.finish().unwrap();
        let mut out = std::io::Cursor::new(Vec::new());
        mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            .compression_threads(0)
            .library("adsim test")
            .profile("")
            .create(&mut out)
            .unwrap()
            .finish()
            .unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), out.into_inner());
        std::fs::remove_file(&path).unwrap();
    }

    /// The pass rebuilds the index from the file, so a file changed under the writer is an
    /// error at the end, not a summary that points at the wrong bytes.
    #[test]
    fn a_file_changed_under_the_writer_is_an_error_at_finish() {
        let path = scratch("changed.mcap");
        let file = File::create(&path).unwrap();
        let read_back = File::open(&path).unwrap();
        let mut w = McapFile::create(file, read_back, "adsim test", 1 << 20).unwrap();
        let s = w.add_schema("s", "jsonschema", b"{}").unwrap();
        let c = w.add_channel(s, "/c", "json", &BTreeMap::new()).unwrap();
        for t in 0..10u64 {
            let h = MessageHeader {
                channel_id: c,
                sequence: 0,
                log_time: t,
                publish_time: t,
            };
            w.write_to_known_channel(&h, b"{}").unwrap();
            w.flush().unwrap();
        }
        // Someone cuts the file.
        std::fs::OpenOptions::new()
            .write(true)
            .open(&path)
            .unwrap()
            .set_len(200)
            .unwrap();
        assert!(w.finish().is_err());
        // After the failure nothing more is written.
        assert!(w.flush().is_err());
        drop(w);
        // No summary pointing into bytes that are not there.
        let bytes = std::fs::read(&path).unwrap();
        assert!(!bytes.ends_with(mcap::MAGIC) || bytes.len() == mcap::MAGIC.len());
        std::fs::remove_file(&path).unwrap();
    }
}
