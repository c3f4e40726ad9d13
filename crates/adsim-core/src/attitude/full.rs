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
//! Two observations whose errors are correlated (calibrations that share a measurement) add
//! `F⁻¹ (a₀a₁ ([b₀×] C₀₁ [b₁×]ᵀ + [b₁×] C₀₁ᵀ [b₀×]ᵀ)) F⁻¹` ([`full_cross_covariance`]).

use super::quest::quest_pair_attitude;
use super::{AttitudeError, Observation, wahba};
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

/// `tr` of [`direction_covariance`], `(tr C − ûᵀCû)/|v|²` (the projection is idempotent), without
/// forming the matrix.
#[inline]
fn direction_variance_sum(v: &Vector3<f64>, cov: &Matrix3<f64>) -> f64 {
    let n2 = v.norm_squared();
    (cov.trace() - v.dot(&(cov * v)) / n2) / n2
}

/// `c` when `cov = c I` exactly (a sensor noise or reference σ given per axis), else `None`.
#[inline]
fn isotropic(cov: &Matrix3<f64>) -> Option<f64> {
    let c = cov[(0, 0)];
    let off = [
        cov[(0, 1)],
        cov[(0, 2)],
        cov[(1, 0)],
        cov[(1, 2)],
        cov[(2, 0)],
        cov[(2, 1)],
    ];
    (cov[(1, 1)] == c && cov[(2, 2)] == c && off.iter().all(|&x| x == 0.0)).then_some(c)
}

/// `[u×] X [u×]ᵀ`: the columns of `[u×] X` are `u × Xⱼ`, and the rows of `Y [u×]ᵀ` are `u × Yᵢ`.
#[inline]
fn sandwich(u: &Vector3<f64>, x: &Matrix3<f64>) -> Matrix3<f64> {
    let y = Matrix3::from_columns(&[
        u.cross(&x.column(0).into_owned()),
        u.cross(&x.column(1).into_owned()),
        u.cross(&x.column(2).into_owned()),
    ]);
    Matrix3::from_rows(&[
        u.cross(&y.row(0).transpose()).transpose(),
        u.cross(&y.row(1).transpose()).transpose(),
        u.cross(&y.row(2).transpose()).transpose(),
    ])
}

/// QUEST on two observations, with the general covariance of the module documentation.
///
/// QUEST itself is given, per observation, the isotropic σ of its mean perpendicular direction
/// variance (it serves only its loss normalisation); the covariance is then the full model's.
///
/// The algebra is the module documentation's, arranged for two observations: `[b̂×]` annihilates
/// `b̂`, so the body term is `[b̂×] C_b [b̂×]ᵀ/|b|²` without the projection; an isotropic
/// covariance `cI` (the pipeline's reference σ, an uncalibrated sensor's noise) gives
/// `c(I − b̂b̂ᵀ)/|b|²` and, for the reference, `c((I − b̂b̂ᵀ) − wwᵀ)/|r|²` with `w = b̂ × A r̂`; and
/// `F⁻¹ = n̂n̂ᵀ/(a₀ + a₁) + (b̂₁b̂₁ᵀ/a₀ + b̂₀b̂₀ᵀ/a₁)/s²` (`n = b̂₀ × b̂₁`, `s = |n|`; see
/// `covariance.rs`) replaces the general inverse.
///
/// Errors: those of [`quest_pair`](super::quest_pair), and [`AttitudeError::ParallelObservations`] when `F` is
/// singular.
pub fn quest_full(obs: &[FullObservation; 2]) -> Result<FullSolution, AttitudeError> {
    let quest_obs = obs.map(|o| {
        let variance = direction_variance_sum(&o.body, &o.body_cov)
            + direction_variance_sum(&o.reference, &o.reference_cov);
        let sigma = crate::float::sqrt(variance / 2.0).max(1e-9);
        Observation::new(o.body, o.reference, o.weight, sigma)
    });
    let sol = quest_pair_attitude(&quest_obs)?;
    let body_from_ned = sol.ned_from_body.inverse();
    // QUEST has accepted both vectors (non-zero, finite).
    let unit = |v: &Vector3<f64>| wahba::unit(v).ok_or(AttitudeError::ParallelObservations);
    let u = [unit(&obs[0].body)?, unit(&obs[1].body)?];
    let mut s = Matrix3::zeros();
    for (o, u) in obs.iter().zip(&u) {
        let projector = Matrix3::identity() - u * u.transpose();
        let nb2 = o.body.norm_squared();
        let body = match isotropic(&o.body_cov) {
            Some(c) => projector * (c / nb2),
            None => sandwich(u, &o.body_cov) / nb2,
        };
        // A reference error δr appears in the body frame as −A δr.
        let reference = match isotropic(&o.reference_cov) {
            Some(c) => {
                let w = u.cross(&(body_from_ned * o.reference));
                let nr2 = o.reference.norm_squared();
                (projector - w * w.transpose() / nr2) * (c / nr2)
            }
            None => {
                let a = body_from_ned.to_rotation_matrix().into_inner();
                let cr = a * direction_covariance(&o.reference, &o.reference_cov) * a.transpose();
                sandwich(u, &cr)
            }
        };
        s += (body + reference) * (o.weight * o.weight);
    }
    let (w0, w1) = (obs[0].weight, obs[1].weight);
    let n = u[0].cross(&u[1]);
    let s2 = n.norm_squared();
    let f_inv = n * n.transpose() / (s2 * (w0 + w1))
        + (u[1] * u[1].transpose() / w0 + u[0] * u[0].transpose() / w1) / s2;
    if !f_inv.iter().all(|x| x.is_finite()) {
        return Err(AttitudeError::ParallelObservations);
    }
    let p = f_inv * s * f_inv;
    Ok(FullSolution {
        ned_from_body: sol.ned_from_body,
        covariance_rad2: (p + p.transpose()) * 0.5,
        loss: sol.loss,
    })
}

/// What a correlation between the two observations' measured vectors adds to
/// [`quest_full`]'s covariance (rad², body): `F⁻¹ (a₀a₁ (X + Xᵀ)) F⁻¹` with
/// `X = [b̂₀×] C₀₁ [b̂₁×]ᵀ / (|b₀| |b₁|)` and `C₀₁ = E[δb₀ δb₁ᵀ]` (body frame, the vectors'
/// units), the cross terms of the module documentation's sum (the attitude error is
/// `F⁻¹ Σ aᵢ [b̂ᵢ×] δb̂ᵢ` to first order). A common rotation of both vectors is an attitude error
/// that their weights do not average away; opposite errors cancel. `None` when `F` is singular
/// (parallel vectors) or an input is not finite.
pub fn full_cross_covariance(
    obs: &[FullObservation; 2],
    cross_body: &Matrix3<f64>,
) -> Option<Matrix3<f64>> {
    let u = [wahba::unit(&obs[0].body)?, wahba::unit(&obs[1].body)?];
    let (w0, w1) = (obs[0].weight, obs[1].weight);
    let n = u[0].cross(&u[1]);
    let s2 = n.norm_squared();
    let f_inv = n * n.transpose() / (s2 * (w0 + w1))
        + (u[1] * u[1].transpose() / w0 + u[0] * u[0].transpose() / w1) / s2;
    let x = skew(&u[0])
        * cross_body
        * skew(&u[1]).transpose()
        * (w0 * w1 / (obs[0].body.norm() * obs[1].body.norm()));
    let p = f_inv * (x + x.transpose()) * f_inv;
    p.iter()
        .all(|v| v.is_finite())
        .then(|| (p + p.transpose()) * 0.5)
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::expect_used)]
    use super::*;

    /// Correlated errors of the two measured vectors, drawn jointly: the spread of the QUEST
    /// attitude matches `quest_full`'s covariance plus [`full_cross_covariance`], and not
    /// `quest_full`'s alone (a common tilt of both vectors is not averaged by the weights).
    #[test]
    fn correlated_vector_errors_add_the_cross_term() {
        let q = UnitQuaternion::from_euler_angles(0.05, -0.03, 2.3);
        let b = Vector3::new(17_180.0, -6_740.0, -13_500.0);
        let g = Vector3::new(0.0, 0.0, -9.787);
        let (bb, gb) = (q.inverse() * b, q.inverse() * g);
        // Each vector tilted by a common rotation δ about body x and y (σ 5 mrad) plus its own
        // small noise: δb_i = δ × b_i + n_i.
        let (sd, sm, sa) = (5e-3, 20.0, 0.004);
        // E[δδᵀ] of a tilt about body x and y only
        let pxy = Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, 0.0)) * (sd * sd);
        let cm = skew(&bb) * pxy * skew(&bb).transpose() + Matrix3::identity() * (sm * sm);
        let ca = skew(&gb) * pxy * skew(&gb).transpose() + Matrix3::identity() * (sa * sa);
        let cross = skew(&bb) * pxy * skew(&gb).transpose();
        let obs = [
            FullObservation {
                body: bb,
                body_cov: cm,
                reference: b,
                reference_cov: Matrix3::zeros(),
                weight: 0.625,
            },
            FullObservation {
                body: gb,
                body_cov: ca,
                reference: g,
                reference_cov: Matrix3::zeros(),
                weight: 0.375,
            },
        ];
        let p0 = quest_full(&obs).unwrap().covariance_rad2;
        let p = p0 + full_cross_covariance(&obs, &cross).unwrap();
        // Monte Carlo with a small deterministic generator (Box–Muller).
        let mut seed = 7u64;
        let mut uniform = || {
            seed = seed
                .wrapping_mul(6_364_136_223_846_793_005)
                .wrapping_add(1_442_695_040_888_963_407);
            ((seed >> 11) as f64 + 0.5) / (1u64 << 53) as f64
        };
        let mut normal = || {
            let (u1, u2) = (uniform(), uniform());
            crate::float::sqrt(-2.0 * crate::float::ln(u1))
                * crate::float::sin_cos(2.0 * core::f64::consts::PI * u2).1
        };
        const N: usize = 4000;
        let mut sum = Matrix3::zeros();
        for _ in 0..N {
            let d = Vector3::new(normal() * sd, normal() * sd, 0.0);
            let nm = Vector3::new(normal(), normal(), normal()) * sm;
            let na = Vector3::new(normal(), normal(), normal()) * sa;
            let mut o = obs;
            o[0].body = bb + d.cross(&bb) + nm;
            o[1].body = gb + d.cross(&gb) + na;
            let est = quest_full(&o).unwrap().ned_from_body;
            let e = (est.inverse() * q).scaled_axis();
            sum += e * e.transpose() / N as f64;
        }
        // every axis as the cross term says; and it changes the σ of at least one by 30 %
        let mut change: f64 = 0.0;
        for i in 0..3 {
            let r = sum[(i, i)] / p[(i, i)];
            assert!(
                (r - 1.0).abs() < 0.1,
                "axis {i}: {} vs {} (ratio {r}; {} without the cross term)",
                sum[(i, i)],
                p[(i, i)],
                p0[(i, i)]
            );
            change = change.max((p[(i, i)] / p0[(i, i)] - 1.0).abs());
        }
        assert!(
            change > 0.3,
            "the cross term changes the variances by {change} only"
        );
        let zero = full_cross_covariance(&obs, &Matrix3::zeros()).unwrap();
        assert!(zero.iter().all(|&x| x == 0.0));
    }
}
