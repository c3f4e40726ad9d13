//! The vehicle's own acceleration from GPS velocity, for the accelerometer's reference.
//!
//! An accelerometer measures the specific force `f_b = R_bn (a_n − g_n)`: at rest `(0, 0, −g)` in
//! NED, but on a braking or cornering vehicle `a_n` tilts it by `atan(|a|/g)` (0.3 g is 17°).
//! A GPS receiver gives the NED velocity once a second, so `a_n` is known only as the
//! difference of the last two fixes, the mean acceleration over their interval:
//!
//! `â = (v_k − v_{k−1}) / Δt`,  at the interval's middle `t_m = (t_k + t_{k−1})/2`.
//!
//! [`acceleration_from_velocity`] is causal (it uses only the fixes at or before the epoch, so
//! a live logger and a replay of its run give the same numbers) and holds `â` until the next
//! fix; the epoch is `L = t − t_m` after the interval's middle (0.5–1.5 s at 1 Hz). Its
//! variance per NED axis is what it cannot know:
//!
//! - the velocity noise through the difference, `(σ_k² + σ_{k−1}²)/Δt²`;
//! - the change of the acceleration since `t_m` and within the interval (a hold, and a mean
//!   over an interval rather than a value at one instant): `j² (L² + Δt²/12)`, with `j` the
//!   largest change of the difference per second seen over the last [`JERK_WINDOW`] intervals
//!   (the last few seconds of manoeuvre), or, with no earlier interval, `|â|/Δt` (the
//!   acceleration came from nothing within the interval).
//!
//! The turn part of the acceleration need not wait for the next fix: a vehicle travelling along
//! its velocity `v` accelerates across it by `ω × v`, and the gyro gives the rate of turn at
//! the IMU's rate. [`with_turn_rate`] replaces the held difference's turn part by the current
//! one (the along-track part is the change of the speed over the interval: only the velocities
//! know it). On a car round a block (`adsim simulate --scenario street-dynamic`) this takes
//! about a tenth off the reference's error, and so off the calibrated QUEST heading's, which
//! that error makes almost entirely (the tilt error goes into heading through the dip).
//!
//! A difference that the velocity noise alone explains (its `χ²` over the three axes below
//! [`AccelerationConfig::significance_chi2`]) is not used: on a resting table the difference of
//! two noisy velocities is only noise (0.07 m/s² per axis for 0.05 m/s velocities, more than the
//! accelerometer's own), and subtracting it would make the attitude worse. The caller then
//! falls back to the rest reference `(0, 0, −g)`, as without a GPS.

use crate::float;

/// How many fix intervals back the largest change of the acceleration is looked for.
pub const JERK_WINDOW: usize = 5;

/// One velocity measurement (a GPS fix's).
#[derive(Copy, Clone, Debug, PartialEq)]
pub struct VelocityFix {
    /// Time of the fix (s, any origin shared with the epoch times).
    pub t_s: f64,
    /// Velocity in NED (m/s).
    pub velocity_ned_mps: [f64; 3],
    /// Its σ per NED axis (m/s), > 0.
    pub sigma_mps: [f64; 3],
}

/// Limits of [`acceleration_from_velocity`].
#[derive(Copy, Clone, Debug, PartialEq)]
pub struct AccelerationConfig {
    /// Longest interval between two fixes that are differenced (s). Default 2.5: one missed
    /// fix at 1 Hz.
    pub max_interval_s: f64,
    /// Longest time from the last fix to the epoch (s). Default 2.5.
    pub max_age_s: f64,
    /// The `χ²` (3 degrees of freedom) of the difference against its noise below which it is
    /// taken as noise. Default 16.27, the 99.9 % point: a resting vehicle uses it once in a
    /// thousand intervals.
    pub significance_chi2: f64,
}

impl Default for AccelerationConfig {
    fn default() -> Self {
        AccelerationConfig {
            max_interval_s: 2.5,
            max_age_s: 2.5,
            significance_chi2: 16.27,
        }
    }
}

/// The vehicle's acceleration at an epoch, with its variance.
#[derive(Copy, Clone, Debug, PartialEq)]
pub struct VehicleAcceleration {
    /// Acceleration in NED (m/s²).
    pub accel_ned_mps2: [f64; 3],
    /// Its variance per NED axis ((m/s²)²): the velocity noise and the hold's lag.
    pub variance_mps2: [f64; 3],
}

fn valid(f: &VelocityFix) -> bool {
    f.t_s.is_finite()
        && f.velocity_ned_mps.iter().all(|v| v.is_finite())
        && f.sigma_mps.iter().all(|s| s.is_finite() && *s > 0.0)
}

/// The difference of fixes `i − 1` and `i`, if both are valid and close enough in time.
fn difference(fixes: &[VelocityFix], i: usize, max_interval_s: f64) -> Option<([f64; 3], f64)> {
    let (f0, f1) = (fixes.get(i.checked_sub(1)?)?, fixes.get(i)?);
    if !valid(f0) || !valid(f1) {
        return None;
    }
    let dt = f1.t_s - f0.t_s;
    if !(dt > 0.0 && dt <= max_interval_s) {
        return None;
    }
    Some((
        [0, 1, 2].map(|k| (f1.velocity_ned_mps[k] - f0.velocity_ned_mps[k]) / dt),
        dt,
    ))
}

/// The vehicle's acceleration at `t_s` from the velocity `fixes` (time order, the newest last
/// and at or before `t_s`; see the module documentation). `None` when it is not known: fewer
/// than two fixes, an interval or an age beyond the limits, invalid numbers (non-finite, σ not
/// positive), or a difference the velocity noise explains.
pub fn acceleration_from_velocity(
    fixes: &[VelocityFix],
    t_s: f64,
    config: &AccelerationConfig,
) -> Option<VehicleAcceleration> {
    let n = fixes.len();
    let last = n.checked_sub(1)?;
    let (a, dt) = difference(fixes, last, config.max_interval_s)?;
    let (f0, f1) = (&fixes[last - 1], &fixes[last]);
    let age = t_s - f1.t_s;
    if !(age >= 0.0 && age <= config.max_age_s) {
        return None;
    }
    let noise = [0, 1, 2].map(|k| {
        let (s0, s1) = (f0.sigma_mps[k], f1.sigma_mps[k]);
        (s0 * s0 + s1 * s1) / (dt * dt)
    });
    let chi2: f64 = (0..3).map(|k| a[k] * a[k] / noise[k]).sum();
    if chi2.is_nan() || chi2 <= config.significance_chi2 {
        return None;
    }
    // the largest change of the difference per second over the last intervals
    let mut jerk = [0.0_f64; 3];
    let mut seen = false;
    let mut i = last;
    let mut newer = (a, dt);
    while i >= 2 && last - i < JERK_WINDOW {
        let Some(older) = difference(fixes, i - 1, config.max_interval_s) else {
            break;
        };
        let span = 0.5 * (newer.1 + older.1);
        for (k, jk) in jerk.iter_mut().enumerate() {
            *jk = jk.max((newer.0[k] - older.0[k]).abs() / span);
        }
        seen = true;
        newer = older;
        i -= 1;
    }
    if !seen {
        jerk = a.map(|x| x.abs() / dt);
    }
    let lag = t_s - 0.5 * (f0.t_s + f1.t_s);
    let lag2 = lag * lag + dt * dt / 12.0;
    let variance = [0, 1, 2].map(|k| noise[k] + jerk[k] * jerk[k] * lag2);
    if !variance.iter().all(|v| v.is_finite()) {
        return None;
    }
    Some(VehicleAcceleration {
        accel_ned_mps2: a,
        variance_mps2: variance,
    })
}

/// Below this horizontal speed (m/s) the direction of travel is not known well enough to split
/// the acceleration into its along-track and turn parts ([`with_turn_rate`]): four times a
/// geodetic receiver's velocity noise per axis.
pub const TURN_MIN_SPEED_MPS: f64 = 0.12;

/// The held acceleration with its turn part made current (see the module documentation).
///
/// A vehicle that travels along its velocity accelerates along the track (the change of its
/// speed, which only the velocities know, late) and across it by `ω × v`, with `ω` the rate of
/// turn about the vertical. The difference of two fixes holds the turn of half to one and a
/// half seconds ago (a turn just begun or just ended is missing or still there), and its
/// direction is the chord's, between the two velocities; the gyro knows the rate of turn now.
/// So the horizontal acceleration is rebuilt from the two fixes' velocities `v₀`, `v₁`
/// (`interval_s` apart, the epoch `age_s` after `v₁`) as
///
/// `a = ṡ u' + ω_D s' (−u'_E, u'_N)`,  `ṡ = (‖v₁‖ − ‖v₀‖) / Δt`,
///
/// with `u'` the direction of `v₁` turned by `ω_D · age_s` and `s' = ‖v₁‖ + ṡ · age_s` the
/// speed now (held: only the velocities know it). The vertical part and the variance are
/// kept: the variance is what the hold cannot know of the whole difference, which covers the
/// turn part's smaller error. Unchanged when either speed is below [`TURN_MIN_SPEED_MPS`]
/// (no direction of travel) or a number is not finite.
pub fn with_turn_rate(
    held: &VehicleAcceleration,
    previous_velocity_ned_mps: [f64; 3],
    velocity_ned_mps: [f64; 3],
    interval_s: f64,
    age_s: f64,
    yaw_rate_rps: f64,
) -> VehicleAcceleration {
    let [vn, ve, _] = velocity_ned_mps;
    let speed = float::hypot(vn, ve);
    let speed0 = float::hypot(previous_velocity_ned_mps[0], previous_velocity_ned_mps[1]);
    let a = held.accel_ned_mps2;
    if !(speed > TURN_MIN_SPEED_MPS
        && speed0 > TURN_MIN_SPEED_MPS
        && speed.is_finite()
        && speed0.is_finite()
        && interval_s > 0.0
        && age_s.is_finite()
        && age_s >= 0.0
        && yaw_rate_rps.is_finite())
    {
        return *held;
    }
    let (un, ue) = (vn / speed, ve / speed);
    let along = (speed - speed0) / interval_s;
    let (s, c) = float::sin_cos(yaw_rate_rps * age_s);
    let (un2, ue2) = (c * un - s * ue, s * un + c * ue);
    let speed_now = (speed + along * age_s).max(0.0);
    let turn = yaw_rate_rps * speed_now;
    let out = [along * un2 - turn * ue2, along * ue2 + turn * un2, a[2]];
    if !out.iter().all(|x| x.is_finite()) {
        return *held;
    }
    VehicleAcceleration {
        accel_ned_mps2: out,
        variance_mps2: held.variance_mps2,
    }
}

/// The rate of turn about the vertical (rad/s, positive to the right, as the heading grows)
/// from a gyro sample and the specific force in the same sensor frame, and gravity: `−ω·f/g`.
/// With `f = a − g` and a horizontal acceleration, `ω·f = ω_h·a_h − ω_D g`, so this is `ω_D`
/// exactly while the vehicle turns about the vertical (a car: its roll and pitch rates are a
/// small part), whatever the acceleration tilts `f` by (normalising `f` instead would lose
/// `1 − cos θ`, 4 % at 0.3 g). `None` when gravity is not a number above 1 m/s² or the result
/// is not finite.
pub fn yaw_rate_about_down(
    rate_rps: [f64; 3],
    specific_force_mps2: [f64; 3],
    gravity_mps2: f64,
) -> Option<f64> {
    let (w, f) = (rate_rps, specific_force_mps2);
    let dot = w[0] * f[0] + w[1] * f[1] + w[2] * f[2];
    let yaw = -dot / gravity_mps2;
    (gravity_mps2 > 1.0 && yaw.is_finite()).then_some(yaw)
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::expect_used)]
    use super::*;

    fn fix(t_s: f64, v: [f64; 3]) -> VelocityFix {
        VelocityFix {
            t_s,
            velocity_ned_mps: v,
            sigma_mps: [0.05; 3],
        }
    }

    #[test]
    fn a_constant_acceleration_is_the_difference_with_only_the_noise_as_variance() {
        // 1 m/s² north, fixes every second: no change of the acceleration, no lag term
        let fixes: Vec<_> = (0..6)
            .map(|k| fix(k as f64, [k as f64, 0.0, 0.0]))
            .collect();
        let a = acceleration_from_velocity(&fixes, 5.7, &AccelerationConfig::default()).unwrap();
        assert!((a.accel_ned_mps2[0] - 1.0).abs() < 1e-12, "{a:?}");
        assert!(a.accel_ned_mps2[1].abs() < 1e-12 && a.accel_ned_mps2[2].abs() < 1e-12);
        let noise = 2.0 * 0.05 * 0.05;
        for v in a.variance_mps2 {
            assert!((v - noise).abs() < 1e-12, "{a:?}");
        }
    }

    #[test]
    fn noise_alone_is_not_an_acceleration() {
        // a table at rest: velocities within their noise
        let fixes = [fix(0.0, [0.03, -0.02, 0.0]), fix(1.0, [-0.04, 0.05, 0.02])];
        assert_eq!(
            acceleration_from_velocity(&fixes, 1.5, &AccelerationConfig::default()),
            None
        );
        // exactly still: nothing either
        let still = [fix(0.0, [0.0; 3]), fix(1.0, [0.0; 3])];
        assert_eq!(
            acceleration_from_velocity(&still, 1.5, &AccelerationConfig::default()),
            None
        );
    }

    #[test]
    fn a_changing_acceleration_gets_the_lag_in_its_variance() {
        // a = 0.5 t m/s² east (v = 0.25 t²): the last difference lags the epoch by L
        let fixes: Vec<_> = (0..6)
            .map(|k| {
                let t = k as f64;
                fix(t, [0.0, 0.25 * t * t, 0.0])
            })
            .collect();
        let t = 5.9;
        let a = acceleration_from_velocity(&fixes, t, &AccelerationConfig::default()).unwrap();
        // the mean over [4, 5] is the value at 4.5
        assert!((a.accel_ned_mps2[1] - 0.5 * 4.5).abs() < 1e-12, "{a:?}");
        let error = 0.5 * t - a.accel_ned_mps2[1];
        let sigma = a.variance_mps2[1].sqrt();
        assert!(error.abs() <= sigma, "error {error} beyond sigma {sigma}");
        // the jerk 0.5 m/s³ times the lag (1.4 s) and the interval's spread
        let expected = 2.0 * 0.05 * 0.05 + 0.25 * (1.4 * 1.4 + 1.0 / 12.0);
        assert!((a.variance_mps2[1] - expected).abs() < 1e-9, "{a:?}");
        // the north axis saw no change
        assert!(
            (a.variance_mps2[0] - 2.0 * 0.05 * 0.05).abs() < 1e-12,
            "{a:?}"
        );
    }

    #[test]
    fn two_fixes_alone_take_the_whole_acceleration_as_its_change() {
        let fixes = [fix(0.0, [0.0; 3]), fix(1.0, [2.0, 0.0, 0.0])];
        let a = acceleration_from_velocity(&fixes, 1.5, &AccelerationConfig::default()).unwrap();
        assert!((a.accel_ned_mps2[0] - 2.0).abs() < 1e-12);
        // j = |a|/Δt = 2, L = 1: 4 (1 + 1/12) plus the noise
        let expected = 2.0 * 0.05 * 0.05 + 4.0 * (1.0 + 1.0 / 12.0);
        assert!((a.variance_mps2[0] - expected).abs() < 1e-9, "{a:?}");
    }

    #[test]
    fn the_turn_rate_is_the_rate_about_down_whatever_the_tilt_of_the_specific_force() {
        // level, turning right at 0.3 rad/s with 3 m/s² to the right: f leans 17° off vertical
        let w = yaw_rate_about_down([0.0, 0.0, 0.3], [0.0, 3.0, -9.8], 9.8).unwrap();
        assert!((w - 0.3).abs() < 1e-12, "{w}");
        // turned over (sensor z up): the same turn is a negative rate about sensor z
        let w = yaw_rate_about_down([0.0, 0.0, -0.3], [0.0, -3.0, 9.8], 9.8).unwrap();
        assert!((w - 0.3).abs() < 1e-12, "{w}");
        assert_eq!(yaw_rate_about_down([0.0; 3], [0.0, 0.0, -9.8], 0.0), None);
        assert_eq!(
            yaw_rate_about_down([f64::NAN, 0.0, 0.0], [0.0; 3], 9.8),
            None
        );
    }

    #[test]
    fn the_turn_part_follows_the_rate_and_a_slow_vehicle_keeps_the_difference() {
        let held = VehicleAcceleration {
            accel_ned_mps2: [0.5, 1.0, 0.0],
            variance_mps2: [0.1, 0.2, 0.3],
        };
        // north at 10 → 11 m/s over 1 s, no turn now: only the speed's change, along north
        let a = with_turn_rate(&held, [10.0, 0.0, 0.0], [11.0, 0.0, 0.0], 1.0, 0.5, 0.0);
        assert!((a.accel_ned_mps2[0] - 1.0).abs() < 1e-12, "{a:?}");
        assert!(a.accel_ned_mps2[1].abs() < 1e-12, "{a:?}");
        assert_eq!(a.variance_mps2, held.variance_mps2);
        // turning right at 0.2 rad/s, 0.5 s after the fix: 11.5 m/s × 0.2 to the right of a
        // direction turned by 0.1 rad
        let a = with_turn_rate(&held, [10.0, 0.0, 0.0], [11.0, 0.0, 0.0], 1.0, 0.5, 0.2);
        let (s, c) = 0.1_f64.sin_cos();
        let expect = [c - 2.3 * s, s + 2.3 * c];
        for (got, want) in a.accel_ned_mps2.iter().zip(expect) {
            assert!((got - want).abs() < 1e-12, "{a:?}");
        }
        // below the speed that gives a direction, or with bad numbers: the difference as held
        for a in [
            with_turn_rate(&held, [0.1, 0.0, 0.0], [0.05, 0.0, 0.0], 1.0, 0.5, 0.2),
            with_turn_rate(&held, [10.0, 0.0, 0.0], [11.0, 0.0, 0.0], 0.0, 0.5, 0.2),
            with_turn_rate(
                &held,
                [10.0, 0.0, 0.0],
                [11.0, 0.0, 0.0],
                1.0,
                f64::NAN,
                0.2,
            ),
            with_turn_rate(
                &held,
                [10.0, 0.0, 0.0],
                [f64::INFINITY, 0.0, 0.0],
                1.0,
                0.5,
                0.2,
            ),
        ] {
            assert_eq!(a, held);
        }
    }

    #[test]
    fn gaps_old_fixes_and_bad_numbers_give_nothing() {
        let c = AccelerationConfig::default();
        let moving = |t0: f64, t1: f64| [fix(t0, [0.0; 3]), fix(t1, [3.0, 0.0, 0.0])];
        assert!(acceleration_from_velocity(&moving(0.0, 1.0), 1.2, &c).is_some());
        // a gap of 3 s between the two fixes
        assert_eq!(acceleration_from_velocity(&moving(0.0, 3.0), 3.2, &c), None);
        // the last fix 3 s before the epoch, or after it
        assert_eq!(acceleration_from_velocity(&moving(0.0, 1.0), 4.0, &c), None);
        assert_eq!(acceleration_from_velocity(&moving(0.0, 1.0), 0.9, &c), None);
        // the same time twice, out of order
        assert_eq!(acceleration_from_velocity(&moving(1.0, 1.0), 1.2, &c), None);
        assert_eq!(acceleration_from_velocity(&moving(1.0, 0.0), 1.2, &c), None);
        // non-finite values, a zero σ, too few fixes
        let mut bad = moving(0.0, 1.0);
        bad[1].velocity_ned_mps[2] = f64::NAN;
        assert_eq!(acceleration_from_velocity(&bad, 1.2, &c), None);
        let mut bad = moving(0.0, 1.0);
        bad[0].sigma_mps[0] = 0.0;
        assert_eq!(acceleration_from_velocity(&bad, 1.2, &c), None);
        assert_eq!(acceleration_from_velocity(&bad[..1], 1.2, &c), None);
        assert_eq!(acceleration_from_velocity(&[], 1.2, &c), None);
        assert_eq!(
            acceleration_from_velocity(&moving(0.0, 1.0), f64::NAN, &c),
            None
        );
    }
}
