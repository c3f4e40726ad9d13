//! The GPS velocity as a witness of the vehicle's acceleration, for the calibration's choice of
//! quasi-static samples.
//!
//! The static detectors judge a sample by its own sensor: a small accelerometer spread and,
//! for the gyro path, no rotation. A car braking or speeding up in a straight line passes
//! both — its specific force is steady and it does not turn — yet that specific force is
//! gravity plus up to 3 m/s² (17° of tilt). Taken as static, such samples make a level road
//! look like a tilted pose (the accelerometer's level-only test fails and the bias model is
//! refused) and put the gyro path's gravity comparison off by the push. The GPS sees the speed
//! change: a sample is *accelerating* when the velocity of the fixes around it changes faster
//! than [`QUASI_STATIC_MAX_GPS_ACCEL_MPS2`].
//!
//! Without fixes carrying a velocity (no GPS, `--site` runs) nothing is marked: the detectors
//! judge as before.

use crate::protocol::z12::GpsFix;

/// The largest acceleration (m/s²) the GPS velocity may show around a sample for it to count
/// as quasi-static: 0.2 m/s² is 1.2° of specific-force direction and 2 mm/s² of its magnitude;
/// it is three times the difference of two 1 Hz velocities each good to the NMEA speed's
/// resolution (0.1 kn, 0.05 m/s), so a standing or cruising vehicle's velocity noise does not
/// mark it, and a fifteenth of a car's braking (the street-dynamic scenario's 3 m/s²).
pub const QUASI_STATIC_MAX_GPS_ACCEL_MPS2: f64 = 0.2;

/// Fixes further apart than this (s) bound nothing between them (a gap: the acceleration in
/// between is not known, so nothing is marked).
pub const GPS_ACCEL_MAX_INTERVAL_S: f64 = 2.5;

/// How far (s) an accelerating fix interval marks the samples before and after it: one fix
/// period at 1 Hz, for the fix's latency against the samples' receive times and for a speed
/// change that starts or ends between two fixes.
pub const GPS_ACCEL_MARGIN_S: f64 = 1.0;

/// The fixes' velocities in receive-time order (ns), and the intervals between consecutive
/// ones over which the velocity changed too fast.
#[derive(Clone, Debug, Default)]
pub struct GpsMotion {
    t_ns: Vec<i64>,
    velocity: Vec<[f64; 3]>,
}

impl GpsMotion {
    /// An empty witness (nothing marked).
    pub fn new() -> Self {
        GpsMotion::default()
    }

    /// A fix received at `t_ns`: kept when it carries a finite velocity and comes after the last
    /// one kept (a fix out of order or repeated is not a new velocity).
    pub fn push(&mut self, t_ns: i64, fix: &GpsFix) {
        let Some(v) = fix.velocity_ned_mps else {
            return;
        };
        if !v.iter().all(|x| x.is_finite()) || self.t_ns.last().is_some_and(|&l| t_ns <= l) {
            return;
        }
        self.t_ns.push(t_ns);
        self.velocity.push(v);
    }

    /// Fixes with a velocity.
    pub fn len(&self) -> usize {
        self.t_ns.len()
    }

    /// True when no fix carried a velocity.
    pub fn is_empty(&self) -> bool {
        self.t_ns.is_empty()
    }

    /// The acceleration (m/s²) over the interval from fix `j` to fix `j + 1`, when they are at
    /// most [`GPS_ACCEL_MAX_INTERVAL_S`] apart.
    fn interval_accel(&self, j: usize) -> Option<f64> {
        let (t0, t1) = (*self.t_ns.get(j)?, *self.t_ns.get(j + 1)?);
        let dt = t1.saturating_sub(t0) as f64 * 1e-9;
        if !(dt > 0.0 && dt <= GPS_ACCEL_MAX_INTERVAL_S) {
            return None;
        }
        let (a, b) = (self.velocity[j], self.velocity[j + 1]);
        let dv = ((b[0] - a[0]).powi(2) + (b[1] - a[1]).powi(2) + (b[2] - a[2]).powi(2)).sqrt();
        Some(dv / dt)
    }

    /// True when a fix interval within [`GPS_ACCEL_MARGIN_S`] of `t_ns` shows an acceleration
    /// above [`QUASI_STATIC_MAX_GPS_ACCEL_MPS2`].
    pub fn accelerating(&self, t_ns: i64) -> bool {
        let margin_ns = (GPS_ACCEL_MARGIN_S * 1e9) as i64;
        // Fixes at or before t: the interval starting at the last of them holds t.
        let after = self.t_ns.partition_point(|&f| f <= t_ns);
        let first = after.saturating_sub(2);
        (first..after + 2).any(|j| {
            let (Some(&t0), Some(&t1)) = (self.t_ns.get(j), self.t_ns.get(j + 1)) else {
                return false;
            };
            t_ns >= t0.saturating_sub(margin_ns)
                && t_ns <= t1.saturating_add(margin_ns)
                && self
                    .interval_accel(j)
                    .is_some_and(|a| a > QUASI_STATIC_MAX_GPS_ACCEL_MPS2)
        })
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::expect_used)]
    use super::*;

    fn fix(v: [f64; 3]) -> GpsFix {
        GpsFix {
            velocity_ned_mps: Some(v),
            ..GpsFix::at(-23.2, -45.9, 600.0, None)
        }
    }

    const S: i64 = 1_000_000_000;

    /// A car standing, then braking hard between the fixes at 10 and 11 s, then cruising: the
    /// samples around the speed change are marked, one fix period either side, and the
    /// standing and cruising ones are not.
    #[test]
    fn a_speed_change_marks_the_samples_around_it() {
        let mut m = GpsMotion::new();
        for k in 0..=20 {
            let v = if k <= 10 { 12.0 } else { 9.0 };
            m.push(k * S, &fix([v, 0.0, 0.0]));
        }
        assert_eq!(m.len(), 21);
        assert!(m.accelerating(10 * S + S / 2));
        assert!(m.accelerating(9 * S + S / 2), "within a fix period before");
        assert!(m.accelerating(12 * S - S / 10), "within a fix period after");
        assert!(!m.accelerating(8 * S));
        assert!(!m.accelerating(13 * S));
        assert!(!m.accelerating(-5 * S) && !m.accelerating(40 * S));
    }

    /// Velocity noise of a standing receiver (±0.05 m/s) marks nothing; a 0.3 m/s² ramp does.
    #[test]
    fn noise_does_not_mark_and_a_ramp_does() {
        let mut m = GpsMotion::new();
        for k in 0..30 {
            let noise = if k % 2 == 0 { 0.05 } else { -0.05 };
            m.push(k * S, &fix([noise, -noise, 0.0]));
        }
        assert!((0..30 * 10).all(|i| !m.accelerating(i * S / 10)));
        let mut ramp = GpsMotion::new();
        for k in 0..30 {
            ramp.push(k * S, &fix([0.3 * k as f64, 0.0, 0.0]));
        }
        assert!((0..29 * 10).all(|i| ramp.accelerating(i * S / 10)));
    }

    /// A gap between fixes bounds nothing; fixes without velocity, not finite, repeated or out
    /// of order are not kept; no fix marks nothing.
    #[test]
    fn gaps_and_bad_fixes_mark_nothing() {
        let mut m = GpsMotion::new();
        assert!(m.is_empty() && !m.accelerating(0));
        m.push(0, &fix([0.0; 3]));
        m.push(5 * S, &fix([10.0, 0.0, 0.0]));
        assert!(!m.accelerating(2 * S), "5 s apart: a gap");
        m.push(6 * S, &GpsFix::at(-23.2, -45.9, 600.0, None));
        m.push(6 * S, &fix([f64::NAN, 0.0, 0.0]));
        m.push(4 * S, &fix([0.0; 3]));
        m.push(5 * S, &fix([0.0; 3]));
        assert_eq!(m.len(), 2);
        m.push(i64::MAX, &fix([0.0; 3]));
        assert!(!m.accelerating(i64::MAX) && !m.accelerating(i64::MIN));
    }
}
