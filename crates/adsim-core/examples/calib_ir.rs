//! A driver for instruction counts of the calibration solver (wall times on a shared machine
//! are noisy), and for comparing its results before and after a change:
//!
//! ```text
//! cargo build --release -p adsim-core --example calib_ir
//! valgrind --tool=callgrind --toggle-collect='*measured*' target/release/examples/calib_ir full 1000000
//! target/release/examples/calib_ir prior 200000 > after.txt   # every estimate and σ, full precision
//! ```
//!
//! `full` is `benches/calib.rs`'s problem (the same samples: same generator, seed and order)
//! with [`Options::default`]; `prior` the same samples with the HMR2300 solver configuration a
//! run calibration uses (MAP prior, geometry test, four-block stability check); `tilted` a
//! yaw-only road-like data set (planar model; per-sample reference and σ). It builds
//! adsim-core alone, so a change of the solver is counted in a minute, not after relinking
//! the whole workspace.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use adsim_core::calib::prior::HMR2300;
use adsim_core::calib::{
    Calibration, CalibrationParams, Input, Magnitudes, ModelChoice, Options, ReferenceSigma,
    Sigmas, calibrate,
};
use adsim_core::math::Vector3;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use rand_distr::{Distribution, Normal};
use std::hint::black_box;

#[path = "../../../benches/common/calib_samples.rs"]
mod calib_samples;
use calib_samples::samples;

/// A level sensor turning about its z axis with ±2° of tilt, the field's magnitude drifting
/// by ±0.5 % along the path, σ varying per sample, 1 % gross outliers.
fn road(n: usize) -> (Vec<[f64; 3]>, Vec<f64>, Vec<f64>) {
    let truth = CalibrationParams {
        bias: Vector3::new(-2593.094, 261.724, -3346.204),
        scale: Vector3::new(1.004, 0.993, 1.0),
        misalignment_rad: Vector3::new(0.004, 0.0, 0.0),
    };
    let mut rng = StdRng::seed_from_u64(2);
    let unit = Normal::new(0.0, 1.0).unwrap();
    let incl = 0.6f64;
    let (mut m, mut hs, mut ss) = (Vec::new(), Vec::new(), Vec::new());
    for k in 0..n {
        let t = k as f64 / n as f64;
        let yaw = 40.0 * t * core::f64::consts::TAU;
        let tilt = 0.035 * (7.0 * yaw).sin();
        let big_h = 23_045.0 * (1.0 + 0.005 * (3.0 * t * core::f64::consts::TAU).sin());
        let f_ned = big_h * Vector3::new(incl.cos(), 0.0, incl.sin());
        let (s, c) = yaw.sin_cos();
        let body = Vector3::new(c * f_ned.x, -s * f_ned.x, f_ned.z + tilt * f_ned.x);
        let sigma = 8.0 + 4.0 * (k % 5) as f64;
        let mut x = truth.distort(&body);
        for v in x.iter_mut() {
            *v += sigma * unit.sample(&mut rng);
        }
        if rng.random::<f64>() < 0.01 {
            x.x += 800.0;
        }
        m.push([x.x, x.y, x.z]);
        hs.push(big_h);
        ss.push(sigma);
    }
    (m, hs, ss)
}

fn print(cal: &Calibration) {
    println!(
        "model {:?} estimated {:?} samples {} outliers {} iterations {}",
        cal.model, cal.estimated, cal.samples, cal.outliers, cal.iterations
    );
    println!("params {:?}", cal.params.to_array());
    println!("std {:?}", cal.std);
    println!("variance_factor {:e}", cal.variance_factor);
    println!("residual_after {:?}", cal.residual_after);
    println!("observability rank {}", cal.observability.rank);
    println!("crb_std {:?}", cal.observability.crb_std);
    println!("direction_spread {:?}", cal.observability.direction_spread);
    println!("stability {:?}", cal.stability);
    for i in 0..9 {
        println!("cov[{i}] {:?}", cal.covariance_rows()[i]);
    }
}

/// The counted work (callgrind's `--toggle-collect='*measured*'`).
#[inline(never)]
fn measured(input: &Input<'_>, options: &Options, scratch: &mut [f64]) -> Calibration {
    calibrate(input, options, scratch).unwrap()
}

fn main() {
    let mut args = std::env::args().skip(1);
    let what = args.next().unwrap_or_else(|| "full".into());
    let n: usize = args.next().map_or(1_000_000, |s| s.parse().unwrap());
    let data;
    let road_data;
    let (input, options) = match what.as_str() {
        "full" | "prior" => {
            data = samples(n);
            let input = Input {
                samples: &data,
                reference: Magnitudes::Constant(23_045.0),
                sigma: Sigmas::Constant(10.0),
            };
            let options = if what == "full" {
                Options::default()
            } else {
                Options {
                    reference_sigma: ReferenceSigma::Absolute(150.0),
                    ..HMR2300.options(ModelChoice::Auto)
                }
            };
            (input, options)
        }
        "tilted" => {
            road_data = road(n);
            let input = Input {
                samples: &road_data.0,
                reference: Magnitudes::PerSample(&road_data.1),
                sigma: Sigmas::PerSample(&road_data.2),
            };
            let options = Options {
                inclination_rad: Some(0.6),
                reference_sigma: ReferenceSigma::Absolute(150.0),
                ..HMR2300.options(ModelChoice::Auto)
            };
            (input, options)
        }
        _ => panic!("calib_ir full|prior|tilted N"),
    };
    let mut scratch = vec![0.0; n];
    let cal = measured(black_box(&input), &options, &mut scratch);
    print(&cal);
}
