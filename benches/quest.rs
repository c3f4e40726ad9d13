//! Latency per call of the attitude solvers on the paper's problem (magnetometer + accelerometer,
//! weights 0.625 / 0.375). Target: QUEST with two observations ≤ 150 ns.
//!
//! `cargo bench --bench quest -- --warm-up-time 1 --measurement-time 3`
#![allow(clippy::unwrap_used)]

use adsim_core::attitude::{
    Euler, Observation, attitude_matrix, q_method, quaternion_from_euler, quest, two_observation,
};
use adsim_core::math::Vector3;
use criterion::{Criterion, criterion_group, criterion_main};
use std::hint::black_box;

fn problem() -> [Observation; 2] {
    let truth = quaternion_from_euler(&Euler::from_degrees(-3.0, 2.0, 137.0));
    let a = attitude_matrix(&truth);
    let mag_ned = Vector3::new(17_294.0, -6_295.0, -13_869.0);
    let f_ned = Vector3::new(0.0, 0.0, -9.806_65);
    // Readings with a little error, so the solvers do real work.
    let mag = a * mag_ned + Vector3::new(310.0, -120.0, 45.0);
    let acc = a * f_ned + Vector3::new(0.02, -0.05, 0.01);
    [
        Observation::new(mag, mag_ned, 0.625, 500.0 / 23_000.0),
        Observation::new(acc, f_ned, 0.375, 0.01),
    ]
}

fn four_observations() -> [Observation; 4] {
    let [m, f] = problem();
    let sun = Vector3::new(0.3, 0.8, -0.5);
    let star = Vector3::new(-0.6, 0.1, 0.79);
    let a = attitude_matrix(&quaternion_from_euler(&Euler::from_degrees(
        -3.0, 2.0, 137.0,
    )));
    [
        m,
        f,
        Observation::new(a * sun, sun, 0.2, 0.01),
        Observation::new(a * star, star, 0.1, 0.01),
    ]
}

fn bench(c: &mut Criterion) {
    let two = problem();
    let four = four_observations();
    c.bench_function("quest/2 observations", |b| {
        b.iter(|| quest(black_box(&two)).unwrap())
    });
    c.bench_function("quest/4 observations", |b| {
        b.iter(|| quest(black_box(&four)).unwrap())
    });
    c.bench_function("q_method/2 observations", |b| {
        b.iter(|| q_method(black_box(&two)).unwrap())
    });
    c.bench_function("two_observation", |b| {
        b.iter(|| two_observation(black_box(&two)).unwrap())
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
