//! [`quest_pair`](super::quest_pair) over many epochs, [`LANES`] at a time in struct-of-arrays
//! form: every quantity of the straight-line kernel is an array over the lanes, so each
//! operation is one loop the compiler maps onto SIMD registers (two lanes: one SSE2 register
//! per quantity on baseline x86-64; four lanes spill most of them), with no call and no branch
//! per epoch. The two frames of the
//! sequential rotation are both formed and the right one selected per lane.
//!
//! The arithmetic is the scalar kernel's, operation for operation and in the same order, so each
//! lane's result is the scalar one to the bit (tested). A lane outside the kernel's regular case
//! (invalid or extreme input, parallel vectors, a degenerate `λ_max`) is solved again by
//! [`quest_pair`](super::quest_pair), which hands it to the general path: its result or error
//! is the general path's.

use super::quest::DEGENERATE_SLOPE;
use super::{AttitudeError, AttitudeSolution, Observation, PARALLEL_SIN_MIN, quest_pair};
use crate::float;
use crate::math::{Matrix3, Quaternion, UnitQuaternion};

/// Epochs per kernel call.
pub const LANES: usize = 2;

type L = [f64; LANES];
type B = [bool; LANES];
type V = [L; 3];

macro_rules! v {
    ($l:ident => $e:expr) => {
        core::array::from_fn::<_, LANES, _>(|$l| $e)
    };
}

#[inline(always)]
fn dot(a: &V, b: &V) -> L {
    v!(l => a[0][l] * b[0][l] + a[1][l] * b[1][l] + a[2][l] * b[2][l])
}

/// As nalgebra's `norm_squared`: `0 + ((x² + y²) + z²)`.
#[inline(always)]
fn norm2(a: &V) -> L {
    let d = dot(a, a);
    v!(l => 0.0 + d[l])
}

#[inline(always)]
fn cross(a: &V, b: &V) -> V {
    [
        v!(l => a[1][l] * b[2][l] - a[2][l] * b[1][l]),
        v!(l => a[2][l] * b[0][l] - a[0][l] * b[2][l]),
        v!(l => a[0][l] * b[1][l] - a[1][l] * b[0][l]),
    ]
}

/// A symmetric 3×3 matrix per lane: `[xx, xy, xz, yy, yz, zz]`.
type S = [L; 6];

#[inline(always)]
fn adjugate(m: &S) -> S {
    let [xx, xy, xz, yy, yz, zz] = m;
    [
        v!(l => yy[l] * zz[l] - yz[l] * yz[l]),
        v!(l => xz[l] * yz[l] - xy[l] * zz[l]),
        v!(l => xy[l] * yz[l] - xz[l] * yy[l]),
        v!(l => xx[l] * zz[l] - xz[l] * xz[l]),
        v!(l => xy[l] * xz[l] - xx[l] * yz[l]),
        v!(l => xx[l] * yy[l] - xy[l] * xy[l]),
    ]
}

#[inline(always)]
fn det_from(m: &S, adj: &S) -> L {
    v!(l => m[0][l] * adj[0][l] + m[1][l] * adj[1][l] + m[2][l] * adj[2][l])
}

#[inline(always)]
fn mul(m: &S, z: &V) -> V {
    let [xx, xy, xz, yy, yz, zz] = m;
    [
        v!(l => xx[l] * z[0][l] + xy[l] * z[1][l] + xz[l] * z[2][l]),
        v!(l => xy[l] * z[0][l] + yy[l] * z[1][l] + yz[l] * z[2][l]),
        v!(l => xz[l] * z[0][l] + yz[l] * z[1][l] + zz[l] * z[2][l]),
    ]
}

/// `M = (λ + tr B)I − (B + Bᵀ)` and `z` from the nine entries of `B` (row-major).
#[inline(always)]
fn rodrigues(b: &[L; 9], lambda: &L) -> (S, V) {
    let [b00, b01, b02, b10, b11, b12, b20, b21, b22] = b;
    let shift = v!(l => lambda[l] + (b00[l] + b11[l] + b22[l]));
    let m = [
        v!(l => shift[l] - 2.0 * b00[l]),
        v!(l => -(b01[l] + b10[l])),
        v!(l => -(b02[l] + b20[l])),
        v!(l => shift[l] - 2.0 * b11[l]),
        v!(l => -(b12[l] + b21[l])),
        v!(l => shift[l] - 2.0 * b22[l]),
    ];
    let z = [
        v!(l => b12[l] - b21[l]),
        v!(l => b20[l] - b02[l]),
        v!(l => b01[l] - b10[l]),
    ];
    (m, z)
}

/// Shuster's unnormalised `(x, q₄)` normalised with `w ≥ 0` as `[w, x, y, z]`, and whether the
/// norm was usable.
#[inline(always)]
fn shuster(x: &V, q4: &L) -> ([L; 4], B) {
    let n2 = norm2(x);
    let inv_n = v!(l => 1.0 / float::sqrt(n2[l] + q4[l] * q4[l]));
    let ok = v!(l => inv_n[l].is_finite() && inv_n[l] > 0.0);
    let sign = v!(l => if q4[l] < 0.0 { -inv_n[l] } else { inv_n[l] });
    (
        [
            v!(l => q4[l] * sign[l]),
            v!(l => x[0][l] * sign[l]),
            v!(l => x[1][l] * sign[l]),
            v!(l => x[2][l] * sign[l]),
        ],
        ok,
    )
}

/// `lo ≤ x ≤ hi` per lane (false for NaN).
#[inline(always)]
fn within(x: &L, lo: f64, hi: f64) -> B {
    v!(l => (x[l] >= lo) & (x[l] <= hi))
}

#[inline(always)]
fn and(a: B, b: B) -> B {
    v!(l => a[l] & b[l])
}

/// [`LANES`] epochs: the regular ones by the lane kernel, the others by
/// [`quest_pair`](super::quest_pair).
#[inline(always)]
fn solve_lanes(e: &[[Observation; 2]; LANES], out: &mut [Result<AttitudeSolution, AttitudeError>]) {
    let w0 = v!(l => e[l][0].weight);
    let w1 = v!(l => e[l][1].weight);
    let sg0 = v!(l => e[l][0].sigma_rad);
    let sg1 = v!(l => e[l][1].sigma_rad);
    let comp = |o: usize, body: bool| -> V {
        let g = |l: usize| {
            if body {
                &e[l][o].body
            } else {
                &e[l][o].reference
            }
        };
        [v!(l => g(l).x), v!(l => g(l).y), v!(l => g(l).z)]
    };
    let (b0, r0, b1, r1) = (comp(0, true), comp(0, false), comp(1, true), comp(1, false));
    let (nb0, nr0, nb1, nr1) = (norm2(&b0), norm2(&r0), norm2(&b1), norm2(&r1));
    let mut ok = within(&nb0, 1e-100, 1e100);
    for (x, lo, hi) in [
        (&nr0, 1e-100, 1e100),
        (&nb1, 1e-100, 1e100),
        (&nr1, 1e-100, 1e100),
        (&w0, 1e-50, 1e50),
        (&w1, 1e-50, 1e50),
        (&sg0, 1e-50, 1e50),
        (&sg1, 1e-50, 1e50),
    ] {
        ok = and(ok, within(x, lo, hi));
    }
    let weight_scale = v!(l => w0[l].max(w1[l]));
    let sigma_scale = v!(l => sg0[l].max(sg1[l]));
    let inv_ws = v!(l => 1.0 / weight_scale[l]);
    let inv_ss = v!(l => 1.0 / sigma_scale[l]);
    let inv0 = v!(l => 1.0 / float::sqrt(nb0[l] * nr0[l]));
    let inv1 = v!(l => 1.0 / float::sqrt(nb1[l] * nr1[l]));
    let inv_nb0 = v!(l => inv0[l] * inv0[l] * nr0[l]);
    let inv_nr0 = v!(l => inv0[l] * inv0[l] * nb0[l]);
    let inv_nb1 = v!(l => inv1[l] * inv1[l] * nr1[l]);
    let inv_nr1 = v!(l => inv1[l] * inv1[l] * nb1[l]);
    let a0 = v!(l => w0[l] * inv_ws[l]);
    let a1 = v!(l => w1[l] * inv_ws[l]);

    let b_cross = cross(&b0, &b1);
    let r_cross = cross(&r0, &r1);
    let (cb2, cr2) = (norm2(&b_cross), norm2(&r_cross));
    let min2 = PARALLEL_SIN_MIN * PARALLEL_SIN_MIN;
    let (dot_b, dot_r) = (dot(&b0, &b1), dot(&r0, &r1));
    let norm = v!(l => inv0[l] * inv1[l]);
    let cos_cos = v!(l => dot_b[l] * dot_r[l] * norm[l]);
    let sin_sin = v!(l => float::sqrt(cb2[l] * cr2[l]) * norm[l]);
    let l2 =
        v!(l => a0[l] * a0[l] + a1[l] * a1[l] + 2.0 * a0[l] * a1[l] * (cos_cos[l] + sin_sin[l]));
    let lambda = v!(l => float::sqrt(l2[l].max(0.0)));
    let slope = v!(l => 8.0 * lambda[l] * a0[l] * a1[l] * sin_sin[l]);
    let lambda0 = v!(l => a0[l] + a1[l]);
    ok = v!(l => ok[l]
        & (cb2[l] * inv_nb0[l] * inv_nb1[l] >= min2)
        & (cr2[l] * inv_nr0[l] * inv_nr1[l] >= min2)
        & (slope[l] > DEGENERATE_SLOPE * lambda0[l] * lambda0[l] * lambda0[l]));

    let c0 = v!(l => a0[l] * inv0[l]);
    let c1 = v!(l => a1[l] * inv1[l]);
    let u0: V = core::array::from_fn(|i| v!(l => b0[i][l] * c0[l]));
    let u1: V = core::array::from_fn(|i| v!(l => b1[i][l] * c1[l]));
    let bm: [L; 9] = core::array::from_fn(
        |ij| v!(l => u0[ij / 3][l] * r0[ij % 3][l] + u1[ij / 3][l] * r1[ij % 3][l]),
    );
    let trace = v!(l => bm[0][l] + bm[4][l] + bm[8][l]);
    let (m, z) = rodrigues(&bm, &lambda);
    let adj_m = adjugate(&m);
    let gamma = det_from(&m, &adj_m);
    let (q_main, ok_main) = shuster(&mul(&adj_m, &z), &gamma);

    // The rotated frame, k by the largest principal minor (see `quest_pair`).
    let lms = v!(l => lambda[l] - trace[l]);
    let minor = |adj: &L, zi: &L, zj: &L, mii: &L, mij: &L, mjj: &L| -> L {
        v!(l => lms[l] * adj[l]
            - (zi[l] * zi[l] * mjj[l] - 2.0 * zi[l] * zj[l] * mij[l] + zj[l] * zj[l] * mii[l]))
    };
    let [mxx, mxy, mxz, myy, myz, mzz] = &m;
    let g0 = minor(&adj_m[0], &z[1], &z[2], myy, myz, mzz);
    let g1 = minor(&adj_m[3], &z[0], &z[2], mxx, mxz, mzz);
    let g2 = minor(&adj_m[5], &z[0], &z[1], mxx, mxy, myy);
    let k01: [usize; LANES] = v!(l => if g1[l] > g0[l] { 1 } else { 0 });
    let best01 = v!(l => if g1[l] > g0[l] { g1[l] } else { g0[l] });
    let k: [usize; LANES] = v!(l => if g2[l] > best01[l] { 2 } else { k01[l] });
    let best = v!(l => if g2[l] > best01[l] { g2[l] } else { best01[l] });
    let main = v!(l => gamma[l] >= 0.25 * slope[l] || best[l] <= gamma[l]);
    // B T_k: the columns other than k negated.
    let sign = |col: usize| -> L { v!(l => if col == k[l] { 1.0 } else { -1.0 }) };
    let signs = [sign(0), sign(1), sign(2)];
    let bk: [L; 9] = core::array::from_fn(|ij| v!(l => bm[ij][l] * signs[ij % 3][l]));
    let (mk, zk) = rodrigues(&bk, &lambda);
    let adj_k = adjugate(&mk);
    let (qf, ok_frame) = shuster(&mul(&adj_k, &zk), &det_from(&mk, &adj_k));
    // q = (0, e_k) ⊗ q′ up to sign, then w ≥ 0.
    let [fw, fx, fy, fz] = &qf;
    let rot: [L; 4] = [
        v!(l => [-fx[l], -fy[l], -fz[l]][k[l]]),
        v!(l => [fw[l], fz[l], -fy[l]][k[l]]),
        v!(l => [-fz[l], fw[l], fx[l]][k[l]]),
        v!(l => [fy[l], -fx[l], fw[l]][k[l]]),
    ];
    let flip = v!(l => if rot[0][l] < 0.0 { -1.0 } else { 1.0 });
    let q: [L; 4] =
        core::array::from_fn(|i| v!(l => if main[l] { q_main[i][l] } else { rot[i][l] * flip[l] }));
    ok = v!(l => ok[l] & if main[l] { ok_main[l] } else { ok_frame[l] });

    // Covariance in closed form (`covariance::pair_closed_form`).
    let t0 = v!(l => sg0[l] * inv_ss[l]);
    let t1 = v!(l => sg1[l] * inv_ss[l]);
    let g_0 = v!(l => a0[l] * a0[l] * t0[l] * t0[l]);
    let g_1 = v!(l => a1[l] * a1[l] * t1[l] * t1[l]);
    let inv_n2 = v!(l => 1.0 / cb2[l]);
    let inv_l0 = v!(l => 1.0 / lambda0[l]);
    let cn = v!(l => (g_0[l] + g_1[l]) * inv_l0[l] * inv_l0[l] * inv_n2[l]);
    let cc1 = v!(l => t0[l] * t0[l] * nb0[l] * inv_n2[l]);
    let cc0 = v!(l => t1[l] * t1[l] * nb1[l] * inv_n2[l]);
    const IJ: [(usize, usize); 6] = [(0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2)];
    let unique: [L; 6] = core::array::from_fn(|e| {
        let (i, j) = IJ[e];
        v!(l => (b_cross[i][l] * b_cross[j][l]) * cn[l]
            + (b1[i][l] * b1[j][l]) * cc1[l]
            + (b0[i][l] * b0[j][l]) * cc0[l])
    });
    for u in &unique {
        ok = v!(l => ok[l] & u[l].is_finite());
    }
    let cov: [L; 6] =
        core::array::from_fn(|e| v!(l => unique[e][l] * sigma_scale[l] * sigma_scale[l]));

    for (l, o) in out.iter_mut().enumerate().take(LANES) {
        *o = if ok[l] {
            let (q00, q01, q02) = (cov[0][l], cov[1][l], cov[2][l]);
            let (q11, q12, q22) = (cov[3][l], cov[4][l], cov[5][l]);
            Ok(AttitudeSolution {
                ned_from_body: UnitQuaternion::new_unchecked(Quaternion::new(
                    q[0][l], q[1][l], q[2][l], q[3][l],
                )),
                lambda_max: lambda[l] * weight_scale[l],
                loss: (lambda0[l] - lambda[l]).max(0.0) * weight_scale[l],
                covariance_rad2: Matrix3::new(q00, q01, q02, q01, q11, q12, q02, q12, q22),
                iterations: 0,
            })
        } else {
            quest_pair(&e[l])
        };
    }
}

/// [`quest_pair`](super::quest_pair) over a batch of epochs into the caller's `out` (no
/// allocation): epoch `i`'s result goes to `out[i]`, each epoch on its own (one failing epoch
/// does not stop the others), the same results to the bit as one [`quest_pair`] call per
/// epoch. Solves `min(epochs.len(), out.len())` epochs, [`LANES`] at a time (see the module
/// documentation), and returns that count.
pub fn quest_batch(
    epochs: &[[Observation; 2]],
    out: &mut [Result<AttitudeSolution, AttitudeError>],
) -> usize {
    let n = epochs.len().min(out.len());
    let (epochs, out) = (&epochs[..n], &mut out[..n]);
    let mut chunks = epochs.chunks_exact(LANES);
    let mut outs = out.chunks_exact_mut(LANES);
    for (e, o) in (&mut chunks).zip(&mut outs) {
        if let Ok(e) = <&[[Observation; 2]; LANES]>::try_from(e) {
            solve_lanes(e, o);
        }
    }
    for (e, o) in chunks.remainder().iter().zip(outs.into_remainder()) {
        *o = quest_pair(e);
    }
    n
}
