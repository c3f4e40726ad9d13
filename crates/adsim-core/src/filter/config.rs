//! The filter's configuration: sensor noise, gating and adaptation, with the IMU400 defaults.

use super::FilterError;

/// Angle random walk of the IMU400 rate gyros, 2.25 °/√h (Crossbow IMU400CC/CD datasheet,
/// "random walk < 2.25 °/hr^½"), in rad/√s.
pub const IMU400_ANGLE_RANDOM_WALK_RAD_PER_SQRT_S: f64 =
    2.25 / 60.0 * (core::f64::consts::PI / 180.0);

/// Bias instability used for the IMU400: 0.01 °/s over [`IMU400_BIAS_CORRELATION_TIME_S`].
/// The datasheet's "bias < ±1 °/s" is the turn-on and temperature range (the initial σ below);
/// the in-run wander of that generation of MEMS gyros is one to two orders smaller.
pub const IMU400_BIAS_INSTABILITY_RPS: f64 = 0.01 * (core::f64::consts::PI / 180.0);

/// Time over which the bias wanders by [`IMU400_BIAS_INSTABILITY_RPS`] (s): sets the rate
/// random walk `σ_rrw = B / √T`.
pub const IMU400_BIAS_CORRELATION_TIME_S: f64 = 100.0;

/// Initial bias σ, the datasheet's turn-on bias bound ±1 °/s (rad/s).
pub const IMU400_INITIAL_BIAS_SIGMA_RPS: f64 = core::f64::consts::PI / 180.0;

/// Gyro scale-factor accuracy of the IMU400, < 1 % (datasheet). Not the default of
/// [`FilterConfig::scale_factor_sigma`]: that bound is for an uncalibrated unit, and as a white
/// process noise it makes the filter distrust the gyro during every fast motion (on the real
/// BROAD trials any rate-proportional noise above 0.03 % made the attitude worse).
pub const IMU400_SCALE_FACTOR_SIGMA: f64 = 0.01;

/// Configuration of [`Mekf`](super::Mekf). Every field has a physical meaning and a unit; the
/// [`Default`] is the IMU400 on the table (datasheet values where there are any).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FilterConfig {
    /// Gyro angle random walk (rad/√s): white rate noise density.
    pub angle_random_walk_rad_per_sqrt_s: f64,
    /// Gyro bias instability (rad/s) reached over `bias_correlation_time_s`.
    pub bias_instability_rps: f64,
    /// See [`IMU400_BIAS_CORRELATION_TIME_S`].
    pub bias_correlation_time_s: f64,
    /// Initial σ of each bias component (rad/s).
    pub initial_bias_sigma_rps: f64,
    /// Gyro scale-factor σ (fraction): a rate-proportional process noise `(s·|ω|)²` per second
    /// of propagation, so fast rotations trust the gyro less.
    pub scale_factor_sigma: f64,
    /// Angular σ (rad) of the direction of the low-passed specific force (see
    /// `accel_lowpass_time_constant_s`): what is left of the linear accelerations after the
    /// low-pass, the sensor's noise being averaged away. Its variance is scaled by the
    /// correlation time (the low-pass's at least), so the filter's trust is `σ·√τ` (rad·√s).
    pub accel_sigma_rad: f64,
    /// Angular σ (rad) of the part of the magnetic-field direction's error that decorrelates
    /// in time, over `mag_correlation_time_s` (the sensor's noise, the field's departure from
    /// the reference along the path). The part that is a function of the orientation is
    /// `mag_orientation_sigma_rad`.
    pub mag_sigma_rad: f64,
    /// Correlation time (s) of the accelerometer's direction error (the vehicle's linear
    /// accelerations): samples closer than this are not independent, so an update's variance is
    /// scaled by `τ / Δt`. Makes the filter's trust in the accelerometer independent of its rate.
    pub accel_correlation_time_s: f64,
    /// The same for the magnetometer (the field's spatial inhomogeneity as the sensor moves).
    pub mag_correlation_time_s: f64,
    /// Angular σ (rad) of the part of the magnetometer's direction error that is a function of
    /// the orientation (calibration residuals, the vehicle's own hard and soft iron): samples
    /// taken while the body holds still repeat it, and only turning the body samples a new one.
    /// Its correlation time is `mag_correlation_angle_rad / |ω|` (at most
    /// `mag_correlation_max_s`), so a rest does not average it away as if it were white. Its
    /// variance adds to that of `mag_sigma_rad`. 0: no such part; not used for a magnetometer
    /// whose calibration error is carried as consider states (`Mekf::with_constant_errors`),
    /// which model the same error. The default, 0.02 rad, is what the real BROAD recordings
    /// show: the field's direction in the earth frame (optical truth), averaged over 0.5 s of
    /// motion, scatters by 1.3–1.4° rms about its mean, and the rest pose's mean departs from
    /// it by 0.5–3°.
    pub mag_orientation_sigma_rad: f64,
    /// Rotation (rad) over which the orientation-dependent error (`mag_orientation_sigma_rad`)
    /// decorrelates.
    pub mag_correlation_angle_rad: f64,
    /// See `mag_orientation_sigma_rad`: the correlation time (s) of that error at rest.
    pub mag_correlation_max_s: f64,
    /// σ (s) of the magnetometer sample's age relative to the gyro's rate, a delay the filter
    /// does not know (the magnetometer's sampling instant, internal filter and serial frame
    /// against the IMU's). While the body turns at `ω` a delay `δ` turns the measured field
    /// by `δ·(ω × m̂)`: an error that is neither white (it repeats over a whole turn) nor
    /// constant (it follows the rate and changes sign with it), so it is carried as one more
    /// Schmidt consider state, the delay itself, whose sensitivity is `ω × m̂`. At rest it
    /// costs nothing; during a turn the field is trusted less and the σ covers what it does.
    /// 0 (the default): no such error, the filter as it was. `engine::filtered` sets it for
    /// adsim's serial devices.
    pub mag_delay_sigma_s: f64,
    /// σ (s) of the random part of that age, from one sample to the next (a serial read's
    /// latency: a USB adapter's latency timer delivers a frame up to 16 ms after it arrived, and
    /// the host stamps it then): white, it moves the measured field by `δⱼ·(ω × m̂)`, so it adds
    /// `(σ·|ω × m̂|)²` to the update's variance. 0 (the default): none. `engine::filtered` sets
    /// it for adsim's serial devices.
    pub mag_timing_jitter_s: f64,
    /// Time constant (s) of the second-order Butterworth low-pass (cutoff `√2/(2πτ)`, as VQF's
    /// `tauAcc`) of the specific force in an almost-inertial frame (the gyro-only strapdown
    /// attitude since initialisation), as VQF does: the vehicle's velocity is
    /// bounded, so its linear acceleration averages out there while gravity does not. The
    /// update uses the low-passed vector brought back to the body frame. 0: the raw samples.
    pub accel_lowpass_time_constant_s: f64,
    /// Magnitude of gravity (m/s²) the accelerometer is compared with.
    pub gravity_mps2: f64,
    /// Distance (m) of the accelerometer from the rotation axis assumed for the centripetal
    /// term `|ω|² r` of the adaptive accelerometer σ; used for the raw samples only
    /// (`accel_lowpass_time_constant_s` = 0), the low-pass removes it.
    pub lever_arm_m: f64,
    /// Gate (χ², 2 degrees of freedom) on a vector update's normalised innovation. 13.8 is the
    /// 99.9 % point.
    pub gate_chi2_vector: f64,
    /// Gate (χ², 1 degree of freedom) on a heading update. 10.8 is the 99.9 % point.
    pub gate_chi2_heading: f64,
    /// Relative departure of `|m|` from the reference magnitude, and departure (rad) of the dip,
    /// at which the magnetometer's σ has doubled; far beyond it the update is gated out.
    pub mag_norm_tolerance: f64,
    /// See `mag_norm_tolerance`.
    pub mag_dip_tolerance_rad: f64,
    /// A gyro interval longer than this (s) is a gap: the filter re-initialises.
    pub max_gap_s: f64,
    /// Accelerometer updates rejected for this long (s) while `|f|` is close to g mean the
    /// filter has diverged: it re-initialises.
    pub max_accel_rejection_s: f64,
    /// Magnetometer updates rejected for this long (s): the heading covariance is reset so the
    /// (possibly permanently changed) field is accepted again.
    pub max_mag_rejection_s: f64,
    /// Rest detector: the rate (rad/s, after bias) and `||f| − g|` (m/s²) below which the
    /// vehicle may be at rest, and how long (s) it must stay so before the bias is updated.
    pub rest_rate_rps: f64,
    /// See `rest_rate_rps`.
    pub rest_accel_mps2: f64,
    /// See `rest_rate_rps`.
    pub rest_min_duration_s: f64,
    /// Time constant (s) of the running estimates of the field's magnitude and dip used when no
    /// reference field is given.
    pub mag_reference_time_constant_s: f64,
}

impl Default for FilterConfig {
    fn default() -> Self {
        Self {
            angle_random_walk_rad_per_sqrt_s: IMU400_ANGLE_RANDOM_WALK_RAD_PER_SQRT_S,
            bias_instability_rps: IMU400_BIAS_INSTABILITY_RPS,
            bias_correlation_time_s: IMU400_BIAS_CORRELATION_TIME_S,
            initial_bias_sigma_rps: IMU400_INITIAL_BIAS_SIGMA_RPS,
            scale_factor_sigma: 0.0,
            accel_sigma_rad: 0.0015,
            mag_sigma_rad: 0.04,
            accel_correlation_time_s: 0.1,
            mag_correlation_time_s: 0.1,
            mag_orientation_sigma_rad: 0.02,
            mag_correlation_angle_rad: 0.1,
            mag_correlation_max_s: 10.0,
            mag_delay_sigma_s: 0.0,
            mag_timing_jitter_s: 0.0,
            accel_lowpass_time_constant_s: 3.0,
            gravity_mps2: 9.80665,
            lever_arm_m: 0.05,
            gate_chi2_vector: 13.8,
            gate_chi2_heading: 10.8,
            mag_norm_tolerance: 0.1,
            mag_dip_tolerance_rad: 10.0 * (core::f64::consts::PI / 180.0),
            max_gap_s: 1.0,
            max_accel_rejection_s: 10.0,
            max_mag_rejection_s: 60.0,
            rest_rate_rps: 0.03,
            rest_accel_mps2: 0.3,
            rest_min_duration_s: 1.5,
            mag_reference_time_constant_s: 20.0,
        }
    }
}

impl FilterConfig {
    /// Checks that every field is finite and in its range.
    pub fn validate(&self) -> Result<(), FilterError> {
        let positive = [
            (self.bias_correlation_time_s, "bias_correlation_time_s"),
            (self.accel_sigma_rad, "accel_sigma_rad"),
            (self.mag_sigma_rad, "mag_sigma_rad"),
            (self.gravity_mps2, "gravity_mps2"),
            (self.gate_chi2_vector, "gate_chi2_vector"),
            (self.gate_chi2_heading, "gate_chi2_heading"),
            (self.mag_norm_tolerance, "mag_norm_tolerance"),
            (self.mag_dip_tolerance_rad, "mag_dip_tolerance_rad"),
            (self.max_gap_s, "max_gap_s"),
            (self.max_accel_rejection_s, "max_accel_rejection_s"),
            (self.max_mag_rejection_s, "max_mag_rejection_s"),
            (
                self.mag_reference_time_constant_s,
                "mag_reference_time_constant_s",
            ),
        ];
        for (v, field) in positive {
            if !(v.is_finite() && v > 0.0) {
                return Err(FilterError::InvalidConfig { field });
            }
        }
        let non_negative = [
            (
                self.angle_random_walk_rad_per_sqrt_s,
                "angle_random_walk_rad_per_sqrt_s",
            ),
            (self.bias_instability_rps, "bias_instability_rps"),
            (self.initial_bias_sigma_rps, "initial_bias_sigma_rps"),
            (self.scale_factor_sigma, "scale_factor_sigma"),
            (self.accel_correlation_time_s, "accel_correlation_time_s"),
            (self.mag_correlation_time_s, "mag_correlation_time_s"),
            (self.mag_orientation_sigma_rad, "mag_orientation_sigma_rad"),
            (self.mag_correlation_angle_rad, "mag_correlation_angle_rad"),
            (self.mag_correlation_max_s, "mag_correlation_max_s"),
            (self.mag_delay_sigma_s, "mag_delay_sigma_s"),
            (self.mag_timing_jitter_s, "mag_timing_jitter_s"),
            (self.lever_arm_m, "lever_arm_m"),
            (
                self.accel_lowpass_time_constant_s,
                "accel_lowpass_time_constant_s",
            ),
            (self.rest_rate_rps, "rest_rate_rps"),
            (self.rest_accel_mps2, "rest_accel_mps2"),
            (self.rest_min_duration_s, "rest_min_duration_s"),
        ];
        for (v, field) in non_negative {
            if !(v.is_finite() && v >= 0.0) {
                return Err(FilterError::InvalidConfig { field });
            }
        }
        Ok(())
    }
}
