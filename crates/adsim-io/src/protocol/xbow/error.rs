//! Errors of the Crossbow decoder and reply parsers.

use core::fmt;

use crate::protocol::decode::{DecodeErrorKind, ProtocolError};

/// What went wrong with Crossbow bytes. `at_byte` is the stream offset (bytes pushed since the
/// decoder was created) where the dropped bytes began.
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub enum XbowError {
    /// Bytes that start no packet (no 0xFF header, or a header whose 18 bytes fail the
    /// checksum): garbage, resynchronising. `bad_checksums` counts the candidate headers whose
    /// checksum failed.
    Resync {
        /// Stream offset of the first dropped byte.
        at_byte: u64,
        /// Bytes dropped.
        dropped: u32,
        /// Of the candidate headers among them, how many failed the checksum.
        bad_checksums: u32,
    },
    /// Packets of another length with valid checksums: the unit is a VG/AHRS model or in
    /// another mode (22 = VG angle mode, 24 = AHRS scaled/voltage, 30 = AHRS angle mode).
    PacketSize {
        /// Stream offset of the packet.
        at_byte: u64,
        /// Its length.
        len: u32,
    },
    /// A packet whose checksum matched but whose temperature word is outside what the unit's
    /// sensor can read (−55…+100 °C; the word is a 12-bit ADC count): a chance match of the
    /// one-byte checksum in garbage. Its header byte is dropped and the search goes on.
    OutOfRange {
        /// Stream offset of the candidate packet.
        at_byte: u64,
        /// The temperature word.
        temp_raw: u16,
    },
    /// A packet whose checksum matched but whose values jump from the last packet further than
    /// the unit can between two samples (see [`super::MAX_TEMP_JUMP_RAW`],
    /// [`super::MAX_ACCEL_JUMP_RAW`]). Its header byte is dropped.
    Implausible {
        /// Stream offset of the candidate packet.
        at_byte: u64,
        /// The word that jumped: `"temperature"`, `"accel x"`, `"accel y"`, `"accel z"`.
        word: &'static str,
        /// Its value in the last packet delivered.
        from: i32,
        /// Its value in the candidate.
        to: i32,
    },
    /// Bytes left at the end of the stream that do not make a packet.
    Truncated {
        /// Stream offset of the first.
        at_byte: u64,
        /// How many.
        len: u32,
    },
    /// Bytes pushed while the output queue was full (the caller did not poll).
    Overflow {
        /// Bytes dropped.
        dropped: u32,
    },
    /// A serial-number or version reply of the wrong length or without the 0xFF header.
    BadReply {
        /// Its length.
        len: usize,
    },
    /// A reply whose checksum does not match.
    ReplyChecksum {
        /// The checksum in the reply.
        found: u8,
        /// The sum of its bytes.
        computed: u8,
    },
    /// A configuration value out of range (a range ≤ 0 or non-finite, a sign other than ±1,
    /// a poll rate ≤ 0).
    InvalidConfig {
        /// Which setting.
        field: &'static str,
    },
    /// The output buffer is too small.
    BufferTooSmall {
        /// Bytes needed.
        needed: usize,
    },
}

impl ProtocolError for XbowError {
    fn kind(&self) -> DecodeErrorKind {
        match self {
            XbowError::Resync { bad_checksums, .. } if *bad_checksums > 0 => {
                DecodeErrorKind::Checksum
            }
            XbowError::Resync { .. } | XbowError::BadReply { .. } => DecodeErrorKind::Framing,
            XbowError::ReplyChecksum { .. } => DecodeErrorKind::Checksum,
            XbowError::PacketSize { .. } | XbowError::Truncated { .. } => DecodeErrorKind::Length,
            XbowError::Overflow { .. } | XbowError::BufferTooSmall { .. } => {
                DecodeErrorKind::BufferFull
            }
            XbowError::InvalidConfig { .. } | XbowError::OutOfRange { .. } => {
                DecodeErrorKind::Range
            }
            XbowError::Implausible { .. } => DecodeErrorKind::Implausible,
        }
    }
}

impl fmt::Display for XbowError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            XbowError::Resync {
                at_byte,
                dropped,
                bad_checksums,
            } => {
                write!(
                    f,
                    "IMU400: {dropped} byte(s) at offset {at_byte} start no packet (dropped"
                )?;
                if bad_checksums > 0 {
                    write!(f, "; {bad_checksums} 0xFF header(s) failed the checksum")?;
                }
                f.write_str(")")
            }
            XbowError::PacketSize { at_byte, len } => write!(
                f,
                "IMU400: {len}-byte packet at offset {at_byte} (an IMU400 sends 18; is this a VG/AHRS unit or another mode?)"
            ),
            XbowError::OutOfRange { at_byte, temp_raw } => write!(
                f,
                "IMU400: packet at offset {at_byte} passes the checksum but its temperature word {temp_raw} is beyond the sensor (a chance match in garbage; dropped)"
            ),
            XbowError::Implausible {
                at_byte,
                word,
                from,
                to,
            } => write!(
                f,
                "IMU400: packet at offset {at_byte} passes the checksum but its {word} word jumps from {from} to {to}, beyond the sensor between two samples (a chance match in garbage; dropped)"
            ),
            XbowError::Truncated { at_byte, len } => write!(
                f,
                "IMU400: stream ends with {len} byte(s) of an incomplete packet at offset {at_byte}"
            ),
            XbowError::Overflow { dropped } => write!(
                f,
                "IMU400: {dropped} byte(s) dropped because the decoder's output was not polled"
            ),
            XbowError::BadReply { len } => {
                write!(f, "IMU400: reply of {len} bytes is not a framed reply")
            }
            XbowError::ReplyChecksum { found, computed } => write!(
                f,
                "IMU400: reply checksum 0x{found:02X}, bytes sum to 0x{computed:02X}"
            ),
            XbowError::InvalidConfig { field } => {
                write!(f, "IMU400: invalid configuration value for {field}")
            }
            XbowError::BufferTooSmall { needed } => {
                write!(f, "IMU400: output needs a {needed}-byte buffer")
            }
        }
    }
}

impl core::error::Error for XbowError {}
