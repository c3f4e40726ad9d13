//! Attitude-error covariance under the QUEST measurement model.
//!
//! Model: each measured unit vector is `bᵢ = A rᵢ + vᵢ` with `vᵢ ⟂ A rᵢ` and
//! `E[vᵢvᵢᵀ] = σᵢ² (I − bᵢbᵢᵀ)`. Linearising Wahba's loss about the truth gives the body-frame
//! error `δθ = −F⁻¹ Σ aᵢ [bᵢ×]ᵀ vᵢ` with `F = Σ aᵢ (I − bᵢbᵢᵀ)`, so for any weights
//!
//! `P = F⁻¹ (Σ aᵢ² σᵢ² (I − bᵢbᵢᵀ)) F⁻¹`,
//!
//! which is `[Σ σᵢ⁻² (I − bᵢbᵢᵀ)]⁻¹` when `aᵢ ∝ σᵢ⁻²` (the optimal, Cramér–Rao weights).
//! The measured `bᵢ` stand in for `A rᵢ` (a first-order difference).

use super::wahba::{self, Profile};
use super::{AttitudeError, Observation};
use crate::math::Matrix3;

/// The normalised profile's covariance, scaled back to the caller's σ.
#[inline]
pub(crate) fn from_profile(p: &Profile) -> Result<Matrix3<f64>, AttitudeError> {
    // F is symmetric positive definite once the body vectors are not all parallel, which the
    // profile has checked; P = adj F · G · adj F / det² (one division).
    let adj = wahba::adjugate_sym(&p.f);
    let det = p.f[(0, 0)] * adj[(0, 0)] + p.f[(0, 1)] * adj[(1, 0)] + p.f[(0, 2)] * adj[(2, 0)];
    if det.is_nan() || det <= 0.0 {
        return Err(AttitudeError::ParallelObservations);
    }
    let h = adj * p.g;
    let sym = |i: usize, j: usize| {
        h[(i, 0)] * adj[(0, j)] + h[(i, 1)] * adj[(1, j)] + h[(i, 2)] * adj[(2, j)]
    };
    let (p00, p01, p02, p11, p12, p22) = (
        sym(0, 0),
        sym(0, 1),
        sym(0, 2),
        sym(1, 1),
        sym(1, 2),
        sym(2, 2),
    );
    let inv_det = 1.0 / det;
    let c = inv_det * inv_det;
    // The six distinct entries, scaled and checked once each (the matrix is symmetric).
    let unique = [p00 * c, p01 * c, p02 * c, p11 * c, p12 * c, p22 * c];
    if !unique.iter().all(|x| x.is_finite()) {
        return Err(AttitudeError::ParallelObservations);
    }
    // Scaled twice rather than by σ_max² so that a σ near f64::MAX gives ∞ where the
    // normalised covariance is non-zero and 0 where it is zero, never 0 × ∞ = NaN.
    let s = p.sigma_scale;
    let [q00, q01, q02, q11, q12, q22] = unique.map(|x| x * s * s);
    Ok(Matrix3::new(q00, q01, q02, q01, q11, q12, q02, q12, q22))
}

/// The covariance of `δθ` (body frame, rad²) that [`quest`](super::quest) reports, computed
/// from the observations alone (it does not depend on the attitude estimate).
pub fn quest_covariance(observations: &[Observation]) -> Result<Matrix3<f64>, AttitudeError> {
    from_profile(&wahba::profile(observations)?)
}
