//! QUEST on two vector observations with each observation's *full* 3×3 error covariances, and
//! the general first-order attitude covariance for any weights.
//!
//! QUEST's own covariance assumes each unit vector's error is isotropic in the plane
//! perpendicular to it (`σᵢ² (I − bᵢbᵢᵀ)`). A calibrated sensor's error is not: an unknown
//! magnetometer z bias tilts the field direction up or down but hardly turns it, and an
//! isotropic σ would wrongly smear that into heading. With the directions' covariances `Cᵢ`
//! (body, from the vector's covariance, plus the reference's brought into the body frame) the
//! linearised Wahba solution gives
//!
//! `P = F⁻¹ (Σ aᵢ² [bᵢ×] Cᵢ [bᵢ×]ᵀ) F⁻¹`, `F = Σ aᵢ (I − bᵢbᵢᵀ)`,
//!
//! which reduces to QUEST's for `Cᵢ = σᵢ² (I − bᵢbᵢᵀ)` (tested in `adsim-io`'s pipeline).

use super::quest::quest_pair_attitude;
use super::{AttitudeError, Observation};
use crate::math::{Matrix3, UnitQuaternion, Vector3};

/// A vector observation with the full covariances of the measured and the reference vector
/// (in their own units: nT², (m/s²)², …).
#[derive(Copy, Clone, Debug, PartialEq)]
pub struct FullObservation {
    /// Measured vector, body frame.
    pub body: Vector3<f64>,
    /// Covariance of `body`.
    pub body_cov: Matrix3<f64>,
    /// Reference vector, NED.
    pub reference: Vector3<f64>,
    /// Covariance of `reference` (NED).
    pub reference_cov: Matrix3<f64>,
    /// QUEST weight (> 0; only ratios matter).
    pub weight: f64,
}

/// The solution of [`quest_full`].
#[derive(Copy, Clone, Debug, PartialEq)]
pub struct FullSolution {
    /// Attitude `ned_from_body`, `w ≥ 0`.
    pub ned_from_body: UnitQuaternion<f64>,
    /// Covariance of the body-frame attitude error δθ (rad²), the general model above.
    pub covariance_rad2: Matrix3<f64>,
    /// Wahba's loss at the solution (the weights as given).
    pub loss: f64,
}

/// `[v×]`: `skew(v) · w = v × w`.
pub fn skew(v: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}

/// Covariance of the unit direction `v/|v|` from the covariance of `v` (first order): the part
/// perpendicular to `v`, divided by `|v|²`.
pub fn direction_covariance(v: &Vector3<f64>, cov: &Matrix3<f64>) -> Matrix3<f64> {
    let n = v.norm();
    let u = v / n;
    let proj = Matrix3::identity() - u * u.transpose();
    proj * cov * proj / (n * n)
}

/// QUEST on two observations, with the general covariance of the module documentation.
///
/// QUEST itself is given, per observation, the isotropic σ of its mean perpendicular direction
/// variance (it serves only its loss normalisation); the covariance is then the full model's.
///
/// Errors: those of [`quest_pair`](super::quest_pair), and [`AttitudeError::ParallelObservations`] when `F` is
/// singular.
pub fn quest_full(obs: &[FullObservation; 2]) -> Result<FullSolution, AttitudeError> {
    let quest_obs = obs.map(|o| {
        let cb = direction_covariance(&o.body, &o.body_cov);
        let cr = direction_covariance(&o.reference, &o.reference_cov);
        let sigma = crate::float::sqrt((cb.trace() + cr.trace()) / 2.0).max(1e-9);
        Observation::new(o.body, o.reference, o.weight, sigma)
    });
    let sol = quest_pair_attitude(&quest_obs)?;
    let body_from_ned = sol.ned_from_body.inverse();
    let a = body_from_ned.to_rotation_matrix().into_inner();
    let mut f = Matrix3::zeros();
    let mut s = Matrix3::zeros();
    for o in obs {
        let b = o.body.normalize();
        let cb = direction_covariance(&o.body, &o.body_cov);
        // A reference error δr appears in the body frame as −A δr.
        let cr = a * direction_covariance(&o.reference, &o.reference_cov) * a.transpose();
        let bx = skew(&b);
        f += (Matrix3::identity() - b * b.transpose()) * o.weight;
        s += bx * (cb + cr) * bx.transpose() * (o.weight * o.weight);
    }
    let f_inv = f.try_inverse().ok_or(AttitudeError::ParallelObservations)?;
    let p = f_inv * s * f_inv;
    Ok(FullSolution {
        ned_from_body: sol.ned_from_body,
        covariance_rad2: (p + p.transpose()) * 0.5,
        loss: sol.loss,
    })
}
