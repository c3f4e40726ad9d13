//! The live session's configuration file (TOML; `adsim live --config file.toml`): ports, baud
//! rates, device ranges, sensor-to-body alignments, QUEST weights, noise and the reference site.
//! Every field has a default (the experiment's, DESIGN.md "Device defaults"); a driver (the
//! command line, Python) overrides fields after loading. Errors are [`ConfigError`]s naming the
//! file and the `[section]`.
//!
//! ```toml
//! output = "run.mcap"          # default: adsim-live-YYYYmmddTHHMMSSZ.mcap
//! cal = "cal.json"
//! [mag]                         # Honeywell HMR2300
//! port = "/dev/ttyUSB0"
//! baud = 19200                  # 9600 or 19200
//! rate_hz = 50                  # the datasheet's table: ASCII at 9600 baud stops at 30
//! format = "ascii"              # or "binary"
//! device_id = 0
//! alignment_deg = [0, 0, 0]     # sensor-to-body: roll, pitch, yaw (3-2-1), degrees
//! [imu]                         # Crossbow IMU400
//! port = "/dev/ttyUSB1"
//! baud = 38400
//! poll_hz = 20
//! accel_range_g = 2
//! rate_range_dps = 200
//! accel_sign = -1               # see crate::protocol::xbow::ACCEL_SIGN_DEFAULT
//! alignment_deg = [0, 0, 0]
//! [gps]                         # Ashtech Z-12
//! port = "/dev/ttyUSB2"
//! baud = 9600
//! receiver_port = "A"           # the receiver's own port the host is wired to
//! pdop_limit = 5
//! [attitude]
//! mag_weight = 0.625
//! accel_weight = 0.375
//! mag_noise_nt = 7
//! accel_noise_mps2 = 0.0098
//! accel_dynamic_mps2 = 0.05
//! reference_sigma_ned_nt = [87, 73, 114]  # local field minus IGRF per N/E/D axis, nT
//! # reference_sigma_nt = 150  # instead: one σ on every axis
//! [site]                        # reference position until a fix with PDOP < 5 arrives
//! lat_deg = -23.2084
//! lon_deg = -45.8614
//! height_m = 609
//! ```

use std::fmt;
use std::path::{Path, PathBuf};

use adsim_core::geomag::Geodetic;
use adsim_core::math::UnitQuaternion;
use serde::{Deserialize, Serialize};

use crate::engine::pipeline::{AttitudeWeights, ReferenceSigma, SensorNoise};
use crate::protocol::hmr2300::{Hmr2300Config, OutputFormat};
use crate::protocol::xbow::{ImuConfig, ImuMode};

/// What is wrong with a configuration.
#[derive(Debug)]
#[non_exhaustive]
pub enum ConfigError {
    /// The file could not be read.
    Read {
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// The file is not TOML of this shape (a typo in a key, a wrong type).
    Parse {
        /// The file.
        path: PathBuf,
        /// The parser's message (line, column, key).
        message: String,
    },
    /// The device's own check refused the settings of `[section]` (the HMR2300's rate table,
    /// the IMU400's ranges).
    Device {
        /// The section (`mag`, `imu`).
        section: &'static str,
        /// The device's message.
        reason: String,
    },
    /// A value out of its range, in `[section]`.
    Invalid {
        /// The section (`mag`, `imu`, `gps`, `site`).
        section: &'static str,
        /// What is wrong.
        reason: String,
    },
    /// A value of this file is out of its range.
    InFile {
        /// The file.
        path: PathBuf,
        /// The error.
        error: Box<ConfigError>,
    },
}

impl fmt::Display for ConfigError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ConfigError::Read { path, .. } => write!(f, "reading {}", path.display()),
            ConfigError::Parse { path, message } => write!(
                f,
                "{}: not a valid adsim live configuration: {message}",
                path.display()
            ),
            ConfigError::Device { section, reason } => write!(f, "[{section}]: {reason}"),
            ConfigError::Invalid { section, reason } => write!(f, "[{section}] {reason}"),
            ConfigError::InFile { path, .. } => write!(f, "{}", path.display()),
        }
    }
}

/// The cause is the [`source`](std::error::Error::source), not repeated in the message.
impl std::error::Error for ConfigError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            ConfigError::Read { source, .. } => Some(source),
            ConfigError::InFile { error, .. } => Some(error.as_ref()),
            _ => None,
        }
    }
}

fn invalid(section: &'static str, reason: impl Into<String>) -> ConfigError {
    ConfigError::Invalid {
        section,
        reason: reason.into(),
    }
}

/// The whole file.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LiveConfig {
    /// The run file to write.
    pub output: Option<PathBuf>,
    /// The calibration for the calibrated attitude.
    pub cal: Option<PathBuf>,
    /// The magnetometer.
    pub mag: MagSection,
    /// The IMU.
    pub imu: ImuSection,
    /// The GPS receiver.
    pub gps: GpsSection,
    /// QUEST weights and noise.
    pub attitude: AttitudeSection,
    /// Reference site.
    pub site: Option<SiteSection>,
}

/// `[mag]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MagSection {
    /// Port path.
    pub port: Option<String>,
    /// Baud rate.
    pub baud: u32,
    /// Samples per second.
    pub rate_hz: u16,
    /// `ascii` or `binary`.
    pub format: String,
    /// Device ID 00–98 (99: all units).
    pub device_id: u8,
    /// Sensor-to-body alignment: roll, pitch, yaw (3-2-1) in degrees.
    pub alignment_deg: [f64; 3],
}

impl Default for MagSection {
    fn default() -> Self {
        let d = Hmr2300Config::default();
        MagSection {
            port: None,
            baud: d.baud,
            rate_hz: d.rate_hz,
            format: "ascii".into(),
            device_id: d.device_id,
            alignment_deg: [0.0; 3],
        }
    }
}

/// `[imu]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ImuSection {
    /// Port path.
    pub port: Option<String>,
    /// Baud rate.
    pub baud: u32,
    /// Poll rate (`G`), Hz.
    pub poll_hz: f64,
    /// Accelerometer range, g.
    pub accel_range_g: f64,
    /// Rate range, °/s.
    pub rate_range_dps: f64,
    /// Sign of the acceleration words.
    pub accel_sign: f64,
    /// Sensor-to-body alignment: roll, pitch, yaw (3-2-1) in degrees.
    pub alignment_deg: [f64; 3],
}

impl Default for ImuSection {
    fn default() -> Self {
        let d = ImuConfig::default();
        ImuSection {
            port: None,
            baud: crate::protocol::xbow::DEFAULT_BAUD,
            poll_hz: crate::protocol::xbow::DEFAULT_POLL_HZ,
            accel_range_g: d.accel_range_g,
            rate_range_dps: d.rate_range_dps,
            accel_sign: d.accel_sign,
            alignment_deg: [0.0; 3],
        }
    }
}

/// `[gps]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GpsSection {
    /// Port path.
    pub port: Option<String>,
    /// Baud rate.
    pub baud: u32,
    /// The receiver's port letter (A–D) the host is wired to.
    pub receiver_port: char,
    /// Fixes with PDOP at or above this are not used.
    pub pdop_limit: f64,
}

impl Default for GpsSection {
    fn default() -> Self {
        GpsSection {
            port: None,
            baud: crate::protocol::z12::DEFAULT_BAUD,
            receiver_port: 'A',
            pdop_limit: crate::engine::align::DEFAULT_PDOP_LIMIT,
        }
    }
}

/// `[attitude]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AttitudeSection {
    /// QUEST weight of the magnetometer.
    pub mag_weight: f64,
    /// QUEST weight of the accelerometer.
    pub accel_weight: f64,
    /// Magnetometer noise per axis, nT.
    pub mag_noise_nt: f64,
    /// Accelerometer noise per axis, m/s².
    pub accel_noise_mps2: f64,
    /// Non-gravitational acceleration allowance, m/s².
    pub accel_dynamic_mps2: f64,
    /// Local field minus IGRF, the same σ on every axis, nT; not given (default): the per-axis
    /// σ of `reference_sigma_ned_nt`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub reference_sigma_nt: Option<f64>,
    /// Local field minus IGRF per NED axis (north, east, down), nT; not given (default):
    /// [`adsim_core::geomag::IGRF_GROUND_RESIDUAL_68_NT`] (87, 73, 114).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub reference_sigma_ned_nt: Option<[f64; 3]>,
}

impl AttitudeSection {
    /// The reference field's σ: isotropic with `reference_sigma_nt`, else per axis.
    pub fn reference_sigma(&self) -> ReferenceSigma {
        match (self.reference_sigma_nt, self.reference_sigma_ned_nt) {
            (Some(x), _) => ReferenceSigma::isotropic(x),
            (None, Some(ned)) => ReferenceSigma::per_axis(ned),
            (None, None) => ReferenceSigma::default(),
        }
    }
}

impl Default for AttitudeSection {
    fn default() -> Self {
        let w = AttitudeWeights::default();
        let n = SensorNoise::default();
        AttitudeSection {
            mag_weight: w.mag,
            accel_weight: w.accel,
            mag_noise_nt: n.mag_nt,
            accel_noise_mps2: n.accel_mps2,
            accel_dynamic_mps2: n.accel_dynamic_mps2,
            reference_sigma_nt: None,
            reference_sigma_ned_nt: None,
        }
    }
}

/// `[site]`.
#[derive(Copy, Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SiteSection {
    /// Latitude, degrees.
    pub lat_deg: f64,
    /// Longitude, degrees.
    pub lon_deg: f64,
    /// Height above the WGS-84 ellipsoid, m.
    pub height_m: f64,
}

impl LiveConfig {
    /// Reads and checks a file.
    pub fn load(path: &Path) -> Result<LiveConfig, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
            path: path.to_path_buf(),
            source,
        })?;
        let c: LiveConfig = toml::from_str(&text).map_err(|e| ConfigError::Parse {
            path: path.to_path_buf(),
            message: e.to_string().trim_end().to_string(),
        })?;
        c.check().map_err(|e| ConfigError::InFile {
            path: path.to_path_buf(),
            error: Box::new(e),
        })?;
        Ok(c)
    }

    /// Checks values the types do not.
    pub fn check(&self) -> Result<(), ConfigError> {
        self.mag_config()?
            .validate()
            .map_err(|e| ConfigError::Device {
                section: "mag",
                reason: e.to_string(),
            })?;
        self.imu_config()
            .validate()
            .map_err(|e| ConfigError::Device {
                section: "imu",
                reason: e.to_string(),
            })?;
        if !(self.imu.poll_hz.is_finite() && self.imu.poll_hz > 0.0 && self.imu.poll_hz <= 200.0) {
            return Err(invalid(
                "imu",
                format!("poll_hz must be in (0, 200], got {}", self.imu.poll_hz),
            ));
        }
        if !matches!(self.gps.receiver_port, 'A'..='D') {
            return Err(invalid(
                "gps",
                format!(
                    "receiver_port must be A, B, C or D, got {}",
                    self.gps.receiver_port
                ),
            ));
        }
        for (name, b) in [
            ("mag", self.mag.baud),
            ("imu", self.imu.baud),
            ("gps", self.gps.baud),
        ] {
            if b == 0 {
                return Err(invalid(name, "baud must be positive"));
            }
        }
        for (name, a) in [
            ("mag", self.mag.alignment_deg),
            ("imu", self.imu.alignment_deg),
        ] {
            if a.iter().any(|x| !x.is_finite()) {
                return Err(invalid(
                    name,
                    format!("alignment_deg must be finite, got {a:?}"),
                ));
            }
        }
        let a = &self.attitude;
        if a.reference_sigma_nt.is_some() && a.reference_sigma_ned_nt.is_some() {
            return Err(invalid(
                "attitude",
                "give reference_sigma_nt (one σ on every axis) or reference_sigma_ned_nt (per axis), not both",
            ));
        }
        let sigmas = a
            .reference_sigma_nt
            .into_iter()
            .chain(a.reference_sigma_ned_nt.into_iter().flatten());
        if let Some(bad) = sigmas.into_iter().find(|v| !(v.is_finite() && *v >= 0.0)) {
            return Err(invalid(
                "attitude",
                format!("reference field σ must be finite and ≥ 0 nT, got {bad}"),
            ));
        }
        if let Some(s) = &self.site
            && (!(-90.0..=90.0).contains(&s.lat_deg)
                || !s.lon_deg.is_finite()
                || !s.height_m.is_finite())
        {
            return Err(invalid("site", format!("out of range: {s:?}")));
        }
        Ok(())
    }

    /// The HMR2300 set-up.
    pub fn mag_config(&self) -> Result<Hmr2300Config, ConfigError> {
        let format = match self.mag.format.to_ascii_lowercase().as_str() {
            "ascii" => OutputFormat::Ascii,
            "binary" => OutputFormat::Binary,
            f => {
                return Err(invalid(
                    "mag",
                    format!("format must be ascii or binary, got `{f}`"),
                ));
            }
        };
        Ok(Hmr2300Config {
            baud: self.mag.baud,
            rate_hz: self.mag.rate_hz,
            format,
            device_id: self.mag.device_id,
            ..Hmr2300Config::default()
        })
    }

    /// The IMU400 scaling.
    pub fn imu_config(&self) -> ImuConfig {
        ImuConfig {
            mode: ImuMode::Scaled,
            accel_range_g: self.imu.accel_range_g,
            rate_range_dps: self.imu.rate_range_dps,
            accel_sign: self.imu.accel_sign,
        }
    }

    /// The site, if any.
    pub fn site(&self) -> Option<Geodetic> {
        self.site.map(|s| Geodetic {
            lat_deg: s.lat_deg,
            lon_deg: s.lon_deg,
            height_m: s.height_m,
        })
    }
}

/// A sensor-to-body rotation from roll, pitch, yaw (3-2-1, degrees): R = Rz·Ry·Rx.
pub fn body_from_sensor(alignment_deg: [f64; 3]) -> UnitQuaternion<f64> {
    let [r, p, y] = alignment_deg.map(f64::to_radians);
    UnitQuaternion::from_euler_angles(r, p, y)
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::expect_used)]
    use super::*;

    #[test]
    fn an_empty_file_is_the_experiment() {
        let c: LiveConfig = toml::from_str("").unwrap();
        assert_eq!(c, LiveConfig::default());
        let m = c.mag_config().unwrap();
        assert_eq!(
            (m.baud, m.rate_hz, m.format),
            (19_200, 50, OutputFormat::Ascii)
        );
        assert_eq!(c.imu.baud, 38_400);
        assert_eq!(c.imu.poll_hz, 20.0);
        c.check().unwrap();
    }

    #[test]
    fn the_datasheet_rate_table_is_enforced() {
        let c: LiveConfig = toml::from_str("[mag]\nbaud = 9600\nrate_hz = 50\n").unwrap();
        let e = c.check().unwrap_err().to_string();
        assert!(e.contains("[mag]"), "{e}");
        let c: LiveConfig = toml::from_str("[mag]\nbaud = 9600\nrate_hz = 30\n").unwrap();
        c.check().unwrap();
    }

    #[test]
    fn the_reference_sigma_is_per_axis_unless_one_sigma_is_given() {
        let c: LiveConfig = toml::from_str("").unwrap();
        assert_eq!(c.attitude.reference_sigma(), ReferenceSigma::default());
        assert_eq!(
            c.attitude.reference_sigma().mag_sigma_ned_nt(),
            adsim_core::geomag::IGRF_GROUND_RESIDUAL_68_NT
        );
        let c: LiveConfig = toml::from_str("[attitude]\nreference_sigma_nt = 150\n").unwrap();
        c.check().unwrap();
        assert_eq!(c.attitude.reference_sigma().mag_sigma_ned_nt(), [150.0; 3]);
        let c: LiveConfig =
            toml::from_str("[attitude]\nreference_sigma_ned_nt = [100, 80, 200]\n").unwrap();
        c.check().unwrap();
        assert_eq!(
            c.attitude.reference_sigma().mag_sigma_ned_nt(),
            [100.0, 80.0, 200.0]
        );
        let both = "[attitude]\nreference_sigma_nt = 150\nreference_sigma_ned_nt = [1, 2, 3]\n";
        let e = toml::from_str::<LiveConfig>(both)
            .unwrap()
            .check()
            .unwrap_err()
            .to_string();
        assert!(e.contains("[attitude]") && e.contains("not both"), "{e}");
        let c: LiveConfig =
            toml::from_str("[attitude]\nreference_sigma_ned_nt = [100, -1, 200]\n").unwrap();
        assert!(c.check().unwrap_err().to_string().contains("≥ 0"));
        assert!(
            toml::from_str::<LiveConfig>("[attitude]\nreference_sigma_ned_nt = [1, 2]\n").is_err()
        );
    }

    #[test]
    fn unknown_keys_are_refused() {
        assert!(toml::from_str::<LiveConfig>("[mag]\nbaudrate = 9600\n").is_err());
    }

    #[test]
    fn alignment_is_3_2_1() {
        let q = body_from_sensor([0.0, 0.0, 90.0]);
        let v = q * adsim_core::math::Vector3::new(1.0, 0.0, 0.0);
        assert!((v - adsim_core::math::Vector3::new(0.0, 1.0, 0.0)).norm() < 1e-12);
    }
}
