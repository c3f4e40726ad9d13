//! Calibration throughput: the constant-memory linear step (accumulate the 10×10 scatter per
//! sample) and the full pipeline (linear + robust ML refinement + covariance + observability)
//! at N = 10³ … 10⁶. Target: full pipeline for 10⁶ samples ≤ 0.3 s.
//!
//! `cargo bench --bench calib -- --warm-up-time 1 --measurement-time 3`
//!
//! Instruction counts (deterministic, unlike wall time on a shared machine): with
//! `ADSIM_CALLGRIND=full|accumulate:N` the binary skips criterion and runs one calibration of
//! N samples in one `measured` call, which callgrind counts alone:
//!
//! ```text
//! ADSIM_CALLGRIND=full:1000000 valgrind --tool=callgrind --toggle-collect='*measured*' \
//!     --callgrind-out-file=/tmp/cg.out target/release/deps/calib-HASH
//! callgrind_annotate /tmp/cg.out | head
//! ```
#![allow(clippy::unwrap_used, clippy::expect_used)]

use adsim_core::calib::ellipsoid::QuadricScatter;
use adsim_core::calib::{Input, Magnitudes, Options, Sigmas, calibrate};
use criterion::{BenchmarkId, Criterion, Throughput, criterion_group};
use std::hint::black_box;

#[path = "common/calib_samples.rs"]
mod calib_samples;
use calib_samples::samples;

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

/// The counted work of `ADSIM_CALLGRIND` (see the module documentation).
#[inline(never)]
fn measured(what: &str, data: &[[f64; 3]], scratch: &mut [f64]) -> f64 {
    match what {
        "accumulate" => {
            let mut s = QuadricScatter::new([-2600.0, 260.0, -3300.0], 23_000.0);
            for m in data {
                s.accumulate(m, 1.0);
            }
            s.fit().unwrap().coefficients[1]
        }
        "full" => {
            let input = Input {
                samples: data,
                reference: Magnitudes::Constant(23_045.0),
                sigma: Sigmas::Constant(10.0),
            };
            let cal = calibrate(&input, &Options::default(), scratch).unwrap();
            println!(
                "bias {:?}, iterations {}, model {:?}",
                cal.params.bias, cal.iterations, cal.model
            );
            cal.params.bias.x
        }
        _ => panic!("ADSIM_CALLGRIND: full or accumulate"),
    }
}

criterion_group!(benches, bench);

fn main() {
    if let Ok(spec) = std::env::var("ADSIM_CALLGRIND") {
        let (what, n) = spec.split_once(':').unwrap_or((spec.as_str(), "1000000"));
        let n: usize = n.parse().unwrap();
        let data = samples(n);
        let mut scratch = vec![0.0; n];
        let x = measured(what, black_box(&data), &mut scratch);
        println!("{what}: {n} samples, {x}");
        return;
    }
    benches();
    Criterion::default().configure_from_args().final_summary();
}
