//! Datasheet-class priors of the calibration parameters: one place for the solver (MAP priors,
//! the σ of held parameters, the refusal of results far outside the prior) and the simulator
//! (the spread from which seeds other than 0 draw their true calibration).
//!
//! Sources and assumptions (per value below):
//! - HMR2300: "accuracy < 0.5 % FS over ±1 gauss" (Honeywell datasheet, docs/protocols.md §1.1)
//!   bounds the sensor's own scale-factor error; the platform's soft iron adds to it, so the
//!   scale σ is 1 % (class assumption). Non-orthogonality: no figure in our sources; 0.01 rad
//!   (0.57°) is a class assumption for a 3-axis magnetoresistive module. Bias: the sensor's
//!   offset is small next to the platform's hard iron; the experiment's trailer showed up to
//!   3 346 nT (DESIGN.md, Table 1), so σ 5 000 nT (class assumption).
//! - IMU400 accelerometer: no datasheet figures in our sources. Class assumptions for a MEMS
//!   tactical-grade IMU of its generation: scale factor σ 1 %, non-orthogonality σ 0.01 rad,
//!   bias σ 0.05 g (the experiment's unit had 36 mg on x: DESIGN.md, Table 2).
//!
//! Every value is a 1σ of a zero-mean (bias) or unit-mean (scale) Gaussian; nominal values are
//! the identity calibration. Users override them (CLI flags, Python keywords, `Priors`).

use super::model::CalibrationParams;
use super::{ModelChoice, Options, Priors};

/// Standard gravity g₀, m/s² (for priors quoted in g).
const G0_MPS2: f64 = crate::geomag::STANDARD_GRAVITY_MPS2;

/// One sensor's prior: the 1σ spread of its calibration parameters around the identity.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SensorPrior {
    /// Which sensor (for messages).
    pub name: &'static str,
    /// σ of each bias component, in the sensor's data unit (nT, m/s²).
    pub bias_std: f64,
    /// σ of each scale factor (dimensionless, around 1).
    pub scale_std: f64,
    /// σ of each non-orthogonality angle ρ, φ, λ (rad, around 0).
    pub misalignment_std_rad: f64,
}

/// Honeywell HMR2300 on its platform (nT).
pub const HMR2300: SensorPrior = SensorPrior {
    name: "HMR2300",
    bias_std: 5_000.0,
    scale_std: 0.01,
    misalignment_std_rad: 0.01,
};

/// Crossbow IMU400 accelerometer (m/s²).
pub const IMU400_ACCEL: SensorPrior = SensorPrior {
    name: "IMU400 accelerometer",
    bias_std: 0.05 * G0_MPS2,
    scale_std: 0.01,
    misalignment_std_rad: 0.01,
};

/// A result with any parameter further than this many prior σ from its nominal value is
/// physically implausible for the sensor class: it is refused, not written.
pub const REFUSE_BEYOND_PRIOR_SIGMAS: f64 = 5.0;

impl SensorPrior {
    /// The prior σ of the nine parameters (order of [`super::Param::ALL`]).
    pub const fn std(&self) -> [f64; 9] {
        let b = self.bias_std;
        let s = self.scale_std;
        let m = self.misalignment_std_rad;
        [b, b, b, s, s, s, m, m, m]
    }

    /// The solver's [`Priors`] (identity nominal values).
    pub const fn priors(&self) -> Priors {
        Priors {
            nominal: CalibrationParams::IDENTITY,
            bias_std: Some(self.bias_std),
            scale_std: self.scale_std,
            misalignment_std_rad: self.misalignment_std_rad,
        }
    }
}

/// The relative error of the reference that does not average out over a run (field anomaly
/// gradients, unmodelled motion and alignment: about 1e-3 of the field, over about a hundred
/// independent stretches): the geometry must determine a parameter at this resolution
/// ([`Options::geometry_resolution`]).
pub const GEOMETRY_RESOLUTION: f64 = 1e-4;

/// Time blocks of the stability check ([`Options::stability_blocks`]).
pub const STABILITY_BLOCKS: usize = 4;

impl SensorPrior {
    /// The solver's options for data of this sensor, the same for a run, a CSV and Python: MAP
    /// with this prior, the support judged on the geometry as well as on the sample count, and
    /// the block-split stability check (the samples must be in time order). The caller sets
    /// the reference, its σ, the inclination and the robust loss.
    pub fn options(&self, model: ModelChoice) -> Options {
        Options {
            model,
            priors: self.priors(),
            map_prior: true,
            geometry_resolution: Some(GEOMETRY_RESOLUTION),
            stability_blocks: STABILITY_BLOCKS,
            ..Options::default()
        }
    }
}
