//! The two-observation fast path (`quest_pair`, `quest_batch`, and `quest` with two
//! observations) against the general slice path (`quest_general`): the same attitude to
//! 1e-12 rad beyond what the general path itself departs from the exact optimum, the same
//! λ_max, loss and covariance to 1e-12 relative, and the same errors, on random geometries,
//! attitudes within 1e-6 rad of a half turn (exact ones included), weight ratios up to 10⁶,
//! extreme vector scales and garbage.
//!
//! The fast path (Markley's two-vector form) maps the normal of the reference pair onto that
//! of the body pair exactly and never forms `B`, so its error is that of the normals; the
//! general path's `B = Σ aᵢ bᵢrᵢᵀ` carries rounding of the heavy observation into the light
//! one's information, `ε/(g sin²θ)` for a weight ratio `1/g` (7e-5 rad at 10⁶ and
//! sin θ = 1e-3 on exact data). [`optimality_error_rad`] measures each solution's distance
//! from the exact optimum, so each comparison allows exactly the general path's own error.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use adsim_core::attitude::{
    AttitudeError, AttitudeSolution, Observation, attitude_error_rad, attitude_matrix, canonical,
    quest, quest_batch, quest_general, quest_pair,
};
use adsim_core::math::{Quaternion, UnitQuaternion, Vector3};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use rand_distr::{Distribution, StandardNormal};
use std::f64::consts::PI;

const ATTITUDE_TOL_RAD: f64 = 1e-12;
const REL_TOL: f64 = 1e-12;
/// The fast path's own distance from the optimum (measured: below 4e-14 rad on these sets).
const FAST_OPTIMALITY_TOL_RAD: f64 = 2e-13;

/// The distance (rad, to first order) of `q` from the exact optimum of Wahba's problem for two
/// observations, which maps the reference pair's normal `r̂₃` onto the body pair's `b̂₃` and,
/// about `b̂₃`, zeroes the slope `b̂₃·Σ aᵢ (A r̂ᵢ × b̂ᵢ)` of `λ(φ) = λ_max cos(φ − φ*)`: the
/// tilt `|A r̂₃ − b̂₃|` and the turn `slope/λ` combined.
fn optimality_error_rad(obs: &[Observation], q: &UnitQuaternion<f64>) -> f64 {
    // Unit vectors of any finite vector (|v|² may overflow or underflow).
    let unit = |v: &Vector3<f64>| {
        let w = v / v.amax();
        w / w.norm()
    };
    let a = attitude_matrix(q);
    let b = [unit(&obs[0].body), unit(&obs[1].body)];
    let r = [unit(&obs[0].reference), unit(&obs[1].reference)];
    let b3 = unit(&b[0].cross(&b[1]));
    let r3 = unit(&r[0].cross(&r[1]));
    let tilt = (a * r3 - b3).norm();
    let w = [obs[0].weight, obs[1].weight];
    let slope = b3.dot(&((a * r[0]).cross(&b[0]) * w[0] + (a * r[1]).cross(&b[1]) * w[1]));
    let lambda = w[0] * b[0].dot(&(a * r[0])) + w[1] * b[1].dot(&(a * r[1]));
    tilt.hypot(slope / lambda)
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
fn log_uniform(rng: &mut StdRng, lo: f64, hi: f64) -> f64 {
    rng.random_range(lo.ln()..=hi.ln()).exp()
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

/// Body = A r + noise of σ, random lengths and overall weight scale, weights 1 and 1/ratio in
/// random order; any angle between the two vectors of a frame down to sin 1e-3.
fn random_pair(
    rng: &mut StdRng,
    truth: &UnitQuaternion<f64>,
    ratio: f64,
    sigma: f64,
) -> [Observation; 2] {
    let a = attitude_matrix(truth);
    let (r1, r2) = loop {
        let (r1, r2) = (random_unit(rng), random_unit(rng));
        if r1.cross(&r2).norm() >= 1e-3 {
            break (r1, r2);
        }
    };
    let (w1, w2) = if rng.random::<bool>() {
        (1.0, 1.0 / ratio)
    } else {
        (1.0 / ratio, 1.0)
    };
    let scale = log_uniform(rng, 1e-3, 1e3);
    let mut body = |r: &Vector3<f64>| (a * r + normal3(rng) * sigma) * log_uniform(rng, 1e-2, 1e2);
    let (b1, b2) = (body(&r1), body(&r2));
    [
        Observation::new(b1, r1 * 23_000.0, w1 * scale, log_uniform(rng, 1e-4, 0.1)),
        Observation::new(b2, r2 * 9.8, w2 * scale, log_uniform(rng, 1e-4, 0.1)),
    ]
}

fn assert_same(
    obs: &[Observation],
    fast: &Result<AttitudeSolution, AttitudeError>,
    general: &Result<AttitudeSolution, AttitudeError>,
    what: &str,
) {
    match (fast, general) {
        (Ok(f), Ok(g)) => {
            let d = attitude_error_rad(&g.ned_from_body, &f.ned_from_body).norm();
            let fast_off = optimality_error_rad(obs, &f.ned_from_body);
            let general_off = optimality_error_rad(obs, &g.ned_from_body);
            // Outside this range the fast path hands the problem to the general one.
            let in_range = obs.iter().all(|o| {
                let scaled = |x: f64, lo: f64, hi: f64| (lo..=hi).contains(&x);
                scaled(o.body.norm_squared(), 1e-100, 1e100)
                    && scaled(o.reference.norm_squared(), 1e-100, 1e100)
                    && scaled(o.weight, 1e-50, 1e50)
                    && scaled(o.sigma_rad, 1e-50, 1e50)
            });
            assert!(
                !in_range || fast_off <= FAST_OPTIMALITY_TOL_RAD,
                "{what}: the fast path is {fast_off:e} rad from the optimum"
            );
            assert!(
                d <= ATTITUDE_TOL_RAD + general_off + fast_off,
                "{what}: attitudes differ by {d:e} rad, the general path is {general_off:e} \
                 rad from the optimum"
            );
            assert!(f.ned_from_body.quaternion().w >= 0.0, "{what}: w < 0");
            let rel = |x: f64, y: f64| {
                if x == y {
                    0.0
                } else {
                    (x - y).abs() / y.abs().max(1e-300)
                }
            };
            assert!(
                rel(f.lambda_max, g.lambda_max) <= REL_TOL,
                "{what}: λ_max {} vs {}",
                f.lambda_max,
                g.lambda_max
            );
            // The loss is a difference of O(1) numbers: compare it on the scale of λ_max.
            assert!(
                f.loss == g.loss || (f.loss - g.loss).abs() <= REL_TOL * g.lambda_max,
                "{what}: loss {} vs {}",
                f.loss,
                g.loss
            );
            // Equal entries (an infinite variance for a σ near f64::MAX included) differ by 0.
            let dc = f
                .covariance_rad2
                .zip_map(&g.covariance_rad2, |x, y| if x == y { 0.0 } else { x - y })
                .norm();
            assert!(
                dc <= REL_TOL * g.covariance_rad2.norm(),
                "{what}: covariances differ by {dc:e}"
            );
            assert_eq!(f.iterations, g.iterations, "{what}");
        }
        (Err(f), Err(g)) => assert_eq!(f, g, "{what}"),
        _ => panic!("{what}: fast {fast:?} vs general {general:?}"),
    }
}

fn check(obs: &[Observation; 2], what: &str) {
    let general = quest_general(obs);
    assert_same(obs, &quest_pair(obs), &general, what);
    assert_same(obs, &quest(obs), &general, what);
    let mut out = [Err(AttitudeError::NoConvergence)];
    assert_eq!(quest_batch(core::slice::from_ref(obs), &mut out), 1);
    assert_same(obs, &out[0], &general, what);
}

#[test]
fn fast_path_equals_general_path_on_random_problems() {
    let mut rng = StdRng::seed_from_u64(14);
    for t in 0..20_000 {
        let ratio = log_uniform(&mut rng, 1.0, 1e6);
        let sigma = if t % 4 == 0 {
            0.0
        } else {
            log_uniform(&mut rng, 1e-6, 0.3)
        };
        let truth = random_attitude(&mut rng);
        let obs = random_pair(&mut rng, &truth, ratio, sigma);
        check(
            &obs,
            &format!("random {t}, ratio {ratio:.2e}, σ {sigma:.1e}"),
        );
    }
}

#[test]
fn fast_path_equals_general_path_near_half_turns_and_at_weight_ratio_1e6() {
    let mut rng = StdRng::seed_from_u64(180);
    for t in 0..20_000 {
        let truth = near_half_turn(&mut rng, t);
        let ratio = match t % 3 {
            0 => 1e6,
            1 => 1.0,
            _ => log_uniform(&mut rng, 1.0, 1e6),
        };
        let sigma = if t % 2 == 0 { 0.0 } else { 1e-3 };
        let obs = random_pair(&mut rng, &truth, ratio, sigma);
        check(
            &obs,
            &format!("half turn {t}, ratio {ratio:.2e}, σ {sigma:.1e}"),
        );
    }
    // Exact half turns about the axes: B symmetric, the unrotated Rodrigues form is 0/0.
    for axis in [Vector3::x(), Vector3::y(), Vector3::z()] {
        let truth = UnitQuaternion::new_unchecked(Quaternion::from_parts(0.0, axis));
        let a = attitude_matrix(&truth);
        for ratio in [1.0, 1e3, 1e6] {
            let obs = [
                Observation::new(a * Vector3::x(), Vector3::x(), 1.0, 0.01),
                Observation::new(a * Vector3::y(), Vector3::y(), 1.0 / ratio, 0.02),
            ];
            check(
                &obs,
                &format!("exact half turn about {axis:?}, ratio {ratio}"),
            );
        }
    }
}

#[test]
fn fast_path_gives_the_general_paths_errors_on_bad_input() {
    let mut rng = StdRng::seed_from_u64(7);
    let specials = [
        0.0,
        -0.0,
        -1.0,
        f64::NAN,
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::MIN_POSITIVE,
        5e-324,
        1e-200,
        1e200,
        f64::MAX,
    ];
    let pick = |rng: &mut StdRng| {
        if rng.random_range(0..4) == 0 {
            specials[rng.random_range(0..specials.len())]
        } else {
            StandardNormal.sample(rng)
        }
    };
    for t in 0..50_000 {
        let mut v = || Vector3::new(pick(&mut rng), pick(&mut rng), pick(&mut rng));
        let (b0, r0, b1, r1) = (v(), v(), v(), v());
        let mut s = || {
            let x: f64 = pick(&mut rng);
            x.abs()
        };
        let obs = [
            Observation::new(b0, r0, s(), s()),
            Observation::new(b1, r1, s(), s()),
        ];
        check(&obs, &format!("garbage {t}: {obs:?}"));
    }
    // Parallel, reflected and identical observations.
    let x = Vector3::x();
    let y = Vector3::y();
    for obs in [
        [
            Observation::new(x, x, 1.0, 0.01),
            Observation::new(x * 2.0, -x, 1.0, 0.01),
        ],
        [
            Observation::new(x, x, 1.0, 0.01),
            Observation::new(-y, y, 1.0, 0.01),
        ],
        [
            Observation::new(x, x, 1.0, 0.01),
            Observation::new(x, x, 1.0, 0.01),
        ],
    ] {
        check(&obs, &format!("{obs:?}"));
    }
}

#[test]
fn batch_solves_every_epoch_on_its_own_and_only_as_many_as_fit() {
    let mut rng = StdRng::seed_from_u64(21);
    let mut epochs: Vec<[Observation; 2]> = (0..100)
        .map(|_| {
            let truth = random_attitude(&mut rng);
            random_pair(&mut rng, &truth, 10.0, 1e-3)
        })
        .collect();
    epochs[17][1].weight = f64::NAN;
    let mut out = vec![Err(AttitudeError::NoConvergence); 60];
    assert_eq!(quest_batch(&epochs, &mut out), 60);
    for (i, (e, o)) in epochs.iter().zip(&out).enumerate() {
        assert_same(e, o, &quest_general(e), &format!("epoch {i}"));
    }
    assert_eq!(out[17], Err(AttitudeError::InvalidWeight { index: 1 }));
    let mut longer = vec![Err(AttitudeError::NoConvergence); 200];
    assert_eq!(quest_batch(&epochs, &mut longer), 100);
    assert!(
        longer[100..]
            .iter()
            .all(|o| *o == Err(AttitudeError::NoConvergence))
    );
}

/// `quest_batch` against one `quest_pair` per epoch: the same results to the bit (and the same
/// errors) in the same positions, on random problems, attitudes near half turns, weight ratios
/// to 10⁶ and garbage mixed in one batch.
#[test]
fn batch_lanes_equal_quest_pair_to_the_bit() {
    let mut rng = StdRng::seed_from_u64(4);
    let mut epochs = Vec::new();
    for t in 0..4000 {
        let truth = if t % 3 == 0 {
            near_half_turn(&mut rng, t)
        } else {
            random_attitude(&mut rng)
        };
        let ratio = log_uniform(&mut rng, 1.0, 1e6);
        let sigma = if t % 2 == 0 { 0.0 } else { 1e-3 };
        let mut obs = random_pair(&mut rng, &truth, ratio, sigma);
        match t % 17 {
            3 => obs[1].weight = f64::NAN,
            5 => obs[0].body = Vector3::zeros(),
            7 => obs[1].body = obs[0].body * 3.0,
            11 => obs[0].sigma_rad = 1e300,
            13 => obs[1].reference *= 1e200,
            _ => {}
        }
        epochs.push(obs);
    }
    epochs.truncate(epochs.len() - 3);
    let mut out = vec![Err(AttitudeError::NoConvergence); epochs.len()];
    assert_eq!(quest_batch(&epochs, &mut out), epochs.len());
    for (i, (e, o)) in epochs.iter().zip(&out).enumerate() {
        assert_eq!(*o, quest_pair(e), "epoch {i}: {e:?}");
    }
}

/// On noise-free data (`bᵢ = A rᵢ` to rounding) the fast path returns the truth to rounding of
/// the normals at every weight ratio, down to sin θ = 1e-3 between a frame's two vectors; the
/// general path's error grows as `ε/(g sin²θ)` (printed, for the record).
#[test]
fn fast_path_is_exact_on_noise_free_pairs_at_any_weight_ratio() {
    let mut rng = StdRng::seed_from_u64(1981);
    for ratio in [1.0, 1e2, 1e4, 1e6] {
        let (mut fast_max, mut general_max) = (0.0_f64, 0.0_f64);
        for _ in 0..5_000 {
            let truth = random_attitude(&mut rng);
            let obs = random_pair(&mut rng, &truth, ratio, 0.0);
            let sin = obs[0].reference.cross(&obs[1].reference).norm()
                / (obs[0].reference.norm() * obs[1].reference.norm());
            let fast = quest_pair(&obs).expect("a regular pair");
            let err = attitude_error_rad(&truth, &fast.ned_from_body).norm();
            // Rounding of bᵢ = A rᵢ turns the normal by ~ε/sin θ.
            let tol = 1e-13 * (1e-2 / sin).max(1.0);
            assert!(
                err <= tol,
                "ratio {ratio:e}, sin {sin:.1e}: error {err:e} rad"
            );
            fast_max = fast_max.max(err);
            if let Ok(g) = quest_general(&obs) {
                general_max = general_max.max(attitude_error_rad(&truth, &g.ned_from_body).norm());
            }
        }
        println!(
            "ratio {ratio:e}: largest error, fast {fast_max:.1e} rad, general {general_max:.1e} rad"
        );
    }
}

/// A pair of unit vectors `sin` apart (in a random plane), for near-parallel frames.
fn near_parallel(rng: &mut StdRng, sin: f64) -> (Vector3<f64>, Vector3<f64>) {
    let r1 = random_unit(rng);
    let perp = r1.cross(&random_unit(rng)).normalize();
    let flip = if rng.random::<bool>() { 1.0 } else { -1.0 };
    (
        r1,
        (r1 * (flip * (1.0 - sin * sin).sqrt()) + perp * sin).normalize(),
    )
}

/// Near-degenerate geometries beyond the random sets: a frame's two vectors down to sin θ = 2e-6
/// (near-parallel or near-antiparallel, just above `PARALLEL_SIN_MIN`) in one frame or both,
/// weight ratios to 1e8, noise-free and noisy, near half turns too. The fast path (`quest`,
/// `quest_pair`, `quest_batch`) against `quest_general` and `q_method`: the same errors, and the
/// attitudes within 1e-12 rad beyond each solution's own distance from the exact optimum; the
/// fast path within `50ε/sin θ` of the optimum (its normals' rounding), and a unit quaternion
/// to 4ε.
#[test]
fn fast_path_agrees_with_general_and_q_method_on_near_degenerate_pairs() {
    use adsim_core::attitude::q_method;
    let mut rng = StdRng::seed_from_u64(2002);
    let mut compared = 0;
    for t in 0..20_000 {
        let truth = if t % 4 == 0 {
            near_half_turn(&mut rng, t)
        } else {
            random_attitude(&mut rng)
        };
        let a = attitude_matrix(&truth);
        let sin = log_uniform(&mut rng, 2e-6, 1e-2);
        let (r0, r1) = if t % 3 == 2 {
            let (r0, r1) = (random_unit(&mut rng), random_unit(&mut rng));
            (r0, r1)
        } else {
            near_parallel(&mut rng, sin)
        };
        let ratio = log_uniform(&mut rng, 1.0, 1e8);
        let (w0, w1) = if t % 2 == 0 {
            (1.0, 1.0 / ratio)
        } else {
            (1.0 / ratio, 1.0)
        };
        let sigma = if t % 5 < 2 { 0.0 } else { sin * 0.1 };
        // Near-parallel in the body frame only (the reference pair well apart) for t % 3 == 1.
        let (u0, u1) = if t % 3 == 1 {
            near_parallel(&mut rng, sin)
        } else {
            (r0, r1)
        };
        let mut body = |r: &Vector3<f64>| (a * r + normal3(&mut rng) * sigma) * 3.0;
        let (b0, b1) = (body(&u0), body(&u1));
        let obs = [
            Observation::new(b0, r0 * 50_000.0, w0, 0.02),
            Observation::new(b1, r1 * 9.8, w1, 0.01),
        ];
        let what = format!("near-degenerate {t}, sin {sin:.1e}, ratio {ratio:.1e}");
        let fast = quest_pair(&obs);
        assert_eq!(quest(&obs), fast, "{what}");
        let mut out = [Err(AttitudeError::NoConvergence)];
        quest_batch(core::slice::from_ref(&obs), &mut out);
        assert_eq!(out[0], fast, "{what}");
        for (name, other) in [
            ("general", quest_general(&obs)),
            ("q-method", q_method(&obs)),
        ] {
            match (&fast, &other) {
                (Ok(f), Ok(g)) => {
                    let q = f.ned_from_body.quaternion();
                    assert!(
                        (q.norm() - 1.0).abs() <= 4.0 * f64::EPSILON,
                        "{what}: |q| {}",
                        q.norm()
                    );
                    let sin_min = [(b0, b1), (r0, r1)]
                        .iter()
                        .map(|(u, v)| u.cross(v).norm() / (u.norm() * v.norm()))
                        .fold(1.0, f64::min);
                    let fast_off = optimality_error_rad(&obs, &f.ned_from_body);
                    assert!(
                        fast_off <= 50.0 * f64::EPSILON / sin_min,
                        "{what}: the fast path is {fast_off:e} rad from the optimum"
                    );
                    let other_off = optimality_error_rad(&obs, &g.ned_from_body);
                    let d = attitude_error_rad(&g.ned_from_body, &f.ned_from_body).norm();
                    // The distance from the optimum is first order: allow its square too.
                    assert!(
                        d <= ATTITUDE_TOL_RAD + fast_off + other_off + other_off * other_off,
                        "{what}: {d:e} rad from {name}, which is {other_off:e} from the optimum"
                    );
                    compared += 1;
                }
                (Err(f), Err(g)) => assert_eq!(f, g, "{what}: {name}"),
                // The q-method's degeneracy test is its own (an eigenvalue gap): only the
                // general path must fail exactly where the fast path does.
                _ => assert!(name != "general", "{what}: fast {fast:?}, {name} {other:?}"),
            }
        }
    }
    assert!(compared > 30_000, "only {compared} solutions compared");
}
