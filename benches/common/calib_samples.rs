//! The calibration samples of `benches/calib.rs` and `crates/adsim-core/examples/calib_ir.rs`
//! (one generator, so the example's instruction counts are the bench's): each includes this
//! file with `#[path]`.

use adsim_core::calib::CalibrationParams;
use adsim_core::math::Vector3;
use rand::SeedableRng;
use rand::rngs::StdRng;
use rand_distr::{Distribution, Normal};

/// N magnetometer samples over the sphere through the paper's distortion, 10 nT of noise.
pub fn samples(n: usize) -> Vec<[f64; 3]> {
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
