//! Honeywell HMR2300 smart digital magnetometer (docs/protocols.md §1).
//!
//! The unit sends X, Y, Z in counts (15 000 counts per gauss) either as 28-byte ASCII lines
//! (`*ddA`, sign `-` or space, leading zeros as spaces, a thousands comma) or as 7-byte binary
//! frames (`*ddB`, two's complement big-endian, then CR). [`Hmr2300Decoder`] recognises the
//! format from the bytes. Binary frames have no checksum and a data byte can be 0x0D, so the
//! decoder frames them by length and confirms alignment over three consecutive frames before
//! it trusts a stream (once locked, one frame at a time).
//!
//! ```
//! use adsim_io::decode::Decoder;
//! use adsim_io::hmr2300::{encode_ascii, Hmr2300Decoder, MagSample};
//!
//! let line = encode_ascii(&MagSample { counts: [-4030, 2778, 3589] });
//! assert_eq!(&line[..27], b"- 4,030    2,778    3,589  ");
//! let mut decoder = Hmr2300Decoder::new();
//! let frames: Vec<_> = decoder.feed(&line).collect();
//! let frame = frames[0].as_ref().unwrap();
//! assert_eq!(frame.sample.counts, [-4030, 2778, 3589]);
//! assert!((frame.sample.field_in_sensor_nt()[0] - (-4030.0 / 15_000.0 * 1e5)).abs() < 1e-9);
//! ```

mod command;
mod decode;
mod device;
mod encode;
mod error;

pub use command::{
    AddressedCommand, BaudRate, Command, CommandBytes, CommandList, GLOBAL_ID, Hmr2300Config,
    QueryResponse, RATE_TABLE_SPS, RateRow, Reply, ShortText, max_rate_sps, parse_query,
    parse_reply, rate_supported,
};
pub use decode::Finish;
pub use decode::{
    ASCII_FRAME_LEN, BINARY_CONFIRM_FRAMES, BINARY_FRAME_LEN, Hmr2300Decoder,
    MAX_FIELD_JUMP_COUNTS, PAUSE_COUNTED_S,
};
pub use device::{MAX_COMMAND_LEN, ReplyBytes, parse_command};
pub use encode::{encode_ascii, encode_binary};
pub use error::Hmr2300Error;

/// Counts per gauss of the HMR2300 ([HMR-DS]: +1.0 G = 15,000 = 0x3A98).
pub const COUNTS_PER_GAUSS: f64 = 15_000.0;
/// Nanotesla per gauss (1 G = 10⁻⁴ T = 10⁵ nT).
pub const NT_PER_GAUSS: f64 = 1e5;
/// Largest in-spec magnitude in counts (±2 G full scale). Readings beyond it are saturated.
pub const FULL_SCALE_COUNTS: i16 = 30_000;

/// The output format of the unit.
#[derive(Copy, Clone, Debug, PartialEq, Eq, Hash)]
#[cfg_attr(feature = "std", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "std", serde(rename_all = "lowercase"))]
pub enum OutputFormat {
    /// 28-byte ASCII lines (`*ddA`, the factory default).
    Ascii,
    /// 7-byte binary frames (`*ddB`).
    Binary,
}

impl OutputFormat {
    /// Bytes per sample on the wire.
    pub fn frame_len(self) -> usize {
        match self {
            OutputFormat::Ascii => ASCII_FRAME_LEN,
            OutputFormat::Binary => BINARY_FRAME_LEN,
        }
    }

    /// `"ascii"` or `"binary"`.
    pub fn name(self) -> &'static str {
        match self {
            OutputFormat::Ascii => "ascii",
            OutputFormat::Binary => "binary",
        }
    }
}

/// One X, Y, Z reading in raw counts, sensor axes.
#[derive(Copy, Clone, Debug, Default, PartialEq, Eq, Hash)]
#[cfg_attr(feature = "std", derive(serde::Serialize, serde::Deserialize))]
pub struct MagSample {
    /// X, Y, Z in counts (15 000 per gauss).
    pub counts: [i16; 3],
}

impl MagSample {
    /// The wire integers.
    pub fn counts_raw(&self) -> [i16; 3] {
        self.counts
    }

    /// The field in the sensor frame, nT.
    pub fn field_in_sensor_nt(&self) -> [f64; 3] {
        self.counts
            .map(|c| f64::from(c) / COUNTS_PER_GAUSS * NT_PER_GAUSS)
    }

    /// The counts the unit would report for `field` (nT): rounded to the nearest count, clamped
    /// to the int16 range the wire can carry (a non-finite component gives 0).
    pub fn from_field_nt(field: [f64; 3]) -> Self {
        MagSample {
            counts: field.map(|nt| round_to_i16(nt / NT_PER_GAUSS * COUNTS_PER_GAUSS)),
        }
    }

    /// Whether any axis is beyond the ±2 G full scale (|counts| > 30 000); such readings are
    /// delivered but out of spec (a unit near a magnet reads up to the int16 limits).
    pub fn is_saturated(&self) -> bool {
        self.counts
            .iter()
            .any(|&c| c.unsigned_abs() > FULL_SCALE_COUNTS.unsigned_abs())
    }
}

/// Rounds half away from zero and saturates (`as` saturates and maps NaN to 0).
pub(crate) fn round_to_i16(x: f64) -> i16 {
    if x >= 0.0 {
        (x + 0.5) as i16
    } else {
        (x - 0.5) as i16
    }
}

/// A decoded sample with how it arrived.
#[derive(Copy, Clone, Debug, PartialEq, Eq, Hash)]
#[cfg_attr(feature = "std", derive(serde::Serialize, serde::Deserialize))]
pub struct MagFrame {
    /// The reading.
    pub sample: MagSample,
    /// The wire format it came in.
    pub format: OutputFormat,
    /// [`MagSample::is_saturated`], precomputed.
    pub saturated: bool,
}
