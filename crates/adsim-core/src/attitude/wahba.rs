//! What every solver shares: validation of the observations, their unit vectors, the attitude
//! profile matrix `B`, the Davenport matrix `K`, and the sums the covariance needs.
//!
//! Weights enter Wahba's problem only through their ratios, so they are divided by the largest
//! weight before anything is summed (and σ by the largest σ): `B`, `K` and `λ` are then of order
//! one whatever the caller's scale, and no sum overflows. Solvers scale `λ_max` and the loss back.

use super::{AttitudeError, Observation, PARALLEL_SIN_MIN};
use crate::float;
use crate::math::{Matrix3, Matrix4, Vector3};

/// Unit vector along `v`, or `None` for a zero, subnormal-only or non-finite `v`.
#[inline]
pub(crate) fn unit(v: &Vector3<f64>) -> Option<Vector3<f64>> {
    let n2 = v.norm_squared();
    if n2.is_finite() && n2 >= f64::MIN_POSITIVE {
        return Some(v / float::sqrt(n2));
    }
    // Slow path: components so large that |v|² overflows, or so small that it underflows.
    let m = v.amax();
    if !m.is_finite() || m == 0.0 || !(v.x.is_finite() && v.y.is_finite() && v.z.is_finite()) {
        return None;
    }
    let w = v / m;
    Some(w / float::sqrt(w.norm_squared()))
}

/// The unit vectors and (normalised) weights of the first two observations, which the
/// two-observation closed forms use.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Pair {
    pub b: [Vector3<f64>; 2],
    pub r: [Vector3<f64>; 2],
    pub a: [f64; 2],
}

impl Pair {
    /// λ_max of two observations in closed form:
    /// `λ² = a₁² + a₂² + 2a₁a₂ cos(θ_b − θ_r)`, `θ` the angle between the two vectors of a frame.
    pub(crate) fn lambda_max(&self) -> f64 {
        let cos_b = self.b[0].dot(&self.b[1]);
        let cos_r = self.r[0].dot(&self.r[1]);
        let sin_b = self.b[0].cross(&self.b[1]).norm();
        let sin_r = self.r[0].cross(&self.r[1]).norm();
        let [a1, a2] = self.a;
        let l2 = a1 * a1 + a2 * a2 + 2.0 * a1 * a2 * (cos_b * cos_r + sin_b * sin_r);
        float::sqrt(l2.max(0.0))
    }
}

/// The validated, normalised problem.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Profile {
    /// Attitude profile matrix `B = Σ aᵢ bᵢ rᵢᵀ` (body × reference; normalised weights).
    pub b: Matrix3<f64>,
    /// `F = Σ aᵢ (I − bᵢbᵢᵀ)` (normalised weights).
    pub f: Matrix3<f64>,
    /// `G = Σ aᵢ² σᵢ² (I − bᵢbᵢᵀ)` (normalised weights and σ).
    pub g: Matrix3<f64>,
    /// `λ₀ = Σ aᵢ` (normalised weights), the largest possible `λ_max`.
    pub lambda0: f64,
    /// The largest weight: multiply normalised `λ` and loss by it.
    pub weight_scale: f64,
    /// The largest σ: multiply the normalised covariance by its square.
    pub sigma_scale: f64,
    /// The first two observations.
    pub pair: Pair,
}

/// Validate `observations` and form the sums every solver needs, without allocating.
pub(crate) fn profile(observations: &[Observation]) -> Result<Profile, AttitudeError> {
    if observations.len() < 2 {
        return Err(AttitudeError::TooFewObservations {
            got: observations.len(),
            need: 2,
        });
    }
    let mut weight_scale = 0.0_f64;
    let mut sigma_scale = 0.0_f64;
    for (index, o) in observations.iter().enumerate() {
        if !(o.weight.is_finite() && o.weight > 0.0) {
            return Err(AttitudeError::InvalidWeight { index });
        }
        if !(o.sigma_rad.is_finite() && o.sigma_rad > 0.0) {
            return Err(AttitudeError::InvalidSigma { index });
        }
        weight_scale = weight_scale.max(o.weight);
        sigma_scale = sigma_scale.max(o.sigma_rad);
    }

    let mut b = Matrix3::zeros();
    let mut f = Matrix3::zeros();
    let mut g = Matrix3::zeros();
    let mut lambda0 = 0.0;
    let mut first = (Vector3::zeros(), Vector3::zeros());
    let mut pair = Pair {
        b: [Vector3::zeros(); 2],
        r: [Vector3::zeros(); 2],
        a: [0.0; 2],
    };
    // Largest sin² of the angle between the first vector of a frame and any other.
    let mut spread_b = 0.0_f64;
    let mut spread_r = 0.0_f64;
    for (index, o) in observations.iter().enumerate() {
        let bi = unit(&o.body).ok_or(AttitudeError::InvalidVector { index })?;
        let ri = unit(&o.reference).ok_or(AttitudeError::InvalidReference { index })?;
        let a = o.weight / weight_scale;
        let s = o.sigma_rad / sigma_scale;
        if index == 0 {
            first = (bi, ri);
        } else {
            spread_b = spread_b.max(first.0.cross(&bi).norm_squared());
            spread_r = spread_r.max(first.1.cross(&ri).norm_squared());
        }
        if index < 2 {
            pair.b[index] = bi;
            pair.r[index] = ri;
            pair.a[index] = a;
        }
        b += (bi * a) * ri.transpose();
        let perp = Matrix3::identity() - bi * bi.transpose();
        f += perp * a;
        g += perp * (a * a * s * s);
        lambda0 += a;
    }
    let min2 = PARALLEL_SIN_MIN * PARALLEL_SIN_MIN;
    if spread_b < min2 || spread_r < min2 {
        return Err(AttitudeError::ParallelObservations);
    }
    Ok(Profile {
        b,
        f,
        g,
        lambda0,
        weight_scale,
        sigma_scale,
        pair,
    })
}

/// `z = Σ aᵢ bᵢ × rᵢ`, read off the antisymmetric part of `B`.
#[inline]
pub(crate) fn z_vector(b: &Matrix3<f64>) -> Vector3<f64> {
    Vector3::new(
        b[(1, 2)] - b[(2, 1)],
        b[(2, 0)] - b[(0, 2)],
        b[(0, 1)] - b[(1, 0)],
    )
}

/// Davenport's matrix `K = [[B + Bᵀ − tr(B) I, z], [zᵀ, tr B]]` in Shuster's scalar-last order:
/// `q̄ᵀ K q̄ = tr(A Bᵀ)` for the attitude matrix `A` of the Shuster quaternion `q̄`.
pub(crate) fn davenport_matrix(b: &Matrix3<f64>) -> Matrix4<f64> {
    let s = b + b.transpose();
    let sigma = b.trace();
    let z = z_vector(b);
    let mut k = Matrix4::zeros();
    for i in 0..3 {
        for j in 0..3 {
            k[(i, j)] = s[(i, j)];
        }
        k[(i, i)] -= sigma;
        k[(i, 3)] = z[i];
        k[(3, i)] = z[i];
    }
    k[(3, 3)] = sigma;
    k
}

/// Determinant of a symmetric 3×3 matrix.
#[inline]
pub(crate) fn det_sym(m: &Matrix3<f64>) -> f64 {
    let (m00, m01, m02, m11, m12, m22) = (
        m[(0, 0)],
        m[(0, 1)],
        m[(0, 2)],
        m[(1, 1)],
        m[(1, 2)],
        m[(2, 2)],
    );
    m00 * (m11 * m22 - m12 * m12) - m01 * (m01 * m22 - m12 * m02) + m02 * (m01 * m12 - m11 * m02)
}

/// Adjugate of a symmetric 3×3 matrix (also symmetric).
#[inline]
pub(crate) fn adjugate_sym(m: &Matrix3<f64>) -> Matrix3<f64> {
    let (m00, m01, m02, m11, m12, m22) = (
        m[(0, 0)],
        m[(0, 1)],
        m[(0, 2)],
        m[(1, 1)],
        m[(1, 2)],
        m[(2, 2)],
    );
    let c00 = m11 * m22 - m12 * m12;
    let c01 = m02 * m12 - m01 * m22;
    let c02 = m01 * m12 - m02 * m11;
    let c11 = m00 * m22 - m02 * m02;
    let c12 = m01 * m02 - m00 * m12;
    let c22 = m00 * m11 - m01 * m01;
    Matrix3::new(c00, c01, c02, c01, c11, c12, c02, c12, c22)
}
