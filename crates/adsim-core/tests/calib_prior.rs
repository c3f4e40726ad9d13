//! The run solver's safeguards (docs/calibration.md, issue 10): the MAP prior of the sensor's
//! datasheet class refuses physically absurd results, the time-block check judges a model that
//! only part of the run supports by whether it predicts the rest, and σ covers residuals correlated in time
//! (checked by Monte Carlo: the parameter errors' NEES against the reported covariance).
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::result_large_err)]

use adsim_core::calib::prior::HMR2300;
use adsim_core::calib::{
    CalibError, Calibration, CalibrationParams, Input, Magnitudes, Model, ModelChoice, Options,
    Param, Refusal, Sigmas, calibrate,
};
use adsim_core::math::Vector3;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use rand_distr::{Distribution, Normal};

const H_NT: f64 = 23_045.0;
const NOISE_NT: f64 = 7.0;

/// Direction `k` of `n` along a slow spiral from +z to −z (a sensor tumbled through every
/// orientation once over the run: each stretch of time sees one band of the sphere).
fn spiral(k: usize, n: usize) -> Vector3<f64> {
    let z = 1.0 - (2 * k + 1) as f64 / n as f64;
    let r = (1.0 - z * z).sqrt();
    let a = k as f64 * 0.05;
    Vector3::new(r * a.cos(), r * a.sin(), z)
}

fn truth() -> CalibrationParams {
    CalibrationParams {
        bias: Vector3::new(-2593.0, 261.7, -3346.0),
        scale: Vector3::new(1.008, 0.994, 1.003),
        misalignment_rad: Vector3::new(0.004, -0.006, 0.003),
    }
}

/// `n` samples of `truth` along the spiral with white noise and a magnitude error `e_k` that is
/// an AR(1) process of σ `corr_nt` and correlation time `tau` samples (the field's anomaly along
/// a path, unmodelled motion: errors that do not average out sample by sample).
fn samples(
    truth: &CalibrationParams,
    n: usize,
    corr_nt: f64,
    tau: f64,
    seed: u64,
) -> Vec<[f64; 3]> {
    samples_in_order(truth, n, corr_nt, tau, seed, 1)
}

/// [`samples`] visiting the spiral's directions in the order `k·step mod n` (`step` coprime to
/// `n`: every stretch of time covers the whole sphere).
fn samples_in_order(
    truth: &CalibrationParams,
    n: usize,
    corr_nt: f64,
    tau: f64,
    seed: u64,
    step: usize,
) -> Vec<[f64; 3]> {
    let mut rng = StdRng::seed_from_u64(seed);
    let white = Normal::new(0.0, NOISE_NT).unwrap();
    let unit = Normal::new(0.0, 1.0).unwrap();
    let phi = (-1.0 / tau).exp();
    let mut e = corr_nt * unit.sample(&mut rng);
    (0..n)
        .map(|k| {
            e = phi * e + corr_nt * (1.0 - phi * phi).sqrt() * unit.sample(&mut rng);
            let m = truth.distort(&((H_NT + e) * spiral(k * step % n, n)));
            [0, 1, 2].map(|i| m[i] + white.sample(&mut rng))
        })
        .collect()
}

fn solve(s: &[[f64; 3]], options: &Options) -> Result<Calibration, CalibError> {
    let input = Input {
        samples: s,
        reference: Magnitudes::Constant(H_NT),
        sigma: Sigmas::Constant(NOISE_NT),
    };
    let mut scratch = vec![0.0; s.len()];
    calibrate(&input, options, &mut scratch)
}

#[test]
fn the_datasheet_prior_refuses_a_physically_absurd_scale_factor() {
    let options = HMR2300.options(ModelChoice::Fixed(Model::Full));
    // Every time block covers the sphere (a table programme repeated).
    let data = |t: &CalibrationParams, seed| samples_in_order(t, 6000, 0.0, 1.0, seed, 7919);
    // Plausible (within the HMR2300 class): accepted, MAP estimate within its σ of the truth.
    let good = solve(&data(&truth(), 1), &options).unwrap();
    let t = truth().to_array();
    let p = good.params.to_array();
    for i in 0..9 {
        let z = (p[i] - t[i]) / good.std[i];
        assert!(z.abs() < 4.0, "{:?}: {z:.2} sigma", Param::ALL[i]);
    }
    // A scale factor of 0.80 is 20 prior σ out: the data determine it, the prior refuses it.
    let absurd = CalibrationParams {
        scale: Vector3::new(1.0, 1.0, 0.80),
        ..truth()
    };
    match solve(&data(&absurd, 2), &options) {
        Err(CalibError::OutsidePrior {
            param,
            prior_sigmas,
            ..
        }) => {
            assert_eq!(param, Param::ScaleZ);
            assert!(prior_sigmas > 10.0, "{prior_sigmas}");
        }
        other => panic!("expected OutsidePrior, got {other:?}"),
    }
    // Bare ML (no prior) writes it.
    let ml = Options {
        map_prior: false,
        ..options
    };
    let c = solve(&data(&absurd, 2), &ml).unwrap();
    assert!(
        (c.params.scale.z - 0.80).abs() < 0.01,
        "{}",
        c.params.scale.z
    );
}

/// The first fifth of a run tumbles the sensor through every orientation; the rest turns it
/// about its z axis only, level (a table locked in tilt, a road). From 2/5 of the run on, the
/// sensor's calibration is `late` (the same as [`truth`] for a sensor that does not change).
fn tumble_then_level(late: &CalibrationParams) -> Vec<[f64; 3]> {
    let n = 10_000;
    let mut rng = StdRng::seed_from_u64(3);
    let white = Normal::new(0.0, NOISE_NT).unwrap();
    let incl = (-35.0f64).to_radians();
    (0..n)
        .map(|k| {
            let h = if k < n / 5 {
                H_NT * spiral(k, n / 5)
            } else {
                let yaw = rng.random_range(0.0..std::f64::consts::TAU);
                H_NT * Vector3::new(incl.cos() * yaw.cos(), incl.cos() * yaw.sin(), -incl.sin())
            };
            let m = if 5 * k < 2 * n { truth() } else { *late }.distort(&h);
            [0, 1, 2].map(|i| m[i] + white.sample(&mut rng))
        })
        .collect()
}

/// Only the tumble (inside the first quarter) determines the full model: its support lies in
/// one stretch of the run. The block check then asks whether that stretch's estimate holds for
/// the rest (it predicts every other block's magnitudes, which the level turns cover in every
/// heading, and agrees with the whole run's fit), not where the stretch lies: the same sensor
/// throughout keeps the full model, with every parameter within 4σ of the truth; a sensor whose
/// x scale changes by 1 % after the tumble (soft iron moved) is refused with that reason.
#[test]
fn a_model_only_part_of_the_run_supports_is_judged_on_the_rest() {
    let incl = (-35.0f64).to_radians();
    let no_blocks = Options {
        stability_blocks: 0,
        inclination_rad: Some(incl),
        ..HMR2300.options(ModelChoice::Auto)
    };
    let same = tumble_then_level(&truth());
    let whole = solve(&same, &no_blocks).unwrap();
    assert_eq!(
        whole.model,
        Model::Full,
        "the run as a whole determines all nine"
    );
    let blocks = Options {
        stability_blocks: 4,
        ..no_blocks
    };
    let c = solve(&same, &blocks).unwrap();
    assert_eq!(c.model, Model::Full, "{:?}", c.refused);
    assert!(
        c.stability.one_stretch && c.stability.passed,
        "{:?}",
        c.stability
    );
    assert_eq!(c.stability.fitted, 1, "{:?}", c.stability);
    let (p, t) = (c.params.to_array(), truth().to_array());
    for i in 0..9 {
        let z = (p[i] - t[i]) / c.std[i];
        assert!(z.abs() <= 4.0, "{}: {z:.2} sigma", Param::ALL[i].name());
    }

    let changed = CalibrationParams {
        scale: truth().scale + Vector3::new(0.01, 0.0, 0.0),
        ..truth()
    };
    let moved = tumble_then_level(&changed);
    let c = solve(&moved, &blocks).unwrap();
    assert_ne!(c.model, Model::Full);
    assert!(
        c.refused.iter().flatten().any(|(m, r)| *m == Model::Full
            && matches!(
                r,
                Refusal::Unstable {
                    one_stretch: true,
                    ..
                }
            )),
        "{:?}",
        c.refused
    );
    // Fixed(Full) with the blocks is refused with the reason.
    let fixed = Options {
        model: ModelChoice::Fixed(Model::Full),
        ..blocks
    };
    let e = solve(&moved, &fixed).unwrap_err();
    match &e {
        CalibError::Unstable { stability, .. } => {
            assert!(stability.one_stretch, "{stability:?}");
            assert!(stability.max_prediction_ratio > 1.5, "{stability:?}");
        }
        other => panic!("expected Unstable, got {other:?}"),
    }
    assert!(e.to_string().contains("one stretch"), "{e}");
}

/// Mean NEES (per parameter, so 1 when σ is honest) of the nine parameters over `seeds` runs,
/// and the mean reported σ of bias x.
fn monte_carlo(corr_nt: f64, tau: f64, seeds: u64) -> (f64, f64) {
    let options = Options {
        model: ModelChoice::Fixed(Model::Full),
        ..Options::default()
    };
    let t = truth().to_array();
    let (mut nees, mut sigma, mut k) = (0.0, 0.0, 0.0);
    for seed in 0..seeds {
        let c = solve(&samples(&truth(), 8000, corr_nt, tau, 100 + seed), &options).unwrap();
        let p = c.params.to_array();
        for i in 0..9 {
            nees += ((p[i] - t[i]) / c.std[i]).powi(2);
            k += 1.0;
        }
        sigma += c.std[0];
    }
    (nees / k, sigma / seeds as f64)
}

#[test]
fn sigma_covers_residuals_correlated_in_time() {
    // White noise: σ is the Cramér–Rao σ (the batch check adds nothing).
    let (nees_white, sigma_white) = monte_carlo(0.0, 1.0, 12);
    assert!(
        (0.6..1.6).contains(&nees_white),
        "white noise: NEES per parameter {nees_white:.2}"
    );
    // A 20 nT magnitude error correlated over 100 samples: three times the white noise and far
    // from averaging out sample by sample. σ must grow to cover it.
    let (nees_corr, sigma_corr) = monte_carlo(20.0, 100.0, 12);
    assert!(
        sigma_corr > 3.0 * sigma_white,
        "σ {sigma_white:.3} -> {sigma_corr:.3} nT"
    );
    assert!(
        (0.3..2.5).contains(&nees_corr),
        "correlated errors: NEES per parameter {nees_corr:.2} (σ bias x {sigma_corr:.3} nT)"
    );
}
