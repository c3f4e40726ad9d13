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
        return Some(v * (1.0 / float::sqrt(n2)));
    }
    // Slow path: components so large that |v|² overflows, or so small that it underflows.
    let m = v.amax();
    if !m.is_finite() || m == 0.0 || !(v.x.is_finite() && v.y.is_finite() && v.z.is_finite()) {
        return None;
    }
    let w = v / m;
    Some(w * (1.0 / float::sqrt(w.norm_squared())))
}

/// `v` rescaled (if need be) so that `|v|²` is far from overflow and underflow, with `|v|²`;
/// `None` for a zero or non-finite `v`. Only directions matter to the solvers.
#[inline]
fn tame(v: &Vector3<f64>) -> Option<(Vector3<f64>, f64)> {
    const SAFE: core::ops::RangeInclusive<f64> = 1e-100..=1e100;
    let n2 = v.norm_squared();
    if SAFE.contains(&n2) {
        return Some((*v, n2));
    }
    let m = v.amax();
    if !m.is_finite() || m == 0.0 || !(v.x.is_finite() && v.y.is_finite() && v.z.is_finite()) {
        return None;
    }
    let w = v * (1.0 / m);
    Some((w, w.norm_squared()))
}

/// The first two observations as given (possibly rescaled, not normalised), with
/// `inv = 1/(|bᵢ| |rᵢ|)` and the (normalised) weights: what the two-observation closed forms use.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Pair {
    pub b: [Vector3<f64>; 2],
    pub r: [Vector3<f64>; 2],
    pub inv: [f64; 2],
    pub a: [f64; 2],
    /// The normalised σ (`σᵢ/σ_max`).
    pub t: [f64; 2],
    /// `b₁ × b₂` and `r₁ × r₂` (of the vectors as stored).
    pub b_cross: Vector3<f64>,
    pub r_cross: Vector3<f64>,
}

impl Pair {
    /// λ_max of two observations in closed form:
    /// `λ² = a₁² + a₂² + 2a₁a₂ cos(θ_b − θ_r)`, `θ` the angle between the two vectors of a frame;
    /// with the slope of the characteristic polynomial there. The spectrum of `K` is
    /// `±λ₊, ±λ₋` with `λ₊² − λ₋² = 4a₁a₂ sin θ_b sin θ_r`, so
    /// `f′(λ₊) = 2λ₊(λ₊² − λ₋²)`.
    #[inline]
    pub(crate) fn lambda_max_and_slope(&self) -> (f64, f64) {
        let norm = self.inv[0] * self.inv[1];
        let cos_cos = self.b[0].dot(&self.b[1]) * self.r[0].dot(&self.r[1]) * norm;
        let sin_sin = float::sqrt(self.b_cross.norm_squared() * self.r_cross.norm_squared()) * norm;
        let [a1, a2] = self.a;
        let l2 = a1 * a1 + a2 * a2 + 2.0 * a1 * a2 * (cos_cos + sin_sin);
        let lambda = float::sqrt(l2.max(0.0));
        (lambda, 8.0 * lambda * a1 * a2 * sin_sin)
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
    /// Number of observations.
    pub count: usize,
}

/// `Σ cᵢ vᵢvᵢᵀ` kept as its six distinct entries `[xx, xy, xz, yy, yz, zz]`.
#[inline]
fn add_outer_sym(acc: &mut [f64; 6], v: &Vector3<f64>, c: f64) {
    let cv = v * c;
    acc[0] += cv.x * v.x;
    acc[1] += cv.x * v.y;
    acc[2] += cv.x * v.z;
    acc[3] += cv.y * v.y;
    acc[4] += cv.y * v.z;
    acc[5] += cv.z * v.z;
}

/// `t I − Σ` from the six entries of a symmetric `Σ`.
#[inline]
fn shifted_sym(t: f64, m: &[f64; 6]) -> Matrix3<f64> {
    Matrix3::new(
        t - m[0],
        -m[1],
        -m[2],
        -m[1],
        t - m[3],
        -m[4],
        -m[2],
        -m[4],
        t - m[5],
    )
}

/// Validate `observations` and form the sums every solver needs, without allocating.
///
/// Vectors are not normalised one by one: with `inv = 1/(|b||r|)` (one square root and one
/// division per observation), `B` takes `a·inv·b rᵀ` and `F`, `G` take `bbᵀ/|b|² = inv²|r|² bbᵀ`.
#[inline]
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
    let inv_weight_scale = 1.0 / weight_scale;
    let inv_sigma_scale = 1.0 / sigma_scale;

    let mut b = Matrix3::zeros();
    let mut bbt_a = [0.0; 6];
    let mut bbt_g = [0.0; 6];
    let mut lambda0 = 0.0;
    let mut g_sum = 0.0;
    let mut pair = Pair {
        b: [Vector3::zeros(); 2],
        r: [Vector3::zeros(); 2],
        inv: [0.0; 2],
        a: [0.0; 2],
        t: [0.0; 2],
        b_cross: Vector3::zeros(),
        r_cross: Vector3::zeros(),
    };
    let mut first_inv_norm2 = (0.0, 0.0);
    // Largest sin² of the angle between the first vector of a frame and any other.
    let mut spread_b = 0.0_f64;
    let mut spread_r = 0.0_f64;
    for (index, o) in observations.iter().enumerate() {
        let (bi, nb) = tame(&o.body).ok_or(AttitudeError::InvalidVector { index })?;
        let (ri, nr) = tame(&o.reference).ok_or(AttitudeError::InvalidReference { index })?;
        let inv = 1.0 / float::sqrt(nb * nr);
        let inv2 = inv * inv;
        let (inv_nb, inv_nr) = (inv2 * nr, inv2 * nb);
        let a = o.weight * inv_weight_scale;
        let s = o.sigma_rad * inv_sigma_scale;
        if index < 2 {
            pair.b[index] = bi;
            pair.r[index] = ri;
            pair.inv[index] = inv;
            pair.a[index] = a;
            pair.t[index] = s;
        }
        if index == 0 {
            first_inv_norm2 = (inv_nb, inv_nr);
        } else {
            let cb = pair.b[0].cross(&bi);
            let cr = pair.r[0].cross(&ri);
            spread_b = spread_b.max(cb.norm_squared() * first_inv_norm2.0 * inv_nb);
            spread_r = spread_r.max(cr.norm_squared() * first_inv_norm2.1 * inv_nr);
            if index == 1 {
                pair.b_cross = cb;
                pair.r_cross = cr;
            }
        }
        b += (bi * (a * inv)) * ri.transpose();
        let g = a * a * s * s;
        add_outer_sym(&mut bbt_a, &bi, a * inv_nb);
        add_outer_sym(&mut bbt_g, &bi, g * inv_nb);
        lambda0 += a;
        g_sum += g;
    }
    let min2 = PARALLEL_SIN_MIN * PARALLEL_SIN_MIN;
    if spread_b.is_nan() || spread_r.is_nan() || spread_b < min2 || spread_r < min2 {
        return Err(AttitudeError::ParallelObservations);
    }
    Ok(Profile {
        b,
        f: shifted_sym(lambda0, &bbt_a),
        g: shifted_sym(g_sum, &bbt_g),
        lambda0,
        weight_scale,
        sigma_scale,
        pair,
        count: observations.len(),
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
