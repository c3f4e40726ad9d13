//! A driver for instruction counts of QUEST (wall times on a shared machine are noisy), built
//! with adsim-core alone (a minute, against several for the workspace's bench):
//!
//! ```text
//! cargo build --release -p adsim-core --example quest_ir
//! valgrind --tool=callgrind --toggle-collect='*measured*' target/release/examples/quest_ir pair 100000
//! ```
//!
//! `pair`, `batch` and `general` solve N epochs of `benches/quest.rs`'s 1024 random problems
//! (the same generator) in one `measured` call, as its `ADSIM_CALLGRIND` mode does (total / N
//! = instructions per solve); `full` runs `quest_full` on them with the pipeline's kind of
//! covariances (plus one `quest_pair` per epoch to store a result: subtract `pair`'s count);
//! `single` solves the bench's one problem N times through
//! [`quest`]. `time WHAT N` repeats it 15 times and prints the fastest run's nanoseconds per
//! solve (for A/B runs of two builds interleaved on a shared machine; the criterion bench is
//! the reference).
#![allow(clippy::unwrap_used)]

use adsim_core::attitude::{
    AttitudeError, AttitudeSolution, FullObservation, Observation, quest, quest_batch, quest_full,
    quest_general, quest_pair,
};
use adsim_core::math::Matrix3;
use std::hint::black_box;

#[path = "../../../benches/common/quest_problems.rs"]
mod problems;
use problems::{many_problems, problem};

/// The counted work.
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
        "full" => {
            // The pipeline's calibrated observations: a calibration's anisotropic covariance on
            // the body vector, the reference σ per axis.
            let cov =
                |s: f64| Matrix3::new(1.0, 0.2, -0.1, 0.2, 0.8, 0.05, -0.1, 0.05, 1.3) * (s * s);
            for (o, e) in out.iter_mut().zip(epochs) {
                let e = black_box(e);
                let full = [
                    FullObservation {
                        body: e[0].body,
                        body_cov: cov(300.0),
                        reference: e[0].reference,
                        reference_cov: Matrix3::identity() * (92.9 * 92.9),
                        weight: e[0].weight,
                    },
                    FullObservation {
                        body: e[1].body,
                        body_cov: cov(0.05),
                        reference: e[1].reference,
                        reference_cov: Matrix3::identity() * (0.098 * 0.098),
                        weight: e[1].weight,
                    },
                ];
                *o = quest_full(&full).map(|s| {
                    let mut q = quest_pair(e).unwrap();
                    q.lambda_max = s.covariance_rad2[(0, 0)] + s.loss;
                    q
                });
            }
        }
        "single" => {
            let obs = problem();
            for o in out.iter_mut() {
                *o = quest(black_box(&obs));
            }
        }
        _ => panic!("quest_ir: pair, batch, general or single"),
    }
    out.iter().map(|r| r.map_or(0.0, |s| s.lambda_max)).sum()
}

fn main() {
    let mut args = std::env::args().skip(1);
    let mut what = args.next().unwrap_or_else(|| "pair".into());
    let timed = what == "time";
    if timed {
        what = args.next().unwrap_or_else(|| "pair".into());
    }
    let n: usize = args.next().map_or(100_000, |s| s.parse().unwrap());
    let base = many_problems();
    let epochs: Vec<[Observation; 2]> = (0..n).map(|i| base[i % base.len()]).collect();
    let mut out = vec![Err(AttitudeError::NoConvergence); n];
    if timed {
        let best = (0..15)
            .map(|_| {
                let t = std::time::Instant::now();
                black_box(measured(&what, black_box(&epochs), &mut out));
                t.elapsed().as_secs_f64()
            })
            .fold(f64::INFINITY, f64::min);
        println!(
            "{what}: {:.1} ns per solve (fastest of 15 runs of {n})",
            best * 1e9 / n as f64
        );
        return;
    }
    let sum = measured(&what, black_box(&epochs), &mut out);
    println!("{what}: {n} epochs, Σλ = {sum}");
}
