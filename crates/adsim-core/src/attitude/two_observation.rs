//! Markley's optimal two-observation attitude in closed form (JGCD 25(2), 2002).
//!
//! The optimal attitude maps the body normal `b₃ = b₁ × b₂ / |b₁ × b₂|` onto the reference
//! normal `r₃ = r₁ × r₂ / |r₁ × r₂|`; what is left is a rotation about `r₃` by the angle `φ`
//! that maximises `Σ aᵢ rᵢ · R bᵢ = α cos φ + β sin φ`, so `φ = atan2(β, α)` and
//! `λ_max = √(α² + β²)`. Written here in Hamilton form (`R = ned_from_body`, `R bᵢ ≈ rᵢ`):
//! `R = Rot(r₃, φ) · R₀` with any `R₀` that maps `b₃` to `r₃`. Markley's formulas take the
//! shortest such rotation, which is singular when `b₃ = −r₃`; here `R₀` is the shortest rotation
//! when `b₃ · r₃ ≥ 0` and otherwise a 180° turn about an axis normal to `b₃` followed by the
//! (then short) rotation from `−b₃` to `r₃`, so nothing is ever divided by a small number.
//! The half angle of `φ` uses Markley's two branches (`α ≥ 0` and `α < 0`).

use super::covariance;
use super::wahba::{self, unit};
use super::{AttitudeError, AttitudeSolution, Observation, canonical};
use crate::float;
use crate::math::{Quaternion, UnitQuaternion, Vector3};

/// The shortest rotation taking unit `u` to unit `v`, for `u · v ≥ 0` (well-conditioned there).
fn shortest(u: &Vector3<f64>, v: &Vector3<f64>) -> UnitQuaternion<f64> {
    UnitQuaternion::new_normalize(Quaternion::from_parts(1.0 + u.dot(v), u.cross(v)))
}

/// A rotation taking unit `u` to unit `v`, well-conditioned for every pair.
fn base_rotation(u: &Vector3<f64>, v: &Vector3<f64>) -> UnitQuaternion<f64> {
    if u.dot(v) >= 0.0 {
        return shortest(u, v);
    }
    // A unit axis normal to u: u crossed with the coordinate axis least aligned with it.
    let k = u.iamin();
    let mut e = Vector3::zeros();
    e[k] = 1.0;
    let n = unit(&u.cross(&e)).unwrap_or_else(Vector3::x);
    let flip = UnitQuaternion::new_unchecked(Quaternion::from_parts(0.0, n));
    shortest(&(-u), v) * flip
}

/// Optimal attitude from exactly two observations, in closed form. Same outputs and errors as
/// [`quest`](super::quest) (`iterations` is 0); never panics, never allocates.
pub fn two_observation(observations: &[Observation; 2]) -> Result<AttitudeSolution, AttitudeError> {
    let p = wahba::profile(observations)?;
    let pair = p.pair;
    let unit_or = |v: &Vector3<f64>| unit(v).ok_or(AttitudeError::ParallelObservations);
    let (b, r) = (
        [unit_or(&pair.b[0])?, unit_or(&pair.b[1])?],
        [unit_or(&pair.r[0])?, unit_or(&pair.r[1])?],
    );
    let b3 = unit_or(&b[0].cross(&b[1]))?;
    let r3 = unit_or(&r[0].cross(&r[1]))?;
    let q0 = base_rotation(&b3, &r3);
    let mut alpha = 0.0;
    let mut beta_vec = Vector3::zeros();
    for i in 0..2 {
        let bi = q0 * b[i];
        alpha += pair.a[i] * r[i].dot(&bi);
        beta_vec += bi.cross(&r[i]) * pair.a[i];
    }
    let beta = r3.dot(&beta_vec);
    let gamma = float::hypot(alpha, beta);
    if gamma.is_nan() || gamma <= 0.0 {
        return Err(AttitudeError::IndeterminateAttitude);
    }
    // cos(φ/2), sin(φ/2) of φ = atan2(β, α), each from the branch without cancellation.
    let (c, s) = if alpha >= 0.0 {
        let c = float::sqrt((gamma + alpha) / (2.0 * gamma));
        (c, beta / (2.0 * gamma * c))
    } else {
        let s = float::sqrt((gamma - alpha) / (2.0 * gamma));
        let s = if beta < 0.0 { -s } else { s };
        (beta / (2.0 * gamma * s), s)
    };
    let about_r3 = UnitQuaternion::new_normalize(Quaternion::from_parts(c, r3 * s));
    Ok(AttitudeSolution {
        ned_from_body: canonical(about_r3 * q0),
        lambda_max: gamma * p.weight_scale,
        loss: (p.lambda0 - gamma).max(0.0) * p.weight_scale,
        covariance_rad2: covariance::from_profile(&p)?,
        iterations: 0,
    })
}
