//! [`Z12Error`]: what was wrong with a stretch of Ashtech bytes, and where.

use core::fmt;

use crate::protocol::decode::{DecodeErrorKind, ProtocolError};

/// One dropped stretch of bytes or one rejected sentence. `at` is the stream offset (bytes
/// pushed before it) of its first byte.
#[derive(Clone, Debug, PartialEq)]
#[non_exhaustive]
pub enum Z12Error {
    /// Bytes outside any sentence (no `$` start).
    Garbage {
        /// Stream offset of the first byte.
        at: u64,
        /// Bytes dropped.
        bytes: usize,
    },
    /// A sentence cut short by a new `$` or by the end of the stream.
    Truncated {
        /// Stream offset of its `$`.
        at: u64,
        /// Bytes dropped.
        bytes: usize,
    },
    /// A line without a `*hh` checksum at its end (the Z-12 always sends one).
    MissingChecksum {
        /// Stream offset of its `$`.
        at: u64,
        /// Bytes dropped.
        bytes: usize,
    },
    /// A line with bytes that are not printable ASCII.
    NotAscii {
        /// Stream offset of its `$`.
        at: u64,
        /// Bytes dropped.
        bytes: usize,
    },
    /// The `*hh` checksum does not match the XOR of the bytes between `$` and `*`.
    Checksum {
        /// Stream offset of its `$`.
        at: u64,
        /// Bytes dropped.
        bytes: usize,
        /// The XOR computed over the line.
        computed: u8,
        /// The value sent.
        found: u8,
    },
    /// A line longer than the decoder's buffer ([`super::MAX_SENTENCE_LEN`]).
    TooLong {
        /// Stream offset of its `$`.
        at: u64,
        /// Bytes dropped.
        bytes: usize,
    },
    /// A binary `$PASHR,MCA`/`$PASHR,PBN` record that does not end in CR LF where its length
    /// says, and is not a valid ASCII sentence either.
    BinaryLength {
        /// Stream offset of its `$`.
        at: u64,
        /// Bytes dropped.
        bytes: usize,
        /// `"MCA"` or `"PBN"`.
        record: &'static str,
    },
    /// A binary record whose checksum does not match.
    BinaryChecksum {
        /// Stream offset of its `$`.
        at: u64,
        /// Bytes dropped.
        bytes: usize,
        /// `"MCA"` or `"PBN"`.
        record: &'static str,
        /// The checksum computed.
        computed: u16,
        /// The checksum sent.
        found: u16,
    },
    /// A well-framed sentence with a field that is missing, unparsable or out of range.
    Field {
        /// Stream offset of its `$`.
        at: u64,
        /// Bytes dropped.
        bytes: usize,
        /// The sentence type (`"GGA"`, `"PASHR,POS"`, ...).
        sentence: String,
        /// What was wrong, naming the field.
        reason: String,
    },
    /// A `$PASHR` sentence that is not Ashtech: the OxTS/RT300 attitude sentence, which uses
    /// the same header (`$PASHR,hhmmss.sss,heading,T,...`).
    NotAshtech {
        /// Stream offset of its `$`.
        at: u64,
        /// Bytes dropped.
        bytes: usize,
    },
}

impl Z12Error {
    /// Stream offset of the first byte concerned.
    pub fn at(&self) -> u64 {
        match self {
            Z12Error::Garbage { at, .. }
            | Z12Error::Truncated { at, .. }
            | Z12Error::MissingChecksum { at, .. }
            | Z12Error::NotAscii { at, .. }
            | Z12Error::Checksum { at, .. }
            | Z12Error::TooLong { at, .. }
            | Z12Error::BinaryLength { at, .. }
            | Z12Error::BinaryChecksum { at, .. }
            | Z12Error::Field { at, .. }
            | Z12Error::NotAshtech { at, .. } => *at,
        }
    }

    /// Bytes dropped with this error.
    pub fn bytes(&self) -> usize {
        match self {
            Z12Error::Garbage { bytes, .. }
            | Z12Error::Truncated { bytes, .. }
            | Z12Error::MissingChecksum { bytes, .. }
            | Z12Error::NotAscii { bytes, .. }
            | Z12Error::Checksum { bytes, .. }
            | Z12Error::TooLong { bytes, .. }
            | Z12Error::BinaryLength { bytes, .. }
            | Z12Error::BinaryChecksum { bytes, .. }
            | Z12Error::Field { bytes, .. }
            | Z12Error::NotAshtech { bytes, .. } => *bytes,
        }
    }
}

impl ProtocolError for Z12Error {
    fn kind(&self) -> DecodeErrorKind {
        match self {
            Z12Error::Garbage { .. }
            | Z12Error::Truncated { .. }
            | Z12Error::MissingChecksum { .. }
            | Z12Error::NotAscii { .. } => DecodeErrorKind::Framing,
            Z12Error::Checksum { .. } | Z12Error::BinaryChecksum { .. } => {
                DecodeErrorKind::Checksum
            }
            Z12Error::TooLong { .. } => DecodeErrorKind::BufferFull,
            Z12Error::BinaryLength { .. } => DecodeErrorKind::Length,
            Z12Error::Field { .. } => DecodeErrorKind::Range,
            Z12Error::NotAshtech { .. } => DecodeErrorKind::Unsupported,
        }
    }
}

impl fmt::Display for Z12Error {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Z12Error::Garbage { at, bytes } => {
                write!(f, "{bytes} bytes outside any sentence at byte {at}")
            }
            Z12Error::Truncated { at, bytes } => {
                write!(f, "sentence at byte {at} cut short after {bytes} bytes")
            }
            Z12Error::MissingChecksum { at, bytes } => {
                write!(
                    f,
                    "sentence at byte {at} ({bytes} bytes) has no *hh checksum"
                )
            }
            Z12Error::NotAscii { at, bytes } => {
                write!(
                    f,
                    "sentence at byte {at} ({bytes} bytes) is not printable ASCII"
                )
            }
            Z12Error::Checksum {
                at,
                computed,
                found,
                ..
            } => write!(
                f,
                "sentence at byte {at}: checksum *{found:02X} sent, *{computed:02X} computed"
            ),
            Z12Error::TooLong { at, bytes } => write!(
                f,
                "sentence at byte {at} longer than {bytes} bytes (limit {})",
                super::MAX_SENTENCE_LEN
            ),
            Z12Error::BinaryLength { at, record, bytes } => write!(
                f,
                "binary $PASHR,{record} record at byte {at} does not end in CR LF at its length ({bytes} bytes dropped)"
            ),
            Z12Error::BinaryChecksum {
                at,
                record,
                computed,
                found,
                ..
            } => write!(
                f,
                "binary $PASHR,{record} record at byte {at}: checksum {found:#06x} sent, {computed:#06x} computed"
            ),
            Z12Error::Field {
                at,
                sentence,
                reason,
                ..
            } => write!(f, "{sentence} sentence at byte {at}: {reason}"),
            Z12Error::NotAshtech { at, .. } => write!(
                f,
                "$PASHR sentence at byte {at} is the OxTS attitude sentence, not Ashtech"
            ),
        }
    }
}

impl std::error::Error for Z12Error {}
