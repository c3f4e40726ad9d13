//! The fixed channel names of a run (DESIGN.md "The run file") and what each holds.

use super::schema::{self, SchemaDef};

/// A device of the table; its topics start with its prefix.
#[derive(Copy, Clone, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Device {
    /// The HMR2300 magnetometer, `/mag`.
    Mag,
    /// The IMU400 IMU, `/imu`.
    Imu,
    /// The Z-12 GPS, `/gps`.
    Gps,
}

impl Device {
    /// All devices.
    pub const ALL: [Device; 3] = [Device::Mag, Device::Imu, Device::Gps];

    /// Its position in [`Device::ALL`] (mag 0, imu 1, gps 2): the index of per-device arrays.
    pub fn index(self) -> usize {
        match self {
            Device::Mag => 0,
            Device::Imu => 1,
            Device::Gps => 2,
        }
    }

    /// `mag`, `imu`, `gps`.
    pub fn name(self) -> &'static str {
        match self {
            Device::Mag => "mag",
            Device::Imu => "imu",
            Device::Gps => "gps",
        }
    }

    /// The bytes read from it: `/mag/raw`, …
    pub fn raw_topic(self) -> &'static str {
        match self {
            Device::Mag => topic::MAG_RAW,
            Device::Imu => topic::IMU_RAW,
            Device::Gps => topic::GPS_RAW,
        }
    }

    /// The bytes sent to it: `/mag/tx`, …
    pub fn tx_topic(self) -> &'static str {
        match self {
            Device::Mag => topic::MAG_TX,
            Device::Imu => topic::IMU_TX,
            Device::Gps => topic::GPS_TX,
        }
    }

    /// The `/log` name of its decode errors: `decode/mag`, …
    pub fn decode_log_name(self) -> &'static str {
        match self {
            Device::Mag => "decode/mag",
            Device::Imu => "decode/imu",
            Device::Gps => "decode/gps",
        }
    }
}

/// Which attitude channel.
#[derive(Copy, Clone, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum AttitudeKind {
    /// From the uncalibrated sensors, `/attitude/uncalibrated`.
    Uncalibrated,
    /// With the calibration applied, `/attitude/calibrated` (drives `/tf` until a filtered
    /// attitude is written).
    Calibrated,
    /// The gyro-aided filter's, `/attitude/filtered` (drives `/tf` once written).
    Filtered,
}

impl AttitudeKind {
    /// Its topic.
    pub fn topic(self) -> &'static str {
        match self {
            AttitudeKind::Uncalibrated => topic::ATTITUDE_UNCALIBRATED,
            AttitudeKind::Calibrated => topic::ATTITUDE_CALIBRATED,
            AttitudeKind::Filtered => topic::ATTITUDE_FILTERED,
        }
    }
}

/// The topic names.
pub mod topic {
    /// Bytes read from the magnetometer.
    pub const MAG_RAW: &str = "/mag/raw";
    /// Bytes read from the IMU.
    pub const IMU_RAW: &str = "/imu/raw";
    /// Bytes read from the GPS.
    pub const GPS_RAW: &str = "/gps/raw";
    /// Bytes sent to the magnetometer.
    pub const MAG_TX: &str = "/mag/tx";
    /// Bytes sent to the IMU.
    pub const IMU_TX: &str = "/imu/tx";
    /// Bytes sent to the GPS.
    pub const GPS_TX: &str = "/gps/tx";
    /// Decoded magnetometer samples.
    pub const MAG: &str = "/mag";
    /// Decoded IMU samples.
    pub const IMU: &str = "/imu";
    /// Merged GPS fixes.
    pub const GPS_FIX: &str = "/gps/fix";
    /// The same fixes as `foxglove.LocationFix`.
    pub const GPS_LOCATION: &str = "/gps/location";
    /// Attitude from the uncalibrated sensors.
    pub const ATTITUDE_UNCALIBRATED: &str = "/attitude/uncalibrated";
    /// Attitude with the calibration applied.
    pub const ATTITUDE_CALIBRATED: &str = "/attitude/calibrated";
    /// Attitude of the gyro-aided filter.
    pub const ATTITUDE_FILTERED: &str = "/attitude/filtered";
    /// Frame transforms (world → ned static, ned → body).
    pub const TF: &str = "/tf";
    /// Events and warnings.
    pub const LOG: &str = "/log";
    /// Prefix of the truth channels of simulated runs.
    pub const TRUTH_PREFIX: &str = "/truth/";
}

/// Frame names used in `/tf` and `/gps/location`.
pub mod frame {
    /// Foxglove's z-up display frame (east, north, up).
    pub const WORLD: &str = "world";
    /// Local north-east-down.
    pub const NED: &str = "ned";
    /// The table's body frame (forward, right, down).
    pub const BODY: &str = "body";
    /// The GPS antenna.
    pub const GPS: &str = "gps";
}

/// What a topic holds.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum TopicKind {
    /// `…/raw` of a device.
    Raw(Device),
    /// `…/tx` of a device.
    Tx(Device),
    /// `/mag`.
    Mag,
    /// `/imu`.
    Imu,
    /// `/gps/fix`.
    Fix,
    /// `/gps/location`.
    Location,
    /// `/attitude/…`.
    Attitude(AttitudeKind),
    /// `/tf`.
    Transform,
    /// `/log`.
    Log,
    /// `/truth/<suffix>`.
    Truth(String),
    /// Anything else.
    Other,
}

impl TopicKind {
    /// Classifies a topic name.
    pub fn of(topic: &str) -> TopicKind {
        for d in Device::ALL {
            if topic == d.raw_topic() {
                return TopicKind::Raw(d);
            }
            if topic == d.tx_topic() {
                return TopicKind::Tx(d);
            }
        }
        match topic {
            topic::MAG => TopicKind::Mag,
            topic::IMU => TopicKind::Imu,
            topic::GPS_FIX => TopicKind::Fix,
            topic::GPS_LOCATION => TopicKind::Location,
            topic::ATTITUDE_UNCALIBRATED => TopicKind::Attitude(AttitudeKind::Uncalibrated),
            topic::ATTITUDE_CALIBRATED => TopicKind::Attitude(AttitudeKind::Calibrated),
            topic::ATTITUDE_FILTERED => TopicKind::Attitude(AttitudeKind::Filtered),
            topic::TF => TopicKind::Transform,
            topic::LOG => TopicKind::Log,
            t => match t.strip_prefix(topic::TRUTH_PREFIX) {
                Some(suffix) if !suffix.is_empty() => TopicKind::Truth(suffix.to_owned()),
                _ => TopicKind::Other,
            },
        }
    }

    /// The schema adsim writes on this topic (`None` for unknown topics).
    pub fn schema(&self) -> Option<SchemaDef> {
        Some(match self {
            TopicKind::Raw(_) | TopicKind::Tx(_) => schema::RAW_BYTES,
            TopicKind::Mag => schema::MAGNETIC_FIELD,
            TopicKind::Imu => schema::IMU,
            TopicKind::Fix => schema::GPS_FIX,
            TopicKind::Location => schema::LOCATION_FIX,
            TopicKind::Attitude(_) => schema::ATTITUDE,
            TopicKind::Transform => schema::FRAME_TRANSFORM,
            TopicKind::Log => schema::LOG,
            TopicKind::Truth(_) => schema::TRUTH,
            TopicKind::Other => return None,
        })
    }

    /// Raw or tx bytes (lossless; exported as hex or base64).
    pub fn is_bytes(&self) -> bool {
        matches!(self, TopicKind::Raw(_) | TopicKind::Tx(_))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn topics_classify_back() {
        for d in Device::ALL {
            assert_eq!(TopicKind::of(d.raw_topic()), TopicKind::Raw(d));
            assert_eq!(TopicKind::of(d.tx_topic()), TopicKind::Tx(d));
        }
        assert_eq!(
            TopicKind::of("/truth/attitude"),
            TopicKind::Truth("attitude".into())
        );
        assert_eq!(TopicKind::of("/truth/"), TopicKind::Other);
        assert_eq!(TopicKind::of("/camera"), TopicKind::Other);
    }
}
