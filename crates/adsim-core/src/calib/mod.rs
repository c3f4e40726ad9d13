//! Attitude-independent calibration of 3-axis magnetometers and accelerometers (Foster & Elkaim's
//! ellipsoid model, docs/calibration.md), with honest uncertainties.
//!
//! The model is `m = S·T·h + o` ([`CalibrationParams`]); the estimator, [`calibrate`], runs:
//! input validation → centring and scaling → weighted linear least squares on the quadric
//! (`A = 1`, the 10×10 scatter accumulated sample by sample, constant memory:
//! [`ellipsoid`]) → ellipsoid check and closed-form extraction ([`extract`]) → maximum-likelihood
//! refinement on the radial residual with per-sample reference magnitude `H_k` and σ_k, robust
//! Huber/Tukey reweighting with a MAD scale ([`refine`], [`robust`]) → covariance, including
//! the consider terms of held parameters and of the shared reference error ([`sigma`]) →
//! observability and model selection ([`observability`]).
//!
//! **Design decision:** no allocation. Every pass streams over the caller's `&[[f64; 3]]`; the
//! only per-sample storage is the caller's `scratch: &mut [f64]` (length ≥ N) that the robust
//! MAD scale needs for its medians. A model is *supported* when every parameter it estimates
//! has a Cramér–Rao σ at most `support_ratio ×` its prior σ; `Auto` picks the first supported
//! of full → scale → planar → horizontal → bias, so yaw-only data never yield a "full" calibration.
//!
//! The calibrated output is in the sensor-x-aligned orthogonal frame; the rotation to the body
//! (or between magnetometer and accelerometer) is invisible to magnitudes: see [`alignment`].
//!
//! ```
//! use adsim_core::calib::{calibrate, CalibrationParams, Input, Magnitudes, Options, Sigmas};
//! use adsim_core::math::Vector3;
//! let truth = CalibrationParams {
//!     bias: Vector3::new(-2593.0, 261.7, -3346.0),
//!     scale: Vector3::new(1.05, 0.97, 1.02),
//!     misalignment_rad: Vector3::new(0.02, -0.015, 0.03),
//! };
//! // 400 directions spread over the sphere (a Fibonacci lattice), field 23 000 nT.
//! let samples: Vec<[f64; 3]> = (0..400)
//!     .map(|k| {
//!         let z = 1.0 - (2 * k + 1) as f64 / 400.0;
//!         let r = (1.0 - z * z).sqrt();
//!         let a = k as f64 * 2.399_963_229_728_653;
//!         let m = truth.distort(&(23_000.0 * Vector3::new(r * a.cos(), r * a.sin(), z)));
//!         [m.x, m.y, m.z]
//!     })
//!     .collect();
//! // Noise-free data: σ unknown (it is estimated from the residuals, here ≈ 0).
//! let input = Input { samples: &samples, reference: Magnitudes::Constant(23_000.0), sigma: Sigmas::Unknown };
//! let mut scratch = vec![0.0; samples.len()];
//! let cal = calibrate(&input, &Options::default(), &mut scratch).unwrap();
//! assert!((cal.params.bias - truth.bias).norm() < 1e-6);
//! ```

// `!(x > 0.0)` is deliberate throughout: it also rejects NaN.
#![allow(clippy::neg_cmp_op_on_partial_ord)]
// Numerical kernels index several parallel arrays with one index.
#![allow(clippy::needless_range_loop)]
// `CalibError::NotObservable` carries the observability report (no allocator to box it in).
#![allow(clippy::result_large_err, clippy::large_enum_variant)]

pub mod accel;
pub mod alignment;
mod bias_correction;
#[cfg(test)]
mod block_tests;
pub mod ellipsoid;
pub mod extract;
pub mod gyro_accel;
mod kernel;
pub mod model;
pub mod observability;
pub mod path;
pub mod prior;
pub mod propagate;
pub mod refine;
pub mod robust;
pub mod sigma;

use core::fmt;

use nalgebra::{Matrix3, SMatrix, SymmetricEigen, Vector3};

pub use self::model::{CalibrationParams, Model, Param};
pub use self::observability::{Combination, Observability};
pub use self::robust::RobustLoss;

use self::ellipsoid::QuadricScatter;
use self::refine::{BatchScores, Mat10, NP, Problem, REF, ResidualKind, Weighting};
use crate::float;

/// Reference magnitudes `H_k` (data unit): one constant or one per sample.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Magnitudes<'a> {
    /// The same magnitude for every sample (lab, one site).
    Constant(f64),
    /// One per sample (IGRF along a path; must have the samples' length).
    PerSample(&'a [f64]),
}

impl Magnitudes<'_> {
    /// `H_k`.
    #[inline]
    pub fn get(&self, k: usize) -> f64 {
        match self {
            Magnitudes::Constant(h) => *h,
            Magnitudes::PerSample(h) => h.get(k).copied().unwrap_or(f64::NAN),
        }
    }
}

/// Per-axis noise σ_k of the samples (data unit).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Sigmas<'a> {
    /// Unknown: estimated from the residual scatter (the covariance is scaled by it).
    Unknown,
    /// The same σ for every sample.
    Constant(f64),
    /// One per sample (must have the samples' length).
    PerSample(&'a [f64]),
}

impl Sigmas<'_> {
    /// σ_k (1 when unknown: relative weights).
    #[inline]
    pub fn get(&self, k: usize) -> f64 {
        match self {
            Sigmas::Unknown => 1.0,
            Sigmas::Constant(s) => *s,
            Sigmas::PerSample(s) => s.get(k).copied().unwrap_or(f64::NAN),
        }
    }

    /// True unless [`Sigmas::Unknown`].
    pub fn is_known(&self) -> bool {
        !matches!(self, Sigmas::Unknown)
    }
}

/// The uncertainty of the reference magnitude itself, common to all samples (IGRF vs the local
/// field: 100–300 nT; 1 g₀ vs local gravity). It enters the covariance as one consider term.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum ReferenceSigma {
    /// The reference is taken as exact.
    None,
    /// σ as a fraction of `H` (e.g. 0.01 = 1 %).
    Relative(f64),
    /// σ in the data unit (e.g. 200 nT).
    Absolute(f64),
}

impl ReferenceSigma {
    fn variance(&self) -> f64 {
        match *self {
            ReferenceSigma::None => 0.0,
            ReferenceSigma::Relative(s) | ReferenceSigma::Absolute(s) => s * s,
        }
    }
}

/// Which model to fit.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ModelChoice {
    /// The largest model the data support: full → scale → planar → horizontal → bias.
    Auto,
    /// This model; an error if the data do not support it.
    Fixed(Model),
}

/// Nominal values and prior σ of the parameters. Held parameters are held at their nominal
/// value, and their prior σ is carried into the covariance of the estimated ones.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Priors {
    /// Nominal values (the held values; bias is always estimated).
    pub nominal: CalibrationParams,
    /// Prior σ of the bias (data unit) used to judge whether the data determine it; `None`:
    /// 10 % of the mean reference magnitude.
    pub bias_std: Option<f64>,
    /// Prior σ of the scale factors (default 0.02: 2 %).
    pub scale_std: f64,
    /// Prior σ of the non-orthogonality angles (default 0.02 rad ≈ 1.1°).
    pub misalignment_std_rad: f64,
}

impl Default for Priors {
    fn default() -> Self {
        Priors {
            nominal: CalibrationParams::IDENTITY,
            bias_std: None,
            scale_std: 0.02,
            misalignment_std_rad: 0.02,
        }
    }
}

/// Solver options; [`Options::default`] suits a magnetometer or an accelerometer.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Options {
    /// Model choice (default [`ModelChoice::Auto`]).
    pub model: ModelChoice,
    /// Nominal values and prior σ of held parameters.
    pub priors: Priors,
    /// The reference's own error (default none).
    pub reference_sigma: ReferenceSigma,
    /// Robust loss (default Huber). Tukey runs a Huber round first.
    pub robust: RobustLoss,
    /// Inclination of the reference vector below the horizontal of a level sensor, rad (IGRF
    /// inclination for a magnetometer; −π/2 for an accelerometer, whose specific force points
    /// up). Its sign picks between the mirror solutions of yaw-only data; its cosine gives the
    /// horizontal magnitude of the planar model. `None`: unknown (no planar model; the mirror
    /// solution nearer the origin is taken and flagged).
    pub inclination_rad: Option<f64>,
    /// A parameter is supported if its Cramér–Rao σ ≤ `support_ratio ×` its prior σ (default 0.5).
    pub support_ratio: f64,
    /// Fewest samples accepted (default 50).
    pub min_samples: usize,
    /// Levenberg–Marquardt iterations per round (default 50).
    pub max_iterations: u32,
    /// Correct the `E‖h + ε‖ ≈ H + σ²/H` bias of the radial residual (default true).
    pub correct_noise_bias: bool,
    /// Subtract the estimator's own second-order bias from the refined estimate (default true):
    /// `O(σ²)`, independent of the sample count, largest along weakly determined directions
    /// (bias z on a ±30° table); see the `bias_correction` module.
    pub correct_estimator_bias: bool,
    /// MAP refinement: the priors act as Gaussian pseudo-observations on the estimated
    /// parameters, and an estimate further than [`prior::REFUSE_BEYOND_PRIOR_SIGMAS`] prior σ
    /// from its nominal value refuses the model (default false: bare ML).
    pub map_prior: bool,
    /// Judge support also on the geometry alone, independent of the sample count: every
    /// estimated parameter must be determined to `support_ratio ×` its prior σ by data whose
    /// per-sample information is this run's (`F/N`) but whose total relative error is this
    /// fraction of the reference (the systematic floor that does not average out: field
    /// anomaly, unmodelled motion). `None` (default): the sample-count test only.
    pub geometry_resolution: Option<f64>,
    /// Split the samples into this many consecutive time blocks (≥ 2; 0 = off, default): a
    /// model (other than bias) is chosen only if at least half of the blocks
    /// determine it on their own, their estimates agree within their σ
    /// and the prior, and each block's estimate predicts its neighbour's magnitudes within
    /// their noise (spread) and the reference's σ (level) ([`Stability::scatter_std`] reports
    /// their scatter). When fewer than half of
    /// the blocks determine it because each is shorter than the run's cycle of directions,
    /// fewer and longer blocks are tried, down to two halves ([`Stability::blocks`] says how
    /// many were used). When no split has enough, a block that determines the model on its
    /// own (the run's geometry in one stretch, such as a vehicle's one turn) must predict
    /// every other block and agree with the whole run's fit ([`Stability::one_stretch`]).
    pub stability_blocks: usize,
}

impl Default for Options {
    fn default() -> Self {
        Options {
            model: ModelChoice::Auto,
            priors: Priors::default(),
            reference_sigma: ReferenceSigma::None,
            robust: RobustLoss::HUBER,
            inclination_rad: None,
            support_ratio: 0.5,
            min_samples: 50,
            max_iterations: 50,
            correct_noise_bias: true,
            correct_estimator_bias: true,
            map_prior: false,
            geometry_resolution: None,
            stability_blocks: 0,
        }
    }
}

/// The samples to calibrate.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Input<'a> {
    /// Raw measurements (data unit), sensor frame.
    pub samples: &'a [[f64; 3]],
    /// Reference magnitude per sample.
    pub reference: Magnitudes<'a>,
    /// Noise per sample.
    pub sigma: Sigmas<'a>,
}

/// Statistics of the radial residual `‖h_k‖ − H_k` (data unit).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ResidualStats {
    /// Mean.
    pub mean: f64,
    /// Standard deviation.
    pub std: f64,
    /// Largest absolute value.
    pub max_abs: f64,
    /// Samples counted.
    pub samples: usize,
}

/// Why parameters were held.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum HeldReason {
    /// Nothing is held (full model).
    None,
    /// The requested model does not include them.
    NotInModel,
    /// Auto selection: the data do not determine them (see [`Observability::unobservable`]).
    NotSupported,
}

/// The block-split check of [`Options::stability_blocks`].
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Stability {
    /// Blocks the samples were split into (0: not checked; fewer than
    /// [`Options::stability_blocks`] when shorter blocks could not each hold the geometry).
    pub blocks: usize,
    /// Blocks whose fit succeeded and determined the model on their own (the voters).
    pub fitted: usize,
    /// Largest disagreement of a block's estimate with the others' mean, in the combined σ
    /// (Fisher σ of the block and the prior's share), over the estimated parameters; with
    /// [`Stability::one_stretch`], also with the whole run's fit.
    pub max_disagreement_sigmas: f64,
    /// Largest ratio of the spread (de-meaned rms) of the radial residual of a block
    /// predicted by its neighbour's estimate (with [`Stability::one_stretch`]: by each
    /// voter's estimate, on every other block) to that of the whole run's fit on that block
    /// (with [`ReferenceSigma::None`]: of the plain rms, the level included).
    pub max_prediction_ratio: f64,
    /// Largest ratio of such a predicted spread to the spread expected of a right model: the
    /// whole fit's on that block combined with what the predicting block's own estimation
    /// error is expected to add there (`√(s_fit² + tr(S (C_b − C_fit)))`, `S` the block's
    /// de-meaned second moment of the residual's Jacobian, `C_b` and `C_fit` the block's and
    /// the whole fit's covariance of the estimated parameters; see [`held_out_prediction`]).
    /// The check passes this, not the raw ratio, against `BLOCK_MAX_PREDICTION` (1.5): a
    /// block whose estimate is uncertain (a short turn over a field that changes along the
    /// road) is expected to mis-predict by its uncertainty; a wrong model mis-predicts beyond
    /// it. At most [`Stability::max_prediction_ratio`].
    pub max_prediction_excess: f64,
    /// Largest difference of the mean radial residual of a block predicted by its
    /// neighbour's estimate from that estimate's mean residual on its own block (the level
    /// change from one block's place to the other's), in the reference's σ
    /// ([`Options::reference_sigma`]; 0 with [`ReferenceSigma::None`], whose level differences
    /// are in [`Stability::max_prediction_ratio`]).
    pub max_level_shift_sigmas: f64,
    /// The run's σ of each parameter times the Birge ratio of the blocks (their scatter in
    /// their own σ) when above 1 (0 when not estimated). A diagnostic: it is not applied to
    /// [`Calibration::std`], whose time-correlated part comes from the score batches (the
    /// blocks' scatter also carries the held parameters' errors, through their different
    /// geometry, and those are in σ already as consider terms).
    pub scatter_std: [f64; 9],
    /// True when the chosen model passed (always true for the bias model, the last resort).
    pub passed: bool,
    /// The bias model's blocks disagreed beyond their σ (more than [`BLOCK_MAX_Z`]): an error
    /// that does not average out is present (a reference field that changes along the path,
    /// as when a sensor is carried through a lab's non-uniform field). Their scatter (the
    /// Birge ratio, [`Stability::scatter_std`]) was carried into [`Calibration::std`]; where
    /// the bias is then not determined (σ above the support ratio of its prior) nothing is
    /// estimated and every parameter is held at its prior ([`Calibration::estimated`] all
    /// false): the data support no model, so the lesser one, the nominal calibration with
    /// the prior's σ, is the result, not a refusal.
    pub scatter_in_sigma: bool,
    /// The model's support lies in one stretch of the run: no split had at least half of its
    /// blocks (and two) determining the model, but some block of [`Stability::blocks`] (the
    /// finest split in which one does) did. Each such block's estimate was then judged on
    /// every other block (held-out prediction in spread and level) and against the whole
    /// run's fit ([`Stability::max_disagreement_sigmas`]), instead of by the number of
    /// voters: a vehicle's heading geometry is in its turns, which are short.
    pub one_stretch: bool,
}

/// The result of [`calibrate`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Calibration {
    /// The estimate (held parameters at their nominal values).
    pub params: CalibrationParams,
    /// The model fitted.
    pub model: Model,
    /// Which of the nine were estimated (order of [`Param::ALL`]).
    pub estimated: [bool; 9],
    /// Why the others were held.
    pub held_because: HeldReason,
    /// Standard deviation of each parameter (held ones: their prior σ).
    pub std: [f64; 9],
    /// Joint 9×9 covariance (order of [`Param::ALL`]), including the consider terms.
    pub covariance: SMatrix<f64, 9, 9>,
    /// Observability of the full model at the solution.
    pub observability: Observability,
    /// Radial residual of the raw data (identity calibration).
    pub residual_before: ResidualStats,
    /// Radial residual after calibration.
    pub residual_after: ResidualStats,
    /// Samples used.
    pub samples: usize,
    /// Samples beyond 3 robust σ at the solution.
    pub outliers: usize,
    /// The variance factor `s²` applied to the covariance (the robust scale of the
    /// standardised residuals; ≥ 1 when σ was given).
    pub variance_factor: f64,
    /// Total Levenberg–Marquardt iterations.
    pub iterations: u32,
    /// Mean reference magnitude `√(mean H_k²)` (data unit).
    pub reference_mean: f64,
    /// True when yaw-only data left the sign of the vertical bias to a guess (no inclination
    /// given): the mirror solution nearer the origin was taken.
    pub mirror_ambiguous: bool,
    /// The block-split check of the chosen model.
    pub stability: Stability,
    /// Models tried before the chosen one and why they were not taken (first `len` entries).
    pub refused: [Option<(Model, Refusal)>; 5],
}

/// Why [`calibrate`] (auto mode) passed over a model.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Refusal {
    /// Its fit failed or the data (sample count or geometry) do not determine its parameters.
    NotSupported,
    /// A parameter came out this many prior σ from its nominal value.
    OutsidePrior {
        /// Which.
        param: Param,
        /// Its distance in prior σ.
        prior_sigmas: f64,
    },
    /// The time blocks disagree (largest disagreement in σ, largest prediction ratio).
    /// Infinite `disagreement_sigmas`: too few blocks determine the model.
    Unstable {
        /// Largest disagreement in σ.
        disagreement_sigmas: f64,
        /// Largest prediction ratio.
        prediction_ratio: f64,
        /// Largest level shift of a prediction, in the reference's σ.
        level_shift_sigmas: f64,
        /// The support lay in one stretch of the run ([`Stability::one_stretch`]): its
        /// estimate was judged on every other block and against the whole run's fit.
        one_stretch: bool,
    },
}

impl fmt::Display for Refusal {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Refusal::NotSupported => f.write_str("the data do not determine its parameters"),
            Refusal::OutsidePrior {
                param,
                prior_sigmas,
            } => write!(
                f,
                "{} came out {prior_sigmas:.1} prior sigma from nominal (physically implausible)",
                param.name()
            ),
            Refusal::Unstable {
                disagreement_sigmas,
                one_stretch: false,
                ..
            } if disagreement_sigmas.is_infinite() => f.write_str(
                "fewer than half of its time blocks determine it on their own (only part of the run supports it)",
            ),
            Refusal::Unstable {
                disagreement_sigmas,
                prediction_ratio,
                level_shift_sigmas,
                one_stretch: true,
            } => write!(
                f,
                "its support lies in one stretch of the run, whose estimate does not hold for the rest (predicts the other time blocks' magnitudes {prediction_ratio:.2}x the fit's residual spread, level shift {level_shift_sigmas:.1} reference sigma; {disagreement_sigmas:.1} sigma from the whole run's fit)"
            ),
            Refusal::Unstable {
                disagreement_sigmas,
                prediction_ratio,
                level_shift_sigmas,
                one_stretch: false,
            } => write!(
                f,
                "time blocks disagree (by {disagreement_sigmas:.1} sigma; neighbour prediction {prediction_ratio:.2}x the fit's residual, level shift {level_shift_sigmas:.1} reference sigma)"
            ),
        }
    }
}

impl Calibration {
    /// σ of the bias.
    pub fn bias_std(&self) -> Vector3<f64> {
        Vector3::new(self.std[0], self.std[1], self.std[2])
    }
    /// σ of the scale factors.
    pub fn scale_std(&self) -> Vector3<f64> {
        Vector3::new(self.std[3], self.std[4], self.std[5])
    }
    /// σ of the angles ρ, φ, λ (rad).
    pub fn misalignment_std_rad(&self) -> Vector3<f64> {
        Vector3::new(self.std[6], self.std[7], self.std[8])
    }
    /// The covariance as nested arrays (row-major).
    pub fn covariance_rows(&self) -> [[f64; 9]; 9] {
        let mut out = [[0.0; 9]; 9];
        for (i, row) in out.iter_mut().enumerate() {
            for (j, v) in row.iter_mut().enumerate() {
                *v = self.covariance[(i, j)];
            }
        }
        out
    }
}

/// Why a calibration could not be computed.
#[derive(Clone, Copy, Debug, PartialEq)]
#[non_exhaustive]
pub enum CalibError {
    /// Not enough usable samples.
    TooFewSamples {
        /// Samples available.
        got: usize,
        /// Samples needed.
        need: usize,
    },
    /// A sample has a non-finite component.
    NonFinite {
        /// Its index.
        index: usize,
    },
    /// A reference magnitude is not finite and positive.
    InvalidReference {
        /// Its index.
        index: usize,
    },
    /// A σ is not finite and positive.
    InvalidSigma {
        /// Its index.
        index: usize,
    },
    /// A per-sample slice does not have the samples' length.
    LengthMismatch {
        /// Which slice.
        what: &'static str,
        /// Its length.
        got: usize,
        /// The number of samples.
        expected: usize,
    },
    /// An option is out of range.
    InvalidOption {
        /// Which, and why.
        what: &'static str,
    },
    /// The scratch buffer is shorter than the samples.
    ScratchTooSmall {
        /// Its length.
        got: usize,
        /// Needed.
        need: usize,
    },
    /// The data cannot determine the requested quantities.
    Degenerate {
        /// What went wrong.
        what: &'static str,
    },
    /// The fitted quadric is not an ellipsoid.
    NotAnEllipsoid,
    /// The refinement did not reach a valid solution.
    NoConvergence,
    /// The data do not support the model (requested, or the smallest one in auto mode).
    NotObservable {
        /// The model that was refused.
        model: Model,
        /// The observability report that says why.
        observability: Observability,
    },
    /// The planar model needs the inclination of the reference.
    PlanarNeedsInclination,
    /// The estimate is far outside the sensor class's prior ([`Options::map_prior`]).
    OutsidePrior {
        /// The model fitted.
        model: Model,
        /// The parameter furthest out.
        param: Param,
        /// Its value.
        value: f64,
        /// Its distance from nominal in prior σ.
        prior_sigmas: f64,
    },
    /// The time blocks of the data disagree on the requested model.
    Unstable {
        /// The model.
        model: Model,
        /// The check's outcome.
        stability: Stability,
    },
}

impl fmt::Display for CalibError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            CalibError::TooFewSamples { got, need } => {
                write!(f, "too few usable samples: {got}, need at least {need}")
            }
            CalibError::NonFinite { index } => write!(f, "sample {index} is not finite"),
            CalibError::InvalidReference { index } => write!(
                f,
                "reference magnitude of sample {index} is not finite and positive"
            ),
            CalibError::InvalidSigma { index } => {
                write!(f, "sigma of sample {index} is not finite and positive")
            }
            CalibError::LengthMismatch {
                what,
                got,
                expected,
            } => write!(f, "{what} has {got} entries, the samples {expected}"),
            CalibError::InvalidOption { what } => write!(f, "invalid option: {what}"),
            CalibError::ScratchTooSmall { got, need } => {
                write!(f, "scratch buffer has {got} entries, need {need}")
            }
            CalibError::Degenerate { what } => write!(f, "degenerate data: {what}"),
            CalibError::NotAnEllipsoid => f.write_str(
                "the samples do not lie on an ellipsoid (fitted quadric is not positive definite)",
            ),
            CalibError::NoConvergence => {
                f.write_str("the refinement did not converge to a valid calibration")
            }
            CalibError::NotObservable {
                model,
                observability,
            } => {
                write!(f, "the data do not support the {model} model")?;
                let mut first = true;
                for c in observability.unobservable() {
                    f.write_str(if first { "; unobservable: " } else { ", " })?;
                    write!(f, "{c}")?;
                    first = false;
                }
                Ok(())
            }
            CalibError::PlanarNeedsInclination => {
                f.write_str("the planar model needs the inclination of the reference field")
            }
            CalibError::OutsidePrior {
                model,
                param,
                value,
                prior_sigmas,
            } => write!(
                f,
                "the {model} model gives {} = {value:.6}, {prior_sigmas:.1} prior sigma from nominal: physically implausible for the sensor, refused (check the data, or widen the prior if the sensor really is that far off)",
                param.name()
            ),
            CalibError::Unstable { model, stability } if stability.one_stretch => write!(
                f,
                "the {model} model is not stable over the run: its support lies in one stretch ({} of its {} time blocks determine it on their own), whose estimate predicts the other blocks' magnitudes {:.2}x worse than the fit (level shift {:.1} reference sigma) and lies {:.1} sigma from the whole run's fit",
                stability.fitted,
                stability.blocks,
                stability.max_prediction_ratio,
                stability.max_level_shift_sigmas,
                stability.max_disagreement_sigmas
            ),
            CalibError::Unstable { model, stability }
                if 2 * stability.fitted < stability.blocks =>
            {
                write!(
                    f,
                    "the {model} model is not stable over the run: only {} of its {} time blocks determine it on their own",
                    stability.fitted, stability.blocks
                )
            }
            CalibError::Unstable { model, stability } => write!(
                f,
                "the {model} model is not stable over the run: its {} time blocks disagree by {:.1} sigma (a block's estimate predicts its neighbour's magnitudes {:.2}x worse than the fit, level shift {:.1} reference sigma)",
                stability.blocks,
                stability.max_disagreement_sigmas,
                stability.max_prediction_ratio,
                stability.max_level_shift_sigmas
            ),
        }
    }
}

impl core::error::Error for CalibError {}

/// The scratch length [`calibrate`] needs for `samples` samples (robust loss on).
pub const fn scratch_len(samples: usize) -> usize {
    samples
}

/// Summary of pass A: validation, means, spread, raw residual.
struct Survey {
    mean: [f64; 3],
    rms_radius: f64,
    h_bar: f64,
    before: ResidualStats,
    cov: Matrix3<f64>,
}

fn survey(input: &Input<'_>, options: &Options) -> Result<Survey, CalibError> {
    let n = input.samples.len();
    if let Magnitudes::PerSample(h) = input.reference
        && h.len() != n
    {
        return Err(CalibError::LengthMismatch {
            what: "reference magnitudes",
            got: h.len(),
            expected: n,
        });
    }
    if let Sigmas::PerSample(s) = input.sigma
        && s.len() != n
    {
        return Err(CalibError::LengthMismatch {
            what: "sigmas",
            got: s.len(),
            expected: n,
        });
    }
    if !(options.support_ratio > 0.0) || !options.support_ratio.is_finite() {
        return Err(CalibError::InvalidOption {
            what: "support_ratio must be finite and positive",
        });
    }
    let pr = &options.priors;
    if !(pr.scale_std > 0.0 && pr.misalignment_std_rad > 0.0 && pr.nominal.is_valid()) {
        return Err(CalibError::InvalidOption {
            what: "priors: nominal values must be valid and prior sigmas positive",
        });
    }
    if let Some(b) = pr.bias_std
        && (!(b > 0.0) || !b.is_finite())
    {
        return Err(CalibError::InvalidOption {
            what: "priors: bias_std must be finite and positive",
        });
    }
    match options.reference_sigma {
        ReferenceSigma::Relative(s) | ReferenceSigma::Absolute(s)
            if !(s >= 0.0) || !s.is_finite() =>
        {
            return Err(CalibError::InvalidOption {
                what: "reference sigma must be finite and non-negative",
            });
        }
        _ => {}
    }
    if let Some(i) = options.inclination_rad
        && (!i.is_finite() || i.abs() > core::f64::consts::FRAC_PI_2)
    {
        return Err(CalibError::InvalidOption {
            what: "inclination must be within ±90°",
        });
    }
    let need = options.min_samples.max(10);
    if n < need {
        return Err(CalibError::TooFewSamples { got: n, need });
    }
    let mut sum = [0.0; 3];
    let mut h2 = 0.0;
    for k in 0..n {
        let m = input.samples[k];
        if !m.iter().all(|v| v.is_finite()) {
            return Err(CalibError::NonFinite { index: k });
        }
        let h = input.reference.get(k);
        if !(h > 0.0) || !h.is_finite() {
            return Err(CalibError::InvalidReference { index: k });
        }
        let s = input.sigma.get(k);
        if !(s > 0.0) || !s.is_finite() {
            return Err(CalibError::InvalidSigma { index: k });
        }
        for i in 0..3 {
            sum[i] += m[i];
        }
        h2 += h * h;
    }
    let nf = n as f64;
    let mean = [sum[0] / nf, sum[1] / nf, sum[2] / nf];
    // The upper triangle of Σ d dᵀ (the lower one is the same products).
    let mut c = [0.0; 6];
    let mut acc_mean = 0.0;
    let mut acc_m2 = 0.0;
    let mut max_abs = 0.0f64;
    for k in 0..n {
        let m = input.samples[k];
        let d = [m[0] - mean[0], m[1] - mean[1], m[2] - mean[2]];
        c[0] += d[0] * d[0];
        c[1] += d[0] * d[1];
        c[2] += d[0] * d[2];
        c[3] += d[1] * d[1];
        c[4] += d[1] * d[2];
        c[5] += d[2] * d[2];
        let r = float::sqrt(m[0] * m[0] + m[1] * m[1] + m[2] * m[2]) - input.reference.get(k);
        let delta = r - acc_mean;
        acc_mean += delta / (k + 1) as f64;
        acc_m2 += delta * (r - acc_mean);
        max_abs = max_abs.max(r.abs());
    }
    #[rustfmt::skip]
    let mut cov = Matrix3::new(
        c[0], c[1], c[2],
        c[1], c[3], c[4],
        c[2], c[4], c[5],
    );
    cov /= nf;
    let rms_radius = float::sqrt(cov.trace());
    let h_bar = float::sqrt(h2 / nf);
    if !(rms_radius > 1e-9 * h_bar) {
        return Err(CalibError::Degenerate {
            what: "all samples are (nearly) the same vector",
        });
    }
    Ok(Survey {
        mean,
        rms_radius,
        h_bar,
        before: ResidualStats {
            mean: acc_mean,
            std: float::sqrt(acc_m2 / (nf - 1.0)),
            max_abs,
            samples: n,
        },
        cov,
    })
}

/// What [`Context::refine`] returns.
struct Refined {
    params: CalibrationParams,
    /// The robust scale², applied to the covariance.
    variance_factor: f64,
    /// The final pass at `params` (IRLS weights, noise information).
    sums: refine::PassSums,
    iterations: u32,
    /// The same pass's batch scores.
    scores: BatchScores,
}

/// One model fitted, with its covariance.
#[derive(Clone, Copy, Debug)]
struct Fitted {
    params: CalibrationParams,
    estimated: [bool; 9],
    joint: Mat10,
    /// 3-axis information matrix of all ten at the solution (for the observability report).
    information3: Mat10,
    after: ResidualStats,
    used: usize,
    outliers: usize,
    variance_factor: f64,
    iterations: u32,
    supported: bool,
    /// The direction spread at `params`, when the final pass summed it (the 3-axis models).
    spread: Option<[f64; 3]>,
}

struct Context<'a, 'o> {
    input: &'a Input<'a>,
    options: &'o Options,
    /// Stride of the subset the early rounds run on (1 for small data sets).
    stride: usize,
    h_bar: f64,
    prior_std: [f64; 9],
    /// MAP prior term (when [`Options::map_prior`]).
    prior_term: Option<refine::PriorTerm>,
    /// Mean σ_k² of the samples (1 when unknown).
    sigma_ms: f64,
}

impl Context<'_, '_> {
    fn problem(&self, kind: ResidualKind) -> Problem<'_> {
        Problem {
            samples: self.input.samples,
            reference: self.input.reference,
            sigma: self.input.sigma,
            kind,
            reference_sigma: self.options.reference_sigma,
            stride: 1,
        }
    }

    fn subset_problem(&self, kind: ResidualKind) -> Problem<'_> {
        Problem {
            stride: self.stride,
            ..self.problem(kind)
        }
    }

    fn noise_bias_factor(&self) -> f64 {
        if self.options.correct_noise_bias {
            1.0
        } else {
            0.0
        }
    }

    /// Scale floor: never treat the data as a million times cleaner than declared; with unknown
    /// σ (unit weights in data units), never below 1e-9 of the field.
    fn scale_floor(&self) -> f64 {
        if self.input.sigma.is_known() {
            1e-6
        } else {
            1e-9 * self.h_bar
        }
    }

    /// Robust rounds of Levenberg–Marquardt on `estimated`, then the final variance factor and
    /// information matrix at the solution, with the scores of [`SCORE_BATCHES`] consecutive
    /// batches from the same pass ([`Self::correlated_inflation`]).
    fn refine(
        &self,
        kind: ResidualKind,
        start: CalibrationParams,
        estimated: &[bool; 9],
        scratch: &mut [f64],
    ) -> Result<Refined, CalibError> {
        let full_problem = self.problem(kind);
        let sub_problem = self.subset_problem(kind);
        let robust = self.options.robust;
        let floor = self.scale_floor();
        let mut params = start;
        let mut iterations = 0;
        let nb = self.noise_bias_factor();
        let rounds: &[RobustLoss] = match robust {
            // With σ unknown, the second round uses the σ estimated at the first's solution.
            RobustLoss::None if !self.input.sigma.is_known() || self.stride > 1 => {
                &[RobustLoss::None, RobustLoss::None]
            }
            RobustLoss::None => &[RobustLoss::None],
            RobustLoss::Huber { .. } => &[robust, robust],
            RobustLoss::Tukey { .. } => &[RobustLoss::HUBER, robust],
        };
        let n_est = estimated.iter().filter(|e| **e).count();
        let mut scale = 1.0;
        for (round, &loss) in rounds.iter().enumerate() {
            // All rounds but the last run on the subset; the last polishes on all samples.
            let problem = if round + 1 < rounds.len() {
                &sub_problem
            } else {
                &full_problem
            };
            scale = if loss.is_robust() {
                problem.robust_scale(&params, 0.0, scratch)?.max(floor)
            } else if self.input.sigma.is_known() {
                1.0
            } else {
                let sums = problem.pass(
                    &params,
                    &[false; NP],
                    &Weighting {
                        loss,
                        scale: 1.0,
                        noise_bias_sigma: 0.0,
                        newton: false,
                        noise_information: false,
                    },
                );
                float::sqrt(sums.chi2 / sums.used.saturating_sub(n_est).max(1) as f64).max(floor)
            };
            let w = Weighting {
                loss,
                scale,
                noise_bias_sigma: nb
                    * if self.input.sigma.is_known() {
                        1.0
                    } else {
                        scale
                    },
                newton: true,
                noise_information: false,
            };
            let r = refine::levenberg_marquardt(
                problem,
                params,
                estimated,
                &w,
                self.options.max_iterations,
                self.prior_term.as_ref(),
            )?;
            params = r.params;
            iterations += r.iterations;
        }
        let final_loss = *rounds.last().unwrap_or(&RobustLoss::None);
        let nb_sigma = |s: f64| nb * if self.input.sigma.is_known() { 1.0 } else { s };
        if final_loss.is_robust() {
            scale = full_problem.robust_scale(&params, 0.0, scratch)?.max(floor);
        } else {
            let sums = full_problem.pass(
                &params,
                &[false; NP],
                &Weighting {
                    loss: RobustLoss::None,
                    scale: 1.0,
                    noise_bias_sigma: nb_sigma(scale),
                    newton: false,
                    noise_information: false,
                },
            );
            let dof = sums.used.saturating_sub(n_est).max(1) as f64;
            scale = float::sqrt(sums.chi2 / dof).max(floor);
        }
        if self.input.sigma.is_known() {
            scale = scale.max(1.0);
        }
        if self.options.correct_estimator_bias {
            params =
                self.without_estimator_bias(&full_problem, params, estimated, final_loss, scale);
        }
        let mut scores = BatchScores::new(SCORE_BATCHES);
        let sums = full_problem.pass_batched(
            &params,
            &[true; NP],
            &Weighting {
                loss: final_loss,
                scale,
                noise_bias_sigma: nb_sigma(scale),
                newton: false,
                noise_information: true,
            },
            Some(&mut scores),
        );
        Ok(Refined {
            params,
            variance_factor: scale * scale,
            sums,
            iterations,
            scores,
        })
    }

    /// `params` minus the estimator's second-order bias ([`bias_correction`]) with the final
    /// pass's weights; `params` unchanged where it cannot be computed.
    fn without_estimator_bias(
        &self,
        problem: &Problem<'_>,
        params: CalibrationParams,
        estimated: &[bool; 9],
        loss: RobustLoss,
        scale: f64,
    ) -> CalibrationParams {
        let known = self.input.sigma.is_known();
        let noise_factor = if known { 1.0 } else { scale };
        let w = Weighting {
            loss,
            scale,
            noise_bias_sigma: self.noise_bias_factor() * noise_factor,
            newton: false,
            noise_information: false,
        };
        let Some((shift, _)) = bias_correction::estimator_bias_shift(
            problem,
            &params,
            estimated,
            &w,
            noise_factor,
            self.prior_term.as_ref(),
        ) else {
            return params;
        };
        let mut a = params.to_array();
        for i in 0..9 {
            a[i] += shift[i];
        }
        let corrected = CalibrationParams::from_array(a);
        if corrected.is_valid() {
            corrected
        } else {
            params
        }
    }

    /// The prior covariance of the held entries (and of the reference error).
    fn held_covariance(&self, estimated: &[bool; 9]) -> Mat10 {
        let mut p = Mat10::zeros();
        for i in 0..9 {
            if !estimated[i] {
                p[(i, i)] = self.prior_std[i] * self.prior_std[i];
            }
        }
        p[(REF, REF)] = self.options.reference_sigma.variance();
        p
    }

    /// σ factors for residuals correlated in time ([`sigma::correlated_inflation`]), from the
    /// scores of [`SCORE_BATCHES`] consecutive batches of the samples that the final pass of
    /// [`Self::refine`] kept; none when there are too few.
    fn correlated_inflation(
        &self,
        scores: &BatchScores,
        mask: &[bool; NP],
        information: &Mat10,
        data_information: &Mat10,
    ) -> [f64; NP] {
        if self.input.samples.len() < SCORE_BATCHES * SCORE_BATCH_MIN_SAMPLES {
            return sigma::NO_INFLATION;
        }
        let Some(a_inv) = sigma::inverse_block(information, mask) else {
            return sigma::NO_INFLATION;
        };
        let mut data = Mat10::zeros();
        for i in 0..NP {
            for j in 0..NP {
                if mask[i] && mask[j] {
                    data[(i, j)] = data_information[(i, j)];
                }
            }
        }
        match scores.scatter(mask, &a_inv, &data) {
            Some((scatter, expected)) => {
                sigma::correlated_inflation(&a_inv, &data, &scatter, &expected, mask)
            }
            None => sigma::NO_INFLATION,
        }
    }

    fn supported(&self, information: &Mat10, estimated: &[bool; 9]) -> bool {
        self.supported_with(information, estimated, 1.0)
    }

    /// [`Self::supported`], with the inverse information multiplied by `kappa`.
    fn supported_with(&self, information: &Mat10, estimated: &[bool; 9], kappa: f64) -> bool {
        let mut mask = [false; NP];
        mask[..9].copy_from_slice(estimated);
        let Some(inv) = sigma::inverse_block(information, &mask) else {
            return false;
        };
        (0..9).all(|i| {
            !estimated[i]
                || float::sqrt(kappa * inv[(i, i)])
                    <= self.options.support_ratio * self.prior_std[i]
        })
    }

    /// The sample-count test and, with [`Options::geometry_resolution`], the geometry test: the
    /// per-sample information `F/N` (noise σ_eff² = mean σ² · variance factor) at a total
    /// relative error ε of the reference, i.e. `F⁻¹ · N · (ε·H/σ_eff)²`.
    fn supported_fit(
        &self,
        information: &Mat10,
        estimated: &[bool; 9],
        used: usize,
        variance_factor: f64,
    ) -> bool {
        if !self.supported(information, estimated) {
            return false;
        }
        match self.options.geometry_resolution {
            None => true,
            Some(eps) => {
                let se2 = (self.sigma_ms * variance_factor).max(f64::MIN_POSITIVE);
                let kappa = used as f64 * (eps * self.h_bar) * (eps * self.h_bar) / se2;
                self.supported_with(information, estimated, kappa)
            }
        }
    }

    /// Adds the MAP prior's curvature to `normal` on the estimated entries.
    fn with_prior(&self, normal: &Mat10, estimated: &[bool; 9]) -> Mat10 {
        let mut n = *normal;
        if let Some(t) = &self.prior_term {
            for i in 0..9 {
                if estimated[i] {
                    n[(i, i)] += t.inv_var[i];
                }
            }
        }
        n
    }

    /// With [`Options::map_prior`]: the estimated parameter furthest from its nominal value, if
    /// beyond [`prior::REFUSE_BEYOND_PRIOR_SIGMAS`] prior σ.
    fn outside_prior(&self, p: &CalibrationParams, estimated: &[bool; 9]) -> Option<(Param, f64)> {
        if !self.options.map_prior {
            return None;
        }
        let a = p.to_array();
        let nominal = self.options.priors.nominal.to_array();
        let mut worst: Option<(Param, f64)> = None;
        for i in 0..9 {
            if !estimated[i] {
                continue;
            }
            let d = (a[i] - nominal[i]).abs() / self.prior_std[i];
            if d > prior::REFUSE_BEYOND_PRIOR_SIGMAS && worst.is_none_or(|w| d > w.1) {
                worst = Param::from_index(i).map(|p| (p, d));
            }
        }
        worst
    }

    fn with_nominal_held(
        &self,
        start: &CalibrationParams,
        estimated: &[bool; 9],
    ) -> CalibrationParams {
        let mut p = start.to_array();
        let nominal = self.options.priors.nominal.to_array();
        for i in 0..9 {
            if !estimated[i] {
                p[i] = nominal[i];
            }
        }
        CalibrationParams::from_array(p)
    }

    fn fit(
        &self,
        model: Model,
        start: &CalibrationParams,
        scratch: &mut [f64],
    ) -> Result<Fitted, CalibError> {
        match model {
            Model::Planar => self.fit_planar(start, scratch),
            _ => {
                let estimated = model.estimated();
                let start = self.with_nominal_held(start, &estimated);
                let Refined {
                    params,
                    variance_factor: vf,
                    sums,
                    iterations,
                    scores,
                } = self.refine(ResidualKind::Full3, start, &estimated, scratch)?;
                let mut mask = [false; NP];
                mask[..9].copy_from_slice(&estimated);
                let information = self.with_prior(&sums.normal, &estimated);
                let inflate = self.correlated_inflation(&scores, &mask, &information, &sums.normal);
                let joint = sigma::consider_covariance(
                    &information,
                    &mask,
                    &self.held_covariance(&estimated),
                    &inflate,
                )
                .ok_or(CalibError::Degenerate {
                    what: "covariance: information matrix singular",
                })?;
                let honest = sums.honest_information();
                Ok(Fitted {
                    params,
                    estimated,
                    joint,
                    information3: honest,
                    after: sums.stats,
                    used: sums.used,
                    outliers: sums.outliers,
                    variance_factor: vf,
                    iterations,
                    supported: self.supported_fit(&honest, &estimated, sums.used, vf),
                    spread: spread_of(&sums.directions),
                })
            }
        }
    }

    /// The planar model: the horizontal ellipse (x0, y0, a, b, ρ) against `H_k cos I`, then the
    /// vertical bias from the 3-axis residual with c, φ, λ held, every error carried along.
    fn fit_planar(
        &self,
        start: &CalibrationParams,
        scratch: &mut [f64],
    ) -> Result<Fitted, CalibError> {
        let incl = self
            .options
            .inclination_rad
            .ok_or(CalibError::PlanarNeedsInclination)?;
        let (sin_i, cos_i) = float::sin_cos(incl);
        if cos_i < PLANAR_MIN_COS_INCLINATION {
            return Err(CalibError::InvalidOption {
                what: "planar model: the reference is (nearly) vertical",
            });
        }
        let planar_est = [true, true, false, true, true, false, true, false, false];
        let start = self.with_nominal_held(start, &Model::Planar.estimated());
        let Refined {
            params: p1,
            variance_factor: vf1,
            sums: sums1,
            iterations: it1,
            scores: scores1,
        } = self.refine(
            ResidualKind::Planar {
                cos_inclination: cos_i,
            },
            start,
            &planar_est,
            scratch,
        )?;
        let mut mask1 = [false; NP];
        mask1[..9].copy_from_slice(&planar_est);
        let mut held1 = self.held_covariance(&planar_est);
        held1[(2, 2)] = 0.0; // bias z does not enter the horizontal residual
        let information1 = self.with_prior(&sums1.normal, &planar_est);
        let inflate1 = self.correlated_inflation(&scores1, &mask1, &information1, &sums1.normal);
        let joint1 = sigma::consider_covariance(&information1, &mask1, &held1, &inflate1).ok_or(
            CalibError::Degenerate {
                what: "planar covariance: information matrix singular",
            },
        )?;
        let supported =
            self.supported_fit(&sums1.honest_information(), &planar_est, sums1.used, vf1);
        // Vertical bias: the mirror rule from the mean vertical reading, then refine it alone.
        let z_est = [false, false, true, false, false, false, false, false, false];
        let p_start = vertical_bias_start(self.input, &p1, sin_i.signum(), self.h_bar);
        let Refined {
            params: p2,
            sums: sums2,
            iterations: it2,
            scores: scores2,
            ..
        } = self.refine(ResidualKind::Full3, p_start, &z_est, scratch)?;
        let mut mask2 = [false; NP];
        mask2[..9].copy_from_slice(&z_est);
        let mut held2 = joint1;
        for j in 0..NP {
            held2[(2, j)] = 0.0;
            held2[(j, 2)] = 0.0;
        }
        let information2 = self.with_prior(&sums2.normal, &z_est);
        let inflate2 = self.correlated_inflation(&scores2, &mask2, &information2, &sums2.normal);
        let joint = sigma::consider_covariance(&information2, &mask2, &held2, &inflate2).ok_or(
            CalibError::Degenerate {
                what: "planar covariance: vertical bias undetermined",
            },
        )?;
        Ok(Fitted {
            params: p2,
            estimated: Model::Planar.estimated(),
            joint,
            information3: sums2.honest_information(),
            after: sums2.stats,
            used: sums1.used,
            outliers: sums1.outliers,
            variance_factor: vf1,
            iterations: it1 + it2,
            supported,
            spread: None,
        })
    }
}

/// Bias z such that `m_z − o_z = c·(… + cos φ cos λ·h_z)` with `h_z = sign·√(H² − h_x² − h_y²)`,
/// averaged over the samples (the mirror rule of docs §2.4); other parameters from `p`.
fn vertical_bias_start(
    input: &Input<'_>,
    p: &CalibrationParams,
    sign: f64,
    h_bar: f64,
) -> CalibrationParams {
    let shape = model::Shape::new(p);
    let n = input.samples.len();
    let mut sum = 0.0;
    for (k, m) in input.samples.iter().enumerate() {
        let h = shape.solve_lower([m[0] - p.bias.x, m[1] - p.bias.y, 0.0]);
        let big_h = input.reference.get(k);
        let hz = sign * float::sqrt((big_h * big_h - h[0] * h[0] - h[1] * h[1]).max(0.0));
        let l = &shape.l;
        sum += m[2] - (l[(2, 0)] * h[0] + l[(2, 1)] * h[1] + l[(2, 2)] * hz);
    }
    let _ = h_bar;
    let mut out = *p;
    out.bias.z = sum / n as f64;
    out
}

/// The starting point when the closed form is unusable: nominal shape, bias at the centroid,
/// the vertical bias by the mirror rule when the data are planar, refined bias-only.
fn fallback_start(
    ctx: &Context<'_, '_>,
    sv: &Survey,
    scratch: &mut [f64],
) -> (CalibrationParams, bool) {
    let options = ctx.options;
    let mut ambiguous = false;
    let mut p = options.priors.nominal;
    p.bias = Vector3::new(sv.mean[0], sv.mean[1], sv.mean[2]);
    let eig = SymmetricEigen::new(sv.cov);
    let (imin, lmin) = eig
        .eigenvalues
        .iter()
        .enumerate()
        .fold(
            (0, f64::INFINITY),
            |a, (i, &l)| if l < a.1 { (i, l) } else { a },
        );
    let vertical = eig.eigenvectors.column(imin)[2].abs();
    if lmin < PLANAR_SPREAD * sv.cov.trace() && vertical > 0.9 {
        let sign = match options.inclination_rad {
            Some(i) => i.signum(),
            None => {
                ambiguous = true;
                (sv.mean[2] - options.priors.nominal.bias.z).signum()
            }
        };
        let sign = if sign == 0.0 { 1.0 } else { sign };
        p = vertical_bias_start(ctx.input, &p, sign, ctx.h_bar);
    }
    match ctx.refine(ResidualKind::Full3, p, &Model::Bias.estimated(), scratch) {
        Ok(r) => (r.params, ambiguous),
        // The centroid is no calibration of data that do not surround it (one static pose:
        // every |h| ≈ 0); the nominal bias is at least at the right distance from the samples.
        Err(_) => {
            let mut nominal = options.priors.nominal;
            nominal.scale = p.scale;
            nominal.misalignment_rad = p.misalignment_rad;
            match ctx.refine(
                ResidualKind::Full3,
                nominal,
                &Model::Bias.estimated(),
                scratch,
            ) {
                Ok(r) => (r.params, ambiguous),
                Err(_) => (nominal, ambiguous),
            }
        }
    }
}

/// Mean calibrated z component of the samples under `p`.
fn mean_vertical(input: &Input<'_>, p: &CalibrationParams) -> f64 {
    let mut sum = 0.0;
    for m in input.samples {
        let h = p.correct(&Vector3::new(m[0], m[1], m[2]));
        if h.z.is_finite() {
            sum += h.z;
        }
    }
    sum / input.samples.len().max(1) as f64
}

/// True when the samples' smallest spread is (nearly) along the sensor z axis and small: the
/// sensor turned about its (nearly vertical) z axis only.
fn is_level_yaw_only(sv: &Survey) -> bool {
    let eig = SymmetricEigen::new(sv.cov);
    let (imin, lmin) = eig
        .eigenvalues
        .iter()
        .enumerate()
        .fold(
            (0, f64::INFINITY),
            |a, (i, &l)| if l < a.1 { (i, l) } else { a },
        );
    lmin < PLANAR_SPREAD * sv.cov.trace() && eig.eigenvectors.column(imin)[2].abs() > 0.9
}

/// Eigenvalues (ascending) of the covariance of the calibrated field's directions
/// `Σ (u − ū)(u − ū)ᵀ/N`: 1/3 each for a full sphere, ≈ 0 for
/// the smallest when the directions sweep a cone or a plane (yaw-only motion, one axis).
fn direction_spread(input: &Input<'_>, p: &CalibrationParams) -> [f64; 3] {
    let shape = model::Shape::new(p);
    let mut sums = refine::DirectionSums::new();
    for m in input.samples {
        let h = shape.solve_lower([m[0] - p.bias.x, m[1] - p.bias.y, m[2] - p.bias.z]);
        let norm = Vector3::new(h[0], h[1], h[2]).norm();
        if norm > 0.0 && norm.is_finite() {
            sums.push(&h);
        }
    }
    spread_of(&sums).unwrap_or([0.0; 3])
}

/// The eigenvalues (ascending) of [`direction_spread`] from its sums; `None` without samples.
fn spread_of(sums: &refine::DirectionSums) -> Option<[f64; 3]> {
    if sums.n == 0 {
        return None;
    }
    let mean = sums.sum / sums.n as f64;
    let cov = sums.outer / sums.n as f64 - mean * mean.transpose();
    let e = SymmetricEigen::new(cov).eigenvalues;
    let mut out = [e[0], e[1], e[2]];
    out.sort_unstable_by(f64::total_cmp);
    Some(out)
}

/// Runs independent pieces of [`calibrate_with`]'s work (the time-block fits of
/// [`Options::stability_blocks`]): the caller decides where, as this crate has no threads.
/// Each piece is a pure function of its item, so every schedule gives the same bits.
pub trait Parallel: Sync {
    /// Calls `f` once on every item of `items`, in any order, possibly on several threads at
    /// once.
    fn for_each<T: Send, F: Fn(&mut T) + Sync>(&self, items: &mut [T], f: F);
}

/// [`Parallel`] on the calling thread, one item after the other ([`calibrate`]'s).
#[derive(Clone, Copy, Debug, Default)]
pub struct Serial;

impl Parallel for Serial {
    fn for_each<T: Send, F: Fn(&mut T) + Sync>(&self, items: &mut [T], f: F) {
        items.iter_mut().for_each(f);
    }
}

/// Calibrates `input`: see the module documentation for the pipeline. `scratch` must hold at
/// least [`scratch_len`]`(N)` values when the robust loss is on (it is overwritten).
pub fn calibrate(
    input: &Input<'_>,
    options: &Options,
    scratch: &mut [f64],
) -> Result<Calibration, CalibError> {
    calibrate_with(input, options, scratch, &Serial)
}

/// [`calibrate`], with the time blocks' fits (independent of each other, each on its own part
/// of the samples and of `scratch`) run by `parallel`: the result is the same bit for bit.
pub fn calibrate_with<P: Parallel>(
    input: &Input<'_>,
    options: &Options,
    scratch: &mut [f64],
    parallel: &P,
) -> Result<Calibration, CalibError> {
    let sv = survey(input, options)?;
    let n = input.samples.len();
    if options.robust.is_robust() && scratch.len() < n {
        return Err(CalibError::ScratchTooSmall {
            got: scratch.len(),
            need: n,
        });
    }
    let h_bar = sv.h_bar;
    let pr = &options.priors;
    let bias_std = pr.bias_std.unwrap_or(0.1 * h_bar);
    let prior_std = [
        bias_std,
        bias_std,
        bias_std,
        pr.scale_std,
        pr.scale_std,
        pr.scale_std,
        pr.misalignment_std_rad,
        pr.misalignment_std_rad,
        pr.misalignment_std_rad,
    ];
    let stride = n.div_ceil(SUBSET_SAMPLES).max(1);
    let prior_term = options.map_prior.then(|| refine::PriorTerm {
        nominal: pr.nominal.to_array(),
        inv_var: prior_std.map(|s| 1.0 / (s * s)),
    });
    let sigma_ms = match input.sigma {
        Sigmas::Unknown => 1.0,
        Sigmas::Constant(s) => s * s,
        Sigmas::PerSample(v) => v.iter().map(|s| s * s).sum::<f64>() / v.len().max(1) as f64,
    };
    if options.stability_blocks == 1 || options.stability_blocks > MAX_BLOCKS {
        return Err(CalibError::InvalidOption {
            what: "stability_blocks must be 0 (off) or 2..=16",
        });
    }
    if let Some(e) = options.geometry_resolution
        && (!(e > 0.0) || !e.is_finite())
    {
        return Err(CalibError::InvalidOption {
            what: "geometry_resolution must be finite and positive",
        });
    }
    let ctx = Context {
        input,
        options,
        stride,
        h_bar,
        prior_std,
        prior_term,
        sigma_ms,
    };

    // Linear step on the quadric, in constant memory.
    let mut scatter = QuadricScatter::new(sv.mean, sv.rms_radius);
    scatter.accumulate_all(input.samples, |k| {
        let s = input.sigma.get(k);
        1.0 / (s * s)
    });
    let linear = scatter
        .fit()
        .and_then(|q| extract::extract(&q, h_bar))
        .ok()
        .filter(CalibrationParams::is_valid);

    // Starting point: the closed form, unless it is not an ellipsoid or the full model is not
    // even nearly determined at it (poses, yaw-only data): then the nominal shape at the
    // centroid, with the mirror rule for the vertical bias of planar data.
    let screen_scale_cell = core::cell::Cell::new(1.0);
    let screen_at =
        |p: &CalibrationParams, scratch: &mut [f64]| -> Result<refine::PassSums, CalibError> {
            let problem = ctx.subset_problem(ResidualKind::Full3);
            let mut scale = if options.robust.is_robust() {
                problem
                    .robust_scale(p, 0.0, scratch)?
                    .max(ctx.scale_floor())
            } else {
                1.0
            };
            if input.sigma.is_known() {
                scale = scale.max(1.0);
            }
            screen_scale_cell.set(scale);
            let mut sums = problem.pass(
                p,
                &[true; NP],
                &Weighting {
                    loss: RobustLoss::None,
                    scale,
                    noise_bias_sigma: 0.0,
                    newton: false,
                    noise_information: true,
                },
            );
            // The subset's information, scaled up to all samples.
            sums.normal *= ctx.stride as f64;
            sums.noise_normal *= ctx.stride as f64;
            // Screening judges observability: only the geometry's information counts.
            sums.normal = sums.honest_information();
            Ok(sums)
        };
    let mut mirror_ambiguous = false;
    let mut start_and_screen = None;
    // Nearly level yaw-only data (a road) with a known inclination: the closed form may sit on
    // the mirror solution (vertical field flipped), which the magnitude cannot tell apart; then
    // the mirror rule of the fallback start (the inclination's sign) is used instead.
    let wrong_mirror = |p: &CalibrationParams| match options.inclination_rad {
        Some(i) if is_level_yaw_only(&sv) => mean_vertical(input, p) * float::sin(i) < 0.0,
        _ => false,
    };
    if let Some(p) = linear.filter(|p| !wrong_mirror(p)) {
        let screen = screen_at(&p, scratch)?;
        let screen_scale = screen_scale_cell.get();
        let vf = screen_scale * screen_scale;
        if ctx.supported_fit(
            &screen.normal,
            &Model::Full.estimated(),
            screen.used * ctx.stride,
            vf,
        ) {
            start_and_screen = Some((p, screen));
        }
    }
    let (start, screen) = match start_and_screen {
        Some(s) => s,
        None => {
            let (p, ambiguous) = fallback_start(&ctx, &sv, scratch);
            mirror_ambiguous = ambiguous;
            (p, screen_at(&p, scratch)?)
        }
    };

    let candidates: &[Model] = match options.model {
        ModelChoice::Auto => {
            // A (nearly) vertical reference (an accelerometer) has no horizontal ellipse.
            if options
                .inclination_rad
                .is_some_and(|i| float::cos(i) >= PLANAR_MIN_COS_INCLINATION)
            {
                &[
                    Model::Full,
                    Model::Scale,
                    Model::Planar,
                    Model::Horizontal,
                    Model::Bias,
                ]
            } else {
                &[Model::Full, Model::Scale, Model::Bias]
            }
        }
        ModelChoice::Fixed(m) => match m {
            Model::Full => &[Model::Full],
            Model::Scale => &[Model::Scale],
            Model::Bias => &[Model::Bias],
            Model::Planar => &[Model::Planar],
            Model::Horizontal => &[Model::Horizontal],
        },
    };
    let mut last_refused = Model::Bias;
    // The last model fitted but not supported: its solution is where its refusal is judged.
    let mut refused_fit: Option<(Model, Fitted)> = None;
    let mut chosen: Option<(Model, Fitted, Stability)> = None;
    let mut refused: [Option<(Model, Refusal)>; 5] = [None; 5];
    let mut n_refused = 0usize;
    // The last candidate's refusal when it was not a plain lack of support.
    let mut hard_refusal: Option<CalibError> = None;
    for &model in candidates {
        last_refused = model;
        hard_refusal = None;
        let mut refuse = |r: Refusal| {
            if n_refused < refused.len() {
                refused[n_refused] = Some((model, r));
                n_refused += 1;
            }
        };
        if model != Model::Planar {
            let mut mask = [false; NP];
            mask[..9].copy_from_slice(&model.estimated());
            if sigma::inverse_block(&screen.normal, &mask).is_none() {
                refuse(Refusal::NotSupported);
                continue;
            }
        }
        let mut fitted = ctx.fit(model, &start, scratch);
        // Far outside the prior from the closed-form start (a mirror or a far local minimum
        // of the magnitude): try once more from the nominal calibration, the prior's centre.
        if let Ok(f) = &fitted
            && f.supported
            && ctx.outside_prior(&f.params, &f.estimated).is_some()
            && let Ok(g) = ctx.fit(model, &options.priors.nominal, scratch)
            && g.supported
            && ctx.outside_prior(&g.params, &g.estimated).is_none()
        {
            fitted = Ok(g);
        }
        match fitted {
            Ok(f) if f.supported => {
                if let Some((param, d)) = ctx.outside_prior(&f.params, &f.estimated) {
                    refuse(Refusal::OutsidePrior {
                        param,
                        prior_sigmas: d,
                    });
                    hard_refusal = Some(CalibError::OutsidePrior {
                        model,
                        param,
                        value: f.params.to_array()[param.index()],
                        prior_sigmas: d,
                    });
                    continue;
                }
                let mut st = block_check(&ctx, model, &f, scratch, parallel);
                let mut f = f;
                if model == Model::Bias {
                    st.passed = true;
                    if st.fitted >= 2
                        && st.max_disagreement_sigmas.is_finite()
                        && st.max_disagreement_sigmas > BLOCK_MAX_Z
                    {
                        carry_block_scatter(&ctx, &mut f, &mut st);
                    }
                }
                if !st.passed {
                    refuse(Refusal::Unstable {
                        // Infinite: too few blocks determine the model (see its Display).
                        disagreement_sigmas: if 2 * st.fitted < st.blocks && !st.one_stretch {
                            f64::INFINITY
                        } else {
                            st.max_disagreement_sigmas
                        },
                        prediction_ratio: st.max_prediction_ratio,
                        level_shift_sigmas: st.max_level_shift_sigmas,
                        one_stretch: st.one_stretch,
                    });
                    hard_refusal = Some(CalibError::Unstable {
                        model,
                        stability: st,
                    });
                    continue;
                }
                chosen = Some((model, f, st));
                break;
            }
            Ok(f) => {
                refuse(Refusal::NotSupported);
                refused_fit = Some((model, f));
            }
            Err(
                e @ (CalibError::ScratchTooSmall { .. }
                | CalibError::PlanarNeedsInclination
                | CalibError::InvalidOption { .. }),
            ) => {
                return Err(e);
            }
            Err(_) => refuse(Refusal::NotSupported),
        }
    }
    let prior_dimensionless = {
        let mut p = prior_std;
        for v in p.iter_mut().take(3) {
            *v /= h_bar;
        }
        p
    };
    let Some((model, fitted, stability)) = chosen else {
        if let Some(e) = hard_refusal {
            return Err(e);
        }
        let (info, at, spread) = match &refused_fit {
            Some((m, f)) if *m == last_refused => (f.information3, f.params, f.spread),
            _ => (screen.normal, start, None),
        };
        let spread = spread.unwrap_or_else(|| direction_spread(input, &at));
        // The report of the refused model: its own parameters, the others held.
        let mut held = last_refused.estimated();
        for h in held.iter_mut() {
            *h = !*h;
        }
        let observability = observability::analyse(
            &info,
            h_bar,
            &prior_dimensionless,
            options.support_ratio,
            spread,
            &held,
        );
        if linear.is_none()
            && matches!(
                options.model,
                ModelChoice::Fixed(Model::Full | Model::Scale)
            )
            && observability.rank < 3
        {
            return Err(CalibError::Degenerate {
                what: "samples coplanar or too few directions",
            });
        }
        return Err(CalibError::NotObservable {
            model: last_refused,
            observability,
        });
    };
    // Summed by the fit's final pass (the 3-axis models), else a pass of its own.
    let spread = fitted
        .spread
        .unwrap_or_else(|| direction_spread(input, &fitted.params));
    let observability = observability::analyse(
        &fitted.information3,
        h_bar,
        &prior_dimensionless,
        options.support_ratio,
        spread,
        &[false; 9],
    );
    // σ: the fit's covariance, its data part already scaled for residuals correlated in time
    // (the score batches of `Context::fit`). The blocks' scatter is not applied on top: blocks
    // differ in geometry, so their scatter also carries the held parameters' errors, which the
    // covariance holds already as consider terms (scaling the whole covariance by it would
    // also break the correlations through which those errors cancel at the run's own poses).
    let covariance = SMatrix::<f64, 9, 9>::from_fn(|i, j| fitted.joint[(i, j)]);
    let std: [f64; 9] = core::array::from_fn(|i| float::sqrt(covariance[(i, i)].max(0.0)));
    let held_because = if model == Model::Full {
        HeldReason::None
    } else if options.model == ModelChoice::Auto {
        HeldReason::NotSupported
    } else {
        HeldReason::NotInModel
    };
    Ok(Calibration {
        params: fitted.params,
        model,
        estimated: fitted.estimated,
        held_because,
        std,
        covariance,
        observability,
        residual_before: sv.before,
        residual_after: fitted.after,
        samples: fitted.used,
        outliers: fitted.outliers,
        variance_factor: fitted.variance_factor,
        iterations: fitted.iterations,
        reference_mean: h_bar,
        mirror_ambiguous: mirror_ambiguous && model != Model::Full && model != Model::Scale,
        stability,
        refused,
    })
}

/// Most blocks of [`Options::stability_blocks`].
const MAX_BLOCKS: usize = 16;

/// A block's estimate may differ from the blocks' mean by this many combined σ.
const BLOCK_MAX_Z: f64 = 4.0;

/// A block's estimate may predict its neighbour's magnitudes this much worse (spread of the
/// residual, de-meaned rms) than a right model is expected to: the whole run's fit there,
/// with the block's own estimation error allowed for ([`Stability::max_prediction_excess`]).
const BLOCK_MAX_PREDICTION: f64 = 1.5;

/// Whether a prediction of a held-out block passes: its spread within
/// [`BLOCK_MAX_PREDICTION`] of what a right model's is expected to be, its level within
/// [`BLOCK_MAX_Z`] reference σ.
fn prediction_passes(st: &Stability) -> bool {
    st.max_prediction_excess <= BLOCK_MAX_PREDICTION && st.max_level_shift_sigmas <= BLOCK_MAX_Z
}

/// The reference's σ in the data unit (0: taken as exact).
fn reference_std(options: &Options, h_bar: f64) -> f64 {
    match options.reference_sigma {
        ReferenceSigma::None => 0.0,
        ReferenceSigma::Relative(s) => s * h_bar,
        ReferenceSigma::Absolute(s) => s,
    }
}

/// The bias model whose time blocks disagree: their scatter goes into σ (each bias row and
/// column of the covariance scaled by its Birge ratio, which keeps the correlations); a bias
/// then not determined (σ above `support_ratio ×` its prior) leaves nothing estimated: every
/// parameter at nominal with its prior σ (see [`Stability::scatter_in_sigma`]).
fn carry_block_scatter(ctx: &Context<'_, '_>, f: &mut Fitted, st: &mut Stability) {
    st.scatter_in_sigma = true;
    let mut determined = true;
    for i in 0..3 {
        if !f.estimated[i] {
            continue;
        }
        let s = float::sqrt(f.joint[(i, i)].max(0.0));
        let r = if s > 0.0 {
            (st.scatter_std[i] / s).max(1.0)
        } else {
            1.0
        };
        for j in 0..NP {
            f.joint[(i, j)] *= r;
            f.joint[(j, i)] *= r;
        }
        if float::sqrt(f.joint[(i, i)].max(0.0)) > ctx.options.support_ratio * ctx.prior_std[i] {
            determined = false;
        }
    }
    if determined {
        return;
    }
    let reference_var = f.joint[(REF, REF)];
    f.params = ctx.options.priors.nominal;
    f.estimated = [false; 9];
    f.joint = Mat10::zeros();
    for i in 0..9 {
        f.joint[(i, i)] = ctx.prior_std[i] * ctx.prior_std[i];
    }
    f.joint[(REF, REF)] = reference_var;
    f.after = residual_stats(ctx.input, &f.params);
    f.outliers = 0;
}

/// Mean, standard deviation and largest magnitude of the radial residual of `input` under `p`.
fn residual_stats(input: &Input<'_>, p: &CalibrationParams) -> ResidualStats {
    let (mut n, mut mean, mut m2, mut max_abs) = (0usize, 0.0, 0.0, 0.0f64);
    for (k, m) in input.samples.iter().enumerate() {
        let r = p.correct(&Vector3::new(m[0], m[1], m[2])).norm() - input.reference.get(k);
        if !r.is_finite() {
            continue;
        }
        n += 1;
        let delta = r - mean;
        mean += delta / n as f64;
        m2 += delta * (r - mean);
        max_abs = max_abs.max(r.abs());
    }
    ResidualStats {
        mean,
        std: if n > 1 {
            float::sqrt(m2 / (n as f64 - 1.0))
        } else {
            0.0
        },
        max_abs,
        samples: n,
    }
}

/// The samples `a..e` of `input`.
fn sub_input<'a>(input: &Input<'a>, a: usize, e: usize) -> Input<'a> {
    Input {
        samples: &input.samples[a..e],
        reference: match input.reference {
            Magnitudes::PerSample(h) => Magnitudes::PerSample(&h[a..e]),
            c => c,
        },
        sigma: match input.sigma {
            Sigmas::PerSample(s) => Sigmas::PerSample(&s[a..e]),
            c => c,
        },
    }
}

/// Mean and de-meaned rms (spread) of the radial residual of `input` under `p` (infinite
/// when no residual is finite): [`residual_stats`]' mean, and its sample standard deviation
/// taken back to the population's.
fn level_and_spread(input: &Input<'_>, p: &CalibrationParams) -> (f64, f64) {
    let s = residual_stats(input, p);
    if s.samples == 0 {
        (f64::INFINITY, f64::INFINITY)
    } else {
        let n = s.samples as f64;
        (s.mean, s.std * float::sqrt((n - 1.0) / n))
    }
}

/// rms of the radial residual of `input` under `p`.
fn rms_residual(input: &Input<'_>, p: &CalibrationParams) -> f64 {
    let mut sum = 0.0;
    let mut n = 0usize;
    for (k, m) in input.samples.iter().enumerate() {
        let h = p.correct(&Vector3::new(m[0], m[1], m[2])).norm();
        let r = h - input.reference.get(k);
        if r.is_finite() {
            sum += r * r;
            n += 1;
        }
    }
    if n == 0 {
        f64::INFINITY
    } else {
        float::sqrt(sum / n as f64)
    }
}

/// The block-split check of `model` ([`Options::stability_blocks`]).
///
/// The blocks must each hold the run's geometry: a table cycles through its poses in minutes,
/// and a block shorter than a cycle sees only some of them, so whether a quarter of a run
/// determines the model depends on how long the run is, not on what the run can determine.
/// So when fewer than half of the configured blocks determine the model on their own, the
/// run is split into fewer, longer blocks (down to two halves, each of which must determine
/// it): the split is then into the shortest parts that each cover the geometry. The verdict
/// (agreement and neighbour prediction) is that of the first split with enough voters; a
/// split is never chosen because it agrees better.
///
/// A run with no such split is shorter than two cycles of its geometry. If no block of any
/// split determines the model on its own, the whole run's geometry is needed: the model
/// stands on the whole run's Fisher matrix, unchecked by blocks (there is no second estimate
/// to compare). If some block does, the model's support lies in one stretch of the run (a
/// vehicle's heading geometry is in its turns, which are short): the check is then the
/// held-out one ([`one_stretch_check`]), on the finest split in which a block determines
/// the model: each such block's estimate must predict *every* other block's magnitudes (in
/// spread within [`BLOCK_MAX_PREDICTION`] of the whole fit's, in level within
/// [`BLOCK_MAX_Z`] reference σ) and agree with the whole run's fit within [`BLOCK_MAX_Z`]
/// combined σ. Where the support lies does not decide; whether it predicts the rest does.
fn block_check<P: Parallel>(
    ctx: &Context<'_, '_>,
    model: Model,
    fitted: &Fitted,
    scratch: &mut [f64],
    parallel: &P,
) -> Stability {
    let configured = ctx.options.stability_blocks;
    let (first, first_fits) = block_check_in(ctx, model, fitted, scratch, configured, parallel);
    if configured < 2 || (2 * first.fitted >= configured && first.fitted >= 2) {
        return first;
    }
    // The finest split in which some block determines the model on its own.
    let mut finest = (first.fitted > 0).then_some((first, first_fits));
    let mut halves = first;
    for k in (2..configured).rev() {
        let (st, fits) = block_check_in(ctx, model, fitted, scratch, k, parallel);
        if 2 * st.fitted >= k && st.fitted >= 2 {
            return st;
        }
        if finest.is_none() && st.fitted > 0 {
            finest = Some((st, fits));
        }
        halves = st;
    }
    match finest {
        Some((st, fits)) => one_stretch_check(ctx, fitted, st, &fits),
        // No block determines the model on its own: the whole run's geometry decides.
        None => Stability {
            passed: true,
            max_disagreement_sigmas: 0.0,
            ..halves
        },
    }
}

/// The check of a model whose support lies in one stretch of the run: `st` and `fits` are
/// the finest split in which fewer than half of the blocks, but at least one, determine it.
///
/// Each such block's estimate predicts every other block's magnitudes (held-out data, not
/// only its neighbour's; [`held_out_prediction`]) and is compared with the whole run's fit,
/// parameter by parameter, in the combined σ of the blocks' agreement test (the block's
/// Fisher σ and the prior's share). Physics: the whole run's Fisher matrix has decided that
/// the run determines the model; what the blocks can still say is whether the estimate from
/// the part that sees the geometry holds for the parts that do not. A change of the sensor
/// after the turn (soft iron moved, a scale or ρ change) shows in the spread of the residual
/// over the other blocks' directions, as far as they have any; on a block at one heading
/// every model error is a level, confounded with the local field's change (the reference σ)
/// — a limit of what the data show, not of the test.
fn one_stretch_check(
    ctx: &Context<'_, '_>,
    fitted: &Fitted,
    mut st: Stability,
    fits: &BlockFits,
) -> Stability {
    let k = st.blocks;
    let (mut ratio, mut excess, mut shift, mut z) = (0.0f64, 0.0f64, 0.0f64, 0.0f64);
    for b in (0..k).filter(|b| fits.ok[*b]) {
        let pb = CalibrationParams::from_array(fits.est[b]);
        for o in (0..k).filter(|o| *o != b) {
            if let Some(p) = held_out_prediction(ctx, fitted, &pb, &fits.cov[b], b, o, k) {
                ratio = ratio.max(p.ratio);
                excess = excess.max(p.excess);
                shift = shift.max(p.shift);
            }
        }
        let whole = fitted.params.to_array();
        for i in (0..9).filter(|i| fitted.estimated[*i]) {
            let share = ctx.options.support_ratio * ctx.prior_std[i];
            let sd = fits.sd[b][i];
            let zi = (fits.est[b][i] - whole[i]).abs() / float::sqrt(sd * sd + share * share);
            // NaN (a non-finite σ) counts as a disagreement.
            z = if zi.is_nan() {
                f64::INFINITY
            } else {
                z.max(zi)
            };
        }
    }
    st.one_stretch = true;
    st.max_prediction_ratio = st.max_prediction_ratio.max(ratio);
    st.max_prediction_excess = st.max_prediction_excess.max(excess);
    st.max_level_shift_sigmas = st.max_level_shift_sigmas.max(shift);
    // With two voters or more their agreement with each other was judged too (finite then).
    st.max_disagreement_sigmas = if st.fitted >= 2 {
        st.max_disagreement_sigmas.max(z)
    } else {
        z
    };
    st.passed = st.max_disagreement_sigmas <= BLOCK_MAX_Z && prediction_passes(&st);
    st
}

/// The estimates of one split's blocks ([`block_check_in`]): parameters, their σ, and which
/// blocks determined the model on their own (the voters).
struct BlockFits {
    est: [[f64; 9]; MAX_BLOCKS],
    sd: [[f64; 9]; MAX_BLOCKS],
    /// Each block's covariance of the nine parameters (its fit's).
    cov: [SMatrix<f64, 9, 9>; MAX_BLOCKS],
    ok: [bool; MAX_BLOCKS],
}

/// One block's estimate predicting another block's magnitudes ([`held_out_prediction`]).
struct Prediction {
    /// The predicted spread over the whole fit's there (see [`Stability::max_prediction_ratio`]).
    ratio: f64,
    /// The predicted spread over the spread expected of a right model
    /// ([`Stability::max_prediction_excess`]).
    excess: f64,
    /// The level change in the reference's σ ([`Stability::max_level_shift_sigmas`]).
    shift: f64,
}

/// Block `b`'s estimate `pb` (its fit's covariance `cb`) predicting block `o`'s magnitudes
/// (held-out data) in a split into `k`: the spread ratio, the same over the spread a right
/// model is expected to give, and the level shift in the reference's σ (with the reference
/// taken as exact, the plain rms ratios and 0). `None` when `o` holds no samples.
///
/// A block's fit pins the |h| level to the reference field where the block was taken;
/// another place's field differs from the reference by the local anomaly's change, which the
/// reference σ already stands for (IGRF against the local field,
/// `geomag::IGRF_LOCAL_SIGMA_NT`): a level difference within `BLOCK_MAX_Z` of it is the field
/// changing from place to place, not a calibration error. A wrong model shows in the spread
/// over the held-out directions. Physics, not tuning: on the 380 s street run of seed 33,
/// |B| − |IGRF| per quarter is +169/+180/+180/+190 nT, and block 3 predicting block 0 shifted
/// the mean by −20.9 nT (0.2 σ of 92.9 nT) with a spread ratio of 0.90; the plain rms (1.70×
/// the fit's) refused the horizontal model that the 120 s and 1200 s runs choose. With the
/// reference taken as exact (σ 0) a level difference cannot be the reference's: it is judged
/// with the spread, in the plain rms.
///
/// The spread is judged against what a right model gives (the `excess`): the prediction's
/// residual is the fit's plus `J (p_fit − p_b)`, and the block's estimate differs from the
/// whole fit's with covariance `C_b − C_fit` (the whole fit holds the block: the difference
/// of a subset's estimate from the efficient one, as in Hausman's test; the consider terms,
/// the held parameters' and the reference level's errors, are common to both estimates and
/// cancel in it), so on block `o` it adds `tr(S_o (C_b − C_fit))` to the residual's mean
/// square (`S_o` the de-meaned second moment of the residual's Jacobian over `o`; not
/// de-meaned with the reference exact). The cross term with the fit's in-sample residual
/// (its leverage on `o`, of the order of the fit's own white-noise error) is left out, which
/// errs towards refusing. Not `C_b` alone or `C_b + C_fit`: they count the common consider
/// terms and the whole fit's score-batch inflation, which a wrong model's misfit raises, and
/// with either the sensor-change controls of `block_tests` were accepted. `C_b`
/// carries what the block's data do not average out (the score batches' scatter, so also a
/// field that changes along the road under a short turn: the block's estimate absorbs that
/// stretch's field and mis-predicts elsewhere by as much as its σ says). A wrong model (a
/// sensor that changed) mis-predicts beyond its σ.
fn held_out_prediction(
    ctx: &Context<'_, '_>,
    fitted: &Fitted,
    pb: &CalibrationParams,
    cb: &SMatrix<f64, 9, 9>,
    b: usize,
    o: usize,
    k: usize,
) -> Option<Prediction> {
    let n = ctx.input.samples.len();
    let (a, e) = (o * n / k, (o + 1) * n / k);
    if a >= e {
        return None;
    }
    let sub = sub_input(ctx.input, a, e);
    let floor = 1e-9 * ctx.h_bar;
    let ref_std = reference_std(ctx.options, ctx.h_bar);
    let de_mean = ref_std > 0.0;
    let added = expected_misprediction(ctx, fitted, cb, &sub, de_mean);
    if de_mean {
        let (_, fit_spread) = level_and_spread(&sub, &fitted.params);
        let (mean, spread) = level_and_spread(&sub, pb);
        let (a_own, e_own) = (b * n / k, (b + 1) * n / k);
        let (own_mean, _) = level_and_spread(&sub_input(ctx.input, a_own, e_own), pb);
        let fit_spread = fit_spread.max(floor);
        // The level change from the block's place to the other's, as the block's estimate
        // sees it (its mean residual there less its own).
        Some(Prediction {
            ratio: spread / fit_spread,
            excess: spread / float::sqrt(fit_spread * fit_spread + added),
            shift: (mean - own_mean).abs() / ref_std,
        })
    } else {
        let fit_rms = rms_residual(&sub, &fitted.params).max(floor);
        let rms = rms_residual(&sub, pb);
        Some(Prediction {
            ratio: rms / fit_rms,
            excess: rms / float::sqrt(fit_rms * fit_rms + added),
            shift: 0.0,
        })
    }
}

/// What a block's estimation error (covariance `cb`, less the whole fit's) is expected to add
/// to the mean square of the residual over `sub` ([`held_out_prediction`]): `tr(S (C_b −
/// C_fit))` over the estimated parameters, `S` the second moment of the residual's Jacobian at
/// the whole fit's solution (de-meaned when `de_mean`). Never negative; 0 when not finite.
fn expected_misprediction(
    ctx: &Context<'_, '_>,
    fitted: &Fitted,
    cb: &SMatrix<f64, 9, 9>,
    sub: &Input<'_>,
    de_mean: bool,
) -> f64 {
    let problem = Problem {
        samples: sub.samples,
        reference: sub.reference,
        sigma: sub.sigma,
        kind: ResidualKind::Full3,
        reference_sigma: ctx.options.reference_sigma,
        stride: 1,
    };
    let est = fitted.estimated;
    let mut count = 0usize;
    let mut sum = [0.0f64; 9];
    let mut moment = SMatrix::<f64, 9, 9>::zeros();
    problem.for_each_sample(&fitted.params, 0.0, |_, r, _, jac| {
        if !r.is_finite() || jac[..9].iter().any(|v| !v.is_finite()) {
            return;
        }
        count += 1;
        for i in (0..9).filter(|i| est[*i]) {
            sum[i] += jac[i];
            for j in (0..9).filter(|j| est[*j]) {
                moment[(i, j)] += jac[i] * jac[j];
            }
        }
    });
    if count == 0 {
        return 0.0;
    }
    let m = count as f64;
    let mut added = 0.0;
    for i in (0..9).filter(|i| est[*i]) {
        for j in (0..9).filter(|j| est[*j]) {
            let mut s = moment[(i, j)] / m;
            if de_mean {
                s -= (sum[i] / m) * (sum[j] / m);
            }
            added += s * (cb[(i, j)] - fitted.joint[(i, j)]);
        }
    }
    if added.is_finite() {
        added.max(0.0)
    } else {
        0.0
    }
}

/// One time block's share of [`block_check_in`]: its samples `range`, its part of the
/// scratch, and what it found.
struct BlockJob<'s> {
    block: usize,
    range: (usize, usize),
    scratch: &'s mut [f64],
    /// The block's estimate, its σ and its covariance, when it determines the model on its
    /// own (a voter).
    #[allow(clippy::type_complexity)]
    fit: Option<([f64; 9], [f64; 9], SMatrix<f64, 9, 9>)>,
    /// A voter's estimate predicting its neighbour's magnitudes (held-out data). The neighbour
    /// is a real one (b + 1; b − 1 for the last block): no wrap from the last block to the
    /// first, on a road the run's two furthest-apart places.
    prediction: Option<Prediction>,
}

/// Fits `job`'s block of a split into `k` from the whole run's solution, and when it votes,
/// its prediction of its neighbour.
fn block_job(
    ctx: &Context<'_, '_>,
    model: Model,
    fitted: &Fitted,
    k: usize,
    job: &mut BlockJob<'_>,
) {
    let (a, e) = job.range;
    if e - a < ctx.options.min_samples.max(10) {
        return;
    }
    let sub = sub_input(ctx.input, a, e);
    let bctx = Context {
        input: &sub,
        options: ctx.options,
        stride: (e - a).div_ceil(SUBSET_SAMPLES).max(1),
        h_bar: ctx.h_bar,
        prior_std: ctx.prior_std,
        prior_term: ctx.prior_term,
        sigma_ms: ctx.sigma_ms,
    };
    // A block that cannot determine the model on its own (too few poses) has no vote.
    let Ok(f) = bctx.fit(model, &fitted.params, job.scratch) else {
        return;
    };
    if !f.supported {
        return;
    }
    let est = f.params.to_array();
    if !est.iter().all(|v| v.is_finite()) {
        return;
    }
    let sd: [f64; 9] = core::array::from_fn(|i| float::sqrt(f.joint[(i, i)].max(0.0)));
    let cov = SMatrix::<f64, 9, 9>::from_fn(|i, j| f.joint[(i, j)]);
    let b = job.block;
    let next = if b + 1 < k { b + 1 } else { b - 1 };
    let pb = CalibrationParams::from_array(est);
    job.prediction = held_out_prediction(ctx, fitted, &pb, &cov, b, next, k);
    job.fit = Some((est, sd, cov));
}

/// The block-split check of `model` in `k` consecutive time blocks, and the blocks'
/// estimates.
fn block_check_in<P: Parallel>(
    ctx: &Context<'_, '_>,
    model: Model,
    fitted: &Fitted,
    scratch: &mut [f64],
    k: usize,
    parallel: &P,
) -> (Stability, BlockFits) {
    let mut st = Stability {
        blocks: k,
        passed: true,
        ..Stability::default()
    };
    let mut fits = BlockFits {
        est: [[0.0; 9]; MAX_BLOCKS],
        sd: [[0.0; 9]; MAX_BLOCKS],
        cov: [SMatrix::<f64, 9, 9>::zeros(); MAX_BLOCKS],
        ok: [false; MAX_BLOCKS],
    };
    if k < 2 {
        return (st, fits);
    }
    let n = ctx.input.samples.len();
    // Each block's fit and its prediction of its neighbour, on the block's own part of
    // `scratch` (its robust scale's medians need as many values as it has samples; the parts
    // are disjoint, so the blocks are independent and `parallel` may run them at once).
    let mut rest = scratch;
    let mut jobs: [BlockJob<'_>; MAX_BLOCKS] = core::array::from_fn(|b| {
        let (a, e) = if b < k {
            (b * n / k, (b + 1) * n / k)
        } else {
            (0, 0)
        };
        let all = core::mem::take(&mut rest);
        let len = (e - a).min(all.len());
        let (part, tail) = all.split_at_mut(len);
        rest = tail;
        BlockJob {
            block: b,
            range: (a, e),
            scratch: part,
            fit: None,
            prediction: None,
        }
    });
    parallel.for_each(&mut jobs[..k], |job| block_job(ctx, model, fitted, k, job));
    let BlockFits { est, sd, cov, ok } = &mut fits;
    for job in &jobs[..k] {
        if let Some((e, s, c)) = &job.fit {
            let b = job.block;
            est[b] = *e;
            sd[b] = *s;
            cov[b] = *c;
            ok[b] = true;
        }
    }
    let m = ok.iter().filter(|o| **o).count();
    st.fitted = m;
    // At least half of the run's blocks must determine the model on their own: a model that
    // only a short stretch of the run supports is judged by `one_stretch_check` instead.
    let enough = 2 * m >= k;
    // Each voter's estimate predicts its neighbour's magnitudes (held-out data), judged in
    // spread and level separately (`held_out_prediction`, in `block_job`), taken in block
    // order.
    for job in jobs[..k].iter().filter(|j| j.fit.is_some()) {
        if let Some(p) = &job.prediction {
            st.max_prediction_ratio = st.max_prediction_ratio.max(p.ratio);
            st.max_prediction_excess = st.max_prediction_excess.max(p.excess);
            st.max_level_shift_sigmas = st.max_level_shift_sigmas.max(p.shift);
        }
    }
    if m < 2 {
        st.passed = false;
        st.max_disagreement_sigmas = f64::INFINITY;
        return (st, fits);
    }
    for i in 0..9 {
        if !fitted.estimated[i] {
            continue;
        }
        // Birge ratio: the blocks' scatter in their own σ. Beyond 1, errors that do not
        // average out (systematic, time-correlated) are present: the run's σ is scaled by it.
        // Only blocks whose geometry resembles the whole run's count (σ at most what a k-th
        // of the run gives, with a factor 2 to spare): a block that saw only part of the
        // directions extrapolates, and its scatter says nothing about the whole run's σ.
        let s_full = float::sqrt(fitted.joint[(i, i)].max(0.0));
        let limit = 2.0 * float::sqrt(k as f64) * s_full;
        let representative = |b: &usize| ok[*b] && sd[*b][i] <= limit;
        let w = |b: usize| 1.0 / (sd[b][i] * sd[b][i]).max(f64::MIN_POSITIVE);
        let mr = (0..k).filter(representative).count();
        let birge = if mr >= 2 {
            let wsum: f64 = (0..k).filter(representative).map(w).sum();
            let wmean = (0..k)
                .filter(representative)
                .map(|b| w(b) * est[b][i])
                .sum::<f64>()
                / wsum;
            let chi2: f64 = (0..k)
                .filter(representative)
                .map(|b| w(b) * (est[b][i] - wmean) * (est[b][i] - wmean))
                .sum();
            float::sqrt(chi2 / (mr as f64 - 1.0))
        } else {
            1.0
        };
        st.scatter_std[i] = s_full * birge.max(1.0);
        let share = ctx.options.support_ratio * ctx.prior_std[i];
        // Each block against the blocks' mean weighted by their σ: a block that barely
        // determines a parameter neither drags the mean nor counts as a disagreement of the
        // well-determined ones (the plain mean made one poorly determined block look like a
        // disagreement of all the others).
        let wz = |b: usize| 1.0 / (sd[b][i] * sd[b][i] + share * share);
        let wsum: f64 = (0..k).filter(|b| ok[*b]).map(wz).sum();
        let wmean = (0..k)
            .filter(|b| ok[*b])
            .map(|b| wz(b) * est[b][i])
            .sum::<f64>()
            / wsum;
        for b in (0..k).filter(|b| ok[*b]) {
            let z = (est[b][i] - wmean).abs() / float::sqrt(sd[b][i] * sd[b][i] + share * share);
            st.max_disagreement_sigmas = st.max_disagreement_sigmas.max(z);
        }
    }
    st.passed = enough && st.max_disagreement_sigmas <= BLOCK_MAX_Z && prediction_passes(&st);
    (st, fits)
}

/// Consecutive batches of the samples whose scores' scatter measures the residuals'
/// correlation in time ([`sigma::correlated_inflation`]): 16 gives the ratio to about ±35 %,
/// and batches of a sixteenth of the run (7.5 s of a 2-minute run, 225 s of an hour) are long
/// next to the correlation of sensor noise, table motion within a pose and the field's ripple
/// along a road.
const SCORE_BATCHES: usize = 16;

/// Fewest samples per batch for the correlation estimate (fewer: no inflation).
const SCORE_BATCH_MIN_SAMPLES: usize = 20;

/// Screening and all refinement rounds but the last use at most about this many samples
/// (evenly strided); the last round and the covariance use all of them.
const SUBSET_SAMPLES: usize = 50_000;

/// The planar model needs a horizontal reference component of at least this fraction of `H`.
const PLANAR_MIN_COS_INCLINATION: f64 = 0.05;

/// Data whose smallest spread is below this fraction of the total are treated as planar when
/// choosing a starting point (±2° tilt gives ≈ 1e-3; ±30° gives ≈ 0.1).
const PLANAR_SPREAD: f64 = 0.01;

/// Applies `params` to every sample (`out[k] = h_k`); see [`CalibrationParams::correct_all`].
pub fn apply(params: &CalibrationParams, measured: &[[f64; 3]], out: &mut [[f64; 3]]) {
    params.correct_all(measured, out);
}
