//! Offline processing of a recorded run: load its decoded streams in file order, select the
//! calibration data (magnetometer against IGRF along the path, accelerometer against gravity on
//! static intervals), replay it through the [`Pipeline`], and score the result against the
//! run's truth where it has one.

use std::collections::BTreeMap;
use std::path::Path;

use adsim_core::attitude::attitude_error_rad;
pub use adsim_core::calib::accel::StaticDetector;
use adsim_core::calib::accel::detect_static;
use adsim_core::math::{UnitQuaternion, quat_from_wxyz};

use crate::align::{AlignConfig, AlignStats, Aligner};
use crate::pipeline::{AttitudeEstimate, AttitudeOutput, Pipeline, PipelineConfig, PipelineError};
use crate::run::{RunError, RunMessage, RunReader};
use crate::sim::Truth;
use crate::z12::GpsFix;

/// One decoded sample of a run.
#[derive(Clone, Debug, PartialEq)]
pub enum Sample {
    /// `/mag`: receive time, field (nT, sensor frame).
    Mag(i64, [f64; 3]),
    /// `/imu`: receive time, specific force (m/s²), rate (rad/s).
    Imu(i64, [f64; 3], [f64; 3]),
    /// `/gps/fix`: receive time, fix.
    Fix(i64, GpsFix),
}

/// The decoded streams of a run, in file order, plus its truth.
#[derive(Clone, Debug, Default)]
pub struct RunSamples {
    /// Samples in file (= arrival) order.
    pub samples: Vec<Sample>,
    /// True attitude at each IMU sample, keyed by the IMU sample's receive time (simulated runs).
    pub truth_attitude: BTreeMap<i64, UnitQuaternion<f64>>,
    /// The `truth_calibration.json` attachment (simulated runs).
    pub truth: Option<Truth>,
    /// Run metadata (`run` record).
    pub metadata: BTreeMap<String, String>,
    /// How the file ended, if it was cut.
    pub truncated: Option<String>,
    /// Messages that did not decode (skipped).
    pub bad_messages: u64,
    /// Counts of magnetometer, IMU and GPS samples.
    pub counts: [usize; 3],
}

impl RunSamples {
    /// True when the run's times were reconstructed from nominal rates (imported bare captures).
    pub fn reconstructed_time(&self) -> bool {
        self.metadata.get("reconstructed_time").is_some_and(|v| v == "true")
    }
}

/// Reads a run's decoded channels, truth, metadata and attachments.
pub fn load_run(path: &Path) -> Result<RunSamples, RunError> {
    let mut out = RunSamples::default();
    let mut reader = RunReader::open(path)?;
    for item in reader.by_ref() {
        match item {
            Ok(RunMessage::Mag { log_time_ns, msg }) => {
                out.counts[0] += 1;
                out.samples.push(Sample::Mag(log_time_ns, msg.field_nt));
            }
            Ok(RunMessage::Imu { log_time_ns, msg }) => {
                out.counts[1] += 1;
                out.samples.push(Sample::Imu(log_time_ns, msg.specific_force_mps2, msg.rate_rps));
            }
            Ok(RunMessage::Fix { log_time_ns, fix, .. }) => {
                out.counts[2] += 1;
                out.samples.push(Sample::Fix(log_time_ns, fix));
            }
            Ok(RunMessage::Truth { topic_suffix, log_time_ns, value }) if topic_suffix == "attitude" => {
                let q = value.get("quaternion_wxyz").and_then(|v| serde_json::from_value::<[f64; 4]>(v.clone()).ok());
                if let Some(q) = q.and_then(quat_from_wxyz) {
                    out.truth_attitude.insert(log_time_ns, q);
                }
            }
            Ok(_) => {}
            Err(_) => out.bad_messages += 1,
        }
    }
    out.truncated = reader.truncated();
    // Metadata and attachments: a cut file may have lost them; that is not an error here.
    if let Ok(meta) = RunReader::metadata(path) {
        for m in meta.into_iter().filter(|m| m.name == "run") {
            out.metadata.extend(m.entries);
        }
    }
    if let Ok(atts) = RunReader::attachments(path) {
        out.truth = atts
            .iter()
            .find(|a| a.name == "truth_calibration.json")
            .and_then(|a| a.json().ok())
            .and_then(|v| serde_json::from_value(v).ok());
    }
    Ok(out)
}

/// Calibration data of one sensor: samples (sensor frame), per-sample reference magnitude.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct CalibrationData {
    /// Samples (nT or m/s²).
    pub samples: Vec<[f64; 3]>,
    /// Reference magnitude at each sample.
    pub reference: Vec<f64>,
    /// Samples whose reference came from the configured site (no usable fix yet).
    pub from_site: usize,
    /// Samples whose reference came from an older fix while the latest was unusable.
    pub without_current_fix: usize,
    /// Samples left out (no reference yet).
    pub skipped: usize,
    /// Static intervals used (accelerometer only).
    pub intervals: usize,
}

/// The magnetometer's calibration data: every `/mag` sample with |IGRF| at the latest usable
/// fix (the same reference logic as the aligner; per-sample magnitude along the path).
pub fn magnetometer_data(run: &RunSamples, align: &AlignConfig) -> CalibrationData {
    let mut aligner = Aligner::new(align.clone());
    let mut d = CalibrationData::default();
    for s in &run.samples {
        match s {
            Sample::Fix(t, fix) => aligner.push_fix(*t, fix),
            Sample::Mag(t, m) => match aligner.reference_now(*t) {
                Some((r, flags)) => {
                    let b = r.mag_in_ned_nt;
                    d.samples.push(*m);
                    d.reference.push((b[0] * b[0] + b[1] * b[1] + b[2] * b[2]).sqrt());
                    d.from_site += usize::from(flags.site_reference);
                    d.without_current_fix += usize::from(flags.no_usable_fix && !flags.site_reference);
                }
                None => d.skipped += 1,
            },
            Sample::Imu(..) => {}
        }
    }
    d
}

/// The accelerometer's calibration data: IMU samples inside static windows (the core's
/// detector: small rate and small accelerometer spread), with the WGS-84 normal gravity at the
/// latest usable fix as reference magnitude.
pub fn accelerometer_data(run: &RunSamples, align: &AlignConfig, detector: &StaticDetector) -> CalibrationData {
    let mut aligner = Aligner::new(align.clone());
    let mut accel = Vec::new();
    let mut rate = Vec::new();
    let mut refs = Vec::new();
    for s in &run.samples {
        match s {
            Sample::Fix(t, fix) => aligner.push_fix(*t, fix),
            Sample::Imu(t, f, w) => {
                accel.push(*f);
                rate.push(*w);
                refs.push(aligner.reference_now(*t));
            }
            Sample::Mag(..) => {}
        }
    }
    let mut is_static = vec![false; accel.len()];
    let mut d = CalibrationData::default();
    if detect_static(&rate, &accel, detector, &mut is_static).is_err() {
        return d;
    }
    let mut previous = false;
    for ((f, r), &st) in accel.iter().zip(&refs).zip(&is_static) {
        if st && !previous {
            d.intervals += 1;
        }
        previous = st;
        if !st {
            continue;
        }
        match r {
            Some((r, flags)) => {
                d.samples.push(*f);
                d.reference.push(r.gravity_mps2);
                d.from_site += usize::from(flags.site_reference);
                d.without_current_fix += usize::from(flags.no_usable_fix && !flags.site_reference);
            }
            None => d.skipped += 1,
        }
    }
    d
}

/// Replays a run through a pipeline: all attitude outputs, in order, and the aligner's counts.
pub fn replay(run: &RunSamples, mut config: PipelineConfig) -> Result<(Vec<AttitudeOutput>, AlignStats), PipelineError> {
    config.align.reconstructed_time |= run.reconstructed_time();
    let mut p = Pipeline::new(config)?;
    let mut out = Vec::new();
    for s in &run.samples {
        let o = match s {
            Sample::Mag(t, m) => p.push_mag(*t, *m),
            Sample::Imu(t, f, w) => p.push_imu(*t, *f, *w),
            Sample::Fix(t, fix) => {
                p.push_fix(*t, fix);
                None
            }
        };
        out.extend(o);
        while let Some(o) = p.pop_output() {
            out.push(o);
        }
    }
    Ok((out, p.aligner().stats()))
}

/// Error statistics of one angle (degrees).
#[derive(Copy, Clone, Debug, PartialEq, Default)]
pub struct AngleStats {
    /// Root mean square of the error.
    pub rms_deg: f64,
    /// Smallest (most negative) error.
    pub min_deg: f64,
    /// Largest error.
    pub max_deg: f64,
    /// Mean reported σ.
    pub mean_std_deg: f64,
    /// Fraction of epochs with |error| ≤ 3σ.
    pub within_3sigma: f64,
}

/// Scores of one attitude solution against the truth.
#[derive(Copy, Clone, Debug, PartialEq, Default)]
pub struct SolutionScore {
    /// Roll, pitch, heading error statistics (estimate − truth).
    pub angles: [AngleStats; 3],
    /// Mean NEES of the attitude error (3 for an honest covariance).
    pub nees_mean: f64,
    /// Fraction of epochs with NEES below the χ²₃ 99 % point (11.34).
    pub nees_within_99: f64,
    /// Epochs scored.
    pub epochs: usize,
}

/// χ²₃ 99 % point.
pub const CHI2_3DOF_99: f64 = 11.345;

/// Scores of both solutions; `None` without truth or without matching epochs.
#[derive(Copy, Clone, Debug, PartialEq, Default)]
pub struct Evaluation {
    /// Uncalibrated.
    pub uncalibrated: SolutionScore,
    /// Calibrated (when computed).
    pub calibrated: Option<SolutionScore>,
}

fn wrap_deg(d: f64) -> f64 {
    (d + 180.0).rem_euclid(360.0) - 180.0
}

/// Errors (deg) of an estimate against the truth: roll, pitch, heading (wrapped to ±180°).
pub fn euler_errors_deg(est: &AttitudeEstimate, q_true: &UnitQuaternion<f64>) -> [f64; 3] {
    let t = adsim_core::attitude::euler_from_quaternion(q_true);
    let e = est.euler;
    [
        wrap_deg((e.roll_rad - t.roll_rad).to_degrees()),
        (e.pitch_rad - t.pitch_rad).to_degrees(),
        wrap_deg((e.heading_rad - t.heading_rad).to_degrees()),
    ]
}

fn score(pairs: &[(&AttitudeEstimate, &UnitQuaternion<f64>)]) -> SolutionScore {
    let n = pairs.len();
    if n == 0 {
        return SolutionScore::default();
    }
    let mut angles = [AngleStats { min_deg: f64::INFINITY, max_deg: f64::NEG_INFINITY, ..AngleStats::default() }; 3];
    let mut nees_sum = 0.0;
    let mut nees_n = 0usize;
    let mut nees_ok = 0usize;
    for (est, q) in pairs {
        let err = euler_errors_deg(est, q);
        for i in 0..3 {
            let a = &mut angles[i];
            let s = est.euler_std_rad[i].to_degrees();
            a.rms_deg += err[i] * err[i];
            a.min_deg = a.min_deg.min(err[i]);
            a.max_deg = a.max_deg.max(err[i]);
            a.mean_std_deg += s;
            a.within_3sigma += f64::from(u8::from(err[i].abs() <= 3.0 * s));
        }
        if let Some(v) = est.nees(q)
            && v.is_finite()
        {
            nees_sum += v;
            nees_n += 1;
            nees_ok += usize::from(v <= CHI2_3DOF_99);
        }
    }
    for a in &mut angles {
        a.rms_deg = (a.rms_deg / n as f64).sqrt();
        a.mean_std_deg /= n as f64;
        a.within_3sigma /= n as f64;
    }
    SolutionScore {
        angles,
        nees_mean: if nees_n > 0 { nees_sum / nees_n as f64 } else { f64::NAN },
        nees_within_99: if nees_n > 0 { nees_ok as f64 / nees_n as f64 } else { f64::NAN },
        epochs: n,
    }
}

/// Scores the outputs against the truth attitude at the same epoch times.
pub fn evaluate(outputs: &[AttitudeOutput], truth: &BTreeMap<i64, UnitQuaternion<f64>>) -> Option<Evaluation> {
    if truth.is_empty() {
        return None;
    }
    let mut unc = Vec::new();
    let mut cal = Vec::new();
    let mut any_cal = false;
    for o in outputs {
        let Some(q) = truth.get(&o.epoch.t_ns) else { continue };
        if let Ok(e) = &o.uncalibrated {
            unc.push((e, q));
        }
        if let Some(c) = &o.calibrated {
            any_cal = true;
            if let Ok(e) = c {
                cal.push((e, q));
            }
        }
    }
    if unc.is_empty() {
        return None;
    }
    Some(Evaluation { uncalibrated: score(&unc), calibrated: any_cal.then(|| score(&cal)) })
}

/// The body-frame attitude error of an estimate (rad), for callers that want the vector.
pub fn attitude_error(est: &AttitudeEstimate, q_true: &UnitQuaternion<f64>) -> [f64; 3] {
    attitude_error_rad(q_true, &est.ned_from_body).into()
}
