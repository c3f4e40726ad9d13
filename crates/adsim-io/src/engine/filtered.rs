//! `/attitude/filtered`: the gyro-aided filter of [`adsim_core::filter`] over the aligned
//! epochs of a run, one epoch at a time.
//!
//! **Design decision:** the filter is fed the [`Epoch`]s of the attitude [`crate::pipeline::Pipeline`]
//! (the IMU sample's rate and specific force, the magnetometer interpolated to its time, the
//! reference vectors), not the raw sample streams. Epochs are what `adsim live` and
//! `adsim attitude` already compute identically from the same run (the live pty test checks it
//! epoch by epoch), so the live filter equals the offline filter on the same run by
//! construction, whatever the arrival order of the reads. The magnetometer enters at the IMU's
//! rate; the filter scales each update's variance by its correlation time, so its trust does not
//! depend on that rate.
//!
//! Inputs: the sensors corrected with the calibration when there is one (the calibrated
//! sensors, as `/attitude/calibrated`), the raw ones otherwise
//! ([`FilteredAttitude::calibrated_input`]); both rotated into the body frame by the sensors'
//! alignments (the gyro with the IMU's). The reference field is the epoch's IGRF field in NED
//! (so heading is true heading, as on the QUEST channels), taken at the first epoch and held:
//! the filter's field reference is a constant (a table does not move; along a few km of street
//! IGRF changes by far less than the filter's magnitude and dip tolerances).

use std::fmt;

use adsim_core::attitude::{Euler, euler_covariance, euler_from_quaternion};
use adsim_core::filter::{FilterConfig, FilterCounts, FilterError, Mekf};
use adsim_core::math::{Matrix3, UnitQuaternion, Vector3, quat_to_wxyz};

use crate::align::{Epoch, EpochFlags};
use crate::calfile::CalFile;
use crate::pipeline::{PipelineError, PreparedCalibration};

/// What the runner needs besides the epochs.
#[derive(Clone, Debug)]
pub struct FilteredSettings {
    /// The filter's noise, gating and adaptation (the IMU400's defaults).
    pub filter: FilterConfig,
    /// The calibration applied to the sensors before the filter (as for `/attitude/calibrated`).
    pub calibration: Option<CalFile>,
    /// Magnetometer sensor-to-body rotation.
    pub mag_body_from_sensor: UnitQuaternion<f64>,
    /// IMU (accelerometer and gyro) sensor-to-body rotation.
    pub imu_body_from_sensor: UnitQuaternion<f64>,
}

impl Default for FilteredSettings {
    fn default() -> Self {
        FilteredSettings {
            filter: FilterConfig::default(),
            calibration: None,
            mag_body_from_sensor: UnitQuaternion::identity(),
            imu_body_from_sensor: UnitQuaternion::identity(),
        }
    }
}

/// Why the runner could not be made.
#[derive(Clone, Debug, PartialEq)]
#[non_exhaustive]
pub enum FilteredError {
    /// The filter's configuration is out of range.
    Filter(FilterError),
    /// The calibration cannot be applied.
    Calibration(PipelineError),
}

impl fmt::Display for FilteredError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            FilteredError::Filter(e) => write!(f, "gyro-aided filter: {e}"),
            FilteredError::Calibration(e) => write!(f, "gyro-aided filter: {e}"),
        }
    }
}

impl std::error::Error for FilteredError {}

/// One filtered epoch.
#[derive(Copy, Clone, Debug, PartialEq)]
pub struct FilteredEpoch {
    /// The epoch's time (the IMU sample's receive time, ns since the Unix epoch).
    pub t_ns: i64,
    /// Attitude `ned_from_body`, w ≥ 0.
    pub ned_from_body: UnitQuaternion<f64>,
    /// Roll, pitch, heading.
    pub euler: Euler,
    /// 1σ of roll, pitch, heading (rad).
    pub euler_std_rad: [f64; 3],
    /// Covariance of the body-frame attitude error δθ (rad²).
    pub covariance_rad2: Matrix3<f64>,
    /// The filter's gyro bias estimate (rad/s, body).
    pub gyro_bias_rps: [f64; 3],
    /// This epoch's accelerometer update was gated out.
    pub rejected_accel: bool,
    /// This epoch's magnetometer update was gated out or judged disturbed.
    pub rejected_mag: bool,
}

impl FilteredEpoch {
    /// Roll, pitch, heading in degrees (heading in [0, 360)).
    pub fn euler_deg(&self) -> [f64; 3] {
        [
            self.euler.roll_rad.to_degrees(),
            self.euler.pitch_rad.to_degrees(),
            self.euler.heading_rad.to_degrees(),
        ]
    }

    /// Quaternion `[w, x, y, z]`.
    pub fn quaternion_wxyz(&self) -> [f64; 4] {
        quat_to_wxyz(&self.ned_from_body)
    }

    /// The run file's message (`/attitude/filtered`): the shape of the other attitude channels,
    /// with the filter's covariance, the epoch's flags and the gating flags. A filter has no
    /// Wahba loss: `loss` is 0.
    #[cfg(feature = "mcap")]
    pub fn to_message(&self, flags: &EpochFlags) -> crate::run::AttitudeMessage {
        let d = self.euler_deg();
        let s = self.euler_std_rad.map(f64::to_degrees);
        let p = &self.covariance_rad2;
        crate::run::AttitudeMessage {
            quaternion_wxyz: self.quaternion_wxyz(),
            roll_deg: d[0],
            pitch_deg: d[1],
            heading_deg: d[2],
            roll_std_deg: s[0],
            pitch_std_deg: s[1],
            heading_std_deg: s[2],
            covariance_rad2: [
                p[(0, 0)],
                p[(0, 1)],
                p[(0, 2)],
                p[(1, 0)],
                p[(1, 1)],
                p[(1, 2)],
                p[(2, 0)],
                p[(2, 1)],
                p[(2, 2)],
            ],
            loss: 0.0,
            flags: crate::run::AttitudeFlags {
                no_fix: flags.no_usable_fix,
                stale_fix: flags.stale_fix,
                reconstructed_time: flags.reconstructed_time,
                rejected_accel: self.rejected_accel,
                rejected_mag: self.rejected_mag,
                ..Default::default()
            },
        }
    }
}

/// The gyro-aided filter over epochs. See the [module documentation](self).
#[derive(Clone, Debug)]
pub struct FilteredAttitude {
    config: FilterConfig,
    mag_cal: Option<PreparedCalibration>,
    accel_cal: Option<PreparedCalibration>,
    calibrated: bool,
    rm: Matrix3<f64>,
    ra: Matrix3<f64>,
    mekf: Option<Mekf>,
    t0_ns: i64,
    last_t_ns: Option<i64>,
    restarts: u64,
    counts_before_restarts: FilterCounts,
}

impl FilteredAttitude {
    /// A runner; checks the filter's configuration and the calibration.
    pub fn new(settings: FilteredSettings) -> Result<Self, FilteredError> {
        settings.filter.validate().map_err(FilteredError::Filter)?;
        let cal = settings.calibration.as_ref();
        let mag_cal = cal
            .and_then(|c| c.magnetometer.as_ref())
            .map(|s| PreparedCalibration::from_sensor("magnetometer", s))
            .transpose()
            .map_err(FilteredError::Calibration)?;
        let accel_cal = cal
            .and_then(|c| c.accelerometer.as_ref())
            .map(|s| PreparedCalibration::from_sensor("accelerometer", s))
            .transpose()
            .map_err(FilteredError::Calibration)?;
        Ok(FilteredAttitude {
            config: settings.filter,
            mag_cal,
            accel_cal,
            calibrated: cal.is_some(),
            rm: settings
                .mag_body_from_sensor
                .to_rotation_matrix()
                .into_inner(),
            ra: settings
                .imu_body_from_sensor
                .to_rotation_matrix()
                .into_inner(),
            mekf: None,
            t0_ns: 0,
            last_t_ns: None,
            restarts: 0,
            counts_before_restarts: FilterCounts::default(),
        })
    }

    /// True when the sensors are corrected with a calibration before the filter.
    pub fn calibrated_input(&self) -> bool {
        self.calibrated
    }

    /// What the filter did (gating, initialisations), over all restarts.
    pub fn counts(&self) -> FilterCounts {
        let a = self.counts_before_restarts;
        let b = self.mekf.as_ref().map(Mekf::counts).unwrap_or_default();
        FilterCounts {
            accel_accepted: a.accel_accepted + b.accel_accepted,
            accel_rejected: a.accel_rejected + b.accel_rejected,
            mag_accepted: a.mag_accepted + b.mag_accepted,
            mag_rejected: a.mag_rejected + b.mag_rejected,
            skipped: a.skipped + b.skipped,
            rest_updates: a.rest_updates + b.rest_updates,
            initialisations: a.initialisations + b.initialisations,
            reinit_gap: a.reinit_gap + b.reinit_gap,
            reinit_divergence: a.reinit_divergence + b.reinit_divergence,
            mag_resets: a.mag_resets + b.mag_resets,
        }
    }

    /// Times the filter was started afresh because an epoch's time was before the previous
    /// one's (the host clock stepped back).
    pub fn restarts(&self) -> u64 {
        self.restarts
    }

    /// One epoch: propagate with its rate, update with its specific force and field. `None`
    /// until the filter has initialised (it needs an accelerometer and a magnetometer sample),
    /// and after a gyro gap until it re-initialises. Never fails: non-finite samples are
    /// skipped (counted), and an epoch earlier than the previous one restarts the filter; two
    /// epochs at the same time (two IMU packets in one read) are a zero-length gyro interval.
    pub fn push_epoch(&mut self, epoch: &Epoch) -> Option<FilteredEpoch> {
        if self.last_t_ns.is_some_and(|last| epoch.t_ns < last) {
            // The clock went back: start again from this epoch. (Equal times are two IMU
            // packets of one read: a zero-length gyro interval.)
            self.counts_before_restarts = self.counts();
            self.mekf = None;
            self.restarts += 1;
        }
        self.last_t_ns = Some(epoch.t_ns);
        if self.mekf.is_none() {
            let mut config = self.config;
            let g = epoch.reference.gravity_mps2;
            if g.is_finite() && g > 0.0 {
                config.gravity_mps2 = g;
            }
            let reference = Vector3::from(epoch.reference.mag_in_ned_nt);
            // A zero or non-finite reference: heading from the horizontal field (magnetic north).
            let reference = (reference.iter().all(|x| x.is_finite()) && reference.norm() > 0.0)
                .then_some(reference);
            self.mekf = Mekf::new(config, reference)
                .or_else(|_| Mekf::new(config, None))
                .ok();
            self.t0_ns = epoch.t_ns;
        }
        let mekf = self.mekf.as_mut()?;
        let m = Vector3::from(epoch.mag_nt);
        let f = Vector3::from(epoch.accel_mps2);
        let w = Vector3::from(epoch.rate_rps);
        let m = self.mag_cal.as_ref().map_or(m, |c| c.params.correct(&m));
        let f = self.accel_cal.as_ref().map_or(f, |c| c.params.correct(&f));
        let t_s = (epoch.t_ns - self.t0_ns) as f64 * 1e-9;
        let record = mekf
            .step(t_s, Some(self.ra * w), Some(self.ra * f), Some(self.rm * m))
            .ok()?;
        if !record.initialised {
            return None;
        }
        let q = record.ned_from_body;
        let p: Matrix3<f64> = record.covariance.fixed_view::<3, 3>(0, 0).into_owned();
        let e_cov = euler_covariance(&q, &p);
        Some(FilteredEpoch {
            t_ns: epoch.t_ns,
            ned_from_body: q,
            euler: euler_from_quaternion(&q),
            euler_std_rad: [0, 1, 2].map(|i| e_cov[(i, i)].max(0.0).sqrt()),
            covariance_rad2: p,
            gyro_bias_rps: [
                record.gyro_bias_rps.x,
                record.gyro_bias_rps.y,
                record.gyro_bias_rps.z,
            ],
            rejected_accel: record.rejected_accel,
            rejected_mag: record.rejected_mag,
        })
    }
}
