//! Crossbow IMU400 family (IMU400CC/CD; docs/protocols.md §2): 18-byte packets that start with
//! 0xFF and end with an 8-bit checksum, in scaled (`c`) or voltage (`r`) mode, 38 400 baud.
//!
//! [`Imu400Decoder`] frames packets (and says so when the unit sends 22-, 24- or 30-byte
//! packets of a VG/AHRS model instead); [`ImuConfig`] turns a packet's words into SI units
//! with the unit's ranges (GR, RR) and the [`ImuConfig::accel_sign`] convention;
//! [`CounterTracker`] spots dropped and repeated packets from the 16-bit time word;
//! [`PollScheduler`] says when to send the next `G`.
//!
//! ```
//! use adsim_io::decode::Decoder;
//! use adsim_io::xbow::{encode_packet, Imu400Decoder, ImuConfig, ImuPacket};
//!
//! let config = ImuConfig::default();
//! // A level unit at rest: Crossbow reports +1 g on its z (down) axis.
//! let packet = ImuPacket { rate_raw: [0; 3], accel_raw: [0, 0, 10_923], temp_raw: 1500, counter: 65_535 };
//! let mut decoder = Imu400Decoder::new();
//! let decoded = decoder.feed(&encode_packet(&packet)).next().unwrap().unwrap();
//! assert_eq!(decoded, packet);
//! let sample = config.to_sample(&decoded);
//! assert!((sample.specific_force_mps2[2] + 9.80665).abs() < 1e-3); // (0, 0, -g)
//! ```

mod command;
mod decode;
mod encode;
mod error;
mod scale;

pub use command::{Command, PollScheduler, parse_serial_number, parse_version, setup_commands};
pub use decode::{
    ALTERNATE_PACKET_LENS, CounterEvent, CounterTracker, Finish, Imu400Decoder, MAX_ACCEL_JUMP_RAW,
    MAX_TEMP_JUMP_RAW, TEMP_RAW_PLAUSIBLE,
};
pub use encode::{encode_packet, encode_serial_number, encode_version};
pub use error::XbowError;
pub use scale::{
    ACCEL_SIGN_DEFAULT, FULL_SCALE_DIVISOR, ImuConfig, ImuMode, ImuSample, STANDARD_GRAVITY_MPS2,
    VoltageSample, temp_raw_from_c, temperature_c,
};

/// Bytes of an IMU400 packet: header, 8 words, checksum.
pub const PACKET_LEN: usize = 18;
/// The packet header byte.
pub const HEADER: u8 = 0xFF;

/// The checksum of a packet body: the sum of the bytes after the header, before the checksum,
/// modulo 256.
pub fn checksum(body: &[u8]) -> u8 {
    body.iter().fold(0u8, |sum, &b| sum.wrapping_add(b))
}

/// An 18-byte packet's words, as on the wire. In voltage mode the six sensor words are 12-bit
/// ADC readings (0–4095 for 0–5 V).
#[derive(Copy, Clone, Debug, Default, PartialEq, Eq, Hash)]
#[cfg_attr(feature = "std", derive(serde::Serialize, serde::Deserialize))]
pub struct ImuPacket {
    /// Roll, pitch, yaw rate words (x, y, z), int16.
    pub rate_raw: [i16; 3],
    /// Acceleration words x, y, z, int16.
    pub accel_raw: [i16; 3],
    /// Temperature sensor word, unsigned (a 12-bit ADC reading).
    pub temp_raw: u16,
    /// The free-running 16-bit time counter (counts down; tick unconfirmed).
    pub counter: u16,
}

/// The IMU400's baud rate as adsim sets it up (the paper's 38 400).
pub const DEFAULT_BAUD: u32 = 38_400;
/// The rate at which the logger polls the IMU400 in polled mode (the paper's 20 Hz).
pub const DEFAULT_POLL_HZ: f64 = 20.0;
