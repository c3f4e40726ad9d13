//! The attitude CSV's numbers: `engine::fixed::push_fixed` (what `adsim attitude -o run.csv`
//! prints with) against std's `{:.5}` / `{:.9}`, which print the same text, on values of the
//! CSV's kind (angles in degrees, their σ, quaternion components, gyro biases).
//!
//! `cargo bench --bench csv_numbers -- --warm-up-time 1 --measurement-time 3`
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::hint::black_box;
use std::io::Write;

use adsim_io::engine::fixed::push_fixed;
use criterion::{Criterion, criterion_group, criterion_main};

/// 1000 values like a CSV row's: angles (±180°), σ (10⁻³…10°), unit-quaternion components,
/// rates (10⁻⁵ rad/s).
fn values() -> Vec<(f64, usize)> {
    (0..1000u32)
        .map(|i| {
            let u = f64::from(i.wrapping_mul(2_654_435_761) % 1_000_003) / 1_000_003.0;
            match i % 4 {
                0 => (360.0 * u - 180.0, 5),
                1 => (10f64.powf(4.0 * u - 3.0), 5),
                2 => (2.0 * u - 1.0, 9),
                _ => ((u - 0.5) * 2e-5, 9),
            }
        })
        .collect()
}

fn bench(c: &mut Criterion) {
    let v = values();
    let mut out = Vec::with_capacity(32 * v.len());
    // The two print the same bytes (the unit tests check it over every magnitude).
    for &(x, d) in &v {
        push_fixed(&mut out, x, d);
        out.push(b',');
    }
    let ours = std::mem::take(&mut out);
    for &(x, d) in &v {
        write!(out, "{x:.d$},").unwrap();
    }
    assert_eq!(ours, out);
    let mut g = c.benchmark_group("csv numbers (1000 values)");
    g.bench_function("push_fixed", |b| {
        b.iter(|| {
            out.clear();
            for &(x, d) in black_box(&v) {
                push_fixed(&mut out, x, d);
            }
            black_box(out.len())
        });
    });
    g.bench_function("std {:.N}", |b| {
        b.iter(|| {
            out.clear();
            for &(x, d) in black_box(&v) {
                write!(out, "{x:.d$}").unwrap();
            }
            black_box(out.len())
        });
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
