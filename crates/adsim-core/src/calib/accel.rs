//! Accelerometer calibration: the same solver as the magnetometer's, against local gravity
//! (`|f| = g`, WGS-84 normal gravity at the site), on static samples only.
//!
//! # The multi-pose static procedure (an air-bearing table or a bench)
//!
//! 1. Hold the sensor still in at least 6 distinct orientations — ideally each axis up and
//!    down (the 6-position set), better 9–12 orientations including tilted ones so that the
//!    non-orthogonality angles become observable — for a few seconds each, moving between them.
//! 2. [`detect_static`] marks the samples where the gyro rate and the accelerometer's moving
//!    standard deviation are both small; [`static_poses`] groups them into poses.
//! 3. Calibrate the static samples with [`super::calibrate`], reference
//!    `Magnitudes::Constant(g)` (`g` from `geomag::normal_gravity_mps2` at the site: using 1 g₀
//!    instead biases every scale factor by ≈ 0.2 % at 600 m and 23° S) and `inclination_rad =
//!    −π/2`. With 6 poses the auto selection finds the scale model (bias + 3 scale factors:
//!    6 directions determine at most 6 parameters); with enough tilted poses, the full one.
//!
//! On a flat road the specific force stays near body z: only `c·g + z0` is observable, and the
//! auto selection says so.

use super::CalibError;
use crate::float;

/// Thresholds of the static-interval detector.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StaticDetector {
    /// Samples in the centred moving window (≥ 3).
    pub window: usize,
    /// Largest angular rate magnitude in the window, rad/s.
    pub max_rate_rps: f64,
    /// Largest standard deviation of any accelerometer axis in the window, m/s².
    pub max_accel_std_mps2: f64,
}

impl Default for StaticDetector {
    /// One second at 20 Hz (the IMU400 rate of the experiment), 0.01 rad/s (0.6°/s), 0.05 m/s².
    fn default() -> Self {
        StaticDetector {
            window: 20,
            max_rate_rps: 0.01,
            max_accel_std_mps2: 0.05,
        }
    }
}

/// Marks static samples: `out[k]` is true when, in the window centred on `k`, every rate
/// magnitude is ≤ `max_rate_rps` and every accelerometer axis has std ≤ `max_accel_std_mps2`.
/// Returns the number of static samples. `rate_rps` may be empty (accelerometer-only data).
pub fn detect_static(
    rate_rps: &[[f64; 3]],
    accel_mps2: &[[f64; 3]],
    config: &StaticDetector,
    out: &mut [bool],
) -> Result<usize, CalibError> {
    let n = accel_mps2.len();
    if !rate_rps.is_empty() && rate_rps.len() != n {
        return Err(CalibError::LengthMismatch {
            what: "rates",
            got: rate_rps.len(),
            expected: n,
        });
    }
    if out.len() < n {
        return Err(CalibError::ScratchTooSmall {
            got: out.len(),
            need: n,
        });
    }
    if config.window < 3 || !(config.max_rate_rps >= 0.0) || !(config.max_accel_std_mps2 >= 0.0) {
        return Err(CalibError::InvalidOption {
            what: "static detector: window ≥ 3 and thresholds ≥ 0",
        });
    }
    let half = config.window / 2;
    let mut count = 0;
    for k in 0..n {
        let lo = k.saturating_sub(half);
        let hi = (k + half + 1).min(n);
        let len = (hi - lo) as f64;
        let mut ok = hi - lo >= 3;
        if ok && !rate_rps.is_empty() {
            ok = rate_rps[lo..hi].iter().all(|w| {
                let r = float::sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2]);
                r.is_finite() && r <= config.max_rate_rps
            });
        }
        if ok {
            for axis in 0..3 {
                let mean = accel_mps2[lo..hi].iter().map(|f| f[axis]).sum::<f64>() / len;
                let var = accel_mps2[lo..hi]
                    .iter()
                    .map(|f| (f[axis] - mean) * (f[axis] - mean))
                    .sum::<f64>()
                    / (len - 1.0);
                if !(float::sqrt(var) <= config.max_accel_std_mps2) {
                    ok = false;
                    break;
                }
            }
        }
        out[k] = ok;
        count += ok as usize;
    }
    Ok(count)
}

/// One static pose: a run of consecutive static samples.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Pose {
    /// First sample index.
    pub start: usize,
    /// One past the last sample index.
    pub end: usize,
    /// Mean specific force, m/s².
    pub mean: [f64; 3],
    /// Standard deviation per axis, m/s².
    pub std: [f64; 3],
}

impl Pose {
    /// Samples in the pose.
    pub fn len(&self) -> usize {
        self.end - self.start
    }
    /// True if empty.
    pub fn is_empty(&self) -> bool {
        self.end == self.start
    }
}

/// Groups runs of at least `min_len` static samples into poses, written to `out`; returns how
/// many were found (at most `out.len()`; further runs are ignored).
pub fn static_poses(
    accel_mps2: &[[f64; 3]],
    is_static: &[bool],
    min_len: usize,
    out: &mut [Pose],
) -> usize {
    let n = accel_mps2.len().min(is_static.len());
    let mut found = 0;
    let mut k = 0;
    while k < n && found < out.len() {
        if !is_static[k] {
            k += 1;
            continue;
        }
        let start = k;
        while k < n && is_static[k] {
            k += 1;
        }
        if k - start >= min_len.max(2) {
            let run = &accel_mps2[start..k];
            let len = run.len() as f64;
            let mut pose = Pose {
                start,
                end: k,
                ..Pose::default()
            };
            for axis in 0..3 {
                let mean = run.iter().map(|f| f[axis]).sum::<f64>() / len;
                let var = run
                    .iter()
                    .map(|f| (f[axis] - mean) * (f[axis] - mean))
                    .sum::<f64>()
                    / (len - 1.0);
                pose.mean[axis] = mean;
                pose.std[axis] = float::sqrt(var);
            }
            out[found] = pose;
            found += 1;
        }
    }
    found
}
