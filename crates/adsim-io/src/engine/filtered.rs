//! The gyro-aided attitude of aligned epochs: `adsim_core::filter`'s MEKF fed epoch by epoch
//! with the same calibrated vectors the QUEST solutions use.
//!
//! [`FilteredAttitude`] is the one runner for offline (`adsim attitude`, `adsim.attitude`) and
//! live use: push each [`Epoch`] the aligner closes, in order, and get a [`FilteredEpoch`]
//! back. A live session calls it from the same place it solves QUEST:
//!
//! ```ignore
//! let mut filtered = FilteredAttitude::new(&pipeline_config, FilterConfig::default())?;
//! if let Some(out) = pipeline.push_mag(t, field) {
//!     let f = filtered.push(&out.epoch)?;
//!     if let Some(msg) = f.to_message() { writer.write_attitude(AttitudeKind::Filtered, f.t_ns, &msg)?; }
//! }
//! ```
//!
//! **Inputs.** Each epoch gives the filter one gyro sample (the IMU's rate, rotated into the
//! body frame with the accelerometer's alignment: one IMU), one specific force and one field
//! sample interpolated to the epoch, both from [`EpochSolver::observations`] — calibrated when a
//! calibration is configured. The filter's clock is the epoch time relative to the first epoch.
//!
//! **Reference and σ.** The filter starts at the first epoch with that epoch's reference field
//! (IGRF at the fix or site, nT); the run's few hundred metres do not change it measurably. The
//! filter compares `|f|` with its configured gravity (`FilterConfig::gravity_mps2`, standard
//! gravity by default): the specific force is given to it scaled by that over the epoch's
//! WGS-84 gravity, so a level sensor at rest reads exactly the filter's g, and the inputs
//! ([`FilterInput`]) replayed through `adsim_core::filter::Mekf::step` (or `adsim.track`) give
//! the same attitude. The σ of its vector updates come from the calibrated sensors' σ including the
//! calibration covariance ([`FilterSigmas::from_solver`]): for the magnetometer the sensor
//! noise, the calibration's 9×9 covariance carried into the corrected field and the reference
//! field's uncertainty; for the accelerometer the filter's own allowance for what its low-pass
//! leaves of the vehicle's accelerations (the white noise is averaged away) plus the
//! calibration's covariance carried into the corrected specific force. Each is split into what
//! averages out over updates (the sensor's white noise, the low-pass's allowance) and what does
//! not (the calibration's error, the reference field's error: the same in every sample). The
//! filter carries the second as Schmidt consider states (`Mekf::with_constant_errors`: each
//! sensor's error `h + G h + d` from its calibration covariance, the reference's direction
//! error in NED), so its σ never shrinks below it however many updates it makes; without this
//! a calibrated run's filter σ was 3–5× below its error (NEES 53–850 on the simulator's four
//! scenarios). A sensor without a calibration has no constant error here: its datasheet-class
//! prior (`adsim_core::calib::prior`, 2.9° for the IMU400 accelerometer's bias) would be the
//! honest one, and made the slewing table's filter consistent (NEES 2.8) and twice as
//! accurate, but on the braking street run, whose low-passed specific force carries seconds of
//! sustained acceleration, it left the tilt to drift (11° against 4.6°); until that is
//! understood an uncalibrated sensor stays as before.
//! The white σ are the mean over the field (gravity) pointing along each sensor axis, so they
//! do not depend on the attitude.
//!
//! **The magnetometer's delay.** Each epoch's field is interpolated to the IMU sample's time
//! stamp, and both stamps are the host's receive time of a frame's last byte: the field is
//! older than the rate by about the difference of the two frames (an HMR2300 ASCII line takes
//! 14.6 ms at 19 200 baud, an IMU400 packet 4.7 ms at 38 400) and the devices' own latencies.
//! While the table turns at 20 °/s that is 0.2° of field direction, repeated over the whole
//! turn and reversed on the way back. The causal filter does not know the delay (the
//! smoother's second pass estimates it from the whole run, 9–13 ms on the simulated table),
//! so it carries it as a consider state of σ [`MAG_DELAY_SIGMA_S`]
//! (`FilterConfig::mag_delay_sigma_s`, unless the given configuration sets one). Without it the
//! filter took that error as information: on table runs its mean z² was 1.1–1.25 per angle
//! (seeds 105–116), a quarter of the magnetometer's updates were gated out during turns, and
//! the heading it had turned with the delayed field stayed for seconds after a turn.
//! Both stamps are also late by a USB adapter's latency timer, a different amount each frame:
//! the field's age jitters by [`MAG_TIMING_JITTER_S`] about that delay, white noise along
//! `ω × m̂` that the filter adds to the field's variance during turns
//! (`FilterConfig::mag_timing_jitter_s`, unless the given configuration sets one).

use adsim_core::attitude::{
    FullObservation, direction_covariance, euler_covariance_at, euler_from_quaternion,
};
use adsim_core::calib::CalibrationParams;
use adsim_core::filter::{
    ConstantErrors, FilterConfig, FilterCounts, FilterError, Matrix12, Mekf, Reinit, StepRecord,
};
use adsim_core::math::SMatrix;
use adsim_core::math::{Matrix3, UnitQuaternion, Vector3};

use crate::engine::align::{Epoch, EpochFlags, ReferenceVectors};
use crate::engine::pipeline::{
    AttitudeEstimate, EpochSolver, PipelineConfig, PipelineError, PreparedCalibration,
};
use crate::protocol::hmr2300::ASCII_FRAME_LEN;

/// σ (s) of the magnetometer's delay behind the gyro that the filter carries (see the module
/// documentation): the duration of the HMR2300's ASCII frame at its default 19 200 baud
/// (28 bytes of 10 bits), 14.6 ms, the largest of the delay's known parts. The delay of the
/// default devices, that frame less the IMU400's 4.7 ms packet plus their latencies, is about
/// 10 ms; a binary frame (7 bytes) or 9 600 baud moves it within about ±σ.
pub const MAG_DELAY_SIGMA_S: f64 = ASCII_FRAME_LEN as f64 * 10.0 / 19_200.0;

/// Latency timer (s) of a USB serial adapter (the FTDI default, 16 ms): a frame is delivered,
/// and stamped, up to this long after its last byte arrived.
const USB_LATENCY_TIMER_S: f64 = 0.016;

/// σ (s) of the random part of the field's age relative to the epoch's rate
/// (`FilterConfig::mag_timing_jitter_s`): two stamps (the field's and the IMU's), each late by a
/// latency uniform over [`USB_LATENCY_TIMER_S`], `16 ms / √12 · √2` = 6.5 ms.
pub const MAG_TIMING_JITTER_S: f64 =
    USB_LATENCY_TIMER_S * core::f64::consts::SQRT_2 / 3.464_101_615_137_754_6;

/// The direction σ (rad) given to the filter's vector updates: a white part, averaged over
/// the updates, and the constant errors (covariances, rad²) the filter carries as consider
/// states, never averaged.
#[derive(Copy, Clone, Debug, PartialEq)]
pub struct FilterSigmas {
    /// Magnetic-field direction σ, white and constant together (the mean per perpendicular
    /// axis): what one epoch's field direction is worth.
    pub mag_rad: f64,
    /// Low-passed specific-force direction σ, white and constant together.
    pub accel_rad: f64,
    /// The white part of `mag_rad` (`FilterConfig::mag_sigma_rad`): the sensor's noise
    /// through the calibration.
    pub mag_white_rad: f64,
    /// The white part of `accel_rad` (`FilterConfig::accel_sigma_rad`): the filter's allowance
    /// for what its low-pass leaves of the vehicle's accelerations, and the vertical's
    /// deflection.
    pub accel_white_rad: f64,
    /// The constant errors the filter carries as consider states
    /// ([`Mekf::with_constant_errors`]): each calibrated sensor's calibration covariance
    /// carried into the error of its unit vector (zero for a sensor without a calibration, see
    /// the module documentation), and the reference field's σ as a direction error in NED.
    pub constant: ConstantErrors,
}

/// The covariance of a sensor's constant error `ψ = (d/|h|, G)` (see
/// `adsim_core::filter::ConstantErrors`) for a vector of length `magnitude`: the corrected
/// vector with parameters off by `δp` is `h + G h + d` (the calibration model is affine in the
/// measurement), so `ψ = J δp` with `J` by central differences of the correction, and its
/// covariance is `J C Jᵀ`.
fn constant_error_covariance(cal: &PreparedCalibration, magnitude: f64) -> Matrix12 {
    let jac = constant_error_jacobian(cal, magnitude);
    let c = jac * cal.covariance * jac.transpose();
    (c + c.transpose()) * 0.5
}

/// `J = ∂ψ/∂p` of [`constant_error_covariance`] (12×9).
fn constant_error_jacobian(cal: &PreparedCalibration, magnitude: f64) -> SMatrix<f64, 12, 9> {
    let p0 = cal.params.to_array();
    let origin = cal.params.distort(&Vector3::zeros());
    let axes = [0, 1, 2].map(|k| {
        let mut h = Vector3::zeros();
        h[k] = magnitude;
        cal.params.distort(&h)
    });
    let mut jac = SMatrix::<f64, 12, 9>::zeros();
    for j in 0..9 {
        let step = if j < 3 {
            1e-6 * magnitude
        } else {
            1e-7 * p0[j].abs().max(1.0)
        };
        let (mut plus, mut minus) = (p0, p0);
        plus[j] += step;
        minus[j] -= step;
        let (cp, cm) = (
            CalibrationParams::from_array(plus),
            CalibrationParams::from_array(minus),
        );
        let diff = |m: &Vector3<f64>| (cp.correct(m) - cm.correct(m)) / (2.0 * step);
        let d = diff(&origin);
        for r in 0..3 {
            jac[(r, j)] = d[r] / magnitude;
        }
        for (k, m) in axes.iter().enumerate() {
            let col = (diff(m) - d) / magnitude;
            for r in 0..3 {
                jac[(3 + 3 * r + k, j)] = col[r];
            }
        }
    }
    jac
}

/// Mean perpendicular variance (rad²) of the unit-vector error that a constant error of
/// covariance `p` makes, over the vector along each sensor axis (±x, ±y, ±z).
fn mean_constant_variance(p: &Matrix12) -> f64 {
    let mut sum = 0.0;
    for axis in 0..3 {
        for sign in [1.0, -1.0] {
            let mut u = Vector3::zeros();
            u[axis] = sign;
            let c = ConstantErrors::unit_vector_covariance(p, &u);
            sum += (c.trace() - u.dot(&(c * u))) / 2.0;
        }
    }
    sum / 6.0
}

/// Mean perpendicular variance (rad²) of the direction of a corrected vector of length
/// `magnitude` pointing along each sensor axis (±x, ±y, ±z), with white noise `noise` per axis.
fn mean_direction_variance(cal: Option<&PreparedCalibration>, magnitude: f64, noise: f64) -> f64 {
    let Some(cal) = cal else {
        return (noise / magnitude).powi(2);
    };
    let mut sum = 0.0;
    for axis in 0..3 {
        for sign in [1.0, -1.0] {
            let mut h = Vector3::zeros();
            h[axis] = sign * magnitude;
            let cov = cal
                .correct_with_covariance(&cal.params.distort(&h), noise)
                .1;
            sum += direction_covariance(&h, &cov).trace() / 2.0;
        }
    }
    sum / 6.0
}

impl FilterSigmas {
    /// The σ for a solver's sensors and calibration at this reference (see the module
    /// documentation); `filter` gives the accelerometer allowance of the low-passed force.
    pub fn from_solver(
        solver: &EpochSolver,
        reference: &ReferenceVectors,
        filter: &FilterConfig,
    ) -> FilterSigmas {
        let b = Vector3::from(reference.mag_in_ned_nt).norm();
        let g = reference.gravity_mps2;
        let noise = solver.noise();
        let rs = solver.reference_sigma();
        // the white part: the noise through the calibration's linear part (its inverse scale)
        let mag_white_var = match solver.mag_calibration() {
            Some(c) => {
                let noiseless = PreparedCalibration {
                    params: c.params,
                    covariance: SMatrix::zeros(),
                };
                mean_direction_variance(Some(&noiseless), b, noise.mag_nt)
            }
            None => mean_direction_variance(None, b, noise.mag_nt),
        };
        let accel_white_var = filter.accel_sigma_rad.powi(2) + rs.gravity_rad.powi(2);
        let mag_constant = solver
            .mag_calibration()
            .map_or(Matrix12::zeros(), |c| constant_error_covariance(c, b));
        let accel_constant = solver
            .accel_calibration()
            .map_or(Matrix12::zeros(), |c| constant_error_covariance(c, g));
        // The two calibrations' cross-covariance (a level road's m·f ties them), carried into
        // their ψ as `J_m X J_aᵀ`.
        let mag_accel = match (
            solver.mag_calibration(),
            solver.accel_calibration(),
            solver.cross_covariance(),
        ) {
            (Some(m), Some(a), Some(x)) => {
                constant_error_jacobian(m, b) * x * constant_error_jacobian(a, g).transpose()
            }
            _ => Matrix12::zeros(),
        };
        // The reference field's shared error as the covariance of its unit vector in NED: the
        // per-axis NED covariance (`ReferenceSigma::mag_covariance_ned`) projected
        // perpendicular to the field over |B|², so each update and the heading take the
        // component they see (heading mostly the east one); isotropic it is σ²/|B|² per
        // perpendicular axis, as before. `reference_var` is its mean per perpendicular axis.
        let mag_reference = direction_covariance(
            &Vector3::from(reference.mag_in_ned_nt),
            &rs.mag_covariance_ned(),
        );
        let reference_var = mag_reference.trace() / 2.0;
        FilterSigmas {
            mag_rad: (mag_white_var + mean_constant_variance(&mag_constant) + reference_var).sqrt(),
            accel_rad: (accel_white_var + mean_constant_variance(&accel_constant)).sqrt(),
            mag_white_rad: mag_white_var.sqrt(),
            accel_white_rad: accel_white_var.sqrt(),
            constant: ConstantErrors {
                accel: accel_constant,
                mag: mag_constant,
                mag_reference,
                mag_accel,
            },
        }
    }
}

/// What the filter was given for one epoch (body frame): replaying these through
/// `Mekf::step` with [`FilteredAttitude::config`] and [`FilteredAttitude::mag_reference_nt`]
/// reproduces the filtered attitude.
#[derive(Copy, Clone, Debug, PartialEq)]
pub struct FilterInput {
    /// The filter's clock: seconds since the first epoch.
    pub t_s: f64,
    /// Angular rate (rad/s).
    pub gyro_rps: [f64; 3],
    /// Specific force (m/s², scaled to the filter's gravity, see the module documentation).
    pub accel_mps2: [f64; 3],
    /// Magnetic field (nT), calibrated when a calibration is configured.
    pub mag_nt: [f64; 3],
    /// σ (m/s², per horizontal axis) of the vehicle's acceleration removed from
    /// `accel_mps2` (`Mekf::set_accel_reference_sigma`); 0 when none was removed.
    pub accel_reference_sigma_mps2: f64,
}

/// The filter's output for one epoch.
#[derive(Clone, Debug, PartialEq)]
pub struct FilteredEpoch {
    /// The epoch time (ns since the Unix epoch).
    pub t_ns: i64,
    /// The epoch's quality flags.
    pub flags: EpochFlags,
    /// The attitude with its covariance; `None` before the filter has initialised and after a
    /// gap until it re-initialises. Its `loss` is NaN (there is no Wahba loss).
    pub estimate: Option<AttitudeEstimate>,
    /// Estimated gyro bias (rad/s, body frame), zero before initialisation.
    pub gyro_bias_rps: [f64; 3],
    /// The epoch's accelerometer update was gated out.
    pub rejected_accel: bool,
    /// The epoch's magnetometer update was gated out or judged disturbed.
    pub rejected_mag: bool,
    /// The filter re-initialised at this epoch, and why.
    pub reinit: Option<Reinit>,
    /// What the smoother needs (times in the filter's clock, s); the posterior only from a
    /// runner [`FilteredAttitude::without_smoother_records`].
    pub record: StepRecord,
    /// What the filter was given.
    pub input: FilterInput,
}

/// An attitude estimate from a filter state (quaternion and 3×3 attitude covariance).
pub fn estimate_from(q: &UnitQuaternion<f64>, p: &Matrix3<f64>) -> AttitudeEstimate {
    let p = (p + p.transpose()) * 0.5;
    let euler = euler_from_quaternion(q);
    let e_cov = euler_covariance_at(&euler, &p);
    AttitudeEstimate {
        ned_from_body: *q,
        euler,
        euler_std_rad: [0, 1, 2].map(|i| e_cov[(i, i)].max(0.0).sqrt()),
        covariance_rad2: p,
        loss: f64::NAN,
    }
}

impl FilteredEpoch {
    fn from_record(
        t_ns: i64,
        flags: EpochFlags,
        record: StepRecord,
        reinit: Option<Reinit>,
        input: FilterInput,
    ) -> Self {
        let estimate = record.initialised.then(|| {
            estimate_from(
                &record.ned_from_body,
                &record.covariance.fixed_view::<3, 3>(0, 0).into_owned(),
            )
        });
        FilteredEpoch {
            t_ns,
            flags,
            estimate,
            gyro_bias_rps: if record.initialised {
                record.gyro_bias_rps.into()
            } else {
                [0.0; 3]
            },
            rejected_accel: record.rejected_accel,
            rejected_mag: record.rejected_mag,
            reinit,
            record,
            input,
        }
    }

    /// The same epoch after [`adsim_core::filter::smooth`] changed its record.
    pub fn with_record(&self, record: StepRecord) -> Self {
        FilteredEpoch::from_record(self.t_ns, self.flags, record, self.reinit, self.input)
    }

    /// The run file's `/attitude/filtered` message (`None` without an estimate): the attitude
    /// message with the gating flags.
    #[cfg(feature = "mcap")]
    pub fn to_message(&self) -> Option<crate::run::AttitudeMessage> {
        let mut m = self.estimate.as_ref()?.to_message(&self.flags);
        m.flags.accel_rejected = self.rejected_accel;
        m.flags.mag_rejected = self.rejected_mag;
        Some(m)
    }
}

/// The gyro-aided filter over aligned epochs (see the module documentation).
#[derive(Clone, Debug)]
pub struct FilteredAttitude {
    solver: EpochSolver,
    config: FilterConfig,
    gyro_body_from_sensor: UnitQuaternion<f64>,
    mekf: Option<Mekf>,
    sigmas: Option<FilterSigmas>,
    mag_reference_nt: Option<[f64; 3]>,
    t0_ns: i64,
    last_reinit: Option<(f64, Reinit)>,
    /// The previous epoch's rate (body) and time (filter clock, s).
    previous_rate: Option<(f64, Vector3<f64>)>,
    /// Whether each [`FilteredEpoch::record`] is filled for the smoother (see
    /// [`FilteredAttitude::without_smoother_records`]).
    smoother_records: bool,
}

impl FilteredAttitude {
    /// A runner with the pipeline's calibration, noise and alignment and the filter's
    /// configuration (its `mag_sigma_rad` and `accel_sigma_rad` are replaced at the first epoch
    /// as the module documentation says, a `mag_delay_sigma_s` of 0 by [`MAG_DELAY_SIGMA_S`]
    /// and a `mag_timing_jitter_s` of 0 by [`MAG_TIMING_JITTER_S`]).
    pub fn new(pipeline: &PipelineConfig, filter: FilterConfig) -> Result<Self, PipelineError> {
        Ok(FilteredAttitude {
            solver: EpochSolver::new(pipeline)?,
            config: filter,
            gyro_body_from_sensor: pipeline.accel_body_from_sensor,
            mekf: None,
            sigmas: None,
            mag_reference_nt: None,
            t0_ns: 0,
            last_reinit: None,
            previous_rate: None,
            smoother_records: true,
        })
    }

    /// The same runner for a filter alone: the same estimates, counts and errors, without the
    /// smoother's bookkeeping ([`Mekf::step_unrecorded`]). Each [`FilteredEpoch::record`] then
    /// holds the posterior only (its prior is the posterior, its transition the identity, not
    /// `linked`), which [`adsim_core::filter::smooth`] leaves as it is.
    pub fn without_smoother_records(mut self) -> Self {
        self.smoother_records = false;
        self
    }

    /// The filter, set up at the first epoch with its reference, gravity and σ.
    fn start(&mut self, epoch: &Epoch) -> Result<Mekf, FilterError> {
        let sigmas = FilterSigmas::from_solver(&self.solver, &epoch.reference, &self.config);
        let config = FilterConfig {
            mag_sigma_rad: sigmas.mag_white_rad,
            accel_sigma_rad: sigmas.accel_white_rad,
            mag_delay_sigma_s: if self.config.mag_delay_sigma_s > 0.0 {
                self.config.mag_delay_sigma_s
            } else {
                MAG_DELAY_SIGMA_S
            },
            mag_timing_jitter_s: if self.config.mag_timing_jitter_s > 0.0 {
                self.config.mag_timing_jitter_s
            } else {
                MAG_TIMING_JITTER_S
            },
            ..self.config
        };
        let m = Mekf::new(config, Some(Vector3::from(epoch.reference.mag_in_ned_nt)))?
            .with_constant_errors(sigmas.constant)?;
        self.sigmas = Some(sigmas);
        self.mag_reference_nt = Some(epoch.reference.mag_in_ned_nt);
        self.t0_ns = epoch.t_ns;
        Ok(m)
    }

    /// The σ in use (after the first epoch).
    pub fn sigmas(&self) -> Option<FilterSigmas> {
        self.sigmas
    }

    /// The filter's counters (rejections per sensor, re-initialisations, …).
    pub fn counts(&self) -> FilterCounts {
        self.mekf.as_ref().map(Mekf::counts).unwrap_or_default()
    }

    /// The reference field (NED, nT) the filter was started with (after the first epoch).
    pub fn mag_reference_nt(&self) -> Option<[f64; 3]> {
        self.mag_reference_nt
    }

    /// The filter's configuration in use (after the first epoch: with the σ set).
    pub fn config(&self) -> FilterConfig {
        self.mekf.as_ref().map_or(self.config, |m| *m.config())
    }

    /// The next epoch (in time order). Errors: an epoch before the previous one, or a filter
    /// configuration the filter refuses (at the first epoch).
    pub fn push(&mut self, epoch: &Epoch) -> Result<FilteredEpoch, FilterError> {
        let observations = self.solver.observations(epoch);
        self.push_observed(epoch, observations)
    }

    /// [`FilteredAttitude::push`] with the epoch's observations already made: what
    /// [`EpochSolver::observations`] (or [`EpochSolver::solve_observed`]) gives for it with
    /// this runner's pipeline configuration.
    pub fn push_observed(
        &mut self,
        epoch: &Epoch,
        observations: [FullObservation; 2],
    ) -> Result<FilteredEpoch, FilterError> {
        // The filter is used in place (it is several kB: moving it out of its slot and back
        // for every epoch was a tenth of this function).
        let mekf = match self.mekf {
            Some(ref mut m) => m,
            None => {
                let m = self.start(epoch)?;
                self.mekf.insert(m)
            }
        };
        let t_s = (epoch.t_ns - self.t0_ns) as f64 * 1e-9;
        let [mag, accel] = observations;
        let rate = self.gyro_body_from_sensor * Vector3::from(epoch.rate_rps);
        // The IMU's rate is a sample at its time, the filter wants the mean over the interval
        // since the previous one: the trapezoid's. (The closing sample held over the interval
        // lags the attitude by half an interval, 0.5° per 20 °/s of change at 20 Hz: more
        // than the vectors' white noise, so the magnetometer was gated out during motion.)
        let gyro = match self.previous_rate {
            Some((t0, w0)) if t_s > t0 && t_s - t0 <= mekf.config().max_gap_s => (w0 + rate) * 0.5,
            _ => rate,
        };
        self.previous_rate = Some((t_s, rate));
        let scale = mekf.config().gravity_mps2 / epoch.reference.gravity_mps2;
        // The vehicle's acceleration from the GPS velocity (see the module documentation),
        // removed from the specific force in the body frame of the filter's last estimate:
        // what is low-passed is then gravity alone, and the σ of what is left of the
        // acceleration goes into the accelerometer update's variance.
        let r = &epoch.reference;
        let (f_body, reference_sigma) = match mekf.state() {
            Some(s) if r.has_vehicle_acceleration() => {
                let a_body = s.ned_from_body.inverse() * Vector3::from(r.vehicle_accel_ned_mps2);
                let var = r.vehicle_accel_var_mps2;
                (accel.body - a_body, (0.5 * (var[0] + var[1])).sqrt())
            }
            _ => (accel.body, 0.0),
        };
        let f = f_body * scale;
        let reference_sigma = reference_sigma * scale;
        let input = FilterInput {
            t_s,
            gyro_rps: gyro.into(),
            accel_mps2: f.into(),
            mag_nt: mag.body.into(),
            accel_reference_sigma_mps2: reference_sigma,
        };
        mekf.set_accel_reference_sigma(reference_sigma);
        let stepped = if self.smoother_records {
            mekf.step(t_s, Some(gyro), Some(f), Some(mag.body))
        } else {
            mekf.step_unrecorded(t_s, Some(gyro), Some(f), Some(mag.body))
        };
        let last = mekf.last_reinit();
        let record = stepped?;
        let reinit = match last {
            r @ Some(_) if r != self.last_reinit => {
                self.last_reinit = r;
                r.map(|(_, why)| why)
            }
            _ => None,
        };
        Ok(FilteredEpoch::from_record(
            epoch.t_ns,
            epoch.flags,
            record,
            reinit,
            input,
        ))
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::expect_used)]
    use super::*;
    use adsim_core::calib::CalibrationParams;
    use adsim_core::geomag::Geodetic;
    use adsim_core::math::SMatrix;

    const B_NED: [f64; 3] = [17_180.0, -6_740.0, -13_500.0];

    fn reference() -> ReferenceVectors {
        ReferenceVectors {
            mag_in_ned_nt: B_NED,
            gravity_mps2: 9.787,
            position: Geodetic {
                lat_deg: -23.2,
                lon_deg: -45.86,
                height_m: 609.0,
            },
            from_fix: true,
            vehicle_accel_ned_mps2: [0.0; 3],
            vehicle_accel_var_mps2: [0.0; 3],
        }
    }

    #[test]
    fn sigmas_without_a_calibration_are_the_noise_and_the_reference() {
        let solver = EpochSolver::new(&PipelineConfig::default()).unwrap();
        let f = FilterConfig::default();
        let s = FilterSigmas::from_solver(&solver, &reference(), &f);
        let b = Vector3::from(B_NED);
        let u = b / b.norm();
        // White: σ/|B| per perpendicular axis; the reference's σ (IGRF against the ground,
        // 87 / 73 / 114 nT N/E/D) is constant: its unit vector's covariance in NED is the
        // diagonal projected perpendicular to the field, over |B|².
        let sigma = adsim_core::geomag::IGRF_GROUND_RESIDUAL_68_NT;
        assert!((s.mag_white_rad - 7.0 / b.norm()).abs() < 1e-12, "{s:?}");
        let r = s.constant.mag_reference;
        for i in 0..3 {
            for j in 0..3 {
                // (I − ûûᵀ) Σ (I − ûûᵀ) written out: Σᵢⱼ − ûᵢ(Σû)ⱼ − (Σû)ᵢûⱼ + ûᵢûⱼ ûᵀΣû
                let c = |k: usize| sigma[k] * sigma[k];
                let su = |k: usize| c(k) * u[k];
                let usu: f64 = (0..3).map(|k| c(k) * u[k] * u[k]).sum();
                let want = (if i == j { c(i) } else { 0.0 }) - u[i] * su(j) - su(i) * u[j]
                    + u[i] * u[j] * usu;
                let want = want / b.norm_squared();
                assert!((r[(i, j)] - want).abs() < 1e-15, "{i}{j}: {r:?}");
            }
        }
        assert!((r * u).norm() < 1e-15, "no variance along the field: {r:?}");
        let accel = f.accel_sigma_rad.hypot(5e-5);
        assert!((s.accel_white_rad - accel).abs() < 1e-15, "{s:?}");
        assert_eq!(s.constant.mag, Matrix12::zeros());
        assert_eq!(s.constant.accel, Matrix12::zeros());
        let total = (7.0_f64.powi(2) / b.norm_squared() + r.trace() / 2.0).sqrt();
        assert!((s.mag_rad - total).abs() < 1e-12 * total, "{s:?}");
        assert!((s.accel_rad - accel).abs() < 1e-15, "{s:?}");
        // `--reference-sigma-nt X`: isotropic, X/|B| on each perpendicular axis.
        let iso = PipelineConfig {
            reference_sigma: crate::engine::pipeline::ReferenceSigma::isotropic(92.9),
            ..PipelineConfig::default()
        };
        let s = FilterSigmas::from_solver(&EpochSolver::new(&iso).unwrap(), &reference(), &f);
        let r = s.constant.mag_reference;
        let want = (Matrix3::identity() - u * u.transpose()) * (92.9 / b.norm()).powi(2);
        assert!((r - want).norm() < 1e-15, "{r:?}");
        let total = (7.0_f64.powi(2) + 92.9_f64.powi(2)).sqrt() / b.norm();
        assert!((s.mag_rad - total).abs() < 1e-12 * total, "{s:?}");
    }

    #[test]
    fn the_calibration_covariance_is_the_constant_part() {
        // A 500 nT σ on each bias axis: a direction σ of about 500/|B| on average, all of it
        // constant; the white noise adds to the total only.
        let mut cov = SMatrix::<f64, 9, 9>::zeros();
        for i in 0..3 {
            cov[(i, i)] = 500.0 * 500.0;
        }
        let prepared = PreparedCalibration {
            params: CalibrationParams::IDENTITY,
            covariance: cov,
        };
        let b = Vector3::from(B_NED).norm();
        let var = mean_direction_variance(Some(&prepared), b, 7.0);
        let expected = ((500.0_f64.powi(2) + 49.0) / (b * b)).sqrt();
        assert!(
            (var.sqrt() - expected).abs() < 1e-6 * expected,
            "{} vs {expected}",
            var.sqrt()
        );
        let constant = constant_error_covariance(&prepared, b);
        let c = mean_constant_variance(&constant).sqrt();
        assert!((c - 500.0 / b).abs() < 1e-6 * c, "{c}");
        // a bias error is all offset `d` (isotropic), no gain `G`
        for i in 0..3 {
            let d = constant[(i, i)];
            assert!((d - (500.0 / b).powi(2)).abs() < 1e-6 * d, "{constant}");
        }
        assert!(
            constant.fixed_view::<9, 9>(3, 3).abs().max() < 1e-12,
            "{constant}"
        );
        // a scale-factor error on x: G₁₁ with its σ, nothing else
        let mut cov = SMatrix::<f64, 9, 9>::zeros();
        cov[(3, 3)] = 0.01 * 0.01;
        let scale = PreparedCalibration {
            params: CalibrationParams::IDENTITY,
            covariance: cov,
        };
        let c = constant_error_covariance(&scale, b);
        assert!((c[(3, 3)].sqrt() - 0.01).abs() < 1e-6, "{c}");
        assert!((c.sum() - c[(3, 3)]).abs() < 1e-9, "{c}");
    }
}
