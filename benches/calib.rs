//! Calibration throughput: the constant-memory linear step (accumulate the 10×10 scatter per
//! sample) and the full pipeline (linear + robust ML refinement + covariance + observability)
//! at N = 10³ … 10⁶. Target: full pipeline for 10⁶ samples ≤ 0.3 s.
//!
//! `cargo bench --bench calib -- --warm-up-time 1 --measurement-time 3`
#![allow(clippy::unwrap_used, clippy::expect_used)]

use adsim_core::calib::ellipsoid::QuadricScatter;
use adsim_core::calib::{CalibrationParams, Input, Magnitudes, Options, Sigmas, calibrate};
use adsim_core::math::Vector3;
use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};
use rand::SeedableRng;
use rand::rngs::StdRng;
use rand_distr::{Distribution, Normal};
use std::hint::black_box;

fn samples(n: usize) -> Vec<[f64; 3]> {
    let truth = CalibrationParams {
        bias: Vector3::new(-2593.094, 261.724, -3346.204),
        scale: Vector3::new(1.03, 0.98, 1.01),
        misalignment_rad: Vector3::new(0.02, -0.015, 0.03),
    };
    let mut rng = StdRng::seed_from_u64(1);
    let unit = Normal::new(0.0, 1.0).unwrap();
    let noise = Normal::new(0.0, 10.0).unwrap();
    (0..n)
        .map(|_| {
            let d = Vector3::new(
                unit.sample(&mut rng),
                unit.sample(&mut rng),
                unit.sample(&mut rng),
            )
            .normalize();
            let m = truth.distort(&(23_045.0 * d));
            [
                m.x + noise.sample(&mut rng),
                m.y + noise.sample(&mut rng),
                m.z + noise.sample(&mut rng),
            ]
        })
        .collect()
}

fn bench(c: &mut Criterion) {
    let mut group = c.benchmark_group("calib");
    for n in [1_000usize, 10_000, 100_000, 1_000_000] {
        let data = samples(n);
        group.throughput(Throughput::Elements(n as u64));
        if n >= 1_000_000 {
            group.sample_size(10);
        }
        group.bench_with_input(BenchmarkId::new("accumulate", n), &data, |b, data| {
            b.iter(|| {
                let mut s = QuadricScatter::new([-2600.0, 260.0, -3300.0], 23_000.0);
                for m in data {
                    s.accumulate(m, 1.0);
                }
                black_box(s.fit().unwrap())
            })
        });
        let mut scratch = vec![0.0; n];
        group.bench_with_input(BenchmarkId::new("full_pipeline", n), &data, |b, data| {
            b.iter(|| {
                let input = Input {
                    samples: data,
                    reference: Magnitudes::Constant(23_045.0),
                    sigma: Sigmas::Constant(10.0),
                };
                black_box(calibrate(&input, &Options::default(), &mut scratch).unwrap())
            })
        });
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
