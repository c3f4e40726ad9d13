//! Latency per call of the attitude solvers on the paper's problem (magnetometer + accelerometer,
//! weights 0.625 / 0.375). Target: QUEST with two observations ≤ 150 ns.
//!
//! `cargo bench --bench quest -- --warm-up-time 1 --measurement-time 3`
//!
//! Instruction counts (deterministic, unlike wall time on a shared machine): with
//! `ADSIM_CALLGRIND=pair|batch|general:N` the binary skips criterion and solves N epochs of
//! 1024 distinct random problems in one `measured` call, which callgrind counts alone:
//!
//! ```text
//! ADSIM_CALLGRIND=pair:100000 valgrind --tool=callgrind --toggle-collect='*measured*' \
//!     --callgrind-out-file=/tmp/cg.out target/release/deps/quest-HASH
//! callgrind_annotate /tmp/cg.out | head   # total / N = instructions per solve
//! ```
#![allow(clippy::unwrap_used)]

use adsim_core::attitude::{
    AttitudeError, AttitudeSolution, Euler, Observation, attitude_matrix, q_method,
    quaternion_from_euler, quest, quest_batch, quest_general, quest_pair, two_observation,
};
use adsim_core::math::Vector3;
use criterion::{Criterion, criterion_group};
use std::hint::black_box;

#[path = "common/quest_problems.rs"]
mod problems;
use problems::{many_problems, problem};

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

/// The counted work of `ADSIM_CALLGRIND` (see the module documentation).
#[inline(never)]
fn measured(
    what: &str,
    epochs: &[[Observation; 2]],
    out: &mut [Result<AttitudeSolution, AttitudeError>],
) -> f64 {
    match what {
        "batch" => {
            quest_batch(epochs, out);
        }
        "pair" => {
            for (o, e) in out.iter_mut().zip(epochs) {
                *o = quest_pair(black_box(e));
            }
        }
        "general" => {
            for (o, e) in out.iter_mut().zip(epochs) {
                *o = quest_general(black_box(e));
            }
        }
        _ => panic!("ADSIM_CALLGRIND: pair, batch or general"),
    }
    out.iter().map(|r| r.map_or(0.0, |s| s.lambda_max)).sum()
}

fn callgrind_mode(spec: &str) {
    let (what, n) = spec.split_once(':').unwrap_or((spec, "100000"));
    let n: usize = n.parse().unwrap();
    let base = many_problems();
    let epochs: Vec<[Observation; 2]> = (0..n).map(|i| base[i % base.len()]).collect();
    let mut out = vec![Err(AttitudeError::NoConvergence); n];
    let sum = measured(what, black_box(&epochs), &mut out);
    println!("{what}: {n} epochs, Σλ = {sum}");
}

criterion_group!(benches, bench);

fn main() {
    if let Ok(spec) = std::env::var("ADSIM_CALLGRIND") {
        callgrind_mode(&spec);
        return;
    }
    benches();
    Criterion::default().configure_from_args().final_summary();
}
