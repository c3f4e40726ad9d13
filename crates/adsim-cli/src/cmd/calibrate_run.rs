//! `adsim calibrate RUN.mcap`: the calibrate command on a recorded run — magnetometer against
//! IGRF along the path (per-sample magnitude at the latest usable fix), accelerometer against
//! WGS-84 gravity on static intervals — with the paper-style tables and, for simulated runs,
//! each parameter's error against the truth in σ.

use std::io::Write;
use std::path::Path;

use adsim_core::calib::{
    Calibration, Input, Magnitudes, Model, ModelChoice, Options, Priors, ReferenceSigma, Sigmas,
    calibrate,
};
use adsim_core::calib::{CalibrationParams, HeldReason, Observability, ResidualStats};
use adsim_core::math::{SMatrix, Vector3};
use adsim_io::calfile::{CalFile, Reference, SensorCalibration, Unit};
use adsim_io::offline::{
    CalibrationData, LevelAccelBias, LevelAccelOptions, RunSamples, StaticDetector,
    accelerometer_data, is_level_only, level_accel_bias, load_run, magnetometer_data,
};
use adsim_io::sim::Truth;
use adsim_io::sim::truth::{MPS2_PER_G, NT_PER_MG, TruthSensor};
use anyhow::{Context, bail};

use crate::runargs::ProcessArgs;

/// Options of the run calibration.
#[derive(Clone, Debug)]
pub struct RunCalOptions {
    /// Magnetometer model (default: what the data support).
    pub mag_model: ModelChoice,
    /// Accelerometer model (default: what the data support).
    pub accel_model: ModelChoice,
    /// Prior σ of the accelerometer bias, m/s²: held axes carry it. Default 0.05 g (the
    /// experiment's unit had 36 mg on x).
    pub accel_bias_prior_mps2: f64,
    /// Static-interval detector.
    pub detector: StaticDetector,
}

impl Default for RunCalOptions {
    fn default() -> Self {
        RunCalOptions {
            mag_model: ModelChoice::Auto,
            accel_model: ModelChoice::Auto,
            accel_bias_prior_mps2: 0.05 * MPS2_PER_G,
            // An IMU400's gyro bias reaches ±1°/s: a still table can read 0.02 rad/s.
            detector: StaticDetector {
                max_rate_rps: 0.05,
                ..StaticDetector::default()
            },
        }
    }
}

/// One sensor's result.
pub struct SensorResult {
    /// The solver's result.
    pub calibration: Calibration,
    /// The data it used.
    pub data: CalibrationData,
    /// How it was obtained, where not by the ellipsoid solver alone.
    pub notes: Vec<String>,
}

/// The calibration of a run.
pub struct RunCalibration {
    /// What goes to cal.json.
    pub file: CalFile,
    /// Magnetometer result.
    pub mag: Result<SensorResult, String>,
    /// Accelerometer result.
    pub accel: Result<SensorResult, String>,
    /// The run's truth (simulated runs).
    pub truth: Option<Truth>,
    /// How the file ended, if cut.
    pub truncated: Option<String>,
    /// The run.
    pub counts: [usize; 3],
}

fn solve(data: &CalibrationData, noise: f64, options: &Options) -> Result<Calibration, String> {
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
    calibrate(&input, options, &mut scratch).map_err(|e| e.to_string())
}

/// The accelerometer: `Auto` as the solver does it, but never the planar model (gravity is the
/// reference: a vertical vector has no horizontal part to fit), so full → scale → bias.
fn solve_accel(
    data: &CalibrationData,
    noise: f64,
    options: &Options,
) -> Result<Calibration, String> {
    if options.model != ModelChoice::Auto {
        return solve(data, noise, options);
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
        ) {
            Ok(c) => return Ok(c),
            Err(e) => last = e,
        }
    }
    Err(last)
}

/// Mean IGRF inclination over the run's usable references (for the mirror choice and the
/// planar model).
fn mean_inclination(run: &RunSamples, process: &ProcessArgs) -> Option<f64> {
    let mut aligner = adsim_io::align::Aligner::new(process.align());
    for s in &run.samples {
        if let adsim_io::offline::Sample::Fix(t, f) = s {
            aligner.push_fix(*t, f);
        }
    }
    let t = run.samples.iter().rev().find_map(|s| match s {
        adsim_io::offline::Sample::Mag(t, _) => Some(*t),
        _ => None,
    })?;
    let (r, _) = aligner.reference_now(t)?;
    let [n, e, d] = r.mag_in_ned_nt;
    Some(d.atan2(n.hypot(e)))
}

/// Calibrates both sensors of a run.
pub fn calibrate_run(
    path: &Path,
    process: &ProcessArgs,
    opts: &RunCalOptions,
) -> anyhow::Result<RunCalibration> {
    eprintln!("reading {}", path.display());
    let run = load_run(path).with_context(|| format!("reading run {}", path.display()))?;
    if let Some(t) = &run.truncated {
        eprintln!("warning: run truncated: {t}; calibrating with the messages before the cut");
    }
    let align = process.align();
    let mag_data = magnetometer_data(&run, &align);
    let accel_data = accelerometer_data(&run, &align, &opts.detector);
    if mag_data.samples.is_empty() && mag_data.skipped > 0 {
        bail!(
            "{}: no usable GPS fix (PDOP < {}) and no --site: the reference field is unknown; give --site LAT,LON,HEIGHT",
            path.display(),
            process.pdop_limit
        );
    }
    let mag_options = Options {
        model: opts.mag_model,
        reference_sigma: ReferenceSigma::Absolute(process.reference_sigma_nt),
        inclination_rad: mean_inclination(&run, process),
        ..Options::default()
    };
    let accel_options = Options {
        model: opts.accel_model,
        // Normal gravity vs the local gravity: anomalies of tens of mGal.
        reference_sigma: ReferenceSigma::Absolute(ACCEL_REFERENCE_SIGMA_MPS2),
        inclination_rad: Some(-core::f64::consts::FRAC_PI_2),
        priors: Priors {
            bias_std: Some(opts.accel_bias_prior_mps2),
            ..Priors::default()
        },
        ..Options::default()
    };
    eprintln!(
        "calibrating the magnetometer on {} samples",
        mag_data.samples.len()
    );
    let mut mag = solve(&mag_data, process.mag_noise_nt, &mag_options).map(|c| SensorResult {
        calibration: c,
        data: mag_data,
        notes: Vec::new(),
    });
    // The planar (2-axis) model assumes the sensor turns about its own z axis only. A road
    // tilts the vehicle, and every 0.1° of tilt leaks B_z·sin(0.1°) (≈ 25 nT at INPE) of the
    // vertical field into the horizontal axes, correlated with heading: the planar fit is then
    // biased far beyond its σ. Against |IGRF| per sample the 3-D bias model needs no such
    // assumption (scale and non-orthogonality held at their prior, carried in σ).
    let tilt_deg = tilt_spread_deg(&run);
    if opts.mag_model == ModelChoice::Auto
        && let Ok(m) = &mag
        && m.calibration.model == Model::Planar
        && tilt_deg > PLANAR_MAX_TILT_DEG
    {
        let data = mag.as_ref().map(|m| m.data.clone()).unwrap_or_default();
        let bias_options = Options {
            model: ModelChoice::Fixed(Model::Bias),
            ..mag_options
        };
        if let Ok(c) = solve(&data, process.mag_noise_nt, &bias_options) {
            let note = format!(
                "planar model rejected: the vehicle tilts by {tilt_deg:.2}° (accelerometer, 90th percentile), which leaks the vertical field into the horizontal axes; fitted the 3-D bias model against |IGRF| per sample"
            );
            mag = Ok(SensorResult {
                calibration: c,
                data,
                notes: vec![note],
            });
        }
    }
    eprintln!(
        "calibrating the accelerometer on {} static samples",
        accel_data.samples.len()
    );
    let accel = if is_level_only(&accel_data, LEVEL_ONLY_DEG) {
        // A flat road: only the bias along gravity is seen by the magnitude; the horizontal bias
        // comes from the dot-product invariant with the calibrated magnetometer.
        let mag_params = mag.as_ref().ok().map(|m| m.calibration.params);
        let lopts = LevelAccelOptions {
            prior_sigma_mps2: opts.accel_bias_prior_mps2,
            noise_mps2: process.accel_noise_mps2,
            ..LevelAccelOptions::default()
        };
        match mag_params.and_then(|p| level_accel_bias(&run, &align, &p, &accel_data, &lopts)) {
            Some(lb) => Ok(level_result(&lb, accel_data, &lopts)),
            None => Err(
                "level-only static data and no magnetometer calibration to see the horizontal bias"
                    .to_string(),
            ),
        }
    } else {
        solve_accel(&accel_data, process.accel_noise_mps2, &accel_options).map(|c| SensorResult {
            calibration: c,
            data: accel_data,
            notes: Vec::new(),
        })
    };
    if mag.is_err() && accel.is_err() {
        bail!(
            "{}: neither sensor could be calibrated: magnetometer: {}; accelerometer: {}",
            path.display(),
            mag.as_ref().err().map_or("", String::as_str),
            accel.as_ref().err().map_or("", String::as_str)
        );
    }
    let file = cal_file(
        mag.as_ref().ok(),
        accel.as_ref().ok(),
        process.reference_sigma_nt,
    );
    Ok(RunCalibration {
        file,
        mag,
        accel,
        truth: run.truth.clone(),
        truncated: run.truncated.clone(),
        counts: run.counts,
    })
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
fn tilt_spread_deg(run: &RunSamples) -> f64 {
    let dirs: Vec<Vector3<f64>> = run
        .samples
        .iter()
        .filter_map(|s| match s {
            adsim_io::offline::Sample::Imu(_, f, _) => {
                let v = Vector3::from(*f);
                (v.norm() > 0.0).then(|| v.normalize())
            }
            _ => None,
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
fn level_result(lb: &LevelAccelBias, data: CalibrationData, o: &LevelAccelOptions) -> SensorResult {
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
        cov[(6 + i, 6 + i)] = 0.02_f64.powi(2);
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
    };
    let mut notes = vec![format!(
        "level-only data (every static pose within {LEVEL_ONLY_DEG}° of one direction): the magnitude sees only the bias along gravity; scale factors and non-orthogonality are not observable (held at their prior σ)"
    )];
    if h {
        notes.push(format!(
            "horizontal bias from the magnetometer–accelerometer dot product over {} quasi-static samples covering {:.0}% of the heading circle (assumes the two frames aligned to ±{:.1}°, carried in σ)",
            lb.dot_samples,
            100.0 * lb.heading_coverage,
            o.alignment_sigma_rad.to_degrees()
        ));
    } else {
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

const NAMES: [&str; 9] = [
    "bias x", "bias y", "bias z", "scale x", "scale y", "scale z", "rho", "phi", "lambda",
];

fn truth_array(t: &TruthSensor) -> [f64; 9] {
    let mut a = [0.0; 9];
    a[..3].copy_from_slice(&t.bias);
    a[3..6].copy_from_slice(&t.scale);
    a[6..].copy_from_slice(&t.misalignment_rad);
    a
}

fn table(
    out: &mut dyn Write,
    title: &str,
    r: &SensorResult,
    unit: &str,
    paper_unit: &str,
    per_paper_unit: f64,
    truth: Option<&TruthSensor>,
) -> std::io::Result<()> {
    let c = &r.calibration;
    writeln!(
        out,
        "{title}: model {}, {} samples ({} outliers), residual {:.3} -> {:.3} {unit} (rms)",
        c.model,
        c.samples,
        c.outliers,
        (c.residual_before.mean.powi(2) + c.residual_before.std.powi(2)).sqrt(),
        (c.residual_after.mean.powi(2) + c.residual_after.std.powi(2)).sqrt(),
    )?;
    if r.data.intervals > 0 {
        writeln!(out, "  static intervals: {}", r.data.intervals)?;
    }
    if r.data.from_site > 0 {
        writeln!(
            out,
            "  reference: configured site (--site) for {} samples (no usable GPS fix)",
            r.data.from_site
        )?;
    }
    if r.data.without_current_fix > 0 {
        writeln!(
            out,
            "  reference: last usable fix for {} samples taken while PDOP >= limit",
            r.data.without_current_fix
        )?;
    }
    let p = c.params.to_array();
    write!(
        out,
        "  {:<9} {:>14} {:>12} {:>14} {:>12}",
        "parameter",
        format!("value ({unit})"),
        "sigma",
        format!("({paper_unit})"),
        "sigma"
    )?;
    if truth.is_some() {
        write!(out, " {:>14} {:>8}", "truth", "err/sigma")?;
    }
    writeln!(out, "  status")?;
    let t = truth.map(truth_array);
    for i in 0..9 {
        let (v, s, pv, ps) = if i < 3 {
            (
                p[i],
                c.std[i],
                p[i] / per_paper_unit,
                c.std[i] / per_paper_unit,
            )
        } else if i < 6 {
            (p[i], c.std[i], p[i], c.std[i])
        } else {
            (
                p[i].to_degrees(),
                c.std[i].to_degrees(),
                p[i].to_degrees(),
                c.std[i].to_degrees(),
            )
        };
        let label = if i >= 6 {
            format!("{} (deg)", NAMES[i])
        } else {
            NAMES[i].to_string()
        };
        write!(
            out,
            "  {:<9} {:>14.5} {:>12.5} {:>14.5} {:>12.5}",
            label, v, s, pv, ps
        )?;
        if let Some(t) = t {
            let tv = if i >= 6 { t[i].to_degrees() } else { t[i] };
            let z = (p[i] - t[i]) / c.std[i];
            write!(out, " {:>14.5} {:>8.2}", tv, z)?;
        }
        writeln!(
            out,
            "  {}",
            if c.estimated[i] {
                "estimated"
            } else {
                "held (prior sigma)"
            }
        )?;
    }
    for n in &r.notes {
        writeln!(out, "  note: {n}")?;
    }
    let held: Vec<String> = c
        .observability
        .unobservable()
        .map(|u| u.to_string())
        .collect();
    if !held.is_empty() {
        writeln!(out, "  not observable from this run: {}", held.join("; "))?;
    }
    Ok(())
}

/// Prints the paper-style tables.
pub fn print(r: &RunCalibration, out: &mut dyn Write) -> std::io::Result<()> {
    if let Some(t) = &r.truncated {
        writeln!(out, "run truncated: {t}")?;
    }
    writeln!(
        out,
        "samples: mag {} | imu {} | gps {}",
        r.counts[0], r.counts[1], r.counts[2]
    )?;
    match &r.mag {
        Ok(m) => table(
            out,
            "Magnetometer (Table 1)",
            m,
            "nT",
            "mG",
            NT_PER_MG,
            r.truth.as_ref().map(|t| &t.magnetometer),
        )?,
        Err(e) => writeln!(out, "Magnetometer: not calibrated: {e}")?,
    }
    writeln!(out)?;
    match &r.accel {
        Ok(a) => table(
            out,
            "Accelerometer (Table 2)",
            a,
            "m/s2",
            "g",
            MPS2_PER_G,
            r.truth.as_ref().map(|t| &t.accelerometer),
        )?,
        Err(e) => writeln!(out, "Accelerometer: not calibrated: {e}")?,
    }
    if r.truth.is_some() {
        writeln!(
            out,
            "(err/sigma: estimate minus the simulation's truth, in the reported sigma)"
        )?;
    }
    Ok(())
}

/// `adsim calibrate RUN.mcap [-o cal.json]`: the branch the calibrate command takes for runs.
/// Of the calibrate options it uses `--site` (or `--lat/--lon/--height`), `--sigma` (the
/// magnetometer's noise, nT), `--reference-sigma` (field minus IGRF, nT), `--format` and `-o`.
pub fn run_from_args(args: &super::calibrate::Args) -> anyhow::Result<()> {
    let site = match (args.site, args.lat, args.lon, args.height) {
        (Some(s), ..) => Some(s),
        (None, Some(lat), Some(lon), Some(h)) => Some(
            crate::runargs::parse_site(&format!("{lat},{lon},{h}")).map_err(anyhow::Error::msg)?,
        ),
        (None, None, None, None) => None,
        _ => bail!("give the site as --site LAT,LON,HEIGHT (or all of --lat, --lon, --height)"),
    };
    let mut process = ProcessArgs {
        site,
        ..ProcessArgs::default()
    };
    if let Some(s) = args.sigma {
        if !(s.is_finite() && s > 0.0) {
            bail!("--sigma must be a noise σ > 0 nT, got {s}");
        }
        process.mag_noise_nt = s;
    }
    if let Some(r) = &args.reference_sigma {
        process.reference_sigma_nt = r
            .trim()
            .parse::<f64>()
            .ok()
            .filter(|v| v.is_finite() && *v >= 0.0)
            .with_context(|| {
                format!("--reference-sigma `{r}`: for a run give the field-minus-IGRF σ in nT")
            })?;
    }
    let r = calibrate_run(&args.file, &process, &RunCalOptions::default())?;
    if let Some(o) = &args.output {
        r.file
            .save(o)
            .with_context(|| format!("writing {}", o.display()))?;
        eprintln!("wrote {}", o.display());
    }
    match args.format {
        super::calibrate::Format::Json => print!("{}", r.file.to_json()),
        super::calibrate::Format::Text => {
            let stdout = std::io::stdout();
            print(&r, &mut stdout.lock())?;
        }
    }
    Ok(())
}
