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
//! seed are the same whichever calibration is true.
//!
//! Everything else (field anomaly, gyro bias, noise) is seeded for every seed. The run's
//! `/truth/calibration` message and its `truth_calibration.json` attachment hold the whole
//! [`Truth`], including [`Truth::source`] and, for drawn runs, the spreads drawn from.
//!
//! # The local field anomaly
//!
//! The real field at a site differs from IGRF (crustal fields the model's degree 13 omits,
//! external fields, buildings). The attitude and the run calibration take that difference as
//! one shared error of the reference field with the documented site distribution: per NED axis
//! the 68.3 % half-widths of IGRF's residuals against ground observatories,
//! [`adsim_core::geomag::IGRF_GROUND_RESIDUAL_68_NT`] (87, 73, 114 nT; Beggan et al. 2022),
//! whose rms over the axes is the attitude's σ, `IGRF_LOCAL_SIGMA_NT`. The simulator's world is
//! drawn from that same distribution, for every seed, so a run's reference error is a draw of
//! what the estimator assumes and its NEES can be judged against 3:
//!
//! - **At any point, the anomaly is Gaussian-like with σ = [`IGRF_GROUND_RESIDUAL_68_NT`] per
//!   axis.** It is the sum of a constant vector ([`Truth::field_anomaly_ned_nt`]) and a ripple
//!   along the path ([`Truth::anomaly_ned_nt`]: ±[`RIPPLE_NT`] on each axis, wavelengths of
//!   95–210 m, a phase per axis drawn uniformly per seed).
//! - **The ripple is part of the site's σ, not added to it.** An observatory's residual is
//!   the field at one point, every wavelength of the crustal field included, so the documented
//!   σ already holds the part that changes along a road. A random-phase sinusoid of amplitude
//!   `a` has variance a²/2 (450 nT²) at any fixed point, so the constant part is drawn per axis
//!   from N(0, σ² − a²/2): constant plus ripple has variance σ² at every point the vehicle
//!   passes, and the attitude's one shared σ covers each epoch's reference error without
//!   counting the ripple twice. What the shared model does not describe is that the ripple
//!   decorrelates over ~100 m; it treats the whole error as common to all epochs, which is
//!   the conservative side for anything averaged along a path. On a table (which does not
//!   move) the ripple is one more constant: its phase makes it a zero-mean draw as well.
//! - **Gaussian, not heavy-tailed.** Observatory residuals are heavy-tailed (standard
//!   deviations 144, 136 and 293 nT, from a few anomalous sites next to strong crustal
//!   sources). The estimator assumes the typical site and says so (`--reference-sigma-nt` for
//!   a site near steel or buildings); a simulated world drawn from the tails would be a site
//!   outside the model by design and measure the documentation, not the estimator. So the
//!   draw is an untruncated Gaussian of the 68.3 % half-widths.
//! - Runs made before this draw (data/sample-street.mcap) had a uniform 100–270 nT magnitude in
//!   a uniform direction (110.5 nT per axis rms, never below 100 nT) and the ripple's phases
//!   (0, π/2, 0); their truth records keep it ([`Truth::field_anomaly_ripple_phase_rad`] reads
//!   as those phases when absent). The three draws that placed that anomaly are still taken
//!   from the seed's main stream, so every other part of a seed's truth (non-orthogonality,
//!   gyro bias) is what it was; the anomaly comes from a stream of its own.

use core::f64::consts::PI;

use adsim_core::calib::prior;
use adsim_core::geomag::IGRF_GROUND_RESIDUAL_68_NT;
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

/// Amplitude of the anomaly's ripple along the path, per axis (nT): the part of the site's
/// anomaly that changes over ~100 m (see the module docs; it is inside the site's σ).
pub const RIPPLE_NT: f64 = 30.0;

/// Wavelengths of the ripple on the N, E and D axes (m), along north, east and north + east.
pub const RIPPLE_WAVELENGTH_M: [f64; 3] = [140.0, 95.0, 210.0];

/// σ per NED axis of the anomaly's constant part (nT): the site's σ
/// ([`IGRF_GROUND_RESIDUAL_68_NT`]) less the ripple's variance at a point, a²/2, so that
/// constant plus ripple has the site's σ (84.4, 69.9, 112.0 nT).
pub fn anomaly_constant_sigma_nt() -> [f64; 3] {
    let ripple_var = RIPPLE_NT * RIPPLE_NT / 2.0;
    IGRF_GROUND_RESIDUAL_68_NT.map(|s| (s * s - ripple_var).max(0.0).sqrt())
}

/// The anomaly of a seed from its own stream: the constant part per axis from N(0,
/// [`anomaly_constant_sigma_nt`]) and the ripple's phases uniform in [0, 2π).
fn draw_anomaly(seed: u64) -> ([f64; 3], [f64; 3]) {
    let mut rng = StdRng::seed_from_u64(seed ^ 0x0061_6e6f_6d61_6c79);
    let sigma = anomaly_constant_sigma_nt();
    let constant = sigma.map(|s| Normal::new(0.0, s).map_or(0.0, |n| n.sample(&mut rng)));
    let phase = [0; 3].map(|_| rng.random_range(0.0..2.0 * PI));
    (constant, phase)
}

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
        // The three draws that placed the anomaly before it came from the site distribution
        // (a uniform magnitude, z and azimuth): still taken, so the gyro bias after them is
        // every seed's as before (module docs).
        for range in [100.0..270.0, -1.0..1.0, 0.0..2.0 * PI] {
            let _: f64 = rng.random_range(range);
        }
        let (anomaly, ripple_phase) = draw_anomaly(seed);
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
            field_anomaly_ripple_nt: RIPPLE_NT,
            field_anomaly_ripple_phase_rad: ripple_phase,
            field_anomaly_site_sigma_nt: Some(IGRF_GROUND_RESIDUAL_68_NT),
            mag_noise_nt: MAG_NOISE_NT,
            accel_noise_mps2: ACCEL_NOISE_MPS2,
            gyro_noise_rps: GYRO_NOISE_RPS,
            source: TruthSource::Paper,
            drawn_from: None,
        }
    }

    /// The anomaly at a position `north_m`, `east_m` from the start (nT, NED): the constant
    /// part plus the ripple ([`Truth::field_anomaly_ripple_phase_rad`]).
    pub fn anomaly_ned_nt(&self, north_m: f64, east_m: f64) -> Vector3<f64> {
        let a = self.field_anomaly_ripple_nt;
        let [pn, pe, pd] = self.field_anomaly_ripple_phase_rad;
        let [ln, le, ld] = RIPPLE_WAVELENGTH_M;
        Vector3::from(self.field_anomaly_ned_nt)
            + Vector3::new(
                a * (2.0 * PI * north_m / ln + pn).sin(),
                a * (2.0 * PI * east_m / le + pe).sin(),
                a * (2.0 * PI * (north_m + east_m) / ld + pd).sin(),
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
        // A truth attachment written before `source` and the anomaly's phases and site σ
        // existed (data/sample-street.mcap): the paper, with the ripple it had.
        let mut old = serde_json::to_value(Truth::paper(1)).unwrap();
        let obj = old.as_object_mut().unwrap();
        for key in [
            "source",
            "drawn_from",
            "field_anomaly_ripple_phase_rad",
            "field_anomaly_site_sigma_nt",
        ] {
            assert!(obj.remove(key).is_some() || key == "drawn_from", "{key}");
        }
        let back: Truth = serde_json::from_value(old).unwrap();
        let mut expected = Truth::paper(1);
        expected.field_anomaly_ripple_phase_rad = [0.0, PI / 2.0, 0.0];
        expected.field_anomaly_site_sigma_nt = None;
        assert_eq!(back, expected);
    }

    /// The ripple of a run written before the phases were drawn: sin, cos, sin.
    #[test]
    fn old_truths_keep_the_ripple_they_had() {
        let mut t = Truth::paper(1);
        t.field_anomaly_ripple_phase_rad = [0.0, PI / 2.0, 0.0];
        let c = Vector3::from(t.field_anomaly_ned_nt);
        for (n, e) in [(0.0, 0.0), (37.0, -12.5), (-260.0, 410.0)] {
            let old = c + Vector3::new(
                30.0 * (2.0 * PI * n / 140.0).sin(),
                30.0 * (2.0 * PI * e / 95.0).cos(),
                30.0 * (2.0 * PI * (n + e) / 210.0).sin(),
            );
            assert!((t.anomaly_ned_nt(n, e) - old).norm() < 1e-9, "{n} {e}");
        }
    }

    /// Over seeds, the anomaly at a point (constant plus ripple) has the documented site σ
    /// per axis, IGRF's 68.3 % half-widths against ground observatories: mean 0, variance σ²,
    /// and 68.3 % of the draws within ±σ. The old world (a uniform 100–270 nT magnitude in a
    /// uniform direction, plus the fixed-phase ripple) fails it: 110.5 nT rms on every axis,
    /// 114.5 nT on east at the start.
    #[test]
    fn the_anomaly_at_any_point_is_drawn_from_the_documented_site_distribution() {
        const SEEDS: u64 = 40000;
        let sigma = IGRF_GROUND_RESIDUAL_68_NT;
        for (n, e) in [(0.0, 0.0), (120.0, -35.0), (-310.0, 480.0)] {
            let (mut sum, mut sum_sq, mut within) = ([0.0; 3], [0.0; 3], [0.0; 3]);
            for seed in 0..SEEDS {
                let t = Truth::seeded(seed);
                assert_eq!(t.field_anomaly_site_sigma_nt, Some(sigma));
                let a = t.anomaly_ned_nt(n, e);
                for i in 0..3 {
                    sum[i] += a[i];
                    sum_sq[i] += a[i] * a[i];
                    within[i] += f64::from(u8::from(a[i].abs() <= sigma[i]));
                }
            }
            let m = SEEDS as f64;
            for i in 0..3 {
                let mean = sum[i] / m;
                let std = (sum_sq[i] / m - mean * mean).sqrt();
                let frac = within[i] / m;
                // the mean's σ is σ/√m (0.5 %σ), the standard deviation's about √(1/2m)
                // (0.35 %), the fraction's √(0.683·0.317/m) (0.23 %): bands of 5σ or more
                assert!(
                    mean.abs() < 0.025 * sigma[i],
                    "axis {i} at {n},{e}: mean {mean}"
                );
                assert!(
                    (std / sigma[i] - 1.0).abs() < 0.02,
                    "axis {i} at {n},{e}: σ {std} against {}",
                    sigma[i]
                );
                assert!((frac - 0.683).abs() < 0.012, "axis {i} at {n},{e}: {frac}");
            }
        }
    }

    /// The anomaly's constant part leaves room for the ripple: σ_c² + a²/2 = σ².
    #[test]
    fn constant_and_ripple_add_up_to_the_site_sigma() {
        let c = anomaly_constant_sigma_nt();
        for i in 0..3 {
            let total = c[i] * c[i] + RIPPLE_NT * RIPPLE_NT / 2.0;
            let site = IGRF_GROUND_RESIDUAL_68_NT[i];
            assert!((total - site * site).abs() < 1e-9, "axis {i}");
            assert!(c[i] > 0.0 && c[i] < site);
        }
    }

    /// Only the anomaly changed when it came from the site distribution: the sample run of
    /// `data/` (seed 1, `--truth paper`, recorded before the change) has the non-orthogonality
    /// and gyro bias that seed 1 still draws.
    #[test]
    fn the_sample_run_s_other_truths_are_still_seed_1_s() {
        let path =
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../data/sample-street.mcap");
        let attachments = crate::run::RunReader::attachments(&path).unwrap();
        let a = attachments
            .iter()
            .find(|a| a.name == "truth_calibration.json")
            .unwrap();
        let recorded: Truth = serde_json::from_value(a.json().unwrap()).unwrap();
        let now = Truth::with_source(1, TruthSource::Paper);
        assert_eq!(recorded.gyro_bias_rps, now.gyro_bias_rps);
        assert_eq!(
            recorded.magnetometer.misalignment_rad,
            now.magnetometer.misalignment_rad
        );
        assert_eq!(
            recorded.accelerometer.misalignment_rad,
            now.accelerometer.misalignment_rad
        );
        assert_ne!(recorded.field_anomaly_ned_nt, now.field_anomaly_ned_nt);
        assert_eq!(recorded.field_anomaly_site_sigma_nt, None);
    }
}
