//! Latency of one IGRF-14 evaluation at degree 13 (time interpolation of the coefficients,
//! geodetic → geocentric, Legendre recursion, synthesis, rotation to geodetic NED).
//! Target (issue 2): ≤ 3 µs per evaluation.
use std::hint::black_box;

use adsim_core::geomag::{Geodetic, igrf};
use criterion::{Criterion, criterion_group, criterion_main};

fn bench_igrf(c: &mut Criterion) {
    let inpe = Geodetic::new(-23.20845, -45.86138, 609.0);
    c.bench_function("igrf14_degree13_inpe_2011", |b| {
        b.iter(|| igrf(black_box(&inpe), black_box(2011.413698630)))
    });
    // Secular-variation branch and a high-latitude, high-altitude point.
    let leo = Geodetic::new(72.0, -40.0, 400e3);
    c.bench_function("igrf14_degree13_leo_2027", |b| {
        b.iter(|| igrf(black_box(&leo), black_box(2027.5)))
    });
}

criterion_group!(benches, bench_igrf);
criterion_main!(benches);
