//! The decoder contract shared by every device protocol.
//!
//! A decoder is a byte-at-a-time state machine with a small fixed output queue, so a stream cut
//! anywhere (one byte at a time included) decodes exactly as the whole stream does.
//! [`Decoder::feed`] drives it over a chunk and yields what completes.

use core::fmt;

/// Why bytes were dropped, common to all protocols.
#[derive(Copy, Clone, Debug, PartialEq, Eq, Hash)]
#[non_exhaustive]
pub enum DecodeErrorKind {
    /// No frame start, or a frame whose structure is wrong (garbage, resynchronisation).
    Framing,
    /// A frame whose checksum did not match.
    Checksum,
    /// A frame of the wrong length.
    Length,
    /// A field outside its legal range (or unparsable number).
    Range,
    /// A sample at the sensor's saturation limit (the frame is still delivered, flagged).
    Saturation,
    /// A well-formed frame of a kind this decoder does not handle.
    Unsupported,
    /// A frame longer than the decoder's buffer.
    BufferFull,
    /// A frame the checksum (or, without one, the framing) let through whose values jump
    /// beyond what the sensor can do between two samples: a chance match in garbage.
    Implausible,
}

impl DecodeErrorKind {
    /// All kinds, in the order of [`DecodeStats::errors`].
    pub const ALL: [DecodeErrorKind; 8] = [
        DecodeErrorKind::Framing,
        DecodeErrorKind::Checksum,
        DecodeErrorKind::Length,
        DecodeErrorKind::Range,
        DecodeErrorKind::Saturation,
        DecodeErrorKind::Unsupported,
        DecodeErrorKind::BufferFull,
        DecodeErrorKind::Implausible,
    ];

    /// Index into [`DecodeStats::errors`].
    pub fn index(self) -> usize {
        match self {
            DecodeErrorKind::Framing => 0,
            DecodeErrorKind::Checksum => 1,
            DecodeErrorKind::Length => 2,
            DecodeErrorKind::Range => 3,
            DecodeErrorKind::Saturation => 4,
            DecodeErrorKind::Unsupported => 5,
            DecodeErrorKind::BufferFull => 6,
            DecodeErrorKind::Implausible => 7,
        }
    }

    /// A short lower-case name (`"checksum"`), for summaries.
    pub fn name(self) -> &'static str {
        match self {
            DecodeErrorKind::Framing => "framing",
            DecodeErrorKind::Checksum => "checksum",
            DecodeErrorKind::Length => "length",
            DecodeErrorKind::Range => "range",
            DecodeErrorKind::Saturation => "saturation",
            DecodeErrorKind::Unsupported => "unsupported",
            DecodeErrorKind::BufferFull => "buffer_full",
            DecodeErrorKind::Implausible => "implausible",
        }
    }
}

impl fmt::Display for DecodeErrorKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// A protocol's own error type: says what went wrong, and maps to a shared kind.
pub trait ProtocolError: fmt::Debug + fmt::Display {
    /// The shared kind of this error.
    fn kind(&self) -> DecodeErrorKind;
}

/// Byte and error accounting of a decoder.
///
/// Invariant: `bytes_in == frame_bytes + dropped_bytes + pending` where `pending` is
/// [`Decoder::pending`].
#[derive(Copy, Clone, Debug, Default, PartialEq, Eq)]
pub struct DecodeStats {
    /// Bytes pushed in.
    pub bytes_in: u64,
    /// Bytes that belonged to delivered frames.
    pub frame_bytes: u64,
    /// Bytes dropped (garbage, bad frames).
    pub dropped_bytes: u64,
    /// Frames delivered.
    pub frames: u64,
    /// Error count per [`DecodeErrorKind`] (index with [`DecodeErrorKind::index`]).
    pub errors: [u64; 8],
}

impl DecodeStats {
    /// Errors of one kind.
    pub fn errors_of(&self, kind: DecodeErrorKind) -> u64 {
        self.errors[kind.index()]
    }

    /// All errors.
    pub fn total_errors(&self) -> u64 {
        self.errors.iter().sum()
    }

    /// Records one error.
    pub fn count_error(&mut self, kind: DecodeErrorKind) {
        self.errors[kind.index()] += 1;
    }
}

/// A push-style decoder over bytes.
pub trait Decoder {
    /// What a complete frame decodes to.
    type Frame;
    /// The protocol's error.
    type Error: ProtocolError;

    /// Takes one byte. Completed frames and errors are queued for [`Decoder::poll`].
    fn push_byte(&mut self, byte: u8);

    /// Takes the next queued frame or error, if any.
    fn poll(&mut self) -> Option<Result<Self::Frame, Self::Error>>;

    /// Bytes held, waiting for the rest of a frame.
    fn pending(&self) -> usize;

    /// The byte and error accounting so far.
    fn stats(&self) -> &DecodeStats;

    /// Feeds a chunk; the iterator yields everything that completes. Run it to its end: bytes
    /// of the chunk not yet pushed when it is dropped are not consumed.
    fn feed<'a>(&'a mut self, bytes: &'a [u8]) -> Feed<'a, Self>
    where
        Self: Sized,
    {
        Feed {
            decoder: self,
            bytes,
        }
    }
}

/// The iterator of [`Decoder::feed`].
pub struct Feed<'a, D: Decoder> {
    decoder: &'a mut D,
    bytes: &'a [u8],
}

impl<D: Decoder> Feed<'_, D> {
    /// Bytes of the chunk not yet pushed.
    pub fn remaining(&self) -> usize {
        self.bytes.len()
    }
}

impl<D: Decoder> Iterator for Feed<'_, D> {
    type Item = Result<D::Frame, D::Error>;

    fn next(&mut self) -> Option<Self::Item> {
        loop {
            if let Some(item) = self.decoder.poll() {
                return Some(item);
            }
            let (&first, rest) = self.bytes.split_first()?;
            self.bytes = rest;
            self.decoder.push_byte(first);
        }
    }
}

/// Drains what a decoder still holds: the iterator of the protocols' `finish()` (end of stream).
pub struct Drain<'a, D: Decoder> {
    decoder: &'a mut D,
}

impl<'a, D: Decoder> Drain<'a, D> {
    /// Drains `decoder` through [`Decoder::poll`].
    pub fn new(decoder: &'a mut D) -> Self {
        Drain { decoder }
    }
}

impl<D: Decoder> Iterator for Drain<'_, D> {
    type Item = Result<D::Frame, D::Error>;

    fn next(&mut self) -> Option<Self::Item> {
        self.decoder.poll()
    }
}
