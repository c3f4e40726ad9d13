//! The QUEST problems of `benches/quest.rs` and `crates/adsim-core/examples/quest_ir.rs` (one
//! generator, so the example's instruction counts are the bench's): each includes this file
//! with `#[path]`.

use adsim_core::attitude::{Euler, Observation, attitude_matrix, quaternion_from_euler};
use adsim_core::math::Vector3;

/// The paper's problem at one attitude.
pub fn problem() -> [Observation; 2] {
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

/// 1024 magnetometer + accelerometer problems at random attitudes (a fixed LCG, no rand in the
/// measured part), with the paper's noise and weights.
pub fn many_problems() -> Vec<[Observation; 2]> {
    let mut state = 0x2545_f491_4f6c_dd1d_u64;
    let mut uniform = || {
        state = state
            .wrapping_mul(6_364_136_223_846_793_005)
            .wrapping_add(1_442_695_040_888_963_407);
        (state >> 11) as f64 / (1u64 << 53) as f64
    };
    let mag_ned = Vector3::new(17_294.0, -6_295.0, -13_869.0);
    let f_ned = Vector3::new(0.0, 0.0, -9.806_65);
    (0..1024)
        .map(|_| {
            let e = Euler::from_degrees(
                360.0 * uniform() - 180.0,
                170.0 * uniform() - 85.0,
                360.0 * uniform(),
            );
            let a = attitude_matrix(&quaternion_from_euler(&e));
            let mut noise =
                |s: f64| Vector3::new(uniform() - 0.5, uniform() - 0.5, uniform() - 0.5) * s;
            let mag = a * mag_ned + noise(800.0);
            let acc = a * f_ned + noise(0.05);
            [
                Observation::new(mag, mag_ned, 0.625, 500.0 / 23_000.0),
                Observation::new(acc, f_ned, 0.375, 0.01),
            ]
        })
        .collect()
}
