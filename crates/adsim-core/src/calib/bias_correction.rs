//! The second-order bias correction of the refined estimate: the maximum-likelihood
//! (orthogonal-distance, radial-residual) estimator's own `O(σ²)` bias, which does not shrink
//! with the sample count and on partial coverage (a ±30° table) is amplified along the weakly
//! determined direction (bias z against scale z) to several σ on an hour of data.
//!
//! **Derivation.** The refinement's solution `θ̂` solves `G(θ̂) = Σ_k ω_k r_k(θ̂, m_k) J_k(θ̂, m_k)
//! + P(θ̂ − θ_nom) = 0` (the final pass's IRLS weights `ω_k = w(z_k)/(σ_eff,k s)²`, held
//! fixed; `P` the MAP prior's inverse variances, zero for bare ML). With `m_k = m̄_k + ε_k`,
//! `m̄_k` the noise-free point, one Gauss–Newton step from the noise-free solution `θ₀` gives
//! `θ̂ − θ₀ ≈ −A⁻¹ G(θ₀)`, `A = Σ ω J Jᵀ + P`, so to second order in σ
//!
//! `E[θ̂] − θ₀ ≈ b = −A⁻¹ Σ_k ω_k E_ε[r_k(θ₀, m̄_k + ε) J_k(θ₀, m̄_k + ε)]`,
//!
//! where the noise-free part of `G(θ₀)` (the prior's pull, zero without one) is not a bias.
//! The expectation is not zero: `r` has the mean `σ²/H` (the `E‖h + ε‖` part, which
//! [`super::Options::correct_noise_bias`] already removes from the target), and `r` and `J` are
//! correlated through the noise, `E[r J] ≈ σ² Σ_a (∂r/∂m_a)(∂J/∂m_a)`: the curvature of the
//! ellipsoid, the bias of geometric conic fits on partial arcs (Kanatani's "hyper-accurate"
//! correction; Chernov & Lesort). Each `m̄_k` is estimated by the sample's projection onto the
//! fitted ellipsoid (one Newton step along `∂r/∂m` to `‖L⁻¹(m − o)‖ = H_k`), `θ₀` by `θ̂`
//! (both change `b` at `O(σ³)`), and the expectation by the deterministic second-order
//! cubature on the sigma points `m̄_k ± √3 σ_k e_a`, weights 1/6: exact for every polynomial
//! of degree ≤ 3 in `ε` and for the diagonal fourth moments. `σ_k` is the noise as the solver
//! takes it (the declared σ, or the robust scale when unknown: what
//! [`super::Options::correct_noise_bias`] uses). The corrected estimate is `θ̂ − b`, on the
//! estimated parameters only (held ones stay at their values; the reference column is a
//! consider parameter, not estimated).
//!
//! One pass over the samples (eight residual evaluations each; on more than
//! [`CORRECTION_SAMPLES`] samples an evenly strided subset of that many, scaled to the full
//! count), no allocation. The remaining
//! terms of the second-order bias (the Hessian's noise and third derivatives) are `O(σ²/N)`:
//! they shrink with the sample count.
//!
//! **Bound.** Where `A` is nearly singular the expansion is not to be trusted: a flat road's
//! full model (±2° of tilt, bias z σ 500 nT) gives corrections of 13–100σ, where the
//! neglected `O(σ²/N)` terms, amplified by `A⁻¹` twice, are no smaller. A correction larger
//! than [`MAX_SHIFT_SIGMAS`] in the estimate's own σ (Mahalanobis, `√(bᵀA b)`) is not
//! applied (the estimate stays the plain ML/MAP one), nor one where the solve fails or anything
//! is not finite.

use nalgebra::Cholesky;

use super::model::{CalibrationParams, Shape};
use super::refine::{Mat10, NP, PriorTerm, Problem, Vec10, Weighting};
use crate::float;

/// Largest correction applied, in the estimate's σ (Mahalanobis length in the final pass's
/// information): the Monte Carlo bias of an hour on the ±30° table at 20 nT noise is 3.9σ in
/// bias z; a flat road's nearly unobservable full model gives 13σ and more.
pub(crate) const MAX_SHIFT_SIGMAS: f64 = 6.0;

/// Samples (about) the correction is computed on: an evenly strided subset of larger data sets,
/// its sums scaled to the full count. The correction is a mean of smooth per-sample terms over
/// the geometry, so its relative sampling error on this many samples is about 1 % (0.005 nT of
/// the hour on the table's 0.5 nT), while the pass costs a ninth of the hour's 180 000 samples.
pub(crate) const CORRECTION_SAMPLES: usize = 20_000;

/// `√3`: the cubature's sigma points sit at `±√3 σ` on each axis.
const SQRT3: f64 = 1.732_050_807_568_877_2;

/// The correction `−b` to add to `params` on the `estimated` parameters (zero elsewhere), and
/// its size in σ. `None`: no correction (no usable sample, singular information, not finite,
/// or larger than [`MAX_SHIFT_SIGMAS`]).
///
/// `weighting` is the final pass's (loss, scale, noise-bias σ); the noise of sample `k` is
/// taken as `σ_k · noise_factor` per axis.
pub(crate) fn estimator_bias_shift(
    problem: &Problem<'_>,
    params: &CalibrationParams,
    estimated: &[bool; 9],
    weighting: &Weighting,
    noise_factor: f64,
    prior: Option<&PriorTerm>,
) -> Option<([f64; 9], f64)> {
    if !(noise_factor > 0.0) || !noise_factor.is_finite() || !estimated.iter().any(|e| *e) {
        return None;
    }
    let p = params.to_array();
    let shape = Shape::new(params);
    let inv_s = 1.0 / weighting.scale;
    let nb = weighting.noise_bias_sigma;
    let mut a = Mat10::zeros();
    let mut g = Vec10::zeros();
    let mut used = 0usize;
    let n = problem.samples.len();
    let stride = problem.stride.max(1) * (n / problem.stride.max(1) / CORRECTION_SAMPLES).max(1);
    // The subset's sums stand for the problem's own (every `problem.stride`-th sample).
    let full_count = n.div_ceil(problem.stride.max(1));
    let subset_count = n.div_ceil(stride);
    let to_full = full_count as f64 / subset_count.max(1) as f64;
    for k in (0..n).step_by(stride) {
        let m = problem.samples[k];
        let Some((r, sigma_eff, jac)) = problem.residual_at(k, m, &p, &shape, nb) else {
            continue;
        };
        let inv = inv_s / sigma_eff;
        let omega = weighting.loss.weight(r * inv) * inv * inv;
        if !(omega > 0.0) || !omega.is_finite() {
            continue;
        }
        for i in 0..9 {
            if estimated[i] {
                let oi = omega * jac[i];
                for j in i..9 {
                    if estimated[j] {
                        a[(i, j)] += oi * jac[j];
                    }
                }
            }
        }
        // The projection onto the fitted ellipsoid: `∂r/∂m = −∂r/∂o`.
        let Some((r_h, _, _)) = problem.residual_at(k, m, &p, &shape, 0.0) else {
            continue;
        };
        let d = [jac[0], jac[1], jac[2]];
        let dd = d[0] * d[0] + d[1] * d[1] + d[2] * d[2];
        if !(dd > 0.0) {
            continue;
        }
        let t = r_h / dd;
        let proj = [m[0] + t * d[0], m[1] + t * d[1], m[2] + t * d[2]];
        let delta = SQRT3 * problem.sigma.get(k) * noise_factor;
        let mut e = [0.0f64; 9];
        let mut points = 0;
        for axis in 0..3 {
            for sign in [1.0, -1.0] {
                let mut q = proj;
                q[axis] += sign * delta;
                if let Some((rq, _, jq)) = problem.residual_at(k, q, &p, &shape, nb) {
                    for i in 0..9 {
                        e[i] += rq * jq[i];
                    }
                    points += 1;
                }
            }
        }
        if points < 6 {
            continue;
        }
        let c = omega / 6.0;
        for i in 0..9 {
            g[i] += c * e[i];
        }
        used += 1;
    }
    if used == 0 {
        return None;
    }
    a *= to_full;
    g *= to_full;
    if let Some(prior) = prior {
        for i in 0..9 {
            if estimated[i] && prior.inv_var[i] > 0.0 {
                a[(i, i)] += prior.inv_var[i];
            }
        }
    }
    // The estimated block alone (identity on the rest), Jacobi-scaled for the solve.
    let mut scale = Vec10::from_element(1.0);
    for i in 0..NP {
        if i < 9 && estimated[i] {
            let d = a[(i, i)];
            if !(d > 0.0) || !d.is_finite() {
                return None;
            }
            scale[i] = 1.0 / float::sqrt(d);
        }
    }
    let mut s = Mat10::identity();
    let mut rhs = Vec10::zeros();
    for i in 0..9 {
        if !estimated[i] {
            continue;
        }
        rhs[i] = g[i] * scale[i];
        for j in i..9 {
            if estimated[j] {
                let v = a[(i, j)] * scale[i] * scale[j];
                s[(i, j)] = v;
                s[(j, i)] = v;
            }
        }
    }
    let y = Cholesky::new(s)?.solve(&rhs);
    // Shift `−b = A⁻¹ Σ ω E[r J]`; its size in σ: `√(bᵀ A b) = √(yᵀ S y)` in the scaled frame.
    let size = float::sqrt(y.dot(&(s * y)).max(0.0));
    if !size.is_finite() {
        return None;
    }
    // Beyond a few σ the expansion is not to be trusted (a nearly unobservable direction, where
    // `A⁻¹` amplifies what the neglected terms also carry): no correction.
    if size > MAX_SHIFT_SIGMAS {
        return None;
    }
    let mut shift = [0.0; 9];
    for i in 0..9 {
        if estimated[i] {
            shift[i] = y[i] * scale[i];
        }
    }
    Some((shift, size))
}
