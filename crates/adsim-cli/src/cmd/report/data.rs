//! What the report shows, taken from the library: the run's decoded streams
//! (`offline::load_run`), its calibration (`runcal` or a cal.json), the attitude replay
//! (`offline::replay`), the calibration data (`offline::magnetometer_data`, …) and one pass
//! over the raw records for the data health and `/attitude/filtered`.

use std::collections::BTreeMap;
use std::path::Path;

use adsim_core::attitude::euler_from_quaternion;
use adsim_core::calib::CalibrationParams;
use adsim_core::geomag::{Geodetic, ecef_from_geodetic, ned_from_ecef};
use adsim_core::math::{Matrix3, Vector3};
use adsim_io::calfile::{CalFile, SensorCalibration};
use adsim_io::engine::info::{InfoOptions, summarize_with};
use adsim_io::offline::{
    CalibrationData, Evaluation, RunSamples, Sample, accelerometer_data, evaluate,
    magnetometer_data, replay,
};
use adsim_io::pipeline::{AttitudeEstimate, AttitudeOutput, PipelineConfig};
use adsim_io::run::{AttitudeMessage, RawMessage, topic};
use adsim_io::runcal::RunCalOptions;
use adsim_io::sim::Truth;
use adsim_io::sim::truth::{MPS2_PER_G, NT_PER_MG};
use anyhow::Context;

/// The `/attitude/filtered` topic (written by the gyro-aided filter when the run has one).
pub const ATTITUDE_FILTERED: &str = topic::ATTITUDE_FILTERED;

/// Series sharing one time axis (seconds since the run's start); NaN = no value.
#[derive(Clone, Debug, Default)]
pub struct Group {
    pub t_s: Vec<f64>,
    pub series: BTreeMap<String, Vec<f64>>,
}

impl Group {
    fn push_series(&mut self, key: &str, values: Vec<f64>) {
        debug_assert_eq!(values.len(), self.t_s.len());
        self.series.insert(key.to_string(), values);
    }
}

/// One GPS position of the path (Fig. 4).
#[derive(Clone, Debug)]
pub struct PathPoint {
    pub t_s: f64,
    pub east_m: f64,
    pub north_m: f64,
    pub heading_deg: f64,
    pub pdop: Option<f64>,
    pub usable: bool,
}

/// Magnetometer (or accelerometer) samples with the fitted surface.
#[derive(Clone, Debug)]
pub struct Scatter {
    pub sensor: &'static str,
    /// Raw samples, display unit.
    pub raw: Vec<[f64; 3]>,
    /// Calibrated samples, display unit.
    pub calibrated: Vec<[f64; 3]>,
    /// Mean reference magnitude, display unit.
    pub radius: f64,
    /// The fitted ellipsoid: `m = L·h + o`, |h| = radius.
    pub forward: Matrix3<f64>,
    pub bias: Vector3<f64>,
    /// False when there is no calibration (the surface is then not drawn).
    pub fitted: bool,
}

/// ‖h‖ − H of one sensor's calibration data, raw and calibrated.
#[derive(Clone, Debug)]
pub struct Residuals {
    pub sensor: &'static str,
    pub unit: &'static str,
    pub before: Vec<f64>,
    pub after: Vec<f64>,
    /// The sensor's noise σ per axis (the residual's σ for a well-fitted calibration).
    pub noise_sigma: f64,
}

/// One row of Table 1 / Table 2.
#[derive(Clone, Debug)]
pub struct ParamRow {
    pub name: &'static str,
    /// Value and σ in the paper's unit (mG, g; scale factor; degrees).
    pub value: f64,
    pub sigma: f64,
    /// Value and σ in the file's SI unit (nT, m/s²; scale factor; rad).
    pub value_si: f64,
    pub sigma_si: f64,
    pub estimated: bool,
    /// Why it was held (empty when estimated).
    pub held_why: String,
    /// Simulated runs: the truth (paper unit) and (estimate − truth)/σ.
    pub truth: Option<(f64, f64)>,
}

/// One sensor's table.
#[derive(Clone, Debug)]
pub struct CalTable {
    pub title: String,
    pub sensor: &'static str,
    pub model: String,
    pub unit_si: &'static str,
    pub unit_paper: &'static str,
    pub samples: usize,
    pub outliers: usize,
    pub variance_factor: f64,
    pub rows: Vec<ParamRow>,
    pub unobservable: Vec<String>,
}

/// One topic's health.
#[derive(Clone, Debug, Default)]
pub struct TopicHealth {
    pub topic: String,
    pub schema: String,
    pub messages: u64,
    pub rate_hz: f64,
    pub gaps: usize,
    pub largest_gap_s: f64,
    pub largest_gap_at_s: f64,
    pub bad: u64,
}

/// Data health of the run.
#[derive(Clone, Debug, Default)]
pub struct Health {
    pub topics: Vec<TopicHealth>,
    pub decode_errors: Vec<(String, String, u64)>,
    pub truncated: Option<String>,
    pub file_bytes: u64,
    pub messages: u64,
    pub aligner: Vec<(String, u64)>,
}

/// Everything the report shows.
pub struct ReportData {
    pub file_name: String,
    pub start_ns: i64,
    pub duration_s: f64,
    pub metadata: BTreeMap<String, String>,
    pub calibration_source: String,
    pub calibration_problem: Option<String>,
    pub notes: Vec<String>,
    pub limitations: Vec<String>,
    pub epochs: usize,
    pub attitude: Group,
    pub filtered: Option<Group>,
    pub gps: Group,
    pub rates: Group,
    pub pdop_limit: f64,
    pub path: Vec<PathPoint>,
    pub path_heading_source: &'static str,
    pub scatter: Vec<Scatter>,
    pub residuals: Vec<Residuals>,
    pub tables: Vec<CalTable>,
    pub self_check: Vec<(String, String)>,
    pub health: Health,
    pub has_truth: bool,
}

/// The run's calibration for the report: a cal.json, or the run calibrated on the spot.
pub enum CalSource {
    File(std::path::PathBuf, Box<CalFile>),
    Run(Box<RunCalOptions>),
}

/// Builds everything from the run.
pub fn extract(
    path: &Path,
    run: &RunSamples,
    cal: CalSource,
    pipeline: PipelineConfig,
) -> anyhow::Result<ReportData> {
    let align = pipeline.align.clone();
    let noise = pipeline.noise;
    let mut notes = Vec::new();
    let mut calibration_problem = None;
    let (calfile, calibration_source) = match cal {
        CalSource::File(p, f) => (Some(*f), format!("from {}", p.display())),
        CalSource::Run(opts) => match adsim_io::runcal::calibrate_run(run, &opts) {
            Ok(rc) => {
                notes.extend(rc.notes());
                (
                    Some(rc.file),
                    "computed from this run (adsim calibrate RUN)".to_string(),
                )
            }
            Err(e) => {
                calibration_problem = Some(e.to_string());
                (None, "none: the run could not be calibrated".to_string())
            }
        },
    };
    let config = PipelineConfig {
        calibration: calfile.clone(),
        ..pipeline
    };
    let limitations = adsim_io::pipeline::EpochSolver::new(&config)
        .map(|s| s.limitations(config.calibration.as_ref()))
        .unwrap_or_default();
    let (outputs, align_stats) = replay(run, config).context("attitude pipeline")?;
    let evaluation = evaluate(&outputs, &run.truth_attitude);

    let start_ns = first_time(run).unwrap_or(0);
    let last_ns = run
        .samples
        .iter()
        .map(sample_time)
        .max()
        .unwrap_or(start_ns);
    let secs = |t: i64| (t - start_ns) as f64 * 1e-9;

    let mag_params = calfile
        .as_ref()
        .and_then(|f| f.magnetometer.as_ref())
        .map(SensorCalibration::params_nt_or_mps2);
    let accel_params = calfile
        .as_ref()
        .and_then(|f| f.accelerometer.as_ref())
        .map(SensorCalibration::params_nt_or_mps2);

    let attitude = attitude_group(&outputs, run, &secs, mag_params.as_ref());
    let raw = raw_pass(path, start_ns)?;
    let filtered = raw.filtered;

    let gps = gps_group(run, &secs);
    let (path_points, path_heading_source) = path_points(run, &outputs, &secs);

    let mag_data = magnetometer_data(run, &align);
    let accel_data = accelerometer_data(run, &align, &RunCalOptions::default().detector);
    let mut scatter = Vec::new();
    let mut residuals = Vec::new();
    if !mag_data.samples.is_empty() {
        let p = mag_params.unwrap_or(CalibrationParams::IDENTITY);
        let mut sc = make_scatter("magnetometer", &mag_data, &p);
        sc.fitted = mag_params.is_some();
        scatter.push(sc);
        residuals.push(make_residuals(
            "magnetometer",
            "nT",
            &mag_data,
            &p,
            noise.mag_nt,
        ));
    }
    if let Some(p) = accel_params.as_ref()
        && !accel_data.samples.is_empty()
    {
        residuals.push(make_residuals(
            "accelerometer",
            "m/s²",
            &accel_data,
            p,
            noise.accel_mps2,
        ));
    }

    let tables = calfile
        .as_ref()
        .map(|f| tables(f, run.truth.as_ref()))
        .unwrap_or_default();
    let self_check = self_check(&residuals, evaluation.as_ref(), &outputs);

    let mut health = raw.health;
    health.aligner = vec![
        ("epochs".into(), align_stats.epochs),
        (
            "epochs without a usable fix".into(),
            align_stats.epochs_without_usable_fix,
        ),
        (
            "IMU dropped: before the first magnetometer sample".into(),
            align_stats.dropped_before_first_mag,
        ),
        (
            "IMU dropped: magnetometer gap".into(),
            align_stats.dropped_mag_gap,
        ),
        (
            "IMU dropped: no reference (no usable fix, no --site)".into(),
            align_stats.dropped_no_reference,
        ),
        (
            "IMU dropped: overflow (magnetometer stalled)".into(),
            align_stats.dropped_overflow,
        ),
        (
            "magnetometer samples out of order".into(),
            align_stats.mag_out_of_order,
        ),
        ("fixes".into(), align_stats.fixes),
        ("usable fixes".into(), align_stats.usable_fixes),
        (
            "reference evaluations that failed".into(),
            align_stats.reference_errors,
        ),
        ("messages that did not decode".into(), run.bad_messages),
    ];
    if health.truncated.is_none() {
        health.truncated = run.truncated.clone();
    }

    Ok(ReportData {
        file_name: path.file_name().map_or_else(
            || path.display().to_string(),
            |n| n.to_string_lossy().into_owned(),
        ),
        start_ns,
        duration_s: secs(last_ns),
        metadata: run.metadata.clone(),
        calibration_source,
        calibration_problem,
        notes,
        limitations,
        epochs: outputs.len(),
        attitude,
        filtered,
        gps,
        rates: raw.rates,
        pdop_limit: align.pdop_limit,
        path: path_points,
        path_heading_source,
        scatter,
        residuals,
        tables,
        self_check,
        health,
        has_truth: !run.truth_attitude.is_empty(),
    })
}

fn sample_time(s: &Sample) -> i64 {
    match s {
        Sample::Mag(t, _) | Sample::Imu(t, ..) | Sample::Fix(t, _) => *t,
    }
}

fn first_time(run: &RunSamples) -> Option<i64> {
    run.samples.iter().map(sample_time).min()
}

fn wrap180(d: f64) -> f64 {
    (d + 180.0).rem_euclid(360.0) - 180.0
}

fn norm(v: &[f64; 3]) -> f64 {
    (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt()
}

const ANGLES: [&str; 3] = ["roll", "pitch", "heading"];

/// Roll, pitch, heading (deg) and their σ of an estimate.
fn angles(e: &AttitudeEstimate) -> ([f64; 3], [f64; 3]) {
    let mut d = e.euler_deg();
    d[2] = d[2].rem_euclid(360.0);
    (d, e.euler_std_rad.map(f64::to_degrees))
}

/// The attitude epochs: uncalibrated, calibrated, truth (with ±σ bands), the differences
/// calibrated − uncalibrated, the errors against the truth, and ‖m‖ raw/calibrated vs |IGRF|.
fn attitude_group(
    outputs: &[AttitudeOutput],
    run: &RunSamples,
    secs: &dyn Fn(i64) -> f64,
    mag_params: Option<&CalibrationParams>,
) -> Group {
    let n = outputs.len();
    let mut g = Group {
        t_s: outputs.iter().map(|o| secs(o.epoch.t_ns)).collect(),
        ..Group::default()
    };
    let nan = || vec![f64::NAN; n];
    let mut unc: [Vec<f64>; 3] = [nan(), nan(), nan()];
    let mut unc_s: [Vec<f64>; 3] = [nan(), nan(), nan()];
    let mut cal: [Vec<f64>; 3] = [nan(), nan(), nan()];
    let mut cal_s: [Vec<f64>; 3] = [nan(), nan(), nan()];
    let mut truth: [Vec<f64>; 3] = [nan(), nan(), nan()];
    let mut m_raw = nan();
    let mut m_cal = nan();
    let mut igrf = nan();
    let mut any_cal = false;
    for (k, o) in outputs.iter().enumerate() {
        if let Ok(e) = &o.uncalibrated {
            let (d, s) = angles(e);
            for i in 0..3 {
                unc[i][k] = d[i];
                unc_s[i][k] = s[i];
            }
        }
        if let Some(Ok(e)) = &o.calibrated {
            any_cal = true;
            let (d, s) = angles(e);
            for i in 0..3 {
                cal[i][k] = d[i];
                cal_s[i][k] = s[i];
            }
        }
        if let Some(q) = run.truth_attitude.get(&o.epoch.t_ns) {
            let t = euler_from_quaternion(q);
            truth[0][k] = t.roll_rad.to_degrees();
            truth[1][k] = t.pitch_rad.to_degrees();
            truth[2][k] = t.heading_rad.to_degrees().rem_euclid(360.0);
        }
        m_raw[k] = norm(&o.epoch.mag_nt);
        igrf[k] = norm(&o.epoch.reference.mag_in_ned_nt);
        if let Some(p) = mag_params {
            let h = p.correct(&Vector3::from(o.epoch.mag_nt));
            m_cal[k] = h.norm();
        }
    }
    let has_truth = truth[0].iter().any(|v| v.is_finite());
    for i in 0..3 {
        let a = ANGLES[i];
        let band = |v: &[f64], s: &[f64], sign: f64| -> Vec<f64> {
            v.iter().zip(s).map(|(v, s)| v + sign * s).collect()
        };
        g.push_series(&format!("unc_{a}_lo"), band(&unc[i], &unc_s[i], -1.0));
        g.push_series(&format!("unc_{a}_hi"), band(&unc[i], &unc_s[i], 1.0));
        g.push_series(&format!("unc_{a}_std"), unc_s[i].clone());
        if any_cal {
            g.push_series(&format!("cal_{a}_lo"), band(&cal[i], &cal_s[i], -1.0));
            g.push_series(&format!("cal_{a}_hi"), band(&cal[i], &cal_s[i], 1.0));
            g.push_series(&format!("cal_{a}_std"), cal_s[i].clone());
            let diff: Vec<f64> = cal[i]
                .iter()
                .zip(&unc[i])
                .map(|(c, u)| if i == 2 { wrap180(c - u) } else { c - u })
                .collect();
            g.push_series(&format!("diff_{a}"), diff);
        }
        if has_truth {
            let err = |v: &[f64]| -> Vec<f64> {
                v.iter()
                    .zip(&truth[i])
                    .map(|(e, t)| if i == 2 { wrap180(e - t) } else { e - t })
                    .collect()
            };
            g.push_series(&format!("err_unc_{a}"), err(&unc[i]));
            if any_cal {
                g.push_series(&format!("err_cal_{a}"), err(&cal[i]));
            }
        }
    }
    for i in 0..3 {
        let a = ANGLES[i];
        g.push_series(&format!("unc_{a}"), std::mem::take(&mut unc[i]));
        if any_cal {
            g.push_series(&format!("cal_{a}"), std::mem::take(&mut cal[i]));
        }
        if has_truth {
            g.push_series(&format!("truth_{a}"), std::mem::take(&mut truth[i]));
        }
    }
    g.push_series("mag_raw_norm", m_raw);
    if mag_params.is_some() {
        g.push_series("mag_cal_norm", m_cal);
    }
    g.push_series("igrf_norm", igrf);
    g
}

/// GPS fixes over time: PDOP, satellites, usable (1/0).
fn gps_group(run: &RunSamples, secs: &dyn Fn(i64) -> f64) -> Group {
    let mut g = Group::default();
    let mut pdop = Vec::new();
    let mut sats = Vec::new();
    let mut usable = Vec::new();
    for s in &run.samples {
        if let Sample::Fix(t, f) = s {
            g.t_s.push(secs(*t));
            pdop.push(f.pdop.unwrap_or(f64::NAN));
            sats.push(f.satellites.map_or(f64::NAN, f64::from));
            usable.push(f64::from(u8::from(f.usable)));
        }
    }
    g.push_series("pdop", pdop);
    g.push_series("satellites", sats);
    g.push_series("usable", usable);
    g
}

/// Local east/north (m) of every fix with a position, about the first usable one, with the
/// attitude's heading at the fix (calibrated where there is one).
fn path_points(
    run: &RunSamples,
    outputs: &[AttitudeOutput],
    secs: &dyn Fn(i64) -> f64,
) -> (Vec<PathPoint>, &'static str) {
    let fixes: Vec<(i64, &adsim_io::z12::GpsFix)> = run
        .samples
        .iter()
        .filter_map(|s| match s {
            Sample::Fix(t, f)
                if f.quality > 0
                    && f.lat_deg.is_finite()
                    && f.lon_deg.is_finite()
                    && (f.lat_deg, f.lon_deg) != (0.0, 0.0) =>
            {
                Some((*t, &**f))
            }
            _ => None,
        })
        .collect();
    let Some(origin) = fixes
        .iter()
        .find(|(_, f)| f.usable)
        .or_else(|| fixes.first())
        .map(|(_, f)| Geodetic {
            lat_deg: f.lat_deg,
            lon_deg: f.lon_deg,
            height_m: f.height_m,
        })
    else {
        return (Vec::new(), "none");
    };
    let o_ecef = ecef_from_geodetic(&origin);
    let rot = ned_from_ecef(origin.lat_deg, origin.lon_deg);
    let any_cal = outputs.iter().any(|o| matches!(o.calibrated, Some(Ok(_))));
    let heading_at = |t: i64| -> f64 {
        let k = outputs.partition_point(|o| o.epoch.t_ns < t);
        let pick = |o: &AttitudeOutput| -> Option<f64> {
            let e = if any_cal {
                o.calibrated.as_ref()?.as_ref().ok()?
            } else {
                o.uncalibrated.as_ref().ok()?
            };
            Some(e.euler.heading_rad.to_degrees().rem_euclid(360.0))
        };
        [k, k.wrapping_sub(1)]
            .iter()
            .filter_map(|&i| outputs.get(i))
            .min_by_key(|o| (o.epoch.t_ns - t).abs())
            .and_then(pick)
            .unwrap_or(f64::NAN)
    };
    let pts = fixes
        .iter()
        .map(|(t, f)| {
            let p = Geodetic {
                lat_deg: f.lat_deg,
                lon_deg: f.lon_deg,
                height_m: f.height_m,
            };
            let ned = rot * (ecef_from_geodetic(&p) - o_ecef);
            PathPoint {
                t_s: secs(*t),
                east_m: ned.y,
                north_m: ned.x,
                heading_deg: heading_at(*t),
                pdop: f.pdop,
                usable: f.usable,
            }
        })
        .collect();
    (
        pts,
        if any_cal {
            "calibrated heading"
        } else {
            "uncalibrated heading"
        },
    )
}

fn make_scatter(sensor: &'static str, data: &CalibrationData, p: &CalibrationParams) -> Scatter {
    let calibrated = data
        .samples
        .iter()
        .map(|m| p.correct(&Vector3::from(*m)).into())
        .collect();
    let n = data.reference.len().max(1) as f64;
    Scatter {
        sensor,
        raw: data.samples.clone(),
        calibrated,
        radius: (data.reference.iter().map(|h| h * h).sum::<f64>() / n).sqrt(),
        forward: p.forward_matrix(),
        bias: p.bias,
        fitted: true,
    }
}

fn make_residuals(
    sensor: &'static str,
    unit: &'static str,
    data: &CalibrationData,
    p: &CalibrationParams,
    noise_sigma: f64,
) -> Residuals {
    let mut before = Vec::with_capacity(data.samples.len());
    let mut after = Vec::with_capacity(data.samples.len());
    for (m, h) in data.samples.iter().zip(&data.reference) {
        before.push(norm(m) - h);
        after.push(p.correct(&Vector3::from(*m)).norm() - h);
    }
    Residuals {
        sensor,
        unit,
        before,
        after,
        noise_sigma,
    }
}

/// The outline of the ellipsoid `{L·h + o : |h| = r}` seen along one axis: its projection onto
/// the plane of axes `(i, j)` is the ellipse `o_ij + r·C·(cos θ, sin θ)` with `C·Cᵀ` the 2×2
/// block of `L·Lᵀ`.
pub fn ellipse_outline(s: &Scatter, i: usize, j: usize, points: usize) -> Vec<[f64; 2]> {
    let g = s.forward * s.forward.transpose();
    let (a, b, c) = (g[(i, i)], g[(i, j)], g[(j, j)]);
    // Cholesky of [[a, b], [b, c]].
    let l11 = a.max(0.0).sqrt();
    let l21 = if l11 > 0.0 { b / l11 } else { 0.0 };
    let l22 = (c - l21 * l21).max(0.0).sqrt();
    (0..=points)
        .map(|k| {
            let th = 2.0 * core::f64::consts::PI * k as f64 / points as f64;
            let (u, v) = (th.cos(), th.sin());
            [
                s.bias[i] + s.radius * l11 * u,
                s.bias[j] + s.radius * (l21 * u + l22 * v),
            ]
        })
        .collect()
}

const PARAM_NAMES: [&str; 9] = [
    "bias x",
    "bias y",
    "bias z",
    "scale x",
    "scale y",
    "scale z",
    "ρ (rho)",
    "φ (phi)",
    "λ (lambda)",
];

fn held_why(s: &SensorCalibration) -> String {
    match s.held_because.as_str() {
        "not-in-model" => format!("not in the {} model", s.model),
        "not-supported" => "the data do not determine it".to_string(),
        "none" => "held".to_string(),
        other => other.to_string(),
    }
}

fn tables(f: &CalFile, truth: Option<&Truth>) -> Vec<CalTable> {
    let mut out = Vec::new();
    for (title, sensor, s, unit_si, unit_paper, per_paper, t) in [
        (
            "Table 1: magnetometer",
            "magnetometer",
            f.magnetometer.as_ref(),
            "nT",
            "mG",
            NT_PER_MG,
            truth.map(|t| &t.magnetometer),
        ),
        (
            "Table 2: accelerometer",
            "accelerometer",
            f.accelerometer.as_ref(),
            "m/s²",
            "g",
            MPS2_PER_G,
            truth.map(|t| &t.accelerometer),
        ),
    ] {
        let Some(s) = s else { continue };
        let p = s.params_nt_or_mps2().to_array();
        let cov = s.covariance_nt_or_mps2();
        let est = [
            s.estimated.bias,
            s.estimated.scale,
            s.estimated.misalignment,
        ]
        .concat();
        let truth_v = t.map(|t| {
            let mut v = [0.0; 9];
            v[..3].copy_from_slice(&t.bias);
            v[3..6].copy_from_slice(&t.scale);
            v[6..].copy_from_slice(&t.misalignment_rad);
            v
        });
        let rows = (0..9)
            .map(|i| {
                let sigma_si = cov[i][i].max(0.0).sqrt();
                let to_paper = |x: f64| match i {
                    0..=2 => x / per_paper,
                    3..=5 => x,
                    _ => x.to_degrees(),
                };
                ParamRow {
                    name: PARAM_NAMES[i],
                    value: to_paper(p[i]),
                    sigma: to_paper(sigma_si),
                    value_si: p[i],
                    sigma_si,
                    estimated: est[i],
                    held_why: if est[i] { String::new() } else { held_why(s) },
                    truth: truth_v.map(|tv| (to_paper(tv[i]), (p[i] - tv[i]) / sigma_si)),
                }
            })
            .collect();
        out.push(CalTable {
            title: title.to_string(),
            sensor,
            model: s.model.clone(),
            unit_si,
            unit_paper,
            samples: s.samples,
            outliers: s.outliers,
            variance_factor: s.variance_factor,
            rows,
            unobservable: s.unobservable.clone(),
        });
    }
    out
}

fn mean_std(v: &[f64]) -> (f64, f64) {
    let f: Vec<f64> = v.iter().copied().filter(|x| x.is_finite()).collect();
    let n = f.len().max(1) as f64;
    let m = f.iter().sum::<f64>() / n;
    let s = (f.iter().map(|x| (x - m).powi(2)).sum::<f64>() / n).sqrt();
    (m, s)
}

/// The calibration's self-check on this run: residuals against the noise, the attitude σ, and
/// for simulated runs the NEES against the truth.
fn self_check(
    residuals: &[Residuals],
    evaluation: Option<&Evaluation>,
    outputs: &[AttitudeOutput],
) -> Vec<(String, String)> {
    let mut v = Vec::new();
    for r in residuals {
        let (mb, sb) = mean_std(&r.before);
        let (ma, sa) = mean_std(&r.after);
        v.push((
            format!("{} ‖h‖ − H on this run ({} samples)", r.sensor, r.after.len()),
            format!(
                "raw mean {mb:.4} σ {sb:.4} {u}; calibrated mean {ma:.4} σ {sa:.4} {u}; noise σ {:.4} {u} (calibrated σ / noise σ = {:.2})",
                r.noise_sigma,
                sa / r.noise_sigma,
                u = r.unit
            ),
        ));
    }
    let mean_sigma = |cal: bool| -> Option<[f64; 3]> {
        let mut s = [0.0; 3];
        let mut n = 0usize;
        for o in outputs {
            let e = if cal {
                o.calibrated.as_ref().and_then(|c| c.as_ref().ok())
            } else {
                o.uncalibrated.as_ref().ok()
            };
            if let Some(e) = e {
                n += 1;
                for (s, v) in s.iter_mut().zip(e.euler_std_rad) {
                    *s += v.to_degrees();
                }
            }
        }
        (n > 0).then(|| s.map(|x| x / n as f64))
    };
    for (name, cal, score) in [
        ("uncalibrated", false, evaluation.map(|e| e.uncalibrated)),
        ("calibrated", true, evaluation.and_then(|e| e.calibrated)),
    ] {
        if let Some(s) = mean_sigma(cal) {
            let nees = score
                .map(|sc| {
                    format!(
                        "; against the truth: heading rms {:.3}°, NEES mean {:.2} (3 if σ is honest)",
                        sc.angles[2].rms_deg, sc.nees_mean
                    )
                })
                .unwrap_or_default();
            v.push((
                format!("{name} attitude: mean σ"),
                format!(
                    "roll {:.3}°, pitch {:.3}°, heading {:.3}°{nees}",
                    s[0], s[1], s[2]
                ),
            ));
        }
    }
    v
}

/// What one pass over the raw records gives.
struct RawPass {
    health: Health,
    rates: Group,
    filtered: Option<Group>,
}

/// Per-topic counts, rates and gaps, decode errors from `/log` (the library's run summary,
/// as `adsim info` prints it), messages per second of the decoded channels, and
/// `/attitude/filtered` when the run has it — one pass over the records.
fn raw_pass(path: &Path, start_ns: i64) -> anyhow::Result<RawPass> {
    let mut per_second: BTreeMap<&'static str, Vec<f64>> = BTreeMap::new();
    let mut filt = Group::default();
    let mut filt_v: [Vec<f64>; 9] = Default::default();
    let mut bad_filtered = 0u64;
    let mut visit = |raw: &RawMessage, _: u64| {
        let key = match raw.topic.as_str() {
            topic::MAG => Some("mag"),
            topic::IMU => Some("imu"),
            topic::GPS_FIX => Some("gps"),
            _ => None,
        };
        if let Some(k) = key {
            let sec = (raw.log_time_ns - start_ns).div_euclid(1_000_000_000);
            if (0..10_000_000).contains(&sec) {
                let v = per_second.entry(k).or_default();
                let sec = sec as usize;
                if v.len() <= sec {
                    v.resize(sec + 1, 0.0);
                }
                v[sec] += 1.0;
            }
        }
        if raw.topic == ATTITUDE_FILTERED {
            match serde_json::from_slice::<AttitudeMessage>(&raw.data) {
                Ok(m) => {
                    filt.t_s.push((raw.log_time_ns - start_ns) as f64 * 1e-9);
                    let h = m.heading_deg.rem_euclid(360.0);
                    let vals = [
                        m.roll_deg,
                        m.pitch_deg,
                        h,
                        m.roll_deg - m.roll_std_deg,
                        m.pitch_deg - m.pitch_std_deg,
                        h - m.heading_std_deg,
                        m.roll_deg + m.roll_std_deg,
                        m.pitch_deg + m.pitch_std_deg,
                        h + m.heading_std_deg,
                    ];
                    for (s, v) in filt_v.iter_mut().zip(vals) {
                        s.push(v);
                    }
                }
                Err(_) => bad_filtered += 1,
            }
        }
    };
    let summary = summarize_with(path, &InfoOptions::default(), &mut visit)
        .with_context(|| format!("opening run {}", path.display()))?;
    let mut health = Health {
        truncated: summary.truncated.clone(),
        file_bytes: summary.bytes,
        messages: summary.messages,
        decode_errors: summary
            .decode_errors
            .iter()
            .map(|e| (e.name.clone(), e.kind.clone(), e.count))
            .collect(),
        ..Health::default()
    };
    for c in &summary.channels {
        let largest = c.largest_gaps().first().copied();
        health.topics.push(TopicHealth {
            topic: c.topic.clone(),
            schema: c.schema.clone(),
            messages: c.messages,
            rate_hz: c.rate_hz.unwrap_or(f64::NAN),
            gaps: c.gaps.len(),
            largest_gap_s: largest.map_or(0.0, |g| g.length_ns as f64 * 1e-9),
            largest_gap_at_s: largest.map_or(0.0, |g| (g.at_ns - start_ns) as f64 * 1e-9),
            bad: c.bad_messages
                + if c.topic == ATTITUDE_FILTERED {
                    bad_filtered
                } else {
                    0
                },
        });
    }
    let seconds = per_second.values().map(Vec::len).max().unwrap_or(0);
    let mut rates = Group {
        t_s: (0..seconds).map(|s| s as f64 + 0.5).collect(),
        ..Group::default()
    };
    for k in ["mag", "imu", "gps"] {
        let mut v = per_second.remove(k).unwrap_or_default();
        v.resize(seconds, 0.0);
        rates.push_series(k, v);
    }
    let filtered = (!filt.t_s.is_empty()).then(|| {
        let keys = [
            "filt_roll",
            "filt_pitch",
            "filt_heading",
            "filt_roll_lo",
            "filt_pitch_lo",
            "filt_heading_lo",
            "filt_roll_hi",
            "filt_pitch_hi",
            "filt_heading_hi",
        ];
        for (k, v) in keys.iter().zip(filt_v) {
            filt.push_series(k, v);
        }
        filt
    });
    Ok(RawPass {
        health,
        rates,
        filtered,
    })
}
