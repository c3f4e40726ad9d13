//! Words → SI units ([XB-VG700] Appendix B, docs/protocols.md §2.4).

use super::{ImuPacket, XbowError};
use crate::protocol::hmr2300::round_to_i16;

/// The divisor of the scale formulas: 2¹⁵ − 1, as the manual and [XB-gav] use (the int16 full
/// scale is 1.5 × the nominal range).
pub const FULL_SCALE_DIVISOR: f64 = 32_767.0;
/// Headroom of the int16 full scale over the nominal range.
const HEADROOM: f64 = 1.5;
/// Standard gravity, m/s²: the manual's "g".
pub const STANDARD_GRAVITY_MPS2: f64 = adsim_core::geomag::STANDARD_GRAVITY_MPS2;
/// Default [`ImuConfig::accel_sign`]: −1.
///
/// Crossbow units report the acceleration of gravity, +1 g on the z (down) axis of a level unit
/// at rest ([XB-jage] negates the words to get +g on the up axis, the ROS convention). adsim
/// reports specific force, which at rest is (0, 0, −g) on a level FRD body (DESIGN.md), so
/// the words are negated. The sign of a particular unit is unconfirmed (protocols.md §2.4):
/// check with the unit lying still and level — z must read about −9.81 m/s²; if it reads
/// +9.81, set `accel_sign` to +1. Never fix it with the alignment (flipping all axes is not a
/// rotation).
pub const ACCEL_SIGN_DEFAULT: f64 = -1.0;

const VOLTS_PER_COUNT: f64 = 5.0 / 4096.0;

/// Which data the unit sends.
#[derive(Copy, Clone, Debug, PartialEq, Eq, Hash)]
#[cfg_attr(feature = "std", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "std", serde(rename_all = "lowercase"))]
pub enum ImuMode {
    /// Scaled sensor mode (`c`): rates and accelerations as int16 fractions of the ranges.
    Scaled,
    /// Voltage mode (`r`, the power-up state): 12-bit ADC readings, 0–5 V.
    Voltage,
}

/// How to read a unit's packets. The default is the experiment's IMU400CD-200: scaled mode,
/// RR = 200 °/s, GR = 2 g (the -200 suffix gives RR; GR of that model is unconfirmed: at rest
/// |a| must come out as 1 g, not 0.5 g or 2 g), accel_sign [`ACCEL_SIGN_DEFAULT`].
#[derive(Copy, Clone, Debug, PartialEq)]
#[cfg_attr(feature = "std", derive(serde::Serialize, serde::Deserialize))]
pub struct ImuConfig {
    /// Scaled or voltage mode.
    pub mode: ImuMode,
    /// GR: the accelerometer range, g (±2 g → 2).
    pub accel_range_g: f64,
    /// RR: the rate-sensor range, °/s (±200 °/s → 200).
    pub rate_range_dps: f64,
    /// +1 or −1: multiplies the acceleration words so that a level unit at rest gives
    /// (0, 0, −g). See [`ACCEL_SIGN_DEFAULT`].
    pub accel_sign: f64,
}

impl Default for ImuConfig {
    fn default() -> Self {
        ImuConfig {
            mode: ImuMode::Scaled,
            accel_range_g: 2.0,
            rate_range_dps: 200.0,
            accel_sign: ACCEL_SIGN_DEFAULT,
        }
    }
}

/// A scaled-mode packet in SI units, sensor axes.
#[derive(Copy, Clone, Debug, Default, PartialEq)]
#[cfg_attr(feature = "std", derive(serde::Serialize, serde::Deserialize))]
pub struct ImuSample {
    /// Angular rate x, y, z, rad/s.
    pub rate_rps: [f64; 3],
    /// Specific force x, y, z, m/s² ((0, 0, −g) level at rest).
    pub specific_force_mps2: [f64; 3],
    /// Temperature, °C.
    pub temperature_c: f64,
    /// The packet's time counter.
    pub counter: u16,
}

/// A voltage-mode packet in volts.
#[derive(Copy, Clone, Debug, Default, PartialEq)]
#[cfg_attr(feature = "std", derive(serde::Serialize, serde::Deserialize))]
pub struct VoltageSample {
    /// Gyro x, y, z output, V.
    pub gyro_v: [f64; 3],
    /// Accelerometer x, y, z output, V.
    pub accel_v: [f64; 3],
    /// Temperature sensor output, V.
    pub temp_v: f64,
    /// The packet's time counter.
    pub counter: u16,
}

fn round_to_u16(x: f64) -> u16 {
    // `as` saturates and maps NaN to 0.
    (x + 0.5) as u16
}

impl ImuConfig {
    /// Checks that the ranges are finite and positive and the sign is ±1.
    pub fn validate(&self) -> Result<(), XbowError> {
        if !(self.accel_range_g.is_finite() && self.accel_range_g > 0.0) {
            return Err(XbowError::InvalidConfig {
                field: "accel_range_g",
            });
        }
        if !(self.rate_range_dps.is_finite() && self.rate_range_dps > 0.0) {
            return Err(XbowError::InvalidConfig {
                field: "rate_range_dps",
            });
        }
        if self.accel_sign != 1.0 && self.accel_sign != -1.0 {
            return Err(XbowError::InvalidConfig {
                field: "accel_sign",
            });
        }
        Ok(())
    }

    /// rad/s per rate word.
    pub fn rps_per_count(&self) -> f64 {
        self.rate_range_dps * HEADROOM / FULL_SCALE_DIVISOR * (core::f64::consts::PI / 180.0)
    }

    /// m/s² per acceleration word (before [`ImuConfig::accel_sign`]).
    pub fn mps2_per_count(&self) -> f64 {
        self.accel_range_g * HEADROOM / FULL_SCALE_DIVISOR * STANDARD_GRAVITY_MPS2
    }

    /// A scaled-mode packet in SI units (for voltage-mode packets use
    /// [`ImuConfig::to_voltages`]; the temperature is right in both).
    pub fn to_sample(&self, p: &ImuPacket) -> ImuSample {
        let rate = self.rps_per_count();
        let accel = self.accel_sign * self.mps2_per_count();
        ImuSample {
            rate_rps: p.rate_raw.map(|w| f64::from(w) * rate),
            specific_force_mps2: p.accel_raw.map(|w| f64::from(w) * accel),
            temperature_c: temperature_c(p.temp_raw),
            counter: p.counter,
        }
    }

    /// The packet a unit with this configuration sends for `s` (rounded to the nearest word,
    /// clamped to the word's range; non-finite values give 0).
    pub fn to_packet(&self, s: &ImuSample) -> ImuPacket {
        let rate = self.rps_per_count();
        let accel = self.accel_sign * self.mps2_per_count();
        ImuPacket {
            rate_raw: s.rate_rps.map(|v| round_to_i16(v / rate)),
            accel_raw: s.specific_force_mps2.map(|v| round_to_i16(v / accel)),
            temp_raw: temp_raw_from_c(s.temperature_c),
            counter: s.counter,
        }
    }

    /// A voltage-mode packet in volts (words × 5 V / 4096).
    pub fn to_voltages(&self, p: &ImuPacket) -> VoltageSample {
        // Voltage words are unsigned: reinterpret the int16 bit pattern.
        let volts = |w: i16| f64::from(w as u16) * VOLTS_PER_COUNT;
        VoltageSample {
            gyro_v: p.rate_raw.map(volts),
            accel_v: p.accel_raw.map(volts),
            temp_v: f64::from(p.temp_raw) * VOLTS_PER_COUNT,
            counter: p.counter,
        }
    }

    /// The voltage-mode packet for `v` (rounded, clamped to 0–65535 counts).
    pub fn voltage_packet(&self, v: &VoltageSample) -> ImuPacket {
        let word = |volts: f64| round_to_u16(volts / VOLTS_PER_COUNT) as i16;
        ImuPacket {
            rate_raw: v.gyro_v.map(word),
            accel_raw: v.accel_v.map(word),
            temp_raw: round_to_u16(v.temp_v / VOLTS_PER_COUNT),
            counter: v.counter,
        }
    }
}

/// Temperature word → °C: [(word × 5 / 4096) − 1.375] × 44.44.
pub fn temperature_c(temp_raw: u16) -> f64 {
    (f64::from(temp_raw) * VOLTS_PER_COUNT - 1.375) * 44.44
}

/// °C → temperature word (inverse of [`temperature_c`], rounded and clamped).
pub fn temp_raw_from_c(temperature_c: f64) -> u16 {
    round_to_u16((temperature_c / 44.44 + 1.375) / VOLTS_PER_COUNT)
}
