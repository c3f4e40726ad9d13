//! QUEST (Shuster & Oh 1981) with the robust characteristic equation of Cheng & Shuster (2007)
//! and Shuster's method of sequential rotations.
//!
//! 1. `λ_max` is the largest root of `f(λ) = det(λI − K)`. For two observations it is exact in
//!    closed form (Shuster & Oh): `λ² = a₁² + a₂² + 2a₁a₂ cos(θ_b − θ_r)`, no iteration. For
//!    more, Newton–Raphson starts at `λ₀ = Σ aᵢ`, above the root, where `f` is increasing and
//!    convex, so it descends monotonically; iterations are bounded. The slope `f′` and the
//!    value far from the root come from the quartic in Cheng & Shuster's partially factored
//!    form `f(λ) = (λ² − a)(λ² − b) − c(λ − σ) − d` (expanded, its `λ⁴`-sized terms cancel).
//!    Near the root the value comes from a pivoted elimination of `λI − K` instead: with
//!    weights differing by `1/g` even the factored form is only good to an absolute `ε` (the
//!    coefficient `c` is `O(g)` but carries the rounding of `O(1)` products), which cost the
//!    attitude a factor `1/g²` in our tests (1e-6 rad at a ratio of 10⁶); elimination keeps
//!    `λ_max` to rounding, and the attitude to `ε/g` like the q-method.
//! 2. The quaternion is the fourth column of `adj(λI − K)`: `(adj(M) z, det M)` with
//!    `M = (λ + σ)I − S` (the Rodrigues form without the division). It vanishes when the
//!    rotation is near 180° (scalar part → 0). Since `adj(λ_max I − K) = f′(λ_max) q̄q̄ᵀ`, the
//!    scalar part is known before solving: `q₄² = det M / f′(λ_max)`. When `q₄² < ¼` the
//!    reference frame is rotated by 180° about the axis `k` that maximises the new scalar part
//!    (`det M` in that frame, which is `f′ q_k²`), solved there, and rotated back. The chosen
//!    frame always has `|q₄| ≥ ½`, so no attitude is less accurate than another.

use super::covariance;
use super::wahba::{self, Profile};
use super::{AttitudeError, AttitudeSolution, Observation, canonical, hamilton_from_shuster};
use crate::float;
use crate::math::{Matrix3, Matrix4, Quaternion, UnitQuaternion, Vector3};

/// Newton iterations allowed. From `λ₀` the iteration at worst halves its distance to a nearly
/// double root each step until it is within the eigenvalue gap, so `log2(λ₀ / gap)` plus a few
/// quadratic steps: under 60 for any gap the degeneracy test below lets through.
pub const MAX_NEWTON_ITERATIONS: u32 = 100;

/// Convergence: a Newton step this small (relative to `λ₀`) leaves `λ_max` at rounding level.
const NEWTON_STEP_TOLERANCE: f64 = 4.0 * f64::EPSILON;

/// `f′(λ_max)` is the product of the three gaps from `λ_max` to the other eigenvalues of `K`
/// (relative to `λ₀³`). Below this the largest eigenvalue is repeated to rounding and the
/// attitude is not determined.
const DEGENERATE_SLOPE: f64 = 64.0 * f64::EPSILON;

/// The quartic `f(λ) = det(λI − K)` in Shuster's coefficients.
#[derive(Clone, Copy, Debug)]
struct Characteristic {
    a: f64,
    b: f64,
    c: f64,
    d: f64,
    sigma: f64,
}

impl Characteristic {
    fn new(bm: &Matrix3<f64>) -> Self {
        let s = bm + bm.transpose();
        let sigma = bm.trace();
        let z = wahba::z_vector(bm);
        let kappa = s[(0, 0)] * s[(1, 1)] - s[(0, 1)] * s[(0, 1)] + s[(0, 0)] * s[(2, 2)]
            - s[(0, 2)] * s[(0, 2)]
            + s[(1, 1)] * s[(2, 2)]
            - s[(1, 2)] * s[(1, 2)];
        let delta = wahba::det_sym(&s);
        let sz = s * z;
        Self {
            a: sigma * sigma - kappa,
            b: sigma * sigma + z.norm_squared(),
            c: delta + z.dot(&sz),
            d: sz.norm_squared(),
            sigma,
        }
    }

    /// `(f(λ), f′(λ))`, factored (Cheng & Shuster): never expand `(λ² − a)(λ² − b)`.
    #[inline]
    fn eval(&self, lambda: f64) -> (f64, f64) {
        let l2 = lambda * lambda;
        let u = l2 - self.a;
        let v = l2 - self.b;
        let f = u * v - self.c * (lambda - self.sigma) - self.d;
        let fp = 2.0 * lambda * (u + v) - self.c;
        (f, fp)
    }
}

/// `det(λI − K)` by Gaussian elimination with partial pivoting. Near `λ_max` the matrix has a
/// tiny singular value (the distance to the root) and, for very unequal weights, a small one
/// (the eigenvalue gap `g`); elimination is backward stable, so the value's error is about
/// `ε·g`, and the root's `ε`. The quartic's coefficients cannot do that: `c = det S + zᵀSz`
/// vanishes for a single observation, and is `O(g)` with an absolute error `ε` when the
/// weights differ by `1/g`, which costs `λ_max` (and the attitude) a factor `1/g` of accuracy.
fn characteristic_determinant(k: &Matrix4<f64>, lambda: f64) -> f64 {
    let mut m = [[0.0_f64; 4]; 4];
    for (i, row) in m.iter_mut().enumerate() {
        for (j, x) in row.iter_mut().enumerate() {
            *x = -k[(i, j)];
        }
        row[i] += lambda;
    }
    let mut det = 1.0;
    for col in 0..4 {
        let mut pivot = col;
        for r in col + 1..4 {
            if m[r][col].abs() > m[pivot][col].abs() {
                pivot = r;
            }
        }
        if m[pivot][col] == 0.0 {
            return 0.0;
        }
        if pivot != col {
            m.swap(pivot, col);
            det = -det;
        }
        let p = m[col][col];
        det *= p;
        let (top, bottom) = m.split_at_mut(col + 1);
        let pivot_row = &top[col];
        for row in bottom.iter_mut() {
            let factor = row[col] / p;
            for (x, y) in row.iter_mut().zip(pivot_row.iter()).skip(col + 1) {
                *x -= factor * y;
            }
        }
    }
    det
}

/// The largest root of the characteristic equation, with the slope there and the number of
/// Newton steps taken (0 for two observations, whose `λ_max` is exact in closed form).
fn lambda_max(p: &Profile, n: usize) -> Result<(f64, f64, u32), AttitudeError> {
    let degenerate = DEGENERATE_SLOPE * p.lambda0 * p.lambda0 * p.lambda0;
    if n == 2 {
        let (lambda, fp) = p.pair.lambda_max_and_slope();
        if fp.is_nan() || fp <= degenerate {
            return Err(AttitudeError::IndeterminateAttitude);
        }
        return Ok((lambda, fp, 0));
    }
    let ch = Characteristic::new(&p.b);
    let k = wahba::davenport_matrix(&p.b);
    let mut lambda = p.lambda0;
    let mut iterations = 0;
    let mut converged = false;
    while iterations < MAX_NEWTON_ITERATIONS {
        let (f_quartic, fp) = ch.eval(lambda);
        if fp.is_nan() || fp <= degenerate {
            break;
        }
        // Far from the root the factored quartic is accurate enough and cheaper.
        let f = if f_quartic.abs() > 1e-3 * fp * p.lambda0 {
            f_quartic
        } else {
            characteristic_determinant(&k, lambda)
        };
        let step = f / fp;
        iterations += 1;
        if !step.is_finite() {
            return Err(AttitudeError::NoConvergence);
        }
        // From above the root the iteration descends; a non-positive step is rounding.
        if step <= NEWTON_STEP_TOLERANCE * p.lambda0 {
            if step > 0.0 {
                lambda -= step;
            }
            converged = true;
            break;
        }
        lambda -= step;
    }
    let (_, fp) = ch.eval(lambda);
    if fp.is_nan() || fp <= degenerate {
        return Err(AttitudeError::IndeterminateAttitude);
    }
    if !converged {
        return Err(AttitudeError::NoConvergence);
    }
    Ok((lambda, fp, iterations))
}

/// `B` in the reference frame rotated by 180° about axis `k` (`r′ = T_k r`, `T_k = 2e_ke_kᵀ − I`):
/// `B T_k`, i.e. the columns other than `k` negated.
#[inline]
fn rotated_profile(b: &Matrix3<f64>, k: usize) -> Matrix3<f64> {
    let mut out = -b;
    out.set_column(k, &b.column(k));
    out
}

/// `M = (λ + tr B)I − (B + Bᵀ)`, whose determinant is `f′ q₄²` at `λ_max`.
#[inline]
fn rodrigues_matrix(b: &Matrix3<f64>, lambda: f64) -> Matrix3<f64> {
    let mut m = -(b + b.transpose());
    let shift = lambda + b.trace();
    for i in 0..3 {
        m[(i, i)] += shift;
    }
    m
}

/// `adj(λI − K)_kk` for `k` in x, y, z: the principal minor of `λI − K` without row and column
/// `k`, which is `f′ q_k²` at `λ_max` and equals `det M` in the frame rotated by 180° about `k`.
#[inline]
fn principal_minor(m: &Matrix3<f64>, z: &Vector3<f64>, lambda_minus_sigma: f64, k: usize) -> f64 {
    let (i, j) = match k {
        0 => (1, 2),
        1 => (0, 2),
        _ => (0, 1),
    };
    let (mii, mij, mjj) = (m[(i, i)], m[(i, j)], m[(j, j)]);
    let (zi, zj) = (z[i], z[j]);
    lambda_minus_sigma * (mii * mjj - mij * mij)
        - (zi * zi * mjj - 2.0 * zi * zj * mij + zj * zj * mii)
}

/// The attitude quaternion `ned_from_body`, choosing the best-conditioned frame.
fn quaternion(
    b: &Matrix3<f64>,
    lambda: f64,
    slope: f64,
) -> Result<UnitQuaternion<f64>, AttitudeError> {
    let m = rodrigues_matrix(b, lambda);
    let gamma = wahba::det_sym(&m);
    // q₄² = γ / f′: keep the unrotated frame if |q₄| ≥ ½.
    if gamma >= 0.25 * slope {
        let x = wahba::adjugate_sym(&m) * wahba::z_vector(b);
        let q = hamilton_from_shuster([x.x, x.y, x.z, gamma])
            .ok_or(AttitudeError::IndeterminateAttitude)?;
        return Ok(canonical(q));
    }
    let z = wahba::z_vector(b);
    let lambda_minus_sigma = lambda - b.trace();
    let mut best = (0, principal_minor(&m, &z, lambda_minus_sigma, 0));
    for k in 1..3 {
        let g = principal_minor(&m, &z, lambda_minus_sigma, k);
        if g > best.1 {
            best.1 = g;
            best.0 = k;
        }
    }
    if best.1 <= gamma {
        // Only when all four are rounding noise, i.e. a degenerate λ_max.
        let x = wahba::adjugate_sym(&m) * z;
        let q = hamilton_from_shuster([x.x, x.y, x.z, gamma])
            .ok_or(AttitudeError::IndeterminateAttitude)?;
        return Ok(canonical(q));
    }
    let k = best.0;
    let bk = rotated_profile(b, k);
    let mk = rodrigues_matrix(&bk, lambda);
    let adj = wahba::adjugate_sym(&mk);
    let x = adj * wahba::z_vector(&bk);
    let q_frame = hamilton_from_shuster([x.x, x.y, x.z, det_from_adjugate(&mk, &adj)])
        .ok_or(AttitudeError::IndeterminateAttitude)?;
    // R(q′) = T_k R(q), so q = (0, e_k) ⊗ q′ up to sign: (−v_k, w e_k + e_k × v), a signed
    // permutation of q′ = (w, v), written out rather than multiplied.
    let (w, v) = (q_frame.w, q_frame.imag());
    let q = match k {
        0 => Quaternion::new(-v.x, w, -v.z, v.y),
        1 => Quaternion::new(-v.y, v.z, w, -v.x),
        _ => Quaternion::new(-v.z, -v.y, v.x, w),
    };
    Ok(canonical(UnitQuaternion::new_unchecked(q)))
}

/// `det M` from its first row and adjugate, `m₀₀c₀₀ + m₀₁c₀₁ + m₀₂c₀₂`: the same products and
/// sums as [`wahba::det_sym`] (its subtractions are these additions of negated cofactors), so
/// the same value to the bit, without recomputing the cofactors.
#[inline]
fn det_from_adjugate(m: &Matrix3<f64>, adj: &Matrix3<f64>) -> f64 {
    m[(0, 0)] * adj[(0, 0)] + m[(0, 1)] * adj[(1, 0)] + m[(0, 2)] * adj[(2, 0)]
}

/// QUEST for two or more weighted vector observations: the optimal attitude (Wahba's problem),
/// `λ_max`, the loss and the covariance of the attitude error.
///
/// Errors: fewer than two observations, a zero or non-finite vector, a non-positive or
/// non-finite weight or σ, all body (or all reference) vectors parallel, or an attitude that the
/// data do not determine ([`AttitudeError::IndeterminateAttitude`]). Never panics, never
/// allocates.
#[inline]
pub fn quest(observations: &[Observation]) -> Result<AttitudeSolution, AttitudeError> {
    match observations {
        [o0, o1] => quest_pair(&[*o0, *o1]),
        _ => quest_general(observations),
    }
}

/// QUEST for exactly two observations (a magnetometer and an accelerometer): the same solution
/// as [`quest_general`] to rounding, in straight-line scalar code: no loop over the
/// observations, `λ_max` in closed form, the covariance in closed form
/// (`covariance::pair_closed_form`, the one [`quest_general`] uses for two), validity tested
/// without branching. Inputs outside the fast path's range (a squared norm, weight² or σ²
/// beyond 1e±100, where the general path rescales) and every error go to [`quest_general`],
/// so errors are the general path's by construction; [`quest`] calls it for two.
///
/// Errors and guarantees as for [`quest`].
#[inline]
pub fn quest_pair(observations: &[Observation; 2]) -> Result<AttitudeSolution, AttitudeError> {
    match pair_kernel::<true>(observations) {
        Some(s) => Ok(s),
        None => quest_general(observations),
    }
}

/// The attitude, `λ_max` and loss of [`quest_pair`] without the covariance (which is left
/// zero), for callers that form their own ([`super::quest_full`]).
#[inline]
pub(crate) fn quest_pair_attitude(
    observations: &[Observation; 2],
) -> Result<AttitudeSolution, AttitudeError> {
    match pair_kernel::<false>(observations) {
        Some(s) => Ok(s),
        None => quest_general(observations),
    }
}

/// `lo ≤ x ≤ hi` for every `x` (false for NaN), without branching.
#[inline(always)]
fn all_within<const N: usize>(xs: [f64; N], lo: f64, hi: f64) -> bool {
    xs.iter().fold(true, |ok, &x| ok & (x >= lo) & (x <= hi))
}

/// The two-observation kernel: `None` for anything but a regular problem (invalid or extreme
/// input, parallel vectors, a degenerate `λ_max`), which the caller hands to the general path.
#[inline(always)]
fn pair_kernel<const COVARIANCE: bool>(
    observations: &[Observation; 2],
) -> Option<AttitudeSolution> {
    let [o0, o1] = observations;
    let (w0, w1, sg0, sg1) = (o0.weight, o1.weight, o0.sigma_rad, o1.sigma_rad);
    let (b0, r0, b1, r1) = (&o0.body, &o0.reference, &o1.body, &o1.reference);
    let (nb0, nr0, nb1, nr1) = (
        b0.norm_squared(),
        r0.norm_squared(),
        b1.norm_squared(),
        r1.norm_squared(),
    );
    // Squared norms as the general path leaves them (it rescales only outside this range);
    // weights and σ so that their squares and products stay finite and normal.
    let fast = all_within([nb0, nr0, nb1, nr1], 1e-100, 1e100)
        & all_within([w0, w1, sg0, sg1], 1e-50, 1e50);
    if !fast {
        return None;
    }
    let weight_scale = w0.max(w1);
    let sigma_scale = sg0.max(sg1);
    let inv_weight_scale = 1.0 / weight_scale;
    let inv_sigma_scale = 1.0 / sigma_scale;
    // 1/(|bᵢ||rᵢ|) exactly as the general path forms it, so that B is the same to the bit:
    // with weights 10⁶ apart an ulp of B moves the attitude by 1e-10 rad.
    let inv0 = 1.0 / float::sqrt(nb0 * nr0);
    let inv1 = 1.0 / float::sqrt(nb1 * nr1);
    let (inv0_2, inv1_2) = (inv0 * inv0, inv1 * inv1);
    // 1/|b|² and 1/|r|² without dividing again.
    let (inv_nb0, inv_nr0) = (inv0_2 * nr0, inv0_2 * nb0);
    let (inv_nb1, inv_nr1) = (inv1_2 * nr1, inv1_2 * nb1);
    let (a0, a1) = (w0 * inv_weight_scale, w1 * inv_weight_scale);

    let b_cross = b0.cross(b1);
    let r_cross = r0.cross(r1);
    let (cb2, cr2) = (b_cross.norm_squared(), r_cross.norm_squared());
    let min2 = super::PARALLEL_SIN_MIN * super::PARALLEL_SIN_MIN;

    // λ_max in closed form (see `Pair::lambda_max_and_slope`).
    let norm = inv0 * inv1;
    let cos_cos = b0.dot(b1) * r0.dot(r1) * norm;
    let sin_sin = float::sqrt(cb2 * cr2) * norm;
    let l2 = a0 * a0 + a1 * a1 + 2.0 * a0 * a1 * (cos_cos + sin_sin);
    let lambda = float::sqrt(l2.max(0.0));
    let slope = 8.0 * lambda * a0 * a1 * sin_sin;
    let lambda0 = a0 + a1;
    let degenerate = DEGENERATE_SLOPE * lambda0 * lambda0 * lambda0;
    // Not parallel in either frame, λ_max not repeated; written so that NaN fails too.
    let regular = (cb2 * inv_nb0 * inv_nb1 >= min2)
        & (cr2 * inv_nr0 * inv_nr1 >= min2)
        & (slope > degenerate);
    if !regular {
        return None;
    }

    // B = Σ aᵢ bᵢrᵢᵀ / (|bᵢ||rᵢ|), entry by entry.
    let (c0, c1) = (a0 * inv0, a1 * inv1);
    let (u0, u1) = (b0 * c0, b1 * c1);
    let bm = |i: usize, j: usize| u0[i] * r0[j] + u1[i] * r1[j];
    let (b00, b01, b02) = (bm(0, 0), bm(0, 1), bm(0, 2));
    let (b10, b11, b12) = (bm(1, 0), bm(1, 1), bm(1, 2));
    let (b20, b21, b22) = (bm(2, 0), bm(2, 1), bm(2, 2));
    let trace = b00 + b11 + b22;

    // M = (λ + tr B)I − (B + Bᵀ); q̄ = (adj(M) z, det M) when det M ≥ f′/4 (|q₄| ≥ ½).
    let shift = lambda + trace;
    let m = Sym3 {
        xx: shift - 2.0 * b00,
        xy: -(b01 + b10),
        xz: -(b02 + b20),
        yy: shift - 2.0 * b11,
        yz: -(b12 + b21),
        zz: shift - 2.0 * b22,
    };
    let adj_m = m.adjugate();
    let gamma = m.det_from(&adj_m);
    let z = Vector3::new(b12 - b21, b20 - b02, b01 - b10);
    let ned_from_body = if gamma >= 0.25 * slope {
        shuster_pair_quaternion(adj_m.mul(&z), gamma).ok()?
    } else {
        // Frame rotated by 180° about the axis k with the largest principal minor of λI − K
        // (f′ q_k², see `principal_minor`): adj(λI − K)_kk from the cofactors of M already
        // formed.
        let lms = lambda - trace;
        let minor = |adj_kk: f64, zi: f64, zj: f64, mii: f64, mij: f64, mjj: f64| {
            lms * adj_kk - (zi * zi * mjj - 2.0 * zi * zj * mij + zj * zj * mii)
        };
        let g0 = minor(adj_m.xx, z.y, z.z, m.yy, m.yz, m.zz);
        let g1 = minor(adj_m.yy, z.x, z.z, m.xx, m.xz, m.zz);
        let g2 = minor(adj_m.zz, z.x, z.y, m.xx, m.xy, m.yy);
        let (k, best) = if g1 > g0 { (1, g1) } else { (0, g0) };
        let (k, best) = if g2 > best { (2, g2) } else { (k, best) };
        if best <= gamma {
            // Only when all four are rounding noise, i.e. a degenerate λ_max.
            shuster_pair_quaternion(adj_m.mul(&z), gamma).ok()?
        } else {
            // B T_k: the columns other than k negated.
            let (s0, s1, s2) = match k {
                0 => (1.0, -1.0, -1.0),
                1 => (-1.0, 1.0, -1.0),
                _ => (-1.0, -1.0, 1.0),
            };
            let (k00, k01, k02) = (b00 * s0, b01 * s1, b02 * s2);
            let (k10, k11, k12) = (b10 * s0, b11 * s1, b12 * s2);
            let (k20, k21, k22) = (b20 * s0, b21 * s1, b22 * s2);
            let shift = lambda + (k00 + k11 + k22);
            let mk = Sym3 {
                xx: shift - 2.0 * k00,
                xy: -(k01 + k10),
                xz: -(k02 + k20),
                yy: shift - 2.0 * k11,
                yz: -(k12 + k21),
                zz: shift - 2.0 * k22,
            };
            let adj = mk.adjugate();
            let zk = Vector3::new(k12 - k21, k20 - k02, k01 - k10);
            let q_frame = shuster_pair_quaternion(adj.mul(&zk), mk.det_from(&adj)).ok()?;
            // R(q′) = T_k R(q): q = (0, e_k) ⊗ q′ up to sign, a signed permutation.
            let (w, v) = (q_frame.w, q_frame.imag());
            let q = match k {
                0 => Quaternion::new(-v.x, w, -v.z, v.y),
                1 => Quaternion::new(-v.y, v.z, w, -v.x),
                _ => Quaternion::new(-v.z, -v.y, v.x, w),
            };
            canonical(UnitQuaternion::new_unchecked(q))
        }
    };

    let covariance_rad2 = if COVARIANCE {
        let t = [sg0 * inv_sigma_scale, sg1 * inv_sigma_scale];
        let unique = covariance::pair_closed_form(b0, b1, nb0, nb1, &b_cross, cb2, [a0, a1], t);
        covariance::scaled_symmetric(unique, sigma_scale).ok()?
    } else {
        Matrix3::zeros()
    };
    Some(AttitudeSolution {
        ned_from_body,
        lambda_max: lambda * weight_scale,
        loss: (lambda0 - lambda).max(0.0) * weight_scale,
        covariance_rad2,
        iterations: 0,
    })
}

/// Our unit quaternion from Shuster's unnormalised `(x, q₄)`, `w ≥ 0`.
#[inline(always)]
fn shuster_pair_quaternion(x: Vector3<f64>, q4: f64) -> Result<UnitQuaternion<f64>, AttitudeError> {
    let inv_n = 1.0 / float::sqrt(x.norm_squared() + q4 * q4);
    if !(inv_n.is_finite() && inv_n > 0.0) {
        return Err(AttitudeError::IndeterminateAttitude);
    }
    let sign = if q4 < 0.0 { -inv_n } else { inv_n };
    let x = x * sign;
    Ok(UnitQuaternion::new_unchecked(Quaternion::new(
        q4 * sign,
        x.x,
        x.y,
        x.z,
    )))
}

/// A symmetric 3×3 matrix as its six distinct entries, for the scalar two-observation path.
#[derive(Clone, Copy)]
struct Sym3 {
    xx: f64,
    xy: f64,
    xz: f64,
    yy: f64,
    yz: f64,
    zz: f64,
}

impl Sym3 {
    /// The adjugate (symmetric too), as [`wahba::adjugate_sym`].
    #[inline(always)]
    fn adjugate(&self) -> Self {
        let Self {
            xx,
            xy,
            xz,
            yy,
            yz,
            zz,
        } = *self;
        Self {
            xx: yy * zz - yz * yz,
            xy: xz * yz - xy * zz,
            xz: xy * yz - xz * yy,
            yy: xx * zz - xz * xz,
            yz: xy * xz - xx * yz,
            zz: xx * yy - xy * xy,
        }
    }

    /// The determinant from the first row and the adjugate.
    #[inline(always)]
    fn det_from(&self, adj: &Self) -> f64 {
        self.xx * adj.xx + self.xy * adj.xy + self.xz * adj.xz
    }

    #[inline(always)]
    fn mul(&self, v: &Vector3<f64>) -> Vector3<f64> {
        Vector3::new(
            self.xx * v.x + self.xy * v.y + self.xz * v.z,
            self.xy * v.x + self.yy * v.y + self.yz * v.z,
            self.xz * v.x + self.yz * v.y + self.zz * v.z,
        )
    }
}

/// QUEST for any number of observations by the general path (Newton–Raphson on the
/// characteristic equation for three or more; the closed form of `λ_max` for two, but the
/// sums formed in a loop). [`quest`] is this for all but two observations; for two it is the
/// reference [`quest_pair`] is tested against.
///
/// Errors and guarantees as for [`quest`].
pub fn quest_general(observations: &[Observation]) -> Result<AttitudeSolution, AttitudeError> {
    let p = wahba::profile(observations)?;
    let (lambda, slope, iterations) = lambda_max(&p, observations.len())?;
    let q = quaternion(&p.b, lambda, slope)?;
    Ok(AttitudeSolution {
        ned_from_body: q,
        lambda_max: lambda * p.weight_scale,
        loss: (p.lambda0 - lambda).max(0.0) * p.weight_scale,
        covariance_rad2: covariance::from_profile(&p)?,
        iterations,
    })
}
