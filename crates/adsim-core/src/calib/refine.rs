//! The maximum-likelihood step (docs/calibration.md §1.6): Levenberg–Marquardt on the radial
//! residual `r_k = ‖L⁻¹(m_k − o)‖ − H_k`, with per-sample reference magnitude `H_k`, per-sample
//! σ_k and robust IRLS weights. Every pass streams over the caller's samples; nothing is stored
//! per sample.

use nalgebra::{Cholesky, SMatrix, SVector};

use super::kernel::{Buffered, SymSum10};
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
        let p = params.to_array();
        let shape = Shape::new(params);
        let want_jac = columns.iter().any(|c| *c);
        // The full 10×10 upper triangle (columns not asked for are dropped afterwards).
        let mut normal = Buffered::new();
        let mut noise = SymSum10::new();
        let mut grad = [0.0f64; NP];
        let (mut cost, mut chi2) = (0.0, 0.0);
        let (mut used, mut outliers) = (0usize, 0usize);
        let mut acc = StatsAcc::default();
        let inv_s = 1.0 / weighting.scale;
        // L⁻¹ e_a, the direction h moves in when m_a does (the 3-axis residual's noise part).
        let dh = [
            shape.solve_lower([1.0, 0.0, 0.0]),
            shape.solve_lower([0.0, 1.0, 0.0]),
            shape.solve_lower([0.0, 0.0, 1.0]),
        ];
        for k in (0..self.samples.len()).step_by(self.stride.max(1)) {
            let m = self.samples[k];
            let Some(smp) = self.evaluate(k, m, &p, &shape, weighting.noise_bias_sigma, want_jac)
            else {
                continue;
            };
            used += 1;
            acc.push(smp.r);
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
                normal.add(curv, j);
                if weighting.noise_information {
                    let sigma_m = self.sigma.get(k) * weighting.scale;
                    let c = omega * sigma_m * sigma_m;
                    if let ResidualKind::Full3 = self.kind {
                        let d = [
                            Self::jacobian_derivative(&smp, &dh[0], &p, &shape),
                            Self::jacobian_derivative(&smp, &dh[1], &p, &shape),
                            Self::jacobian_derivative(&smp, &dh[2], &p, &shape),
                        ];
                        noise.add_k(&[c; 3], &d);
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
                                self.evaluate(k, mp, &p, &shape, weighting.noise_bias_sigma, true),
                                self.evaluate(k, mm, &p, &shape, weighting.noise_bias_sigma, true),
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
        let normal = normal.sum();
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
        let mut f_b = Buffered::new();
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
        for k in (0..n).step_by(self.stride.max(1)) {
            if let Some(s) = self.evaluate(k, self.samples[k], &p, &shape, noise_bias_sigma, false)
            {
                scratch[used] = s.r / s.sigma_eff;
                used += 1;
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
    let mut a = Mat10::identity();
    let mut rhs = Vec10::zeros();
    for i in 0..NP {
        if !estimated[i] {
            continue;
        }
        rhs[i] = -sums.gradient[i];
        for j in 0..NP {
            if estimated[j] {
                a[(i, j)] = sums.normal[(i, j)];
            }
        }
        let d = sums.normal[(i, i)];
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
}

pub(crate) fn levenberg_marquardt(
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
