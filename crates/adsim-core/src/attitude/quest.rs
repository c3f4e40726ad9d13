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
//! 3. Two observations ([`quest_pair`], which [`quest`] takes for two) skip `B`, `K` and the
//!    adjugate: the optimum aligns the two frames' normals and turns about them by the angle
//!    of `λ(φ) = C cos φ + S sin φ`, Markley's closed form (see `pair_kernel`). The general
//!    path stays the reference for two and the path for three or more.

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
    // The pair by reference: the copy onto the stack that `[o0, o1]` made cost some 20 ns per
    // call on one repeated problem (stored in other widths than the kernel loads it, which
    // defeats store-to-load forwarding, we believe; `quest_ir time single`: 94 -> 76 ns).
    match <&[Observation; 2]>::try_from(observations) {
        Ok(pair) => quest_pair(pair),
        Err(_) => quest_general(observations),
    }
}

/// QUEST for exactly two observations (a magnetometer and an accelerometer): the optimal
/// attitude of [`quest_general`], more accurately (no `B` is formed: the attitude is within
/// rounding of the normals, `~1e-14` rad, of the exact optimum whatever the weights' ratio,
/// where [`quest_general`] loses `ε/(g sin²θ)` at a ratio `1/g`), in straight-line scalar
/// code: no loop over the observations, `λ_max` and the quaternion in closed form (Markley's
/// two-vector form of the optimum), the covariance in closed form (the one [`quest_general`]
/// uses for two), validity tested without branching. Inputs outside the fast path's range (a squared norm, weight² or σ²
/// beyond 1e±100, where the general path rescales) and every error go to [`quest_general`],
/// so errors are the general path's by construction; [`quest`] calls it for two.
///
/// Errors and guarantees as for [`quest`].
#[inline]
pub fn quest_pair(observations: &[Observation; 2]) -> Result<AttitudeSolution, AttitudeError> {
    pair_kernel::<true, _>(observations, |r| r)
}

/// [`quest_pair`] written into `out`: every exit of the kernel stores its own result (see
/// `pair_kernel`'s `emit`), so the solution goes straight to the caller's slot instead of
/// through a temporary and a copy (the general path, rare, is out of line).
#[inline(always)]
pub(crate) fn quest_pair_into(
    observations: &[Observation; 2],
    out: &mut Result<AttitudeSolution, AttitudeError>,
) {
    pair_kernel::<true, _>(observations, |r| *out = r);
}

/// The general path for the kernel's irregular inputs.
#[cold]
#[inline(never)]
fn general_cold(observations: &[Observation; 2]) -> Result<AttitudeSolution, AttitudeError> {
    quest_general(observations)
}

/// The attitude, `λ_max` and loss of [`quest_pair`] without the covariance (which is left
/// zero), for callers that form their own ([`super::quest_full`]).
#[inline]
pub(crate) fn quest_pair_attitude(
    observations: &[Observation; 2],
) -> Result<AttitudeSolution, AttitudeError> {
    pair_kernel::<false, _>(observations, |r| r)
}

/// `lo ≤ x ≤ hi` for every `x` (false for NaN), without branching.
#[inline(always)]
fn all_within<const N: usize>(xs: [f64; N], lo: f64, hi: f64) -> bool {
    xs.iter().fold(true, |ok, &x| ok & (x >= lo) & (x <= hi))
}

/// Below this `1 + b̂₃·r̂₃` (the two frames' normals more than ~160° apart) the pair kernel
/// solves in a reference frame turned by 180° about a coordinate axis, where it is at least
/// 1.3. Above it the normal-aligning quaternion `(1 + b̂₃·r̂₃, b̂₃ × r̂₃)` has norm
/// `√(2(1 + b̂₃·r̂₃)) ≥ ⅓` for components of absolute error `ε`: at most `3ε` relative.
const PAIR_TURN_THRESHOLD: f64 = 1.0 / 16.0;

/// The two-observation kernel: anything but a regular problem (invalid or extreme input,
/// parallel vectors, a degenerate `λ_max`) goes to the general path, out of line. Every exit
/// hands its result to `emit` (the identity, or a store into a batch's slot), so the result
/// is built where it goes, not in an `Option` that is then copied (136 bytes per solve).
///
/// For two observations the optimal attitude maps the reference frame's normal
/// `r̂₃ = r₀ × r₁/|r₀ × r₁|` onto the body's `b̂₃` exactly, and the turn about `b̂₃` that
/// follows maximises `λ(φ) = C cos φ + S sin φ`, so `λ_max = √(C² + S²)` is the closed form
/// of Shuster & Oh. Markley's form of that solution (J. Guid. Control Dyn. 25(2), 2002,
/// "Fast quaternion attitude estimation from two vector measurements"), with `W = Σ aᵢ b̂ᵢ × r̂ᵢ`
/// and `D = Σ aᵢ b̂ᵢ·r̂ᵢ`:
///
/// `α = (1 + b̂₃·r̂₃) D + (b̂₃ × r̂₃)·W`, `β = (b̂₃ + r̂₃)·W`, `γ = √(α² + β²) = (1 + b̂₃·r̂₃) λ_max`,
///
/// Shuster's `q̄ ∝ [(γ + α)(b̂₃ × r̂₃) + β(b̂₃ + r̂₃); (γ + α)(1 + b̂₃·r̂₃)]` for `α ≥ 0`, and the
/// same quaternion scaled by `β/(γ + α) = (γ − α)/β`, `[β(b̂₃ × r̂₃) + (γ − α)(b̂₃ + r̂₃);
/// β(1 + b̂₃·r̂₃)]`, for `α < 0` (a select, no cancellation in either). No matrix is formed: the
/// attitude's error is that of the normals (`ε/sin θ`, `θ` the angle between a frame's two
/// vectors), whatever the weights' ratio, where `B`'s rounding costs the light observation's
/// information `ε/(g sin²θ)` at a weight ratio `1/g`. `γ` is taken from `λ_max`, so six
/// square roots and four divisions serve the whole solution with its covariance. When `b̂₃ ≈ −r̂₃`
/// ([`PAIR_TURN_THRESHOLD`]) every term vanishes; the reference frame is then turned by 180°
/// about the axis `k` with the largest `b̂₃ₖ r̂₃ₖ` (Shuster's sequential rotation) and the
/// result turned back.
///
/// Measured and not kept (`examples/quest_ir`, callgrind instructions per solve for `single` /
/// `pair` against 546 / 527; wall times beside a load of 8-10 on two cores): the quaternion
/// solved with (D, W, λ) scaled by S/λ₀ (`S = |b₀||r₀||b₁||r₁|`, it is homogeneous in them),
/// so that `λ′ = √((a₀² + a₁²)S² + 2a₀a₁ S·S cos)` needs no division before the square root
/// and the quaternion's chain loses the division `1/S`: 567 / 553, and slower (the bench's
/// `quest/2 observations`, the two builds alternated: 70-74 ns against 67-69), so the solve is
/// bound by its instructions rather than that chain; one division for both `1/S` and the covariance's `1/λ₀`: 558 / 516; the
/// covariance's outer products with a pre-scaled factor: 543 / 523, a change of the
/// covariance's last bits for 3 instructions.
#[inline(always)]
fn pair_kernel<const COVARIANCE: bool, R>(
    observations: &[Observation; 2],
    emit: impl FnOnce(Result<AttitudeSolution, AttitudeError>) -> R,
) -> R {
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
    // weights and σ so that their squares and products stay finite and normal, so the weights
    // need no normalising here (λ and the loss come out in the caller's units).
    let fast = all_within([nb0, nr0, nb1, nr1], 1e-100, 1e100)
        & all_within([w0, w1, sg0, sg1], 1e-50, 1e50);
    if !fast {
        return emit(general_cold(observations));
    }
    // sᵢ = |bᵢ||rᵢ| ∈ [1e-100, 1e100]; one division gives both 1/sᵢ.
    let (s0, s1) = (float::sqrt(nb0 * nr0), float::sqrt(nb1 * nr1));
    let inv01 = 1.0 / (s0 * s1);
    let (inv0, inv1) = (s1 * inv01, s0 * inv01);

    let n = b0.cross(b1);
    let rn = r0.cross(r1);
    let (cb2, cr2) = (n.norm_squared(), rn.norm_squared());
    let min2 = super::PARALLEL_SIN_MIN * super::PARALLEL_SIN_MIN;
    // Not parallel in either frame: |b₀ × b₁|² ≥ 1e-12 |b₀|²|b₁|² (written so NaN fails).
    let parallel_ok = (cb2 >= min2 * (nb0 * nb1)) & (cr2 >= min2 * (nr0 * nr1));
    let (len_n, len_rn) = (float::sqrt(cb2), float::sqrt(cr2));

    // λ_max in closed form: λ² = a₀² + a₁² + 2a₀a₁ cos(θ_b − θ_r) (see `Pair`).
    let cos_cos = b0.dot(b1) * r0.dot(r1) * inv01;
    let sin_sin = (len_n * len_rn) * inv01;
    let l2 = w0 * w0 + w1 * w1 + 2.0 * w0 * w1 * (cos_cos + sin_sin);
    let lambda = float::sqrt(l2.max(0.0));
    let slope = 8.0 * lambda * w0 * w1 * sin_sin;
    let lambda0 = w0 + w1;
    // λ_max not repeated (`DEGENERATE_SLOPE`; both sides are of degree 3 in the weights).
    let regular = parallel_ok & (slope > DEGENERATE_SLOPE * lambda0 * lambda0 * lambda0);
    if !regular {
        return emit(general_cold(observations));
    }

    // The unit normals, from one division: |n||r| ∈ [1e-206, 1e200].
    let inv_nr = 1.0 / (len_n * len_rn);
    let (inv_n, inv_r) = (len_rn * inv_nr, len_n * inv_nr);
    let b3 = n * inv_n;
    let r3 = rn * inv_r;
    let (c0, c1) = (w0 * inv0, w1 * inv1);
    let ned_from_body = if 1.0 + b3.dot(&r3) >= PAIR_TURN_THRESHOLD {
        let d = c0 * b0.dot(r0) + c1 * b1.dot(r1);
        let w = b0.cross(r0) * c0 + b1.cross(r1) * c1;
        let (qw, qv) = markley(&b3, &r3, d, &w, lambda);
        pair_unit(qw, qv)
    } else {
        // Turn the reference frame by 180° about k (`T_k = 2e_ke_kᵀ − I`, proper): there
        // b̂₃·T_k r̂₃ = 2 b̂₃ₖ r̂₃ₖ − b̂₃·r̂₃ ≥ −b̂₃·r̂₃/3 (the largest of three terms summing to
        // b̂₃·r̂₃), so 1 + b̂₃·T_k r̂₃ ≥ 1.3 here.
        let p = b3.component_mul(&r3);
        let k = if p.y > p.x { 1 } else { 0 };
        let k = if p.z > p[k] { 2 } else { k };
        let turn = |v: &Vector3<f64>| {
            let mut t = -v;
            t[k] = v[k];
            t
        };
        let (t0, t1, t3) = (turn(r0), turn(r1), turn(&r3));
        let d = c0 * b0.dot(&t0) + c1 * b1.dot(&t1);
        let w = b0.cross(&t0) * c0 + b1.cross(&t1) * c1;
        let (qw, qv) = markley(&b3, &t3, d, &w, lambda);
        // R(q′) = T_k R(q): q = (0, e_k) ⊗ q′ up to sign, a signed permutation of q′.
        let (qw, qv) = match k {
            0 => (-qv.x, Vector3::new(qw, -qv.z, qv.y)),
            1 => (-qv.y, Vector3::new(qv.z, qw, -qv.x)),
            _ => (-qv.z, Vector3::new(-qv.y, qv.x, qw)),
        };
        pair_unit(qw, qv)
    };

    let covariance_rad2 = if COVARIANCE {
        covariance::pair_closed_form_unit_normal(b0, b1, nb0, nb1, &b3, inv_n, [w0, w1], [sg0, sg1])
    } else {
        Matrix3::zeros()
    };
    emit(Ok(AttitudeSolution {
        ned_from_body,
        lambda_max: lambda,
        loss: (lambda0 - lambda).max(0.0),
        covariance_rad2,
        iterations: 0,
    }))
}

/// Markley's unnormalised quaternion `(w, v)` (ours, `ned_from_body`; Shuster's `q̄` of `A` in
/// the same four numbers) from the unit normals, `D`, `W` and `λ_max` (see [`pair_kernel`]).
#[inline(always)]
fn markley(
    b3: &Vector3<f64>,
    r3: &Vector3<f64>,
    d: f64,
    w: &Vector3<f64>,
    lambda: f64,
) -> (f64, Vector3<f64>) {
    let one_c = 1.0 + b3.dot(r3);
    let x = b3.cross(r3);
    let e = b3 + r3;
    let alpha = one_c * d + x.dot(w);
    let beta = e.dot(w);
    let gamma = one_c * lambda;
    let (p, s) = if alpha >= 0.0 {
        (gamma + alpha, beta)
    } else {
        (beta, gamma - alpha)
    };
    (p * one_c, x * p + e * s)
}

/// The unit quaternion with `w ≥ 0` from a non-zero `(w, v)` of moderate scale.
///
/// The norm is summed from the components on purpose. The solve's speed is bound by its
/// critical path (square root, division, `λ_max`'s square root, this square root and division),
/// and `|q|² = 2(1 + c)((γ + |α|)² + β²)` (`x ⊥ e`, `|x|² + (1 + c)² = |e|² = 2(1 + c)`) would
/// shorten it, but measured (`quest_ir time`, beside load) no faster, with `|q|` ~20ε from 1
/// near the turn threshold; the shorter `4(1 + c)γ(γ + |α|)` was 5 ns faster but assumes
/// `γ² = α² + β²`, which `γ = (1 + c)λ_max` misses by the normals' rounding: `|q|` 2e-13 from 1
/// at sin θ = 1e-5 (the near-degenerate test in `tests/quest_pair.rs` catches it).
#[inline(always)]
fn pair_unit(w: f64, v: Vector3<f64>) -> UnitQuaternion<f64> {
    let inv = 1.0 / float::sqrt(v.norm_squared() + w * w);
    let sign = if w < 0.0 { -inv } else { inv };
    let v = v * sign;
    UnitQuaternion::new_unchecked(Quaternion::new(w * sign, v.x, v.y, v.z))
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
