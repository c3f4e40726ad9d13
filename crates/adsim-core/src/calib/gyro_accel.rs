//! The accelerometer's horizontal bias from the gyros: the heading-manoeuvre observability of
//! inertial navigation, without the magnetometer.
//!
//! Between two quasi-static epochs (no non-gravitational acceleration to first order) gravity
//! is fixed in the local level frame, so with `C` the body rotation from the first to the
//! second integrated from the gyro, `g_b(t₂) = Cᵀ g_b(t₁)`, and with `f = g_b + b`:
//! `(I − Cᵀ) b = f(t₂) − Cᵀ f(t₁)`. Across a 180° turn about the vertical `I − Cᵀ ≈ diag(2,
//! 2, 0)`: the horizontal bias is determined whatever the magnetometer's calibration. A
//! rotation error about the turn axis (gyro z bias, scale factor) barely matters, since `f` is
//! nearly vertical; the horizontal gyro bias integrated over the interval does, and the same
//! equations determine it (on straight road `C ≈ I` plus the road's pitch and roll changes,
//! which the accelerometer sees too).
//!
//! **Quasi-static nodes.** A node is the mean of [`GyroAccelOptions::node_samples`] samples
//! whose horizontal spread is small *and* during which the body does not rotate
//! ([`GyroAccelOptions::node_max_rate_rps`], [`GyroAccelOptions::node_max_rate_change_rps`]):
//! a rotating sensor sees non-gravitational acceleration that the spread does not show, the
//! centripetal `ω² r` of a head off the rotation axis (fixed in the body, so indistinguishable
//! from the bias sought: a slewing table put it 6σ off), the tangential `α × r`, and a
//! vehicle's lateral push through a turn. Nodes come from before and after a turn, not from it.
//!
//! **Formulation.** The run is cut into windows of [`GyroAccelOptions::window_s`] (closed
//! outside turns and not just before one, so a turn and the still nodes either side of it stay
//! inside one window; broken at gaps). Within a window the
//! unknown gravity vector `g_w` of its first sample is a nuisance parameter, and every
//! quasi-static node `k` (the mean of [`GyroAccelOptions::node_samples`] samples) predicts
//! `f̄_k = C_kᵀ(b_g) g_w + b`. So each node's error enters once (no pair shares a node), and
//! the window's `g_w` is eliminated from the normal equations (Schur complement). Unknowns:
//! `b_x`, `b_y` (the along-gravity `b_z` is the caller's, from the magnitude) and the gyro
//! bias (3). Gauss–Newton, re-integrating the gyro with each new bias; the first-order
//! effect of a bias change `δ` on `C_k` is `C_k exp(−[Γ_k δ]×)`, `Γ_k = C_kᵀ Σ Δt C_{t}`.
//!
//! **Weights and σ from the data.** Each node's horizontal residual σ is the robust (MAD)
//! scale of the residuals (accelerometer noise, vibration, what is left of the vehicle's
//! accelerations), plus the gyro's angle random walk since the window's start times g; nodes
//! beyond [`GyroAccelOptions::reject_sigmas`] are rejected (a ramp's acceleration, a bump).
//! The covariance is inflated by the residuals' lag-one correlation within windows
//! (`(1 + ρ)/(1 − ρ)`: slow unmodelled accelerations are not independent from node to node),
//! and the gyro's axis misalignment and scale-factor error are carried as consider terms
//! (the solution's sensitivity to each, times its σ). Priors (the bias ranges) keep the
//! normal matrix invertible on a straight road; there the horizontal bias stays near its
//! prior σ, which the caller reads as "not determined".
//!
//! No allocation: every pass streams over the caller's slices.

use crate::float;
use crate::math::{Matrix3, SMatrix, SVector, Vector3};

/// Options of [`gyro_accel_bias`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GyroAccelOptions {
    /// Samples averaged into one node.
    pub node_samples: usize,
    /// Largest per-axis standard deviation (m/s²) of the horizontal axes within a node for it
    /// to count as quasi-static.
    pub node_max_std_mps2: f64,
    /// Largest rate (rad/s, the estimated gyro bias removed; the node's mean) for a node to
    /// count as quasi-static. A rotating sensor sees non-gravitational acceleration that the
    /// specific force's spread does not show: the centripetal `ω² r` of a head off the rotation
    /// axis (a slewing table), a vehicle's `v ω` through a turn. 3°/s keeps both below 1 mm/s²
    /// for `r` ≈ 0.3 m and a trailer swung round at 0.1 m/s per rad/s, and lets a resting node
    /// through before the bias is known (the IMU400's is ±1°/s).
    pub node_max_rate_rps: f64,
    /// Largest change of the rate across a node (rad/s; the mean of its second half minus
    /// that of its first): the tangential acceleration `α × r` of a head off the axis. 0.5°/s
    /// over a node's 0.45 s at 20 Hz is `α` ≈ 1.1°/s², 6 mm/s² at 0.3 m.
    pub node_max_rate_change_rps: f64,
    /// Shortest window (s); a window closes after this once the vehicle is not turning.
    pub window_s: f64,
    /// Longest window (s), turning or not.
    pub max_window_s: f64,
    /// A larger gap between samples (s) ends a window (the gyro's integration is broken).
    pub max_gap_s: f64,
    /// Rate about z (rad/s, bias removed) below which the vehicle is not turning.
    pub turn_rate_rps: f64,
    /// Gyro angle random walk (rad/√s).
    pub angle_random_walk_rad_per_sqrt_s: f64,
    /// σ of the rotation between the gyro and accelerometer triads (rad, per axis x and y):
    /// a consider term.
    pub gyro_misalignment_std_rad: f64,
    /// σ of the gyro scale factor (fraction): a consider term.
    pub gyro_scale_std: f64,
    /// Prior σ of each horizontal accelerometer bias component (m/s²).
    pub accel_bias_prior_mps2: f64,
    /// Prior σ of each gyro bias component (rad/s).
    pub gyro_bias_prior_rps: f64,
    /// Residuals beyond this many robust σ are rejected.
    pub reject_sigmas: f64,
    /// Gauss–Newton iterations at most.
    pub max_iterations: usize,
    /// A window closes only this long (s) after the vehicle last turned and before it next
    /// turns, so the quasi-static epochs before and after a turn are in the turn's window.
    pub turn_settle_s: f64,
}

impl Default for GyroAccelOptions {
    fn default() -> Self {
        GyroAccelOptions {
            node_samples: 10,
            node_max_std_mps2: 0.05,
            node_max_rate_rps: 3f64.to_radians(),
            node_max_rate_change_rps: 0.5f64.to_radians(),
            window_s: 30.0,
            max_window_s: 90.0,
            max_gap_s: 0.5,
            turn_rate_rps: 1f64.to_radians(),
            angle_random_walk_rad_per_sqrt_s:
                crate::filter::IMU400_ANGLE_RANDOM_WALK_RAD_PER_SQRT_S,
            gyro_misalignment_std_rad: GYRO_MISALIGNMENT_STD_RAD,
            gyro_scale_std: crate::filter::IMU400_SCALE_FACTOR_SIGMA,
            accel_bias_prior_mps2: super::prior::IMU400_ACCEL.bias_std,
            gyro_bias_prior_rps: crate::filter::IMU400_INITIAL_BIAS_SIGMA_RPS,
            reject_sigmas: 4.0,
            max_iterations: 24,
            turn_settle_s: 3.0,
        }
    }
}

/// Residual rotation between a factory-calibrated MEMS IMU's gyro and accelerometer triads
/// (rad): 0.002 (0.11°). No figure in our sources; a class assumption, the order of the
/// residual axis misalignment the smoother assumes for a calibrated MEMS gyro (0.1 %), doubled.
pub const GYRO_MISALIGNMENT_STD_RAD: f64 = 0.002;

/// The result of [`gyro_accel_bias`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GyroAccelBias {
    /// Accelerometer bias x, y (m/s², sensor frame); z is the caller's.
    pub accel_bias_xy: [f64; 2],
    /// Gyro bias (rad/s).
    pub gyro_bias_rps: [f64; 3],
    /// Covariance of (b_x, b_y, gyro x, y, z), consider terms included.
    pub covariance: SMatrix<f64, 5, 5>,
    /// The same without the consider terms and the correlation inflation (the noise's share).
    pub noise_covariance: SMatrix<f64, 5, 5>,
    /// Nodes used / rejected.
    pub nodes: usize,
    /// Nodes rejected as outliers.
    pub rejected: usize,
    /// Windows that contributed.
    pub windows: usize,
    /// Windows whose quasi-static nodes span at least 90° of heading.
    pub turn_windows: usize,
    /// Largest heading span of one window's nodes (rad).
    pub max_heading_span_rad: f64,
    /// Robust σ of a node's horizontal residual (m/s²).
    pub residual_sigma_mps2: f64,
    /// Lag-one correlation of the residuals within windows.
    pub residual_correlation: f64,
    /// Gauss–Newton iterations run.
    pub iterations: usize,
}

/// `exp([v]×)` (Rodrigues).
fn exp_so3(v: &Vector3<f64>) -> Matrix3<f64> {
    let th2 = v.norm_squared();
    let k = skew(v);
    if th2 < 1e-12 {
        return Matrix3::identity() + k + k * k * 0.5;
    }
    let th = float::sqrt(th2);
    let (s, c) = float::sin_cos(th);
    Matrix3::identity() + k * (s / th) + k * k * ((1.0 - c) / th2)
}

fn skew(v: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}

/// The caller's IMU samples.
#[derive(Clone, Copy)]
struct Data<'a> {
    t_s: &'a [f64],
    accel: &'a [[f64; 3]],
    rate: &'a [[f64; 3]],
    /// Samples that may not be part of a node (empty: none).
    excluded: &'a [bool],
}

/// How the rates are read (the consider terms perturb them).
#[derive(Clone, Copy)]
struct RateMap {
    rotation: Matrix3<f64>,
    scale: f64,
}

impl RateMap {
    const IDENTITY: RateMap = RateMap {
        rotation: Matrix3::new(1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0),
        scale: 1.0,
    };
}

/// The state of one Gauss–Newton pass.
#[derive(Clone, Copy)]
struct Estimate {
    b: Vector3<f64>,
    bg: Vector3<f64>,
    /// Robust residual σ (m/s²) for weights and rejection; `None`: first passes, no rejection.
    sigma: Option<f64>,
}

/// What one pass accumulates.
struct PassSums {
    n: SMatrix<f64, 5, 5>,
    r: SVector<f64, 5>,
    nodes: usize,
    rejected: usize,
    windows: usize,
    turn_windows: usize,
    max_span: f64,
    /// Histogram of |horizontal residual| / bin for a streaming median (no allocation).
    hist: [u32; HIST_BINS],
    lag_sum: f64,
    lag_sq: f64,
}

const HIST_BINS: usize = 512;
/// Histogram bin width of the residual magnitude (m/s²).
const HIST_BIN_MPS2: f64 = 0.001;

/// A node: mean specific force, rotation from the window's start, its Γ, time since start.
struct Node {
    f: Vector3<f64>,
    c: Matrix3<f64>,
    gamma: Matrix3<f64>,
    dt: f64,
    yaw: f64,
}

/// The horizontal accelerometer bias and the gyro bias of a run from its IMU samples (`t_s`
/// seconds, increasing; `accel` m/s²; `rate` rad/s, all the same length), with the
/// along-gravity accelerometer bias `bias_z` held. `None` when the data hold no window with
/// quasi-static nodes, or the slices' lengths differ.
pub fn gyro_accel_bias(
    t_s: &[f64],
    accel: &[[f64; 3]],
    rate: &[[f64; 3]],
    bias_z: f64,
    opts: &GyroAccelOptions,
) -> Option<GyroAccelBias> {
    gyro_accel_bias_excluding(t_s, accel, rate, &[], bias_z, opts)
}

/// [`gyro_accel_bias`] with the samples marked in `excluded` (empty, or one flag per sample)
/// kept out of every node: samples during which another sensor saw the body accelerate (a
/// car's braking in a straight line is still in rotation and steady in its specific force, so
/// neither the spread nor the stillness test sees it; the GPS velocity does). They still
/// carry the gyro's integration across them.
pub fn gyro_accel_bias_excluding(
    t_s: &[f64],
    accel: &[[f64; 3]],
    rate: &[[f64; 3]],
    excluded: &[bool],
    bias_z: f64,
    opts: &GyroAccelOptions,
) -> Option<GyroAccelBias> {
    if t_s.len() != accel.len()
        || t_s.len() != rate.len()
        || !(excluded.is_empty() || excluded.len() == t_s.len())
        || opts.node_samples < 2
    {
        return None;
    }
    let data = Data {
        t_s,
        accel,
        rate,
        excluded,
    };
    let (est, sums, iterations) = solve(data, bias_z, opts, RateMap::IDENTITY)?;
    let prior = prior_info(opts);
    let noise_cov = (sums.n + prior).try_inverse()?;
    let n_eff = sums.lag_sq.max(1e-300);
    let rho = (sums.lag_sum / n_eff).clamp(0.0, 0.98);
    let inflation = (1.0 + rho) / (1.0 - rho);
    let mut cov = noise_cov * inflation;
    let x0 = state(&est);
    // Consider terms: the gyro triad rotated about x and about y, and its scale factor.
    let eps = 1e-3;
    let perturbations = [
        (
            RateMap {
                rotation: exp_so3(&Vector3::new(eps, 0.0, 0.0)),
                scale: 1.0,
            },
            opts.gyro_misalignment_std_rad / eps,
        ),
        (
            RateMap {
                rotation: exp_so3(&Vector3::new(0.0, eps, 0.0)),
                scale: 1.0,
            },
            opts.gyro_misalignment_std_rad / eps,
        ),
        (
            RateMap {
                rotation: Matrix3::identity(),
                scale: 1.0 + eps,
            },
            opts.gyro_scale_std / eps,
        ),
    ];
    for (map, per_unit) in perturbations {
        if per_unit == 0.0 {
            continue;
        }
        let (e, _, _) = solve_from(data, bias_z, opts, map, est)?;
        let d = (state(&e) - x0) * per_unit;
        cov += d * d.transpose();
    }
    let cov = (cov + cov.transpose()) * 0.5;
    Some(GyroAccelBias {
        accel_bias_xy: [est.b.x, est.b.y],
        gyro_bias_rps: [est.bg.x, est.bg.y, est.bg.z],
        covariance: cov,
        noise_covariance: noise_cov,
        nodes: sums.nodes,
        rejected: sums.rejected,
        windows: sums.windows,
        turn_windows: sums.turn_windows,
        max_heading_span_rad: sums.max_span,
        residual_sigma_mps2: est.sigma.unwrap_or(f64::NAN),
        residual_correlation: rho,
        iterations,
    })
}

fn state(e: &Estimate) -> SVector<f64, 5> {
    SVector::<f64, 5>::new(e.b.x, e.b.y, e.bg.x, e.bg.y, e.bg.z)
}

fn prior_info(opts: &GyroAccelOptions) -> SMatrix<f64, 5, 5> {
    let a = 1.0 / (opts.accel_bias_prior_mps2 * opts.accel_bias_prior_mps2);
    let g = 1.0 / (opts.gyro_bias_prior_rps * opts.gyro_bias_prior_rps);
    SMatrix::<f64, 5, 5>::from_diagonal(&SVector::<f64, 5>::new(a, a, g, g, g))
}

fn solve(
    data: Data<'_>,
    bias_z: f64,
    opts: &GyroAccelOptions,
    map: RateMap,
) -> Option<(Estimate, PassSums, usize)> {
    let start = Estimate {
        b: Vector3::new(0.0, 0.0, bias_z),
        bg: Vector3::zeros(),
        sigma: None,
    };
    solve_from(data, bias_z, opts, map, start)
}

fn solve_from(
    data: Data<'_>,
    bias_z: f64,
    opts: &GyroAccelOptions,
    map: RateMap,
    start: Estimate,
) -> Option<(Estimate, PassSums, usize)> {
    let mut est = Estimate {
        b: Vector3::new(start.b.x, start.b.y, bias_z),
        ..start
    };
    let prior = prior_info(opts);
    let mut it = 0;
    while it < opts.max_iterations {
        it += 1;
        let sums = pass(data, opts, map, &est);
        if sums.windows == 0 || sums.nodes < 3 {
            return None;
        }
        // Gauss–Newton step with the prior pulling toward zero.
        let x = state(&est);
        let rhs = sums.r - prior * x;
        let step = (sums.n + prior).try_inverse()? * rhs;
        if step.iter().any(|v| !v.is_finite()) {
            return None;
        }
        est.b.x += step[0];
        est.b.y += step[1];
        est.bg += Vector3::new(step[2], step[3], step[4]);
        // The robust scale of this pass's residuals: the median of a 2-D Gaussian's
        // magnitude (Rayleigh) is σ·√(2 ln 2).
        let median = hist_median(&sums.hist);
        let sigma = (median / 1.177_410_022_515_474_6).max(1e-4);
        let gyro_step = step.fixed_rows::<3>(2).norm();
        let accel_step = step[0].abs().max(step[1].abs());
        if est.sigma.is_none() {
            // No rejection until the solution has converged without it: the first passes'
            // residuals are the unknown gyro bias's integral and the turn's 2·b_h, not
            // outliers, and a node rejected then would never be seen again.
            if (accel_step < 1e-3 && gyro_step < 1e-5) || 2 * it >= opts.max_iterations {
                est.sigma = Some(sigma);
            }
            continue;
        }
        est.sigma = Some(sigma);
        if accel_step < 1e-5 && gyro_step < 1e-7 {
            break;
        }
    }
    // The final sums at the final estimate (weights and rejection as used).
    let sums = pass(data, opts, map, &est);
    if sums.windows == 0 {
        return None;
    }
    Some((est, sums, it))
}

fn hist_median(h: &[u32; HIST_BINS]) -> f64 {
    let total: u64 = h.iter().map(|&c| u64::from(c)).sum();
    if total == 0 {
        return f64::NAN;
    }
    let mut acc = 0u64;
    for (i, &c) in h.iter().enumerate() {
        acc += u64::from(c);
        if 2 * acc >= total {
            return (i as f64 + 0.5) * HIST_BIN_MPS2;
        }
    }
    HIST_BINS as f64 * HIST_BIN_MPS2
}

/// One pass over the run: windows, nodes, the normal equations of the correction with each
/// window's gravity eliminated.
fn pass(data: Data<'_>, opts: &GyroAccelOptions, map: RateMap, est: &Estimate) -> PassSums {
    let mut sums = PassSums {
        n: SMatrix::zeros(),
        r: SVector::zeros(),
        nodes: 0,
        rejected: 0,
        windows: 0,
        turn_windows: 0,
        max_span: 0.0,
        hist: [0; HIST_BINS],
        lag_sum: 0.0,
        lag_sq: 0.0,
    };
    let n = data.t_s.len();
    let mut i = 0;
    while i + opts.node_samples <= n {
        // One window from sample i: integrate, collect nodes (two sub-passes: g_w, then the
        // normal equations; each re-integrates, nothing is stored).
        let Some(end) = window_end(data, i, opts, map, est) else {
            i += 1;
            continue;
        };
        window(data, (i, end), opts, map, est, &mut sums);
        i = end;
    }
    sums
}

fn corrected_rate(rate: &[f64; 3], map: RateMap, est: &Estimate) -> Vector3<f64> {
    map.rotation * Vector3::from(*rate) * map.scale - est.bg
}

fn finite3(v: &[f64; 3]) -> bool {
    v.iter().all(|x| x.is_finite())
}

/// The end (exclusive) of the window starting at `i`, or `None` when sample `i` cannot start
/// one (not finite, or followed by a gap).
fn window_end(
    Data { t_s, rate, .. }: Data<'_>,
    i: usize,
    opts: &GyroAccelOptions,
    map: RateMap,
    est: &Estimate,
) -> Option<usize> {
    let n = t_s.len();
    if !t_s[i].is_finite() || !finite3(&rate[i]) {
        return None;
    }
    let mut j = i + 1;
    let mut last_turn = f64::NEG_INFINITY;
    while j < n {
        let dt = t_s[j] - t_s[j - 1];
        if !(dt >= 0.0 && dt <= opts.max_gap_s && finite3(&rate[j])) {
            break;
        }
        let span = t_s[j] - t_s[i];
        if span >= opts.max_window_s {
            break;
        }
        let turning = |k: usize| corrected_rate(&rate[k], map, est).z.abs() >= opts.turn_rate_rps;
        if turning(j) {
            last_turn = t_s[j];
        } else if span >= opts.window_s
            && t_s[j] - last_turn >= opts.turn_settle_s
            // nor just before a turn: the quasi-static nodes before it belong to its window
            // (those while turning are not quasi-static)
            && !(j..n)
                .take_while(|&k| t_s[k] - t_s[j] < opts.turn_settle_s)
                .any(|k| finite3(&rate[k]) && turning(k))
        {
            break;
        }
        j += 1;
    }
    (j - i >= opts.node_samples).then_some(j)
}

/// Visits the window's quasi-static nodes in order.
fn for_nodes(
    Data {
        t_s,
        accel,
        rate,
        excluded,
    }: Data<'_>,
    (i, end): (usize, usize),
    opts: &GyroAccelOptions,
    map: RateMap,
    est: &Estimate,
    mut visit: impl FnMut(&Node),
) {
    let m = opts.node_samples;
    let mut c = Matrix3::identity();
    let mut sum_c = Matrix3::zeros();
    let mut yaw = 0.0;
    let mut k = i;
    while k + m <= end {
        // Node k..k+m: its centre sample's rotation; the samples' mean and spread.
        let centre = k + m / 2;
        let mut mean = Vector3::zeros();
        let mut sq = Vector3::zeros();
        let mut ok = true;
        for (j, s) in accel[k..k + m].iter().enumerate() {
            if !finite3(s) || excluded.get(k + j).copied().unwrap_or(false) {
                ok = false;
                break;
            }
            let v = Vector3::from(*s);
            mean += v;
            sq += v.component_mul(&v);
        }
        let mut node_c = Matrix3::identity();
        let mut node_sum = Matrix3::zeros();
        let mut node_yaw = 0.0;
        // The node's rate, first and second half (bias removed).
        let (mut w_first, mut w_second) = (Vector3::zeros(), Vector3::zeros());
        // Integrate from k to k+m, noting the state at the centre.
        for j in k..k + m {
            // Judged on the rates as read (not the consider terms' perturbed map), so that a
            // perturbation does not change which nodes count.
            let w = corrected_rate(&rate[j], RateMap::IDENTITY, est);
            if j < centre {
                w_first += w;
            } else {
                w_second += w;
            }
            if j == centre {
                node_c = c;
                node_sum = sum_c;
                node_yaw = yaw;
            }
            if j + 1 < end {
                let dt = t_s[j + 1] - t_s[j];
                let w = corrected_rate(&rate[j], map, est);
                c *= exp_so3(&(w * dt));
                sum_c += c * dt;
                yaw += w.z * dt;
            }
        }
        if ok {
            let mf = m as f64;
            mean /= mf;
            let var = (sq / mf - mean.component_mul(&mean)) * (mf / (mf - 1.0));
            let (n1, n2) = ((centre - k) as f64, (k + m - centre) as f64);
            let (w1, w2) = (w_first / n1, w_second / n2);
            let w_mean = (w_first + w_second) / mf;
            // NaN fails too.
            let still = w_mean.norm() <= opts.node_max_rate_rps
                && (w2 - w1).norm() <= opts.node_max_rate_change_rps;
            let quiet = still
                && var.x.max(0.0) <= opts.node_max_std_mps2 * opts.node_max_std_mps2
                && var.y.max(0.0) <= opts.node_max_std_mps2 * opts.node_max_std_mps2;
            if quiet {
                visit(&Node {
                    f: mean,
                    c: node_c,
                    gamma: node_c.transpose() * node_sum,
                    dt: t_s[centre] - t_s[i],
                    yaw: node_yaw,
                });
            }
        }
        k += m;
    }
}

fn window(
    data: Data<'_>,
    (i, end): (usize, usize),
    opts: &GyroAccelOptions,
    map: RateMap,
    est: &Estimate,
    sums: &mut PassSums,
) {
    let arw2 = opts.angle_random_walk_rad_per_sqrt_s * opts.angle_random_walk_rad_per_sqrt_s;
    let node_var = |n: &Node, g2: f64| {
        let s = est.sigma.unwrap_or(0.2);
        s * s + g2 * arw2 * n.dt
    };
    // Sub-pass 1: the window's gravity g_w = mean of C_k (f̄_k − b) over its nodes (those
    // within the rejection bound of the previous estimate's own g_w are not known yet: the
    // plain mean first, then the mean of the accepted).
    let mut g_sum = Vector3::zeros();
    let mut count = 0usize;
    for_nodes(data, (i, end), opts, map, est, |n| {
        g_sum += n.c * (n.f - est.b);
        count += 1;
    });
    if count < 3 {
        return;
    }
    let mut g_w = g_sum / count as f64;
    if let Some(s) = est.sigma {
        let mut g2 = Vector3::zeros();
        let mut c2 = 0usize;
        for_nodes(data, (i, end), opts, map, est, |n| {
            let e = n.f - est.b - n.c.transpose() * g_w;
            let u = (n.c.transpose() * g_w).normalize();
            let eh = e - u * u.dot(&e);
            if eh.norm() <= opts.reject_sigmas * s.max(float::sqrt(node_var(n, g_w.norm_squared())))
            {
                g2 += n.c * (n.f - est.b);
                c2 += 1;
            }
        });
        if c2 < 3 {
            return;
        }
        g_w = g2 / c2 as f64;
    }
    let g2n = g_w.norm_squared();
    // Sub-pass 2: the normal equations of (Δg_w, Δb_x, Δb_y, Δb_g).
    let mut ngg = Matrix3::zeros();
    let mut ngp = SMatrix::<f64, 3, 5>::zeros();
    let mut npp = SMatrix::<f64, 5, 5>::zeros();
    let mut rg = Vector3::zeros();
    let mut rp = SVector::<f64, 5>::zeros();
    let mut used = 0usize;
    let mut rejected = 0usize;
    let (mut yaw_min, mut yaw_max) = (f64::INFINITY, f64::NEG_INFINITY);
    let mut prev: Option<Vector3<f64>> = None;
    let mut lag_sum = 0.0;
    let mut lag_sq = 0.0;
    let mut hist = [0u32; HIST_BINS];
    for_nodes(data, (i, end), opts, map, est, |n| {
        let ct = n.c.transpose();
        let u = ct * g_w;
        let un = u.normalize();
        let e = n.f - est.b - u;
        let p = Matrix3::identity() - un * un.transpose();
        let eh = p * e;
        let var = node_var(n, g2n);
        let bin = ((eh.norm() / HIST_BIN_MPS2) as usize).min(HIST_BINS - 1);
        hist[bin] += 1;
        if let Some(s) = est.sigma
            && eh.norm() > opts.reject_sigmas * s.max(float::sqrt(var))
        {
            rejected += 1;
            prev = None;
            return;
        }
        used += 1;
        yaw_min = yaw_min.min(n.yaw);
        yaw_max = yaw_max.max(n.yaw);
        if let Some(q) = prev {
            lag_sum += q.dot(&eh);
            lag_sq += 0.5 * (q.norm_squared() + eh.norm_squared());
        }
        prev = Some(eh);
        // Weight: horizontal 1/var, along gravity 1/(100 var) (vertical vibration, b_z held).
        let w = p / var + un * un.transpose() / (100.0 * var);
        // Jacobian of e: −Cᵀ (g_w), −E (b_x, b_y), [u]× Γ (b_g).
        let jg = -ct;
        let mut jp = SMatrix::<f64, 3, 5>::zeros();
        jp[(0, 0)] = -1.0;
        jp[(1, 1)] = -1.0;
        let jb = skew(&u) * n.gamma;
        jp.fixed_view_mut::<3, 3>(0, 2).copy_from(&jb);
        ngg += jg.transpose() * w * jg;
        ngp += jg.transpose() * w * jp;
        npp += jp.transpose() * w * jp;
        rg -= jg.transpose() * w * e;
        rp -= jp.transpose() * w * e;
    });
    for (h, x) in sums.hist.iter_mut().zip(hist) {
        *h += x;
    }
    sums.rejected += rejected;
    if used < 3 {
        return;
    }
    let Some(inv) = ngg.try_inverse() else {
        return;
    };
    let red = npp - ngp.transpose() * inv * ngp;
    let rr = rp - ngp.transpose() * inv * rg;
    if red.iter().chain(rr.iter()).any(|v| !v.is_finite()) {
        return;
    }
    sums.n += red;
    sums.r += rr;
    sums.nodes += used;
    sums.windows += 1;
    let span = yaw_max - yaw_min;
    if span >= core::f64::consts::FRAC_PI_2 {
        sums.turn_windows += 1;
    }
    sums.max_span = sums.max_span.max(span);
    sums.lag_sum += lag_sum;
    sums.lag_sq += lag_sq;
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::expect_used)]
    use super::*;

    /// A level vehicle at rest, turned 180° about the vertical in 20 s (30–50 s), then at rest
    /// again, for 80 s at 20 Hz: times, specific force (gravity, the accelerometer bias `b`, a
    /// small pseudo-noise and `push` m/s² in the body from `push_s.0` to `push_s.1` s) and
    /// rates (with the gyro bias `bg`).
    #[allow(clippy::type_complexity)]
    fn half_turn(
        b: Vector3<f64>,
        bg: Vector3<f64>,
        push: Vector3<f64>,
        push_s: (f64, f64),
    ) -> (Vec<f64>, Vec<[f64; 3]>, Vec<[f64; 3]>) {
        let dt = 0.05;
        let n = 1600;
        let (mut t, mut f, mut w) = (vec![0.0; n], vec![[0.0; 3]; n], vec![[0.0; 3]; n]);
        let mut c = Matrix3::<f64>::identity();
        // Gravity in the body at the start: a small tilt.
        let g0 = Vector3::new(0.05, -0.03, -9.786);
        let mut seed = 12_345u64;
        let mut noise = || {
            // A small deterministic pseudo-noise (uniform, σ ≈ 0.003).
            seed = seed.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1);
            ((seed >> 11) as f64 / (1u64 << 53) as f64 - 0.5) * 0.01
        };
        for k in 0..n {
            let tk = k as f64 * dt;
            t[k] = tk;
            let g = c.transpose() * g0;
            let a = if tk >= push_s.0 && tk < push_s.1 {
                push
            } else {
                Vector3::zeros()
            };
            let fk = g + b + a + Vector3::new(noise(), noise(), noise());
            f[k] = [fk.x, fk.y, fk.z];
            let u = ((tk - 30.0) / 20.0).clamp(0.0, 1.0);
            let yaw_rate = if u > 0.0 && u < 1.0 {
                core::f64::consts::PI
                    * 0.5
                    * core::f64::consts::PI
                    * (core::f64::consts::PI * u).sin()
                    / 20.0
            } else {
                0.0
            };
            let omega = Vector3::new(0.0, 0.0, yaw_rate);
            let wk = omega + bg;
            w[k] = [wk.x, wk.y, wk.z];
            c *= exp_so3(&(omega * dt));
        }
        (t, f, w)
    }

    /// A level vehicle at rest, turned 180° about the vertical in 20 s, then at rest again,
    /// with a horizontal accelerometer bias and a gyro bias: both are found, the accelerometer
    /// bias within its σ, and its σ far below the prior.
    #[test]
    fn a_half_turn_determines_the_horizontal_accelerometer_bias() {
        let b = Vector3::new(0.3, -0.2, 0.05);
        let bg = Vector3::new(0.004, -0.003, 0.002);
        let (mut t, f, w) = half_turn(b, bg, Vector3::zeros(), (0.0, 0.0));
        // Two samples read together carry the same host time (a serial read holding two
        // frames): the window goes on through them.
        t[799] = t[800];
        let r = gyro_accel_bias(&t, &f, &w, b.z, &GyroAccelOptions::default()).unwrap();
        assert!(r.max_heading_span_rad > 170f64.to_radians(), "{r:?}");
        let sx = r.covariance[(0, 0)].sqrt();
        let sy = r.covariance[(1, 1)].sqrt();
        assert!(r.turn_windows >= 1, "{r:?}");
        assert!(
            (r.accel_bias_xy[0] - b.x).abs() < 4.0 * sx
                && (r.accel_bias_xy[1] - b.y).abs() < 4.0 * sy,
            "{r:?}"
        );
        assert!(sx.max(sy) < 0.05, "{r:?}");
        assert!((r.gyro_bias_rps[0] - bg.x).abs() < 2e-4, "{r:?}");
    }

    /// A steady push along the body's x axis before the turn (a car accelerating gently in a
    /// straight line: still in rotation, its specific force steady) reads as accelerometer
    /// bias; with those samples excluded (the GPS saw the speed change) the bias is found.
    #[test]
    fn samples_seen_accelerating_are_kept_out_of_the_nodes() {
        let b = Vector3::new(0.3, -0.2, 0.05);
        let bg = Vector3::new(0.004, -0.003, 0.002);
        let push = (1.0, 29.0);
        let (t, f, w) = half_turn(b, bg, Vector3::new(0.3, 0.0, 0.0), push);
        let opts = GyroAccelOptions::default();
        let within = |r: &GyroAccelBias| {
            (0..2).all(|i| {
                let s = r.covariance[(i, i)].sqrt();
                (r.accel_bias_xy[i] - [b.x, b.y][i]).abs() < 4.0 * s
            })
        };
        let taken = gyro_accel_bias(&t, &f, &w, b.z, &opts).unwrap();
        assert!(!within(&taken), "the push should read as bias: {taken:?}");
        let excluded: Vec<bool> = t.iter().map(|&s| s >= push.0 && s < push.1).collect();
        let r = gyro_accel_bias_excluding(&t, &f, &w, &excluded, b.z, &opts).unwrap();
        assert!(r.turn_windows >= 1, "{r:?}");
        assert!(within(&r), "{r:?}");
        // A mask of the wrong length is refused, not read past its end.
        assert!(gyro_accel_bias_excluding(&t, &f, &w, &excluded[1..], b.z, &opts).is_none());
    }

    /// Straight and still: the horizontal accelerometer bias cannot be told from a tilt, and
    /// stays at its prior σ.
    #[test]
    fn without_a_turn_the_horizontal_bias_stays_at_its_prior() {
        let n = 1200;
        let t: [f64; 1200] = core::array::from_fn(|k| k as f64 * 0.05);
        let f = [[0.2, 0.1, -9.78]; 1200];
        let w = [[0.001, 0.002, 0.0]; 1200];
        let opts = GyroAccelOptions::default();
        let r = gyro_accel_bias(&t[..n], &f, &w, 0.0, &opts).unwrap();
        assert_eq!(r.turn_windows, 0);
        assert!(
            r.covariance[(0, 0)].sqrt() > 0.5 * opts.accel_bias_prior_mps2,
            "{r:?}"
        );
    }

    /// A head 0.3 m off the axis of a table that rests 10 s, then spins about the vertical
    /// without pause: the centripetal acceleration `ω² r` is fixed in the body, a horizontal
    /// bias to the gravity comparison, and the spread within a node does not show it. The
    /// spinning nodes are not quasi-static, so no window compares gravity across a turn (the
    /// caller then takes another path) instead of a bias off by `ω² r`.
    #[test]
    fn a_spinning_head_off_the_axis_gives_no_turn() {
        let dt = 0.05;
        let n = 2400;
        let r = Vector3::new(0.3, 0.0, 0.0);
        let g0 = Vector3::new(0.0, 0.0, -9.786);
        let bg = Vector3::new(0.01, -0.005, 0.02); // 1.1°/s about z: rest nodes still pass
        let (mut t, mut f, mut w) = (vec![0.0; n], vec![[0.0; 3]; n], vec![[0.0; 3]; n]);
        let mut c = Matrix3::<f64>::identity();
        for k in 0..n {
            let tk = k as f64 * dt;
            t[k] = tk;
            let rate = (((tk - 10.0) / 2.0).clamp(0.0, 1.0)) * 20f64.to_radians();
            let omega = Vector3::new(0.0, 0.0, rate);
            let centripetal = omega.cross(&omega.cross(&r));
            let fk = c.transpose() * g0 + centripetal;
            f[k] = [fk.x, fk.y, fk.z];
            let wk = omega + bg;
            w[k] = [wk.x, wk.y, wk.z];
            c *= exp_so3(&(omega * dt));
        }
        let opts = GyroAccelOptions::default();
        let res = gyro_accel_bias(&t, &f, &w, 0.0, &opts);
        assert!(res.is_none_or(|r| r.turn_windows == 0), "{res:?}");
        // Without the stillness test the spinning nodes are taken, and the centripetal
        // acceleration is read as a bias.
        let loose = GyroAccelOptions {
            node_max_rate_rps: f64::INFINITY,
            node_max_rate_change_rps: f64::INFINITY,
            ..opts
        };
        let r0 = gyro_accel_bias(&t, &f, &w, 0.0, &loose).unwrap();
        assert!(r0.turn_windows >= 1, "{r0:?}");
    }

    #[test]
    fn mismatched_or_empty_input_is_refused() {
        let opts = GyroAccelOptions::default();
        assert!(gyro_accel_bias(&[0.0], &[], &[], 0.0, &opts).is_none());
        assert!(gyro_accel_bias(&[], &[], &[], 0.0, &opts).is_none());
        let t = [0.0, f64::NAN, 0.1];
        let v = [[f64::NAN; 3]; 3];
        assert!(gyro_accel_bias(&t, &v, &v, 0.0, &opts).is_none());
    }
}
