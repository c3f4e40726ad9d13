//! Latency of one WGS-84 normal-gravity evaluation (Somigliana + second-order height term).
use std::hint::black_box;

use adsim_core::geomag::normal_gravity_mps2;
use criterion::{Criterion, criterion_group, criterion_main};

fn bench_gravity(c: &mut Criterion) {
    c.bench_function("normal_gravity_inpe", |b| {
        b.iter(|| normal_gravity_mps2(black_box(-23.20845), black_box(609.0)))
    });
}

criterion_group!(benches, bench_gravity);
criterion_main!(benches);
