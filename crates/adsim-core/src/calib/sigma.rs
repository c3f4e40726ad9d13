//! Parameter covariance: the inverse information matrix of the estimated parameters, plus the
//! consider terms of everything held (held parameters at their prior σ, and the shared
//! reference-magnitude error), docs/calibration.md §1.5 and §4 item 4.
//!
//! With `ε_E = n − B·ε_H`, `B = F_EE⁻¹F_EH` (the fit absorbs a held error `ε_H` into the
//! estimated parameters), the joint covariance of `(ε_E, ε_H)` is
//! `F_EE⁻¹ ⊕ 0 + T·P_H·Tᵀ` with `T = [−B; I_H]`.

use nalgebra::Cholesky;

use super::refine::{Mat10, NP};
use crate::float;

/// `F_EE⁻¹`, embedded in a 10×10 matrix (zero outside the `estimated` block). `None` if the
/// block is not numerically positive definite.
pub(crate) fn inverse_block(information: &Mat10, estimated: &[bool; NP]) -> Option<Mat10> {
    let mut a = Mat10::identity();
    let mut d = [1.0f64; NP];
    for i in 0..NP {
        if estimated[i] {
            let v = information[(i, i)];
            if !(v > 0.0) || !v.is_finite() {
                return None;
            }
            d[i] = 1.0 / float::sqrt(v);
        }
    }
    for i in 0..NP {
        for j in 0..NP {
            if estimated[i] && estimated[j] {
                a[(i, j)] = information[(i, j)] * d[i] * d[j];
            }
        }
    }
    let chol = Cholesky::new(a)?;
    let l = chol.l_dirty();
    for i in 0..NP {
        if estimated[i] && l[(i, i)] * l[(i, i)] < MIN_PIVOT {
            return None;
        }
    }
    let mut inv = chol.inverse();
    for i in 0..NP {
        for j in 0..NP {
            inv[(i, j)] = if estimated[i] && estimated[j] {
                inv[(i, j)] * d[i] * d[j]
            } else {
                0.0
            };
        }
    }
    Some(inv)
}

/// Pivot of the equilibrated information matrix below which a parameter combination counts as
/// not determined at all (a correlation of 1 − 1e-13).
const MIN_PIVOT: f64 = 1e-13;

/// The joint covariance of all ten (nine parameters and the reference error): estimated ones
/// from `information` (already including the variance factor), held ones with `held`
/// (zero on the estimated rows and columns), consider terms between them. `inflate` scales the
/// estimated block's rows and columns (the errors that do not average out,
/// [`correlated_inflation`]); the consider terms are the held parameters' own and are not scaled.
pub(crate) fn consider_covariance(
    information: &Mat10,
    estimated: &[bool; NP],
    held: &Mat10,
    inflate: &[f64; NP],
) -> Option<Mat10> {
    let inv = inverse_block(information, estimated)?;
    // T = I_H − B on the held columns.
    let mut t = Mat10::zeros();
    for j in 0..NP {
        if estimated[j] {
            continue;
        }
        t[(j, j)] = 1.0;
        for i in 0..NP {
            if !estimated[i] {
                continue;
            }
            let mut b = 0.0;
            for k in 0..NP {
                if estimated[k] {
                    b += inv[(i, k)] * information[(k, j)];
                }
            }
            t[(i, j)] = -b;
        }
    }
    let mut scaled = inv;
    for i in 0..NP {
        for j in 0..NP {
            scaled[(i, j)] *= inflate[i] * inflate[j];
        }
    }
    let cov = scaled + t * held * t.transpose();
    Some(0.5 * (cov + cov.transpose()))
}

/// No inflation.
pub(crate) const NO_INFLATION: [f64; NP] = [1.0; NP];

/// Per-parameter σ factors (≥ 1) for residuals correlated in time, from the batch scatter of
/// the scores ([`super::refine::Problem::score_scatter`]): with `A⁻¹` the covariance of the
/// solution (information `A = F + P`, data and MAP prior), the data's share `(A⁻¹FA⁻¹)ᵢᵢ` of
/// each variance is multiplied by `κᵢ = (A⁻¹SA⁻¹)ᵢᵢ / (A⁻¹E₀A⁻¹)ᵢᵢ`, the ratio of the scores'
/// observed scatter to the scatter independent residuals would give (floored at 1: the noise
/// model is never made more optimistic); the prior's share stays. The factor is
/// `√(new variance / (A⁻¹)ᵢᵢ)`.
pub(crate) fn correlated_inflation(
    a_inv: &Mat10,
    data_information: &Mat10,
    scatter: &Mat10,
    expected: &Mat10,
    estimated: &[bool; NP],
) -> [f64; NP] {
    let mut out = NO_INFLATION;
    let vs = a_inv * scatter * a_inv;
    let ve = a_inv * expected * a_inv;
    let vd = a_inv * data_information * a_inv;
    for i in 0..NP {
        let base = a_inv[(i, i)];
        if !estimated[i] || !(base > 0.0) || !(ve[(i, i)] > 0.0) {
            continue;
        }
        let kappa = vs[(i, i)] / ve[(i, i)];
        if !kappa.is_finite() || kappa <= 1.0 {
            continue;
        }
        let data_share = vd[(i, i)].clamp(0.0, base);
        let var = base + (kappa - 1.0) * data_share;
        out[i] = float::sqrt(var / base);
    }
    out
}
