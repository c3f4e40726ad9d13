//! The truth record of a simulated run: the `truth_calibration.json` attachment and the
//! `/truth/calibration` message (a run channel, so reading a run and calibrating it against its
//! truth need nothing of the simulator).
//!
//! How a truth is made (the paper's values for seed 0, drawn from datasheet-class spreads for
//! every other seed) is the simulator's business: `crate::sim::truth`.

use adsim_core::calib::CalibrationParams;
use adsim_core::math::Vector3;
use serde::{Deserialize, Serialize};

/// The datasheet-class 1σ spread of one sensor's calibration, around the identity.
#[derive(Copy, Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CalibrationSpread {
    /// σ of each bias component (nT or m/s²), around 0.
    pub bias_std: f64,
    /// σ of each scale factor, around 1.
    pub scale_std: f64,
    /// σ of each non-orthogonality angle (rad), around 0.
    pub misalignment_std_rad: f64,
    /// The Gaussians are truncated at this many σ.
    pub truncated_at_sigmas: f64,
}

/// The spreads a drawn truth came from.
#[derive(Copy, Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DrawnFrom {
    /// The HMR2300's (nT).
    pub magnetometer: CalibrationSpread,
    /// The IMU400 accelerometer's (m/s²).
    pub accelerometer: CalibrationSpread,
}

/// Where a run's true calibration comes from.
#[derive(Copy, Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TruthSource {
    /// The paper's Tables 1 and 2 (the default of seed 0).
    Paper,
    /// Drawn from the datasheet-class spreads (the default of every other seed).
    Drawn,
}

impl TruthSource {
    /// The default for a seed: the paper's values for seed 0, drawn for every other.
    pub fn for_seed(seed: u64) -> TruthSource {
        if seed == 0 {
            TruthSource::Paper
        } else {
            TruthSource::Drawn
        }
    }

    /// `paper` or `drawn`.
    pub fn name(self) -> &'static str {
        match self {
            TruthSource::Paper => "paper",
            TruthSource::Drawn => "drawn",
        }
    }

    /// From its name.
    pub fn from_name(s: &str) -> Option<TruthSource> {
        match s {
            "paper" => Some(TruthSource::Paper),
            "drawn" => Some(TruthSource::Drawn),
            _ => None,
        }
    }
}

fn paper_source() -> TruthSource {
    TruthSource::Paper
}

/// The ripple's phases before they were drawn per seed: `sin`, `cos`, `sin`.
fn legacy_ripple_phase() -> [f64; 3] {
    [0.0, core::f64::consts::FRAC_PI_2, 0.0]
}

/// One sensor's true calibration, in the form of a cal.json entry (units nT or m/s²).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TruthSensor {
    /// `nT` or `m/s2`.
    pub unit: String,
    /// Bias o.
    pub bias: [f64; 3],
    /// Scale factors a, b, c.
    pub scale: [f64; 3],
    /// Non-orthogonality ρ, φ, λ (rad).
    pub misalignment_rad: [f64; 3],
}

impl TruthSensor {
    /// As core calibration parameters.
    pub fn params(&self) -> CalibrationParams {
        CalibrationParams {
            bias: Vector3::from(self.bias),
            scale: Vector3::from(self.scale),
            misalignment_rad: Vector3::from(self.misalignment_rad),
        }
    }
}

/// Everything true about a simulated run that is not in the streams: the
/// `truth_calibration.json` attachment.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Truth {
    /// The magnetometer: m = S·T·h + o.
    pub magnetometer: TruthSensor,
    /// The accelerometer.
    pub accelerometer: TruthSensor,
    /// Gyro bias (rad/s).
    pub gyro_bias_rps: [f64; 3],
    /// The constant part of the local field minus IGRF (nT, NED).
    pub field_anomaly_ned_nt: [f64; 3],
    /// Amplitude of the part of the anomaly that varies along the path (nT).
    pub field_anomaly_ripple_nt: f64,
    /// Phases of the ripple on the N, E, D axes (rad): at `n`, `e` metres north and east of
    /// the start the ripple is `a·sin(2π·n/140 m + φ_N)`, `a·sin(2π·e/95 m + φ_E)`,
    /// `a·sin(2π·(n + e)/210 m + φ_D)` with `a` = [`Truth::field_anomaly_ripple_nt`]. Runs
    /// written before the phases were drawn read as (0, π/2, 0), the ripple they had.
    #[serde(default = "legacy_ripple_phase")]
    pub field_anomaly_ripple_phase_rad: [f64; 3],
    /// The per-axis σ (N, E, D, nT) of the site the anomaly was drawn from: the anomaly at any
    /// point (constant plus ripple) has this spread over seeds. Absent in runs written before
    /// the anomaly was drawn from the documented site distribution.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub field_anomaly_site_sigma_nt: Option<[f64; 3]>,
    /// Noise σ per axis.
    pub mag_noise_nt: f64,
    /// Accelerometer noise σ per axis.
    pub accel_noise_mps2: f64,
    /// Rate noise σ per axis.
    pub gyro_noise_rps: f64,
    /// Where the two calibrations come from (runs written before the draw existed: the paper).
    #[serde(default = "paper_source")]
    pub source: TruthSource,
    /// For drawn calibrations: the spreads they were drawn from.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub drawn_from: Option<DrawnFrom>,
}
