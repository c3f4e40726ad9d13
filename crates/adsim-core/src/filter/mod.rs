//! Gyro-aided attitude: a multiplicative extended Kalman filter (MEKF) over the gyro rates, with
//! gravity and magnetic-field vector updates, and an RTS smoother over its records.
//!
//! Markley & Crassidis, *Fundamentals of Spacecraft Attitude Determination and Control*, ch. 6;
//! Lefferts, Markley & Shuster 1982 (docs/attitude.md §3).
//!
//! # State and error state
//!
//! - State: the attitude `q = ned_from_body` (Hamilton, scalar first) and the gyro bias `b`
//!   (rad/s, body frame; the gyro reads `ω_true + b + noise`).
//! - Error state `x = (δθ, δb)`: `q_true = q̂ ⊗ δq(δθ)` with `δθ` in the **body** frame, as
//!   everywhere in adsim; the 6×6 covariance is of `x`, its attitude block in rad².
//!
//! # Steps
//!
//! - Propagation over a gyro interval `Δt` with the rate `ω − b̂` held constant over it (the
//!   rate sample closing the interval): `q ← q ⊗ exp(½(ω − b̂)Δt)` exactly;
//!   `Φ = [[R(Δq)ᵀ, −Δt I], [0, I]]`; process noise from the angle random walk, the bias's rate
//!   random walk (`σ_rrw = B/√T` from the bias instability `B`) and the scale-factor error.
//! - Gravity is the specific force low-passed (second-order Butterworth, time constant `τ`,
//!   coefficients from the actual sample intervals) in an almost-inertial frame, the gyro-only
//!   strapdown attitude, as VQF does: a bounded velocity makes the linear acceleration average
//!   out there, gravity does not (see `lowpass.rs` for why second order).
//! - Vector updates (gravity, and the field when a reference is given): the measured unit
//!   vector against `R(q̂)ᵀ r`, innovation in the plane perpendicular to the prediction
//!   (2 degrees of freedom), `H = [[b̂×], 0]` there.
//! - Heading update (no reference field, or a disturbed dip): the azimuth of the field's
//!   horizontal component in NED against the reference azimuth (magnetic north when no
//!   reference is given). Its sensitivity to the error is `u = R(q̂)ᵀ e_down` plus the tilt's
//!   share: a tilt error about the field's horizontal direction turns the horizontal projection
//!   by `tan(dip)` times that error (2.6× at the BROAD site), so the innovation's variance takes
//!   the tilt covariance in, and heading updates weigh less while the tilt is uncertain. The
//!   gain is restricted to `u` (Joseph form), so a magnetometer never moves roll or pitch, nor
//!   the bias across `u`.
//! - Gating: the normalised innovation squared against χ² (2 or 1 d.o.f.); rejections counted.
//!   The accelerometer's σ grows with `||f| − g|` and (raw samples only) with the centripetal
//!   `|ω|² r`; the
//!   magnetometer's with the departure of `|m|` and of the dip from the reference (or from their
//!   running estimates), beyond the tolerances it is rejected as disturbed.
//! - Correlated errors: an update's variance is multiplied by `max(1, τ/Δt)`, `Δt` the time
//!   since that sensor's previous update, so the filter's trust does not grow with the rate.
//! - Rest: when the rate and the specific force stay still for a while, the gyro reading is a
//!   measurement of the bias.
//! - Asynchronous rates: a measurement later than the last gyro sample waits for the gyro
//!   sample whose interval covers it and is applied at its own time (the rate over the
//!   interval is only known then), so a 50 Hz magnetometer and a 20 Hz IMU are fused exactly.
//! - Initialisation from QUEST (its covariance), re-initialisation of the attitude after a gap
//!   of the gyro or after the accelerometer has been rejected for too long (divergence); both
//!   are counted and reported.
//!
//! Nothing here allocates or panics; non-finite input is an error and leaves the state alone.

mod config;
mod consider;
mod lowpass;
mod smoother;

pub use config::*;
pub use consider::{ConstantErrors, Matrix12};
pub use smoother::{
    MAG_DELAY_MIN_SIGMAS, MAX_MAG_DELAY_S, MagDelay, Row, SECOND_PASS_SCALE_FACTOR_SIGMA,
    SecondPass, StepRecord, estimate_mag_delay, second_pass, smooth, undelay_mag,
    zero_phase_gravity,
};

use core::fmt;

use crate::attitude::{
    Euler, Observation, canonical, error_quaternion, quaternion_from_euler, quest,
};
use crate::float;
use crate::math::{Matrix3, SMatrix, UnitQuaternion, Vector3};
use lowpass::Lowpass2;

/// 6×6 matrix of the error state `(δθ, δb)`.
pub type Matrix6 = SMatrix<f64, 6, 6>;
type Vector6 = SMatrix<f64, 6, 1>;
/// The consider states (Schmidt, see [`ConstantErrors`]): the constant errors `ψ` of the
/// accelerometer (0..12) and of the magnetometer (12..24), of the reference field's
/// direction (NED, 24..27), and the magnetometer's delay behind the gyro (s, 27;
/// `FilterConfig::mag_delay_sigma_s`).
const NC: usize = 28;
type VectorC = SMatrix<f64, NC, 1>;
type CrossCov = SMatrix<f64, 6, NC>;
const C_ACCEL: usize = 0;
const C_MAG: usize = 12;
const C_REF: usize = 24;
const C_DELAY: usize = 27;

/// A sensor, in errors and counts.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Sensor {
    /// Rate gyro.
    Gyro,
    /// Accelerometer.
    Accel,
    /// Magnetometer.
    Mag,
}

/// Why the filter refused an input.
#[derive(Clone, Copy, Debug, PartialEq)]
#[non_exhaustive]
pub enum FilterError {
    /// A configuration field is not finite or out of its range.
    InvalidConfig {
        /// The field's name.
        field: &'static str,
    },
    /// A sample has a NaN or infinite component, or a non-finite time.
    NonFiniteInput {
        /// Which sensor.
        sensor: Sensor,
    },
    /// A sample's time is before the filter's current time.
    TimeNotIncreasing {
        /// Which sensor.
        sensor: Sensor,
        /// The sample's time (s).
        t_s: f64,
        /// The filter's time (s).
        filter_t_s: f64,
    },
    /// The reference field is zero or not finite.
    InvalidReference,
}

impl fmt::Display for FilterError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            Self::InvalidConfig { field } => {
                write!(f, "filter config: {field} is not finite or out of range")
            }
            Self::NonFiniteInput { sensor } => {
                write!(f, "{sensor:?} sample has a non-finite value")
            }
            Self::TimeNotIncreasing {
                sensor,
                t_s,
                filter_t_s,
            } => write!(
                f,
                "{sensor:?} sample at t = {t_s} s is before the filter time {filter_t_s} s"
            ),
            Self::InvalidReference => f.write_str("reference magnetic field is zero or not finite"),
        }
    }
}

impl core::error::Error for FilterError {}

/// Why the filter re-initialised its attitude.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Reinit {
    /// No gyro sample for this long (s), more than `max_gap_s`.
    Gap {
        /// Length of the gap (s).
        gap_s: f64,
    },
    /// The accelerometer was rejected for longer than `max_accel_rejection_s` while reading
    /// about g: the attitude had diverged.
    Divergence,
}

/// What an update did.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Outcome {
    /// Applied; the normalised innovation squared.
    Accepted {
        /// `νᵀ S⁻¹ ν`.
        nis: f64,
    },
    /// Gated out by χ².
    Rejected {
        /// `νᵀ S⁻¹ ν`.
        nis: f64,
    },
    /// Magnetometer only: `|m|` or the dip is beyond its tolerance (a magnetic disturbance).
    Disturbed,
    /// Not used: a zero vector, an implausible magnitude, a field with no horizontal component,
    /// or no propagation to its time (the gyro is missing).
    Skipped,
    /// The filter is waiting for an accelerometer (and magnetometer) sample to initialise.
    Pending,
    /// This sample initialised the filter.
    Initialised,
    /// The accelerometer was rejected for too long: the filter re-initialises.
    Diverged,
    /// Later than the last gyro sample: held, and applied at its own time when the gyro sample
    /// covering it arrives (its outcome shows in the counts).
    Deferred,
}

impl Outcome {
    /// Rejected by the gate or as disturbed.
    pub fn is_rejected(&self) -> bool {
        matches!(
            self,
            Self::Rejected { .. } | Self::Disturbed | Self::Diverged
        )
    }
}

/// Counters of what the filter did.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct FilterCounts {
    /// Accelerometer updates applied.
    pub accel_accepted: u64,
    /// Accelerometer updates gated out.
    pub accel_rejected: u64,
    /// Magnetometer updates applied.
    pub mag_accepted: u64,
    /// Magnetometer updates gated out or disturbed.
    pub mag_rejected: u64,
    /// Low-passed accelerometer updates beyond the gate, down-weighted instead of rejected
    /// (a sustained acceleration).
    pub accel_downweighted: u64,
    /// Samples not used (see [`Outcome::Skipped`]).
    pub skipped: u64,
    /// Bias updates from the rest detector.
    pub rest_updates: u64,
    /// Initialisations (the first included).
    pub initialisations: u64,
    /// Re-initialisations after a gyro gap.
    pub reinit_gap: u64,
    /// Re-initialisations after divergence.
    pub reinit_divergence: u64,
    /// Heading covariance resets after a long magnetometer rejection.
    pub mag_resets: u64,
}

/// What the samples of one row did (see [`Mekf::advance`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct StepFlags {
    /// The accelerometer sample was gated out.
    pub rejected_accel: bool,
    /// The magnetometer sample was gated out or judged disturbed.
    pub rejected_mag: bool,
}

/// The filter's estimate.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FilterState {
    /// Time of the estimate (s).
    pub t_s: f64,
    /// Attitude `ned_from_body`, `w ≥ 0`.
    pub ned_from_body: UnitQuaternion<f64>,
    /// Gyro bias (rad/s, body frame).
    pub gyro_bias_rps: Vector3<f64>,
    /// Covariance of `(δθ, δb)` (rad², rad²/s², and their cross terms).
    pub covariance: Matrix6,
}

impl FilterState {
    /// The 3×3 covariance of the body-frame attitude error `δθ` (rad²).
    pub fn attitude_covariance_rad2(&self) -> Matrix3<f64> {
        self.covariance.fixed_view::<3, 3>(0, 0).into_owned()
    }
}

/// How far apart (s) an accelerometer and a magnetometer sample may be to initialise together.
const INIT_PAIR_S: f64 = 0.5;
/// Heading σ (rad) when the filter starts without a magnetometer.
const NO_MAG_HEADING_SIGMA_RAD: f64 = core::f64::consts::PI;
/// An accelerometer reading this far from g (relative) cannot serve to initialise.
const INIT_ACCEL_TOLERANCE: f64 = 0.2;
/// Below this ratio of horizontal to total field the heading is not observable.
const MIN_HORIZONTAL_FRACTION: f64 = 0.05;
/// Measurements held for the next gyro sample (a magnetometer at several times the IMU's rate).
const DEFERRED_MAX: usize = 8;
/// Correlation of the scale-factor error (s) that turns it into a process noise.
const SCALE_FACTOR_CORRELATION_S: f64 = 1.0;

/// A measurement held for the gyro sample that covers it.
type Deferred = (Sensor, f64, Vector3<f64>, Option<Vector3<f64>>);

#[derive(Clone, Copy, Debug)]
struct RestState {
    since_s: f64,
    accel_at_start: Vector3<f64>,
}

/// The multiplicative EKF. See the [module documentation](self).
#[derive(Clone, Debug)]
pub struct Mekf {
    config: FilterConfig,
    mag_reference: Option<Vector3<f64>>,
    /// The reference's norm, dip and azimuth (rad), taken once (see [`Mekf::update_mag`]).
    mag_reference_angles: Option<(f64, f64, f64)>,
    q: UnitQuaternion<f64>,
    bias: Vector3<f64>,
    p: Matrix6,
    /// Cross-covariance of the error state with the consider states.
    pxc: CrossCov,
    /// Covariance of the consider states (constant).
    constant: ConstantErrors,
    /// Whether any consider covariance is non-zero, the delay's included (else their
    /// bookkeeping is skipped).
    consider: bool,
    /// Whether the two sensors' consider states are correlated (`ConstantErrors::mag_accel`).
    consider_cross: bool,
    initialised: bool,
    t_s: Option<f64>,
    rate_rps: Vector3<f64>,
    /// Length (s) of the last gyro interval propagated over.
    last_gyro_dt_s: f64,
    pending_accel: Option<(f64, Vector3<f64>)>,
    pending_mag: Option<(f64, Vector3<f64>)>,
    last_accel_t_s: Option<f64>,
    last_mag_t_s: Option<f64>,
    accel_rejected_since: Option<f64>,
    mag_rejected_since: Option<f64>,
    mag_norm_est: f64,
    mag_dip_est_rad: f64,
    rest: Option<RestState>,
    at_rest: bool,
    last_specific_force: Option<Vector3<f64>>,
    /// Held measurements: sensor, time, vector, and for the accelerometer the gravity of a
    /// second smoother pass (see [`Mekf::step_with_gravity`]).
    deferred: [Option<Deferred>; DEFERRED_MAX],
    inertial_from_body: UnitQuaternion<f64>,
    accel_lowpass: Lowpass2,
    /// Time of the last sample through `accel_lowpass`.
    accel_lowpass_t_s: Option<f64>,
    /// σ (m/s², per horizontal axis) of the vehicle's acceleration already removed from the
    /// specific force given ([`Mekf::set_accel_reference_sigma`]), and its low-pass (the same
    /// filter as the specific force's, on its x component).
    accel_reference_sigma_mps2: f64,
    accel_reference_lowpass: Lowpass2,
    /// The accelerometer's constant error `ψ` through the same low-pass: column `k` is the
    /// low-passed inertial-frame error of the specific force per unit of `ψₖ` (see
    /// [`Mekf::accel_update`]), twelve filters side by side. Run only while the accelerometer
    /// has consider states.
    accel_consider_lowpass: Lowpass2<12>,
    /// Whether the accelerometer's consider block is non-zero.
    accel_consider: bool,
    transition_f11: Matrix3<f64>,
    transition_f12: Matrix3<f64>,
    /// Whether [`Mekf::transition`] is wanted (set by [`Mekf::reset_transition`]): the filter
    /// alone does not pay for the smoother's bookkeeping.
    transition_wanted: bool,
    last_reinit: Option<(f64, Reinit)>,
    counts: FilterCounts,
}

fn wrap_pi(a: f64) -> f64 {
    let two_pi = 2.0 * core::f64::consts::PI;
    let mut x = a % two_pi;
    if x > core::f64::consts::PI {
        x -= two_pi;
    } else if x < -core::f64::consts::PI {
        x += two_pi;
    }
    x
}

/// `δq(θ)`, the rotation by the vector `θ` (rad), as [`error_quaternion`] but without the sine
/// and cosine for the small angles of a propagation or a correction step: their series to the
/// sixth order, whose remainder below 0.1 rad is under 1e-15.
fn small_rotation(theta: &Vector3<f64>) -> UnitQuaternion<f64> {
    let a2 = theta.norm_squared();
    if a2 >= 0.01 {
        return error_quaternion(theta);
    }
    let x = a2 * 0.25; // (a/2)²
    // cos(a/2) and sin(a/2)/a
    let c = 1.0 - x * (0.5 - x * (1.0 / 24.0 - x * (1.0 / 720.0)));
    let s = 0.5 * (1.0 - x * (1.0 / 6.0 - x * (1.0 / 120.0 - x * (1.0 / 5040.0))));
    UnitQuaternion::new_unchecked(crate::math::Quaternion::from_parts(c, theta * s))
}

/// A usable vector: every component finite, and its length too (a gyro rate of 1e239 rad/s is
/// finite, but its square overflows and the propagation would turn the attitude into NaN).
fn finite(v: &Vector3<f64>) -> bool {
    v.iter().all(|x| x.is_finite()) && v.norm_squared().is_finite()
}

// In-place forms of the covariance algebra's expressions, value for value what nalgebra's
// expressions compute (its products of small fixed matrices sum over the inner index in order,
// `((a₀b₀ + a₁b₁) + a₂b₂) + …`, with no fused operations), without their temporaries: the
// cross-covariance is 6×28, and each `a bᵀ` or `Aᵀ` of it made and copied a matrix of that size.

/// `m -= a bᵀ + c dᵀ`.
fn sub_rank2<const R: usize, const C: usize>(
    m: &mut SMatrix<f64, R, C>,
    (a, b): (&SMatrix<f64, R, 1>, &SMatrix<f64, C, 1>),
    (c, d): (&SMatrix<f64, R, 1>, &SMatrix<f64, C, 1>),
) {
    for j in 0..C {
        let (bj, dj) = (b[j], d[j]);
        for i in 0..R {
            m[(i, j)] -= a[i] * bj + c[i] * dj;
        }
    }
}

/// `m -= a bᵀ`.
fn sub_rank1<const R: usize, const C: usize>(
    m: &mut SMatrix<f64, R, C>,
    a: &SMatrix<f64, R, 1>,
    b: &SMatrix<f64, C, 1>,
) {
    for j in 0..C {
        let bj = b[j];
        for i in 0..R {
            m[(i, j)] -= a[i] * bj;
        }
    }
}

/// `P_xc v` for a `v` that is zero outside the column ranges `(start, len)` given, in
/// increasing order: the terms of `P_xc v` in the same order, the zero ones left out (the same
/// values; a sum of zeros only may differ in its sign).
fn cross_times(pxc: &CrossCov, v: &VectorC, columns: &[(usize, usize)]) -> Vector6 {
    let mut out: Option<Vector6> = None;
    for &(start, len) in columns {
        for j in start..start + len {
            let term = pxc.column(j) * v[j];
            out = Some(match out {
                Some(o) => term + o,
                None => term,
            });
        }
    }
    out.unwrap_or_else(Vector6::zeros)
}

/// `p ← (p + pᵀ) / 2`.
fn symmetrise(p: &mut Matrix6) {
    for j in 0..6 {
        for i in j..6 {
            let v = (p[(i, j)] + p[(j, i)]) * 0.5;
            p[(i, j)] = v;
            p[(j, i)] = v;
        }
    }
}

/// `topᵀ h + v`, `top` the first three rows of the cross-covariance.
fn top_transpose_times_plus(pxc: &CrossCov, h: &Vector3<f64>, v: &VectorC) -> VectorC {
    VectorC::from_fn(|j, _| (pxc[(0, j)] * h[0] + pxc[(1, j)] * h[1]) + pxc[(2, j)] * h[2] + v[j])
}

impl Mekf {
    /// A filter with this configuration and, optionally, the reference magnetic field in NED
    /// (any unit, the magnetometer's). Without a reference, heading comes from the field's
    /// horizontal component (magnetic north) and the dip is estimated from the data.
    pub fn new(
        config: FilterConfig,
        mag_reference_ned: Option<Vector3<f64>>,
    ) -> Result<Self, FilterError> {
        config.validate()?;
        if let Some(r) = mag_reference_ned
            && (!finite(&r) || r.norm() == 0.0)
        {
            return Err(FilterError::InvalidReference);
        }
        let mut p = Matrix6::zeros();
        let b0 = config.initial_bias_sigma_rps * config.initial_bias_sigma_rps;
        for i in 3..6 {
            p[(i, i)] = b0;
        }

        Ok(Self {
            config,
            mag_reference: mag_reference_ned,
            mag_reference_angles: mag_reference_ned.map(|r| {
                (
                    r.norm(),
                    float::atan2(r.z, float::hypot(r.x, r.y)),
                    float::atan2(r.y, r.x),
                )
            }),
            q: UnitQuaternion::identity(),
            bias: Vector3::zeros(),
            p,
            pxc: CrossCov::zeros(),
            constant: ConstantErrors::default(),
            consider: config.mag_delay_sigma_s > 0.0,
            consider_cross: false,
            initialised: false,
            t_s: None,
            rate_rps: Vector3::zeros(),
            last_gyro_dt_s: 0.0,
            pending_accel: None,
            pending_mag: None,
            last_accel_t_s: None,
            last_mag_t_s: None,
            accel_rejected_since: None,
            mag_rejected_since: None,
            mag_norm_est: 0.0,
            mag_dip_est_rad: 0.0,
            rest: None,
            at_rest: false,
            last_specific_force: None,
            deferred: [None; DEFERRED_MAX],
            inertial_from_body: UnitQuaternion::identity(),
            accel_lowpass: Lowpass2::new(config.accel_lowpass_time_constant_s),
            accel_lowpass_t_s: None,
            accel_reference_sigma_mps2: 0.0,
            accel_reference_lowpass: Lowpass2::new(config.accel_lowpass_time_constant_s),
            accel_consider_lowpass: Lowpass2::new(config.accel_lowpass_time_constant_s),
            accel_consider: false,
            transition_f11: Matrix3::identity(),
            transition_f12: Matrix3::zeros(),
            transition_wanted: false,
            last_reinit: None,
            counts: FilterCounts::default(),
        })
    }

    /// The configuration.
    pub fn config(&self) -> &FilterConfig {
        &self.config
    }

    /// The filter with these constant errors of its vector observations carried as consider
    /// states (see [`ConstantErrors`]), so that its σ covers them. Before the first sample.
    pub fn with_constant_errors(mut self, constant: ConstantErrors) -> Result<Self, FilterError> {
        constant.validate()?;
        let mut c = constant;
        c.accel = (c.accel + c.accel.transpose()) * 0.5;
        c.mag = (c.mag + c.mag.transpose()) * 0.5;
        c.mag_reference = (c.mag_reference + c.mag_reference.transpose()) * 0.5;
        if self.mag_reference.is_none() {
            c.mag_reference = Matrix3::zeros();
        }
        self.consider = !c.is_zero() || self.config.mag_delay_sigma_s > 0.0;
        self.consider_cross = c.mag_accel.iter().any(|&x| x != 0.0);
        self.accel_consider = c.accel.iter().any(|&x| x != 0.0);
        self.constant = c;
        self.pxc = CrossCov::zeros();
        Ok(self)
    }

    /// The constant errors carried (zero unless [`Mekf::with_constant_errors`]).
    pub fn constant_errors(&self) -> &ConstantErrors {
        &self.constant
    }

    /// `P_cc · v` for the covariance of the consider states (the sensors' blocks, their
    /// cross-covariance, the reference's block).
    fn pcc_times(&self, v: &VectorC) -> VectorC {
        let mut out = VectorC::zeros();
        let (va, vm) = (v.fixed_rows::<12>(C_ACCEL), v.fixed_rows::<12>(C_MAG));
        // a sensor's update has no sensitivity to the other sensor's states: a block whose
        // part of `v` is zero adds nothing (zeros, whatever the sign of a sum of them)
        let (a_used, m_used) = (va.iter().any(|&x| x != 0.0), vm.iter().any(|&x| x != 0.0));
        let zero = crate::math::SMatrix::<f64, 12, 1>::zeros();
        let mut a = if a_used {
            self.constant.accel * va
        } else {
            zero
        };
        let mut m = if m_used { self.constant.mag * vm } else { zero };
        if self.consider_cross {
            if m_used {
                a += self.constant.mag_accel.transpose() * vm;
            }
            if a_used {
                m += self.constant.mag_accel * va;
            }
        }
        let r = self.constant.mag_reference * v.fixed_rows::<3>(C_REF);
        out.fixed_rows_mut::<12>(C_ACCEL).copy_from(&a);
        out.fixed_rows_mut::<12>(C_MAG).copy_from(&m);
        out.fixed_rows_mut::<3>(C_REF).copy_from(&r);
        let sd = self.config.mag_delay_sigma_s;
        out[C_DELAY] = sd * sd * v[C_DELAY];
        out
    }

    /// Whether the filter has an attitude.
    pub fn is_initialised(&self) -> bool {
        self.initialised
    }

    /// Whether the rest detector currently holds the vehicle at rest.
    pub fn is_at_rest(&self) -> bool {
        self.at_rest
    }

    /// The counters.
    pub fn counts(&self) -> FilterCounts {
        self.counts
    }

    /// The latest re-initialisation: its time (s) and reason.
    pub fn last_reinit(&self) -> Option<(f64, Reinit)> {
        self.last_reinit
    }

    /// The running estimate of the field's dip (rad), without a reference field.
    pub fn mag_dip_estimate_rad(&self) -> f64 {
        self.mag_dip_est_rad
    }

    /// The estimate, `None` before initialisation.
    pub fn state(&self) -> Option<FilterState> {
        if !self.initialised {
            return None;
        }
        Some(FilterState {
            t_s: self.t_s.unwrap_or(0.0),
            ned_from_body: canonical(self.q),
            gyro_bias_rps: self.bias,
            covariance: self.p,
        })
    }

    /// The error-state transition accumulated since the last [`Mekf::reset_transition`] (the
    /// accumulation starts with the first call of it; [`Mekf::step`] makes it).
    pub fn transition(&self) -> Matrix6 {
        let mut phi = Matrix6::identity();
        phi.fixed_view_mut::<3, 3>(0, 0)
            .copy_from(&self.transition_f11);
        phi.fixed_view_mut::<3, 3>(0, 3)
            .copy_from(&self.transition_f12);
        phi
    }

    /// Restarts the accumulation of [`Mekf::transition`].
    pub fn reset_transition(&mut self) {
        self.transition_f11 = Matrix3::identity();
        self.transition_f12 = Matrix3::zeros();
        self.transition_wanted = true;
    }

    fn lose_attitude(&mut self, t_s: f64, why: Reinit) {
        self.initialised = false;
        self.pending_accel = None;
        self.pending_mag = None;
        self.accel_rejected_since = None;
        self.mag_rejected_since = None;
        self.rest = None;
        self.at_rest = false;
        self.drop_deferred();
        self.last_reinit = Some((t_s, why));
        match why {
            Reinit::Gap { .. } => self.counts.reinit_gap += 1,
            Reinit::Divergence => self.counts.reinit_divergence += 1,
        }
    }

    /// A gyro sample at `t_s`: the rate (rad/s, body) over the interval since the previous one.
    /// The first sample only starts the clock; an interval longer than `max_gap_s` drops the
    /// attitude, which the next accelerometer (and magnetometer) sample re-initialises
    /// (reported by [`Mekf::last_reinit`]).
    pub fn propagate(&mut self, t_s: f64, rate_rps: Vector3<f64>) -> Result<(), FilterError> {
        if self.propagate_only(t_s, rate_rps)? {
            self.rest_update(t_s);
        }
        Ok(())
    }

    /// [`Mekf::propagate`] without the rest detector's bias update; `true` if it propagated
    /// an initialised state (the rest update may follow).
    fn propagate_only(&mut self, t_s: f64, rate_rps: Vector3<f64>) -> Result<bool, FilterError> {
        if !t_s.is_finite() || !finite(&rate_rps) {
            return Err(FilterError::NonFiniteInput {
                sensor: Sensor::Gyro,
            });
        }
        let Some(t0) = self.t_s else {
            self.t_s = Some(t_s);
            self.rate_rps = rate_rps;
            return Ok(false);
        };
        let dt = t_s - t0;
        if dt < 0.0 {
            return Err(FilterError::TimeNotIncreasing {
                sensor: Sensor::Gyro,
                t_s,
                filter_t_s: t0,
            });
        }
        self.rate_rps = rate_rps;
        if dt > self.config.max_gap_s {
            self.t_s = Some(t_s);
            self.drop_deferred();
            if self.initialised {
                self.lose_attitude(t_s, Reinit::Gap { gap_s: dt });
            }
            return Ok(false);
        }
        if !self.initialised {
            self.t_s = Some(t_s);
            if let Some((ta, f)) = self.pending_accel
                && t_s - ta > INIT_PAIR_S
            {
                self.initialise_tilt_only(ta, f);
            }
            return Ok(false);
        }
        self.apply_deferred(t_s);
        if !self.initialised {
            self.t_s = Some(t_s);
            return Ok(false);
        }
        let t_now = self.t_s.unwrap_or(t_s);
        self.last_gyro_dt_s = dt;
        self.integrate(t_s - t_now);
        self.t_s = Some(t_s);
        Ok(true)
    }

    fn integrate(&mut self, dt: f64) {
        if dt <= 0.0 {
            return;
        }
        let c = &self.config;
        let w = self.rate_rps - self.bias;
        let dq = small_rotation(&(w * dt));
        self.q = UnitQuaternion::new_normalize(self.q.into_inner() * dq.into_inner());
        self.inertial_from_body =
            UnitQuaternion::new_normalize(self.inertial_from_body.into_inner() * dq.into_inner());
        let phi11 = dq.to_rotation_matrix().into_inner().transpose();
        let a = self.p.fixed_view::<3, 3>(0, 0).into_owned();
        let b = self.p.fixed_view::<3, 3>(0, 3).into_owned();
        let cc = self.p.fixed_view::<3, 3>(3, 3).into_owned();
        let t1 = phi11 * a - b.transpose() * dt;
        let t2 = phi11 * b - cc * dt;
        let a_new = t1 * phi11.transpose() - t2 * dt;
        let rrw2 = c.bias_instability_rps * c.bias_instability_rps / c.bias_correlation_time_s;
        let sf = c.scale_factor_sigma * w.norm();
        let q11 = c.angle_random_walk_rad_per_sqrt_s * c.angle_random_walk_rad_per_sqrt_s * dt
            + rrw2 * dt * dt * dt / 3.0
            + sf * sf * dt * SCALE_FACTOR_CORRELATION_S;
        let q12 = -rrw2 * dt * dt / 2.0;
        let q22 = rrw2 * dt;
        let mut a_sym = (a_new + a_new.transpose()) * 0.5;
        let mut b_new = t2;
        let mut c_new = cc;
        for i in 0..3 {
            a_sym[(i, i)] += q11;
            b_new[(i, i)] += q12;
            c_new[(i, i)] += q22;
        }
        self.p.fixed_view_mut::<3, 3>(0, 0).copy_from(&a_sym);
        self.p.fixed_view_mut::<3, 3>(0, 3).copy_from(&b_new);
        self.p
            .fixed_view_mut::<3, 3>(3, 0)
            .copy_from(&b_new.transpose());
        self.p.fixed_view_mut::<3, 3>(3, 3).copy_from(&c_new);
        if self.consider {
            // the consider states are constant: only the state's rows move, δθ ← Φ₁₁δθ − Δt δb
            for j in 0..NC {
                let top = Vector3::new(self.pxc[(0, j)], self.pxc[(1, j)], self.pxc[(2, j)]);
                for i in 0..3 {
                    self.pxc[(i, j)] = ((phi11[(i, 0)] * top[0] + phi11[(i, 1)] * top[1])
                        + phi11[(i, 2)] * top[2])
                        - self.pxc[(3 + i, j)] * dt;
                }
            }
        }
        if self.transition_wanted {
            self.transition_f12 = phi11 * self.transition_f12 - Matrix3::identity() * dt;
            self.transition_f11 = phi11 * self.transition_f11;
        }
    }

    /// A measurement after the last gyro sample waits for the gyro sample whose interval covers
    /// it (the rate over that interval is only known then) and is applied at its own time
    /// inside [`Mekf::propagate`]: `Some(Deferred)`. One at or before the filter time is applied
    /// now (`None`); one older than a gap is an error.
    fn schedule(
        &mut self,
        t_s: f64,
        sensor: Sensor,
        v: Vector3<f64>,
        gravity: Option<Vector3<f64>>,
    ) -> Result<Option<Outcome>, FilterError> {
        let Some(t0) = self.t_s else {
            return Ok(None);
        };
        if t_s < t0 - self.config.max_gap_s {
            return Err(FilterError::TimeNotIncreasing {
                sensor,
                t_s,
                filter_t_s: t0,
            });
        }
        if t_s <= t0 {
            return Ok(None);
        }
        let slot = match self.deferred.iter().position(Option::is_none) {
            Some(i) => i,
            None => {
                // full (the gyro has stopped): the oldest is dropped
                self.counts.skipped += 1;
                let mut oldest = 0;
                for (i, d) in self.deferred.iter().enumerate() {
                    if let (Some(a), Some(b)) = (d, &self.deferred[oldest])
                        && a.1 < b.1
                    {
                        oldest = i;
                    }
                }
                oldest
            }
        };
        self.deferred[slot] = Some((sensor, t_s, v, gravity));
        Ok(Some(Outcome::Deferred))
    }

    fn drop_deferred(&mut self) {
        for d in self.deferred.iter_mut() {
            if d.take().is_some() {
                self.counts.skipped += 1;
            }
        }
    }

    /// Applies the deferred measurements up to `t_s` at their times, propagating with the new rate.
    fn apply_deferred(&mut self, t_s: f64) {
        loop {
            let mut next: Option<usize> = None;
            for (i, d) in self.deferred.iter().enumerate() {
                if let Some((_, td, _, _)) = d
                    && *td <= t_s
                    && next.is_none_or(|j| self.deferred[j].is_some_and(|x| *td < x.1))
                {
                    next = Some(i);
                }
            }
            let Some(i) = next else { return };
            let Some((sensor, td, v, gravity)) = self.deferred[i].take() else {
                return;
            };
            let t0 = self.t_s.unwrap_or(td);
            self.integrate(td - t0);
            self.t_s = Some(td.max(t0));
            let _ = match sensor {
                Sensor::Accel => self.accel_update(td, v, gravity),
                Sensor::Mag => self.update_mag(td, v),
                Sensor::Gyro => Ok(Outcome::Skipped),
            };
            if !self.initialised {
                self.drop_deferred();
                return;
            }
        }
    }

    fn rest_update(&mut self, t_s: f64) {
        let c = self.config;
        let w = self.rate_rps - self.bias;
        let still_rate = w.norm() < c.rest_rate_rps;
        let Some(f) = self.last_specific_force else {
            self.rest = None;
            self.at_rest = false;
            return;
        };
        let still_f = (f.norm() - c.gravity_mps2).abs() < c.rest_accel_mps2;
        if !(still_rate && still_f) {
            self.rest = None;
            self.at_rest = false;
            return;
        }
        let rest = match self.rest {
            Some(r) if (f - r.accel_at_start).norm() < c.rest_accel_mps2 => r,
            _ => {
                self.rest = Some(RestState {
                    since_s: t_s,
                    accel_at_start: f,
                });
                self.at_rest = false;
                return;
            }
        };
        self.at_rest = t_s - rest.since_s >= c.rest_min_duration_s;
        if !self.at_rest {
            return;
        }
        // Zero-rate update: the gyro reading is the bias plus the white noise of one sample
        // over its own interval, `ARW²/Δt` (so the bias learnt per second of rest does not
        // depend on the gyro's rate), plus a tenth of the rest threshold for the motion the
        // detector cannot see. (Treating that motion as correlated over the detector's window
        // made the bias less certain after rest; on the real BROAD trials that let it drift
        // during the motion that followed, 1.18° against 1.35–1.47° total error on trial 15.)
        let dt = self.last_gyro_dt_s.max(1e-6);
        let unseen = 0.1 * c.rest_rate_rps;
        let r = c.angle_random_walk_rad_per_sqrt_s * c.angle_random_walk_rad_per_sqrt_s / dt
            + unseen * unseen;
        let pht = self.p.fixed_view::<6, 3>(0, 3).into_owned();
        let mut s = self.p.fixed_view::<3, 3>(3, 3).into_owned();
        for i in 0..3 {
            s[(i, i)] += r;
        }
        let Some(s_inv) = s.try_inverse() else {
            return;
        };
        let k = pht * s_inv;
        let dx = k * w;
        self.apply_correction(&dx);
        self.p -= k * pht.transpose();
        if self.consider {
            let bottom = self.pxc.fixed_view::<3, NC>(3, 0).into_owned();
            self.pxc -= k * bottom;
        }
        self.p = (self.p + self.p.transpose()) * 0.5;
        self.counts.rest_updates += 1;
    }

    fn apply_correction(&mut self, dx: &Vector6) {
        let dtheta = Vector3::new(dx[0], dx[1], dx[2]);
        self.q = UnitQuaternion::new_normalize(
            self.q.into_inner() * small_rotation(&dtheta).into_inner(),
        );
        self.bias += Vector3::new(dx[3], dx[4], dx[5]);
    }

    /// A vector update: measured unit vector `b` against the predicted `b_hat`, variance `r`
    /// (rad²) per perpendicular axis, gate `gate` (χ², 2 d.o.f.). `robust`: an innovation
    /// beyond the gate is not rejected but down-weighted, its variance scaled by `nis / gate`
    /// (Huber's weighting), for a measurement whose large errors are sustained, not spikes.
    /// `body_block`: the consider states of this sensor's constant error (its `ψ`), and the
    /// measured unit vector's sensitivity to them (3×12) when it is not the sample's own
    /// (`∂u/∂ψ` at `b̂`: the low-passed accelerometer);
    /// `ned_from_body`: with the reference's consider states (NED), the predicted rotation;
    /// `delay_rate`: the magnetometer's, the body rate less the bias (its delay's consider
    /// state moves the measured vector by `δ·(ω × b̂)`).
    #[allow(clippy::too_many_arguments)] // one update, its measurement and its model
    fn vector_update(
        &mut self,
        b: &Vector3<f64>,
        b_hat: &Vector3<f64>,
        r: f64,
        gate: f64,
        robust: bool,
        body_block: (usize, Option<&SMatrix<f64, 3, 12>>),
        ned_from_body: Option<&Matrix3<f64>>,
        delay_rate: Option<&Vector3<f64>>,
    ) -> Outcome {
        let axis = if b_hat.x.abs() < 0.57 {
            Vector3::x()
        } else if b_hat.y.abs() < 0.57 {
            Vector3::y()
        } else {
            Vector3::z()
        };
        let e1 = b_hat.cross(&axis).normalize();
        let e2 = b_hat.cross(&e1);
        let nu = [e1.dot(b), e2.dot(b)];
        let h = [-e2, e1];
        let pa = self.p.fixed_view::<6, 3>(0, 0);
        let mut g0: Vector6 = pa * h[0];
        let mut g1: Vector6 = pa * h[1];
        let mut p00 = h[0].dot(&g0.fixed_rows::<3>(0));
        let mut s01 = h[0].dot(&g1.fixed_rows::<3>(0));
        let mut p11 = h[1].dot(&g1.fixed_rows::<3>(0));
        // Schmidt: the innovation's sensitivity `hc` to the consider states, the state's and
        // the consider states' covariance with the innovation (`g`, `mc`)
        let mut mc = [VectorC::zeros(); 2];
        if self.consider {
            let mut hc = [VectorC::zeros(); 2];
            let (block, sensitivity) = body_block;
            for (i, e) in [e1, e2].iter().enumerate() {
                let s = match sensitivity {
                    Some(m) => (e.transpose() * m).transpose(),
                    None => consider::sensitivity(e, b_hat),
                };
                hc[i].fixed_rows_mut::<12>(block).copy_from(&s);
                if let Some(rot) = ned_from_body {
                    hc[i].fixed_rows_mut::<3>(C_REF).copy_from(&(rot * e));
                }
                if let Some(w) = delay_rate {
                    hc[i][C_DELAY] = e.dot(&w.cross(b_hat));
                }
            }
            for i in 0..2 {
                mc[i] = top_transpose_times_plus(&self.pxc, &h[i], &self.pcc_times(&hc[i]));
            }
            // `hc` is zero outside this sensor's block and, when they are given, the
            // reference's and the delay's states: the product takes only those columns
            let mut columns = [(block, 12), (C_REF, 0), (C_DELAY, 0)];
            if ned_from_body.is_some() {
                columns[1].1 = 3;
            }
            if delay_rate.is_some() {
                columns[2].1 = 1;
            }
            let t0 = cross_times(&self.pxc, &hc[0], &columns);
            let t1 = cross_times(&self.pxc, &hc[1], &columns);
            g0 += t0;
            g1 += t1;
            // the first three rows of `P_xc hc` are `top · hc`
            let ctop0 = t0.fixed_rows::<3>(0);
            let ctop1 = t1.fixed_rows::<3>(0);
            p00 += h[0].dot(&ctop0) + hc[0].dot(&mc[0]);
            s01 += h[0].dot(&ctop1) + hc[0].dot(&mc[1]);
            p11 += h[1].dot(&ctop1) + hc[1].dot(&mc[1]);
        }
        let mut r = r;
        let mut nis_first = None;
        loop {
            let (s00, s11) = (p00 + r, p11 + r);
            let det = s00 * s11 - s01 * s01;
            if det.is_nan() || det <= 0.0 || !det.is_finite() {
                self.counts.skipped += 1;
                return Outcome::Skipped;
            }
            let (i00, i01, i11) = (s11 / det, -s01 / det, s00 / det);
            let y0 = i00 * nu[0] + i01 * nu[1];
            let y1 = i01 * nu[0] + i11 * nu[1];
            let nis = nu[0] * y0 + nu[1] * y1;
            if nis.is_nan() {
                return Outcome::Rejected { nis };
            }
            if nis > gate && nis_first.is_none() {
                if !robust {
                    return Outcome::Rejected { nis };
                }
                nis_first = Some(nis);
                self.counts.accel_downweighted += 1;
                r *= nis / gate;
                continue;
            }
            let k0 = g0 * i00 + g1 * i01;
            let k1 = g0 * i01 + g1 * i11;
            let dx = g0 * y0 + g1 * y1;
            self.apply_correction(&dx);
            sub_rank2(&mut self.p, (&k0, &g0), (&k1, &g1));
            symmetrise(&mut self.p);
            if self.consider {
                sub_rank2(&mut self.pxc, (&k0, &mc[0]), (&k1, &mc[1]));
            }
            return Outcome::Accepted {
                nis: nis_first.unwrap_or(nis),
            };
        }
    }

    /// A heading update: innovation `nu` (rad) of the rotation about NED down, variance `r`,
    /// sensitivity `h` of the innovation to the body-frame error `δθ` (its component along the
    /// body's down axis `u` is 1; the rest is the tilt's share) and `hc` to the consider states.
    /// The innovation's variance takes the whole of `h`, the gain only its `u` part: a
    /// magnetometer never moves roll or pitch, nor the bias across `u` (Joseph form, valid for
    /// any gain, with the consider states' terms).
    fn heading_update(&mut self, nu: f64, r: f64, h: &Vector3<f64>, hc: &VectorC) -> Outcome {
        let u = self.down_in_body();
        let mut g: Vector6 = self.p.fixed_view::<6, 3>(0, 0) * h;
        let mut s = h.dot(&g.fixed_rows::<3>(0)) + r;
        let mut mc = VectorC::zeros();
        if self.consider {
            mc = top_transpose_times_plus(&self.pxc, h, &self.pcc_times(hc));
            let t = self.pxc * hc;
            g += t;
            // the first three rows of `P_xc hc` are `top · hc`
            s += h.dot(&t.fixed_rows::<3>(0)) + hc.dot(&mc);
        }
        if s.is_nan() || s <= 0.0 || !s.is_finite() {
            self.counts.skipped += 1;
            return Outcome::Skipped;
        }
        let nis = nu * nu / s;
        if nis.is_nan() || nis > self.config.gate_chi2_heading {
            return Outcome::Rejected { nis };
        }
        let ka = u * (u.dot(&g.fixed_rows::<3>(0)) / s);
        let kb = u * (u.dot(&g.fixed_rows::<3>(3)) / s);
        let kr = Vector6::new(ka.x, ka.y, ka.z, kb.x, kb.y, kb.z);
        self.apply_correction(&(kr * nu));
        let kg = kr * g.transpose();
        self.p += -kg - kg.transpose() + kr * kr.transpose() * s;
        symmetrise(&mut self.p);
        if self.consider {
            sub_rank1(&mut self.pxc, &kr, &mc);
        }
        Outcome::Accepted { nis }
    }

    /// The NED down axis in the body frame, `R(q̂)ᵀ e_down` (the third row of `R(q̂)`).
    fn down_in_body(&self) -> Vector3<f64> {
        let q = self.q.quaternion();
        let (w, x, y, z) = (q.w, q.i, q.j, q.k);
        Vector3::new(
            2.0 * (x * z - w * y),
            2.0 * (y * z + w * x),
            1.0 - 2.0 * (x * x + y * y),
        )
    }

    fn correlation_scale(last: Option<f64>, t_s: f64, tau_s: f64) -> f64 {
        match last {
            Some(t0) if t_s > t0 => (tau_s / (t_s - t0)).max(1.0),
            _ => 1.0,
        }
    }

    /// The σ (m/s² per horizontal axis) of what is left of the vehicle's own acceleration in
    /// the specific forces given from now on, after the caller removed its estimate (e.g. from
    /// GPS velocity: `adsim_core::motion`): `f − R(q̂)ᵀ a_n` in place of `f`. It is low-passed
    /// with the specific force and added to the accelerometer update's variance as a tilt
    /// `σ/g`. 0 (the default): nothing was removed, the filter as it was. Not finite or
    /// negative: taken as 0.
    pub fn set_accel_reference_sigma(&mut self, sigma_mps2: f64) {
        self.accel_reference_sigma_mps2 = if sigma_mps2.is_finite() && sigma_mps2 > 0.0 {
            sigma_mps2
        } else {
            0.0
        };
    }

    /// An accelerometer sample: specific force (m/s², body; reads g upwards at rest, i.e.
    /// `(0, 0, −g)` in NED).
    pub fn update_accel(
        &mut self,
        t_s: f64,
        specific_force_mps2: Vector3<f64>,
    ) -> Result<Outcome, FilterError> {
        self.accel_update(t_s, specific_force_mps2, None)
    }

    /// [`Mekf::update_accel`]; `gravity`: the sample's specific force already low-passed
    /// (offline, both ways: [`zero_phase_gravity`]), used instead of the filter's causal
    /// low-pass. The raw sample still initialises the filter and feeds the rest detector.
    fn accel_update(
        &mut self,
        t_s: f64,
        specific_force_mps2: Vector3<f64>,
        gravity: Option<Vector3<f64>>,
    ) -> Result<Outcome, FilterError> {
        let gravity = gravity.filter(|g| finite(g) && g.norm() > 0.0);
        if !t_s.is_finite() || !finite(&specific_force_mps2) {
            return Err(FilterError::NonFiniteInput {
                sensor: Sensor::Accel,
            });
        }
        let c = self.config;
        let n = specific_force_mps2.norm();
        self.last_specific_force = Some(specific_force_mps2);
        if n == 0.0 {
            self.counts.skipped += 1;
            return Ok(Outcome::Skipped);
        }
        if !self.initialised {
            if ((n - c.gravity_mps2) / c.gravity_mps2).abs() > INIT_ACCEL_TOLERANCE {
                return Ok(Outcome::Pending);
            }
            self.pending_accel = Some((t_s, specific_force_mps2));
            return Ok(self.try_initialise());
        }
        if let Some(o) = self.schedule(t_s, Sensor::Accel, specific_force_mps2, gravity)? {
            return Ok(o);
        }
        let tau = c.accel_lowpass_time_constant_s;
        let reference_sigma = self.accel_reference_sigma_mps2;
        // the sensitivity of the low-passed specific force to the accelerometer's constant
        // error (body, m/s² per unit of ψ), when the low-pass is the causal one
        let mut lowpassed_sensitivity = None;
        let (f, reference_sigma) = if let (Some(g), true) = (gravity, tau > 0.0) {
            (g, reference_sigma)
        } else if tau > 0.0 {
            let f_inertial = self.inertial_from_body * specific_force_mps2;
            let dt = self.accel_lowpass_t_s.map_or(0.0, |t0| (t_s - t0).max(0.0));
            self.accel_lowpass_t_s = Some(t_s);
            let lp = self.accel_lowpass.update(f_inertial, dt);
            if self.consider && self.accel_consider {
                // A constant error of the sensor is constant in the body, not in the frame the
                // force is low-passed in: while the body turns, the low-pass averages it over
                // the orientations of the last τ and hands back less of it, turned by part of
                // the turn, for seconds after the turn. The error of each sample,
                // `|f| ∂u/∂ψ`, goes through the same (linear) low-pass as the force, so the
                // update's sensitivity to ψ is that of the vector it uses.
                //
                // In the body the columns are `|f| e_k` (k < 3) and `f_j e_i` (column
                // 3 + 3i + j, `|f| u_j e_i`); turned into the inertial frame by `R`, they are
                // `|f| R e_k` and `f_j R e_i`: scaled columns of `R`, low-passed as they are
                // and turned back once.
                let rot = self.inertial_from_body.to_rotation_matrix().into_inner();
                let mut cols = SMatrix::<f64, 3, 12>::zeros();
                for i in 0..3 {
                    let ri = rot.column(i);
                    cols.set_column(i, &(ri * n));
                    for j in 0..3 {
                        cols.set_column(3 + 3 * i + j, &(ri * specific_force_mps2[j]));
                    }
                }
                let lowpassed = self.accel_consider_lowpass.update(cols, dt);
                lowpassed_sensitivity = Some(rot.transpose() * lowpassed);
            }
            // the error left of the acceleration removed is correlated over seconds: its σ
            // after the low-pass is at most the low-pass of its σ
            let sigma = self
                .accel_reference_lowpass
                .update(Vector3::new(reference_sigma, 0.0, 0.0), dt)
                .x;
            (self.inertial_from_body.inverse() * lp, sigma.max(0.0))
        } else {
            (specific_force_mps2, reference_sigma)
        };
        let reference_tilt = reference_sigma / c.gravity_mps2;
        let n_used = f.norm();
        if n_used == 0.0 {
            self.counts.skipped += 1;
            return Ok(Outcome::Skipped);
        }
        let b = f / n_used;
        let b_hat = -self.down_in_body();
        // per unit vector: the error of `f / |f|` is the perpendicular part of `δf / |f|`
        let lowpassed_sensitivity = lowpassed_sensitivity.map(|s| s / n_used);
        let w = self.rate_rps - self.bias;
        let dev = 2.0 * (n_used - c.gravity_mps2) / c.gravity_mps2;
        // the centripetal acceleration of a sensor off the rotation axis is a linear
        // acceleration like any other: the low-pass in the inertial frame removes it, the raw
        // sample carries it
        let centripetal = if tau > 0.0 {
            0.0
        } else {
            w.norm_squared() * c.lever_arm_m / c.gravity_mps2
        };
        let r = (c.accel_sigma_rad * c.accel_sigma_rad
            + dev * dev
            + centripetal * centripetal
            + reference_tilt * reference_tilt)
            * Self::correlation_scale(
                self.last_accel_t_s,
                t_s,
                c.accel_correlation_time_s.max(tau),
            );
        self.last_accel_t_s = Some(t_s);
        // the low-passed vector's large errors are sustained accelerations, not spikes:
        // down-weighted (a rejection would hold the attitude on the gyro alone for as long)
        let outcome = self.vector_update(
            &b,
            &b_hat,
            r,
            c.gate_chi2_vector,
            tau > 0.0,
            (C_ACCEL, lowpassed_sensitivity.as_ref()),
            None,
            None,
        );
        if outcome.is_rejected() {
            self.counts.accel_rejected += 1;
            let plausible = ((n - c.gravity_mps2) / c.gravity_mps2).abs() < 0.1;
            if plausible {
                let since = *self.accel_rejected_since.get_or_insert(t_s);
                if t_s - since > c.max_accel_rejection_s {
                    self.lose_attitude(t_s, Reinit::Divergence);
                    return Ok(Outcome::Diverged);
                }
            }
        } else if let Outcome::Accepted { .. } = outcome {
            self.counts.accel_accepted += 1;
            self.accel_rejected_since = None;
        }
        Ok(outcome)
    }

    /// A magnetometer sample (body frame, the reference's unit; any unit without a reference).
    pub fn update_mag(&mut self, t_s: f64, field: Vector3<f64>) -> Result<Outcome, FilterError> {
        if !t_s.is_finite() || !finite(&field) {
            return Err(FilterError::NonFiniteInput {
                sensor: Sensor::Mag,
            });
        }
        let c = self.config;
        let n = field.norm();
        if n == 0.0 {
            self.counts.skipped += 1;
            return Ok(Outcome::Skipped);
        }
        if !self.initialised {
            self.pending_mag = Some((t_s, field));
            return Ok(self.try_initialise());
        }
        if let Some(o) = self.schedule(t_s, Sensor::Mag, field, None)? {
            return Ok(o);
        }
        let rot = self.q.to_rotation_matrix().into_inner();
        let m_ned = rot * field;
        let horizontal = float::hypot(m_ned.x, m_ned.y);
        if horizontal < MIN_HORIZONTAL_FRACTION * n {
            self.counts.skipped += 1;
            return Ok(Outcome::Skipped);
        }
        let dip = float::atan2(m_ned.z, horizontal);
        let (norm_ref, dip_ref, azimuth_ref) = match self.mag_reference_angles {
            Some(angles) => angles,
            None => (self.mag_norm_est, self.mag_dip_est_rad, 0.0),
        };
        let dn = (n / norm_ref - 1.0) / c.mag_norm_tolerance;
        let dd = (dip - dip_ref) / c.mag_dip_tolerance_rad;
        let corr = Self::correlation_scale(self.last_mag_t_s, t_s, c.mag_correlation_time_s);
        // the orientation-dependent part of the error repeats while the body holds still (see
        // `FilterConfig::mag_orientation_sigma_rad`): correlated over the time it takes to turn
        let mut var = c.mag_sigma_rad * c.mag_sigma_rad * corr;
        // a calibration's error carried as consider states is that orientation-dependent part
        let modelled = self.consider && self.constant.mag.iter().any(|&x| x != 0.0);
        let so = if modelled {
            0.0
        } else {
            c.mag_orientation_sigma_rad
        };
        if so > 0.0 {
            let turning = (self.rate_rps - self.bias).norm();
            let cap = c.mag_correlation_max_s;
            let tau_turn = if turning * cap > c.mag_correlation_angle_rad {
                c.mag_correlation_angle_rad / turning
            } else {
                cap
            };
            var += so * so * Self::correlation_scale(self.last_mag_t_s, t_s, tau_turn);
        }
        self.last_mag_t_s = Some(t_s);
        // the sample's time jitters (a serial read's latency): white, along ω × m̂
        let jitter = c.mag_timing_jitter_s * (self.rate_rps - self.bias).cross(&field).norm() / n;
        var += jitter * jitter;
        let inflation = 1.0 + dn * dn + dd * dd;
        let var = var * inflation * inflation;
        let outcome = if dn.abs() > 1.0 || (self.mag_reference.is_none() && dd.abs() > 1.0) {
            Outcome::Disturbed
        } else if let (Some(r), true) = (self.mag_reference, dd.abs() <= 1.0) {
            let b = field / n;
            let b_hat = rot.transpose() * (r / norm_ref);
            self.vector_update(
                &b,
                &b_hat,
                var,
                c.gate_chi2_vector,
                false,
                (C_MAG, None),
                Some(&rot),
                Some(&(self.rate_rps - self.bias)),
            )
        } else {
            let cos_dip = horizontal / n;
            let nu = wrap_pi(azimuth_ref - float::atan2(m_ned.y, m_ned.x));
            // the azimuth of the horizontal projection depends on the tilt as well: a tilt error
            // about the field's horizontal direction turns it by tan(dip) times that error
            let h2 = horizontal * horizontal;
            let h_ned = Vector3::new(-m_ned.z * m_ned.x / h2, -m_ned.z * m_ned.y / h2, 1.0);
            let h_body = rot.transpose() * h_ned;
            // the consider states: the azimuth's gradient (−y, x, 0)/(x² + y²) of the measured
            // field in NED (a constant error of the unit vector moves the field by |m| times
            // it) and of the reference
            let mut hc = VectorC::zeros();
            if self.consider {
                let a = Vector3::new(-m_ned.y, m_ned.x, 0.0) / h2;
                let w = rot.transpose() * a * (-n);
                hc.fixed_rows_mut::<12>(C_MAG)
                    .copy_from(&consider::sensitivity(&w, &(field / n)));
                // the delay moves the unit vector by δ·(ω × m̂)
                hc[C_DELAY] = w.dot(&(self.rate_rps - self.bias).cross(&(field / n)));
                if let Some(r) = self.mag_reference {
                    let rh2 = r.x * r.x + r.y * r.y;
                    if rh2 > 0.0 {
                        let ar = Vector3::new(-r.y, r.x, 0.0) * (norm_ref / rh2);
                        hc.fixed_rows_mut::<3>(C_REF).copy_from(&(-ar));
                    }
                }
            }
            self.heading_update(nu, var / (cos_dip * cos_dip), &h_body, &hc)
        };
        match outcome {
            Outcome::Accepted { .. } => {
                self.counts.mag_accepted += 1;
                self.mag_rejected_since = None;
                if self.mag_reference.is_none() {
                    let a = (corr.recip() * c.mag_correlation_time_s
                        / c.mag_reference_time_constant_s)
                        .min(1.0);
                    self.mag_norm_est += a * (n - self.mag_norm_est);
                    self.mag_dip_est_rad += a * (dip - self.mag_dip_est_rad);
                }
            }
            o if o.is_rejected() => {
                self.counts.mag_rejected += 1;
                let since = *self.mag_rejected_since.get_or_insert(t_s);
                if t_s - since > c.max_mag_rejection_s {
                    self.reset_heading(n, dip);
                }
            }
            _ => {}
        }
        Ok(outcome)
    }

    /// After a long rejection the field has changed for good: accept it again.
    fn reset_heading(&mut self, norm: f64, dip: f64) {
        let u = self
            .q
            .to_rotation_matrix()
            .into_inner()
            .transpose()
            .column(2)
            .into_owned();
        let add = u * u.transpose() * (NO_MAG_HEADING_SIGMA_RAD * NO_MAG_HEADING_SIGMA_RAD);
        let mut a = self.p.fixed_view::<3, 3>(0, 0).into_owned();
        a += add;
        self.p.fixed_view_mut::<3, 3>(0, 0).copy_from(&a);
        if self.mag_reference.is_none() {
            self.mag_norm_est = norm;
            self.mag_dip_est_rad = dip;
        }
        self.mag_rejected_since = None;
        self.counts.mag_resets += 1;
    }

    fn try_initialise(&mut self) -> Outcome {
        let (Some((ta, f)), Some((tm, m))) = (self.pending_accel, self.pending_mag) else {
            return Outcome::Pending;
        };
        if (ta - tm).abs() > INIT_PAIR_S {
            return Outcome::Pending;
        }
        let c = self.config;
        let fb = f.normalize();
        let mb = m.normalize();
        let reference = match self.mag_reference {
            Some(r) => r,
            None => {
                let sin_dip = (-fb.dot(&mb)).clamp(-1.0, 1.0);
                let cos_dip = float::sqrt(1.0 - sin_dip * sin_dip);
                Vector3::new(cos_dip, 0.0, sin_dip)
            }
        };
        // the first attitude carries the constant errors too (taken as independent of the
        // consider states: conservative, and forgotten as the updates build the correlation)
        let accel_sigma = float::sqrt(
            c.accel_sigma_rad * c.accel_sigma_rad + self.perpendicular_consider(C_ACCEL, &fb),
        );
        // the delay's error δ·(ω × m̂) at the rate of the moment, as a mean per perpendicular
        // axis
        let turn = (self.rate_rps - self.bias).cross(&mb).norm();
        let delay = c.mag_delay_sigma_s * turn;
        let jitter = c.mag_timing_jitter_s * turn;
        let mag_sigma = float::sqrt(
            c.mag_sigma_rad * c.mag_sigma_rad
                + self.perpendicular_consider(C_MAG, &mb)
                + self.perpendicular_consider(C_REF, &reference.normalize())
                + (delay * delay + jitter * jitter) / 2.0,
        );
        let obs = [
            Observation::optimal(fb, Vector3::new(0.0, 0.0, -1.0), accel_sigma),
            Observation::optimal(mb, reference, mag_sigma),
        ];
        let Ok(sol) = quest(&obs) else {
            return Outcome::Pending;
        };
        self.start(ta.max(tm), sol.ned_from_body, sol.covariance_rad2);
        let m_ned = self.q * m;
        let h = float::hypot(m_ned.x, m_ned.y);
        self.mag_norm_est = m.norm();
        self.mag_dip_est_rad = float::atan2(m_ned.z, h);
        Outcome::Initialised
    }

    fn initialise_tilt_only(&mut self, t_s: f64, f: Vector3<f64>) {
        let pitch = float::atan2(f.x, float::hypot(f.y, f.z));
        let roll = float::atan2(-f.y, -f.z);
        let q = quaternion_from_euler(&Euler {
            roll_rad: roll,
            pitch_rad: pitch,
            heading_rad: 0.0,
        });
        let u = q
            .to_rotation_matrix()
            .into_inner()
            .transpose()
            .column(2)
            .into_owned();
        let s2 = self.config.accel_sigma_rad * self.config.accel_sigma_rad
            + self.perpendicular_consider(C_ACCEL, &f.normalize());
        let cov = Matrix3::identity() * s2
            + u * u.transpose() * (NO_MAG_HEADING_SIGMA_RAD * NO_MAG_HEADING_SIGMA_RAD);
        self.start(t_s, q, cov);
    }

    /// The mean variance (rad²) per axis perpendicular to the unit vector `u` that a
    /// consider block makes.
    fn perpendicular_consider(&self, block: usize, u: &Vector3<f64>) -> f64 {
        let m = match block {
            C_ACCEL => ConstantErrors::unit_vector_covariance(&self.constant.accel, u),
            C_MAG => ConstantErrors::unit_vector_covariance(&self.constant.mag, u),
            _ => self.constant.mag_reference,
        };
        ((m.trace() - u.dot(&(m * u))) / 2.0).max(0.0)
    }

    fn start(&mut self, t_s: f64, q: UnitQuaternion<f64>, attitude_cov: Matrix3<f64>) {
        self.q = q;
        self.inertial_from_body = UnitQuaternion::identity();
        self.accel_lowpass.reset();
        self.accel_consider_lowpass.reset();
        self.accel_reference_lowpass.reset();
        self.accel_lowpass_t_s = None;
        let bias_block = self.p.fixed_view::<3, 3>(3, 3).into_owned();
        self.p = Matrix6::zeros();
        self.p.fixed_view_mut::<3, 3>(0, 0).copy_from(&attitude_cov);
        self.p.fixed_view_mut::<3, 3>(3, 3).copy_from(&bias_block);
        self.pxc = CrossCov::zeros();
        self.initialised = true;
        self.pending_accel = None;
        self.pending_mag = None;
        self.last_accel_t_s = Some(t_s);
        self.last_mag_t_s = Some(t_s);
        self.counts.initialisations += 1;
        if self.t_s.is_none_or(|t| t < t_s) {
            self.t_s = Some(t_s);
        }
    }

    /// One row of a recording, for the filter alone: as [`Mekf::step`] (the same estimates,
    /// counts and errors) without the smoother's record; the estimate is [`Mekf::state`].
    pub fn advance(
        &mut self,
        t_s: f64,
        gyro_rps: Option<Vector3<f64>>,
        specific_force_mps2: Option<Vector3<f64>>,
        mag: Option<Vector3<f64>>,
    ) -> Result<StepFlags, FilterError> {
        if !t_s.is_finite() {
            return Err(FilterError::NonFiniteInput {
                sensor: Sensor::Gyro,
            });
        }
        if self.gyro_row(t_s, gyro_rps)? {
            self.rest_update(t_s);
        }
        self.vector_rows(t_s, specific_force_mps2, None, mag)
    }

    /// The gyro sample of a row (non-finite: skipped); `true` if it propagated.
    fn gyro_row(&mut self, t_s: f64, gyro_rps: Option<Vector3<f64>>) -> Result<bool, FilterError> {
        match gyro_rps.filter(finite) {
            Some(w) => self.propagate_only(t_s, w),
            None => {
                if gyro_rps.is_some() {
                    self.counts.skipped += 1;
                }
                Ok(false)
            }
        }
    }

    /// The accelerometer and magnetometer samples of a row (non-finite: skipped).
    fn vector_rows(
        &mut self,
        t_s: f64,
        specific_force_mps2: Option<Vector3<f64>>,
        gravity: Option<Vector3<f64>>,
        mag: Option<Vector3<f64>>,
    ) -> Result<StepFlags, FilterError> {
        let mut flags = StepFlags::default();
        if let Some(f) = specific_force_mps2 {
            match self.accel_update(t_s, f, gravity) {
                Ok(o) => flags.rejected_accel = o.is_rejected(),
                Err(FilterError::NonFiniteInput { .. }) => self.counts.skipped += 1,
                Err(e) => return Err(e),
            }
        }
        if let Some(m) = mag {
            match self.update_mag(t_s, m) {
                Ok(o) => flags.rejected_mag = o.is_rejected(),
                Err(FilterError::NonFiniteInput { .. }) => self.counts.skipped += 1,
                Err(e) => return Err(e),
            }
        }
        Ok(flags)
    }

    /// One row of a recording: the gyro, accelerometer and magnetometer samples at `t_s`
    /// (`None` or any non-finite component: no sample of that sensor). Propagates, applies the
    /// updates, and returns the record the smoother needs. Non-finite samples are counted as
    /// skipped, never an error; a time before the filter's is an error.
    pub fn step(
        &mut self,
        t_s: f64,
        gyro_rps: Option<Vector3<f64>>,
        specific_force_mps2: Option<Vector3<f64>>,
        mag: Option<Vector3<f64>>,
    ) -> Result<StepRecord, FilterError> {
        self.step_with_gravity(t_s, gyro_rps, specific_force_mps2, None, mag)
    }

    /// [`Mekf::step`] for a filter whose records no smoother will read: the same estimates,
    /// counts and errors, without the smoother's bookkeeping (no transition accumulated, no
    /// prior kept). The record's posterior fields (time, attitude, bias, covariance,
    /// `initialised`, the rejections) are [`Mekf::step`]'s; its prior is the posterior, its
    /// transition the identity and it is not `linked`, so [`smooth`] leaves it filtered.
    pub fn step_unrecorded(
        &mut self,
        t_s: f64,
        gyro_rps: Option<Vector3<f64>>,
        specific_force_mps2: Option<Vector3<f64>>,
        mag: Option<Vector3<f64>>,
    ) -> Result<StepRecord, FilterError> {
        // A `step` before this one asked for the transition; nothing reads it now.
        self.transition_wanted = false;
        let StepFlags {
            rejected_accel,
            rejected_mag,
        } = self.advance(t_s, gyro_rps, specific_force_mps2, mag)?;
        Ok(StepRecord::posterior(
            t_s,
            self.state(),
            rejected_accel,
            rejected_mag,
        ))
    }

    /// [`Mekf::step`] for a smoother's second pass: `gravity` is the row's specific force
    /// low-passed forwards and backwards over the whole run ([`zero_phase_gravity`]), used for
    /// the gravity update instead of the filter's causal low-pass (which lags by about its time
    /// constant, so that a forward pass sees the linear accelerations of the last seconds only
    /// from one side). The raw `specific_force_mps2` still initialises the filter and feeds the
    /// rest detector. `None` (or non-finite): the causal low-pass, as [`Mekf::step`].
    pub fn step_with_gravity(
        &mut self,
        t_s: f64,
        gyro_rps: Option<Vector3<f64>>,
        specific_force_mps2: Option<Vector3<f64>>,
        gravity: Option<Vector3<f64>>,
        mag: Option<Vector3<f64>>,
    ) -> Result<StepRecord, FilterError> {
        if !t_s.is_finite() {
            return Err(FilterError::NonFiniteInput {
                sensor: Sensor::Gyro,
            });
        }
        let was_initialised = self.initialised;
        self.reset_transition();
        let propagated = self.gyro_row(t_s, gyro_rps)?;
        // the prior is the pure propagation: the rest update is a measurement, after it
        let prior = self.state();
        let linked = was_initialised && self.initialised;
        let transition = self.transition();
        if propagated {
            self.rest_update(t_s);
        }
        let StepFlags {
            rejected_accel,
            rejected_mag,
        } = self.vector_rows(t_s, specific_force_mps2, gravity, mag)?;
        let post = self.state();
        Ok(StepRecord::new(
            t_s,
            post,
            prior,
            transition,
            linked && self.initialised,
            rejected_accel,
            rejected_mag,
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng, rngs::StdRng};

    fn random<const R: usize, const C: usize>(rng: &mut StdRng) -> SMatrix<f64, R, C> {
        SMatrix::from_fn(|_, _| rng.random_range(-1.0..1.0) * 10f64.powi(rng.random_range(-6..3)))
    }

    #[test]
    fn the_in_place_forms_are_the_expressions_value_for_value() {
        let mut rng = StdRng::seed_from_u64(14);
        for _ in 0..200 {
            let (k0, k1): (Vector6, Vector6) = (random(&mut rng), random(&mut rng));
            let (g0, g1): (Vector6, Vector6) = (random(&mut rng), random(&mut rng));
            let (m0, m1): (VectorC, VectorC) = (random(&mut rng), random(&mut rng));
            let p: Matrix6 = random(&mut rng);
            let pxc: CrossCov = random(&mut rng);
            let mut a = p;
            sub_rank2(&mut a, (&k0, &g0), (&k1, &g1));
            assert_eq!(a, p - (k0 * g0.transpose() + k1 * g1.transpose()));
            let mut a = pxc;
            sub_rank2(&mut a, (&k0, &m0), (&k1, &m1));
            assert_eq!(a, pxc - (k0 * m0.transpose() + k1 * m1.transpose()));
            let mut a = pxc;
            sub_rank1(&mut a, &k0, &m0);
            assert_eq!(a, pxc - k0 * m0.transpose());
            let mut a = p;
            symmetrise(&mut a);
            assert_eq!(a, (p + p.transpose()) * 0.5);
            let h: Vector3<f64> = random(&mut rng);
            let top = pxc.fixed_view::<3, NC>(0, 0);
            assert_eq!(
                top_transpose_times_plus(&pxc, &h, &m0),
                top.transpose() * h + m0
            );
            // a sensitivity zero outside a block, the reference's and the delay's states
            let mut v = VectorC::zeros();
            let block = if rng.random_bool(0.5) { C_ACCEL } else { C_MAG };
            let columns = [(block, 12), (C_REF, 3), (C_DELAY, 1)];
            for &(start, len) in &columns {
                v.rows_mut(start, len).copy_from(&m1.rows(start, len));
            }
            let n = rng.random_range(1..=3);
            assert_eq!(cross_times(&pxc, &v, &columns[..n]), {
                for &(start, len) in &columns[n..] {
                    v.rows_mut(start, len).fill(0.0);
                }
                pxc * v
            });
        }
    }
}
