//! The simulated world's truth: sensor calibrations, the local field anomaly, noise levels and
//! the GPS geometry.
//!
//! # Which calibration is true
//!
//! A simulator whose truth never changes can be tuned to: a solver that happens to return the
//! paper's numbers would look perfect. So the true calibration depends on the seed:
//!
//! - **Seed 0: the paper's values** ([`TruthSource::Paper`]): the magnetometer bias and scale
//!   factors of its Table 1, the accelerometer bias and scale factors of its Table 2 (DESIGN.md,
//!   "The paper's numbers"), non-orthogonality angles uniform within ±[`MAX_MISALIGNMENT_DEG`]
//!   (the paper found they "barely played a role" and gives no values).
//! - **Every other seed: drawn** ([`TruthSource::Drawn`]) from the sensors' datasheet-class
//!   spreads, independently per axis, each a Gaussian truncated at ±[`DRAW_TRUNCATION_SIGMAS`] σ
//!   (no draw is physically absurd):
//!
//!   | parameter | HMR2300 (nT) | IMU400 accelerometer (m/s²) |
//!   | --- | --- | --- |
//!   | bias | 0 ± 5 000 nT (50 mG) | 0 ± 0.05 g (0.490 m/s²) |
//!   | scale factor | 1 ± 0.01 | 1 ± 0.01 |
//!   | non-orthogonality ρ, φ, λ | 0 ± 0.01 rad (0.57°) | 0 ± 0.01 rad |
//!
//!   Sources and assumptions: the HMR2300 datasheet gives "accuracy < 0.5 % FS over ±1 gauss"
//!   for the sensor alone; the platform's soft iron adds to it, hence 1 %. Its own offset is
//!   small next to the platform's hard iron; the experiment's trailer showed up to 3 346 nT
//!   (Table 1), hence σ 5 000 nT. No non-orthogonality figure is in our sources: 0.01 rad is a
//!   class assumption for a 3-axis magnetoresistive module assembled from single-axis sensors.
//!   For the IMU400 accelerometer our sources carry no datasheet figures: 1 % scale factor and
//!   0.01 rad non-orthogonality are class assumptions for a MEMS IMU of its generation, bias
//!   σ 0.05 g covers the experiment's unit (36 mg on x, Table 2). These are the same 1σ values
//!   as the calibration solver's datasheet priors (`adsim_core::calib::prior`, being added on
//!   the calibration branch): one statement of the sensor class for both.
//!
//! Seeds are drawn from their own random stream: the anomaly, gyro bias, noise and motion of a
//! seed are the same whichever calibration is true, so `--truth paper` (the CLI's override)
//! reproduces a run made before the draw existed, sample for sample.
//!
//! Everything else (field anomaly, gyro bias, noise) is seeded for every seed, as before. The
//! run's `/truth/calibration` message and its `truth_calibration.json` attachment hold the whole
//! [`Truth`], including [`Truth::source`] and, for drawn runs, the spreads drawn from.

use core::f64::consts::PI;

use adsim_core::calib::prior;
use adsim_core::math::Vector3;
use rand::{Rng, SeedableRng, rngs::StdRng};
use rand_distr::{Distribution, Normal};

pub use crate::run::truth::{CalibrationSpread, DrawnFrom, Truth, TruthSensor, TruthSource};

/// 1 mG in nT.
pub const NT_PER_MG: f64 = 100.0;
/// Standard gravity, for the paper's accelerometer table in g.
pub const MPS2_PER_G: f64 = adsim_core::geomag::STANDARD_GRAVITY_MPS2;

/// Table 1 of the paper: magnetometer bias (mG) and scale factors, sensor axes.
pub const TABLE1_MAG_BIAS_MG: [f64; 3] = [-25.930_94, 2.617_24, -33.462_04];
/// Table 1 scale factors.
pub const TABLE1_MAG_SCALE: [f64; 3] = [1.000_47, 0.999_29, 1.0];
/// Table 2 of the paper: accelerometer bias (g).
pub const TABLE2_ACCEL_BIAS_G: [f64; 3] = [0.035_72, -0.020_01, -0.003_28];
/// Table 2 scale factors.
pub const TABLE2_ACCEL_SCALE: [f64; 3] = [1.0, 1.0, 1.0];
/// Largest non-orthogonality angle of the paper's truth (seed 0): the paper found them
/// unimportant and gives no values.
pub const MAX_MISALIGNMENT_DEG: f64 = 0.2;

/// Drawn truths are Gaussian, truncated at this many σ.
pub const DRAW_TRUNCATION_SIGMAS: f64 = 3.0;

/// HMR2300 on its platform (nT): the solver's prior ([`prior::HMR2300`]), so the truth is drawn
/// from the same class the calibration assumes; see the module docs for the sources.
pub const HMR2300_SPREAD: CalibrationSpread = CalibrationSpread {
    bias_std: prior::HMR2300.bias_std,
    scale_std: prior::HMR2300.scale_std,
    misalignment_std_rad: prior::HMR2300.misalignment_std_rad,
    truncated_at_sigmas: DRAW_TRUNCATION_SIGMAS,
};

/// IMU400 accelerometer (m/s²): the solver's prior ([`prior::IMU400_ACCEL`]).
pub const IMU400_ACCEL_SPREAD: CalibrationSpread = CalibrationSpread {
    bias_std: prior::IMU400_ACCEL.bias_std,
    scale_std: prior::IMU400_ACCEL.scale_std,
    misalignment_std_rad: prior::IMU400_ACCEL.misalignment_std_rad,
    truncated_at_sigmas: DRAW_TRUNCATION_SIGMAS,
};

/// HMR2300 noise per axis (nT): its < 70 µG resolution.
pub const MAG_NOISE_NT: f64 = 7.0;
/// IMU400-class accelerometer noise per axis (m/s²): 1 mg.
pub const ACCEL_NOISE_MPS2: f64 = 0.0098;
/// IMU400-class rate noise per axis (rad/s): 0.05 °/s.
pub const GYRO_NOISE_RPS: f64 = 0.05 * PI / 180.0;
/// GPS horizontal position σ per unit HDOP (m).
pub const GPS_UERE_M: f64 = 2.0;
/// Geoid height (EGM96) near INPE, São José dos Campos (m): GGA carries MSL altitude.
pub const GEOID_SEPARATION_M: f64 = -5.5;

impl Truth {
    /// The truth of a seed: the paper's calibration for seed 0, a drawn one for every other
    /// ([`TruthSource::for_seed`]).
    pub fn seeded(seed: u64) -> Truth {
        Truth::with_source(seed, TruthSource::for_seed(seed))
    }

    /// The truth of a seed with the calibration from `source`.
    pub fn with_source(seed: u64, source: TruthSource) -> Truth {
        let paper = Truth::paper(seed);
        match source {
            TruthSource::Paper => paper,
            TruthSource::Drawn => paper.with_drawn_calibration(seed),
        }
    }

    /// Replaces both calibrations by draws from their spreads (own random stream).
    fn with_drawn_calibration(mut self, seed: u64) -> Truth {
        let mut rng = StdRng::seed_from_u64(seed ^ 0x0064_7261_776e);
        self.magnetometer = draw_sensor("nT", HMR2300_SPREAD, &mut rng);
        self.accelerometer = draw_sensor("m/s2", IMU400_ACCEL_SPREAD, &mut rng);
        self.source = TruthSource::Drawn;
        self.drawn_from = Some(DrawnFrom {
            magnetometer: HMR2300_SPREAD,
            accelerometer: IMU400_ACCEL_SPREAD,
        });
        self
    }

    /// The paper's calibration with seeded non-orthogonality, gyro bias and field anomaly
    /// (what every seed had before the draw; the default of seed 0).
    pub fn paper(seed: u64) -> Truth {
        let mut rng = StdRng::seed_from_u64(seed ^ 0x0074_7275_7468);
        let max = MAX_MISALIGNMENT_DEG.to_radians();
        let mut angles = || [0; 3].map(|_| rng.random_range(-max..max));
        let mag_angles = angles();
        let accel_angles = angles();
        // Anomaly: a random direction, 100–300 nT in all (constant part plus a ±30 nT ripple).
        let magnitude = rng.random_range(100.0..270.0);
        let z: f64 = rng.random_range(-1.0..1.0);
        let az = rng.random_range(0.0..2.0 * PI);
        let r = (1.0 - z * z).sqrt();
        let anomaly = [r * az.cos(), r * az.sin(), z].map(|c| c * magnitude);
        let gyro = Normal::new(0.0, 0.3_f64.to_radians())
            .map_or([0.0; 3], |n| [0; 3].map(|_| n.sample(&mut rng)));
        Truth {
            magnetometer: TruthSensor {
                unit: "nT".into(),
                bias: TABLE1_MAG_BIAS_MG.map(|b| b * NT_PER_MG),
                scale: TABLE1_MAG_SCALE,
                misalignment_rad: mag_angles,
            },
            accelerometer: TruthSensor {
                unit: "m/s2".into(),
                bias: TABLE2_ACCEL_BIAS_G.map(|b| b * MPS2_PER_G),
                scale: TABLE2_ACCEL_SCALE,
                misalignment_rad: accel_angles,
            },
            gyro_bias_rps: gyro,
            field_anomaly_ned_nt: anomaly,
            field_anomaly_ripple_nt: 30.0,
            mag_noise_nt: MAG_NOISE_NT,
            accel_noise_mps2: ACCEL_NOISE_MPS2,
            gyro_noise_rps: GYRO_NOISE_RPS,
            source: TruthSource::Paper,
            drawn_from: None,
        }
    }

    /// The anomaly at a position `north_m`, `east_m` from the start (nT, NED).
    pub fn anomaly_ned_nt(&self, north_m: f64, east_m: f64) -> Vector3<f64> {
        let a = self.field_anomaly_ripple_nt;
        Vector3::from(self.field_anomaly_ned_nt)
            + Vector3::new(
                a * (2.0 * PI * north_m / 140.0).sin(),
                a * (2.0 * PI * east_m / 95.0).cos(),
                a * (2.0 * PI * (north_m + east_m) / 210.0).sin(),
            )
    }
}

/// A zero-mean Gaussian of σ `std`, truncated at ±`sigmas` σ (resampled).
fn truncated_normal(std: f64, sigmas: f64, rng: &mut StdRng) -> f64 {
    let Ok(n) = Normal::new(0.0, std) else {
        return 0.0;
    };
    let limit = sigmas * std;
    // P(|z| > 3) = 0.27 %: 64 tries practically never run out; clamp if they do.
    for _ in 0..64 {
        let x: f64 = n.sample(rng);
        if x.abs() <= limit {
            return x;
        }
    }
    0.0
}

fn draw_sensor(unit: &str, spread: CalibrationSpread, rng: &mut StdRng) -> TruthSensor {
    let k = spread.truncated_at_sigmas;
    let bias = [0; 3].map(|_| truncated_normal(spread.bias_std, k, rng));
    let scale = [0; 3].map(|_| 1.0 + truncated_normal(spread.scale_std, k, rng));
    let misalignment_rad = [0; 3].map(|_| truncated_normal(spread.misalignment_std_rad, k, rng));
    TruthSensor {
        unit: unit.into(),
        bias,
        scale,
        misalignment_rad,
    }
}

/// The GPS geometry over a run: PDOP per second, with seeded windows of PDOP ≥ 5 (trees,
/// buildings at the gates).
#[derive(Clone, Debug)]
pub struct DopSchedule {
    windows_s: Vec<(f64, f64)>,
    phase: f64,
}

impl DopSchedule {
    /// Windows of bad geometry within `duration_s`.
    pub fn seeded(seed: u64, duration_s: f64, windows: usize) -> DopSchedule {
        let mut rng = StdRng::seed_from_u64(seed ^ 0x0070_646f_7000);
        let mut windows_s = Vec::new();
        for k in 0..windows {
            // Spread over the run, away from the first 20 s (the first fix is good).
            let span = (duration_s - 20.0).max(1.0) / windows as f64;
            let start = 20.0 + span * k as f64 + rng.random_range(0.0..span * 0.6);
            windows_s.push((start, start + rng.random_range(8.0..20.0)));
        }
        DopSchedule {
            windows_s,
            phase: rng.random_range(0.0..2.0 * PI),
        }
    }

    /// (PDOP, HDOP, VDOP, satellites) at `t_s`.
    pub fn at(&self, t_s: f64) -> (f64, f64, f64, u8) {
        let bad = self.windows_s.iter().any(|&(a, b)| t_s >= a && t_s < b);
        let pdop = if bad {
            6.0 + 1.5 * (t_s * 0.7 + self.phase).sin()
        } else {
            2.3 + 0.5 * (t_s / 90.0 + self.phase).sin()
        };
        let hdop = pdop * 0.55;
        let vdop = (pdop * pdop - hdop * hdop).sqrt();
        let sats = if bad {
            4
        } else {
            7 + ((t_s / 120.0 + self.phase).sin() * 1.5).round() as i32
        };
        (pdop, hdop, vdop, sats.clamp(4, 12) as u8)
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::expect_used)]
    use super::*;

    #[test]
    fn seed_0_is_the_papers_calibration() {
        let t = Truth::seeded(0);
        assert_eq!(t.source, TruthSource::Paper);
        assert_eq!(
            t.magnetometer.bias,
            TABLE1_MAG_BIAS_MG.map(|b| b * NT_PER_MG)
        );
        assert_eq!(t.magnetometer.scale, TABLE1_MAG_SCALE);
        assert_eq!(
            t.accelerometer.bias,
            TABLE2_ACCEL_BIAS_G.map(|b| b * MPS2_PER_G)
        );
        assert_eq!(t.accelerometer.scale, TABLE2_ACCEL_SCALE);
        assert!(t.drawn_from.is_none());
    }

    #[test]
    fn other_seeds_draw_within_the_truncated_spreads_and_differ() {
        let mut seen = std::collections::BTreeSet::new();
        let (mut sum_sq_bias, mut sum_sq_scale, mut sum_sq_angle, mut n) = (0.0, 0.0, 0.0, 0.0);
        for seed in 1..=400 {
            let t = Truth::seeded(seed);
            assert_eq!(t.source, TruthSource::Drawn);
            assert!(t.drawn_from.is_some());
            for (s, spread) in [
                (&t.magnetometer, HMR2300_SPREAD),
                (&t.accelerometer, IMU400_ACCEL_SPREAD),
            ] {
                let k = spread.truncated_at_sigmas;
                for i in 0..3 {
                    let zb = s.bias[i] / spread.bias_std;
                    let zs = (s.scale[i] - 1.0) / spread.scale_std;
                    let za = s.misalignment_rad[i] / spread.misalignment_std_rad;
                    assert!(zb.abs() <= k && zs.abs() <= k && za.abs() <= k);
                    sum_sq_bias += zb * zb;
                    sum_sq_scale += zs * zs;
                    sum_sq_angle += za * za;
                    n += 1.0;
                }
            }
            seen.insert(t.magnetometer.bias[0].to_bits());
            // Only the calibration is drawn: anomaly and gyro bias are the seed's, as before.
            let paper = Truth::with_source(seed, TruthSource::Paper);
            assert_eq!(paper.field_anomaly_ned_nt, t.field_anomaly_ned_nt);
            assert_eq!(paper.gyro_bias_rps, t.gyro_bias_rps);
        }
        assert_eq!(seen.len(), 400);
        // Unit variance (less the 3σ truncation, 0.973): 2400 draws each give ±6 %.
        for v in [sum_sq_bias / n, sum_sq_scale / n, sum_sq_angle / n] {
            assert!((0.85..1.1).contains(&v), "normalised variance {v}");
        }
    }

    #[test]
    fn truth_json_round_trips_and_old_files_read_as_the_paper() {
        let t = Truth::seeded(7);
        let v = serde_json::to_value(&t).unwrap();
        assert_eq!(v["source"], "drawn");
        assert!(v["drawn_from"]["magnetometer"]["bias_std"].is_number());
        let back: Truth = serde_json::from_value(v).unwrap();
        assert_eq!(back, t);
        // A truth attachment written before `source` existed (data/sample-street.mcap).
        let mut old = serde_json::to_value(Truth::paper(1)).unwrap();
        let obj = old.as_object_mut().unwrap();
        obj.remove("source");
        obj.remove("drawn_from");
        let back: Truth = serde_json::from_value(old).unwrap();
        assert_eq!(back, Truth::paper(1));
    }
}
