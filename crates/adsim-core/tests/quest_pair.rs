//! The two-observation fast path (`quest_pair`, `quest_batch`, and `quest` with two
//! observations) against the general slice path (`quest_general`): the same attitude to
//! 1e-12 rad, the same λ_max, loss and covariance to 1e-12 relative, and the same errors, on
//! random geometries, attitudes within 1e-6 rad of a half turn (exact ones included), weight
//! ratios up to 10⁶, extreme vector scales and garbage.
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
    fast: &Result<AttitudeSolution, AttitudeError>,
    general: &Result<AttitudeSolution, AttitudeError>,
    what: &str,
) {
    match (fast, general) {
        (Ok(f), Ok(g)) => {
            let d = attitude_error_rad(&g.ned_from_body, &f.ned_from_body).norm();
            assert!(
                d <= ATTITUDE_TOL_RAD,
                "{what}: attitudes differ by {d:e} rad"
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
    assert_same(&quest_pair(obs), &general, what);
    assert_same(&quest(obs), &general, what);
    let mut out = [Err(AttitudeError::NoConvergence)];
    assert_eq!(quest_batch(core::slice::from_ref(obs), &mut out), 1);
    assert_same(&out[0], &general, what);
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
        assert_same(o, &quest_general(e), &format!("epoch {i}"));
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
