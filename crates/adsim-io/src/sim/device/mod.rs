//! The device models: each device's physics once, and its behaviour on the line.
//!
//! A model has two halves:
//! - **physics** ([`hmr2300::Hmr2300Physics`], [`imu400::Imu400Physics`],
//!   [`z12::Z12Physics`]): what the device measures of the simulated [`World`] at a time (the
//!   true field or motion, the sensor's true calibration, its noise, the GPS geometry). The
//!   simulator (`adsim simulate`) samples these on its own schedule, the emulator on the
//!   device's.
//! - **behaviour** ([`hmr2300::Hmr2300Device`], [`imu400::Imu400Device`], [`z12::Z12Device`],
//!   all [`DeviceModel`]s): power-up state, the answers to the host's commands, and the
//!   spontaneous output. Commands are read and replies written with the protocol modules'
//!   device side (`parse_command`, `Reply::encode`, `Command::from_byte`, `HostCommand::parse`),
//!   the same types the logger writes and reads.
//!
//! Randomness is the caller's: the physics takes the generator, so a simulated run draws its
//! noise in the same order whatever else shares the stream (the simulator's poll jitter).

pub mod hmr2300;
pub mod imu400;
pub mod z12;

use std::fmt;

use adsim_core::geomag::GeomagError;

use crate::run::Truth;
use crate::sim::trajectory::Trajectory;

/// The simulated world the devices measure.
#[derive(Clone, Debug)]
pub struct World {
    /// The vehicle's motion.
    pub trajectory: Trajectory,
    /// The sensors' true calibrations, the field anomaly, the noise levels.
    pub truth: Truth,
    /// Simulated time 0 (ns since the Unix epoch, UTC): the GPS clock.
    pub start_unix_ns: i64,
    /// The date of the field model (decimal year).
    pub decimal_year: f64,
    /// Length of the run (s): the IMU's temperature drifts over it.
    pub duration_s: f64,
}

/// Why a device model could not produce a reading.
#[derive(Clone, Debug, PartialEq)]
#[non_exhaustive]
pub enum DeviceError {
    /// The field model refused the position or date.
    Reference(GeomagError),
    /// A noise level that is not a finite non-negative number.
    Noise {
        /// Which noise.
        what: &'static str,
        /// Its value.
        sigma: f64,
    },
}

impl fmt::Display for DeviceError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            DeviceError::Reference(e) => write!(f, "reference field: {e}"),
            DeviceError::Noise { what, sigma } => {
                write!(
                    f,
                    "{what} noise σ {sigma} is not a finite non-negative number"
                )
            }
        }
    }
}

impl std::error::Error for DeviceError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            DeviceError::Reference(e) => Some(e),
            DeviceError::Noise { .. } => None,
        }
    }
}

/// A zero-mean Gaussian of σ `sigma`.
pub(crate) fn noise(
    what: &'static str,
    sigma: f64,
) -> Result<rand_distr::Normal<f64>, DeviceError> {
    rand_distr::Normal::new(0.0, sigma).map_err(|_| DeviceError::Noise { what, sigma })
}

/// A device on its line: power-up state, answers to the host, spontaneous output. Times are
/// simulated seconds since the world's start.
pub trait DeviceModel: Send {
    /// Back to the power-up state (also after being unplugged).
    fn power_up(&mut self);
    /// What the device sends by itself as it is switched on (after [`DeviceModel::power_up`]),
    /// appended to `out`. Default: nothing.
    fn start_up_text(&self, _out: &mut Vec<u8>) {}
    /// Bytes from the host at `now_s`; the replies are appended to `out`.
    fn receive(
        &mut self,
        world: &World,
        now_s: f64,
        bytes: &[u8],
        out: &mut Vec<u8>,
    ) -> Result<(), DeviceError>;
    /// When the next spontaneous output is due, if the device is streaming.
    fn next_output_s(&self) -> Option<f64>;
    /// The spontaneous output due at [`DeviceModel::next_output_s`], appended to `out`.
    fn output(&mut self, world: &World, out: &mut Vec<u8>) -> Result<(), DeviceError>;
}
