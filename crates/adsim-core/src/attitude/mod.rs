//! Attitude from vector observations: QUEST with its covariance, the reference solvers, and the
//! rotation conventions (quaternion, attitude matrix, Euler angles).
//!
//! # Conventions
//!
//! - The attitude quaternion is Hamilton, scalar first `(w, x, y, z)`, unit, `w ≥ 0`, and is
//!   `ned_from_body`: `v_ned = R(q) v_body` (an active rotation of body vectors into NED,
//!   `q * v` in nalgebra).
//! - The attitude matrix of Wahba's problem is `A = R(q)ᵀ = body_from_ned` ([`attitude_matrix`]):
//!   an observation is `bᵢ ≈ A rᵢ`, body vector `bᵢ` and reference (NED) vector `rᵢ`.
//! - Shuster's papers use a scalar-last quaternion `q̄ = (q₁, q₂, q₃, q₄)` with
//!   `A(q̄) = (q₄² − |q|²) I + 2 q qᵀ − 2 q₄ [q×]`. Its four numbers are those of our `q`
//!   (`(x, y, z, w)` reordered, no conjugation), but Shuster's product composes in the
//!   opposite order (`q̄ ⊗_S p̄` is our `p ⊗ q`). The only conversion is
//!   [`hamilton_from_shuster`] / [`shuster_from_hamilton`].
//! - Attitude error: `q_true = q̂ ⊗ δq(δθ)` with `δθ` a rotation vector in the body frame
//!   ([`attitude_error_rad`]); covariances are of `δθ`, in rad².
//! - Wahba's loss: `L(A) = ½ Σ aᵢ |bᵢ − A rᵢ|²` on unit vectors, minimised by the solvers;
//!   `loss = Σ aᵢ − λ_max`.
//! - Euler angles: see [`Euler`].
//!
//! # Example
//!
//! ```
//! use adsim_core::attitude::{Observation, quest};
//! use adsim_core::math::Vector3;
//! // Level, heading east: body x = east, y = south, z = down.
//! let mag_ned = Vector3::new(17_300.0, -6_300.0, -13_900.0); // nT
//! let f_ned = Vector3::new(0.0, 0.0, -9.79); // m/s², at rest
//! let obs = [
//!     Observation::new(Vector3::new(mag_ned.y, -mag_ned.x, mag_ned.z), mag_ned, 0.625, 0.02),
//!     Observation::new(f_ned, f_ned, 0.375, 0.01),
//! ];
//! let s = quest(&obs)?;
//! assert!((s.euler().heading_rad.to_degrees() - 90.0).abs() < 1e-9);
//! let sigma_heading_deg = s.euler_covariance_rad2()[(2, 2)].sqrt().to_degrees();
//! assert!(sigma_heading_deg > 0.0);
//! # Ok::<(), adsim_core::attitude::AttitudeError>(())
//! ```

mod batch;
mod covariance;
mod error;
mod euler;
mod full;
mod qmethod;
mod quest;
mod two_observation;
mod wahba;

pub use batch::quest_batch;
pub use covariance::quest_covariance;
pub use error::AttitudeError;
pub use euler::{
    Euler, euler_covariance, euler_covariance_at, euler_from_quaternion, quaternion_from_euler,
};
pub use full::{
    FullObservation, FullSolution, direction_covariance, full_cross_covariance, quest_full, skew,
};
pub use qmethod::q_method;
pub use quest::{MAX_NEWTON_ITERATIONS, quest, quest_general, quest_pair};
pub use two_observation::two_observation;

use crate::float;
use crate::math::{Matrix3, Quaternion, UnitQuaternion, Vector3, quat_from_wxyz, quat_to_wxyz};

/// Observations whose directions are all within this angle (rad, as a sine) of one line, in the
/// body or in the reference frame, are rejected as parallel: the rotation about that line is not
/// observable (its σ would exceed the observation σ by the reciprocal of this).
pub const PARALLEL_SIN_MIN: f64 = 1e-6;

/// One vector observation: a direction measured in the body frame and the same direction known
/// in the reference (NED) frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Observation {
    /// Measured vector in the body frame (any non-zero length; normalised inside).
    pub body: Vector3<f64>,
    /// Reference vector in NED (any non-zero length; normalised inside).
    pub reference: Vector3<f64>,
    /// Wahba weight `aᵢ > 0`. Only ratios matter. `σ⁻²` is optimal; any other is allowed, and
    /// the covariance accounts for it.
    pub weight: f64,
    /// Angular σ (rad, > 0) of the measured direction under the QUEST measurement model
    /// (error perpendicular to the vector, σ² per perpendicular axis).
    pub sigma_rad: f64,
}

impl Observation {
    /// An observation with an explicit weight.
    pub fn new(body: Vector3<f64>, reference: Vector3<f64>, weight: f64, sigma_rad: f64) -> Self {
        Self {
            body,
            reference,
            weight,
            sigma_rad,
        }
    }

    /// An observation with the optimal weight `σ⁻²` (maximum likelihood under the QUEST model).
    pub fn optimal(body: Vector3<f64>, reference: Vector3<f64>, sigma_rad: f64) -> Self {
        Self::new(body, reference, 1.0 / (sigma_rad * sigma_rad), sigma_rad)
    }
}

/// The result of a solver.
#[derive(Clone, Copy, Debug, PartialEq)]
#[non_exhaustive]
pub struct AttitudeSolution {
    /// The attitude, `ned_from_body`, `w ≥ 0`.
    pub ned_from_body: UnitQuaternion<f64>,
    /// Largest eigenvalue of the Davenport matrix, in the caller's weight units (`≤ Σ aᵢ`).
    pub lambda_max: f64,
    /// Wahba's loss at the solution, `½ Σ aᵢ |bᵢ − A rᵢ|² = Σ aᵢ − λ_max`.
    pub loss: f64,
    /// Covariance of the body-frame attitude error `δθ` (rad²) under the QUEST measurement
    /// model, for the weights given: `F⁻¹ (Σ aᵢ² σᵢ² (I − bᵢbᵢᵀ)) F⁻¹`, `F = Σ aᵢ (I − bᵢbᵢᵀ)`.
    pub covariance_rad2: Matrix3<f64>,
    /// Newton–Raphson iterations for `λ_max` (QUEST; 0 for the other solvers).
    pub iterations: u32,
}

impl AttitudeSolution {
    /// The quaternion as `[w, x, y, z]`.
    pub fn quaternion_wxyz(&self) -> [f64; 4] {
        quat_to_wxyz(&self.ned_from_body)
    }

    /// Roll, pitch and heading.
    pub fn euler(&self) -> Euler {
        euler_from_quaternion(&self.ned_from_body)
    }

    /// Covariance (rad²) of roll, pitch and heading.
    pub fn euler_covariance_rad2(&self) -> Matrix3<f64> {
        euler_covariance(&self.ned_from_body, &self.covariance_rad2)
    }

    /// The attitude matrix `A = body_from_ned`.
    pub fn attitude_matrix(&self) -> Matrix3<f64> {
        attitude_matrix(&self.ned_from_body)
    }
}

/// The attitude quaternion with `w ≥ 0` (the same rotation).
#[inline]
pub fn canonical(q: UnitQuaternion<f64>) -> UnitQuaternion<f64> {
    if q.quaternion().w < 0.0 {
        UnitQuaternion::new_unchecked(-q.into_inner())
    } else {
        q
    }
}

/// Wahba's attitude matrix `A = R(q)ᵀ = body_from_ned` of the attitude `ned_from_body`.
pub fn attitude_matrix(ned_from_body: &UnitQuaternion<f64>) -> Matrix3<f64> {
    ned_from_body.to_rotation_matrix().into_inner().transpose()
}

/// Our attitude quaternion from Shuster's scalar-last `q̄ = [q₁, q₂, q₃, q₄]` of the same
/// attitude matrix `A`: a reordering to `(w, x, y, z) = (q₄, q₁, q₂, q₃)`, normalised.
/// `None` for a zero or non-finite `q̄`. (Shuster's product composes in the opposite order.)
#[inline]
pub fn hamilton_from_shuster(q_bar: [f64; 4]) -> Option<UnitQuaternion<f64>> {
    let [q1, q2, q3, q4] = q_bar;
    quat_from_wxyz([q4, q1, q2, q3])
}

/// Shuster's scalar-last `[q₁, q₂, q₃, q₄]` of our attitude quaternion (the inverse of
/// [`hamilton_from_shuster`]).
#[inline]
pub fn shuster_from_hamilton(ned_from_body: &UnitQuaternion<f64>) -> [f64; 4] {
    let [w, x, y, z] = quat_to_wxyz(ned_from_body);
    [x, y, z, w]
}

/// The rotation vector of a unit quaternion (angle × axis, angle in `[0, π]`).
fn rotation_vector(q: &UnitQuaternion<f64>) -> Vector3<f64> {
    let q = canonical(*q).into_inner();
    let v = q.imag();
    let s = v.norm();
    if s == 0.0 {
        return Vector3::zeros();
    }
    v * (2.0 * float::atan2(s, q.w) / s)
}

/// The body-frame attitude error `δθ` (rad) with `q_true = q_est ⊗ δq(δθ)`: the rotation vector
/// of `q_est⁻¹ ⊗ q_true`, exact (not linearised), angle in `[0, π]`.
pub fn attitude_error_rad(
    q_true: &UnitQuaternion<f64>,
    q_est: &UnitQuaternion<f64>,
) -> Vector3<f64> {
    rotation_vector(&(q_est.inverse() * q_true))
}

/// `δq(δθ)`: the unit quaternion of the rotation vector `δθ` (rad), so that
/// `q_true = q̂ ⊗ error_quaternion(δθ)`.
pub fn error_quaternion(delta_theta_rad: &Vector3<f64>) -> UnitQuaternion<f64> {
    let angle = delta_theta_rad.norm();
    if angle == 0.0 {
        return UnitQuaternion::identity();
    }
    let (s, c) = float::sin_cos(0.5 * angle);
    UnitQuaternion::new_normalize(Quaternion::from_parts(c, delta_theta_rad * (s / angle)))
}
