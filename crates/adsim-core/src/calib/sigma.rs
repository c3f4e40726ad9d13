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
/// (zero on the estimated rows and columns), consider terms between them.
pub(crate) fn consider_covariance(
    information: &Mat10,
    estimated: &[bool; NP],
    held: &Mat10,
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
    let cov = inv + t * held * t.transpose();
    Some(0.5 * (cov + cov.transpose()))
}
