//! The maximum-likelihood step (docs/calibration.md §1.6): Levenberg–Marquardt on the radial
//! residual `r_k = ‖L⁻¹(m_k − o)‖ − H_k`, with per-sample reference magnitude `H_k`, per-sample
//! σ_k and robust IRLS weights. Every pass streams over the caller's samples; nothing is stored
//! per sample.

use nalgebra::{Cholesky, SMatrix, SVector};

use super::kernel::Buffered;
use super::model::{CalibrationParams, Shape};
use super::robust::{RobustLoss, mad_sigma};
use super::{CalibError, Magnitudes, ReferenceSigma, ResidualStats, Sigmas};
use crate::float;

/// 9 parameters plus the common reference-magnitude error (index 9).
pub(crate) const NP: usize = 10;
pub(crate) const REF: usize = 9;
pub(crate) type Mat10 = SMatrix<f64, NP, NP>;
pub(crate) type Vec10 = SVector<f64, NP>;

/// Which residual: the 3-axis magnitude, or the 2-axis horizontal magnitude (planar model).
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) enum ResidualKind {
    Full3,
    /// `H_h,k = H_k·cos I`.
    Planar {
        cos_inclination: f64,
    },
}

#[derive(Clone, Copy, Debug)]
pub(crate) struct Problem<'a> {
    pub samples: &'a [[f64; 3]],
    pub reference: Magnitudes<'a>,
    pub sigma: Sigmas<'a>,
    pub kind: ResidualKind,
    pub reference_sigma: ReferenceSigma,
    /// Use every `stride`-th sample (1: all). Early rounds run on a subset of large data sets.
    pub stride: usize,
}

/// What one pass over the samples returns.
#[derive(Clone, Copy, Debug)]
pub(crate) struct PassSums {
    /// `Σ ω J Jᵀ` over the requested columns (cost units: `ω = w(z)/(σ_eff s)²`).
    pub normal: Mat10,
    /// `Σ ω σ_m² Σ_i (∂J/∂m_i)(∂J/∂m_i)ᵀ`: the part of `normal` that the measurement noise
    /// alone contributes in expectation, because `J` is evaluated at noisy samples (only when
    /// [`Weighting::noise_information`] is set; zero otherwise). See [`PassSums::honest_information`].
    pub noise_normal: Mat10,
    /// `Σ ω r J`.
    pub gradient: Vec10,
    /// `Σ ρ(z)`.
    pub cost: f64,
    /// `Σ (r/σ_eff)²` (not robust).
    pub chi2: f64,
    /// Samples used (finite, non-degenerate).
    pub used: usize,
    /// Samples with `|z| > OUTLIER_Z`.
    pub outliers: usize,
    /// Mean, std, max |r| of the radial residuals in data units.
    pub stats: ResidualStats,
    /// The calibrated field's unit directions' sums (3-axis residual, with
    /// [`Weighting::noise_information`]; empty otherwise), for the direction spread.
    pub directions: DirectionSums,
}

/// `Σ uuᵀ`, `Σ u` and the count of the calibrated field's unit directions `u = h/|h|`, summed in
/// sample order exactly as `calib::direction_spread` sums them, so that the final pass gives
/// its result to the bit without a pass of its own.
#[derive(Clone, Copy, Debug)]
pub(crate) struct DirectionSums {
    pub outer: nalgebra::Matrix3<f64>,
    pub sum: nalgebra::Vector3<f64>,
    pub n: usize,
}

impl DirectionSums {
    pub(crate) fn new() -> Self {
        Self {
            outer: nalgebra::Matrix3::zeros(),
            sum: nalgebra::Vector3::zeros(),
            n: 0,
        }
    }

    /// Adds the direction of `h` (finite, non-zero: what the passes use).
    #[inline(always)]
    pub(crate) fn push(&mut self, h: &[f64; 3]) {
        let v = nalgebra::Vector3::new(h[0], h[1], h[2]);
        let u = v / v.norm();
        self.outer += u * u.transpose();
        self.sum += u;
        self.n += 1;
    }
}

/// Most batches of [`BatchScores`].
pub(crate) const MAX_SCORE_BATCHES: usize = 16;

/// Each consecutive batch's score `G_b` and information `F_b` from one pass
/// ([`Problem::pass_batched`]), for the scores' scatter.
#[derive(Clone, Copy, Debug)]
pub(crate) struct BatchScores {
    /// Batches asked for (≤ [`MAX_SCORE_BATCHES`]).
    pub batches: usize,
    f: [Mat10; MAX_SCORE_BATCHES],
    g: [Vec10; MAX_SCORE_BATCHES],
    /// Batches with at least one sample used (the first `m` entries).
    m: usize,
}

impl BatchScores {
    pub fn new(batches: usize) -> Self {
        BatchScores {
            batches: batches.clamp(1, MAX_SCORE_BATCHES),
            f: [Mat10::zeros(); MAX_SCORE_BATCHES],
            g: [Vec10::zeros(); MAX_SCORE_BATCHES],
            m: 0,
        }
    }

    fn clear(&mut self) {
        self.m = 0;
    }

    fn push(&mut self, f: Mat10, g: &[f64; NP]) {
        if self.m < MAX_SCORE_BATCHES {
            self.f[self.m] = f;
            self.g[self.m] = Vec10::from(*g);
            self.m += 1;
        }
    }

    /// The scores' scatter over the batches, for the covariance of residuals correlated in
    /// time (docs/calibration.md §1.5), on the `estimated` columns.
    ///
    /// Returns `(S, E₀)`: `S = Σ (G_b − Ḡ)(G_b − Ḡ)ᵀ`, the batch-means estimate of the scores'
    /// long-run covariance, and `E₀`, what `S` is in expectation when the residuals are
    /// independent: `Σ F_b − 2 F_b A⁻¹ F_b + F_b A⁻¹ F A⁻¹ F_b` with `A⁻¹ = a_inv` the
    /// covariance of the solution and `F = information` (`Σ F_b` on the estimated columns; the
    /// fit absorbs part of each batch's score, more where a batch alone determines a
    /// parameter, as one pose of a table does). `None` with fewer than `batches / 2` batches.
    pub fn scatter(
        &self,
        estimated: &[bool; NP],
        a_inv: &Mat10,
        information: &Mat10,
    ) -> Option<(Mat10, Mat10)> {
        let mut s_sum = Mat10::zeros();
        let mut g_sum = Vec10::zeros();
        let mut e0 = Mat10::zeros();
        for b in 0..self.m {
            let fb = Mat10::from_fn(|i, j| {
                if estimated[i] && estimated[j] {
                    self.f[b][(i, j)]
                } else {
                    0.0
                }
            });
            let g = Vec10::from_fn(|i, _| if estimated[i] { self.g[b][i] } else { 0.0 });
            s_sum += g * g.transpose();
            g_sum += g;
            let x = fb * a_inv;
            e0 += fb - 2.0 * x * fb + x * information * x.transpose();
        }
        let m = self.m;
        if 2 * m < self.batches || m < 2 {
            return None;
        }
        s_sum -= g_sum * g_sum.transpose() / m as f64;
        let sym = |a: Mat10| (a + a.transpose()) * 0.5;
        Some((sym(s_sum), sym(e0)))
    }
}

/// What [`Problem::gradient_pass`] returns.
#[derive(Clone, Copy, Debug)]
pub(crate) struct GradientSums {
    /// `Σ ω r J` (as [`PassSums::gradient`]).
    pub gradient: Vec10,
    /// `Σ ρ(z)`.
    pub cost: f64,
    /// Samples used.
    pub used: usize,
}

/// A standardised residual beyond this counts as an outlier in the reports (3σ: 0.27 % of
/// normal data).
pub(crate) const OUTLIER_Z: f64 = 3.0;

/// Relative step of the central differences of the Jacobian in the measured axes (the Jacobian
/// is smooth at the scale of the field; truncation and rounding both stay ≲ 1e-8).
const NOISE_FD_STEP: f64 = 1e-5;

/// The noise part is removed with this many standard deviations of its own sampling
/// fluctuation to spare (a χ²₁ sum: relative σ √(2/N)), so that a sum of noise alone never
/// counts as information.
const NOISE_MARGIN_SIGMAS: f64 = 3.0;

impl PassSums {
    /// The information the data's geometry carries: `normal` minus its noise-only part
    /// ([`PassSums::noise_normal`], with a margin for its fluctuation), projected onto the
    /// positive semi-definite cone. At a single static pose the noisy directions scatter by
    /// σ/H around the true one, which alone gives `normal` a spurious curvature `N/H²` in the
    /// perpendicular bias: σ ≈ H/√N, "observed" for large N though nothing is.
    pub fn honest_information(&self) -> Mat10 {
        let margin = 1.0 + NOISE_MARGIN_SIGMAS * float::sqrt(2.0 / self.used.max(1) as f64);
        // Clamped in the Jacobi-scaled (unit diagonal) frame, so that units do not matter.
        let mut scale = Vec10::zeros();
        for i in 0..NP {
            let d = self.normal[(i, i)];
            scale[i] = if d > 0.0 && d.is_finite() {
                1.0 / float::sqrt(d)
            } else {
                1.0
            };
        }
        let dm = Mat10::from_diagonal(&scale);
        let m = dm * (self.normal - self.noise_normal * margin) * dm;
        let m = (m + m.transpose()) * 0.5;
        if m.iter().any(|v| !v.is_finite()) {
            return self.normal;
        }
        let eig = nalgebra::SymmetricEigen::new(m);
        let mut d = eig.eigenvalues;
        for v in d.iter_mut() {
            *v = v.max(0.0);
        }
        let inv = Mat10::from_diagonal(&scale.map(|s| 1.0 / s));
        inv * (eig.eigenvectors * Mat10::from_diagonal(&d) * eig.eigenvectors.transpose()) * inv
    }
}

/// Per-pass settings.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Weighting {
    pub loss: RobustLoss,
    /// The robust scale `s` (standardised residuals are `r/(σ_eff s)`).
    pub scale: f64,
    /// Multiplier of σ_eff in the `E‖h + ε‖ ≈ H + σ²/H` bias correction (0 disables it).
    pub noise_bias_sigma: f64,
    /// Normal matrix from the loss curvature (Newton, for iterating) rather than the IRLS
    /// weights (for the covariance).
    pub newton: bool,
    /// Also accumulate [`PassSums::noise_normal`] (six extra residual evaluations per sample:
    /// only for the information matrices that judge observability).
    pub noise_information: bool,
}

struct Sample {
    r: f64,
    sigma_eff: f64,
    jac: [f64; NP],
    /// The 3-axis residual's intermediates (zero for the planar one): `h = L⁻¹(m − o)`,
    /// `u = h/|h|`, `1/|h|`, `w = L⁻ᵀu`, for [`Problem::jacobian_derivative`].
    h: [f64; 3],
    u: [f64; 3],
    inv_n: f64,
    w: [f64; 3],
}

/// Two samples' 3-axis residual intermediates ([`Problem::full3_pairs`]): `h = L⁻¹(m − o)`,
/// `n = |h|`, `w = L⁻ᵀh/n`, `σ_eff`, `H` and `r = n − target`, lane by lane.
#[derive(Clone, Copy)]
struct Full3Pair {
    h0: [f64; 2],
    h1: [f64; 2],
    h2: [f64; 2],
    n: [f64; 2],
    w0: [f64; 2],
    w1: [f64; 2],
    w2: [f64; 2],
    sigma_eff: [f64; 2],
    big_h: [f64; 2],
    r: [f64; 2],
}

impl Problem<'_> {
    // Inlined into each pass so the sample never goes through memory.
    #[inline(always)]
    fn evaluate(
        &self,
        k: usize,
        m: [f64; 3],
        p: &[f64; 9],
        shape: &Shape,
        noise_bias_sigma: f64,
        want_jac: bool,
    ) -> Option<Sample> {
        let big_h = self.reference.get(k);
        let sigma = self.sigma.get(k);
        let mut jac = [0.0; NP];
        match self.kind {
            ResidualKind::Full3 => {
                let h = shape.solve_lower([m[0] - p[0], m[1] - p[1], m[2] - p[2]]);
                let n = float::sqrt(h[0] * h[0] + h[1] * h[1] + h[2] * h[2]);
                if !(n > 0.0) || !n.is_finite() {
                    return None;
                }
                let inv_n = 1.0 / n;
                let u = [h[0] * inv_n, h[1] * inv_n, h[2] * inv_n];
                let w = shape.solve_upper_transposed(u);
                let wn = float::sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2]);
                let sigma_eff = sigma * wn;
                let e = noise_bias_sigma * sigma_eff;
                let target = if e > 0.0 {
                    float::sqrt(big_h * big_h + 2.0 * e * e)
                } else {
                    big_h
                };
                let r = n - target;
                if want_jac {
                    let (b, c) = (p[4], p[5]);
                    jac[0] = -w[0];
                    jac[1] = -w[1];
                    jac[2] = -w[2];
                    jac[3] = -w[0] * h[0];
                    jac[4] = -w[1] * (shape.sin_rho * h[0] + shape.cos_rho * h[1]);
                    jac[5] = -w[2]
                        * (shape.sin_lambda * h[0]
                            + shape.sin_phi * shape.cos_lambda * h[1]
                            + shape.cos_phi * shape.cos_lambda * h[2]);
                    jac[6] = -w[1] * b * (shape.cos_rho * h[0] - shape.sin_rho * h[1]);
                    jac[7] = -w[2]
                        * c
                        * shape.cos_lambda
                        * (shape.cos_phi * h[1] - shape.sin_phi * h[2]);
                    jac[8] = -w[2]
                        * c
                        * (shape.cos_lambda * h[0]
                            - shape.sin_lambda * (shape.sin_phi * h[1] + shape.cos_phi * h[2]));
                    jac[REF] = match self.reference_sigma {
                        ReferenceSigma::Relative(_) => -big_h,
                        _ => -1.0,
                    };
                }
                Some(Sample {
                    r,
                    sigma_eff,
                    jac,
                    h,
                    u,
                    inv_n,
                    w,
                })
            }
            ResidualKind::Planar { cos_inclination } => {
                let (a, b) = (p[3], p[4]);
                let bs = b * shape.sin_rho;
                let bc = b * shape.cos_rho;
                let h0 = (m[0] - p[0]) / a;
                let h1 = (m[1] - p[1] - bs * h0) / bc;
                let n = float::hypot(h0, h1);
                if !(n > 0.0) || !n.is_finite() {
                    return None;
                }
                let (u0, u1) = (h0 / n, h1 / n);
                let w1 = u1 / bc;
                let w0 = (u0 - bs * w1) / a;
                let sigma_eff = sigma * float::hypot(w0, w1);
                let hh = big_h * cos_inclination;
                let e = noise_bias_sigma * sigma_eff;
                let target = if e > 0.0 {
                    float::sqrt(hh * hh + e * e)
                } else {
                    hh
                };
                let r = n - target;
                if want_jac {
                    jac[0] = -w0;
                    jac[1] = -w1;
                    jac[3] = -w0 * h0;
                    jac[4] = -w1 * (shape.sin_rho * h0 + shape.cos_rho * h1);
                    jac[6] = -w1 * b * (shape.cos_rho * h0 - shape.sin_rho * h1);
                    jac[REF] = match self.reference_sigma {
                        ReferenceSigma::Relative(_) => -hh,
                        _ => -cos_inclination,
                    };
                }
                Some(Sample {
                    r,
                    sigma_eff,
                    jac,
                    h: [0.0; 3],
                    u: [0.0; 3],
                    inv_n: 0.0,
                    w: [0.0; 3],
                })
            }
        }
    }

    /// `∂J/∂m_a` of the 3-axis residual's Jacobian row at `smp`, analytically, for the
    /// direction `dh = L⁻¹ e_a`: `du = (I − uuᵀ) dh / |h|`, `dw = L⁻ᵀ du`, and each entry of
    /// `J` (a component of `w` times a linear form in `h`) by the product rule. The central
    /// differences the planar residual still uses approximate this to `O(step²)`.
    #[inline(always)]
    fn jacobian_derivative(smp: &Sample, dh: &[f64; 3], p: &[f64; 9], shape: &Shape) -> [f64; NP] {
        let (h, u, w) = (&smp.h, &smp.u, &smp.w);
        let ud = u[0] * dh[0] + u[1] * dh[1] + u[2] * dh[2];
        let du = [
            (dh[0] - u[0] * ud) * smp.inv_n,
            (dh[1] - u[1] * ud) * smp.inv_n,
            (dh[2] - u[2] * ud) * smp.inv_n,
        ];
        let dw = shape.solve_upper_transposed(du);
        let (b, c) = (p[4], p[5]);
        let (sr, cr) = (shape.sin_rho, shape.cos_rho);
        let (sp, cp) = (shape.sin_phi, shape.cos_phi);
        let (sl, cl) = (shape.sin_lambda, shape.cos_lambda);
        let x4 = |h: &[f64; 3]| sr * h[0] + cr * h[1];
        let x5 = |h: &[f64; 3]| sl * h[0] + sp * cl * h[1] + cp * cl * h[2];
        let x6 = |h: &[f64; 3]| b * (cr * h[0] - sr * h[1]);
        let x7 = |h: &[f64; 3]| c * cl * (cp * h[1] - sp * h[2]);
        let x8 = |h: &[f64; 3]| c * (cl * h[0] - sl * (sp * h[1] + cp * h[2]));
        let mut d = [0.0; NP];
        d[0] = -dw[0];
        d[1] = -dw[1];
        d[2] = -dw[2];
        d[3] = -(dw[0] * h[0] + w[0] * dh[0]);
        d[4] = -(dw[1] * x4(h) + w[1] * x4(dh));
        d[5] = -(dw[2] * x5(h) + w[2] * x5(dh));
        d[6] = -(dw[1] * x6(h) + w[1] * x6(dh));
        d[7] = -(dw[2] * x7(h) + w[2] * x7(dh));
        d[8] = -(dw[2] * x8(h) + w[2] * x8(dh));
        d
    }

    /// One pass: residuals, cost and (for the `columns` set) the weighted normal equations.
    pub fn pass(
        &self,
        params: &CalibrationParams,
        columns: &[bool; NP],
        weighting: &Weighting,
    ) -> PassSums {
        self.pass_batched(params, columns, weighting, None)
    }

    /// [`Self::pass`], which with `scores` also keeps each of `scores.batches` consecutive
    /// batches' score `G_b = Σ ω r J` and information `F_b = Σ ω J Jᵀ` (all ten columns), for
    /// [`BatchScores::scatter`]: the score scatter then costs no pass of its own. The pass's
    /// own sums are [`Self::pass`]'s to the bit.
    pub fn pass_batched(
        &self,
        params: &CalibrationParams,
        columns: &[bool; NP],
        weighting: &Weighting,
        mut scores: Option<&mut BatchScores>,
    ) -> PassSums {
        let p = params.to_array();
        let shape = Shape::new(params);
        let want_jac = columns.iter().any(|c| *c);
        // The full 10×10 upper triangle (columns not asked for are dropped afterwards).
        let mut normal: Buffered = Buffered::new();
        // Three vectors per sample, four samples per sweep of the sum.
        let mut noise: Buffered<12> = Buffered::new();
        let mut grad = [0.0f64; NP];
        let (mut cost, mut chi2) = (0.0, 0.0);
        let (mut used, mut outliers) = (0usize, 0usize);
        let mut acc = StatsAcc::default();
        let mut directions = DirectionSums::new();
        let keep_directions =
            weighting.noise_information && matches!(self.kind, ResidualKind::Full3);
        let inv_s = 1.0 / weighting.scale;
        // L⁻¹ e_a, the direction h moves in when m_a does (the 3-axis residual's noise part).
        let dh = [
            shape.solve_lower([1.0, 0.0, 0.0]),
            shape.solve_lower([0.0, 1.0, 0.0]),
            shape.solve_lower([0.0, 0.0, 1.0]),
        ];
        let n = self.samples.len();
        let stride = self.stride.max(1);
        let batch_len = match scores.as_deref_mut() {
            Some(b) => {
                b.clear();
                n.div_ceil(b.batches.max(1)).max(1)
            }
            None => n.max(1),
        };
        // The running sums are those of one sweep (the same order as without batches); a
        // batch's information is the difference of the running sum at its ends, its score is
        // summed on its own.
        let track = scores.is_some();
        let mut g_batch = [0.0f64; NP];
        let mut before = Mat10::zeros();
        for a in (0..n).step_by(batch_len) {
            let e = a.saturating_add(batch_len).min(n);
            let used_before = used;
            // The batch's first strided sample.
            let first = a.div_ceil(stride).saturating_mul(stride);
            for k in (first..e).step_by(stride) {
                let m = self.samples[k];
                let Some(smp) =
                    self.evaluate(k, m, &p, &shape, weighting.noise_bias_sigma, want_jac)
                else {
                    continue;
                };
                used += 1;
                acc.push(smp.r);
                if keep_directions {
                    directions.push(&smp.h);
                }
                let zs = smp.r / smp.sigma_eff;
                chi2 += zs * zs;
                let z = zs * inv_s;
                if z.abs() > OUTLIER_Z {
                    outliers += 1;
                }
                cost += weighting.loss.rho(z);
                if want_jac {
                    let inv = inv_s / smp.sigma_eff;
                    let omega = weighting.loss.weight(z) * inv * inv;
                    let curv = if weighting.newton {
                        weighting.loss.curvature(z) * inv * inv
                    } else {
                        omega
                    };
                    let or = omega * smp.r;
                    let j = &smp.jac;
                    for i in 0..NP {
                        grad[i] += or * j[i];
                    }
                    if track {
                        for i in 0..NP {
                            g_batch[i] += or * j[i];
                        }
                    }
                    normal.add(curv, j);
                    if weighting.noise_information {
                        let sigma_m = self.sigma.get(k) * weighting.scale;
                        let c = omega * sigma_m * sigma_m;
                        if let ResidualKind::Full3 = self.kind {
                            noise.add_same::<3>(c, |a| {
                                Self::jacobian_derivative(&smp, &dh[a], &p, &shape)
                            });
                        } else {
                            // Central differences of the Jacobian row in each measured axis.
                            let step = NOISE_FD_STEP
                                * (float::sqrt(m[0] * m[0] + m[1] * m[1] + m[2] * m[2])
                                    + self.reference.get(k));
                            for axis in 0..3 {
                                let (mut mp, mut mm) = (m, m);
                                mp[axis] += step;
                                mm[axis] -= step;
                                let (Some(a), Some(b)) = (
                                    self.evaluate(
                                        k,
                                        mp,
                                        &p,
                                        &shape,
                                        weighting.noise_bias_sigma,
                                        true,
                                    ),
                                    self.evaluate(
                                        k,
                                        mm,
                                        &p,
                                        &shape,
                                        weighting.noise_bias_sigma,
                                        true,
                                    ),
                                ) else {
                                    continue;
                                };
                                let mut d = [0.0; NP];
                                for i in 0..NP {
                                    d[i] = (a.jac[i] - b.jac[i]) / (2.0 * step);
                                }
                                noise.add(c, &d);
                            }
                        }
                    }
                }
            }
            if let Some(b) = scores.as_deref_mut()
                && used > used_before
            {
                let sum = normal.sum();
                let after = Mat10::from_fn(|i, j| sum.get(i, j));
                b.push(after - before, &g_batch);
                before = after;
                g_batch = [0.0; NP];
            }
        }
        let normal = normal.sum();
        let noise = noise.sum();
        let mut n = Mat10::zeros();
        let mut nn = Mat10::zeros();
        for i in 0..NP {
            for j in i..NP {
                if columns[i] && columns[j] {
                    n[(i, j)] = normal.get(i, j);
                    n[(j, i)] = normal.get(i, j);
                    nn[(i, j)] = noise.get(i, j);
                    nn[(j, i)] = noise.get(i, j);
                }
            }
            if !columns[i] {
                grad[i] = 0.0;
            }
        }
        PassSums {
            normal: n,
            noise_normal: nn,
            gradient: Vec10::from(grad),
            cost,
            chi2,
            used,
            outliers,
            stats: acc.finish(),
            directions,
        }
    }

    /// Each usable sample's index, residual `r`, effective σ (`σ_k |L⁻ᵀu|`) and Jacobian row
    /// (all ten columns) at `params`, in sample order (every `stride`-th), evaluated as the
    /// passes evaluate them: for sums of the caller's own ([`super::path`]).
    pub(crate) fn for_each_sample(
        &self,
        params: &CalibrationParams,
        noise_bias_sigma: f64,
        mut f: impl FnMut(usize, f64, f64, &[f64; NP]),
    ) {
        let p = params.to_array();
        let shape = Shape::new(params);
        for k in (0..self.samples.len()).step_by(self.stride.max(1)) {
            if let Some(smp) = self.evaluate(k, self.samples[k], &p, &shape, noise_bias_sigma, true)
            {
                f(k, smp.r, smp.sigma_eff, &smp.jac);
            }
        }
    }

    /// Residual `r`, effective σ and Jacobian row (all ten columns) of sample `k`'s reference
    /// and σ at any point `m`, evaluated as the passes evaluate a sample: for
    /// [`super::bias_correction`], which evaluates around each sample's projection.
    #[inline(always)]
    pub(crate) fn residual_at(
        &self,
        k: usize,
        m: [f64; 3],
        p: &[f64; 9],
        shape: &Shape,
        noise_bias_sigma: f64,
    ) -> Option<(f64, f64, [f64; NP])> {
        self.evaluate(k, m, p, shape, noise_bias_sigma, true)
            .map(|s| (s.r, s.sigma_eff, s.jac))
    }

    /// The gradient `Σ ψ(z)·∂z/∂p` and cost `Σ ρ(z)` alone, no normal matrix: what the
    /// quasi-Newton iterations of [`levenberg_marquardt`] need from the full data. The
    /// gradient is [`Problem::pass`]'s (`ω r = ψ(z)/(σ_eff s)`, the same sum without the
    /// division of the weight).
    pub fn gradient_pass(
        &self,
        params: &CalibrationParams,
        columns: &[bool; NP],
        weighting: &Weighting,
    ) -> GradientSums {
        let mut out = match self.kind {
            ResidualKind::Full3 => match (self.reference, self.sigma) {
                (Magnitudes::Constant(h), Sigmas::Constant(s)) => {
                    self.gradient_full3_loss(params, weighting, |_| h, |_| s)
                }
                (Magnitudes::Constant(h), Sigmas::Unknown) => {
                    self.gradient_full3_loss(params, weighting, |_| h, |_| 1.0)
                }
                (Magnitudes::PerSample(_), Sigmas::Unknown) => {
                    self.gradient_full3_loss(params, weighting, |k| self.reference.get(k), |_| 1.0)
                }
                _ => self.gradient_full3_loss(
                    params,
                    weighting,
                    |k| self.reference.get(k),
                    |k| self.sigma.get(k),
                ),
            },
            ResidualKind::Planar { .. } => self.gradient_generic(params, weighting),
        };
        for i in 0..NP {
            if !columns[i] {
                out.gradient[i] = 0.0;
            }
        }
        out
    }

    /// The 3-axis residual of every `stride`-th sample, two samples side by side (lanes the
    /// compiler pairs into SIMD), each lane's arithmetic [`Self::evaluate`]'s operation for
    /// operation: `f(two, pair)` for each pair, where without `two` only lane 0 is a sample
    /// (the last of an odd count). A lane with `!(n > 0)` or `n` not finite is to be skipped.
    #[inline(always)]
    fn full3_pairs(
        &self,
        p: &[f64; 9],
        shape: &Shape,
        nb: f64,
        reference: impl Fn(usize) -> f64,
        sigma: impl Fn(usize) -> f64,
        mut f: impl FnMut(bool, &Full3Pair),
    ) {
        let (l10, l20, l21) = (shape.l[(1, 0)], shape.l[(2, 0)], shape.l[(2, 1)]);
        let [k0, k1, k2] = shape.inv_diag;
        let stride = self.stride.max(1);
        let count = self.samples.len().div_ceil(stride);
        let lane = |k: usize| {
            let m = self.samples[k];
            (m, reference(k), sigma(k))
        };
        let mut k = 0;
        for pair in 0..=count / 2 {
            let (ka, kb) = (k, k + stride);
            let two = pair < count / 2;
            let last = !two && count % 2 == 1;
            if !(two || last) {
                break;
            }
            let (ma, ha, sa) = lane(ka);
            let (mb, hb, sb) = if two { lane(kb) } else { (ma, ha, sa) };
            k += 2 * stride;
            let big_h = [ha, hb];
            let h0 = [(ma[0] - p[0]) * k0, (mb[0] - p[0]) * k0];
            let h1 = [
                (ma[1] - p[1] - l10 * h0[0]) * k1,
                (mb[1] - p[1] - l10 * h0[1]) * k1,
            ];
            let h2 = [
                (ma[2] - p[2] - l20 * h0[0] - l21 * h1[0]) * k2,
                (mb[2] - p[2] - l20 * h0[1] - l21 * h1[1]) * k2,
            ];
            let n = [
                float::sqrt(h0[0] * h0[0] + h1[0] * h1[0] + h2[0] * h2[0]),
                float::sqrt(h0[1] * h0[1] + h1[1] * h1[1] + h2[1] * h2[1]),
            ];
            let inv_n = [1.0 / n[0], 1.0 / n[1]];
            let w2 = [h2[0] * inv_n[0] * k2, h2[1] * inv_n[1] * k2];
            let w1 = [
                (h1[0] * inv_n[0] - l21 * w2[0]) * k1,
                (h1[1] * inv_n[1] - l21 * w2[1]) * k1,
            ];
            let w0 = [
                (h0[0] * inv_n[0] - l10 * w1[0] - l20 * w2[0]) * k0,
                (h0[1] * inv_n[1] - l10 * w1[1] - l20 * w2[1]) * k0,
            ];
            let sigma_eff = [
                sa * float::sqrt(w0[0] * w0[0] + w1[0] * w1[0] + w2[0] * w2[0]),
                sb * float::sqrt(w0[1] * w0[1] + w1[1] * w1[1] + w2[1] * w2[1]),
            ];
            let e = [nb * sigma_eff[0], nb * sigma_eff[1]];
            let target = [
                if e[0] > 0.0 {
                    float::sqrt(big_h[0] * big_h[0] + 2.0 * e[0] * e[0])
                } else {
                    big_h[0]
                },
                if e[1] > 0.0 {
                    float::sqrt(big_h[1] * big_h[1] + 2.0 * e[1] * e[1])
                } else {
                    big_h[1]
                },
            ];
            let r = [n[0] - target[0], n[1] - target[1]];
            f(
                two,
                &Full3Pair {
                    h0,
                    h1,
                    h2,
                    n,
                    w0,
                    w1,
                    w2,
                    sigma_eff,
                    big_h,
                    r,
                },
            );
        }
    }

    /// [`Self::gradient_pass`] of the 3-axis residual, with `H_k` and `σ_k` from closures so
    /// that a constant one costs nothing per sample. Each Jacobian entry is a component of
    /// `w = L⁻ᵀu` times a linear form in `h` ([`Self::evaluate`]), so the loop sums
    /// `g·w_a·(1, h)` (10 sums) and the forms are applied once at the end.
    #[inline(always)]
    fn gradient_full3_loss(
        &self,
        params: &CalibrationParams,
        weighting: &Weighting,
        reference: impl Fn(usize) -> f64,
        sigma: impl Fn(usize) -> f64,
    ) -> GradientSums {
        // The loss's ψ and ρ as closures of the one loss in use: no match per sample.
        match weighting.loss {
            RobustLoss::None => {
                self.gradient_full3(params, weighting, reference, sigma, |z| z, |z| 0.5 * z * z)
            }
            RobustLoss::Huber { c } => {
                let f = RobustLoss::Huber { c };
                self.gradient_full3(
                    params,
                    weighting,
                    reference,
                    sigma,
                    move |z| f.psi(z),
                    move |z| f.rho(z),
                )
            }
            f @ RobustLoss::Tukey { .. } => self.gradient_full3(
                params,
                weighting,
                reference,
                sigma,
                move |z| f.psi(z),
                move |z| f.rho(z),
            ),
        }
    }

    /// [`Self::gradient_full3_loss`] for one loss, given as its `ψ` and `ρ`.
    #[inline(always)]
    fn gradient_full3(
        &self,
        params: &CalibrationParams,
        weighting: &Weighting,
        reference: impl Fn(usize) -> f64,
        sigma: impl Fn(usize) -> f64,
        psi: impl Fn(f64) -> f64,
        rho: impl Fn(f64) -> f64,
    ) -> GradientSums {
        let p = params.to_array();
        let shape = Shape::new(params);
        let inv_s = 1.0 / weighting.scale;
        let nb = weighting.noise_bias_sigma;
        let relative = matches!(self.reference_sigma, ReferenceSigma::Relative(_));
        // Σ g w₀, Σ g w₀ h₀; Σ g w₁ (1, h₀, h₁); Σ g w₂ (1, h₀, h₁, h₂); Σ g ∂r/∂(ref); Σ ρ:
        // each as two partial sums, of the even and of the odd samples.
        let mut acc = [[0.0f64; 2]; 11];
        let mut used = 0usize;
        self.full3_pairs(&p, &shape, nb, reference, sigma, |two, x| {
            let Full3Pair {
                h0,
                h1,
                h2,
                n,
                w0,
                w1,
                w2,
                sigma_eff,
                big_h,
                r,
            } = *x;
            let inv = [inv_s / sigma_eff[0], inv_s / sigma_eff[1]];
            let z = [r[0] * inv[0], r[1] * inv[1]];
            let g = [psi(z[0]) * inv[0], psi(z[1]) * inv[1]];
            let ok = [
                n[0] > 0.0 && n[0].is_finite(),
                n[1] > 0.0 && n[1].is_finite(),
            ];
            // Lane l of each sum takes the samples of lane l: both at once when both are used
            // (nearly always), else one at a time.
            let add = |l: usize, acc: &mut [[f64; 2]; 11]| {
                let g = g[l];
                let (g0, g1, g2) = (g * w0[l], g * w1[l], g * w2[l]);
                acc[0][l] += g0;
                acc[1][l] += g0 * h0[l];
                acc[2][l] += g1;
                acc[3][l] += g1 * h0[l];
                acc[4][l] += g1 * h1[l];
                acc[5][l] += g2;
                acc[6][l] += g2 * h0[l];
                acc[7][l] += g2 * h1[l];
                acc[8][l] += g2 * h2[l];
                acc[9][l] += if relative { g * big_h[l] } else { g };
                acc[10][l] += rho(z[l]);
            };
            if two && ok[0] && ok[1] {
                used += 2;
                add(0, &mut acc);
                add(1, &mut acc);
            } else {
                for l in 0..if two { 2 } else { 1 } {
                    if ok[l] {
                        used += 1;
                        add(l, &mut acc);
                    }
                }
            }
        });
        let sum = |i: usize| acc[i][0] + acc[i][1];
        let s0 = [sum(0), sum(1)];
        let s1 = [sum(2), sum(3), sum(4)];
        let s2 = [sum(5), sum(6), sum(7), sum(8)];
        let (s_ref, cost) = (sum(9), sum(10));
        // The Jacobian's forms (see `evaluate`), applied to the sums.
        let (b, c) = (p[4], p[5]);
        let (sr, cr) = (shape.sin_rho, shape.cos_rho);
        let (sp, cp) = (shape.sin_phi, shape.cos_phi);
        let (sl, cl) = (shape.sin_lambda, shape.cos_lambda);
        let mut grad = [0.0; NP];
        grad[0] = -s0[0];
        grad[1] = -s1[0];
        grad[2] = -s2[0];
        grad[3] = -s0[1];
        grad[4] = -(sr * s1[1] + cr * s1[2]);
        grad[5] = -(sl * s2[1] + sp * cl * s2[2] + cp * cl * s2[3]);
        grad[6] = -b * (cr * s1[1] - sr * s1[2]);
        grad[7] = -c * cl * (cp * s2[2] - sp * s2[3]);
        grad[8] = -c * (cl * s2[1] - sl * (sp * s2[2] + cp * s2[3]));
        grad[REF] = -s_ref;
        GradientSums {
            gradient: Vec10::from(grad),
            cost,
            used,
        }
    }

    /// [`Self::gradient_pass`] through [`Self::evaluate`] (the planar residual).
    fn gradient_generic(&self, params: &CalibrationParams, weighting: &Weighting) -> GradientSums {
        let p = params.to_array();
        let shape = Shape::new(params);
        let mut grad = [0.0f64; NP];
        let mut cost = 0.0;
        let mut used = 0usize;
        let inv_s = 1.0 / weighting.scale;
        for k in (0..self.samples.len()).step_by(self.stride.max(1)) {
            let Some(smp) = self.evaluate(
                k,
                self.samples[k],
                &p,
                &shape,
                weighting.noise_bias_sigma,
                true,
            ) else {
                continue;
            };
            used += 1;
            let inv = inv_s / smp.sigma_eff;
            let z = smp.r * inv;
            cost += weighting.loss.rho(z);
            let g = weighting.loss.psi(z) * inv;
            for i in 0..NP {
                grad[i] += g * smp.jac[i];
            }
        }
        GradientSums {
            gradient: Vec10::from(grad),
            cost,
            used,
        }
    }

    /// The scores' scatter over consecutive batches of samples (in their order: time, for a
    /// run), for the covariance of residuals correlated in time (docs/calibration.md §1.5).
    ///
    /// With `ω_k`, `J_k` as in [`Problem::pass`] (the `estimated` columns only), each batch `b`
    /// gives its score `G_b = Σ ω r J` and its information `F_b = Σ ω J Jᵀ`. Returns
    /// `(S, E₀)`: `S = Σ (G_b − Ḡ)(G_b − Ḡ)ᵀ`, the batch-means estimate of the scores' long-run
    /// covariance, and `E₀`, what `S` is in expectation when the residuals are independent:
    /// `Σ F_b − 2 F_b A⁻¹ F_b + F_b A⁻¹ F A⁻¹ F_b` with `A⁻¹ = a_inv` the covariance of the
    /// solution and `F = Σ F_b` (the fit absorbs part of each batch's score, more where a batch
    /// alone determines a parameter, as one pose of a table does). `None` with fewer than
    /// `batches / 2` batches.
    ///
    /// `information` is `F` itself, on the `estimated` columns: the data information of the
    /// pass that found `params` with this weighting ([`Problem::pass`]), which is the sum of the
    /// batches' `F_b` (to rounding), so one sweep over the samples suffices.
    #[cfg(test)]
    pub fn score_scatter(
        &self,
        params: &CalibrationParams,
        estimated: &[bool; NP],
        weighting: &Weighting,
        a_inv: &Mat10,
        information: &Mat10,
        batches: usize,
    ) -> Option<(Mat10, Mat10)> {
        let p = params.to_array();
        let shape = Shape::new(params);
        let n = self.samples.len();
        let batch_len = n.div_ceil(batches.max(1)).max(1);
        let inv_s = 1.0 / weighting.scale;
        let mut s_sum = Mat10::zeros();
        let mut g_sum = Vec10::zeros();
        let f_total = information;
        let mut f_b: Buffered = Buffered::new();
        let mut g_b = [0.0f64; NP];
        let mut used_b = 0usize;
        let mut e0 = Mat10::zeros();
        let mut m = 0usize;
        let mut batch_end = batch_len;
        let stride = self.stride.max(1);
        for k in (0..n).step_by(stride) {
            let next = k + stride;
            if let Some(smp) = self.evaluate(
                k,
                self.samples[k],
                &p,
                &shape,
                weighting.noise_bias_sigma,
                true,
            ) {
                let z = smp.r / smp.sigma_eff * inv_s;
                let inv = inv_s / smp.sigma_eff;
                let omega = weighting.loss.weight(z) * inv * inv;
                let mut j = smp.jac;
                for i in 0..NP {
                    if !estimated[i] {
                        j[i] = 0.0;
                    }
                }
                f_b.add(omega, &j);
                for i in 0..NP {
                    g_b[i] += omega * smp.r * j[i];
                }
                used_b += 1;
            }
            if next >= batch_end || next >= n {
                while batch_end <= next {
                    batch_end = batch_end.saturating_add(batch_len);
                }
                if used_b == 0 {
                    continue;
                }
                let sum = f_b.sum();
                let mut fb = Mat10::zeros();
                for i in 0..NP {
                    for c in 0..NP {
                        fb[(i, c)] = sum.get(i, c);
                    }
                }
                let g = Vec10::from(g_b);
                s_sum += g * g.transpose();
                g_sum += g;
                let x = fb * a_inv;
                e0 += fb - 2.0 * x * fb + x * f_total * x.transpose();
                m += 1;
                f_b = Buffered::new();
                g_b = [0.0; NP];
                used_b = 0;
            }
        }
        if 2 * m < batches || m < 2 {
            return None;
        }
        s_sum -= g_sum * g_sum.transpose() / m as f64;
        let sym = |a: Mat10| (a + a.transpose()) * 0.5;
        Some((sym(s_sum), sym(e0)))
    }

    /// The MAD scale of the standardised residuals `r/σ_eff` at `params`, using `scratch`
    /// (length ≥ number of samples).
    pub fn robust_scale(
        &self,
        params: &CalibrationParams,
        noise_bias_sigma: f64,
        scratch: &mut [f64],
    ) -> Result<f64, CalibError> {
        let n = self.samples.len();
        if scratch.len() < n {
            return Err(CalibError::ScratchTooSmall {
                got: scratch.len(),
                need: n,
            });
        }
        let p = params.to_array();
        let shape = Shape::new(params);
        let mut used = 0;
        if let ResidualKind::Full3 = self.kind {
            let nb = noise_bias_sigma;
            let mut put = |two: bool, x: &Full3Pair| {
                let z = [x.r[0] / x.sigma_eff[0], x.r[1] / x.sigma_eff[1]];
                for l in 0..if two { 2 } else { 1 } {
                    if x.n[l] > 0.0 && x.n[l].is_finite() {
                        scratch[used] = z[l];
                        used += 1;
                    }
                }
            };
            match (self.reference, self.sigma) {
                (Magnitudes::Constant(h), Sigmas::Constant(s)) => {
                    self.full3_pairs(&p, &shape, nb, |_| h, |_| s, &mut put)
                }
                (Magnitudes::Constant(h), Sigmas::Unknown) => {
                    self.full3_pairs(&p, &shape, nb, |_| h, |_| 1.0, &mut put)
                }
                _ => self.full3_pairs(
                    &p,
                    &shape,
                    nb,
                    |k| self.reference.get(k),
                    |k| self.sigma.get(k),
                    &mut put,
                ),
            }
        } else {
            for k in (0..n).step_by(self.stride.max(1)) {
                if let Some(s) =
                    self.evaluate(k, self.samples[k], &p, &shape, noise_bias_sigma, false)
                {
                    scratch[used] = s.r / s.sigma_eff;
                    used += 1;
                }
            }
        }
        mad_sigma(&mut scratch[..used]).ok_or(CalibError::TooFewSamples { got: used, need: 1 })
    }
}

#[derive(Default)]
struct StatsAcc {
    n: usize,
    mean: f64,
    m2: f64,
    max_abs: f64,
}

impl StatsAcc {
    #[inline]
    fn push(&mut self, r: f64) {
        self.n += 1;
        let d = r - self.mean;
        self.mean += d / self.n as f64;
        self.m2 += d * (r - self.mean);
        self.max_abs = self.max_abs.max(r.abs());
    }
    fn finish(&self) -> ResidualStats {
        ResidualStats {
            mean: self.mean,
            std: if self.n > 1 {
                float::sqrt(self.m2 / (self.n - 1) as f64)
            } else {
                0.0
            },
            max_abs: self.max_abs,
            samples: self.n,
        }
    }
}

/// Solves `(N_EE + μ·diag N_EE) δ = −g_E` for the `estimated` columns; `None` if singular.
pub(crate) fn damped_step(sums: &PassSums, estimated: &[bool; NP], mu: f64) -> Option<Vec10> {
    damped_solve(&sums.normal, &sums.gradient, estimated, mu)
}

/// [`damped_step`] for a normal matrix and gradient given apart.
fn damped_solve(
    normal: &Mat10,
    gradient: &Vec10,
    estimated: &[bool; NP],
    mu: f64,
) -> Option<Vec10> {
    let mut a = Mat10::identity();
    let mut rhs = Vec10::zeros();
    for i in 0..NP {
        if !estimated[i] {
            continue;
        }
        rhs[i] = -gradient[i];
        for j in 0..NP {
            if estimated[j] {
                a[(i, j)] = normal[(i, j)];
            }
        }
        let d = normal[(i, i)];
        if !(d > 0.0) {
            return None;
        }
        a[(i, i)] = d * (1.0 + mu);
    }
    // Equilibrate: parameters differ by many orders of magnitude (bias in nT vs angles in rad).
    let mut scale = Vec10::from_element(1.0);
    for i in 0..NP {
        if estimated[i] {
            scale[i] = 1.0 / float::sqrt(a[(i, i)]);
        }
    }
    for i in 0..NP {
        rhs[i] *= scale[i];
        for j in 0..NP {
            a[(i, j)] *= scale[i] * scale[j];
        }
    }
    let chol = Cholesky::new(a)?;
    let mut x = chol.solve(&rhs);
    for i in 0..NP {
        x[i] = if estimated[i] { x[i] * scale[i] } else { 0.0 };
    }
    x.iter().all(|v| v.is_finite()).then_some(x)
}

/// Outcome of a Levenberg–Marquardt run.
#[derive(Clone, Copy, Debug)]
pub(crate) struct LmResult {
    pub params: CalibrationParams,
    pub iterations: u32,
}

/// Squared step length in σ units (`δᵀ F δ`) below which the iteration stops: a step of 1e-4 σ
/// changes no statistic, and with σ floored for noise-free data it is still ≪ 1e-9 absolute.
const STEP_TOLERANCE: f64 = 1e-8;
/// Relative rounding of a cost summed over many samples: steps predicting less than this
/// fraction of the cost cannot be told from rounding (matters at N ≳ 10⁶).
const ROUNDING_TOLERANCE: f64 = 1e-13;
/// A step of at most 1e-2 σ that fails to lower the cost ends the iteration.
const REJECTED_STEP_TOLERANCE: f64 = 1e-4;
/// Damping beyond which no descent direction exists (the problem is singular there).
const MAX_DAMPING: f64 = 1e10;

/// A Gaussian prior of the parameters (MAP refinement): nominal values and inverse variances
/// (0: no prior on that parameter). It adds `½ Σ (p − nominal)²/σ²` to the cost.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct PriorTerm {
    pub nominal: [f64; 9],
    pub inv_var: [f64; 9],
}

impl PriorTerm {
    /// Adds the prior's cost, gradient and curvature on the requested columns.
    pub fn add_to(&self, sums: &mut PassSums, params: &CalibrationParams, columns: &[bool; NP]) {
        let a = params.to_array();
        for i in 0..9 {
            if columns[i] && self.inv_var[i] > 0.0 {
                let d = a[i] - self.nominal[i];
                sums.normal[(i, i)] += self.inv_var[i];
                sums.gradient[i] += self.inv_var[i] * d;
                sums.cost += 0.5 * self.inv_var[i] * d * d;
            }
        }
    }

    /// [`Self::add_to`] for a gradient pass: the prior's cost and gradient.
    fn add_to_gradient(
        &self,
        sums: &mut GradientSums,
        params: &CalibrationParams,
        columns: &[bool; NP],
    ) {
        let a = params.to_array();
        for i in 0..9 {
            if columns[i] && self.inv_var[i] > 0.0 {
                let d = a[i] - self.nominal[i];
                sums.gradient[i] += self.inv_var[i] * d;
                sums.cost += 0.5 * self.inv_var[i] * d * d;
            }
        }
    }

    /// The prior's curvature on the requested columns.
    fn add_curvature(&self, normal: &mut Mat10, columns: &[bool; NP]) {
        for i in 0..9 {
            if columns[i] && self.inv_var[i] > 0.0 {
                normal[(i, i)] += self.inv_var[i];
            }
        }
    }
}

/// Samples (about) of the strided subset whose normal matrix stands in for the full data's in
/// the quasi-Newton iterations of [`levenberg_marquardt`]: its relative sampling error, a few
/// percent, is the factor by which each step shrinks the distance to the minimum.
const HESSIAN_SAMPLES: usize = 10_000;

/// Quasi-Newton steps before the plain iteration takes over from where they stopped.
const QUASI_NEWTON_MAX_STEPS: u32 = 12;

/// A step that raises the cost is still taken if the step after it is shorter than this
/// fraction of it (in length): the iteration contracts towards the root.
const QUASI_NEWTON_REFRESH_RATIO: f64 = 0.25;

/// Steps shrinking by at least this factor each (in length) are in the contraction regime: the
/// last one is taken without a pass to check it.
const QUASI_NEWTON_BLIND_CONTRACTION: f64 = 0.1;

/// Damping beyond which a quasi-Newton step that still fails hands over to the plain iteration.
const QUASI_NEWTON_MAX_DAMPING: f64 = 1e-2;

enum QuasiNewton {
    Converged(LmResult),
    /// Handed over at this point after this many iterations.
    HandOver(CalibrationParams, u32),
}

/// Minimises the cost of `problem` (with the MAP prior) over the `estimated` parameters
/// from `start`: Levenberg–Marquardt, its steps stopped once they are a small fraction of the
/// parameters' σ.
///
/// On more than `2 × HESSIAN_SAMPLES` samples the iterations are quasi-Newton: the normal
/// matrix comes from an evenly strided subset of about `HESSIAN_SAMPLES` samples (scaled to the
/// full count), and the full data give only the gradient and cost (no 10×10 update per
/// sample). The fixed point is the same (zero gradient of the full cost), and so is the
/// stopping rule; each step shrinks the distance to the minimum by about the subset matrix's
/// relative error. The matrix is formed again where the steps stop shrinking, and the plain
/// iteration (full normal matrices) takes over if the steps still fail.
pub(crate) fn levenberg_marquardt(
    problem: &Problem<'_>,
    start: CalibrationParams,
    estimated: &[bool; 9],
    weighting: &Weighting,
    max_iterations: u32,
    prior: Option<&PriorTerm>,
) -> Result<LmResult, CalibError> {
    let n = problem.samples.len().div_ceil(problem.stride.max(1));
    let sub_stride = n / HESSIAN_SAMPLES;
    if sub_stride < 2 {
        return plain_levenberg_marquardt(
            problem,
            start,
            estimated,
            weighting,
            max_iterations,
            prior,
        );
    }
    match quasi_newton(
        problem,
        start,
        estimated,
        weighting,
        max_iterations,
        prior,
        sub_stride,
    )? {
        QuasiNewton::Converged(r) => Ok(r),
        QuasiNewton::HandOver(p, done) => {
            let r = plain_levenberg_marquardt(
                problem,
                p,
                estimated,
                weighting,
                max_iterations.saturating_sub(done).max(1),
                prior,
            )?;
            Ok(LmResult {
                params: r.params,
                iterations: done + r.iterations,
            })
        }
    }
}

fn quasi_newton(
    problem: &Problem<'_>,
    start: CalibrationParams,
    estimated: &[bool; 9],
    weighting: &Weighting,
    max_iterations: u32,
    prior: Option<&PriorTerm>,
    sub_stride: usize,
) -> Result<QuasiNewton, CalibError> {
    let mut columns = [false; NP];
    columns[..9].copy_from_slice(estimated);
    let sub = Problem {
        stride: problem.stride.max(1).saturating_mul(sub_stride),
        ..*problem
    };
    let gradient_at = |p: &CalibrationParams| {
        let mut g = problem.gradient_pass(p, &columns, weighting);
        if let Some(t) = prior {
            t.add_to_gradient(&mut g, p, &columns);
        }
        g
    };
    // The subset's normal matrix at `p`, scaled to the `used` samples of the full data.
    let matrix_at = |p: &CalibrationParams, used: usize| -> Option<Mat10> {
        let s = sub.pass(p, &columns, weighting);
        if s.used == 0 {
            return None;
        }
        let mut m = s.normal * (used as f64 / s.used as f64);
        if let Some(t) = prior {
            t.add_curvature(&mut m, &columns);
        }
        Some(m)
    };
    let mut p = start;
    let mut g = gradient_at(&p);
    if g.used < estimated.iter().filter(|e| **e).count() {
        return Err(CalibError::TooFewSamples {
            got: g.used,
            need: 9,
        });
    }
    let Some(mut m) = matrix_at(&p, g.used) else {
        return Ok(QuasiNewton::HandOver(p, 0));
    };
    let mut fresh = true;
    let mut mu = 1e-6;
    let mut iterations = 0;
    // The length² of the step taken last (∞: none yet).
    let mut previous = f64::INFINITY;
    // The step at `p` and its length² in σ units (`δᵀ M δ`).
    let step = |m: &Mat10, g: &GradientSums, mu: f64| {
        damped_solve(m, &g.gradient, &columns, mu).map(|d| (d, (d.transpose() * m * d)[(0, 0)]))
    };
    let Some(mut current) = step(&m, &g, mu) else {
        return Ok(QuasiNewton::HandOver(p, 0));
    };
    while iterations < max_iterations.min(QUASI_NEWTON_MAX_STEPS) {
        iterations += 1;
        let (delta, predicted) = current;
        let tolerance = STEP_TOLERANCE.max(ROUNDING_TOLERANCE * g.cost);
        if predicted < tolerance {
            return Ok(QuasiNewton::Converged(LmResult {
                params: p,
                iterations,
            }));
        }
        let mut trial = p.to_array();
        for i in 0..9 {
            trial[i] += delta[i];
        }
        let trial = CalibrationParams::from_array(trial);
        // Steadily contracting, and the step after this one would be below the tolerance: take
        // this one without a pass to check it (what is left after it is about `contraction`
        // times its length, below the plain iteration's stopping error of √tolerance σ).
        let contraction2 = predicted / previous;
        if previous.is_finite()
            && contraction2 < QUASI_NEWTON_BLIND_CONTRACTION * QUASI_NEWTON_BLIND_CONTRACTION
            && contraction2 * predicted < tolerance
            && trial.is_valid()
        {
            return Ok(QuasiNewton::Converged(LmResult {
                params: trial,
                iterations,
            }));
        }
        if trial.is_valid() {
            let gt = gradient_at(&trial);
            let next = step(&m, &gt, mu);
            // Accepted if the cost falls, or if the next step is much shorter: the iteration
            // solves the estimating equations (zero of the Gauss–Newton gradient, which treats
            // σ_eff as given), whose root sits a fraction of σ from the cost's own minimum, so
            // near the root a step towards it may raise the cost a little.
            let contracts = next.is_some_and(|(_, q)| {
                q < QUASI_NEWTON_REFRESH_RATIO * QUASI_NEWTON_REFRESH_RATIO * predicted
            });
            if let Some(next) = next
                && gt.used == g.used
                && (contracts || gt.cost <= g.cost * (1.0 + 1e-14) + f64::MIN_POSITIVE)
            {
                p = trial;
                g = gt;
                previous = predicted;
                current = next;
                mu = (mu * 0.1).max(1e-12);
                fresh = false;
                continue;
            }
        }
        if predicted < REJECTED_STEP_TOLERANCE {
            return Ok(QuasiNewton::Converged(LmResult {
                params: p,
                iterations,
            }));
        }
        // The stand-in matrix no longer describes the cost here: form it again at `p`; if it
        // was just formed, damp the step.
        if fresh {
            mu *= 10.0;
            if mu > QUASI_NEWTON_MAX_DAMPING {
                return Ok(QuasiNewton::HandOver(p, iterations));
            }
        } else {
            let Some(fresh_m) = matrix_at(&p, g.used) else {
                return Ok(QuasiNewton::HandOver(p, iterations));
            };
            m = fresh_m;
            fresh = true;
        }
        previous = f64::INFINITY;
        let Some(s) = step(&m, &g, mu) else {
            return Ok(QuasiNewton::HandOver(p, iterations));
        };
        current = s;
    }
    Ok(QuasiNewton::HandOver(p, iterations))
}

/// Levenberg–Marquardt with the full normal matrix at every step.
fn plain_levenberg_marquardt(
    problem: &Problem<'_>,
    start: CalibrationParams,
    estimated: &[bool; 9],
    weighting: &Weighting,
    max_iterations: u32,
    prior: Option<&PriorTerm>,
) -> Result<LmResult, CalibError> {
    let mut columns = [false; NP];
    columns[..9].copy_from_slice(estimated);
    let pass = |p: &CalibrationParams| {
        let mut sums = problem.pass(p, &columns, weighting);
        if let Some(t) = prior {
            t.add_to(&mut sums, p, &columns);
        }
        sums
    };
    let mut p = start;
    let mut sums = pass(&p);
    if sums.used < estimated.iter().filter(|e| **e).count() {
        return Err(CalibError::TooFewSamples {
            got: sums.used,
            need: 9,
        });
    }
    let mut mu = 1e-6;
    let mut iterations = 0;
    while iterations < max_iterations {
        iterations += 1;
        let Some(delta) = damped_step(&sums, &columns, mu) else {
            mu *= 10.0;
            if mu > MAX_DAMPING {
                return Err(CalibError::Degenerate {
                    what: "refinement: normal matrix singular",
                });
            }
            continue;
        };
        // The step's length in σ units (Mahalanobis): once it is a small fraction of the
        // parameters' own uncertainty, further steps only chase rounding.
        let predicted = (delta.transpose() * sums.normal * delta)[(0, 0)];
        if predicted < STEP_TOLERANCE.max(ROUNDING_TOLERANCE * sums.cost) {
            break;
        }
        let mut trial = p.to_array();
        for i in 0..9 {
            trial[i] += delta[i];
        }
        let trial = CalibrationParams::from_array(trial);
        if trial.is_valid() {
            let new_sums = pass(&trial);
            if new_sums.used == sums.used
                && new_sums.cost <= sums.cost * (1.0 + 1e-14) + f64::MIN_POSITIVE
            {
                p = trial;
                sums = new_sums;
                mu = (mu * 0.1).max(1e-12);
                continue;
            }
        }
        // A rejected step this short means the cost difference is down to rounding.
        if predicted < REJECTED_STEP_TOLERANCE {
            break;
        }
        mu *= 10.0;
        if mu > MAX_DAMPING {
            break;
        }
    }
    if !p.is_valid() {
        return Err(CalibError::NoConvergence);
    }
    Ok(LmResult {
        params: p,
        iterations,
    })
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    /// 60 000 noisy samples over the sphere (a Fibonacci lattice, noise from a fixed LCG with
    /// a few gross outliers), with the truth of the benches.
    fn sphere_samples(n: usize) -> (CalibrationParams, Vec<[f64; 3]>) {
        let truth = CalibrationParams {
            bias: Vector3::new(-2593.0, 261.7, -3346.0),
            scale: Vector3::new(1.03, 0.98, 1.01),
            misalignment_rad: Vector3::new(0.02, -0.015, 0.03),
        };
        let mut state = 0x2545_f491_4f6c_dd1du64;
        let mut uniform = move || {
            state = state
                .wrapping_mul(6_364_136_223_846_793_005)
                .wrapping_add(1_442_695_040_888_963_407);
            ((state >> 11) as f64 + 0.5) / (1u64 << 53) as f64
        };
        let samples = (0..n)
            .map(|k| {
                let z = 1.0 - (2 * k + 1) as f64 / n as f64;
                let r = (1.0 - z * z).sqrt();
                let a = k as f64 * 2.399_963_229_728_653;
                let m = truth.distort(&(23_000.0 * Vector3::new(r * a.cos(), r * a.sin(), z)));
                // Sums of four uniforms: σ = 10 nT, light tails; 1 % outliers of 300 nT.
                let mut e = [0.0; 3];
                for v in &mut e {
                    *v = (0..4).map(|_| uniform() - 0.5).sum::<f64>() * 10.0 * 3.0f64.sqrt();
                }
                let outlier = if uniform() < 0.01 { 300.0 } else { 0.0 };
                [m.x + e[0] + outlier, m.y + e[1], m.z + e[2]]
            })
            .collect();
        (truth, samples)
    }

    /// Length² in σ units of the full Gauss–Newton step at `p` (exact normal matrix).
    fn full_step(problem: &Problem<'_>, p: &CalibrationParams, w: &Weighting) -> f64 {
        let mut columns = [true; NP];
        columns[REF] = false;
        let sums = problem.pass(p, &columns, w);
        let d = damped_step(&sums, &columns, 0.0).unwrap();
        (d.transpose() * sums.normal * d)[(0, 0)]
    }

    /// On more samples than the subset matrix needs, the quasi-Newton iteration (gradients
    /// of the full data, the normal matrix of a strided subset) ends at the root of the
    /// full data's estimating equations: the exact Gauss–Newton step there is below 1e-3 σ,
    /// for Huber, Tukey and least squares, from a start tens of σ away; and the plain
    /// iteration agrees with it.
    #[test]
    fn quasi_newton_reaches_the_root_of_the_full_data() {
        let (truth, samples) = sphere_samples(60_000);
        let problem = Problem {
            samples: &samples,
            reference: Magnitudes::Constant(23_000.0),
            sigma: Sigmas::Constant(10.0),
            kind: ResidualKind::Full3,
            reference_sigma: ReferenceSigma::None,
            stride: 1,
        };
        assert!(
            samples.len() / HESSIAN_SAMPLES >= 2,
            "the quasi-Newton path is taken"
        );
        let mut start = truth;
        start.bias.x += 3.0;
        start.scale.y *= 1.0 + 3e-4;
        start.misalignment_rad.z += 5e-4;
        for loss in [RobustLoss::HUBER, RobustLoss::TUKEY, RobustLoss::None] {
            let w = Weighting {
                loss,
                scale: 1.0,
                noise_bias_sigma: 1.0,
                newton: true,
                noise_information: false,
            };
            assert!(
                full_step(&problem, &start, &w) > 100.0,
                "{loss:?}: start far off"
            );
            let qn = levenberg_marquardt(&problem, start, &[true; 9], &w, 50, None).unwrap();
            let step = full_step(&problem, &qn.params, &w);
            assert!(
                step < 1e-6,
                "{loss:?}: Gauss–Newton step² at the end {step:e}"
            );
            let plain =
                plain_levenberg_marquardt(&problem, start, &[true; 9], &w, 50, None).unwrap();
            let mut columns = [true; NP];
            columns[REF] = false;
            let f = problem.pass(&qn.params, &columns, &w).normal;
            let d = Vec10::from_fn(|i, _| {
                if i < 9 {
                    plain.params.to_array()[i] - qn.params.to_array()[i]
                } else {
                    0.0
                }
            });
            let apart = (d.transpose() * f * d)[(0, 0)];
            assert!(
                apart < 1e-2,
                "{loss:?}: plain and quasi-Newton apart by {apart:e} σ²"
            );
        }
    }

    /// The batch scores kept by the final pass give the scatter a separate sweep over the
    /// samples gives (the sweep the covariance used before), and the pass's own sums are
    /// those of a pass without batches, to the bit.
    #[test]
    fn batch_scores_of_the_pass_equal_a_separate_sweep() {
        let (truth, samples) = sphere_samples(5_000);
        for stride in [1, 3] {
            let problem = Problem {
                samples: &samples,
                reference: Magnitudes::Constant(23_000.0),
                sigma: Sigmas::Constant(10.0),
                kind: ResidualKind::Full3,
                reference_sigma: ReferenceSigma::Relative(0.01),
                stride,
            };
            let w = Weighting {
                loss: RobustLoss::HUBER,
                scale: 1.1,
                noise_bias_sigma: 1.0,
                newton: false,
                noise_information: false,
            };
            let mut estimated = [true; NP];
            estimated[7] = false;
            let plain = problem.pass(&truth, &[true; NP], &w);
            let mut scores = BatchScores::new(16);
            let batched = problem.pass_batched(&truth, &[true; NP], &w, Some(&mut scores));
            for i in 0..NP {
                for j in 0..NP {
                    let (a, b) = (plain.normal[(i, j)], batched.normal[(i, j)]);
                    assert_eq!(a.to_bits(), b.to_bits(), "normal ({i},{j})");
                    let (a, b) = (plain.gradient[i], batched.gradient[i]);
                    assert_eq!(a.to_bits(), b.to_bits(), "gradient {i}");
                }
            }
            let info = Mat10::from_fn(|i, j| {
                if estimated[i] && estimated[j] {
                    plain.normal[(i, j)]
                } else {
                    0.0
                }
            });
            let a_inv = super::super::sigma::inverse_block(&info, &estimated).unwrap();
            let (s_ref, e_ref) = problem
                .score_scatter(&truth, &estimated, &w, &a_inv, &info, 16)
                .unwrap();
            let (s, e) = scores.scatter(&estimated, &a_inv, &info).unwrap();
            for i in 0..NP {
                for j in 0..NP {
                    let tol = |m: &Mat10| 1e-9 * (m[(i, i)] * m[(j, j)]).abs().sqrt().max(1e-300);
                    assert!(
                        (s[(i, j)] - s_ref[(i, j)]).abs() <= tol(&s_ref),
                        "S ({i},{j})"
                    );
                    assert!(
                        (e[(i, j)] - e_ref[(i, j)]).abs() <= tol(&e_ref),
                        "E0 ({i},{j})"
                    );
                }
            }
            // Five samples fill five of the sixteen batches: fewer than half, no scatter.
            let short = Problem {
                samples: &samples[..5 * stride],
                ..problem
            };
            let mut scores = BatchScores::new(16);
            short.pass_batched(&truth, &[true; NP], &w, Some(&mut scores));
            assert_eq!(scores.m, 5);
            assert!(scores.scatter(&estimated, &a_inv, &info).is_none());
        }
    }

    /// The analytic `∂J/∂m` of the 3-axis residual against central differences of `J`
    /// (what the noise information used before), at skewed shapes and scattered samples.
    #[test]
    fn jacobian_derivative_matches_central_differences() {
        let params = CalibrationParams {
            bias: Vector3::new(-2593.0, 261.7, -3346.0),
            scale: Vector3::new(1.05, 0.97, 1.02),
            misalignment_rad: Vector3::new(0.02, -0.015, 0.03),
        };
        let p = params.to_array();
        let shape = Shape::new(&params);
        let samples = [
            [20_000.0, -8_000.0, 5_000.0],
            [-3_000.0, 22_000.0, -9_000.0],
            [1_000.0, 2_000.0, -24_000.0],
        ];
        let problem = Problem {
            samples: &samples,
            reference: Magnitudes::Constant(23_000.0),
            sigma: Sigmas::Constant(10.0),
            kind: ResidualKind::Full3,
            reference_sigma: ReferenceSigma::Relative(0.01),
            stride: 1,
        };
        for (k, m) in samples.iter().enumerate() {
            let smp = problem.evaluate(k, *m, &p, &shape, 1.0, true).unwrap();
            for axis in 0..3 {
                let mut e = [0.0; 3];
                e[axis] = 1.0;
                let d = Problem::jacobian_derivative(&smp, &shape.solve_lower(e), &p, &shape);
                let step = 1e-3;
                let (mut mp, mut mm) = (*m, *m);
                mp[axis] += step;
                mm[axis] -= step;
                let a = problem.evaluate(k, mp, &p, &shape, 1.0, true).unwrap();
                let b = problem.evaluate(k, mm, &p, &shape, 1.0, true).unwrap();
                let scale = d.iter().fold(0.0f64, |s, x| s.max(x.abs()));
                assert!(scale > 0.0);
                for i in 0..NP {
                    let fd = (a.jac[i] - b.jac[i]) / (2.0 * step);
                    assert!(
                        (fd - d[i]).abs() <= 1e-7 * scale,
                        "sample {k}, axis {axis}, entry {i}: {} vs {fd}",
                        d[i]
                    );
                }
            }
        }
    }
}
