//! Rauch–Tung–Striebel smoothing over the MEKF's records, in place, in the error state.
//!
//! For each step `k` (backwards), with the filtered `x̂ₖ, Pₖ`, the next step's prior `x̂⁻ₖ₊₁,
//! P⁻ₖ₊₁` and the transition `Φ` between them, and the next step's smoothed `x̂ˢₖ₊₁, Pˢₖ₊₁`:
//!
//! - `δxₖ₊₁ = (δθ(q̂ˢₖ₊₁ vs q̂⁻ₖ₊₁), b̂ˢₖ₊₁ − b̂⁻ₖ₊₁)`, the smoothed state as an error of the prior;
//! - `C = Pₖ Φᵀ (P⁻ₖ₊₁)⁻¹`, `δxₖ = C δxₖ₊₁`, `q̂ˢₖ = q̂ₖ ⊗ δq(δθₖ)`, `b̂ˢₖ = b̂ₖ + δbₖ`;
//! - `Pˢₖ = Pₖ + C (Pˢₖ₊₁ − P⁻ₖ₊₁) Cᵀ`.
//!
//! Records after a re-initialisation are not linked to the one before: the pass restarts there.
//! The caller owns the records (no allocation here).
//!
//! # A second pass
//!
//! A filter sees the run from one side only, and two of its inputs suffer from that in ways a
//! smoother over the same filter cannot undo; with the first pass's smoothed attitude and bias,
//! a second pass over the same samples removes both:
//!
//! - **The magnetometer's delay behind the gyro** ([`estimate_mag_delay`], [`undelay_mag`]):
//!   a sensor's internal filter, its sampling instant or its serial frame (an HMR2300 ASCII
//!   frame takes 14.6 ms at 19 200 baud, an IMU400 packet 4.7 ms at 38 400) make its sample an
//!   older field than the gyro's rate. While the body turns at `ω` a delay `δ` turns the
//!   measured field by `δ·ω` (2° at 200 °/s and 10 ms), an error that changes sign with the
//!   rotation and that no noise model averages. In the earth frame it is the field's residual
//!   along `R (ω × m̂)`, so `δ` is its least-squares slope; the second pass rotates each sample
//!   forwards by `δ·ω` (the body's rotation over the delay).
//! - **The gravity low-pass** ([`zero_phase_gravity`]): the filter's specific force is
//!   low-passed causally in an almost-inertial frame, so it lags by about the time constant and
//!   each estimate sees the accelerations of the last seconds only. Offline the same low-pass
//!   runs forwards and backwards (zero phase, as VQF's offline mode does) in the gyro-only
//!   strapdown frame of the smoothed bias, whose drift is slow, and the second pass uses that
//!   gravity direction ([`super::Mekf::step_with_gravity`]).

use super::lowpass::Lowpass2;
use super::{ConstantErrors, FilterConfig, FilterError, FilterState, Matrix6, Mekf};
use crate::attitude::{attitude_error_rad, canonical, error_quaternion};
use crate::math::{UnitQuaternion, Vector3};

/// Gyro scale-factor σ of the second pass when the configuration has none: the residual
/// scale-factor and axis-misalignment error of a calibrated MEMS gyro, 0.1 %, as a
/// rate-proportional process noise ([`FilterConfig::scale_factor_sigma`]). The forward filter
/// leaves it at 0: without the magnetometer's delay removed, the field's error during a fast
/// turn is itself proportional to the rate, and a gyro trusted less there follows it (on the
/// real BROAD trials, see notes). With the delay removed, the second pass can let the field
/// correct what the gyro's scale error does during fast turns.
pub const SECOND_PASS_SCALE_FACTOR_SIGMA: f64 = 0.001;

/// A magnetometer delay beyond this (s) is not a delay the first-order model describes (nor a
/// plausible one): [`estimate_mag_delay`] reports none.
pub const MAX_MAG_DELAY_S: f64 = 0.1;

/// Samples whose field direction (NED, smoothed attitude) departs from the run's mean by more
/// than this (rad) are disturbed and left out of the delay's fit.
const DELAY_FIT_GATE_RAD: f64 = 0.2;

/// Length (s) of the blocks over which the delay fit's residuals are taken as correlated (the
/// field's and the attitude's errors last about that long): its standard error is the blocks'.
const DELAY_BLOCK_S: f64 = 1.0;

/// A delay is removed only when it is this many of its standard errors from zero: where the
/// body hardly turns, other errors that follow the rotation (a tilt from a cornering car's
/// centripetal acceleration, an uncalibrated accelerometer) dominate the fit.
pub const MAG_DELAY_MIN_SIGMAS: f64 = 3.0;

/// One row of a recording, as [`Mekf::step`] takes it (`None`: no sample of that sensor).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Row {
    /// Time (s).
    pub t_s: f64,
    /// Gyro rate (rad/s, body).
    pub gyro_rps: Option<Vector3<f64>>,
    /// Specific force (m/s², body).
    pub specific_force_mps2: Option<Vector3<f64>>,
    /// Magnetic field (body, the filter's unit).
    pub mag: Option<Vector3<f64>>,
    /// σ of the vehicle's acceleration removed from `specific_force_mps2` (m/s², per
    /// horizontal axis; [`super::Mekf::set_accel_reference_sigma`]); 0: none removed.
    pub accel_reference_sigma_mps2: f64,
}

/// What [`second_pass`] did.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SecondPass {
    /// The magnetometer's delay removed, if one was found (and is more than
    /// [`MAG_DELAY_MIN_SIGMAS`] of its standard errors from zero).
    pub mag_delay: Option<MagDelay>,
    /// Rows whose gravity update used the zero-phase low-pass.
    pub gravity_rows: usize,
    /// The configuration of the second pass (the first's, with its scale-factor σ).
    pub config: FilterConfig,
}

/// The magnetometer's delay behind the gyro, estimated from a smoothed run
/// ([`estimate_mag_delay`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MagDelay {
    /// The delay (s): a sample is the field of this long before its time stamp.
    pub delay_s: f64,
    /// Its standard error (s), with the residuals correlated within 1 s blocks.
    pub sigma_s: f64,
    /// Samples used.
    pub samples: usize,
}

/// One step of a recorded filter run: the filtered estimate (after [`smooth`], the smoothed
/// one), and what the smoother needs to link it to the previous step.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StepRecord {
    /// Time (s).
    pub t_s: f64,
    /// Whether the filter had an attitude after this step (the fields below are meaningful).
    pub initialised: bool,
    /// Attitude `ned_from_body`.
    pub ned_from_body: UnitQuaternion<f64>,
    /// Gyro bias (rad/s).
    pub gyro_bias_rps: Vector3<f64>,
    /// Covariance of `(δθ, δb)`.
    pub covariance: Matrix6,
    /// The prior of this step: the previous estimate propagated to `t_s`, before its updates.
    pub prior_ned_from_body: UnitQuaternion<f64>,
    /// Bias of the prior.
    pub prior_gyro_bias_rps: Vector3<f64>,
    /// Covariance of the prior.
    pub prior_covariance: Matrix6,
    /// Error-state transition from the previous step to this step's prior.
    pub transition: Matrix6,
    /// The previous step's estimate propagates into this one's prior.
    pub linked: bool,
    /// The accelerometer sample of this step was rejected.
    pub rejected_accel: bool,
    /// The magnetometer sample of this step was rejected.
    pub rejected_mag: bool,
}

impl StepRecord {
    pub(super) fn new(
        t_s: f64,
        post: Option<FilterState>,
        prior: Option<FilterState>,
        transition: Matrix6,
        linked: bool,
        rejected_accel: bool,
        rejected_mag: bool,
    ) -> Self {
        let none = FilterState {
            t_s,
            ned_from_body: UnitQuaternion::identity(),
            gyro_bias_rps: Vector3::zeros(),
            covariance: Matrix6::zeros(),
        };
        let p = post.unwrap_or(none);
        let pr = prior.unwrap_or(p);
        Self {
            t_s,
            initialised: post.is_some(),
            ned_from_body: p.ned_from_body,
            gyro_bias_rps: p.gyro_bias_rps,
            covariance: p.covariance,
            prior_ned_from_body: pr.ned_from_body,
            prior_gyro_bias_rps: pr.gyro_bias_rps,
            prior_covariance: pr.covariance,
            transition,
            linked: linked && prior.is_some() && post.is_some(),
            rejected_accel,
            rejected_mag,
        }
    }
}

impl StepRecord {
    /// [`StepRecord::new`] without a prior or a transition (what `Mekf::step_unrecorded`
    /// returns): the prior is the posterior, the transition the identity, not linked. Built
    /// field by field, without the intermediate states `new` copies through.
    pub(super) fn posterior(
        t_s: f64,
        post: Option<FilterState>,
        rejected_accel: bool,
        rejected_mag: bool,
    ) -> Self {
        let (initialised, q, b, p) = match post {
            Some(s) => (true, s.ned_from_body, s.gyro_bias_rps, s.covariance),
            None => (
                false,
                UnitQuaternion::identity(),
                Vector3::zeros(),
                Matrix6::zeros(),
            ),
        };
        Self {
            t_s,
            initialised,
            ned_from_body: q,
            gyro_bias_rps: b,
            covariance: p,
            prior_ned_from_body: q,
            prior_gyro_bias_rps: b,
            prior_covariance: p,
            transition: Matrix6::identity(),
            linked: false,
            rejected_accel,
            rejected_mag,
        }
    }
}

/// Smooths a recorded run in place (see the module documentation). Steps whose prior
/// covariance cannot be inverted are left filtered (and the pass restarts there). Returns the
/// number of steps smoothed.
pub fn smooth(records: &mut [StepRecord]) -> usize {
    let mut smoothed = 0;
    for k in (0..records.len().saturating_sub(1)).rev() {
        let next = records[k + 1];
        let cur = records[k];
        if !next.linked || !cur.initialised || !next.initialised {
            continue;
        }
        let Some(p_prior_inv) = next.prior_covariance.cholesky().map(|c| c.inverse()) else {
            continue;
        };
        let gain = cur.covariance * next.transition.transpose() * p_prior_inv;
        let dtheta = attitude_error_rad(&next.ned_from_body, &next.prior_ned_from_body);
        let db = next.gyro_bias_rps - next.prior_gyro_bias_rps;
        let dx_next =
            nalgebra::SVector::<f64, 6>::new(dtheta.x, dtheta.y, dtheta.z, db.x, db.y, db.z);
        let dx = gain * dx_next;
        let r = &mut records[k];
        r.ned_from_body = canonical(UnitQuaternion::new_normalize(
            cur.ned_from_body.into_inner()
                * error_quaternion(&Vector3::new(dx[0], dx[1], dx[2])).into_inner(),
        ));
        r.gyro_bias_rps = cur.gyro_bias_rps + Vector3::new(dx[3], dx[4], dx[5]);
        let p =
            cur.covariance + gain * (next.covariance - next.prior_covariance) * gain.transpose();
        r.covariance = (p + p.transpose()) * 0.5;
        smoothed += 1;
    }
    smoothed
}

/// The magnetometer's delay behind the gyro from a smoothed run (see the module documentation):
/// `records` after [`smooth`], `gyro(i)` and `mag(i)` the raw samples of record `i` (body frame,
/// any field unit). The field direction in NED, `n = R(q̂) m̂`, of a sample `δ` old is
/// `n̄ + δ R(q̂)(ω × m̂)` to first order (`ω` the rate less the smoothed bias, `n̄` the run's mean
/// direction); `δ` is the least-squares slope over the samples not rejected by the filter and
/// within 0.2 rad of `n̄`, with `ω`'s component about the vertical left out (a cornering
/// vehicle's tilt error follows it: on simulated street runs it made the fit 3–60 ms where
/// the table runs of the same sensors give 9–13 ms). `None`: no usable sample, no rotation, or `|δ|` beyond
/// [`MAX_MAG_DELAY_S`]. The estimate is short of the delay by the share of its error the first
/// pass followed: little where the field is trusted loosely (on the BROAD trials a second
/// estimate after the correction finds under 0.2 ms more of 12–13 ms), a quarter for a
/// magnetometer trusted to 0.6° (the test).
pub fn estimate_mag_delay(
    records: &[StepRecord],
    gyro: impl Fn(usize) -> Option<Vector3<f64>>,
    mag: impl Fn(usize) -> Option<Vector3<f64>>,
) -> Option<MagDelay> {
    let sample = |i: usize, r: &StepRecord| -> Option<(Vector3<f64>, Vector3<f64>)> {
        if !r.initialised || r.rejected_mag {
            return None;
        }
        let m = mag(i)?;
        let w = gyro(i)? - r.gyro_bias_rps;
        let n = m.norm();
        if !(n > 0.0 && n.is_finite() && w.iter().all(|x| x.is_finite())) {
            return None;
        }
        let mh = m / n;
        // the rotation about the vertical is left out: a vehicle's cornering couples it to
        // the tilt error (the centripetal acceleration is v·ω), which would enter the fit
        let down = r.ned_from_body.inverse() * Vector3::z();
        let w = w - down * w.dot(&down);
        Some((r.ned_from_body * mh, r.ned_from_body * w.cross(&mh)))
    };
    let mut sum = Vector3::zeros();
    for (i, r) in records.iter().enumerate() {
        if let Some((n, _)) = sample(i, r) {
            sum += n;
        }
    }
    let mean = sum.try_normalize(1e-12)?;
    let (mut eg, mut gg, mut count) = (0.0, 0.0, 0usize);
    for (i, r) in records.iter().enumerate() {
        let Some((n, g)) = sample(i, r) else { continue };
        let e = n - mean;
        if e.norm() > DELAY_FIT_GATE_RAD {
            continue;
        }
        eg += e.dot(&g);
        gg += g.dot(&g);
        count += 1;
    }
    if count < 2 || gg.is_nan() || gg <= 0.0 {
        return None;
    }
    let delay_s = eg / gg;
    if delay_s.is_nan() || delay_s.abs() > MAX_MAG_DELAY_S {
        return None;
    }
    // the standard error with the residuals correlated within blocks: Σ_b (Σ e·g − δ g·g)²
    let (mut var, mut block, mut block_start) = (0.0, 0.0, None::<f64>);
    for (i, r) in records.iter().enumerate() {
        let Some((n, g)) = sample(i, r) else { continue };
        let e = n - mean;
        if e.norm() > DELAY_FIT_GATE_RAD {
            continue;
        }
        if block_start.is_some_and(|t0| r.t_s - t0 >= DELAY_BLOCK_S) {
            var += block * block;
            block = 0.0;
            block_start = None;
        }
        block_start.get_or_insert(r.t_s);
        block += e.dot(&g) - delay_s * g.dot(&g);
    }
    var += block * block;
    Some(MagDelay {
        delay_s,
        sigma_s: crate::float::sqrt(var) / gg,
        samples: count,
    })
}

/// The field a magnetometer sample `delay_s` old would read now: `m` rotated by the body's
/// rotation over the delay, `exp(−δ[ω×]) m`, with `rate_rps` the rate less the bias (body).
/// A rotation that is not finite (a rate beyond any sensor's) leaves `m` as it is.
pub fn undelay_mag(m: &Vector3<f64>, rate_rps: &Vector3<f64>, delay_s: f64) -> Vector3<f64> {
    let angle = rate_rps * (-delay_s);
    if !angle.norm_squared().is_finite() {
        return *m;
    }
    error_quaternion(&angle) * m
}

/// The specific force of every record low-passed forwards and backwards (see the module
/// documentation): `records` after [`smooth`]; `gyro(i)`, `accel(i)` the raw samples of record
/// `i`; `tau_s` the filter's `accel_lowpass_time_constant_s`. Writes `out[i]` (body frame, m/s²)
/// for every record with an accelerometer sample inside a linked stretch of initialised
/// records, `None` elsewhere; a re-initialisation or a gap starts a new stretch (the strapdown
/// frame does not cross it). Returns the number of rows written; 0 if `tau_s` is not positive
/// or `out` is not as long as `records`.
pub fn zero_phase_gravity(
    records: &[StepRecord],
    gyro: impl Fn(usize) -> Option<Vector3<f64>>,
    accel: impl Fn(usize) -> Option<Vector3<f64>>,
    tau_s: f64,
    out: &mut [Option<Vector3<f64>>],
) -> usize {
    if out.len() != records.len() || !(tau_s > 0.0 && tau_s.is_finite()) {
        return 0;
    }
    out.fill(None);
    let usable = |v: Vector3<f64>| v.norm_squared().is_finite().then_some(v);
    let mut written = 0;
    let mut start = 0;
    while start < records.len() {
        if !records[start].initialised {
            start += 1;
            continue;
        }
        let mut end = start + 1;
        while end < records.len() && records[end].linked && records[end].initialised {
            end += 1;
        }
        // the strapdown frame of the smoothed bias over records start..end, as a function to
        // be walked twice (forwards it is rebuilt exactly as before)
        let frames = |f: &mut dyn FnMut(usize, &UnitQuaternion<f64>)| {
            let mut q = UnitQuaternion::identity();
            let mut last_gyro_t: Option<f64> = None;
            for (k, r) in records.iter().enumerate().take(end).skip(start) {
                if let Some(w) = gyro(k).and_then(usable) {
                    if let Some(t0) = last_gyro_t {
                        let dt = r.t_s - t0;
                        if dt > 0.0 {
                            let dq = error_quaternion(&((w - r.gyro_bias_rps) * dt));
                            q = UnitQuaternion::new_normalize(q.into_inner() * dq.into_inner());
                        }
                    }
                    last_gyro_t = Some(r.t_s);
                }
                f(k, &q);
            }
        };
        // forwards: the frame's specific force, low-passed
        let mut lp = Lowpass2::new(tau_s);
        let mut last_t: Option<f64> = None;
        frames(&mut |k, q| {
            if let Some(a) = accel(k).and_then(usable) {
                let t = records[k].t_s;
                let dt = last_t.map_or(0.0, |t0| (t - t0).max(0.0));
                last_t = Some(t);
                out[k] = Some(lp.update(q * a, dt));
            }
        });
        // backwards over the forward output
        let mut lp = Lowpass2::new(tau_s);
        let mut last_t: Option<f64> = None;
        for k in (start..end).rev() {
            if let Some(v) = out[k] {
                let t = records[k].t_s;
                let dt = last_t.map_or(0.0, |t1| (t1 - t).max(0.0));
                last_t = Some(t);
                out[k] = Some(lp.update(v, dt));
            }
        }
        // back into the body frame
        frames(&mut |k, q| {
            if let Some(v) = out[k] {
                out[k] = Some(q.inverse() * v);
                written += 1;
            }
        });
        start = end;
    }
    written
}

/// The smoother's second pass (see the module documentation): `records` holds the first pass
/// over `rows` after [`smooth`], made by a filter with this `config`, `mag_reference` and
/// `constant` errors; on return it holds the second pass, smoothed. The magnetometer's delay is
/// estimated from the first pass and removed from every sample, the gravity update uses the
/// zero-phase low-pass of the specific force, and the gyro's scale-factor σ is
/// [`SECOND_PASS_SCALE_FACTOR_SIGMA`] unless `config` sets one. `gravity` is scratch space as
/// long as `records` (else [`FilterError::InvalidConfig`], nothing changed). No allocation.
pub fn second_pass(
    config: FilterConfig,
    mag_reference: Option<Vector3<f64>>,
    constant: ConstantErrors,
    rows: impl Fn(usize) -> Row,
    records: &mut [StepRecord],
    gravity: &mut [Option<Vector3<f64>>],
) -> Result<SecondPass, FilterError> {
    if gravity.len() != records.len() {
        return Err(FilterError::InvalidConfig {
            field: "second_pass: scratch length",
        });
    }
    let mut config = config;
    if config.scale_factor_sigma == 0.0 {
        config.scale_factor_sigma = SECOND_PASS_SCALE_FACTOR_SIGMA;
    }
    let mag_delay = estimate_mag_delay(records, |i| rows(i).gyro_rps, |i| rows(i).mag)
        .filter(|d| d.delay_s.abs() > MAG_DELAY_MIN_SIGMAS * d.sigma_s);
    // with the delay removed, what is left of it is the estimate's error
    if let Some(d) = mag_delay
        && config.mag_delay_sigma_s > 0.0
    {
        config.mag_delay_sigma_s = config.mag_delay_sigma_s.min(d.sigma_s);
    }
    let mut mekf = Mekf::new(config, mag_reference)?.with_constant_errors(constant)?;
    let gravity_rows = zero_phase_gravity(
        records,
        |i| rows(i).gyro_rps,
        |i| rows(i).specific_force_mps2,
        config.accel_lowpass_time_constant_s,
        gravity,
    );
    for (i, g) in gravity.iter().enumerate() {
        let row = rows(i);
        let first = records[i];
        let mag = match (row.mag, row.gyro_rps, mag_delay) {
            (Some(m), Some(w), Some(d)) if first.initialised => {
                Some(undelay_mag(&m, &(w - first.gyro_bias_rps), d.delay_s))
            }
            (m, _, _) => m,
        };
        mekf.set_accel_reference_sigma(row.accel_reference_sigma_mps2);
        records[i] =
            mekf.step_with_gravity(row.t_s, row.gyro_rps, row.specific_force_mps2, *g, mag)?;
    }
    smooth(records);
    Ok(SecondPass {
        mag_delay,
        gravity_rows,
        config,
    })
}
