//! The message payloads of a run and their JSON schemas (documented in `SCHEMAS.md`).
//!
//! Every message is one UTF-8 JSON object (message encoding `json`, schema encoding
//! `jsonschema`). Floats that are not finite are written as `null` (JSON has no NaN) and read
//! back as NaN, so a sample with an unknown value still round-trips.

use serde::{Deserialize, Deserializer, Serialize, Serializer};

/// A schema record: its name and the JSON Schema text.
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub struct SchemaDef {
    /// The schema name (`adsim.Imu`, `foxglove.LocationFix`).
    pub name: &'static str,
    /// The JSON Schema, as stored in the file.
    pub json: &'static str,
}

/// `adsim.RawBytes`: bytes read from or sent to a device.
pub const RAW_BYTES: SchemaDef = SchemaDef {
    name: "adsim.RawBytes",
    json: include_str!("schemas/adsim.RawBytes.json"),
};
/// `adsim.MagneticField`: a decoded magnetometer sample.
pub const MAGNETIC_FIELD: SchemaDef = SchemaDef {
    name: "adsim.MagneticField",
    json: include_str!("schemas/adsim.MagneticField.json"),
};
/// `adsim.Imu`: a decoded IMU sample.
pub const IMU: SchemaDef = SchemaDef {
    name: "adsim.Imu",
    json: include_str!("schemas/adsim.Imu.json"),
};
/// `adsim.GpsFix`: a merged GPS fix.
pub const GPS_FIX: SchemaDef = SchemaDef {
    name: "adsim.GpsFix",
    json: include_str!("schemas/adsim.GpsFix.json"),
};
/// `adsim.Attitude`: an attitude solution.
pub const ATTITUDE: SchemaDef = SchemaDef {
    name: "adsim.Attitude",
    json: include_str!("schemas/adsim.Attitude.json"),
};
/// `adsim.Truth`: a simulated run's truth (any JSON object).
pub const TRUTH: SchemaDef = SchemaDef {
    name: "adsim.Truth",
    json: include_str!("schemas/adsim.Truth.json"),
};
/// `foxglove.LocationFix` (Map panel), as published in `@foxglove/schemas` 2.1.0.
pub const LOCATION_FIX: SchemaDef = SchemaDef {
    name: "foxglove.LocationFix",
    json: include_str!("schemas/foxglove.LocationFix.json"),
};
/// `foxglove.FrameTransform` (3D panel), as published in `@foxglove/schemas` 2.1.0.
pub const FRAME_TRANSFORM: SchemaDef = SchemaDef {
    name: "foxglove.FrameTransform",
    json: include_str!("schemas/foxglove.FrameTransform.json"),
};
/// `foxglove.Log` (Log panel), as published in `@foxglove/schemas` 2.1.0.
pub const LOG: SchemaDef = SchemaDef {
    name: "foxglove.Log",
    json: include_str!("schemas/foxglove.Log.json"),
};

/// Every schema a run may hold.
pub const ALL: [SchemaDef; 9] = [
    RAW_BYTES,
    MAGNETIC_FIELD,
    IMU,
    GPS_FIX,
    ATTITUDE,
    TRUTH,
    LOCATION_FIX,
    FRAME_TRANSFORM,
    LOG,
];

// ---------------------------------------------------------------------------------------------
// adsim payloads

/// `/mag`: a decoded magnetometer sample, uncalibrated, in the sensor frame.
#[derive(Copy, Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MagMessage {
    /// The field in the sensor frame, nT (x, y, z).
    #[serde(deserialize_with = "de_f64_array")]
    pub field_nt: [f64; 3],
    /// The raw counts as on the wire (x, y, z).
    pub counts: [i16; 3],
    /// An axis at the sensor's saturation limit.
    pub saturated: bool,
}

/// `/imu`: a decoded IMU sample in the sensor frame.
#[derive(Copy, Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ImuMessage {
    /// Angular rate, rad/s (x, y, z).
    #[serde(deserialize_with = "de_f64_array")]
    pub rate_rps: [f64; 3],
    /// Specific force, m/s² (x, y, z); a level sensor at rest reads −g on z.
    #[serde(deserialize_with = "de_f64_array")]
    pub specific_force_mps2: [f64; 3],
    /// Sensor temperature, °C (NaN where the mode does not give it).
    #[serde(deserialize_with = "de_f64")]
    pub temperature_c: f64,
    /// The device's packet counter (wraps).
    pub counter: u16,
}

/// `/gps/fix`: the merged GPS fix (the Z-12 tracker's [`crate::protocol::z12::GpsFix`]).
pub type FixMessage = crate::protocol::z12::GpsFix;

/// The flags of an attitude solution. Missing flags read as `false`, so flags can be added.
#[derive(Copy, Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default)]
pub struct AttitudeFlags {
    /// No usable GPS fix yet: the reference field and gravity are those of the configured site.
    pub no_fix: bool,
    /// The last usable fix is old (the reference position may have moved).
    pub stale_fix: bool,
    /// The epoch's time was reconstructed (bare captures: start time plus nominal rate).
    pub reconstructed_time: bool,
    /// The observations are nearly parallel: the attitude about their common axis is weak.
    pub degenerate_geometry: bool,
    /// `/attitude/filtered`: the epoch's accelerometer update was gated out (χ² or divergence).
    /// Written only when true, so the QUEST channels' messages stay as they were.
    #[serde(skip_serializing_if = "is_false")]
    pub accel_rejected: bool,
    /// `/attitude/filtered`: the epoch's magnetometer update was gated out or judged disturbed.
    /// Written only when true.
    #[serde(skip_serializing_if = "is_false")]
    pub mag_rejected: bool,
}

fn is_false(b: &bool) -> bool {
    !*b
}

/// `/attitude/uncalibrated`, `/attitude/calibrated`, `/attitude/filtered`: one attitude epoch.
#[derive(Copy, Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct AttitudeMessage {
    /// `ned_from_body`, Hamilton, scalar first (w, x, y, z), w ≥ 0.
    #[serde(deserialize_with = "de_f64_array")]
    pub quaternion_wxyz: [f64; 4],
    /// Roll (3-2-1), degrees, (−180, 180].
    #[serde(deserialize_with = "de_f64")]
    pub roll_deg: f64,
    /// Pitch (3-2-1), degrees, [−90, 90].
    #[serde(deserialize_with = "de_f64")]
    pub pitch_deg: f64,
    /// Heading (3-2-1), degrees, [0, 360) clockwise from true north.
    #[serde(deserialize_with = "de_f64")]
    pub heading_deg: f64,
    /// 1σ of roll, degrees.
    #[serde(deserialize_with = "de_f64")]
    pub roll_std_deg: f64,
    /// 1σ of pitch, degrees.
    #[serde(deserialize_with = "de_f64")]
    pub pitch_std_deg: f64,
    /// 1σ of heading, degrees.
    #[serde(deserialize_with = "de_f64")]
    pub heading_std_deg: f64,
    /// Covariance of the body-frame attitude error δθ, rad², row-major 3×3.
    #[serde(deserialize_with = "de_f64_array")]
    pub covariance_rad2: [f64; 9],
    /// Wahba loss at the solution.
    #[serde(deserialize_with = "de_f64")]
    pub loss: f64,
    /// Conditions of the epoch.
    #[serde(default)]
    pub flags: AttitudeFlags,
}

/// The payload of `adsim.RawBytes`: base64 of the bytes, standard alphabet with padding.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub(crate) struct RawBytesJson {
    pub data: String,
}

// ---------------------------------------------------------------------------------------------
// Foxglove payloads (field names and types of the published schemas)

/// `foxglove.Timestamp` / JSON `time`: seconds and nanoseconds since the Unix epoch.
#[derive(Copy, Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Timestamp {
    /// Whole seconds.
    pub sec: u64,
    /// Nanoseconds, 0..=999 999 999.
    pub nsec: u32,
}

impl Timestamp {
    /// From ns since the Unix epoch; times before 1970 become 0 (Foxglove has no negative time).
    pub fn from_unix_ns(t_ns: i64) -> Timestamp {
        let t = u64::try_from(t_ns).unwrap_or(0);
        Timestamp {
            sec: t / 1_000_000_000,
            nsec: (t % 1_000_000_000) as u32,
        }
    }

    /// Back to ns since the Unix epoch (saturating).
    pub fn to_unix_ns(self) -> i64 {
        let ns = u128::from(self.sec) * 1_000_000_000 + u128::from(self.nsec);
        i64::try_from(ns).unwrap_or(i64::MAX)
    }
}

/// `foxglove.Vector3`.
#[derive(Copy, Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Vector3 {
    /// x.
    #[serde(deserialize_with = "de_f64")]
    pub x: f64,
    /// y.
    #[serde(deserialize_with = "de_f64")]
    pub y: f64,
    /// z.
    #[serde(deserialize_with = "de_f64")]
    pub z: f64,
}

/// `foxglove.Quaternion`, in Foxglove's field order x, y, z, w.
#[derive(Copy, Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Quaternion {
    /// x.
    #[serde(deserialize_with = "de_f64")]
    pub x: f64,
    /// y.
    #[serde(deserialize_with = "de_f64")]
    pub y: f64,
    /// z.
    #[serde(deserialize_with = "de_f64")]
    pub z: f64,
    /// w (the scalar).
    #[serde(deserialize_with = "de_f64")]
    pub w: f64,
}

impl Quaternion {
    /// From adsim's scalar-first (w, x, y, z).
    pub fn from_wxyz(q: [f64; 4]) -> Quaternion {
        Quaternion {
            x: q[1],
            y: q[2],
            z: q[3],
            w: q[0],
        }
    }

    /// To adsim's scalar-first (w, x, y, z).
    pub fn to_wxyz(self) -> [f64; 4] {
        [self.w, self.x, self.y, self.z]
    }
}

/// `foxglove.FrameTransform`: the pose of `child_frame_id` in `parent_frame_id`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FrameTransform {
    /// Time of the transform.
    pub timestamp: Timestamp,
    /// Parent frame (`world`, `ned`).
    pub parent_frame_id: String,
    /// Child frame (`ned`, `body`).
    pub child_frame_id: String,
    /// Origin of the child in the parent, m.
    pub translation: Vector3,
    /// Orientation of the child in the parent (`parent_from_child`).
    pub rotation: Quaternion,
}

/// `foxglove.LocationFix`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LocationFix {
    /// Time of the fix.
    pub timestamp: Timestamp,
    /// Frame of the antenna.
    pub frame_id: String,
    /// Latitude, degrees.
    #[serde(deserialize_with = "de_f64")]
    pub latitude: f64,
    /// Longitude, degrees.
    #[serde(deserialize_with = "de_f64")]
    pub longitude: f64,
    /// Altitude, m (here the WGS-84 ellipsoidal height).
    #[serde(deserialize_with = "de_f64")]
    pub altitude: f64,
    /// Position covariance, ENU, row-major, m²: always 9 numbers.
    #[serde(deserialize_with = "de_f64_array")]
    pub position_covariance: [f64; 9],
    /// 0 unknown, 1 approximated, 2 diagonal known, 3 known.
    pub position_covariance_type: u8,
    /// Velocity, east/north/up, m/s.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub velocity: Option<Vector3>,
}

/// Severity of a `/log` entry (`foxglove.LogLevel`).
#[derive(Copy, Clone, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum LogLevel {
    /// 0.
    Unknown,
    /// 1.
    Debug,
    /// 2.
    Info,
    /// 3.
    Warning,
    /// 4.
    Error,
    /// 5.
    Fatal,
}

impl LogLevel {
    /// The Foxglove enum value.
    pub fn value(self) -> u8 {
        match self {
            LogLevel::Unknown => 0,
            LogLevel::Debug => 1,
            LogLevel::Info => 2,
            LogLevel::Warning => 3,
            LogLevel::Error => 4,
            LogLevel::Fatal => 5,
        }
    }

    /// From the Foxglove enum value.
    pub fn from_value(v: u8) -> Option<LogLevel> {
        Some(match v {
            0 => LogLevel::Unknown,
            1 => LogLevel::Debug,
            2 => LogLevel::Info,
            3 => LogLevel::Warning,
            4 => LogLevel::Error,
            5 => LogLevel::Fatal,
            _ => return None,
        })
    }

    /// Upper-case name (`WARNING`).
    pub fn name(self) -> &'static str {
        match self {
            LogLevel::Unknown => "UNKNOWN",
            LogLevel::Debug => "DEBUG",
            LogLevel::Info => "INFO",
            LogLevel::Warning => "WARNING",
            LogLevel::Error => "ERROR",
            LogLevel::Fatal => "FATAL",
        }
    }
}

impl Serialize for LogLevel {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_u8(self.value())
    }
}

impl<'de> Deserialize<'de> for LogLevel {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let v = u8::deserialize(d)?;
        LogLevel::from_value(v)
            .ok_or_else(|| serde::de::Error::custom(format!("log level {v} is not 0..=5")))
    }
}

/// `foxglove.Log`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Log {
    /// Time of the event.
    pub timestamp: Timestamp,
    /// Severity.
    pub level: LogLevel,
    /// The text.
    pub message: String,
    /// Who logged it (`decode/mag`, `live`, …).
    pub name: String,
    /// Source file (empty for adsim's own entries).
    pub file: String,
    /// Source line (0 for adsim's own entries).
    pub line: u32,
}

// ---------------------------------------------------------------------------------------------
// NaN ↔ null

fn de_f64<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
}

pub(crate) fn de_f64_array<'de, D: Deserializer<'de>, const N: usize>(
    d: D,
) -> Result<[f64; N], D::Error> {
    /// Reads the numbers straight into the array (no `Vec` per message); the errors are those
    /// of reading a `Vec` first: "invalid length n, expected an array of N numbers".
    struct Numbers<const N: usize>;
    impl<'de, const N: usize> serde::de::Visitor<'de> for Numbers<N> {
        type Value = [f64; N];

        fn expecting(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
            write!(f, "an array of {N} numbers")
        }

        fn visit_seq<A: serde::de::SeqAccess<'de>>(self, mut seq: A) -> Result<[f64; N], A::Error> {
            let mut out = [f64::NAN; N];
            for (i, o) in out.iter_mut().enumerate() {
                match seq.next_element::<Option<f64>>()? {
                    Some(x) => *o = x.unwrap_or(f64::NAN),
                    None => return Err(serde::de::Error::invalid_length(i, &self)),
                }
            }
            let mut len = N;
            while seq.next_element::<Option<f64>>()?.is_some() {
                len += 1;
            }
            if len != N {
                return Err(serde::de::Error::invalid_length(len, &self));
            }
            Ok(out)
        }
    }
    d.deserialize_seq(Numbers::<N>)
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::expect_used)]
    use super::*;

    #[test]
    fn nan_round_trips_as_null() {
        let m = ImuMessage {
            rate_rps: [0.1, f64::NAN, 0.3],
            specific_force_mps2: [0.0, 0.0, -9.8],
            temperature_c: f64::NAN,
            counter: 7,
        };
        let s = serde_json::to_string(&m).unwrap();
        assert!(s.contains("null"), "{s}");
        let back: ImuMessage = serde_json::from_str(&s).unwrap();
        assert!(back.rate_rps[1].is_nan() && back.temperature_c.is_nan());
        assert_eq!(back.counter, 7);
    }

    #[test]
    fn every_schema_is_json_with_its_title() {
        for s in ALL {
            let v: serde_json::Value = serde_json::from_str(s.json).unwrap();
            assert_eq!(v["title"], s.name, "{}", s.name);
        }
    }

    #[test]
    fn timestamps_split_ns() {
        let t = Timestamp::from_unix_ns(1_700_000_000_123_456_789);
        assert_eq!((t.sec, t.nsec), (1_700_000_000, 123_456_789));
        assert_eq!(t.to_unix_ns(), 1_700_000_000_123_456_789);
    }
}
