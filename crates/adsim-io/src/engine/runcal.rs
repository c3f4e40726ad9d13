//! The calibration of a recorded run: the magnetometer against the per-sample |IGRF| along the
//! path, the accelerometer against WGS-84 gravity on static intervals (full → scale → bias; on
//! level-only data the bias along gravity from the magnitude and the horizontal bias from the
//! magnetometer–accelerometer dot product), the planar magnetometer model rejected when the
//! accelerometer shows tilt, and for simulated runs each parameter against the truth.

use std::path::{Path, PathBuf};

use adsim_core::calib::gyro_accel::{GyroAccelBias, GyroAccelOptions, gyro_accel_bias_excluding};
use adsim_core::calib::prior::{self, SensorPrior};
use adsim_core::calib::{
    Calibration, CalibrationParams, HeldReason, Input, Magnitudes, Model, ModelChoice,
    Observability, Options, Parallel, ReferenceSigma, ResidualStats, Serial, Sigmas,
    calibrate_with,
};
use adsim_core::math::{SMatrix, SVector, Vector3};

use crate::engine::align::AlignConfig;
use crate::engine::calfile::{CalFile, Reference, SensorCalibration, Unit};
use crate::engine::offline::{
    CalibrationData, CalibrationRun, EpochPairs, LevelAccelBias, LevelAccelOptions, RunSamples,
    StaticDetector, compact_run, is_level_only, level_accel_bias_quiet, load_run_compact,
};
use crate::engine::pipeline::{ReferenceSigma as PipelineReferenceSigma, SensorNoise};
use crate::run::RunError;
use crate::run::truth::Truth;
use crate::run::truth::TruthSensor;

/// Options of the run calibration.
#[derive(Clone, Debug)]
pub struct RunCalOptions {
    /// Reference field along the path: GPS fixes (PDOP limit) or a configured site.
    pub align: AlignConfig,
    /// Magnetometer noise per axis, nT.
    pub mag_noise_nt: f64,
    /// Accelerometer noise per axis, m/s².
    pub accel_noise_mps2: f64,
    /// Local field minus IGRF, the same σ on every axis, nT: used when
    /// [`RunCalOptions::reference_sigma_ned_nt`] is `None` (`--reference-sigma X`).
    pub reference_sigma_nt: f64,
    /// Local field minus IGRF per NED axis, nT (default
    /// [`adsim_core::geomag::IGRF_GROUND_RESIDUAL_68_NT`]); `None`: isotropic
    /// [`RunCalOptions::reference_sigma_nt`]. The magnitude the magnetometer is calibrated
    /// against takes its projection on the field's direction, the mean-dip update its
    /// projection on the inclination ([`RunCalOptions::mag_reference_sigma`]).
    pub reference_sigma_ned_nt: Option<[f64; 3]>,
    /// The local field's magnitude, nT, where it is known to differ from |IGRF| (indoors, next
    /// to steel: measured with a reference magnetometer): the magnetometer is calibrated
    /// against it instead of |IGRF| along the path. `None` (default): |IGRF|.
    pub reference_magnitude_nt: Option<f64>,
    /// Magnetometer model (default: what the data support).
    pub mag_model: ModelChoice,
    /// Accelerometer model (default: what the data support).
    pub accel_model: ModelChoice,
    /// Prior σ of the accelerometer bias, m/s²: held axes carry it. Default 0.05 g (the
    /// experiment's unit had 36 mg on x).
    pub accel_bias_prior_mps2: f64,
    /// Static-interval detector.
    pub detector: StaticDetector,
    /// The magnetometer's prior (default [`prior::HMR2300`]): MAP prior, σ of held parameters,
    /// and the bound beyond which a result is refused.
    pub mag_prior: SensorPrior,
    /// The accelerometer's prior (default [`prior::IMU400_ACCEL`]; its bias σ is
    /// [`RunCalOptions::accel_bias_prior_mps2`]).
    pub accel_prior: SensorPrior,
    /// σ of the rotation between the IMU's gyro and accelerometer triads (rad), carried in the
    /// gyro-aided horizontal accelerometer bias on a level road (default
    /// [`adsim_core::calib::gyro_accel::GYRO_MISALIGNMENT_STD_RAD`]).
    pub gyro_misalignment_std_rad: f64,
}

impl Default for RunCalOptions {
    fn default() -> Self {
        RunCalOptions {
            align: AlignConfig::default(),
            mag_noise_nt: SensorNoise::default().mag_nt,
            accel_noise_mps2: SensorNoise::default().accel_mps2,
            reference_sigma_nt: PipelineReferenceSigma::default().mag_nt,
            reference_sigma_ned_nt: PipelineReferenceSigma::default().mag_ned_nt,
            reference_magnitude_nt: None,
            mag_model: ModelChoice::Auto,
            accel_model: ModelChoice::Auto,
            accel_bias_prior_mps2: prior::IMU400_ACCEL.bias_std,
            // An IMU400's gyro bias reaches ±1°/s: a still table can read 0.02 rad/s.
            detector: StaticDetector {
                max_rate_rps: 0.05,
                ..StaticDetector::default()
            },
            mag_prior: prior::HMR2300,
            accel_prior: prior::IMU400_ACCEL,
            gyro_misalignment_std_rad: adsim_core::calib::gyro_accel::GYRO_MISALIGNMENT_STD_RAD,
        }
    }
}

impl RunCalOptions {
    /// The reference field's σ of these options as the attitude's type (per axis, or isotropic
    /// without a per-axis σ).
    pub fn mag_reference_sigma(&self) -> PipelineReferenceSigma {
        PipelineReferenceSigma {
            mag_nt: self.reference_sigma_nt,
            mag_ned_nt: self.reference_sigma_ned_nt,
            ..PipelineReferenceSigma::default()
        }
    }

    /// These options with the reference field's σ of a pipeline configuration (what
    /// `--reference-sigma-nt` / `--reference-sigma-ned-nt` set for the attitude).
    pub fn with_mag_reference_sigma(self, r: &PipelineReferenceSigma) -> Self {
        RunCalOptions {
            reference_sigma_nt: r.mag_nt,
            reference_sigma_ned_nt: r.mag_ned_nt,
            ..self
        }
    }
}

/// The solver's options for a run: [`SensorPrior::options`] (the same as for a CSV or
/// Python).
fn run_options(model: ModelChoice, p: &SensorPrior) -> Options {
    p.options(model)
}

/// The self-check of a run's calibration against the run's own data (no truth needed).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SelfCheck {
    /// rms of ‖m‖ − |IGRF| raw / calibrated, nT.
    pub mag_residual_rms_before: Option<f64>,
    /// After.
    pub mag_residual_rms_after: Option<f64>,
    /// rms of ‖f‖ − g on static samples raw / calibrated, m/s².
    pub accel_residual_rms_before: Option<f64>,
    /// After.
    pub accel_residual_rms_after: Option<f64>,
    /// Standard deviation of the magnetometer–gravity angle over quasi-static epochs, raw, deg.
    pub dip_std_deg_before: Option<f64>,
    /// Calibrated.
    pub dip_std_deg_after: Option<f64>,
    /// Quasi-static epochs used for the angle.
    pub dip_epochs: usize,
    /// Mean magnetometer–gravity angle raw / calibrated, and the reference's (IGRF: 90° + I), deg.
    pub dip_mean_deg: Option<[f64; 3]>,
    /// The calibration's own σ of the calibrated mean angle (deg), from both sensors'
    /// covariances; computed only when the mean moves more than 3° away from the reference's.
    pub dip_mean_sigma_deg: Option<f64>,
    /// Largest block disagreement (σ) of the magnetometer / accelerometer calibration.
    pub block_disagreement_sigmas: [Option<f64>; 2],
    /// What did not improve (empty: the calibration improves every check).
    pub problems: Vec<String>,
}

impl SelfCheck {
    /// True when the calibration clearly improves what the data can show.
    pub fn passed(&self) -> bool {
        self.problems.is_empty()
    }
}

/// A residual counts as improved if it drops by this factor, or is already at this many
/// times the noise.
const SELF_CHECK_IMPROVEMENT: f64 = 0.9;

/// Largest block disagreement (σ, with the prior's share) the self-check accepts.
const SELF_CHECK_MAX_DISAGREEMENT: f64 = 4.0;

fn rms(r: &ResidualStats) -> f64 {
    (r.mean * r.mean + r.std * r.std).sqrt()
}

/// The angle (deg) between a magnetometer and an accelerometer vector.
fn angle_deg(m: Vector3<f64>, f: Vector3<f64>) -> f64 {
    let c = m.dot(&f) / (m.norm() * f.norm());
    c.clamp(-1.0, 1.0).acos().to_degrees()
}

/// The half of [`dip_angles`] that does not need the magnetometer's calibration: per
/// quasi-static epoch the raw angle and the calibrated accelerometer vector. Off a level road
/// it is computed beside the magnetometer's solve, on the core the accelerometer's solve
/// frees.
struct QuietAccel {
    /// The accelerometer calibration the vectors are corrected with.
    params: CalibrationParams,
    /// The raw magnetometer–gravity angle (deg).
    raw_deg: Vec<f64>,
    /// The calibrated specific force.
    accel: Vec<Vector3<f64>>,
}

impl QuietAccel {
    fn new(quiet: &EpochPairs, accel: &CalibrationParams) -> Self {
        let n = quiet.mag_nt.len().min(quiet.accel_mps2.len());
        let (mut raw_deg, mut corrected) = (Vec::with_capacity(n), Vec::with_capacity(n));
        for (m, f) in quiet.mag_nt.iter().zip(&quiet.accel_mps2) {
            let (m, f) = (Vector3::from(*m), Vector3::from(*f));
            raw_deg.push(angle_deg(m, f));
            corrected.push(accel.correct(&f));
        }
        QuietAccel {
            params: *accel,
            raw_deg,
            accel: corrected,
        }
    }
}

/// The magnetometer–gravity angle (deg) on the quasi-static epochs
/// ([`CalibrationRun::quiet_epochs`]), raw and calibrated.
fn dip_angles(
    quiet: &EpochPairs,
    mag: &CalibrationParams,
    accel: &CalibrationParams,
) -> (Vec<f64>, Vec<f64>) {
    dip_angles_from(quiet, mag, &QuietAccel::new(quiet, accel))
}

/// [`dip_angles`] with its accelerometer half already computed.
fn dip_angles_from(
    quiet: &EpochPairs,
    mag: &CalibrationParams,
    pre: &QuietAccel,
) -> (Vec<f64>, Vec<f64>) {
    dip_angles_of(&quiet.mag_nt, mag, &pre.raw_deg, &pre.accel)
}

/// [`dip_angles_from`] on epochs' raw field, raw angle and calibrated accelerometer vector.
fn dip_angles_of(
    mag_nt: &[[f64; 3]],
    mag: &CalibrationParams,
    raw_deg: &[f64],
    accel: &[Vector3<f64>],
) -> (Vec<f64>, Vec<f64>) {
    let mut before = Vec::new();
    let mut after = Vec::new();
    for ((m, a0), f) in mag_nt.iter().zip(raw_deg).zip(accel) {
        let a1 = angle_deg(mag.correct(&Vector3::from(*m)), *f);
        if a0.is_finite() && a1.is_finite() {
            before.push(*a0);
            after.push(a1);
        }
    }
    (before, after)
}

/// [`dip_angles_from`] in time blocks on `parallel`'s cores, joined in order (the same vectors).
fn dip_angles_on<P: Parallel>(
    quiet: &EpochPairs,
    mag: &CalibrationParams,
    pre: &QuietAccel,
    parallel: &P,
) -> (Vec<f64>, Vec<f64>) {
    const BLOCKS: usize = 4;
    let n = quiet
        .mag_nt
        .len()
        .min(pre.raw_deg.len())
        .min(pre.accel.len());
    let step = n.div_ceil(BLOCKS).max(1);
    let mut blocks: Vec<(usize, Vec<f64>, Vec<f64>)> = (0..n)
        .step_by(step)
        .map(|start| (start, Vec::new(), Vec::new()))
        .collect();
    parallel.for_each(&mut blocks, |(start, before, after)| {
        let r = *start..(*start + step).min(n);
        (*before, *after) = dip_angles_of(
            &quiet.mag_nt[r.clone()],
            mag,
            &pre.raw_deg[r.clone()],
            &pre.accel[r],
        );
    });
    let mut before = Vec::with_capacity(n);
    let mut after = Vec::with_capacity(n);
    for (_, b, a) in blocks {
        before.extend(b);
        after.extend(a);
    }
    (before, after)
}

fn std_dev(v: &[f64]) -> f64 {
    let n = v.len().max(1) as f64;
    let mean = v.iter().sum::<f64>() / n;
    (v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n).sqrt()
}

/// The self-check: ‖h‖ residuals, the dip angle's constancy and the blocks' agreement.
pub fn self_check(
    run: &RunSamples,
    opts: &RunCalOptions,
    mag: Option<&SensorResult>,
    accel: Option<&SensorResult>,
) -> SelfCheck {
    self_check_compact(
        &compact_run(run, &opts.align, &opts.detector),
        opts,
        mag,
        accel,
    )
}

/// [`self_check`] on the compact form of the run (built with `opts`' alignment and detector).
pub fn self_check_compact(
    run: &CalibrationRun,
    opts: &RunCalOptions,
    mag: Option<&SensorResult>,
    accel: Option<&SensorResult>,
) -> SelfCheck {
    self_check_with(run, opts, mag, accel, None, &Serial)
}

/// [`self_check_compact`], with the dip angles' accelerometer half where already computed
/// (used only if computed with `accel`'s calibration).
fn self_check_with(
    run: &CalibrationRun,
    opts: &RunCalOptions,
    mag: Option<&SensorResult>,
    accel: Option<&SensorResult>,
    pre: Option<QuietAccel>,
    parallel: &impl Parallel,
) -> SelfCheck {
    let mut sc = SelfCheck::default();
    let checks = [
        ("magnetometer", mag, opts.mag_noise_nt, "nT"),
        ("accelerometer", accel, opts.accel_noise_mps2, "m/s2"),
    ];
    for (i, (name, r, noise, unit)) in checks.into_iter().enumerate() {
        let Some(r) = r else { continue };
        let c = &r.calibration;
        let (b, a) = (rms(&c.residual_before), rms(&c.residual_after));
        if i == 0 {
            sc.mag_residual_rms_before = Some(b);
            sc.mag_residual_rms_after = Some(a);
        } else {
            sc.accel_residual_rms_before = Some(b);
            sc.accel_residual_rms_after = Some(a);
        }
        if !(a <= SELF_CHECK_IMPROVEMENT * b || (a <= b && b <= 3.0 * noise)) {
            sc.problems.push(format!(
                "{name}: the magnitude residual does not clearly improve ({b:.4} -> {a:.4} {unit} rms)"
            ));
        }
        // The blocks' disagreement judges the estimate against its σ. Where their scatter
        // was carried into σ (the bias model, the last resort, under an error that does not
        // average out) the written σ covers it; where nothing is estimated there is no
        // estimate to judge.
        if c.stability.blocks >= 2
            && c.stability.fitted >= 2
            && !c.stability.scatter_in_sigma
            && c.estimated.iter().any(|e| *e)
        {
            let d = c.stability.max_disagreement_sigmas;
            sc.block_disagreement_sigmas[i] = Some(d);
            if d.is_nan() || d > SELF_CHECK_MAX_DISAGREEMENT {
                sc.problems.push(format!(
                    "{name}: the run's {} time blocks disagree by {d:.1} sigma",
                    c.stability.blocks
                ));
            }
        }
    }
    let mp = mag.map_or(CalibrationParams::IDENTITY, |m| m.calibration.params);
    let ap = accel.map_or(CalibrationParams::IDENTITY, |a| a.calibration.params);
    let pre = pre
        .filter(|p| p.params == ap)
        .unwrap_or_else(|| QuietAccel::new(&run.quiet_epochs, &ap));
    let (before, after) = dip_angles_on(&run.quiet_epochs, &mp, &pre, parallel);
    sc.dip_epochs = before.len();
    if before.len() >= DIP_MIN_EPOCHS {
        let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
        if let Some(incl) = mean_inclination(run) {
            let reference = 90.0 + incl.to_degrees();
            let (mb, ma) = (mean(&before), mean(&after));
            sc.dip_mean_deg = Some([mb, ma, reference]);
            let (sigma, problem) = dip_mean_check(
                &run.quiet_epochs,
                mag.map(|m| &m.calibration),
                accel.map(|a| &a.calibration),
                [mb, ma, reference],
            );
            sc.dip_mean_sigma_deg = sigma;
            sc.problems.extend(problem);
        }
        let (b, a) = (std_dev(&before), std_dev(&after));
        sc.dip_std_deg_before = Some(b);
        sc.dip_std_deg_after = Some(a);
        if !(a <= SELF_CHECK_IMPROVEMENT * b || a <= b.max(DIP_GOOD_DEG)) {
            sc.problems.push(format!(
                "the magnetometer-gravity angle on quasi-static epochs does not get more constant ({b:.3} -> {a:.3} deg std)"
            ));
        }
    }
    sc
}

/// The calibrated mean dip may differ from IGRF's by this much (anomaly, alignment), deg.
const DIP_MEAN_TOLERANCE_DEG: f64 = 3.0;

/// ... and beyond it by this many of the calibration's own σ of the mean dip.
const DIP_MEAN_SIGMAS: f64 = 3.0;

/// The mean dip's check: the calibrated mean angle `ma` may not move away from the reference's
/// by more than [`DIP_MEAN_TOLERANCE_DEG`] beyond where the raw one `mb` was — a mirror solution
/// (vertical field flipped) keeps the angle constant but wrong. Past that it is judged against
/// what the calibration says it knows: a parameter the run cannot determine (a street run's
/// horizontal accelerometer bias, held at 0 with its prior σ) leaves its error in the calibrated
/// angle, and correcting the magnetometer uncovers it; so the tolerance grows by
/// [`DIP_MEAN_SIGMAS`] of the calibrations' own σ of the mean angle ([`mean_dip_sigma_deg`]),
/// computed only then (a passing run pays nothing). Returns that σ where computed, and the
/// problem where there is one.
fn dip_mean_check(
    quiet: &EpochPairs,
    mag: Option<&Calibration>,
    accel: Option<&Calibration>,
    [mb, ma, reference]: [f64; 3],
) -> (Option<f64>, Option<String>) {
    if (ma - reference).abs() <= DIP_MEAN_TOLERANCE_DEG.max((mb - reference).abs()) {
        return (None, None);
    }
    let sigma = mean_dip_sigma_deg(quiet, mag, accel);
    let tolerance = DIP_MEAN_TOLERANCE_DEG.hypot(DIP_MEAN_SIGMAS * sigma);
    // NaN (no σ) keeps the plain tolerance.
    let tolerance = if tolerance.is_nan() {
        DIP_MEAN_TOLERANCE_DEG
    } else {
        tolerance
    };
    let problem = ((ma - reference).abs() > tolerance.max((mb - reference).abs())).then(|| {
        format!(
            "the mean magnetometer-gravity angle moves away from the reference field's ({mb:.2} -> {ma:.2} deg, IGRF {reference:.2} deg; the calibration's own sigma of it {sigma:.2} deg)"
        )
    });
    (Some(sigma), problem)
}

/// The mean calibrated magnetometer–gravity angle (deg) over `quiet` (NaN without epochs).
fn mean_dip_deg(quiet: &EpochPairs, mag: &CalibrationParams, accel: &CalibrationParams) -> f64 {
    let (mut sum, mut n) = (0.0, 0usize);
    for (m, f) in quiet.mag_nt.iter().zip(&quiet.accel_mps2) {
        let (m, f) = (
            mag.correct(&Vector3::from(*m)),
            accel.correct(&Vector3::from(*f)),
        );
        let a = (m.dot(&f) / (m.norm() * f.norm())).clamp(-1.0, 1.0).acos();
        if a.is_finite() {
            sum += a;
            n += 1;
        }
    }
    (sum / n as f64).to_degrees()
}

/// σ (deg) of [`mean_dip_deg`] from the two calibrations' covariances (estimated parameters'
/// σ and held ones' priors alike), through its gradient by central differences at ±1σ of each
/// parameter. The sensors' calibrations are independent. NaN where a covariance is not finite.
fn mean_dip_sigma_deg(
    quiet: &EpochPairs,
    mag: Option<&Calibration>,
    accel: Option<&Calibration>,
) -> f64 {
    let mp = mag.map_or(CalibrationParams::IDENTITY, |m| m.params);
    let ap = accel.map_or(CalibrationParams::IDENTITY, |a| a.params);
    let mut variance = 0.0;
    for (which, c) in [(0, mag), (1, accel)] {
        let Some(c) = c else { continue };
        let p = c.params.to_array();
        let mut gradient = [0.0; 9];
        for (i, g) in gradient.iter_mut().enumerate() {
            let h = c.std[i];
            if !(h.is_finite() && h > 0.0) {
                continue;
            }
            let at = |step: f64| {
                let mut q = p;
                q[i] += step;
                let q = CalibrationParams::from_array(q);
                if which == 0 {
                    mean_dip_deg(quiet, &q, &ap)
                } else {
                    mean_dip_deg(quiet, &mp, &q)
                }
            };
            *g = (at(h) - at(-h)) / (2.0 * h);
        }
        let g = SVector::<f64, 9>::from(gradient);
        variance += (g.transpose() * c.covariance * g)[(0, 0)];
    }
    variance.max(0.0).sqrt()
}

/// Fewest quasi-static epochs for the dip-angle check.
const DIP_MIN_EPOCHS: usize = 50;

/// A dip-angle scatter below this (deg) is already at the sensors' noise and attitude motion.
const DIP_GOOD_DEG: f64 = 0.2;

/// One sensor's result.
#[derive(Clone, Debug)]
pub struct SensorResult {
    /// The solver's result.
    pub calibration: Calibration,
    /// The data it used.
    pub data: CalibrationData,
    /// How it was obtained, where not by the ellipsoid solver alone.
    pub notes: Vec<String>,
}

/// One calibration parameter against the simulation's truth.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ParameterVsTruth {
    /// Estimate (bias in the sensor's unit, scale factor, misalignment in rad).
    pub estimate: f64,
    /// Reported σ, same unit.
    pub sigma: f64,
    /// The simulation's value, same unit.
    pub truth: f64,
    /// (estimate − truth) / σ.
    pub err_sigma: f64,
}

/// The nine parameters (bias x y z, scale x y z, ρ φ λ) of one sensor against the truth.
pub fn compare_with_truth(c: &Calibration, truth: &TruthSensor) -> [ParameterVsTruth; 9] {
    let p = c.params.to_array();
    let mut t = [0.0; 9];
    t[..3].copy_from_slice(&truth.bias);
    t[3..6].copy_from_slice(&truth.scale);
    t[6..].copy_from_slice(&truth.misalignment_rad);
    core::array::from_fn(|i| ParameterVsTruth {
        estimate: p[i],
        sigma: c.std[i],
        truth: t[i],
        err_sigma: (p[i] - t[i]) / c.std[i],
    })
}

/// Each calibrated sensor against the simulation's truth.
#[derive(Clone, Debug, Default)]
pub struct TruthComparison {
    /// Magnetometer (when calibrated).
    pub magnetometer: Option<[ParameterVsTruth; 9]>,
    /// Accelerometer (when calibrated).
    pub accelerometer: Option<[ParameterVsTruth; 9]>,
}

/// The calibration of a run.
#[derive(Clone, Debug)]
pub struct RunCalibration {
    /// What goes to cal.json.
    pub file: CalFile,
    /// Magnetometer result, or why it could not be calibrated.
    pub mag: Result<SensorResult, String>,
    /// Accelerometer result, or why it could not be calibrated.
    pub accel: Result<SensorResult, String>,
    /// The run's truth (simulated runs).
    pub truth: Option<Truth>,
    /// Each parameter against the truth (simulated runs).
    pub truth_comparison: Option<TruthComparison>,
    /// How the file ended, if cut.
    pub truncated: Option<String>,
    /// Decoded samples: mag, imu, gps.
    pub counts: [usize; 3],
    /// The calibration checked against the run's own data.
    pub self_check: SelfCheck,
}

impl RunCalibration {
    /// Every note, prefixed by its sensor ("magnetometer: planar model rejected: …").
    pub fn notes(&self) -> Vec<String> {
        let mut v = Vec::new();
        for (name, r) in [("magnetometer", &self.mag), ("accelerometer", &self.accel)] {
            if let Ok(r) = r {
                v.extend(r.notes.iter().map(|n| format!("{name}: {n}")));
            }
        }
        v
    }
}

/// Why a run could not be calibrated.
#[derive(Debug, thiserror::Error)]
pub enum RunCalError {
    /// The file could not be read.
    #[error("reading run {path}: {source}")]
    Read {
        /// The file.
        path: PathBuf,
        /// What went wrong.
        source: RunError,
    },
    /// No reference field: no usable fix and no site.
    #[error(
        "no usable GPS fix (PDOP < {pdop_limit}) and no --site: the reference field is unknown; give --site LAT,LON,HEIGHT"
    )]
    NoReference {
        /// The PDOP limit in force.
        pdop_limit: f64,
    },
    /// Neither sensor could be calibrated.
    #[error("neither sensor could be calibrated: magnetometer: {mag}; accelerometer: {accel}")]
    NeitherSensor {
        /// Why not the magnetometer.
        mag: String,
        /// Why not the accelerometer.
        accel: String,
    },
}

/// Reads and calibrates a run file (see [`calibrate_run`]).
pub fn calibrate_run_file(
    path: &Path,
    opts: &RunCalOptions,
) -> Result<RunCalibration, RunCalError> {
    // Streamed: the decoded samples are not kept, only the compact arrays the calibration
    // and its self-check use (the true attitude is not read).
    let run = load_run_compact(path, &opts.align, &opts.detector).map_err(|source| {
        RunCalError::Read {
            path: path.to_path_buf(),
            source,
        }
    })?;
    calibrate_compact(run, opts)
}

/// Calibrates both sensors of a loaded run.
pub fn calibrate_run(
    run: &RunSamples,
    opts: &RunCalOptions,
) -> Result<RunCalibration, RunCalError> {
    calibrate_compact(compact_run(run, &opts.align, &opts.detector), opts)
}

/// Calibrates both sensors of a run in its compact form, built with `opts`' alignment and
/// static detector ([`load_run_compact`], [`compact_run`] or
/// [`crate::engine::offline::CalibrationRunBuilder`]).
pub fn calibrate_compact(
    mut run: CalibrationRun,
    opts: &RunCalOptions,
) -> Result<RunCalibration, RunCalError> {
    let align = opts.align.clone();
    let mut mag_data = std::mem::take(&mut run.mag);
    if let Some(h) = opts.reference_magnitude_nt {
        mag_data.reference.iter_mut().for_each(|r| *r = h);
    }
    let accel_data = std::mem::take(&mut run.accel);
    let run = &run;
    if mag_data.samples.is_empty() && mag_data.skipped > 0 {
        return Err(RunCalError::NoReference {
            pdop_limit: align.pdop_limit,
        });
    }
    // The reference field's error is one vector for the whole run (the site's anomaly); the
    // calibration fits magnitudes, whose error is its projection on the field's direction,
    // `√(b̂ᵀ Σ b̂)` (96 nT at INPE with the per-axis σ; the isotropic σ itself when isotropic).
    // The field's direction changes by a fraction of a degree over a run: the last fix's. The
    // path term (`path_reference_note`) takes the same options: its reference level is this
    // one, and its own along-path σ is estimated from the residuals.
    let reference_sigma = opts.mag_reference_sigma();
    let magnitude_sigma_nt = reference_sigma.magnitude_sigma_nt(run.reference_ned_nt);
    let mag_options = Options {
        reference_sigma: ReferenceSigma::Absolute(magnitude_sigma_nt),
        inclination_rad: mean_inclination(run),
        ..run_options(opts.mag_model, &opts.mag_prior)
    };
    let accel_prior = SensorPrior {
        bias_std: opts.accel_bias_prior_mps2,
        ..opts.accel_prior
    };
    // A table's ±30° cannot separate the accelerometer's scale factors and cross-axis terms
    // from its bias: the full model needs the multi-pose procedure (every axis up and down).
    let poses = pose_coverage(&accel_data);
    let accel_model = match opts.accel_model {
        ModelChoice::Auto if poses < 6 => ModelChoice::Fixed(Model::Bias),
        m => m,
    };
    let accel_options = Options {
        reference_sigma: ReferenceSigma::Absolute(ACCEL_REFERENCE_SIGMA_MPS2),
        inclination_rad: Some(-core::f64::consts::FRAC_PI_2),
        ..run_options(accel_model, &accel_prior)
    };
    let cores = Cores::available();
    // Off a level road (a table) the accelerometer's solve does not use the magnetometer's
    // result: it runs on a thread of its own while the magnetometer is solved (its time
    // blocks on the calling thread alone, the magnetometer's on every core once it is done).
    let level_only = is_level_only(&accel_data, LEVEL_ONLY_DEG);
    let mag_result = |solved: Result<(Calibration, Option<String>), String>,
                      mag_data: CalibrationData| {
        let mag = solved.map(|(c, path)| SensorResult {
            notes: refusal_notes(&c).into_iter().chain(path).collect(),
            calibration: c,
            data: mag_data,
        });
        planar_rejected(mag, &run.specific_force, opts, &mag_options, &cores)
    };
    // What does not need the magnetometer's result goes beside its solve, after the
    // accelerometer's: the path's cells (first: the magnetometer's σ needs them once solved)
    // and the self-check's accelerometer half of the dip angles.
    let cells = MagPathCellsOnce::new();
    let mut quiet_accel = None;
    let (mut mag, accel_stage) = if level_only {
        let solved = solve_mag_with(&mag_data, opts.mag_noise_nt, &mag_options, &cores, &cells);
        (mag_result(solved, mag_data), AccelStage::Level(accel_data))
    } else {
        let beside = || {
            cells.get_or_init(|| mag_path_cells(&mag_data));
            let accel = accel_not_level(
                accel_data,
                opts,
                &accel_options,
                poses,
                accel_prior.name,
                &Serial,
            );
            let ap = accel
                .as_ref()
                .map_or(CalibrationParams::IDENTITY, |a| a.calibration.params);
            (accel, QuietAccel::new(&run.quiet_epochs, &ap))
        };
        let (solved, beside) = join(
            || solve_mag_with(&mag_data, opts.mag_noise_nt, &mag_options, &cores, &cells),
            beside,
        );
        let accel = match beside {
            Some((accel, pre)) => {
                quiet_accel = Some(pre);
                accel
            }
            None => Err("the accelerometer's solve did not run".into()),
        };
        (mag_result(solved, mag_data), AccelStage::Solved(accel))
    };
    // The joint covariance of the magnetometer's nine parameters and the accelerometer's
    // horizontal bias, where a level road's dot product ties them together.
    let mut cross_cov: Option<SMatrix<f64, 9, 2>> = None;
    let accel = match accel_stage {
        AccelStage::Solved(accel) => accel,
        AccelStage::Level(accel_data) => {
            // A flat road: only the bias along gravity is seen by the magnitude; the horizontal bias
            // comes from the dot-product invariant with the calibrated magnetometer.
            let mag_params = mag.as_ref().ok().map(|m| m.calibration.params);
            // The magnetometer's z-axis tilt (λ toward x, φ toward y): its σ from the calibration
            // (the prior when held, as on a road).
            let mag_tilt_sigma_rad = mag
                .as_ref()
                .ok()
                .map_or([opts.mag_prior.misalignment_std_rad; 2], |m| {
                    [m.calibration.std[8], m.calibration.std[7]]
                });
            let lopts = LevelAccelOptions {
                mag_tilt_sigma_rad,
                prior_sigma_mps2: opts.accel_bias_prior_mps2,
                noise_mps2: opts.accel_noise_mps2,
                scale_sigma: accel_prior.scale_std,
                ..LevelAccelOptions::default()
            };
            let mut level = mag_params
                .and_then(|p| level_accel_bias_quiet(run.level_epochs(), &p, &accel_data, &lopts));
            // The gyros see the horizontal bias across a turn, whatever the magnetometer's
            // calibration (the heading-manoeuvre observability of inertial navigation).
            let gyro = gyro_level_bias(run, &accel_data, &lopts, opts);
            let mut gyro_note = None;
            let mut fallback_note = None;
            match &gyro {
                Ok((g, lb)) => {
                    gyro_note = Some(gyro_note_text(g, lb));
                    let (coverage, dots) = level
                        .as_ref()
                        .map_or((0.0, 0), |l| (l.heading_coverage, l.dot_samples));
                    level = Some(LevelAccelBias {
                        heading_coverage: coverage,
                        dot_samples: dots,
                        ..*lb
                    });
                }
                Err(reason) => fallback_note = Some(reason.clone()),
            }
            let gyro_path = gyro.is_ok();
            // The magnitude cannot tell the magnetometer's common horizontal scale from its z bias
            // on a level road; the mean magnetometer–gravity angle over the run can (IGRF's
            // inclination, known to the reference field's σ). Then the horizontal accelerometer
            // bias again, from the dot product with the updated magnetometer.
            if let (Some(lb), Ok(m), Some(incl)) = (&level, &mut mag, run.inclination_rad)
                && let Some(accel_cov) = dip_update_accel_covariance(lb, gyro_path)
            {
                let accel_params = CalibrationParams {
                    bias: Vector3::from(lb.bias),
                    ..CalibrationParams::IDENTITY
                };
                // The inclination's σ: the reference error's projection perpendicular to the
                // field in its vertical plane (105 nT over |B| at INPE with the per-axis σ: the
                // down axis's 114 nT weighs more in it than in the magnitude). Its correlation with
                // the magnitude's error (b̂ᵀ Σ ê, −0.27 at INPE; zero when isotropic) is not
                // carried: the calibration's covariance does not keep its parameters' covariance
                // with the reference level.
                let sigma_rad = run
                    .reference_ned_nt
                    .and_then(|b| reference_sigma.dip_sigma_rad(b))
                    .unwrap_or(magnitude_sigma_nt / m.calibration.reference_mean);
                if let Some(note) = dip_mean_update(
                    run.level_epochs(),
                    &mut m.calibration,
                    (&accel_params, &accel_cov),
                    incl,
                    sigma_rad,
                ) {
                    m.notes.push(note);
                    let p = m.calibration.params;
                    if !gyro_path
                        && let Some(again) =
                            level_accel_bias_quiet(run.level_epochs(), &p, &accel_data, &lopts)
                    {
                        level = Some(again);
                    }
                }
            }
            // With the horizontal bias from the gyros, the dot product m·f determines the
            // magnetometer's z-axis tilt (φ, λ) instead: one joint update of both.
            if gyro_path && let (Some(lb), Ok(m)) = (&mut level, &mut mag) {
                match mf_tilt_update(
                    run.level_epochs(),
                    &mut m.calibration,
                    lb,
                    &accel_data,
                    &lopts,
                ) {
                    Ok((note, cross)) => {
                        m.notes.push(note);
                        cross_cov = Some(cross);
                    }
                    Err(why) => m.notes.push(why),
                }
            }
            match level {
            Some(lb) => Ok(level_result(
                &lb,
                accel_data,
                &lopts,
                accel_prior.misalignment_std_rad,
                (gyro_note, fallback_note),
            )),
            None => Err(
                "level-only static data and no magnetometer calibration to see the horizontal bias"
                    .to_string(),
            ),
        }
        }
    };
    if let (Err(m), Err(a)) = (&mag, &accel) {
        return Err(RunCalError::NeitherSensor {
            mag: m.clone(),
            accel: a.clone(),
        });
    }
    let check = self_check_with(
        run,
        opts,
        mag.as_ref().ok(),
        accel.as_ref().ok(),
        quiet_accel,
        &cores,
    );
    // cal.json's reference σ is the magnitude's the magnetometer was calibrated with.
    let mut file = cal_file(mag.as_ref().ok(), accel.as_ref().ok(), magnitude_sigma_nt);
    // Written only with both sensors (the file's rule); in nT × m/s², the run's units.
    if file.magnetometer.is_some() && file.accelerometer.is_some() {
        file.magnetometer_accelerometer_covariance = cross_cov.map(|c| {
            (0..9)
                .map(|i| {
                    (0..9)
                        .map(|j| if j < 2 { c[(i, j)] } else { 0.0 })
                        .collect()
                })
                .collect()
        });
    }
    file.self_check = Some(crate::engine::calfile::SelfCheckRecord::from(&check));
    let truth_comparison = run.truth.as_ref().map(|t| TruthComparison {
        magnetometer: mag
            .as_ref()
            .ok()
            .map(|m| compare_with_truth(&m.calibration, &t.magnetometer)),
        accelerometer: accel
            .as_ref()
            .ok()
            .map(|a| compare_with_truth(&a.calibration, &t.accelerometer)),
    });
    Ok(RunCalibration {
        file,
        mag,
        accel,
        truth: run.truth.clone(),
        truth_comparison,
        truncated: run.truncated.clone(),
        counts: run.counts,
        self_check: check,
    })
}

/// The accelerometer's result, or its data still to be calibrated with the magnetometer's
/// (a level road). One per run, moved once: its size does not matter.
#[allow(clippy::large_enum_variant)]
enum AccelStage {
    Solved(Result<SensorResult, String>),
    Level(CalibrationData),
}

/// [`Parallel`] on the machine's cores: every item is taken by the first free thread, the
/// calling one and one more per further core (at most one per item). A thread that cannot be
/// started leaves its share to the others; the items are independent, so the result does
/// not depend on which thread ran which.
#[derive(Clone, Copy, Debug)]
struct Cores(usize);

impl Cores {
    fn available() -> Self {
        Cores(std::thread::available_parallelism().map_or(1, std::num::NonZero::get))
    }
}

/// `m`'s lock, also when another thread panicked holding it (its data are only ever taken
/// whole).
fn lock<T>(m: &std::sync::Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
}

impl Parallel for Cores {
    fn for_each<T: Send, F: Fn(&mut T) + Sync>(&self, items: &mut [T], f: F) {
        let threads = self.0.min(items.len());
        if threads <= 1 {
            items.iter_mut().for_each(f);
            return;
        }
        let slots: Vec<std::sync::Mutex<Option<&mut T>>> = items
            .iter_mut()
            .map(|t| std::sync::Mutex::new(Some(t)))
            .collect();
        let next = std::sync::atomic::AtomicUsize::new(0);
        let work = || {
            loop {
                let i = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                let Some(slot) = slots.get(i) else { break };
                if let Some(t) = lock(slot).take() {
                    f(t);
                }
            }
        };
        std::thread::scope(|s| {
            for _ in 1..threads {
                // Not started (the system's limit): the others take its share.
                let _ = std::thread::Builder::new().spawn_scoped(s, work);
            }
            work();
        });
    }
}

/// Runs `a` on the calling thread and `b` on a thread of its own (after `a` when no thread
/// can be started), and returns both results (`None` for `b` only if it did not run, which
/// the scope rules out: a panic in it is the caller's).
fn join<RA, RB: Send>(a: impl FnOnce() -> RA, b: impl FnOnce() -> RB + Send) -> (RA, Option<RB>) {
    let job = std::sync::Mutex::new(Some(b));
    let out = std::sync::Mutex::new(None);
    let run_b = || {
        let b = lock(&job).take();
        if let Some(b) = b {
            let r = b();
            *lock(&out) = Some(r);
        }
    };
    let ra = std::thread::scope(|s| {
        let _ = std::thread::Builder::new().spawn_scoped(s, run_b);
        let ra = a();
        run_b();
        ra
    });
    (
        ra,
        out.into_inner()
            .unwrap_or_else(std::sync::PoisonError::into_inner),
    )
}

/// The planar (2-axis) magnetometer model refitted in 3-D when the accelerometer shows tilt.
fn planar_rejected<P: Parallel>(
    mut mag: Result<SensorResult, String>,
    specific_force: &[[f64; 3]],
    opts: &RunCalOptions,
    mag_options: &Options,
    parallel: &P,
) -> Result<SensorResult, String> {
    // The planar (2-axis) model assumes the sensor turns about its own z axis only. A road
    // tilts the vehicle, and every 0.1° of tilt leaks B_z·sin(0.1°) (≈ 25 nT at INPE) of the
    // vertical field into the horizontal axes, correlated with heading: the planar fit is then
    // biased far beyond its σ. Against |IGRF| per sample the 3-D models need no such
    // assumption: the horizontal model (the same ellipse shape b/a and ρ, on the magnitude)
    // where the data determine it, else the bias model (scale and non-orthogonality held at
    // their prior, carried in σ).
    // The tilt is computed only where the planar model is in question.
    if opts.mag_model == ModelChoice::Auto
        && let Ok(m) = &mag
        && m.calibration.model == Model::Planar
        && let tilt_deg = tilt_spread_deg(specific_force)
        && tilt_deg > PLANAR_MAX_TILT_DEG
    {
        let data = m.data.clone();
        let refit = [Model::Horizontal, Model::Bias]
            .into_iter()
            .find_map(|model| {
                let o = Options {
                    model: ModelChoice::Fixed(model),
                    ..*mag_options
                };
                solve_mag(&data, opts.mag_noise_nt, &o, parallel).ok()
            });
        if let Some((c, path)) = refit {
            let note = format!(
                "planar model rejected: the vehicle tilts by {tilt_deg:.2}° (accelerometer, 90th percentile), which leaks the vertical field into the horizontal axes; fitted the 3-D {} model against |IGRF| per sample",
                c.model
            );
            mag = Ok(SensorResult {
                calibration: c,
                data,
                notes: std::iter::once(note).chain(path).collect(),
            });
        }
    }
    mag
}

/// The accelerometer off a level road: its own solve (full → scale → bias as its poses allow),
/// independent of the magnetometer's.
fn accel_not_level<P: Parallel>(
    accel_data: CalibrationData,
    opts: &RunCalOptions,
    accel_options: &Options,
    poses: usize,
    prior_name: &str,
    parallel: &P,
) -> Result<SensorResult, String> {
    if matches!(
        opts.accel_model,
        ModelChoice::Fixed(Model::Full | Model::Scale)
    ) && poses < 6
    {
        Err(format!(
            "the accelerometer's scale factors need the multi-pose procedure: static poses with each sensor axis up and down (6 poses), this run covers {poses} of the 6 axis directions; use the bias model or collect the poses (see adsim calibrate --help)"
        ))
    } else {
        let note = (opts.accel_model == ModelChoice::Auto && poses < 6).then(|| {
            format!(
                "static poses cover {poses} of the 6 axis directions: bias only (scale factors and non-orthogonality held at the {prior_name} prior, carried in sigma); the full model needs the multi-pose procedure",
            )
        });
        solve_accel(&accel_data, opts.accel_noise_mps2, accel_options, parallel).map(|c| {
            SensorResult {
                notes: note.into_iter().chain(refusal_notes(&c)).collect(),
                calibration: c,
                data: accel_data,
            }
        })
    }
}

/// One note per model the automatic choice passed over, and the blocks' check.
fn refusal_notes(c: &Calibration) -> Vec<String> {
    let mut v: Vec<String> = c
        .refused
        .iter()
        .flatten()
        .map(|(m, r)| format!("{m} model not chosen: {r}"))
        .collect();
    let st = &c.stability;
    if st.one_stretch && c.model != Model::Bias && !(st.blocks == 2 && st.fitted == 1) {
        v.push(format!(
            "stability: the {} model's support lies in one stretch of the run ({} of {} time blocks determine it on their own); that estimate predicts every other block's magnitudes within {:.2}x the fit's residual spread ({:.2}x the spread expected with its own estimation error, limit 1.5) and {:.1} reference sigma of level, and lies {:.2} sigma from the whole run's fit",
            c.model,
            st.fitted,
            st.blocks,
            st.max_prediction_ratio,
            st.max_prediction_excess,
            st.max_level_shift_sigmas,
            st.max_disagreement_sigmas
        ));
    } else if st.blocks == 2 && st.fitted < 2 && c.model != Model::Bias {
        v.push(if st.fitted == 0 {
            format!(
                "stability: neither half of the run determines the {} model on its own (the run is shorter than two cycles of its directions): chosen on the whole run's geometry, not checked by time blocks",
                c.model
            )
        } else {
            format!(
                "stability: one half of the run determines the {} model on its own; its estimate predicts the other half's magnitudes within {:.2}x the fit's residual ({:.2}x the spread expected with its own estimation error, limit 1.5)",
                c.model, st.max_prediction_ratio, st.max_prediction_excess
            )
        });
    } else if st.blocks >= 2 {
        v.push(format!(
            "stability: {} of {} time blocks determine the {} model on their own; largest disagreement {:.2} sigma, neighbour prediction {:.2}x the fit's residual spread ({:.2}x the spread expected with the block's own estimation error, limit 1.5)",
            st.fitted,
            st.blocks,
            c.model,
            st.max_disagreement_sigmas,
            st.max_prediction_ratio,
            st.max_prediction_excess
        ));
    }
    if st.scatter_in_sigma {
        v.push(if c.estimated.iter().any(|e| *e) {
            "the time blocks' bias estimates scatter beyond their σ (an error that does not average out, such as a reference field that changes along the path): that scatter is carried into σ".to_string()
        } else {
            "the time blocks' bias estimates scatter beyond their σ (an error that does not average out, such as a reference field that changes along the path), and with that scatter in σ the run does not determine the bias: nothing estimated, every parameter held at its prior (the data support no model)".to_string()
        });
    }
    v
}

/// How many of the six axis directions (±x, ±y, ±z) some static sample's specific force lies
/// within 30° of.
fn pose_coverage(data: &CalibrationData) -> usize {
    let cos_max = 30f64.to_radians().cos();
    let mut seen = [0usize; 6];
    for s in &data.samples {
        let v = Vector3::from(*s);
        let n = v.norm();
        if n.is_nan() || n <= 0.0 {
            continue;
        }
        for axis in 0..3 {
            let c = v[axis] / n;
            if c >= cos_max {
                seen[2 * axis] += 1;
            } else if c <= -cos_max {
                seen[2 * axis + 1] += 1;
            }
        }
    }
    // A pose is a held position, not a sample passing by: at least a detector window's worth.
    seen.iter().filter(|&&k| k >= POSE_MIN_SAMPLES).count()
}

/// Static samples needed near an axis direction to count it as a pose.
const POSE_MIN_SAMPLES: usize = 40;

fn solve<P: Parallel>(
    data: &CalibrationData,
    noise: f64,
    options: &Options,
    parallel: &P,
) -> Result<Calibration, String> {
    if data.samples.is_empty() {
        return Err(if data.skipped > 0 {
            "no samples with a reference (no usable fix, no --site)".into()
        } else {
            "no samples to calibrate on (for the accelerometer: no static interval found)".into()
        });
    }
    let input = Input {
        samples: &data.samples,
        reference: Magnitudes::PerSample(&data.reference),
        sigma: Sigmas::Constant(noise),
    };
    let mut scratch = vec![0.0; data.samples.len()];
    calibrate_with(&input, options, &mut scratch, parallel).map_err(|e| e.to_string())
}

/// The magnetometer: [`solve`], then the reference field's error along the path carried into
/// σ ([`path_reference_note`]), with its note.
fn solve_mag<P: Parallel>(
    data: &CalibrationData,
    noise: f64,
    options: &Options,
    parallel: &P,
) -> Result<(Calibration, Option<String>), String> {
    solve_mag_with(data, noise, options, parallel, &std::sync::OnceLock::new())
}

/// The path's cells of the magnetometer's samples for [`path_reference_note`] (`None` without
/// a position per sample, or at one place).
type MagPathCells = Option<(Vec<u32>, usize)>;

/// [`mag_path_cells`]'s result, computed once by whichever thread comes first (another thread
/// may compute it while the magnetometer is solved).
type MagPathCellsOnce = std::sync::OnceLock<MagPathCells>;

/// The path's cells of `data`'s samples ([`path_cells`] of [`PATH_CELL_M`]), where every sample
/// has a position.
fn mag_path_cells(data: &CalibrationData) -> MagPathCells {
    if data.position_deg.len() != data.samples.len() {
        return None;
    }
    path_cells(&data.position_deg, PATH_CELL_M)
}

/// [`solve_mag`] with the path's cells taken from `cells` (computed here if not yet).
fn solve_mag_with<P: Parallel>(
    data: &CalibrationData,
    noise: f64,
    options: &Options,
    parallel: &P,
    cells: &MagPathCellsOnce,
) -> Result<(Calibration, Option<String>), String> {
    let mut c = solve(data, noise, options, parallel)?;
    let cells = cells.get_or_init(|| mag_path_cells(data));
    let note = path_reference_note(data, noise, options, &mut c, cells);
    Ok((c, note))
}

/// Side (m) of the path's cells, between which the reference field's error is taken as
/// independent ([`adsim_core::calib::path`]). A cell should be no shorter than the distance over
/// which the field's error stays correlated (a shorter one takes neighbours as independent and
/// gives too small a σ) and no shorter than what the 1 Hz fix's held position blurs (12 m at a
/// car's 43 km/h); street-scale anomalies change over tens of metres. On street-dynamic 380 s
/// seeds 121–136 (Python prototype, ρ's err/σ) 25, 50 and 100 m give the same σ within 15 %,
/// 10 m about 25 % less.
const PATH_CELL_M: f64 = 25.0;

/// A run whose positions span less than this (m, north or east) is at one place: what
/// spreads its fixes is the receiver's own error (metres; tens at a poor PDOP), not a path, and
/// its reference error is the constant one, already carried.
const PATH_MIN_EXTENT_M: f64 = 100.0;

/// Mean Earth radius (m), for the local north/east offsets of the cells.
const EARTH_RADIUS_M: f64 = 6_371_008.8;

/// Each position's cell (squares of `cell_m` in the local north/east plane at the first
/// position), numbered from 0 in order of first visit, and the number of cells. `None` when a
/// position is not finite, or when the positions span less than [`PATH_MIN_EXTENT_M`] (one
/// place).
fn path_cells(position_deg: &[[f64; 2]], cell_m: f64) -> Option<(Vec<u32>, usize)> {
    let first = position_deg.first()?;
    let (lat0, lon0) = (first[0], first[1]);
    let cos_lat0 = lat0.to_radians().cos();
    let mut number: std::collections::HashMap<(i64, i64), u32> = std::collections::HashMap::new();
    let mut cells = Vec::with_capacity(position_deg.len());
    // Consecutive samples mostly share a cell (the fix's position is held between fixes):
    // the last one's number is reused without hashing.
    let mut last: Option<((i64, i64), u32)> = None;
    let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
    for p in position_deg {
        if !(p[0].is_finite() && p[1].is_finite()) {
            return None;
        }
        let north = EARTH_RADIUS_M * (p[0] - lat0).to_radians();
        // Across the antimeridian the longitude difference wraps.
        let dlon = (p[1] - lon0 + 540.0).rem_euclid(360.0) - 180.0;
        let east = EARTH_RADIUS_M * cos_lat0 * dlon.to_radians();
        for (i, v) in [north, east].into_iter().enumerate() {
            lo[i] = lo[i].min(v);
            hi[i] = hi[i].max(v);
        }
        // `as` saturates: a position beyond ±9e18 cells shares the last one.
        let key = (
            (north / cell_m).floor() as i64,
            (east / cell_m).floor() as i64,
        );
        let cell = match last {
            Some((k, c)) if k == key => c,
            _ => {
                let next = u32::try_from(number.len()).ok()?;
                *number.entry(key).or_insert(next)
            }
        };
        last = Some((key, cell));
        cells.push(cell);
    }
    if (0..2).all(|i| hi[i] - lo[i] < PATH_MIN_EXTENT_M) {
        return None;
    }
    Some((cells, number.len()))
}

/// Carries the reference field's error along the path into `c`'s σ
/// ([`adsim_core::calib::path::path_reference_consider`], cells of [`PATH_CELL_M`]) when the
/// samples have positions and visit two cells or more; the note says by how much.
fn path_reference_note(
    data: &CalibrationData,
    noise: f64,
    options: &Options,
    c: &mut Calibration,
    cells: &MagPathCells,
) -> Option<String> {
    let (cells, n_cells) = cells.as_ref()?;
    let n_cells = *n_cells;
    if n_cells < 2 {
        return None;
    }
    let input = Input {
        samples: &data.samples,
        reference: Magnitudes::PerSample(&data.reference),
        sigma: Sigmas::Constant(noise),
    };
    let mut sums = vec![adsim_core::calib::path::PathCell::default(); n_cells];
    match adsim_core::calib::path::path_reference_consider(&input, options, c, cells, &mut sums) {
        Ok(Some(p)) if p.sigma > 0.0 => {
            let (worst, ratio) = (0..9)
                .filter(|&i| c.estimated[i] && p.std_before[i] > 0.0)
                .map(|i| (i, c.std[i] / p.std_before[i]))
                .fold((0, 1.0), |a, b| if b.1 > a.1 { b } else { a });
            let name = adsim_core::calib::Param::from_index(worst).map_or("-", |q| q.name());
            let show = |v: f64| {
                if worst >= 6 {
                    format!("{:.4}°", v.to_degrees())
                } else if worst >= 3 {
                    format!("{v:.5}")
                } else {
                    format!("{v:.1} nT")
                }
            };
            Some(format!(
                "reference field along the path: its error changes by {:.1} nT (the residuals' lag covariance) over {} cells of {PATH_CELL_M:.0} m, the same at every pass, so it does not average out with laps: carried into sigma (most: {name} {} -> {}, x{ratio:.2})",
                p.sigma,
                p.cells,
                show(p.std_before[worst]),
                show(c.std[worst]),
            ))
        }
        Ok(_) => None,
        Err(e) => Some(format!(
            "reference field along the path not carried into sigma: {e}"
        )),
    }
}

/// The accelerometer: `Auto` as the solver does it, but never the planar model (gravity is the
/// reference: a vertical vector has no horizontal part to fit), so full → scale → bias.
fn solve_accel<P: Parallel>(
    data: &CalibrationData,
    noise: f64,
    options: &Options,
    parallel: &P,
) -> Result<Calibration, String> {
    if options.model != ModelChoice::Auto {
        return solve(data, noise, options, parallel);
    }
    let mut last = String::new();
    for m in [Model::Full, Model::Scale, Model::Bias] {
        match solve(
            data,
            noise,
            &Options {
                model: ModelChoice::Fixed(m),
                ..*options
            },
            parallel,
        ) {
            Ok(c) => return Ok(c),
            Err(e) => last = e,
        }
    }
    Err(last)
}

/// The IGRF inclination at the run's last magnetometer sample, from its last usable fix (or
/// the site): for the mirror choice and the planar model.
fn mean_inclination(run: &CalibrationRun) -> Option<f64> {
    run.inclination_rad
}

fn cal_file(
    mag: Option<&SensorResult>,
    accel: Option<&SensorResult>,
    mag_reference_sigma_nt: f64,
) -> CalFile {
    let reference =
        |r: &SensorResult, source: &str, sigma: f64, inclination_deg: Option<f64>| Reference {
            magnitude: r.calibration.reference_mean,
            source: source.to_string(),
            sigma,
            sigma_kind: "absolute".to_string(),
            inclination_deg,
        };
    let mut file = CalFile::new();
    file.magnetometer = mag.map(|m| {
        let r = reference(m, "igrf", mag_reference_sigma_nt, None);
        SensorCalibration::from_calibration(&m.calibration, Unit::NanoTesla, r)
    });
    file.accelerometer = accel.map(|a| {
        let r = reference(a, "gravity", ACCEL_REFERENCE_SIGMA_MPS2, Some(-90.0));
        SensorCalibration::from_calibration(&a.calibration, Unit::MetrePerSecond2, r)
    });
    file
}

/// Normal gravity vs the local gravity: anomalies of tens of mGal.
const ACCEL_REFERENCE_SIGMA_MPS2: f64 = 5e-4;

/// Largest tilt spread (deg) for which the planar magnetometer model is accepted.
const PLANAR_MAX_TILT_DEG: f64 = 0.1;

/// 90th percentile of the angle between each IMU specific force and their mean direction (deg).
fn tilt_spread_deg(specific_force: &[[f64; 3]]) -> f64 {
    let dirs: Vec<Vector3<f64>> = specific_force
        .iter()
        .filter_map(|f| {
            let v = Vector3::from(*f);
            (v.norm() > 0.0).then(|| v.normalize())
        })
        .collect();
    let mean: Vector3<f64> = dirs.iter().sum();
    if dirs.is_empty() || mean.norm() == 0.0 {
        return 0.0;
    }
    let mean = mean.normalize();
    let mut angles: Vec<f64> = dirs
        .iter()
        .map(|d| d.dot(&mean).clamp(-1.0, 1.0).acos().to_degrees())
        .collect();
    angles.sort_unstable_by(f64::total_cmp);
    angles[(angles.len() * 9 / 10).min(angles.len() - 1)]
}

/// Static directions all within this of their mean: level-only data.
const LEVEL_ONLY_DEG: f64 = 10.0;
/// The gyro path's turns are about the sensor's z axis and its horizontal bias is in sensor x
/// and y: gravity within this of the z axis (a tilted mounting beyond it takes the m·f path).
const GYRO_PATH_MAX_TILT_DEG: f64 = 30.0;

fn residuals(data: &CalibrationData, p: &CalibrationParams) -> ResidualStats {
    let n = data.samples.len().max(1) as f64;
    let r: Vec<f64> = data
        .samples
        .iter()
        .zip(&data.reference)
        .map(|(s, g)| p.correct(&Vector3::from(*s)).norm() - g)
        .collect();
    let mean = r.iter().sum::<f64>() / n;
    let std = (r.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n).sqrt();
    ResidualStats {
        mean,
        std,
        max_abs: r.iter().fold(0.0, |a, x| a.max(x.abs())),
        samples: r.len(),
    }
}

/// The level-only accelerometer result in the solver's result type (bias model; scale factors
/// and non-orthogonality held at their prior).
/// Largest innovation (in its σ) of the mean magnetometer–gravity angle that
/// [`dip_mean_update`] takes as a small error of the magnetometer's calibration; beyond it (a
/// mirror solution, a sensor mounted otherwise than assumed) nothing is updated and the
/// self-check judges the angle.
const DIP_UPDATE_MAX_SIGMAS: f64 = 4.0;

/// The fraction of the heading circle the quasi-static epochs must cover for the mean-dip
/// update to take the level bias as it is: only over the whole circle do the terms that turn
/// with the heading (a horizontal accelerometer bias, the magnetometer's z-axis tilt, the
/// sensors' relative tilt) average out of the mean. A shorter street run (one 180° turn, then
/// one straight road) keeps them in it ([`dip_update_accel_covariance`] says when their
/// variance is then honest).
const DIP_UPDATE_MIN_HEADING_COVERAGE: f64 = 0.9;

/// The covariance of the horizontal accelerometer bias that [`dip_mean_update`] carries into
/// its innovation, or `None` where the update is not made.
///
/// Over the whole heading circle (coverage ≥ [`DIP_UPDATE_MIN_HEADING_COVERAGE`]) it is the
/// level bias's own. Over part of it (a short street run: one 180° turn, then one straight
/// road) the terms that turn with the heading stay in the mean angle, in proportion to the
/// gradient `dip_mean_update` takes over the epochs' actual headings. Their variance is then
/// honest only where the accelerometer's horizontal bias is independent of the magnetometer:
/// from the gyros across a turn (`gyro_path`); the dot product's bias is the magnetometer's
/// own tilt seen again, correlated with it as cal.json's per-sensor covariances do not say, and
/// there the update is not made. The road's own accelerations on one leg do not cancel either
/// (a ramp's 0.1–0.25 m/s² passes the quasi-static detector): the non-gravitational
/// acceleration the attitude allows a towed vehicle (`SensorNoise::accel_dynamic_mps2`) is
/// added to each horizontal axis, as the m·f update does ([`mf_tilt_update`]). Without the
/// update, a short run's common horizontal scale stayed at its 1 % prior and moved bias z
/// with it (±325 nT on a 120 s street run against ±166 nT at 380 s, 0.55° of pitch σ against
/// 0.29°), although the angle measures it.
fn dip_update_accel_covariance(
    lb: &LevelAccelBias,
    gyro_path: bool,
) -> Option<adsim_core::math::Matrix3<f64>> {
    if lb.heading_coverage >= DIP_UPDATE_MIN_HEADING_COVERAGE {
        return Some(lb.covariance);
    }
    if !gyro_path {
        return None;
    }
    let dynamic = SensorNoise::default().accel_dynamic_mps2;
    let mut c = lb.covariance;
    c[(0, 0)] += dynamic * dynamic;
    c[(1, 1)] += dynamic * dynamic;
    Some(c)
}

/// The mean calibrated magnetometer–gravity angle over `pairs`, rad.
fn mean_dip_rad(
    pairs: &EpochPairs,
    mag: &CalibrationParams,
    accel: &CalibrationParams,
) -> Option<f64> {
    let (_, after) = dip_angles(pairs, mag, accel);
    (after.len() >= DIP_MIN_EPOCHS)
        .then(|| (after.iter().sum::<f64>() / after.len() as f64).to_radians())
}

/// The mean magnetometer–gravity angle over a level run as one scalar measurement of the
/// magnetometer calibration: it should be 90° + I (IGRF's inclination, known to
/// `sigma_rad`, the reference field's σ over |B|). On a level road the magnitude fixes
/// the field's length in the sensor but not its split between the horizontal axes and z: a
/// common horizontal scale error ε moves bias z by about ε·B_h²/B_z and the angle by about
/// 0.8° per 1 % at INPE, while a horizontal accelerometer bias, the z axis's tilt (φ, λ) and
/// the sensors' relative tilt turn with the heading and leave the mean alone (over the
/// headings covered evenly). A linearised (Kalman) update through the calibration's joint 9×9
/// covariance, so the correlated parameters move together and the covariance shrinks along
/// the one direction the angle sees. The estimated flags stay the magnitude model's (a
/// parameter the angle moves, such as scale x, keeps `estimated` false: its value and σ carry
/// the update), so the flags do not flip on a threshold between a run and its halves. Where
/// the headings are not covered evenly (a short run:
/// one turn, then one straight road), the horizontal accelerometer bias (`accel`'s bias and
/// its covariance) and φ, λ shift the mean too: their share of the angle's variance is in the
/// update's innovation variance, so the update then does little. Returns the note for the
/// user, `None` if not applied.
fn dip_mean_update(
    pairs: &EpochPairs,
    cal: &mut Calibration,
    (accel, accel_bias_cov): (&CalibrationParams, &adsim_core::math::Matrix3<f64>),
    inclination_rad: f64,
    sigma_rad: f64,
) -> Option<String> {
    let p0 = cal.params.to_array();
    let reference = core::f64::consts::FRAC_PI_2 + inclination_rad;
    let d = mean_dip_rad(pairs, &cal.params, accel)? - reference;
    // The accelerometer bias's share: its gradient (central differences of 0.01 m/s²).
    let mut ga = Vector3::zeros();
    for i in 0..3 {
        let (mut up, mut down) = (*accel, *accel);
        up.bias[i] += 0.01;
        down.bias[i] -= 0.01;
        ga[i] = (mean_dip_rad(pairs, &cal.params, &up)? - mean_dip_rad(pairs, &cal.params, &down)?)
            / 0.02;
    }
    let accel_var = ga.dot(&(accel_bias_cov * ga));
    // Central differences: 10 nT of bias, 1e-4 of scale and angle (the angle is smooth).
    const STEPS: [f64; 9] = [10.0, 10.0, 10.0, 1e-4, 1e-4, 1e-4, 1e-4, 1e-4, 1e-4];
    let mut g = SMatrix::<f64, 9, 1>::zeros();
    for i in 0..9 {
        let (mut up, mut down) = (p0, p0);
        up[i] += STEPS[i];
        down[i] -= STEPS[i];
        let a = mean_dip_rad(pairs, &CalibrationParams::from_array(up), accel)?;
        let b = mean_dip_rad(pairs, &CalibrationParams::from_array(down), accel)?;
        g[i] = (a - b) / (2.0 * STEPS[i]);
    }
    let p = cal.covariance;
    let pg = p * g;
    let s = g.dot(&pg) + sigma_rad * sigma_rad + accel_var;
    if !(s.is_finite() && s > 0.0 && g.iter().all(|v| v.is_finite()))
        || d.abs() > DIP_UPDATE_MAX_SIGMAS * s.sqrt()
    {
        return None;
    }
    let k = pg / s;
    let p1: [f64; 9] = core::array::from_fn(|i| p0[i] - k[i] * d);
    let params = CalibrationParams::from_array(p1);
    if !params.is_valid() {
        return None;
    }
    let updated = p - k * pg.transpose();
    let cov = (updated + updated.transpose()) * 0.5;
    let std: [f64; 9] = core::array::from_fn(|i| cov[(i, i)].max(0.0).sqrt());
    let before = cal.params;
    cal.params = params;
    cal.covariance = cov;
    cal.std = std;
    Some(format!(
        "mean magnetometer-gravity angle over {} quasi-static epochs {:.2}° against IGRF's {:.2}° (±{:.2}°, the reference field's σ): on a level road the magnitude cannot split the field between the horizontal axes and z, the angle can; scale x {:+.4}, y {:+.4}, bias z {:+.0} nT (scale x now ±{:.4})",
        pairs.mag_nt.len(),
        (reference + d).to_degrees(),
        reference.to_degrees(),
        sigma_rad.to_degrees(),
        params.scale.x - before.scale.x,
        params.scale.y - before.scale.y,
        params.bias.z - before.bias.z,
        std[3],
    ))
}

/// The accelerometer bias of a level-only run from the gyros ([`gyro_accel_bias`]): the
/// horizontal components across the run's turns, the along-gravity one from the magnitude of
/// the static samples with that horizontal bias removed. `Err` says why not (no gyro, no
/// turn, not determined): the caller then takes today's path (the dot product m·f).
fn gyro_level_bias(
    run: &CalibrationRun,
    statics: &CalibrationData,
    lopts: &LevelAccelOptions,
    opts: &RunCalOptions,
) -> Result<(GyroAccelBias, LevelAccelBias), String> {
    let why = "horizontal accelerometer bias not from the gyros";
    if run.rate_rps.is_empty() || run.rate_rps.len() != run.specific_force.len() {
        return Err(format!("{why}: the run has no IMU rates"));
    }
    let has_gyro = run
        .rate_rps
        .iter()
        .any(|w| w.iter().all(|x| x.is_finite()) && w.iter().any(|x| *x != 0.0));
    if !has_gyro {
        return Err(format!(
            "{why}: the IMU's rates are all zero or missing (no gyro)"
        ));
    }
    if statics.samples.is_empty() {
        return Err(format!(
            "{why}: no static interval for the along-gravity bias"
        ));
    }
    let n_s = statics.samples.len() as f64;
    let (along, b_along) = super::offline::static_vertical_bias(statics);
    let cos_z = along.z.abs();
    if cos_z.is_nan() || cos_z < GYRO_PATH_MAX_TILT_DEG.to_radians().cos() {
        return Err(format!(
            "{why}: the static specific force is {:.0}° from the sensor's z axis; the gyro path needs the z axis near the vertical (the turns about it)",
            along.z.abs().clamp(0.0, 1.0).acos().to_degrees()
        ));
    }
    let b0 = along * b_along;
    let gopts = GyroAccelOptions {
        accel_bias_prior_mps2: lopts.prior_sigma_mps2,
        gyro_misalignment_std_rad: opts.gyro_misalignment_std_rad,
        ..GyroAccelOptions::default()
    };
    let Some(g) = gyro_accel_bias_excluding(
        &run.imu_time_s,
        &run.specific_force,
        &run.rate_rps,
        &run.gps_accelerating,
        b0.z,
        &gopts,
    ) else {
        return Err(format!(
            "{why}: no window of quasi-static IMU samples to compare gravity before and after a rotation"
        ));
    };
    if g.turn_windows == 0 {
        return Err(format!(
            "{why}: the run does not turn about the vertical between quasi-static epochs (largest heading span {:.0}°, 90° needed): the gyros cannot tell the bias from a tilt",
            g.max_heading_span_rad.to_degrees()
        ));
    }
    let (vx, vy) = (g.covariance[(0, 0)], g.covariance[(1, 1)]);
    let prior = lopts.prior_sigma_mps2.powi(2);
    // NaN fails too.
    if vx.max(vy).partial_cmp(&(prior / 4.0)) != Some(core::cmp::Ordering::Less) {
        return Err(format!(
            "{why}: across {} turn(s) its σ ({:.3}, {:.3} m/s2) is not below half the prior's",
            g.turn_windows,
            vx.sqrt(),
            vy.sqrt()
        ));
    }
    // The gyros give the bias's sensor x and y components (`f̄ = Cᵀ g_w + b`, `b` in sensor
    // axes); its z component comes from the magnitude with those removed: with `v = f − b_h`
    // and `u` its mean direction, `|v − b_z e_z| = g` gives `b_z = (|v| − g) / u_z` to first
    // order. (Composing it as `b_h + along · b_along`, `along` the raw static direction, added
    // `along_xy · b_along` to x and y: `along` is tilted by the horizontal bias itself, 9.3° on
    // street seed 61, so a 1.27 m/s² bias came out 0.12 m/s² (4σ) short, and the m·f update then
    // put that error into the magnetometer's tilt.)
    let b_h = Vector3::new(g.accel_bias_xy[0], g.accel_bias_xy[1], 0.0);
    let (u, excess) = super::offline::static_vertical_bias_after(statics, &b_h);
    let b_z = excess / u.z;
    let g_mean = statics.reference.iter().sum::<f64>() / n_s;
    let var_along = (lopts.noise_mps2.powi(2) * lopts.detector.window as f64 / n_s)
        + (lopts.scale_sigma * g_mean).powi(2)
        + 5e-4_f64.powi(2);
    let bias = b_h + Vector3::new(0.0, 0.0, b_z);
    let mut cov = adsim_core::math::Matrix3::zeros();
    for i in 0..2 {
        for j in 0..2 {
            cov[(i, j)] = g.covariance[(i, j)];
        }
    }
    cov[(2, 2)] = var_along;
    Ok((
        g,
        LevelAccelBias {
            bias: bias.into(),
            covariance: cov,
            horizontal_estimated: true,
            static_samples: statics.samples.len(),
            dot_samples: 0,
            heading_coverage: 0.0,
            dot_residual_rms: f64::NAN,
        },
    ))
}

fn gyro_note_text(g: &GyroAccelBias, lb: &LevelAccelBias) -> String {
    let c = &g.covariance;
    format!(
        "horizontal bias from the gyros: gravity before and after the run's turns ({} window(s) turning by 90° or more, {} quasi-static nodes in {} windows, {} rejected; node residual σ {:.4} m/s2, lag-one correlation {:.2}): x {:+.4} ± {:.4}, y {:+.4} ± {:.4} m/s2, independent of the magnetometer; gyro bias ({:+.3}, {:+.3}, {:+.3}) °/s",
        g.turn_windows,
        g.nodes,
        g.windows,
        g.rejected,
        g.residual_sigma_mps2,
        g.residual_correlation,
        lb.bias[0],
        c[(0, 0)].sqrt(),
        lb.bias[1],
        c[(1, 1)].sqrt(),
        g.gyro_bias_rps[0].to_degrees(),
        g.gyro_bias_rps[1].to_degrees(),
        g.gyro_bias_rps[2].to_degrees(),
    )
}

/// Largest χ² (2 degrees of freedom) of the dot product's horizontal bias against the gyros'
/// that [`mf_tilt_update`] takes (99.97 %).
const MF_TILT_MAX_CHI2: f64 = 16.0;

/// With the accelerometer's horizontal bias from the gyros, the dot product m·f over the
/// quasi-static epochs measures the magnetometer's z-axis tilt (φ, λ): the bias the dot
/// product sees is `b_h` plus what the calibrated field's tilt adds. One linearised (Kalman)
/// update of the magnetometer's nine parameters and the accelerometer's horizontal bias
/// together: the measurement is the dot product's estimate minus the gyros', predicted zero,
/// with the noise of both. Returns the note and the cross-covariance (magnetometer's nine ×
/// accelerometer's x, y) the update leaves; `Err` says why nothing was updated.
fn mf_tilt_update(
    pairs: &EpochPairs,
    cal: &mut Calibration,
    lb: &mut LevelAccelBias,
    statics: &CalibrationData,
    lopts: &LevelAccelOptions,
) -> Result<(String, SMatrix<f64, 9, 2>), String> {
    let lo = LevelAccelOptions {
        mag_tilt_sigma_rad: [0.0, 0.0],
        alignment_sigma_rad: 0.0,
        ..*lopts
    };
    let why = "magnetometer z-axis tilt (phi, lambda) not updated from m·f";
    let fit = |p: &CalibrationParams| {
        level_accel_bias_quiet(pairs, p, statics, &lo).filter(|l| l.horizontal_estimated)
    };
    let Some(x0) = fit(&cal.params) else {
        return Err(format!(
            "{why}: the dot product does not determine a horizontal bias on this run (headings covered too few)"
        ));
    };
    let p0 = cal.params.to_array();
    const STEPS: [f64; 9] = [10.0, 10.0, 10.0, 1e-4, 1e-4, 1e-4, 1e-4, 1e-4, 1e-4];
    let mut h = SMatrix::<f64, 2, 9>::zeros();
    for i in 0..9 {
        let (mut up, mut down) = (p0, p0);
        up[i] += STEPS[i];
        down[i] -= STEPS[i];
        let (Some(a), Some(b)) = (
            fit(&CalibrationParams::from_array(up)),
            fit(&CalibrationParams::from_array(down)),
        ) else {
            return Err(format!(
                "{why}: the dot product's fit fails near the estimate"
            ));
        };
        for r in 0..2 {
            h[(r, i)] = (a.bias[r] - b.bias[r]) / (2.0 * STEPS[i]);
        }
    }
    // Over part of the heading circle the dot product's horizontal bias is an extrapolation
    // that the road's own accelerations bias: a ramp's 0.1–0.25 m/s² passes the quasi-static
    // detector, and one leg's ramps do not cancel (a 120 s street run, one turn then the ramp,
    // put λ 4σ off with the noise-only σ). There the non-gravitational acceleration the
    // attitude pipeline allows a towed vehicle (`SensorNoise::accel_dynamic_mps2`) is added to
    // the measurement's σ; over the whole circle the two legs' accelerations cancel.
    let partial = x0.heading_coverage < DIP_UPDATE_MIN_HEADING_COVERAGE;
    let dynamic = if partial {
        SensorNoise::default().accel_dynamic_mps2
    } else {
        0.0
    };
    let c_mf = x0.covariance.fixed_view::<2, 2>(0, 0).into_owned()
        + SMatrix::<f64, 2, 2>::identity() * (dynamic * dynamic);
    let c_g = lb.covariance.fixed_view::<2, 2>(0, 0).into_owned();
    let z =
        adsim_core::math::SVector::<f64, 2>::new(x0.bias[0] - lb.bias[0], x0.bias[1] - lb.bias[1]);
    let pp = cal.covariance;
    let s = h * pp * h.transpose() + c_g + c_mf;
    let Some(si) = s.try_inverse() else {
        return Err(format!("{why}: singular innovation"));
    };
    let chi2 = (z.transpose() * si * z)[(0, 0)];
    if !(chi2.is_finite() && chi2 <= MF_TILT_MAX_CHI2) {
        return Err(format!(
            "{why}: the dot product's horizontal bias ({:+.3}, {:+.3} m/s2) disagrees with the gyros' ({:+.3}, {:+.3}) beyond their σ (χ² {chi2:.1}): a sensor mounted otherwise than configured, or a field that is not IGRF's",
            x0.bias[0], x0.bias[1], lb.bias[0], lb.bias[1]
        ));
    }
    let kp = pp * h.transpose() * si;
    let kb = c_g * si;
    let dp = kp * z;
    let p1: [f64; 9] = core::array::from_fn(|i| p0[i] - dp[i]);
    let params = CalibrationParams::from_array(p1);
    if !params.is_valid() {
        return Err(format!("{why}: the update leaves an invalid calibration"));
    }
    let pp1 = pp - kp * s * kp.transpose();
    let pp1 = (pp1 + pp1.transpose()) * 0.5;
    let pb1 = c_g - c_g * si * c_g;
    let cross = pp * h.transpose() * si * c_g;
    let db = kb * z;
    let before = cal.params;
    cal.params = params;
    cal.covariance = pp1;
    cal.std = core::array::from_fn(|i| pp1[(i, i)].max(0.0).sqrt());
    lb.bias[0] += db[0];
    lb.bias[1] += db[1];
    for i in 0..2 {
        for j in 0..2 {
            lb.covariance[(i, j)] = 0.5 * (pb1[(i, j)] + pb1[(j, i)]);
        }
    }
    Ok((
        format!(
            "dot product m·f over {} quasi-static epochs covering {:.0}% of the heading circle{} with the gyros' horizontal accelerometer bias: z-axis tilt phi {:+.3}° (±{:.3}°), lambda {:+.3}° (±{:.3}°); accelerometer bias x {:+.4}, y {:+.4} m/s2 (χ² {chi2:.1})",
            x0.dot_samples,
            100.0 * x0.heading_coverage,
            if partial {
                format!(" (the road's accelerations do not cancel: ±{dynamic} m/s2 added to its σ)")
            } else {
                String::new()
            },
            (params.misalignment_rad.y - before.misalignment_rad.y).to_degrees(),
            cal.std[7].to_degrees(),
            (params.misalignment_rad.z - before.misalignment_rad.z).to_degrees(),
            cal.std[8].to_degrees(),
            db[0],
            db[1],
        ),
        cross,
    ))
}

fn level_result(
    lb: &LevelAccelBias,
    data: CalibrationData,
    o: &LevelAccelOptions,
    misalignment_std_rad: f64,
    (gyro_note, fallback_note): (Option<String>, Option<String>),
) -> SensorResult {
    let params = CalibrationParams {
        bias: Vector3::from(lb.bias),
        ..CalibrationParams::IDENTITY
    };
    let mut cov = SMatrix::<f64, 9, 9>::zeros();
    for i in 0..3 {
        for j in 0..3 {
            cov[(i, j)] = lb.covariance[(i, j)];
        }
        cov[(3 + i, 3 + i)] = o.scale_sigma.powi(2);
        cov[(6 + i, 6 + i)] = misalignment_std_rad.powi(2);
    }
    let std: [f64; 9] = core::array::from_fn(|i| cov[(i, i)].sqrt());
    let h = lb.horizontal_estimated;
    let calibration = Calibration {
        params,
        model: Model::Bias,
        estimated: [h, h, true, false, false, false, false, false, false],
        held_because: HeldReason::NotSupported,
        std,
        covariance: cov,
        observability: Observability {
            condition: f64::INFINITY,
            rank: if h { 3 } else { 1 },
            crb_std: std,
            unobservable: [None; 9],
            unobservable_len: 0,
            direction_spread: [0.0, 0.0, 1.0],
        },
        residual_before: residuals(&data, &CalibrationParams::IDENTITY),
        residual_after: residuals(&data, &params),
        samples: data.samples.len(),
        outliers: 0,
        variance_factor: 1.0,
        iterations: 0,
        reference_mean: data.reference.iter().sum::<f64>() / data.reference.len().max(1) as f64,
        mirror_ambiguous: false,
        stability: adsim_core::calib::Stability::default(),
        refused: [None; 5],
    };
    let mut notes = vec![format!(
        "level-only data (every static pose within {LEVEL_ONLY_DEG}° of one direction): the magnitude sees only the bias along gravity; scale factors and non-orthogonality are not observable (held at their prior σ)"
    )];
    if let Some(n) = gyro_note {
        notes.push(n);
    } else if h {
        notes.extend(fallback_note);
        notes.push(format!(
            "horizontal bias from the magnetometer–accelerometer dot product over {} quasi-static samples covering {:.0}% of the heading circle; on a level road it cannot be told from the magnetometer's z-axis tilt (its non-orthogonality phi ±{:.2}°, lambda ±{:.2}°, carried in σ): roll and pitch are no better than that",
            lb.dot_samples,
            100.0 * lb.heading_coverage,
            o.mag_tilt_sigma_rad[1].to_degrees(),
            o.mag_tilt_sigma_rad[0].to_degrees(),
        ));
    } else {
        notes.extend(fallback_note);
        notes.push(format!(
            "horizontal bias not observable from this run (headings covered: {:.0}%): held at 0 with prior σ {:.3} m/s2",
            100.0 * lb.heading_coverage,
            o.prior_sigma_mps2
        ));
    }
    SensorResult {
        calibration,
        data,
        notes,
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::expect_used)]

    use super::*;
    use adsim_core::calib::{Input, Magnitudes, Sigmas, calibrate};
    use adsim_core::math::UnitQuaternion;
    use rand::{SeedableRng, rngs::StdRng};
    use rand_distr::{Distribution, Normal};

    /// The INPE field (NED, nT) and its inclination.
    const B_NED: [f64; 3] = [17_414.0, -6_675.0, -13_537.0];

    /// A vehicle circling four times on a slightly tilted lot: the magnetometer's raw samples
    /// (`truth` applied, 7 nT noise) and the epoch pairs with an exact accelerometer.
    fn circling(truth: &CalibrationParams, n: usize) -> (Vec<[f64; 3]>, EpochPairs) {
        let mut rng = StdRng::seed_from_u64(6_300);
        let noise = Normal::new(0.0, 7.0).unwrap();
        let b = Vector3::from(B_NED);
        let g = Vector3::new(0.0, 0.0, -9.786);
        let mut samples = Vec::with_capacity(n);
        let mut pairs = EpochPairs::default();
        for k in 0..n {
            let yaw = core::f64::consts::TAU * 4.0 * k as f64 / n as f64;
            let pitch = 0.5f64.to_radians() * yaw.cos();
            let roll = 0.4f64.to_radians() + 0.3f64.to_radians() * yaw.sin();
            let body_from_ned = UnitQuaternion::from_euler_angles(roll, pitch, yaw).inverse();
            let m = truth.distort(&(body_from_ned * b))
                + Vector3::from_fn(|_, _| noise.sample(&mut rng));
            let m = [m.x, m.y, m.z];
            samples.push(m);
            let f = body_from_ned * g;
            pairs.mag_nt.push(m);
            pairs.accel_mps2.push([f.x, f.y, f.z]);
        }
        (samples, pairs)
    }

    /// On a level road the magnitude leaves the magnetometer's common horizontal scale to its
    /// prior (it trades against bias z); the mean magnetometer–gravity angle against IGRF's
    /// inclination determines it. A unit drawn 2 % off in x and y (2 prior σ) is brought back
    /// within its new σ, b/a is kept, and the angle's mean error shrinks to the noise.
    #[test]
    fn the_mean_dip_determines_the_horizontal_scale_on_a_level_road() {
        let truth = CalibrationParams {
            bias: Vector3::new(-2_593.0, 261.7, -3_346.2),
            scale: Vector3::new(1.02, 1.025, 0.995),
            misalignment_rad: Vector3::new(0.004, 0.0, 0.0),
        };
        let (samples, pairs) = circling(&truth, 6_000);
        let b = Vector3::from(B_NED);
        let incl = b.z.atan2(b.x.hypot(b.y));
        let options = Options {
            inclination_rad: Some(incl),
            reference_sigma: ReferenceSigma::Absolute(adsim_core::geomag::IGRF_LOCAL_SIGMA_NT),
            ..prior::HMR2300.options(ModelChoice::Fixed(Model::Horizontal))
        };
        let input = Input {
            samples: &samples,
            reference: Magnitudes::Constant(b.norm()),
            sigma: Sigmas::Constant(7.0),
        };
        let mut scratch = vec![0.0; samples.len()];
        let mut cal = calibrate(&input, &options, &mut scratch).unwrap();
        assert_eq!(cal.model, Model::Horizontal);
        assert!(!cal.estimated[3], "scale x is held by the horizontal model");
        let reference = core::f64::consts::FRAC_PI_2 + incl;
        let accel = CalibrationParams::IDENTITY;
        let error_before = mean_dip_rad(&pairs, &cal.params, &accel).unwrap() - reference;
        let ratio_before = cal.params.scale.y / cal.params.scale.x;
        let sigma_rad = adsim_core::geomag::IGRF_LOCAL_SIGMA_NT / b.norm();
        // The exact accelerometer of this test, with the σ a road's m·f gives its bias.
        let accel_cov = adsim_core::math::Matrix3::identity() * 0.1f64.powi(2);
        let note =
            dip_mean_update(&pairs, &mut cal, (&accel, &accel_cov), incl, sigma_rad).unwrap();
        let error_after = mean_dip_rad(&pairs, &cal.params, &accel).unwrap() - reference;
        // 2 % of horizontal scale is about 1.6° of angle at INPE.
        assert!(error_before.abs() > 1f64.to_radians(), "{error_before}");
        assert!(
            error_after.abs() < 0.2 * error_before.abs(),
            "{error_before} -> {error_after}"
        );
        let a_err = cal.params.scale.x - truth.scale.x;
        assert!(
            a_err.abs() <= 3.0 * cal.std[3] && cal.std[3] < 0.5 * prior::HMR2300.scale_std,
            "scale x {} (truth {}, σ {}): {note}",
            cal.params.scale.x,
            truth.scale.x,
            cal.std[3]
        );
        assert!(!cal.estimated[3], "the flags stay the model's: {note}");
        let ratio_after = cal.params.scale.y / cal.params.scale.x;
        assert!(
            (ratio_after - ratio_before).abs() < 1e-3,
            "{ratio_before} -> {ratio_after}"
        );
    }

    /// The mean-dip update's accelerometer covariance: the level bias's own over the whole
    /// circle; over part of it only with the gyros' bias (independent of the magnetometer),
    /// with the towed vehicle's allowance on the two horizontal axes; never with the dot
    /// product's bias over part of the circle (correlated with the magnetometer's own tilt).
    #[test]
    fn a_short_run_s_mean_dip_update_needs_the_gyros_horizontal_bias() {
        let c = adsim_core::math::Matrix3::from_diagonal(&Vector3::new(9e-4, 1e-3, 4e-3));
        let lb = |coverage: f64| LevelAccelBias {
            bias: [0.1, -0.2, 0.05],
            covariance: c,
            horizontal_estimated: true,
            static_samples: 900,
            dot_samples: 1400,
            heading_coverage: coverage,
            dot_residual_rms: 0.01,
        };
        for gyro in [false, true] {
            assert_eq!(dip_update_accel_covariance(&lb(1.0), gyro), Some(c));
        }
        assert_eq!(dip_update_accel_covariance(&lb(0.53), false), None);
        let d = SensorNoise::default().accel_dynamic_mps2.powi(2);
        let partial = dip_update_accel_covariance(&lb(0.53), true).unwrap();
        let mut expected = c;
        expected[(0, 0)] += d;
        expected[(1, 1)] += d;
        assert_eq!(partial, expected);
    }

    /// An angle far outside what the calibration's σ allows (here a sensor whose z axis is
    /// upside down relative to the accelerometer's) is not pulled in: the update refuses.
    #[test]
    fn the_mean_dip_update_refuses_a_far_angle() {
        let truth = CalibrationParams {
            bias: Vector3::new(-2_593.0, 261.7, -3_346.2),
            ..CalibrationParams::IDENTITY
        };
        let (samples, mut pairs) = circling(&truth, 3_000);
        for f in &mut pairs.accel_mps2 {
            f[2] = -f[2];
        }
        let b = Vector3::from(B_NED);
        let incl = b.z.atan2(b.x.hypot(b.y));
        let options = Options {
            inclination_rad: Some(incl),
            ..prior::HMR2300.options(ModelChoice::Fixed(Model::Horizontal))
        };
        let input = Input {
            samples: &samples,
            reference: Magnitudes::Constant(b.norm()),
            sigma: Sigmas::Constant(7.0),
        };
        let mut scratch = vec![0.0; samples.len()];
        let mut cal = calibrate(&input, &options, &mut scratch).unwrap();
        let before = cal;
        let accel = CalibrationParams::IDENTITY;
        let accel_cov = adsim_core::math::Matrix3::identity() * 0.1f64.powi(2);
        let update = dip_mean_update(
            &pairs,
            &mut cal,
            (&accel, &accel_cov),
            incl,
            adsim_core::geomag::IGRF_LOCAL_SIGMA_NT / b.norm(),
        );
        assert!(update.is_none());
        assert_eq!(cal.params, before.params);
    }

    /// A level IMU at rest, turned by 180° about the vertical, at rest again (20 Hz): its
    /// specific force with a horizontal bias, its rates with a gyro bias, and the static
    /// samples with gravity as the run calibration has them.
    fn half_turn_run(bias: [f64; 3], rates: bool) -> (CalibrationRun, CalibrationData) {
        let g = 9.786;
        let dt = 0.05;
        let bg = Vector3::new(0.003, -0.002, 0.001);
        let mut rng = StdRng::seed_from_u64(41);
        let noise = Normal::new(0.0, 0.0098).unwrap();
        let mut run = CalibrationRun::default();
        let mut statics = CalibrationData::default();
        let mut yaw: f64 = 0.0;
        for k in 0..2400 {
            let t = k as f64 * dt;
            let u = ((t - 40.0) / 20.0).clamp(0.0, 1.0);
            let rate = if u > 0.0 && u < 1.0 {
                core::f64::consts::PI
                    * core::f64::consts::FRAC_PI_2
                    * (core::f64::consts::PI * u).sin()
                    / 20.0
            } else {
                0.0
            };
            // Gravity in a body tilted 0.3° about x, turned by `yaw` about the vertical.
            let tilt = UnitQuaternion::from_euler_angles(0.3f64.to_radians(), 0.0, yaw);
            let gb = tilt.inverse() * Vector3::new(0.0, 0.0, -g);
            let f = gb + Vector3::from(bias) + Vector3::from_fn(|_, _| noise.sample(&mut rng));
            run.imu_time_s.push(t);
            run.specific_force.push([f.x, f.y, f.z]);
            let w = if rates {
                Vector3::new(0.0, 0.0, rate) + bg
            } else {
                Vector3::zeros()
            };
            run.rate_rps.push([w.x, w.y, w.z]);
            if rate == 0.0 {
                statics.samples.push([f.x, f.y, f.z]);
                statics.reference.push(g);
            }
            yaw += rate * dt;
        }
        (run, statics)
    }

    /// Across a half turn the gyros determine the horizontal accelerometer bias, far below
    /// its prior and within its σ, without any magnetometer.
    #[test]
    fn the_gyros_determine_the_horizontal_accelerometer_bias_across_a_turn() {
        // A small bias, and a large one (street seed 61's truth: 1.46 m/s² across gravity
        // tilts the raw static direction by 9.3°; composing the bias along that direction had
        // left x 0.12 m/s², 6σ here, short).
        for bias in [[0.35, -0.25, 0.1], [-1.271, 0.719, 0.859]] {
            let (run, statics) = half_turn_run(bias, true);
            let lopts = LevelAccelOptions::default();
            let (g, lb) =
                gyro_level_bias(&run, &statics, &lopts, &RunCalOptions::default()).unwrap();
            assert!(g.turn_windows >= 1, "{g:?}");
            for (i, truth) in bias.iter().enumerate().take(2) {
                let s = lb.covariance[(i, i)].sqrt();
                assert!(s < 0.1 * lopts.prior_sigma_mps2, "{i}: σ {s}");
                assert!(
                    (lb.bias[i] - truth).abs() < 3.0 * s,
                    "{i}: {} vs {truth} (σ {s})",
                    lb.bias[i]
                );
            }
            assert!((lb.bias[2] - bias[2]).abs() < 0.02, "{:?}", lb.bias);
        }
    }

    /// The gyro path turns about the sensor's z axis: an IMU mounted on its side (gravity
    /// along x) is refused with the reason, not solved as if z were vertical.
    #[test]
    fn the_gyro_path_needs_the_sensor_z_axis_near_the_vertical() {
        let (mut run, mut statics) = half_turn_run([0.2, -0.1, 0.05], true);
        let side = |v: &mut [f64; 3]| *v = [v[2], v[1], -v[0]];
        run.specific_force.iter_mut().for_each(side);
        statics.samples.iter_mut().for_each(side);
        let e = gyro_level_bias(
            &run,
            &statics,
            &LevelAccelOptions::default(),
            &RunCalOptions::default(),
        )
        .unwrap_err();
        assert!(e.contains("z axis"), "{e}");
    }

    /// Without rates (no gyro) or without a turn the gyro path says why and is not taken.
    #[test]
    fn without_a_gyro_or_a_turn_the_gyro_path_says_why() {
        let (run, statics) = half_turn_run([0.3, 0.1, 0.0], false);
        let lopts = LevelAccelOptions::default();
        let e = gyro_level_bias(&run, &statics, &lopts, &RunCalOptions::default()).unwrap_err();
        assert!(e.contains("no gyro"), "{e}");
        let (mut run, statics) = half_turn_run([0.3, 0.1, 0.0], true);
        // Keep only the first 38 s (before the turn).
        run.imu_time_s.truncate(760);
        run.specific_force.truncate(760);
        run.rate_rps.truncate(760);
        let e = gyro_level_bias(&run, &statics, &lopts, &RunCalOptions::default()).unwrap_err();
        assert!(e.contains("does not turn"), "{e}");
        let empty = CalibrationRun::default();
        let e = gyro_level_bias(&empty, &statics, &lopts, &RunCalOptions::default()).unwrap_err();
        assert!(e.contains("no IMU rates"), "{e}");
    }

    #[test]
    fn path_cells_are_squares_numbered_by_first_visit() {
        // 25 m is 2.25e-4° of latitude; at 23° S a degree of longitude is 0.92 of one.
        let d = PATH_CELL_M / EARTH_RADIUS_M;
        let dlat = d.to_degrees();
        let p = [
            [-23.2, -45.86],
            [-23.2 + 0.5 * dlat, -45.86],
            [-23.2 + 1.5 * dlat, -45.86],
            [-23.2 - 0.5 * dlat, -45.86],
            [-23.2 + 0.5 * dlat, -45.86],
            [-23.2 + 4.5 * dlat, -45.86],
        ];
        let (cells, n) = path_cells(&p, PATH_CELL_M).unwrap();
        assert_eq!(cells, vec![0, 0, 1, 2, 0, 3]);
        assert_eq!(n, 4);
        // A table's fixes scattered by the receiver's error over 3 cells (75 m) are one place.
        assert!(path_cells(&p[..5], PATH_CELL_M).is_none());
        // Across the antimeridian: 179.9999° E and 179.9999° W are 22 m apart at the equator,
        // 179.999° W is 111 m from the first.
        let (cells, n) = path_cells(
            &[[0.0, 179.9999], [0.0, -179.9999], [0.0, -179.999]],
            PATH_CELL_M,
        )
        .unwrap();
        assert_eq!((cells, n), (vec![0, 0, 1], 2));
        assert!(path_cells(&[[0.0, 0.0], [f64::NAN, 0.0]], PATH_CELL_M).is_none());
        assert!(path_cells(&[], PATH_CELL_M).is_none());
    }

    /// Laps round a square block (200 m sides, right-hand corners of 12 m radius, 10 m/s,
    /// 10 Hz) at INPE, the field's true magnitude off |IGRF| by an error drawn per 25 m cell
    /// (the same at every lap): the magnetometer data with their positions.
    fn block_laps(truth: &CalibrationParams, laps: usize, seed: u64) -> CalibrationData {
        let mut rng = StdRng::seed_from_u64(seed);
        let noise = Normal::new(0.0, 7.0).unwrap();
        let field_error = Normal::new(0.0, 20.0).unwrap();
        let mut errors: std::collections::HashMap<(i64, i64), f64> = Default::default();
        let b = Vector3::from(B_NED);
        let (lat0, lon0) = (-23.2f64, -45.86f64);
        let (side, r, v, rate) = (200.0, 12.0, 10.0, 10.0);
        let corner = std::f64::consts::FRAC_PI_2 * r;
        let step = v / rate;
        let mut d = CalibrationData::default();
        let (mut north, mut east, mut heading) = (0.0f64, 0.0f64, 0.3f64);
        for _ in 0..laps {
            for _ in 0..4 {
                let mut s = 0.0;
                while s < side + corner {
                    let turn = if s >= side { step / r } else { 0.0 };
                    heading += turn;
                    north += step * heading.cos();
                    east += step * heading.sin();
                    s += step;
                    let key = ((north / 25.0).floor() as i64, (east / 25.0).floor() as i64);
                    let e = *errors
                        .entry(key)
                        .or_insert_with(|| field_error.sample(&mut rng));
                    let (sh, ch) = heading.sin_cos();
                    let body = Vector3::new(ch * b.x + sh * b.y, -sh * b.x + ch * b.y, b.z);
                    let m = truth.distort(&(body * (1.0 + e / b.norm())));
                    d.samples
                        .push([0, 1, 2].map(|i| m[i] + noise.sample(&mut rng)));
                    d.reference.push(b.norm());
                    d.position_deg.push([
                        lat0 + (north / EARTH_RADIUS_M).to_degrees(),
                        lon0 + (east / (EARTH_RADIUS_M * lat0.to_radians().cos())).to_degrees(),
                    ]);
                }
            }
        }
        d
    }

    #[test]
    fn the_magnetometer_carries_the_path_s_field_error_into_sigma() {
        let truth = CalibrationParams {
            bias: Vector3::new(2_000.0, -1_000.0, 500.0),
            scale: Vector3::new(1.0, 0.99, 1.0),
            misalignment_rad: Vector3::new(-0.004, 0.0, 0.0),
        };
        let opts = RunCalOptions::default();
        let options = Options {
            reference_sigma: ReferenceSigma::Absolute(opts.reference_sigma_nt),
            inclination_rad: Some((-B_NED[2] / B_NED[0].hypot(B_NED[1])).atan()),
            // The σ is tested here, not the time blocks' judgement of the model.
            stability_blocks: 0,
            ..run_options(ModelChoice::Fixed(Model::Horizontal), &opts.mag_prior)
        };
        let data = block_laps(&truth, 6, 7);
        let plain = solve(&data, 7.0, &options, &Serial).unwrap();
        let (with_path, note) = solve_mag(&data, 7.0, &options, &Serial).unwrap();
        let note = note.expect("a run round a block carries the path's field error");
        assert!(note.contains("reference field along the path"), "{note}");
        assert_eq!(with_path.params, plain.params, "only sigma changes");
        assert!(
            with_path.std[6] > 1.5 * plain.std[6],
            "rho sigma {:.5} -> {:.5} deg",
            plain.std[6].to_degrees(),
            with_path.std[6].to_degrees()
        );
        // Without positions (a CSV, the accelerometer) the calibration is the solver's own.
        let no_positions = CalibrationData {
            position_deg: Vec::new(),
            ..data.clone()
        };
        let (same, none) = solve_mag(&no_positions, 7.0, &options, &Serial).unwrap();
        assert!(none.is_none());
        assert_eq!(same, plain);
        // At one place (a table) there is nothing along a path to carry.
        let one_place = CalibrationData {
            position_deg: vec![[-23.2, -45.86]; data.samples.len()],
            ..data
        };
        let (same, none) = solve_mag(&one_place, 7.0, &options, &Serial).unwrap();
        assert!(none.is_none());
        assert_eq!(same, plain);
    }

    /// A vehicle that stops at one place (every quasi-static epoch at one heading, level) with
    /// a horizontal accelerometer bias no such run determines, held at 0: the calibrated
    /// magnetometer uncovers the bias's tilt in the mean dip. Held at the IMU400's prior σ
    /// (0.05 g) the self-check accepts it, since the calibration says that it does not know the
    /// angle better; claimed known to 0.005 g the same shift is refused. The σ is checked
    /// against the spread of the mean dip over biases drawn from the covariance.
    #[test]
    fn the_mean_dip_check_allows_what_the_calibration_holds_at_its_prior() {
        let mag_truth = CalibrationParams {
            bias: Vector3::new(8_000.0, -1_000.0, -8_000.0),
            ..CalibrationParams::IDENTITY
        };
        let (samples, _) = circling(&mag_truth, 4_000);
        let input = Input {
            samples: &samples,
            reference: Magnitudes::Constant(Vector3::from(B_NED).norm()),
            sigma: Sigmas::Constant(7.0),
        };
        let b = Vector3::from(B_NED);
        let incl = b.z.atan2(b.x.hypot(b.y));
        let opts = Options {
            inclination_rad: Some(incl),
            ..prior::HMR2300.options(ModelChoice::Fixed(Model::Horizontal))
        };
        let mut scratch = vec![0.0; samples.len()];
        let mag = calibrate(&input, &opts, &mut scratch).unwrap();
        // 480 stops at heading 30°, the accelerometer reading a y bias of 1.2 m/s².
        let mut rng = StdRng::seed_from_u64(127);
        let noise = Normal::new(0.0, 0.01).unwrap();
        let body_from_ned =
            UnitQuaternion::from_euler_angles(0.0, 0.0, 30f64.to_radians()).inverse();
        let m = mag_truth.distort(&(body_from_ned * Vector3::from(B_NED)));
        let f = body_from_ned * Vector3::new(0.0, 0.0, -9.786) + Vector3::new(0.0, 1.2, 0.0);
        let mut quiet = EpochPairs::default();
        for _ in 0..480 {
            let f = f + Vector3::from_fn(|_, _| noise.sample(&mut rng));
            quiet.mag_nt.push([m.x, m.y, m.z]);
            quiet.accel_mps2.push([f.x, f.y, f.z]);
        }
        let accel_held = |bias_sigma: f64| {
            let mut a = mag;
            a.params = CalibrationParams::IDENTITY;
            a.std = [
                bias_sigma, bias_sigma, 0.01, 0.01, 0.01, 0.01, 0.01, 0.01, 0.01,
            ];
            a.covariance = SMatrix::from_diagonal(&SVector::<f64, 9>::from(a.std.map(|x| x * x)));
            a
        };
        let (before, after) = dip_angles(&quiet, &mag.params, &CalibrationParams::IDENTITY);
        let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
        let reference = 90.0 + incl.to_degrees();
        let means = [mean(&before), mean(&after), reference];
        assert!(
            (means[1] - reference).abs() > 3.0 + (means[0] - reference).abs().min(3.0),
            "the test needs a bias that moves the calibrated mean dip: {means:?}"
        );

        let prior = accel_held(0.05 * 9.806_65);
        let (sigma, problem) = dip_mean_check(&quiet, Some(&mag), Some(&prior), means);
        let sigma = sigma.expect("computed where the plain tolerance fails");
        assert!(problem.is_none(), "{problem:?} (sigma {sigma:.2} deg)");

        // The σ is the spread of the mean dip over biases drawn from the covariance.
        let draw = Normal::new(0.0, 0.05 * 9.806_65).unwrap();
        let dips: Vec<f64> = (0..400)
            .map(|_| {
                let mut p = CalibrationParams::IDENTITY;
                p.bias = Vector3::new(draw.sample(&mut rng), draw.sample(&mut rng), 0.0);
                mean_dip_deg(&quiet, &mag.params, &p)
            })
            .collect();
        let spread = std_dev(&dips);
        eprintln!("mean dip {means:?}, sigma {sigma:.3} deg, drawn spread {spread:.3} deg");
        assert!(
            (0.85..1.15).contains(&(sigma / spread)),
            "sigma {sigma:.3} deg against the drawn spread {spread:.3} deg"
        );

        let tight = accel_held(0.005 * 9.806_65);
        let (_, problem) = dip_mean_check(&quiet, Some(&mag), Some(&tight), means);
        assert!(
            problem.is_some(),
            "a bias claimed known to 0.005 g must not explain the shift"
        );
    }

    /// The self-check's dip angles in blocks on every core, from the accelerometer half
    /// computed beforehand, are the serial ones, in order (an epoch dropped as not finite
    /// included).
    #[test]
    fn the_dip_angles_on_every_core_are_the_serial_ones() {
        let truth = CalibrationParams {
            bias: Vector3::new(300.0, -200.0, 150.0),
            ..CalibrationParams::IDENTITY
        };
        let (_, mut quiet) = circling(&truth, 203);
        quiet.accel_mps2[17] = [0.0; 3];
        let accel = CalibrationParams {
            bias: Vector3::new(0.02, -0.03, 0.01),
            ..CalibrationParams::IDENTITY
        };
        let serial = dip_angles(&quiet, &truth, &accel);
        assert_eq!(serial.0.len(), 202);
        let pre = QuietAccel::new(&quiet, &accel);
        for threads in [1, 2, 3] {
            let parallel = dip_angles_on(&quiet, &truth, &pre, &Cores(threads));
            assert_eq!(parallel, serial, "{threads} threads");
        }
    }

    #[test]
    fn the_cores_run_every_item_once_and_join_runs_both() {
        for (threads, len) in [(1, 5), (2, 0), (2, 1), (2, 4), (3, 7), (8, 3)] {
            let mut items: Vec<(usize, usize)> = (0..len).map(|i| (i, 0)).collect();
            Cores(threads).for_each(&mut items, |(i, runs)| *runs += 1 + *i);
            for (i, runs) in &items {
                assert_eq!(*runs, 1 + i, "{threads} threads, {len} items");
            }
        }
        let (a, b) = join(|| 1, || 2);
        assert_eq!((a, b), (1, Some(2)));
    }

    /// Table-like data: `n` samples of the field in orientations drawn over the sphere,
    /// `truth` applied, 7 nT noise.
    fn tumbling(truth: &CalibrationParams, n: usize) -> CalibrationData {
        let mut rng = StdRng::seed_from_u64(1_201);
        let noise = Normal::new(0.0, 7.0).unwrap();
        let axis = Normal::new(0.0, 1.0).unwrap();
        let b = Vector3::from(B_NED);
        let mut d = CalibrationData::default();
        for _ in 0..n {
            let q = UnitQuaternion::from_quaternion(adsim_core::math::Quaternion::new(
                axis.sample(&mut rng),
                axis.sample(&mut rng),
                axis.sample(&mut rng),
                axis.sample(&mut rng),
            ));
            let m = truth.distort(&(q * b));
            d.samples
                .push([0, 1, 2].map(|i| m[i] + noise.sample(&mut rng)));
            d.reference.push(b.norm());
        }
        d
    }

    #[test]
    fn the_time_blocks_on_every_core_give_the_serial_calibration() {
        // The blocks' fits are independent, each on its own samples and part of the scratch:
        // whichever thread runs which, the calibration is the same bit for bit (Debug prints
        // every f64 so that it reads back exactly).
        let truth = CalibrationParams {
            bias: Vector3::new(-3_369.0, 6_587.0, 6_643.0),
            scale: Vector3::new(1.01, 0.987, 1.005),
            misalignment_rad: Vector3::new(-0.015, 0.0035, -0.011),
        };
        let data = tumbling(&truth, 8_000);
        let options = run_options(ModelChoice::Auto, &prior::HMR2300);
        let serial = solve(&data, 7.0, &options, &Serial).unwrap();
        assert_eq!(serial.model, Model::Full);
        // Every block of the first split votes: each of their fits ran.
        assert_eq!(serial.stability.blocks, options.stability_blocks);
        assert_eq!(serial.stability.fitted, options.stability_blocks);
        for threads in [2, 3, 16] {
            let parallel = solve(&data, 7.0, &options, &Cores(threads)).unwrap();
            assert_eq!(
                format!("{parallel:?}"),
                format!("{serial:?}"),
                "{threads} threads"
            );
        }
    }
}
