//! Aerospace 3-2-1 Euler angles: `R(q) = Rz(heading) · Ry(pitch) · Rx(roll)`, with
//! `R(q) = ned_from_body`. Heading in `[0, 2π)` clockwise from true north (seen from above,
//! NED z down), pitch in `[−π/2, π/2]` nose up positive, roll in `(−π, π]` right side down
//! positive.

use super::canonical;
use crate::float;
use crate::math::{Matrix3, Quaternion, UnitQuaternion};
use core::f64::consts::{PI, TAU};

/// Below this `cos(pitch)` the vehicle is at gimbal lock: roll and heading are not separable,
/// so roll is set to zero and the heading carries the whole rotation about the vertical.
const GIMBAL_LOCK_COS: f64 = 1e-12;

/// Roll, pitch and heading (3-2-1), in radians.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct Euler {
    /// Rotation about body x, right side down positive, in `(−π, π]`.
    pub roll_rad: f64,
    /// Rotation about the intermediate y, nose up positive, in `[−π/2, π/2]`.
    pub pitch_rad: f64,
    /// Rotation about NED down, clockwise from true north, in `[0, 2π)`.
    pub heading_rad: f64,
}

impl Euler {
    /// From degrees.
    pub fn from_degrees(roll_deg: f64, pitch_deg: f64, heading_deg: f64) -> Self {
        Self {
            roll_rad: roll_deg.to_radians(),
            pitch_rad: pitch_deg.to_radians(),
            heading_rad: heading_deg.to_radians(),
        }
    }

    /// `[roll, pitch, heading]` in degrees.
    pub fn to_degrees(&self) -> [f64; 3] {
        [
            self.roll_rad.to_degrees(),
            self.pitch_rad.to_degrees(),
            self.heading_rad.to_degrees(),
        ]
    }
}

/// Roll into `(−π, π]`.
#[inline]
fn wrap_roll(x: f64) -> f64 {
    if x <= -PI { x + TAU } else { x }
}

/// Heading into `[0, 2π)`.
#[inline]
fn wrap_heading(x: f64) -> f64 {
    let h = if x < 0.0 { x + TAU } else { x };
    // −tiny + 2π rounds to 2π.
    if h >= TAU { 0.0 } else { h }
}

/// Euler angles of the attitude `ned_from_body`. At gimbal lock (`|pitch| = 90°`) roll is 0.
pub fn euler_from_quaternion(ned_from_body: &UnitQuaternion<f64>) -> Euler {
    let q = ned_from_body.quaternion();
    let (w, x, y, z) = (q.w, q.i, q.j, q.k);
    let r00 = 1.0 - 2.0 * (y * y + z * z);
    let r01 = 2.0 * (x * y - w * z);
    let r10 = 2.0 * (x * y + w * z);
    let r11 = 1.0 - 2.0 * (x * x + z * z);
    let r20 = 2.0 * (x * z - w * y);
    let r21 = 2.0 * (y * z + w * x);
    let r22 = 1.0 - 2.0 * (x * x + y * y);
    let cos_pitch = float::hypot(r21, r22);
    let pitch_rad = float::atan2(-r20, cos_pitch);
    if cos_pitch < GIMBAL_LOCK_COS {
        // R = Rz(ψ ∓ φ) · Ry(±90°): with φ = 0, R01 = −sin ψ and R11 = cos ψ.
        return Euler {
            roll_rad: 0.0,
            pitch_rad,
            heading_rad: wrap_heading(float::atan2(-r01, r11)),
        };
    }
    Euler {
        roll_rad: wrap_roll(float::atan2(r21, r22)),
        pitch_rad,
        heading_rad: wrap_heading(float::atan2(r10, r00)),
    }
}

/// The attitude `ned_from_body` of 3-2-1 Euler angles (any range), with `w ≥ 0`.
pub fn quaternion_from_euler(e: &Euler) -> UnitQuaternion<f64> {
    let (sr, cr) = float::sin_cos(0.5 * e.roll_rad);
    let (sp, cp) = float::sin_cos(0.5 * e.pitch_rad);
    let (sh, ch) = float::sin_cos(0.5 * e.heading_rad);
    // q = q_z(heading) ⊗ q_y(pitch) ⊗ q_x(roll)
    let q = Quaternion::new(
        cr * cp * ch + sr * sp * sh,
        sr * cp * ch - cr * sp * sh,
        cr * sp * ch + sr * cp * sh,
        cr * cp * sh - sr * sp * ch,
    );
    canonical(UnitQuaternion::new_normalize(q))
}

/// Covariance (rad²) of `(roll, pitch, heading)` from the covariance of the body-frame
/// attitude error `δθ` (`q_true = q̂ ⊗ δq(δθ)`), to first order: `E P Eᵀ` with `E` the matrix
/// that maps body rates to Euler-angle rates,
/// `E = [[1, sφ tθ, cφ tθ], [0, cφ, −sφ], [0, sφ/cθ, cφ/cθ]]`.
///
/// Roll and heading variances grow as `1/cos²(pitch)` and are infinite (or NaN) at exactly
/// ±90° pitch, where roll and heading are not separable.
pub fn euler_covariance(
    ned_from_body: &UnitQuaternion<f64>,
    covariance_rad2: &Matrix3<f64>,
) -> Matrix3<f64> {
    euler_covariance_at(&euler_from_quaternion(ned_from_body), covariance_rad2)
}

/// [`euler_covariance`] with the attitude's Euler angles already taken
/// ([`euler_from_quaternion`]): the same numbers, without computing the angles again (a
/// caller that reports both takes the arc tangents once).
pub fn euler_covariance_at(e: &Euler, covariance_rad2: &Matrix3<f64>) -> Matrix3<f64> {
    let (sr, cr) = float::sin_cos(e.roll_rad);
    let (sp, cp) = float::sin_cos(e.pitch_rad);
    let tp = sp / cp;
    let jac = Matrix3::new(1.0, sr * tp, cr * tp, 0.0, cr, -sr, 0.0, sr / cp, cr / cp);
    let cov = jac * covariance_rad2 * jac.transpose();
    (cov + cov.transpose()) * 0.5
}
