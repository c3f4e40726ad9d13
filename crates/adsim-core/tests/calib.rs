//! Calibration solver against its own algebra (noise-free round trip), the Cramér–Rao bound
//! (Monte Carlo, with an independent finite-difference Fisher matrix), and the coverage cases of
//! docs/calibration.md §2.4. The synthetic-data generator is local to this file.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::result_large_err)]

use adsim_core::calib::accel::{Pose, StaticDetector, detect_static, static_poses};
use adsim_core::calib::alignment::mag_to_accel_alignment;
use adsim_core::calib::{
    CalibError, Calibration, CalibrationParams, HeldReason, Input, Magnitudes, Model, ModelChoice,
    Options, Param, ReferenceSigma, RobustLoss, Sigmas, calibrate,
};
use adsim_core::math::{Matrix3, Vector3};
use nalgebra::{Rotation3, SMatrix};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use rand_distr::{Distribution, Normal};

/// The docs' check vector (docs/calibration.md §1.4), in mG.
fn docs_truth() -> CalibrationParams {
    CalibrationParams {
        bias: Vector3::new(-25.93, 2.617, -33.46),
        scale: Vector3::new(1.05, 0.97, 1.02),
        misalignment_rad: Vector3::new(0.02, -0.015, 0.03),
    }
}

/// The paper's magnetometer biases (Table 1, mG → nT) with a plausible shape.
fn paper_truth_nt() -> CalibrationParams {
    CalibrationParams {
        bias: Vector3::new(-2593.094, 261.724, -3346.204),
        scale: Vector3::new(1.00047, 0.99929, 1.0),
        misalignment_rad: Vector3::new(0.004, -0.003, 0.005),
    }
}

/// INPE site field (docs/geomag.md): ≈ 23 045 nT, inclination ≈ −35°.
const H_INPE_NT: f64 = 23_045.0;
const INCLINATION_INPE_RAD: f64 = -35.0 * std::f64::consts::PI / 180.0;

fn uniform_direction(rng: &mut StdRng) -> Vector3<f64> {
    let n = Normal::new(0.0, 1.0).unwrap();
    loop {
        let v = Vector3::new(n.sample(rng), n.sample(rng), n.sample(rng));
        if v.norm() > 1e-6 {
            return v.normalize();
        }
    }
}

fn noisy(rng: &mut StdRng, v: Vector3<f64>, sigma: f64) -> [f64; 3] {
    let n = Normal::new(0.0, sigma).unwrap();
    [
        v.x + n.sample(rng),
        v.y + n.sample(rng),
        v.z + n.sample(rng),
    ]
}

/// Field in the body of a vehicle with random yaw and roll/pitch uniform in ±tilt.
fn body_field(rng: &mut StdRng, h: f64, inclination: f64, tilt_rad: f64) -> Vector3<f64> {
    let h_ned = Vector3::new(h * inclination.cos(), 0.0, h * inclination.sin());
    let yaw = rng.random_range(0.0..std::f64::consts::TAU);
    let (roll, pitch) = if tilt_rad > 0.0 {
        (
            rng.random_range(-tilt_rad..tilt_rad),
            rng.random_range(-tilt_rad..tilt_rad),
        )
    } else {
        (0.0, 0.0)
    };
    let ned_from_body = Rotation3::from_euler_angles(roll, pitch, yaw);
    ned_from_body.inverse() * h_ned
}

fn within_sigmas(cal: &Calibration, truth: &CalibrationParams, k: f64, which: &[bool; 9]) {
    let est = cal.params.to_array();
    let tru = truth.to_array();
    for i in 0..9 {
        if which[i] {
            let err = est[i] - tru[i];
            assert!(
                err.abs() <= k * cal.std[i],
                "{}: estimate {} truth {} error {err:e} > {k}σ = {:e}\n{cal:#?}",
                Param::ALL[i],
                est[i],
                tru[i],
                k * cal.std[i]
            );
        }
    }
}

fn run(
    samples: &[[f64; 3]],
    reference: Magnitudes<'_>,
    sigma: Sigmas<'_>,
    options: &Options,
) -> Result<Calibration, CalibError> {
    let mut scratch = vec![0.0; samples.len()];
    calibrate(
        &Input {
            samples,
            reference,
            sigma,
        },
        options,
        &mut scratch,
    )
}

// ---------------------------------------------------------------------------------------------
// The model itself

#[test]
fn correct_inverts_distort() {
    let p = docs_truth();
    let h = Vector3::new(120.0, -80.0, 170.0);
    let back = p.correct(&p.distort(&h));
    assert!((back - h).norm() < 1e-12);
    // L = S·T; T rows are unit vectors (docs §1.1).
    let t = p.misalignment_matrix();
    for i in 0..3 {
        assert!((t.row(i).norm() - 1.0).abs() < 1e-15);
    }
    let l = p.forward_matrix();
    assert!((l * p.compensation_matrix() - Matrix3::identity()).norm() < 1e-14);
    assert_eq!(CalibrationParams::IDENTITY.correct(&h), h);
}

/// Noise-free round trip of the docs' vector: 400 uniform directions (Fibonacci lattice), H = 230.
#[test]
fn noise_free_round_trip_of_the_docs_vector() {
    const TOLERANCE: f64 = 1e-9; // the bound; the algebra is exact to ~1e-13
    let truth = docs_truth();
    let h = 230.0;
    let samples: Vec<[f64; 3]> = (0..400)
        .map(|k| {
            let z = 1.0 - (2 * k + 1) as f64 / 400.0;
            let r = (1.0 - z * z).sqrt();
            let a = k as f64 * 2.399_963_229_728_653;
            let m = truth.distort(&(h * Vector3::new(r * a.cos(), r * a.sin(), z)));
            [m.x, m.y, m.z]
        })
        .collect();
    for robust in [RobustLoss::None, RobustLoss::HUBER, RobustLoss::TUKEY] {
        let options = Options {
            robust,
            ..Options::default()
        };
        let cal = run(&samples, Magnitudes::Constant(h), Sigmas::Unknown, &options).unwrap();
        assert_eq!(cal.model, Model::Full);
        let (e, t) = (cal.params.to_array(), truth.to_array());
        for i in 0..9 {
            assert!(
                (e[i] - t[i]).abs() < TOLERANCE,
                "{robust:?} {}: {} vs {}",
                Param::ALL[i],
                e[i],
                t[i]
            );
        }
        assert!(cal.residual_after.max_abs < 1e-9);
        assert!(cal.residual_before.max_abs > 10.0);
    }
}

// ---------------------------------------------------------------------------------------------
// Cramér–Rao bound and NEES

/// An independent Fisher matrix: central finite differences of the radial residual computed
/// with nalgebra's general inverse (not the solver's triangular code).
fn fisher_fd(truth: &CalibrationParams, fields: &[Vector3<f64>], sigma: f64) -> SMatrix<f64, 9, 9> {
    let p0 = truth.to_array();
    let resid = |p: &[f64; 9], m: &Vector3<f64>, h: f64| -> f64 {
        let c = CalibrationParams::from_array(*p);
        let (s, t) = (c.scale, c.misalignment_rad);
        #[rustfmt::skip]
        let tm = Matrix3::new(
            1.0, 0.0, 0.0,
            t.x.sin(), t.x.cos(), 0.0,
            t.z.sin(), t.y.sin() * t.z.cos(), t.y.cos() * t.z.cos(),
        );
        let l = Matrix3::from_diagonal(&s) * tm;
        (l.try_inverse().unwrap() * (m - c.bias)).norm() - h
    };
    let mut f = SMatrix::<f64, 9, 9>::zeros();
    let steps = [1e-4, 1e-4, 1e-4, 1e-7, 1e-7, 1e-7, 1e-7, 1e-7, 1e-7];
    for h_true in fields {
        let h = h_true.norm();
        let m = truth.distort(h_true);
        let mut j = [0.0; 9];
        for i in 0..9 {
            let (mut a, mut b) = (p0, p0);
            a[i] += steps[i] * h.max(1.0).min(if i < 3 { h } else { 1.0 });
            b[i] -= steps[i] * h.max(1.0).min(if i < 3 { h } else { 1.0 });
            j[i] = (resid(&a, &m, h) - resid(&b, &m, h)) / (a[i] - b[i]);
        }
        // Radial noise of the calibrated field: σ²·|L⁻ᵀu|².
        let k = truth.compensation_matrix();
        let u = h_true / h;
        let sr2 = sigma * sigma * (k.transpose() * u).norm_squared();
        for a in 0..9 {
            for b in 0..9 {
                f[(a, b)] += j[a] * j[b] / sr2;
            }
        }
    }
    f
}

#[test]
fn monte_carlo_meets_the_cramer_rao_bound_and_is_consistent() {
    const N: usize = 1000;
    const TRIALS: usize = 400;
    const RMS_BAND: f64 = 0.15; // the band around the CRB
    const NEES_BAND: f64 = 0.10; // mean NEES of 400 trials × 9 dof: sampling sd ≈ 2.4 %
    let truth = docs_truth();
    let h = 230.0;
    let sigma = 0.01 * h;
    let mut rng = StdRng::seed_from_u64(20081);
    // The bound at the truth for uniform coverage, from many directions scaled to N.
    let big: Vec<Vector3<f64>> = (0..100_000)
        .map(|_| h * uniform_direction(&mut rng))
        .collect();
    let f = fisher_fd(&truth, &big, sigma) * (N as f64 / big.len() as f64);
    let crb = f.try_inverse().unwrap();
    // Sanity: the docs' closed forms for near-identity uniform coverage.
    let docs_bias = sigma * (3.0 / N as f64).sqrt();
    assert!(
        (crb[(0, 0)].sqrt() / docs_bias - 1.0).abs() < 0.1,
        "{} vs {docs_bias}",
        crb[(0, 0)].sqrt()
    );
    let mut sq = [0.0; 9];
    let mut nees = 0.0;
    let t = truth.to_array();
    for _ in 0..TRIALS {
        let samples: Vec<[f64; 3]> = (0..N)
            .map(|_| {
                let d = uniform_direction(&mut rng);
                noisy(&mut rng, truth.distort(&(h * d)), sigma)
            })
            .collect();
        let cal = run(
            &samples,
            Magnitudes::Constant(h),
            Sigmas::Constant(sigma),
            &Options::default(),
        )
        .unwrap();
        assert_eq!(cal.model, Model::Full);
        let e = cal.params.to_array();
        let err = SMatrix::<f64, 9, 1>::from_fn(|i, _| e[i] - t[i]);
        for i in 0..9 {
            sq[i] += err[i] * err[i];
        }
        nees += (err.transpose() * cal.covariance.try_inverse().unwrap() * err)[(0, 0)];
    }
    for i in 0..9 {
        let rms = (sq[i] / TRIALS as f64).sqrt();
        let bound = crb[(i, i)].sqrt();
        eprintln!("{}: rms/CRB = {:.3}", Param::ALL[i], rms / bound);
        assert!(
            (rms / bound - 1.0).abs() <= RMS_BAND,
            "{}: rms {rms:e} vs CRB {bound:e}",
            Param::ALL[i]
        );
    }
    let mean_nees = nees / TRIALS as f64;
    eprintln!("mean NEES {mean_nees:.3}");
    assert!(
        (mean_nees / 9.0 - 1.0).abs() <= NEES_BAND,
        "mean NEES {mean_nees} (expected 9)"
    );
}

// ---------------------------------------------------------------------------------------------
// Coverage (docs §2.4)

#[test]
fn air_bearing_table_coverage_estimates_all_nine() {
    const N: usize = 5000;
    const SIGMA_NT: f64 = 10.0; // HMR2300-class noise (≈ 0.07 mG) plus quantisation, rounded up
    let truth = paper_truth_nt();
    let mut rng = StdRng::seed_from_u64(2300);
    let samples: Vec<[f64; 3]> = (0..N)
        .map(|_| {
            let h = body_field(
                &mut rng,
                H_INPE_NT,
                INCLINATION_INPE_RAD,
                30f64.to_radians(),
            );
            noisy(&mut rng, truth.distort(&h), SIGMA_NT)
        })
        .collect();
    let options = Options {
        inclination_rad: Some(INCLINATION_INPE_RAD),
        ..Options::default()
    };
    let cal = run(
        &samples,
        Magnitudes::Constant(H_INPE_NT),
        Sigmas::Constant(SIGMA_NT),
        &options,
    )
    .unwrap();
    assert_eq!(cal.model, Model::Full, "{cal:#?}");
    assert_eq!(cal.held_because, HeldReason::None);
    within_sigmas(&cal, &truth, 3.0, &[true; 9]);
    assert_eq!(cal.observability.rank, 9);
    assert!(
        cal.observability.direction_spread[0] > 0.01,
        "{:?}",
        cal.observability.direction_spread
    );
    assert!(cal.residual_after.std < 1.5 * SIGMA_NT);
}

fn flat_road(rng: &mut StdRng, truth: &CalibrationParams, n: usize, sigma: f64) -> Vec<[f64; 3]> {
    (0..n)
        .map(|_| {
            let h = body_field(rng, H_INPE_NT, INCLINATION_INPE_RAD, 2f64.to_radians());
            noisy(rng, truth.distort(&h), sigma)
        })
        .collect()
}

fn flat_road_truth() -> CalibrationParams {
    CalibrationParams {
        bias: paper_truth_nt().bias,
        scale: Vector3::new(1.03, 0.98, 1.01),
        misalignment_rad: Vector3::new(0.02, -0.015, 0.03),
    }
}

#[test]
fn flat_road_names_the_unobservable_and_stays_honest() {
    const N: usize = 5000;
    const SIGMA_NT: f64 = 10.0;
    let truth = flat_road_truth();
    let mut rng = StdRng::seed_from_u64(542);
    let samples = flat_road(&mut rng, &truth, N, SIGMA_NT);
    let options = Options {
        inclination_rad: Some(INCLINATION_INPE_RAD),
        ..Options::default()
    };
    let cal = run(
        &samples,
        Magnitudes::Constant(H_INPE_NT),
        Sigmas::Constant(SIGMA_NT),
        &options,
    )
    .unwrap();
    assert_eq!(cal.model, Model::Planar, "{cal:#?}");
    assert_eq!(cal.held_because, HeldReason::NotSupported);
    let names: Vec<String> = cal
        .observability
        .unobservable()
        .map(|c| c.to_string())
        .collect();
    eprintln!("flat road: {names:?}\n{cal:#?}");
    assert!(names.len() >= 3, "{names:?}");
    assert!(
        cal.observability.direction_spread[0] < 1e-3,
        "{:?}",
        cal.observability.direction_spread
    );
    let all = names.join("; ");
    for p in ["bias z", "scale z", "λ", "φ"] {
        assert!(all.contains(p), "{p} missing from {all}");
    }
    within_sigmas(&cal, &truth, 3.0, &cal.estimated);
    // Held parameters keep their prior σ.
    assert_eq!(cal.std[Param::ScaleZ.index()], 0.02);
    assert!(!cal.estimated[Param::Lambda.index()]);

    // Without the inclination: bias only, with the consider covariance of held scales/angles.
    let cal = run(
        &samples,
        Magnitudes::Constant(H_INPE_NT),
        Sigmas::Constant(SIGMA_NT),
        &Options::default(),
    )
    .unwrap();
    assert_eq!(cal.model, Model::Bias, "{cal:#?}");
    assert!(cal.mirror_ambiguous);
    within_sigmas(&cal, &truth, 3.0, &cal.estimated);

    // Asked for the full model, it refuses and says why.
    let options = Options {
        model: ModelChoice::Fixed(Model::Full),
        ..Options::default()
    };
    let err = run(
        &samples,
        Magnitudes::Constant(H_INPE_NT),
        Sigmas::Constant(SIGMA_NT),
        &options,
    )
    .unwrap_err();
    let msg = err.to_string();
    assert!(
        matches!(
            err,
            CalibError::NotObservable {
                model: Model::Full,
                ..
            }
        ),
        "{msg}"
    );
    assert!(msg.contains("bias z") || msg.contains("scale z"), "{msg}");
}

#[test]
fn bias_only_picks_the_mirror_solution_from_the_inclination() {
    let truth = CalibrationParams {
        bias: Vector3::new(500.0, -300.0, 9000.0),
        ..CalibrationParams::IDENTITY
    };
    let mut rng = StdRng::seed_from_u64(7);
    let samples = flat_road(&mut rng, &truth, 2000, 10.0);
    let options = Options {
        model: ModelChoice::Fixed(Model::Bias),
        inclination_rad: Some(INCLINATION_INPE_RAD),
        ..Options::default()
    };
    let cal = run(
        &samples,
        Magnitudes::Constant(H_INPE_NT),
        Sigmas::Constant(10.0),
        &options,
    )
    .unwrap();
    assert!(!cal.mirror_ambiguous);
    within_sigmas(&cal, &truth, 3.0, &cal.estimated);
    // The wrong sign gives the mirror, 2·m̄_z − o_z away.
    let options = Options {
        inclination_rad: Some(-INCLINATION_INPE_RAD),
        ..options
    };
    let wrong = run(
        &samples,
        Magnitudes::Constant(H_INPE_NT),
        Sigmas::Constant(10.0),
        &options,
    )
    .unwrap();
    assert!((wrong.params.bias.z - truth.bias.z).abs() > 0.5 * H_INPE_NT);
}

// ---------------------------------------------------------------------------------------------
// Robustness and the reference

fn uniform_samples(
    rng: &mut StdRng,
    truth: &CalibrationParams,
    n: usize,
    h: f64,
    sigma: f64,
) -> Vec<[f64; 3]> {
    (0..n)
        .map(|_| {
            let d = uniform_direction(rng);
            noisy(rng, truth.distort(&(h * d)), sigma)
        })
        .collect()
}

#[test]
fn three_percent_gross_outliers_do_not_bias_it() {
    const N: usize = 3000;
    let truth = docs_truth();
    let (h, sigma) = (230.0, 0.5);
    let mut rng = StdRng::seed_from_u64(33);
    let mut samples = uniform_samples(&mut rng, &truth, N, h, sigma);
    let mut n_out = 0;
    for (k, s) in samples.iter_mut().enumerate() {
        if k % 33 == 0 {
            let kick = rng.random_range(0.1..0.5) * h * uniform_direction(&mut rng);
            s[0] += kick.x;
            s[1] += kick.y;
            s[2] += kick.z;
            n_out += 1;
        }
    }
    for robust in [RobustLoss::HUBER, RobustLoss::TUKEY] {
        let options = Options {
            robust,
            ..Options::default()
        };
        let cal = run(
            &samples,
            Magnitudes::Constant(h),
            Sigmas::Constant(sigma),
            &options,
        )
        .unwrap();
        assert_eq!(cal.model, Model::Full);
        within_sigmas(&cal, &truth, 3.0, &[true; 9]);
        assert!(
            cal.outliers >= n_out * 9 / 10,
            "{robust:?}: {} outliers flagged of {n_out}",
            cal.outliers
        );
    }
    // Least squares is visibly pulled.
    let options = Options {
        robust: RobustLoss::None,
        ..Options::default()
    };
    let ls = run(
        &samples,
        Magnitudes::Constant(h),
        Sigmas::Constant(sigma),
        &options,
    )
    .unwrap();
    let robust = run(
        &samples,
        Magnitudes::Constant(h),
        Sigmas::Constant(sigma),
        &Options::default(),
    )
    .unwrap();
    assert!(ls.residual_after.std > robust.residual_after.std * 0.99);
}

#[test]
fn per_sample_reference_varying_thirty_percent() {
    const N: usize = 3000;
    let truth = docs_truth();
    let sigma = 0.5;
    let mut rng = StdRng::seed_from_u64(30);
    let hk: Vec<f64> = (0..N)
        .map(|k| 230.0 * (1.0 + 0.3 * (k as f64 * 6.0 * std::f64::consts::PI / N as f64).sin()))
        .collect();
    let samples: Vec<[f64; 3]> = hk
        .iter()
        .map(|&h| {
            let d = uniform_direction(&mut rng);
            noisy(&mut rng, truth.distort(&(h * d)), sigma)
        })
        .collect();
    let cal = run(
        &samples,
        Magnitudes::PerSample(&hk),
        Sigmas::Constant(sigma),
        &Options::default(),
    )
    .unwrap();
    assert_eq!(cal.model, Model::Full);
    within_sigmas(&cal, &truth, 3.0, &[true; 9]);
    assert!(cal.residual_after.std < 1.5 * sigma);
}

#[test]
fn origin_near_the_surface_and_beyond() {
    let h = 230.0;
    let sigma = 0.5;
    for (seed, bias) in [
        (1u64, Vector3::new(0.9 * h, 0.3 * h, -0.2 * h)),
        (2, Vector3::new(-2.0 * h, 1.5 * h, 2.5 * h)),
    ] {
        let truth = CalibrationParams {
            bias,
            ..docs_truth()
        };
        let mut rng = StdRng::seed_from_u64(seed);
        let samples = uniform_samples(&mut rng, &truth, 2000, h, sigma);
        let cal = run(
            &samples,
            Magnitudes::Constant(h),
            Sigmas::Constant(sigma),
            &Options::default(),
        )
        .unwrap();
        assert_eq!(cal.model, Model::Full);
        within_sigmas(&cal, &truth, 3.0, &[true; 9]);
    }
}

#[test]
fn reference_sigma_is_one_shared_term() {
    let truth = docs_truth();
    let (h, sigma) = (230.0, 0.5);
    let mut rng = StdRng::seed_from_u64(4);
    let samples = uniform_samples(&mut rng, &truth, 5000, h, sigma);
    let plain = run(
        &samples,
        Magnitudes::Constant(h),
        Sigmas::Constant(sigma),
        &Options::default(),
    )
    .unwrap();
    let options = Options {
        reference_sigma: ReferenceSigma::Relative(0.01),
        ..Options::default()
    };
    let cal = run(
        &samples,
        Magnitudes::Constant(h),
        Sigmas::Constant(sigma),
        &options,
    )
    .unwrap();
    // A 1 % error of H is a 1 % error of every scale factor, fully correlated, not averaged away.
    for i in 3..6 {
        let expected = (plain.std[i].powi(2) + (0.01 * truth.to_array()[i]).powi(2)).sqrt();
        assert!(
            (cal.std[i] / expected - 1.0).abs() < 0.05,
            "{}: {} vs {expected}",
            Param::ALL[i],
            cal.std[i]
        );
    }
    let corr = cal.covariance[(3, 4)] / (cal.std[3] * cal.std[4]);
    assert!(corr > 0.9, "scale x/y correlation {corr}");
    // Bias and angles do not depend on H.
    assert!((cal.std[0] / plain.std[0] - 1.0).abs() < 0.05);
    // Absolute: 2.3 mG is the same 1 %.
    let options = Options {
        reference_sigma: ReferenceSigma::Absolute(2.3),
        ..Options::default()
    };
    let abs = run(
        &samples,
        Magnitudes::Constant(h),
        Sigmas::Constant(sigma),
        &options,
    )
    .unwrap();
    assert!((abs.std[3] / cal.std[3] - 1.0).abs() < 0.05);
}

// ---------------------------------------------------------------------------------------------
// Accelerometer: six static poses

/// WGS-84 normal gravity at the INPE site, 609 m (docs/calibration.md §4 item 6).
const G_SITE_MPS2: f64 = 9.786469;

#[test]
fn six_pose_static_accelerometer() {
    const POSE_SAMPLES: usize = 200; // 10 s at 20 Hz
    const MOVE_SAMPLES: usize = 40;
    const SIGMA_MPS2: f64 = 0.01; // IMU400-class
    let truth = CalibrationParams {
        bias: Vector3::new(0.03572, -0.02001, -0.00328) * 9.80665, // Table 2, g → m/s²
        scale: Vector3::new(1.004, 0.997, 1.002),
        misalignment_rad: Vector3::zeros(),
    };
    let mut rng = StdRng::seed_from_u64(6);
    let gyro_noise = Normal::new(0.0, 0.001).unwrap();
    // Specific force at rest is −g along the body's "down": poses with each axis down and up.
    let poses = [
        Vector3::new(0.0, 0.0, -1.0),
        Vector3::new(0.0, 0.0, 1.0),
        Vector3::new(-1.0, 0.0, 0.0),
        Vector3::new(1.0, 0.0, 0.0),
        Vector3::new(0.0, -1.0, 0.0),
        Vector3::new(0.0, 1.0, 0.0),
    ];
    let (mut accel, mut rate) = (Vec::new(), Vec::new());
    for (i, dir) in poses.iter().enumerate() {
        for _ in 0..POSE_SAMPLES {
            accel.push(noisy(
                &mut rng,
                truth.distort(&(G_SITE_MPS2 * dir)),
                SIGMA_MPS2,
            ));
            rate.push([
                gyro_noise.sample(&mut rng),
                gyro_noise.sample(&mut rng),
                gyro_noise.sample(&mut rng),
            ]);
        }
        if i + 1 < poses.len() {
            let next = poses[i + 1];
            for k in 0..MOVE_SAMPLES {
                let t = (k as f64 + 0.5) / MOVE_SAMPLES as f64;
                let dir_t = (dir * (1.0 - t)
                    + next * t
                    + Vector3::new(0.3, 0.2, 0.1) * (t * std::f64::consts::PI).sin())
                .normalize();
                accel.push(noisy(
                    &mut rng,
                    truth.distort(&(G_SITE_MPS2 * dir_t)) + Vector3::new(0.5, -0.3, 0.2),
                    SIGMA_MPS2,
                ));
                rate.push([1.0, 0.5, -0.2]);
            }
        }
    }
    let mut is_static = vec![false; accel.len()];
    let count = detect_static(&rate, &accel, &StaticDetector::default(), &mut is_static).unwrap();
    assert!(
        count > 5 * POSE_SAMPLES && count <= 6 * POSE_SAMPLES,
        "{count}"
    );
    let mut found = [Pose::default(); 10];
    let n_poses = static_poses(&accel, &is_static, 50, &mut found);
    assert_eq!(n_poses, 6);
    let static_samples: Vec<[f64; 3]> = accel
        .iter()
        .zip(&is_static)
        .filter(|(_, s)| **s)
        .map(|(a, _)| *a)
        .collect();
    let options = Options {
        inclination_rad: Some(-std::f64::consts::FRAC_PI_2),
        ..Options::default()
    };
    let cal = run(
        &static_samples,
        Magnitudes::Constant(G_SITE_MPS2),
        Sigmas::Constant(SIGMA_MPS2),
        &options,
    )
    .unwrap();
    assert_eq!(cal.model, Model::Scale, "{cal:#?}");
    within_sigmas(&cal, &truth, 3.0, &cal.estimated);
    assert!(
        cal.bias_std().x < 0.005 && cal.scale_std().x < 0.001,
        "{cal:#?}"
    );
}

// ---------------------------------------------------------------------------------------------
// Magnetometer-to-accelerometer alignment

#[test]
fn alignment_from_the_dot_product_invariant() {
    let mut rng = StdRng::seed_from_u64(12);
    let h_ned = Vector3::new(
        H_INPE_NT * INCLINATION_INPE_RAD.cos(),
        0.0,
        H_INPE_NT * INCLINATION_INPE_RAD.sin(),
    );
    let f_ned = Vector3::new(0.0, 0.0, -G_SITE_MPS2);
    let truth = Rotation3::from_scaled_axis(Vector3::new(0.01, -0.02, 0.015));
    let (mut mags, mut accs) = (Vec::new(), Vec::new());
    let (sm, sf) = (5.0, 0.002); // pose averages
    for _ in 0..12 {
        let body_from_ned = Rotation3::from_scaled_axis(
            std::f64::consts::PI * uniform_direction(&mut rng) * rng.random::<f64>(),
        );
        let f_acc = body_from_ned * f_ned; // accelerometer frame = body
        let m_mag = truth.inverse() * (body_from_ned * h_ned);
        accs.push(noisy(&mut rng, f_acc, sf));
        mags.push(noisy(&mut rng, m_mag, sm));
    }
    let sigma_dot = ((G_SITE_MPS2 * sm).powi(2) + (H_INPE_NT * sf).powi(2)).sqrt();
    let a = mag_to_accel_alignment(&mags, &accs, Some(sigma_dot)).unwrap();
    let err = (Rotation3::from_matrix_unchecked(a.accel_from_mag) * truth.inverse()).scaled_axis();
    let nees = (err.transpose() * a.covariance_rad2.try_inverse().unwrap() * err)[(0, 0)];
    assert!(
        nees < 16.27,
        "NEES {nees} beyond the 99.9 % χ²(3) point; err {err:?}"
    );
    assert!((a.dot - h_ned.dot(&f_ned)).abs() < 4.0 * a.dot_std);
    assert!(a.covariance_rad2[(0, 0)].sqrt() < 0.01);
    // Too few poses.
    assert!(matches!(
        mag_to_accel_alignment(&mags[..4], &accs[..4], None),
        Err(CalibError::TooFewSamples { .. })
    ));
}

// ---------------------------------------------------------------------------------------------
// Unusable data

#[test]
fn unusable_data_gets_a_typed_error() {
    let truth = docs_truth();
    let mut rng = StdRng::seed_from_u64(99);
    let good = uniform_samples(&mut rng, &truth, 500, 230.0, 0.5);
    let h = Magnitudes::Constant(230.0);
    let s = Sigmas::Constant(0.5);
    let o = Options::default();
    assert!(matches!(
        run(&good[..20], h, s, &o),
        Err(CalibError::TooFewSamples { got: 20, .. })
    ));
    let mut nan = good.clone();
    nan[17][1] = f64::NAN;
    assert_eq!(
        run(&nan, h, s, &o).unwrap_err(),
        CalibError::NonFinite { index: 17 }
    );
    assert!(matches!(
        run(&good, Magnitudes::Constant(-1.0), s, &o),
        Err(CalibError::InvalidReference { index: 0 })
    ));
    assert!(matches!(
        run(&good, h, Sigmas::Constant(0.0), &o),
        Err(CalibError::InvalidSigma { index: 0 })
    ));
    let short = vec![230.0; 10];
    assert!(matches!(
        run(&good, Magnitudes::PerSample(&short), s, &o),
        Err(CalibError::LengthMismatch { .. })
    ));
    let same = vec![[1.0, 2.0, 3.0]; 200];
    assert!(matches!(
        run(&same, h, s, &o),
        Err(CalibError::Degenerate { .. })
    ));
    let mut scratch = vec![0.0; 10];
    let input = Input {
        samples: &good,
        reference: h,
        sigma: s,
    };
    assert!(matches!(
        calibrate(&input, &o, &mut scratch),
        Err(CalibError::ScratchTooSmall { .. })
    ));
    // Coplanar: a circle in the x–y plane through the origin cannot give a full calibration.
    let circle: Vec<[f64; 3]> = (0..300)
        .map(|k| {
            let a = k as f64 * 0.05;
            [230.0 * a.cos(), 230.0 * a.sin(), 0.0]
        })
        .collect();
    let o_full = Options {
        model: ModelChoice::Fixed(Model::Full),
        ..Options::default()
    };
    let err = run(&circle, h, s, &o_full).unwrap_err();
    assert!(
        matches!(
            err,
            CalibError::NotObservable { .. } | CalibError::Degenerate { .. }
        ),
        "{err}"
    );
    // One direction only: nothing is observable.
    let line: Vec<[f64; 3]> = (0..300)
        .map(|k| [230.0 + (k % 7) as f64, 0.0, 0.0])
        .collect();
    assert!(run(&line, h, s, &o).is_err());
    let o_planar = Options {
        model: ModelChoice::Fixed(Model::Planar),
        ..Options::default()
    };
    assert_eq!(
        run(&good, h, s, &o_planar).unwrap_err(),
        CalibError::PlanarNeedsInclination
    );
}

/// The closed form alone (no refinement) recovers the docs' vector from noise-free data.
#[test]
fn linear_step_and_closed_form_alone_are_exact() {
    use adsim_core::calib::ellipsoid::QuadricScatter;
    use adsim_core::calib::extract::extract;
    const TOLERANCE: f64 = 1e-9;
    let truth = docs_truth();
    let h = 230.0;
    let samples: Vec<[f64; 3]> = (0..400)
        .map(|k| {
            let z = 1.0 - (2 * k + 1) as f64 / 400.0;
            let r = (1.0 - z * z).sqrt();
            let a = k as f64 * 2.399_963_229_728_653;
            let m = truth.distort(&(h * Vector3::new(r * a.cos(), r * a.sin(), z)));
            [m.x, m.y, m.z]
        })
        .collect();
    // Deliberately off-centre provisional centre and radius: the result must not depend on them.
    let mut q = QuadricScatter::new([100.0, -50.0, 20.0], 400.0);
    for s in &samples {
        q.accumulate(s, 1.0);
    }
    let p = extract(&q.fit().unwrap(), h).unwrap();
    let (e, t) = (p.to_array(), truth.to_array());
    for i in 0..9 {
        assert!(
            (e[i] - t[i]).abs() < TOLERANCE,
            "{}: {} vs {}",
            Param::ALL[i],
            e[i],
            t[i]
        );
    }
}

// ---------------------------------------------------------------------------------------------
// One static pose (a level vehicle at rest): |f − o| = g observes only the bias along f

/// How far from the truth a returned bias may be, in its own σ, before it counts as "a wrong
/// answer with a confident σ".
const SINGLE_POSE_MAX_SIGMAS: f64 = 4.0;

/// The default support threshold of the bias: `support_ratio` 0.5 × prior σ (10 % of g).
const UNSUPPORTED_BIAS_STD_MPS2: f64 = 0.5 * 0.1 * G_SITE_MPS2;

fn single_pose_samples(seed: u64, n: usize) -> Vec<[f64; 3]> {
    const SIGMA_MPS2: f64 = 0.01 * 9.80665; // 0.01 g
    let mut rng = StdRng::seed_from_u64(seed);
    (0..n)
        .map(|_| noisy(&mut rng, Vector3::new(0.0, 0.0, -G_SITE_MPS2), SIGMA_MPS2))
        .collect()
}

/// Before the fix, non-robust runs returned e.g. bias (3.3, 3.9, −1.4) m/s² ± 0.36: a point on
/// the sphere of centres, "determined" by the curvature the noise alone gives the Fisher matrix.
#[test]
fn single_static_pose_refuses_the_unobservable_bias() {
    const SIGMA_MPS2: f64 = 0.01 * 9.80665;
    let mut failures = Vec::new();
    for (seed, n) in [(11u64, 1000usize), (12, 200), (13, 10_000)] {
        let samples = single_pose_samples(seed, n);
        for sigma in [Sigmas::Constant(SIGMA_MPS2), Sigmas::Unknown] {
            for inclination in [None, Some(-std::f64::consts::FRAC_PI_2)] {
                for (model, robust) in [
                    (ModelChoice::Fixed(Model::Bias), RobustLoss::HUBER),
                    (ModelChoice::Fixed(Model::Bias), RobustLoss::None),
                    (ModelChoice::Auto, RobustLoss::HUBER),
                    (ModelChoice::Auto, RobustLoss::None),
                ] {
                    let options = Options {
                        model,
                        robust,
                        inclination_rad: inclination,
                        ..Options::default()
                    };
                    let case = format!("n {n} {sigma:?} {inclination:?} {model:?} {robust:?}");
                    let res = std::panic::catch_unwind(|| {
                        check_single_pose(&samples, sigma, &options, &case);
                    });
                    if res.is_err() {
                        failures.push(case);
                    }
                }
            }
        }
    }
    assert!(failures.is_empty(), "failed cases: {failures:#?}");
}

fn check_single_pose(samples: &[[f64; 3]], sigma: Sigmas<'_>, options: &Options, case: &str) {
    match run(samples, Magnitudes::Constant(G_SITE_MPS2), sigma, options) {
        Ok(cal) => {
            // Whatever is returned must be honest about the truth (zero bias).
            for i in 0..3 {
                if cal.estimated[i] {
                    assert!(
                        cal.params.to_array()[i].abs() <= SINGLE_POSE_MAX_SIGMAS * cal.std[i],
                        "{case}: {} wrong with a confident σ\n{cal:#?}",
                        Param::ALL[i]
                    );
                }
            }
            panic!("{case}: one pose cannot support any model: {cal:#?}");
        }
        Err(
            ref e @ CalibError::NotObservable {
                model: refused,
                ref observability,
            },
        ) => {
            if options.model == ModelChoice::Fixed(Model::Bias) {
                assert_eq!(refused, Model::Bias, "{case}");
            }
            let msg = e.to_string();
            // Two bias combinations (perpendicular to the measured direction at the refused
            // solution, which is anywhere on the sphere of centres) are unobservable, and the
            // report names them.
            assert!(observability.unobservable_len >= 2, "{case}: {msg}");
            assert!(
                observability.unobservable().all(|c| c
                    .terms()
                    .iter()
                    .all(|(p, _)| matches!(p, Param::BiasX | Param::BiasY | Param::BiasZ))),
                "{case}: {msg}"
            );
            assert!(msg.contains("unobservable: bias"), "{case}: {msg}");
            let unsupported = observability.crb_std[..3]
                .iter()
                .filter(|s| **s > UNSUPPORTED_BIAS_STD_MPS2)
                .count();
            assert!(unsupported >= 2, "{case}: {observability:#?}");
        }
        Err(e) => panic!("{case}: {e} {e:?}"),
    }
}

/// A lax support ratio (0.9: a parameter counts as determined at 90 % of its prior σ) must still
/// not turn a flat road into a "full" calibration with an absurd scale factor (reported: full
/// with scale z 0.27; not reproduced here, where ±2° of tilt over 20 000 samples does
/// determine the full model at that ratio, within its σ).
#[test]
fn flat_road_with_a_lax_support_ratio_stays_honest() {
    const N: usize = 5000;
    const SIGMA_NT: f64 = 10.0;
    let truth = flat_road_truth();
    let mut failures = Vec::new();
    for (seed, n, robust) in [
        (542u64, N, RobustLoss::HUBER),
        (543, N, RobustLoss::None),
        (544, 4 * N, RobustLoss::None),
        (545, 4 * N, RobustLoss::TUKEY),
        (546, 300, RobustLoss::None),
    ] {
        let mut rng = StdRng::seed_from_u64(seed);
        let samples = flat_road(&mut rng, &truth, n, SIGMA_NT);
        for inclination in [Some(INCLINATION_INPE_RAD), None] {
            for sigma in [Sigmas::Constant(SIGMA_NT), Sigmas::Unknown] {
                let options = Options {
                    inclination_rad: inclination,
                    support_ratio: 0.9,
                    robust,
                    ..Options::default()
                };
                let cal = run(&samples, Magnitudes::Constant(H_INPE_NT), sigma, &options).unwrap();
                let case = format!("seed {seed} {inclination:?} {sigma:?}: {:?}", cal.model);
                let res = std::panic::catch_unwind(|| {
                    within_sigmas(&cal, &truth, 4.0, &cal.estimated);
                });
                if res.is_err() || (cal.params.scale - Vector3::repeat(1.0)).amax() > 0.1 {
                    failures.push(case);
                }
            }
        }
    }
    assert!(failures.is_empty(), "{failures:#?}");
}

/// A car circling on a tilted lot (grade and camber that follow the heading, ±1.5°), in time
/// order: the horizontal ellipse's shape (b/a, ρ) is in the data, and the 3-axis magnitude
/// takes the tilt's leak of the vertical field that biases the planar model.
fn tilting_circuit(truth: &CalibrationParams, n: usize, turns: f64, sigma: f64) -> Vec<[f64; 3]> {
    let mut rng = StdRng::seed_from_u64(1542);
    let h_ned = Vector3::new(
        H_INPE_NT * INCLINATION_INPE_RAD.cos(),
        0.0,
        H_INPE_NT * INCLINATION_INPE_RAD.sin(),
    );
    (0..n)
        .map(|k| {
            let yaw = std::f64::consts::TAU * turns * k as f64 / n as f64;
            let pitch = 1.5f64.to_radians() * yaw.cos();
            let roll = 0.4f64.to_radians() + 1.0f64.to_radians() * yaw.sin();
            let h = Rotation3::from_euler_angles(roll, pitch, yaw).inverse() * h_ned;
            noisy(&mut rng, truth.distort(&h), sigma)
        })
        .collect()
}

#[test]
fn horizontal_model_on_a_tilting_road_determines_the_ellipse_shape() {
    const SIGMA_NT: f64 = 7.0;
    let truth = CalibrationParams {
        bias: paper_truth_nt().bias,
        scale: Vector3::new(1.012, 0.991, 1.005),
        misalignment_rad: Vector3::new(0.012, -0.008, 0.006),
    };
    let samples = tilting_circuit(&truth, 8000, 4.0, SIGMA_NT);
    let fit = |model: Model| {
        let options = Options {
            inclination_rad: Some(INCLINATION_INPE_RAD),
            ..adsim_core::calib::prior::HMR2300.options(ModelChoice::Fixed(model))
        };
        run(
            &samples,
            Magnitudes::Constant(H_INPE_NT),
            Sigmas::Constant(SIGMA_NT),
            &options,
        )
    };
    let cal = fit(Model::Horizontal).unwrap();
    assert_eq!(cal.model, Model::Horizontal);
    assert_eq!(cal.estimated, Model::Horizontal.estimated());
    // a is held at 1: the data fix b/a (and ρ); its σ is that of b − a.
    let ratio = truth.scale.y / truth.scale.x;
    let c = &cal.covariance;
    let ratio_std = (c[(4, 4)] + c[(3, 3)] - 2.0 * c[(3, 4)]).sqrt();
    let ratio_err = cal.params.scale.y - ratio;
    assert!(
        ratio_err.abs() <= 4.0 * ratio_std && ratio_std < 0.3 * 0.01,
        "b/a {} vs {ratio} (σ {ratio_std})",
        cal.params.scale.y
    );
    let rho_err = cal.params.misalignment_rad.x - truth.misalignment_rad.x;
    assert!(
        rho_err.abs() <= 4.0 * cal.std[6] && cal.std[6] < 0.3 * 0.01,
        "ρ {} vs {} (σ {})",
        cal.params.misalignment_rad.x,
        truth.misalignment_rad.x,
        cal.std[6]
    );
    // The bias model cannot follow the ellipse: its residual is far above the noise, the
    // horizontal model's is not.
    let bias = fit(Model::Bias).unwrap();
    let rms = |c: &Calibration| c.residual_after.mean.hypot(c.residual_after.std);
    assert!(rms(&cal) < 1.5 * SIGMA_NT, "{:?}", cal.residual_after);
    assert!(rms(&bias) > 3.0 * SIGMA_NT, "{:?}", bias.residual_after);
}

/// The estimator's own second-order bias (`calib::bias_correction`): on partial coverage (a
/// ±30° table) the radial-residual ML estimate of bias z, the weakly determined direction, is
/// off by `O(σ²)` independent of N; the same noise draws fitted without the correction show it
/// beyond 3σ of their mean, with it the mean error is within 2σ of the mean.
#[test]
fn estimator_bias_correction_removes_the_partial_coverage_bias() {
    const N: usize = 40_000;
    const DRAWS: usize = 8;
    const SIGMA_NT: f64 = 20.0;
    let truth = paper_truth_nt();
    let mut rng = StdRng::seed_from_u64(1_222);
    let clean: Vec<Vector3<f64>> = (0..N)
        .map(|_| {
            let h = body_field(
                &mut rng,
                H_INPE_NT,
                INCLINATION_INPE_RAD,
                30f64.to_radians(),
            );
            truth.distort(&h)
        })
        .collect();
    let draws: Vec<Vec<[f64; 3]>> = (0..DRAWS)
        .map(|_| {
            clean
                .iter()
                .map(|m| noisy(&mut rng, *m, SIGMA_NT))
                .collect()
        })
        .collect();
    let mean_error = |correct: bool| {
        let options = Options {
            model: ModelChoice::Fixed(Model::Full),
            correct_estimator_bias: correct,
            ..Options::default()
        };
        let (mut err, mut var) = (0.0, 0.0);
        for samples in &draws {
            let cal = run(
                samples,
                Magnitudes::Constant(H_INPE_NT),
                Sigmas::Constant(SIGMA_NT),
                &options,
            )
            .unwrap();
            err += cal.params.bias.z - truth.bias.z;
            var += cal.std[2] * cal.std[2];
        }
        let n = DRAWS as f64;
        // The mean error and the σ of the mean (from the reported σ).
        (err / n, (var / n).sqrt() / n.sqrt())
    };
    let (before, sm_before) = mean_error(false);
    let (after, sm_after) = mean_error(true);
    assert!(
        before > 3.0 * sm_before,
        "without the correction: bias z mean error {before} nT, σ of the mean {sm_before}"
    );
    assert!(
        after.abs() < 2.0 * sm_after,
        "with the correction: bias z mean error {after} nT, σ of the mean {sm_after} \
         (without: {before})"
    );
}
