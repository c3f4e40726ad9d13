//! QUEST against the references nobody here tuned: Markley's two-observation closed form,
//! Davenport's q-method (nalgebra's symmetric eigen-solver), exact noise-free truths, the
//! conventions of DESIGN.md written out by hand (Shuster's A(q̄), elementary rotations), and a
//! Monte Carlo of the reported covariance (NEES against its χ² band).
#![allow(clippy::unwrap_used, clippy::expect_used)]

use adsim_core::attitude::{
    AttitudeError, AttitudeSolution, Euler, MAX_NEWTON_ITERATIONS, Observation, attitude_error_rad,
    attitude_matrix, canonical, error_quaternion, euler_covariance, euler_from_quaternion,
    hamilton_from_shuster, q_method, quaternion_from_euler, quest, quest_covariance,
    shuster_from_hamilton, two_observation,
};
use adsim_core::math::{Matrix3, Quaternion, UnitQuaternion, Vector3, quat_to_wxyz};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use rand_distr::{Distribution, StandardNormal};
use std::f64::consts::{FRAC_PI_2, PI};

/// Solvers agree to this (rad) for weight ratios up to 10² (the requirement).
const AGREE_TOL_RAD: f64 = 1e-12;
/// Beyond a ratio of 10², agreement to `AGREE_PER_RATIO_RAD × ratio`: the q-method's and
/// QUEST's eigenvector precision is rounding / eigenvalue gap, and the gap shrinks with the
/// lighter weight.
const AGREE_PER_RATIO_RAD: f64 = 1e-14;
/// Noise-free problems, weight ratios up to 10²: the eigen-solvers recover the truth to this
/// (rad); their error is rounding / eigenvalue gap, the gap ∝ lighter weight × sin θ_b sin θ_r.
const TRUTH_TOL_RAD: f64 = 1e-12;
/// Noise-free problems: the closed form has no eigenvalue gap to divide by, rounding only.
const CLOSED_FORM_TRUTH_TOL_RAD: f64 = 1e-14;
/// Random geometries are drawn with at least this sine between the two vectors of a frame:
/// nearly parallel pairs are ill-conditioned for every solver (error ∝ rounding / sin²).
const MIN_PAIR_SIN: f64 = 0.2;
/// z of the two-sided 99 % normal quantile.
const Z_99: f64 = 2.575_829_303_548_901;

/// 230 mG field in NED with an INPE-like declination (≈ −20°) and inclination (≈ −37°), in nT.
/// A fixed vector for the convention and Monte Carlo tests, not an IGRF value.
fn mag_ned_nt() -> Vector3<f64> {
    let (dec, inc) = ((-20.0_f64).to_radians(), (-37.0_f64).to_radians());
    Vector3::new(inc.cos() * dec.cos(), inc.cos() * dec.sin(), inc.sin()) * 23_000.0
}
const G_MPS2: f64 = 9.806_65;
fn specific_force_ned() -> Vector3<f64> {
    Vector3::new(0.0, 0.0, -G_MPS2)
}

fn normal3(rng: &mut StdRng) -> Vector3<f64> {
    Vector3::new(
        StandardNormal.sample(rng),
        StandardNormal.sample(rng),
        StandardNormal.sample(rng),
    )
}
fn random_unit(rng: &mut StdRng) -> Vector3<f64> {
    normal3(rng).normalize()
}
fn random_attitude(rng: &mut StdRng) -> UnitQuaternion<f64> {
    let q = Quaternion::new(
        StandardNormal.sample(rng),
        StandardNormal.sample(rng),
        StandardNormal.sample(rng),
        StandardNormal.sample(rng),
    );
    canonical(UnitQuaternion::new_normalize(q))
}
/// A unit vector perturbed by perpendicular Gaussian noise of σ per axis, renormalised.
fn perturb(v: &Vector3<f64>, sigma: f64, rng: &mut StdRng) -> Vector3<f64> {
    let n = normal3(rng) * sigma;
    let n_perp = n - v * v.dot(&n);
    (v + n_perp).normalize()
}
fn angle_between(q1: &UnitQuaternion<f64>, q2: &UnitQuaternion<f64>) -> f64 {
    attitude_error_rad(q1, q2).norm()
}
fn log_uniform(rng: &mut StdRng, lo: f64, hi: f64) -> f64 {
    (rng.random_range(lo.ln()..=hi.ln())).exp()
}

/// A random two-observation problem: truth, observations (body = A r + noise), weights 1 and
/// 1/ratio in random order.
fn random_pair(
    rng: &mut StdRng,
    truth: &UnitQuaternion<f64>,
    ratio: f64,
    sigma: f64,
) -> [Observation; 2] {
    let a = attitude_matrix(truth);
    let (r1, r2) = loop {
        let (r1, r2) = (random_unit(rng), random_unit(rng));
        if r1.cross(&r2).norm() >= MIN_PAIR_SIN {
            break (r1, r2);
        }
    };
    let (w1, w2) = if rng.random::<bool>() {
        (1.0, 1.0 / ratio)
    } else {
        (1.0 / ratio, 1.0)
    };
    // Random overall scale and vector lengths: only directions and weight ratios matter.
    let scale = log_uniform(rng, 1e-3, 1e3);
    let b1 = perturb(&(a * r1), sigma, rng) * log_uniform(rng, 0.1, 10.0);
    let b2 = perturb(&(a * r2), sigma, rng) * log_uniform(rng, 0.1, 10.0);
    [
        Observation::new(b1, r1 * 23_000.0, w1 * scale, 0.01),
        Observation::new(b2, r2 * 9.8, w2 * scale, 0.02),
    ]
}

fn assert_solutions_agree(s: &AttitudeSolution, r: &AttitudeSolution, tol_rad: f64, what: &str) {
    let d = angle_between(&s.ned_from_body, &r.ned_from_body);
    assert!(
        d <= tol_rad,
        "{what}: attitudes differ by {d:e} rad (tol {tol_rad:e})"
    );
    let rel = |x: f64, y: f64| (x - y).abs() / y.abs().max(1e-300);
    assert!(
        rel(s.lambda_max, r.lambda_max) <= 1e-12,
        "{what}: λ_max {} vs {}",
        s.lambda_max,
        r.lambda_max
    );
    assert!(
        (s.covariance_rad2 - r.covariance_rad2).norm() <= 1e-12 * r.covariance_rad2.norm(),
        "{what}: covariances differ"
    );
    assert!(s.ned_from_body.quaternion().w >= 0.0 && r.ned_from_body.quaternion().w >= 0.0);
}

fn check_pairs(seed: u64, trials: usize, ratio_lo: f64, ratio_hi: f64, tol: impl Fn(f64) -> f64) {
    let mut rng = StdRng::seed_from_u64(seed);
    for t in 0..trials {
        let ratio = if t == 0 {
            ratio_hi
        } else {
            log_uniform(&mut rng, ratio_lo, ratio_hi)
        };
        let sigma = if t % 5 == 0 {
            0.0
        } else {
            log_uniform(&mut rng, 1e-6, 0.1)
        };
        let truth = random_attitude(&mut rng);
        let obs = random_pair(&mut rng, &truth, ratio, sigma);
        let q = quest(&obs).unwrap();
        let c = two_observation(&obs).unwrap();
        let m = q_method(&obs).unwrap();
        let what = format!("trial {t}, ratio {ratio:.3e}, σ {sigma:.1e}");
        assert_solutions_agree(&q, &c, tol(ratio), &format!("QUEST vs closed form, {what}"));
        assert_solutions_agree(
            &m,
            &c,
            tol(ratio),
            &format!("q-method vs closed form, {what}"),
        );
        assert_eq!(q.iterations, 0, "two observations: λ_max in closed form");
        if sigma == 0.0 {
            let e = angle_between(&truth, &c.ned_from_body);
            assert!(
                e <= CLOSED_FORM_TRUTH_TOL_RAD,
                "closed form misses the truth by {e:e}, {what}"
            );
        }
    }
}

#[test]
fn quest_matches_closed_form_and_q_method_for_weight_ratios_up_to_1e2() {
    check_pairs(1, 3000, 1.0, 1e2, |_| AGREE_TOL_RAD);
}

#[test]
fn quest_matches_closed_form_and_q_method_for_weight_ratios_up_to_1e6() {
    check_pairs(2, 3000, 1e2, 1e6, |ratio| AGREE_PER_RATIO_RAD * ratio);
}

#[test]
fn quest_matches_q_method_for_many_observations() {
    let mut rng = StdRng::seed_from_u64(3);
    for t in 0..2000 {
        let n = rng.random_range(3..=12);
        let ratio = if t % 2 == 0 {
            log_uniform(&mut rng, 1.0, 1e2)
        } else {
            log_uniform(&mut rng, 1e2, 1e6)
        };
        let sigma = if t % 7 == 0 {
            0.0
        } else {
            log_uniform(&mut rng, 1e-6, 0.1)
        };
        let truth = random_attitude(&mut rng);
        let a = attitude_matrix(&truth);
        let mut obs = Vec::new();
        for i in 0..n {
            let r = random_unit(&mut rng);
            // The lightest weight is 1/ratio, the heaviest 1: ratio is the spread.
            let w = match i {
                0 => 1.0,
                1 => 1.0 / ratio,
                _ => log_uniform(&mut rng, 1.0 / ratio, 1.0),
            };
            obs.push(Observation::new(
                perturb(&(a * r), sigma, &mut rng),
                r,
                w,
                0.01,
            ));
        }
        let q = quest(&obs).unwrap();
        assert!(q.iterations >= 1 && q.iterations <= MAX_NEWTON_ITERATIONS);
        let m = q_method(&obs).unwrap();
        let tol = (AGREE_PER_RATIO_RAD * ratio).max(AGREE_TOL_RAD);
        assert_solutions_agree(
            &q,
            &m,
            tol,
            &format!("n = {n}, trial {t}, ratio {ratio:.2e}"),
        );
        if sigma == 0.0 {
            let e = angle_between(&truth, &q.ned_from_body);
            assert!(
                e <= TRUTH_TOL_RAD.max(tol),
                "QUEST misses the truth by {e:e}"
            );
        }
    }
}

/// A rotation by π − δ about a random axis, δ from exactly 0 up to 1e-6 rad.
fn near_half_turn(rng: &mut StdRng, t: usize) -> UnitQuaternion<f64> {
    let delta = match t % 5 {
        0 => 0.0,
        1 => 1e-15,
        2 => 1e-12,
        3 => 1e-9,
        _ => rng.random_range(0.0..=1e-6),
    };
    let sign = if rng.random::<bool>() { 1.0 } else { -1.0 };
    UnitQuaternion::from_scaled_axis(random_unit(rng) * (sign * (PI - delta)))
}

#[test]
fn attitudes_within_1e_6_of_half_turn_are_as_accurate_as_any_other() {
    let mut rng = StdRng::seed_from_u64(4);
    let (mut worst_generic, mut worst_half_turn) = (0.0_f64, 0.0_f64);
    for t in 0..4000 {
        let half_turn = t % 2 == 1;
        let truth = if half_turn {
            near_half_turn(&mut rng, t / 2)
        } else {
            random_attitude(&mut rng)
        };
        // Noise-free pair: the truth is the exact answer.
        let ratio = log_uniform(&mut rng, 1.0, 1e2);
        let obs = random_pair(&mut rng, &truth, ratio, 0.0);
        let e = angle_between(&truth, &quest(&obs).unwrap().ned_from_body);
        // A few more observations, also noise-free.
        let a = attitude_matrix(&truth);
        let mut many = obs.to_vec();
        for _ in 0..3 {
            let r = random_unit(&mut rng);
            many.push(Observation::new(a * r, r, rng.random_range(0.1..1.0), 0.01));
        }
        let e_many = angle_between(&truth, &quest(&many).unwrap().ned_from_body);
        let worst = if half_turn {
            &mut worst_half_turn
        } else {
            &mut worst_generic
        };
        *worst = worst.max(e).max(e_many);
        // Noisy: QUEST still agrees with the q-method there.
        let ratio = log_uniform(&mut rng, 1.0, 1e2);
        let noisy = random_pair(&mut rng, &truth, ratio, 0.01);
        let q = quest(&noisy).unwrap();
        assert_solutions_agree(
            &q,
            &q_method(&noisy).unwrap(),
            AGREE_TOL_RAD,
            &format!("half turn {t}"),
        );
        assert_solutions_agree(
            &q,
            &two_observation(&noisy).unwrap(),
            AGREE_TOL_RAD,
            &format!("half turn {t}"),
        );
    }
    assert!(
        worst_generic <= TRUTH_TOL_RAD,
        "generic attitudes: worst error {worst_generic:e}"
    );
    assert!(
        worst_half_turn <= TRUTH_TOL_RAD,
        "near 180°: worst error {worst_half_turn:e}"
    );
    // "As accurate as any other": not merely inside the tolerance, but of the same size.
    assert!(
        worst_half_turn <= 10.0 * worst_generic.max(1e-15),
        "near 180° worst {worst_half_turn:e} vs generic worst {worst_generic:e}"
    );
}

#[test]
fn exact_half_turns_about_the_coordinate_axes() {
    // B symmetric here (the 0/0 case of the unrotated Rodrigues form).
    for axis in [
        Vector3::x(),
        Vector3::y(),
        Vector3::z(),
        Vector3::new(1.0, 1.0, 0.0).normalize(),
    ] {
        // Scalar part exactly 0, so A is exactly symmetric.
        let truth = UnitQuaternion::new_unchecked(Quaternion::from_parts(0.0, axis));
        let a = attitude_matrix(&truth);
        assert_eq!(a, a.transpose());
        let obs = [
            Observation::new(a * Vector3::x(), Vector3::x(), 1.0, 0.01),
            Observation::new(a * Vector3::y(), Vector3::y(), 1.0, 0.01),
            Observation::new(a * Vector3::z(), Vector3::z(), 1.0, 0.01),
        ];
        let s = quest(&obs).unwrap();
        assert!(
            angle_between(&truth, &s.ned_from_body) <= TRUTH_TOL_RAD,
            "axis {axis:?}"
        );
        assert!(angle_between(&truth, &q_method(&obs).unwrap().ned_from_body) <= TRUTH_TOL_RAD);
        let pair = [obs[0], obs[1]];
        assert!(
            angle_between(&truth, &two_observation(&pair).unwrap().ned_from_body) <= TRUTH_TOL_RAD
        );
        assert!(angle_between(&truth, &quest(&pair).unwrap().ned_from_body) <= TRUTH_TOL_RAD);
    }
}

#[test]
fn loss_is_wahbas_loss_at_its_minimum() {
    let mut rng = StdRng::seed_from_u64(5);
    for _ in 0..500 {
        let truth = random_attitude(&mut rng);
        let a_true = attitude_matrix(&truth);
        let n = rng.random_range(2..=6);
        let obs: Vec<_> = (0..n)
            .map(|_| {
                let r = random_unit(&mut rng);
                Observation::new(
                    perturb(&(a_true * r), 0.05, &mut rng),
                    r,
                    rng.random_range(0.1..2.0),
                    0.05,
                )
            })
            .collect();
        let s = quest(&obs).unwrap();
        let loss_of = |q: &UnitQuaternion<f64>| {
            let a = attitude_matrix(q);
            obs.iter()
                .map(|o| {
                    0.5 * o.weight
                        * (o.body.normalize() - a * o.reference.normalize()).norm_squared()
                })
                .sum::<f64>()
        };
        let lambda0: f64 = obs.iter().map(|o| o.weight).sum();
        assert!((s.loss - loss_of(&s.ned_from_body)).abs() <= 1e-13 * lambda0);
        assert!((s.loss + s.lambda_max - lambda0).abs() <= 1e-13 * lambda0);
        for _ in 0..5 {
            let nudged = s.ned_from_body * error_quaternion(&(random_unit(&mut rng) * 1e-4));
            assert!(
                loss_of(&nudged) > s.loss,
                "a nudged attitude has a lower loss"
            );
        }
    }
}

#[test]
fn weights_matter_only_through_their_ratios() {
    let mut rng = StdRng::seed_from_u64(6);
    let truth = random_attitude(&mut rng);
    let base = random_pair(&mut rng, &truth, 3.0, 0.01);
    let s = quest(&base).unwrap();
    for k in [1e-300, 1e-200, 1e-20, 1e20, 1e200, 1e300] {
        let scaled = base.map(|o| Observation {
            weight: o.weight * k,
            ..o
        });
        let t = quest(&scaled).unwrap();
        // Rounding of the normalised weights only (a·(1/a_max) is not exactly a/a_max).
        assert!(angle_between(&s.ned_from_body, &t.ned_from_body) <= 1e-14);
        assert!(
            ((t.lambda_max / k) - s.lambda_max).abs() <= 1e-14 * s.lambda_max,
            "k = {k:e}"
        );
        assert!((t.covariance_rad2 - s.covariance_rad2).norm() <= 1e-14 * s.covariance_rad2.norm());
    }
}

// ---------------------------------------------------------------------------------------------
// Covariance

/// The optimal-weight form `[Σ σᵢ⁻² (I − bᵢbᵢᵀ)]⁻¹`, written out independently.
fn optimal_covariance(obs: &[Observation]) -> Matrix3<f64> {
    let mut info = Matrix3::zeros();
    for o in obs {
        let b = o.body.normalize();
        info += (Matrix3::identity() - b * b.transpose()) / (o.sigma_rad * o.sigma_rad);
    }
    info.try_inverse().unwrap()
}

#[test]
fn covariance_reduces_to_the_inverse_information_for_optimal_weights_and_exceeds_it_otherwise() {
    let mut rng = StdRng::seed_from_u64(7);
    for _ in 0..500 {
        let n = rng.random_range(2..=5);
        let obs: Vec<_> = (0..n)
            .map(|_| {
                let sigma = log_uniform(&mut rng, 1e-4, 0.1);
                Observation::optimal(random_unit(&mut rng), random_unit(&mut rng), sigma)
            })
            .collect();
        let p_opt = optimal_covariance(&obs);
        let p = quest_covariance(&obs).unwrap();
        // Two inversions of the same matrix agree to rounding × its condition number.
        let eig = p_opt.symmetric_eigen().eigenvalues;
        let cond = eig.max() / eig.min();
        let tol = 64.0 * f64::EPSILON * cond;
        assert!(
            (p - p_opt).norm() <= tol * p_opt.norm(),
            "{p} vs {p_opt} (cond {cond:e})"
        );
        // Any other weights: P − P_opt is positive semi-definite (Gauss–Markov).
        let other: Vec<_> = obs
            .iter()
            .map(|o| Observation {
                weight: rng.random_range(0.1..1.0),
                ..*o
            })
            .collect();
        let diff = quest_covariance(&other).unwrap() - p_opt;
        let min_eig = diff.symmetric_eigen().eigenvalues.min();
        assert!(
            min_eig >= -1e-9 * p_opt.norm(),
            "suboptimal weights gave a smaller covariance: {min_eig:e}"
        );
    }
}

/// Two-sided 99 % band of the mean of `trials` χ²₃ draws (Wilson–Hilferty for χ²_{3·trials}).
fn nees_band(trials: usize) -> (f64, f64) {
    let k = 3.0 * trials as f64;
    let h = 2.0 / (9.0 * k);
    let q = |z: f64| k * (1.0 - h + z * h.sqrt()).powi(3) / trials as f64;
    (q(-Z_99), q(Z_99))
}

/// Mean NEES of QUEST at the paper's sensor accuracies, with the covariance QUEST reports and
/// with the Cramér–Rao covariance `[Σ σᵢ⁻²(I − bbᵀ)]⁻¹` for comparison.
fn mean_nees(seed: u64, trials: usize, weights: Option<(f64, f64)>) -> (f64, f64) {
    const MAG_NOISE_NT: f64 = 500.0; // 5 mG per axis
    const ACC_NOISE_MPS2: f64 = 0.01 * G_MPS2; // 0.01 g per axis
    let sigma_mag = MAG_NOISE_NT / mag_ned_nt().norm();
    let sigma_acc = ACC_NOISE_MPS2 / G_MPS2;
    let (w_mag, w_acc) = weights.unwrap_or((sigma_mag.powi(-2), sigma_acc.powi(-2)));
    let mut rng = StdRng::seed_from_u64(seed);
    let (mut sum, mut sum_crb) = (0.0, 0.0);
    for _ in 0..trials {
        let truth = random_attitude(&mut rng);
        let a = attitude_matrix(&truth);
        // Realistic sensors: isotropic noise on the full vector, not the QUEST model itself.
        let mag = a * mag_ned_nt() + normal3(&mut rng) * MAG_NOISE_NT;
        let acc = a * specific_force_ned() + normal3(&mut rng) * ACC_NOISE_MPS2;
        let obs = [
            Observation::new(mag, mag_ned_nt(), w_mag, sigma_mag),
            Observation::new(acc, specific_force_ned(), w_acc, sigma_acc),
        ];
        let s = quest(&obs).unwrap();
        let err = attitude_error_rad(&truth, &s.ned_from_body);
        sum += err.dot(&(s.covariance_rad2.try_inverse().unwrap() * err));
        sum_crb += err.dot(&(optimal_covariance(&obs).try_inverse().unwrap() * err));
    }
    (sum / trials as f64, sum_crb / trials as f64)
}

const NEES_TRIALS: usize = 20_000;

#[test]
fn covariance_is_consistent_with_optimal_weights() {
    let (lo, hi) = nees_band(NEES_TRIALS);
    let (nees, nees_crb) = mean_nees(8, NEES_TRIALS, None);
    assert!(
        lo <= nees && nees <= hi,
        "mean NEES {nees:.4} outside [{lo:.4}, {hi:.4}]"
    );
    // Same matrix for σ⁻² weights.
    assert!((nees - nees_crb).abs() <= 1e-6);
}

#[test]
fn covariance_is_consistent_with_the_papers_weights() {
    let (lo, hi) = nees_band(NEES_TRIALS);
    let (nees, nees_crb) = mean_nees(9, NEES_TRIALS, Some((0.625, 0.375)));
    assert!(
        lo <= nees && nees <= hi,
        "mean NEES {nees:.4} outside [{lo:.4}, {hi:.4}]"
    );
    // The test has power: the optimal-weight formula would be overconfident for these weights.
    assert!(
        nees_crb > hi,
        "the Cramér–Rao covariance passed too: {nees_crb:.4}"
    );
}

// ---------------------------------------------------------------------------------------------
// Conventions (DESIGN.md)

fn rx(a: f64) -> Matrix3<f64> {
    let (s, c) = a.sin_cos();
    Matrix3::new(1.0, 0.0, 0.0, 0.0, c, -s, 0.0, s, c)
}
fn ry(a: f64) -> Matrix3<f64> {
    let (s, c) = a.sin_cos();
    Matrix3::new(c, 0.0, s, 0.0, 1.0, 0.0, -s, 0.0, c)
}
fn rz(a: f64) -> Matrix3<f64> {
    let (s, c) = a.sin_cos();
    Matrix3::new(c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0)
}

fn sensors_at(truth: &UnitQuaternion<f64>) -> [Observation; 2] {
    let a = attitude_matrix(truth);
    [
        Observation::new(a * mag_ned_nt(), mag_ned_nt(), 0.625, 0.02),
        Observation::new(a * specific_force_ned(), specific_force_ned(), 0.375, 0.01),
    ]
}

#[test]
fn level_vehicle_pointing_east_has_heading_90_and_zero_roll_pitch() {
    // Body readings written out by hand: x forward = east, y right = south, z down.
    let m = mag_ned_nt();
    let mag_body = Vector3::new(m.y, -m.x, m.z);
    let acc_body = Vector3::new(0.0, 0.0, -G_MPS2);
    let obs = [
        Observation::new(mag_body, m, 0.625, 0.02),
        Observation::new(acc_body, specific_force_ned(), 0.375, 0.01),
    ];
    for s in [
        quest(&obs).unwrap(),
        q_method(&obs).unwrap(),
        two_observation(&obs).unwrap(),
    ] {
        let e = s.euler();
        assert!(
            (e.heading_rad - FRAC_PI_2).abs() <= 1e-12,
            "heading {}",
            e.heading_rad.to_degrees()
        );
        assert!(
            e.roll_rad.abs() <= 1e-12 && e.pitch_rad.abs() <= 1e-12,
            "{e:?}"
        );
        // Forward points east in NED.
        assert!((s.ned_from_body * Vector3::x() - Vector3::y()).norm() <= 1e-12);
    }
}

#[test]
fn specific_force_at_rest_maps_to_minus_g_down() {
    let mut rng = StdRng::seed_from_u64(10);
    for _ in 0..100 {
        let truth = random_attitude(&mut rng);
        let obs = sensors_at(&truth);
        let s = quest(&obs).unwrap();
        let f_ned = s.ned_from_body * obs[1].body;
        assert!(
            (f_ned - Vector3::new(0.0, 0.0, -G_MPS2)).norm() <= 1e-11 * G_MPS2,
            "{f_ned:?}"
        );
    }
}

#[test]
fn known_attitudes_give_the_expected_body_readings() {
    let m = mag_ned_nt();
    let f = specific_force_ned();
    let body = |e: Euler, v: Vector3<f64>| attitude_matrix(&quaternion_from_euler(&e)) * v;
    let close = |a: Vector3<f64>, b: Vector3<f64>| (a - b).norm() <= 1e-9 * b.norm();
    // Heading 90°: body = (E, −N, D).
    assert!(close(
        body(Euler::from_degrees(0.0, 0.0, 90.0), m),
        Vector3::new(m.y, -m.x, m.z)
    ));
    // Heading 180°: body = (−N, −E, D).
    assert!(close(
        body(Euler::from_degrees(0.0, 0.0, 180.0), m),
        Vector3::new(-m.x, -m.y, m.z)
    ));
    // Nose up 90°: body x points up, so the accelerometer reads +g on x.
    assert!(close(
        body(Euler::from_degrees(0.0, 90.0, 0.0), f),
        Vector3::new(G_MPS2, 0.0, 0.0)
    ));
    // Right side down 90°: body y points down, the accelerometer reads −g on y.
    assert!(close(
        body(Euler::from_degrees(90.0, 0.0, 0.0), f),
        Vector3::new(0.0, -G_MPS2, 0.0)
    ));
    // Nose up 30°: x reads +g sin 30°, z reads −g cos 30°.
    let s30 = 30.0_f64.to_radians();
    assert!(close(
        body(Euler::from_degrees(0.0, 30.0, 0.0), f),
        Vector3::new(G_MPS2 * s30.sin(), 0.0, -G_MPS2 * s30.cos())
    ));
    // And QUEST recovers a general attitude from those readings.
    let e = Euler::from_degrees(-12.0, 7.5, 231.0);
    let s = quest(&sensors_at(&quaternion_from_euler(&e))).unwrap();
    let got = s.euler().to_degrees();
    for (g, w) in got.iter().zip(e.to_degrees()) {
        assert!((g - w).abs() <= 1e-10, "{got:?} vs {:?}", e.to_degrees());
    }
}

#[test]
fn rotation_matrix_is_rz_ry_rx() {
    let mut rng = StdRng::seed_from_u64(11);
    for _ in 0..200 {
        let e = Euler {
            roll_rad: rng.random_range(-PI..PI),
            pitch_rad: rng.random_range(-1.5..1.5),
            heading_rad: rng.random_range(0.0..2.0 * PI),
        };
        let r = quaternion_from_euler(&e).to_rotation_matrix().into_inner();
        let expected = rz(e.heading_rad) * ry(e.pitch_rad) * rx(e.roll_rad);
        assert!((r - expected).norm() <= 1e-14);
        let back = euler_from_quaternion(&quaternion_from_euler(&e));
        assert!((back.roll_rad - e.roll_rad).abs() <= 1e-12);
        assert!((back.pitch_rad - e.pitch_rad).abs() <= 1e-12);
        assert!((back.heading_rad - e.heading_rad).abs() <= 1e-12);
    }
}

#[test]
fn euler_ranges_and_edges() {
    let mut rng = StdRng::seed_from_u64(12);
    for _ in 0..2000 {
        let e = euler_from_quaternion(&random_attitude(&mut rng));
        assert!(e.roll_rad > -PI && e.roll_rad <= PI);
        assert!((-FRAC_PI_2..=FRAC_PI_2).contains(&e.pitch_rad));
        assert!((0.0..2.0 * PI).contains(&e.heading_rad));
        assert!(quaternion_from_euler(&e).quaternion().w >= 0.0);
    }
    // Roll of exactly 180° is +π, heading of −0° is 0, 360° is 0.
    let e = euler_from_quaternion(&quaternion_from_euler(&Euler::from_degrees(
        180.0, 0.0, 0.0,
    )));
    assert_eq!(e.roll_rad, PI);
    let e = euler_from_quaternion(&quaternion_from_euler(&Euler::from_degrees(
        0.0, 0.0, -1e-14,
    )));
    assert!((0.0..2.0 * PI).contains(&e.heading_rad));
    let e = euler_from_quaternion(&quaternion_from_euler(&Euler::from_degrees(
        0.0, 0.0, 360.0,
    )));
    assert!(e.heading_rad < 1e-12 || e.heading_rad > 2.0 * PI - 1e-12);
    // Gimbal lock: roll folds into heading, the rotation is preserved.
    for pitch in [90.0, -90.0] {
        let q = quaternion_from_euler(&Euler::from_degrees(25.0, pitch, 70.0));
        let e = euler_from_quaternion(&q);
        assert_eq!(e.roll_rad, 0.0);
        assert!((e.pitch_rad.to_degrees() - pitch).abs() <= 1e-6);
        assert!(
            angle_between(&q, &quaternion_from_euler(&e)) <= 1e-7,
            "{e:?}"
        );
    }
}

#[test]
fn euler_covariance_matches_a_numerical_jacobian() {
    let mut rng = StdRng::seed_from_u64(13);
    for _ in 0..200 {
        let e0 = Euler {
            roll_rad: rng.random_range(-3.0..3.0),
            pitch_rad: rng.random_range(-1.3..1.3),
            heading_rad: rng.random_range(0.2..6.0),
        };
        let q = quaternion_from_euler(&e0);
        let h = 1e-6;
        let mut jac = Matrix3::zeros();
        for j in 0..3 {
            let mut d = Vector3::zeros();
            d[j] = h;
            let ep = euler_from_quaternion(&(q * error_quaternion(&d)));
            let em = euler_from_quaternion(&(q * error_quaternion(&-d)));
            jac[(0, j)] = (ep.roll_rad - em.roll_rad) / (2.0 * h);
            jac[(1, j)] = (ep.pitch_rad - em.pitch_rad) / (2.0 * h);
            jac[(2, j)] = (ep.heading_rad - em.heading_rad) / (2.0 * h);
        }
        let l = Matrix3::new(1.0, 0.0, 0.0, 0.3, 2.0, 0.0, -0.2, 0.5, 1.5) * 1e-3;
        let p = l * l.transpose();
        let expected = jac * p * jac.transpose();
        let got = euler_covariance(&q, &p);
        assert!(
            (got - expected).norm() <= 1e-6 * expected.norm(),
            "{got} vs {expected}"
        );
    }
}

#[test]
fn attitude_error_is_body_frame_and_inverts_error_quaternion() {
    let mut rng = StdRng::seed_from_u64(14);
    for _ in 0..200 {
        let q_est = random_attitude(&mut rng);
        let d = random_unit(&mut rng) * rng.random_range(0.0..3.0);
        let q_true = q_est * error_quaternion(&d);
        assert!((attitude_error_rad(&q_true, &q_est) - d).norm() <= 1e-12);
    }
    // Body frame: a small yaw error about body z of a vehicle heading east is a heading error.
    let q_est = quaternion_from_euler(&Euler::from_degrees(0.0, 0.0, 90.0));
    let q_true = quaternion_from_euler(&Euler::from_degrees(0.0, 0.0, 90.1));
    let d = attitude_error_rad(&q_true, &q_est);
    assert!((d - Vector3::new(0.0, 0.0, 0.1_f64.to_radians())).norm() <= 1e-12);
}

#[test]
fn shuster_to_hamilton_is_a_reordering_and_his_product_is_reversed() {
    fn skew(v: &Vector3<f64>) -> Matrix3<f64> {
        Matrix3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
    }
    // Shuster's A(q̄) = (q₄² − |q|²) I + 2 q qᵀ − 2 q₄ [q×], from his 1993 survey.
    fn shuster_a(qb: [f64; 4]) -> Matrix3<f64> {
        let q = Vector3::new(qb[0], qb[1], qb[2]);
        let q4 = qb[3];
        Matrix3::identity() * (q4 * q4 - q.norm_squared()) + q * q.transpose() * 2.0
            - skew(&q) * (2.0 * q4)
    }
    // Shuster's product: q̄ ⊗ p̄ = [q₄ p + p₄ q − q × p; q₄ p₄ − q · p], A(q̄ ⊗ p̄) = A(q̄) A(p̄).
    fn shuster_mul(q: [f64; 4], p: [f64; 4]) -> [f64; 4] {
        let (qv, pv) = (
            Vector3::new(q[0], q[1], q[2]),
            Vector3::new(p[0], p[1], p[2]),
        );
        let v = pv * q[3] + qv * p[3] - qv.cross(&pv);
        [v.x, v.y, v.z, q[3] * p[3] - qv.dot(&pv)]
    }
    // A pinned example: heading 90° (yaw about down). Hamilton (w, x, y, z) = (cos 45°, 0, 0, sin 45°).
    let q = quaternion_from_euler(&Euler::from_degrees(0.0, 0.0, 90.0));
    let h = std::f64::consts::FRAC_1_SQRT_2;
    let qb = shuster_from_hamilton(&q);
    assert!(
        (qb[0]).abs() < 1e-15
            && qb[1].abs() < 1e-15
            && (qb[2] - h).abs() < 1e-15
            && (qb[3] - h).abs() < 1e-15
    );
    assert!(
        (shuster_a(qb) - Matrix3::new(0.0, 1.0, 0.0, -1.0, 0.0, 0.0, 0.0, 0.0, 1.0)).norm() < 1e-15
    );

    let mut rng = StdRng::seed_from_u64(15);
    for _ in 0..200 {
        let (q, p) = (random_attitude(&mut rng), random_attitude(&mut rng));
        let (qb, pb) = (shuster_from_hamilton(&q), shuster_from_hamilton(&p));
        assert!((shuster_a(qb) - attitude_matrix(&q)).norm() <= 1e-14);
        assert!(angle_between(&hamilton_from_shuster(qb).unwrap(), &q) <= 1e-15);
        assert_eq!(quat_to_wxyz(&q), [qb[3], qb[0], qb[1], qb[2]]);
        let composed = hamilton_from_shuster(shuster_mul(qb, pb)).unwrap();
        assert!((shuster_a(shuster_mul(qb, pb)) - shuster_a(qb) * shuster_a(pb)).norm() <= 1e-14);
        assert!(
            angle_between(&composed, &(p * q)) <= 1e-14,
            "Shuster q ⊗ p is Hamilton p ⊗ q"
        );
    }
    assert!(hamilton_from_shuster([0.0; 4]).is_none());
    assert!(hamilton_from_shuster([f64::NAN, 0.0, 0.0, 1.0]).is_none());
}

// ---------------------------------------------------------------------------------------------
// Errors

fn ok_pair() -> [Observation; 2] {
    [
        Observation::new(Vector3::x(), Vector3::x(), 1.0, 0.01),
        Observation::new(Vector3::y(), Vector3::y(), 1.0, 0.01),
    ]
}

fn all_solvers(obs: &[Observation]) -> Vec<Result<AttitudeSolution, AttitudeError>> {
    let mut out = vec![quest(obs), q_method(obs)];
    if let Ok(pair) = <&[Observation; 2]>::try_from(obs) {
        out.push(two_observation(pair));
    }
    out
}

fn expect_error(obs: &[Observation], want: AttitudeError) {
    for r in all_solvers(obs) {
        assert_eq!(r.err(), Some(want), "{obs:?}");
    }
    assert!(quest_covariance(obs).is_err());
}

#[test]
fn errors_are_typed_and_nothing_panics() {
    expect_error(&[], AttitudeError::TooFewObservations { got: 0, need: 2 });
    expect_error(
        &ok_pair()[..1],
        AttitudeError::TooFewObservations { got: 1, need: 2 },
    );
    let bad = [
        Vector3::zeros(),
        Vector3::new(f64::NAN, 0.0, 1.0),
        Vector3::new(0.0, f64::INFINITY, 0.0),
    ];
    for v in bad {
        let mut obs = ok_pair();
        obs[1].body = v;
        expect_error(&obs, AttitudeError::InvalidVector { index: 1 });
        let mut obs = ok_pair();
        obs[0].reference = v;
        expect_error(&obs, AttitudeError::InvalidReference { index: 0 });
    }
    for w in [0.0, -1.0, f64::NAN, f64::INFINITY] {
        let mut obs = ok_pair();
        obs[1].weight = w;
        expect_error(&obs, AttitudeError::InvalidWeight { index: 1 });
    }
    for s in [0.0, -0.01, f64::NAN, f64::INFINITY] {
        let mut obs = ok_pair();
        obs[0].sigma_rad = s;
        expect_error(&obs, AttitudeError::InvalidSigma { index: 0 });
    }
    // Parallel and anti-parallel, in either frame, also within 1e-7 rad.
    for (b2, r2) in [
        (Vector3::x() * 3.0, Vector3::y()),
        (-Vector3::x(), Vector3::y()),
        (Vector3::y(), -Vector3::x()),
        (Vector3::new(1.0, 1e-7, 0.0), Vector3::y()),
    ] {
        let mut obs = ok_pair();
        obs[1].body = b2;
        obs[1].reference = r2;
        expect_error(&obs, AttitudeError::ParallelObservations);
    }
    // Many observations, all along one line.
    let line: Vec<_> = (0..5)
        .map(|i| {
            Observation::new(
                Vector3::z() * if i % 2 == 0 { 1.0 } else { -2.0 },
                Vector3::new(1.0, 2.0, 3.0),
                1.0,
                0.01,
            )
        })
        .collect();
    expect_error(&line, AttitudeError::ParallelObservations);
    // Huge but finite components are fine (normalised without overflow).
    let mut obs = ok_pair();
    obs[0].body = Vector3::new(1e300, 1e300, 0.0);
    obs[0].reference = Vector3::new(1e-300, 1e-300, 0.0);
    assert!(quest(&obs).is_ok() && two_observation(&obs).is_ok() && q_method(&obs).is_ok());
}

#[test]
fn a_reflection_of_the_references_is_indeterminate() {
    // bᵢ = −rᵢ for three orthogonal directions, equal weights: K = diag(1, 1, 1, −3), λ_max triple.
    let obs: Vec<_> = [Vector3::x(), Vector3::y(), Vector3::z()]
        .iter()
        .map(|r| Observation::new(-r, *r, 1.0, 0.01))
        .collect();
    assert_eq!(
        quest(&obs).err(),
        Some(AttitudeError::IndeterminateAttitude)
    );
    assert_eq!(
        q_method(&obs).err(),
        Some(AttitudeError::IndeterminateAttitude)
    );
}

#[test]
fn errors_display_in_lower_case_without_a_period() {
    let errors = [
        AttitudeError::TooFewObservations { got: 1, need: 2 },
        AttitudeError::InvalidVector { index: 3 },
        AttitudeError::InvalidReference { index: 3 },
        AttitudeError::ParallelObservations,
        AttitudeError::InvalidWeight { index: 0 },
        AttitudeError::InvalidSigma { index: 0 },
        AttitudeError::NoConvergence,
        AttitudeError::IndeterminateAttitude,
    ];
    for e in errors {
        let s = e.to_string();
        assert!(
            s.chars().next().unwrap().is_lowercase() && !s.ends_with('.'),
            "{s}"
        );
    }
    assert!(
        AttitudeError::InvalidVector { index: 3 }
            .to_string()
            .contains('3')
    );
}

#[test]
fn random_garbage_never_panics() {
    let mut rng = StdRng::seed_from_u64(16);
    let specials = [
        0.0,
        -0.0,
        1e-310,
        1e308,
        -1e308,
        f64::NAN,
        f64::INFINITY,
        1.0,
        -1.0,
    ];
    for _ in 0..20_000 {
        let n = rng.random_range(0..5);
        let pick = |rng: &mut StdRng| {
            if rng.random_range(0..4) == 0 {
                specials[rng.random_range(0..specials.len())]
            } else {
                rng.random_range(-2.0..2.0)
            }
        };
        let obs: Vec<_> = (0..n)
            .map(|_| {
                Observation::new(
                    Vector3::new(pick(&mut rng), pick(&mut rng), pick(&mut rng)),
                    Vector3::new(pick(&mut rng), pick(&mut rng), pick(&mut rng)),
                    pick(&mut rng),
                    pick(&mut rng),
                )
            })
            .collect();
        for r in all_solvers(&obs).into_iter().flatten() {
            let w = r.quaternion_wxyz();
            assert!(w.iter().all(|x| x.is_finite()) && w[0] >= 0.0);
            assert!((r.ned_from_body.quaternion().norm() - 1.0).abs() <= 1e-12);
            // Infinite only for absurd σ (beyond 1e154 rad): never NaN.
            assert!(r.covariance_rad2.iter().all(|x| !x.is_nan()));
        }
    }
}

#[test]
fn igrf_field_and_gravity_at_inpe_give_the_expected_body_readings_and_attitude() {
    use adsim_core::geomag::{Geodetic, igrf, specific_force_at_rest_in_ned};
    use adsim_core::time::decimal_year_from_civil;
    let site = Geodetic {
        lat_deg: -23.20845,
        lon_deg: -45.86138,
        height_m: 609.0,
    };
    let field = igrf(
        &site,
        decimal_year_from_civil(2011, 6, 1, 0, 0, 0.0).unwrap(),
    )
    .unwrap();
    let m = field.in_ned_nt;
    let f = specific_force_at_rest_in_ned(site.lat_deg, site.height_m).unwrap();
    // São José dos Campos in 2011: total ≈ 23 045 nT (issue 2), upward (D < 0), declination < 0.
    assert!((field.total_nt - 23_045.0).abs() < 100.0, "{field:?}");
    assert!(m.z < 0.0 && m.y < 0.0, "{m:?}");
    // Level, heading east: body (x fwd, y right, z down) reads (E, −N, D) and (0, 0, −g).
    let q = quaternion_from_euler(&Euler::from_degrees(0.0, 0.0, 90.0));
    let a = attitude_matrix(&q);
    assert!((a * m - Vector3::new(m.y, -m.x, m.z)).norm() <= 1e-9 * m.norm());
    assert!((a * f - Vector3::new(0.0, 0.0, f.z)).norm() <= 1e-12 && f.z < -9.78);
    // QUEST on those readings (the paper's weights) returns heading 90°, level.
    let obs = [
        Observation::new(a * m, m, 0.625, 500.0 / m.norm()),
        Observation::new(a * f, f, 0.375, 0.01),
    ];
    let e = quest(&obs).unwrap().euler();
    assert!(
        (e.heading_rad - FRAC_PI_2).abs() <= 1e-12
            && e.roll_rad.abs() <= 1e-12
            && e.pitch_rad.abs() <= 1e-12
    );
}
