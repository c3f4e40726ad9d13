//! `adsim calibrate FILE`: attitude-independent calibration of a magnetometer or an
//! accelerometer from a CSV of raw samples, with σ, observability and residuals; writes the
//! `cal.json` of DESIGN.md.
//!
//! The CSV has a header row with columns `x,y,z` and optionally `reference` (the magnitude
//! `H_k` of that sample) and `sigma` (per-axis noise), all in `--unit`. Reading is separate
//! ([`read_csv`]) from solving ([`solve`]) and reporting ([`report_text`],
//! [`to_sensor_calibration`]) so other inputs (recorded runs) can reuse the rest.

// `!(x > 0.0)` is deliberate: it also rejects NaN.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use adsim_core::calib::prior::{self, SensorPrior};
use adsim_core::calib::{
    Calibration, Input, Magnitudes, Model, ModelChoice, Options, Param, ReferenceSigma, RobustLoss,
    Sigmas, calibrate,
};
use adsim_io::calfile::{CalFile, Reference, SensorCalibration, Unit};
use anyhow::{Context as _, bail};

/// Which sensor the samples are from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Sensor {
    /// Magnetometer (nT, uT, mG, G).
    Mag,
    /// Accelerometer (m/s2, g), static samples.
    Accel,
}

/// Output format.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Format {
    /// Tables for people.
    Text,
    /// The calibration file.
    Json,
}

/// Model choice on the command line.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum ModelArg {
    /// The largest model the data support.
    Auto,
    /// All nine parameters.
    Full,
    /// Bias and scale factors.
    Scale,
    /// Bias only.
    Bias,
    /// The 2-axis horizontal model (yaw-only data; needs the inclination).
    Planar,
    /// Bias, the y scale relative to x and ρ on the 3-axis magnitude (a vehicle that turns
    /// and tilts a little: a road).
    Horizontal,
}

/// Robust loss on the command line.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum RobustArg {
    /// Huber (default).
    Huber,
    /// Tukey biweight.
    Tukey,
    /// Plain least squares.
    None,
}

/// How to collect accelerometer data for the full model, shown by `adsim calibrate --help`.
pub const MULTI_POSE_HELP: &str = "\
Run files: the magnetometer is calibrated against |IGRF| along the path, the accelerometer
against gravity on static intervals. Both are MAP estimates with the sensor's datasheet-class
prior (HMR2300: scale 1 %, non-orthogonality 0.01 rad, bias 5000 nT; IMU400: scale 1 %,
non-orthogonality 0.01 rad, bias 0.05 g; override with --mag-*-prior / --accel-*-prior). A
model is chosen only if the geometry determines it and four time blocks of the run agree; a
result far outside the prior is refused. The calibration is then checked on the run's own
data (|h| residual, the constancy of the magnetometer-gravity angle on quasi-static epochs,
the blocks' agreement): if it does not clearly improve them nothing is written and the exit
code is 1, unless --force.

Accelerometer on a table: a +-30 deg air-bearing table cannot separate the accelerometer's scale
factors and cross-axis terms from its bias, so such a run gives the bias only (scale factors
and non-orthogonality held at their prior, carried in sigma). For the full model record the
multi-pose procedure: with the IMU off the bearing (or the table locked), hold it still for
at least 10 s in each of six poses, each sensor axis pointing up and then down (+x, -x, +y,
-y, +z, -z within 30 deg of vertical), ideally a few more poses in between; record it as one
run (`adsim live ... -o poses.mcap`) and run `adsim calibrate poses.mcap`. Static poses
covering fewer than the six axis directions give the bias model; asking for
--accel-model full or scale on such data is refused with the reason.";

/// Arguments of `adsim calibrate`.
#[derive(Debug, clap::Args)]
#[command(after_long_help = MULTI_POSE_HELP)]
pub struct Args {
    /// CSV of raw samples: header with x,y,z [,reference] [,sigma]. Or a run file (`.mcap`):
    /// both sensors, against IGRF along the path and gravity on static intervals.
    pub file: PathBuf,
    /// Run files only: reference position while the run has no usable GPS fix, LAT,LON,HEIGHT.
    #[arg(long, value_parser = crate::runargs::parse_site, allow_hyphen_values = true)]
    pub site: Option<adsim_core::geomag::Geodetic>,
    /// The sensor.
    #[arg(long, value_enum, default_value_t = Sensor::Mag)]
    pub sensor: Sensor,
    /// Unit of the CSV values: nT, uT, mG, G (magnetometer); m/s2, g (accelerometer).
    /// Default nT or m/s2.
    #[arg(long)]
    pub unit: Option<String>,
    /// Reference magnitude H, in --unit (unless the CSV has a `reference` column). Run files:
    /// the local field in nT where it differs from |IGRF| (indoors).
    #[arg(long)]
    pub reference_magnitude: Option<f64>,
    /// Latitude, degrees (reference from IGRF / WGS-84 gravity).
    #[arg(long, allow_hyphen_values = true)]
    pub lat: Option<f64>,
    /// Longitude, degrees.
    #[arg(long, allow_hyphen_values = true)]
    pub lon: Option<f64>,
    /// WGS-84 ellipsoidal height, metres.
    #[arg(long, allow_hyphen_values = true)]
    pub height: Option<f64>,
    /// Time for IGRF: ISO 8601 date or decimal year.
    #[arg(long)]
    pub time: Option<String>,
    /// Shared uncertainty of the reference: `1%` (relative) or a value in --unit (absolute).
    #[arg(long)]
    pub reference_sigma: Option<String>,
    /// Per-axis noise σ in --unit (unless the CSV has a `sigma` column); default: estimated.
    #[arg(long)]
    pub sigma: Option<f64>,
    /// Inclination of the reference below the horizontal, degrees (IGRF inclination; picks the
    /// mirror solution of yaw-only data and enables the planar model). Accelerometer: −90.
    #[arg(long, allow_hyphen_values = true)]
    pub inclination_deg: Option<f64>,
    /// Model.
    #[arg(long, value_enum, default_value_t = ModelArg::Auto)]
    pub model: ModelArg,
    /// Robust loss.
    #[arg(long, value_enum, default_value_t = RobustArg::Huber)]
    pub robust: RobustArg,
    /// Output format on stdout.
    #[arg(long, value_enum, default_value_t = Format::Text)]
    pub format: Format,
    /// Write the calibration file here (keeps the other sensor of an existing file).
    #[arg(short = 'o', long)]
    pub output: Option<PathBuf>,
    /// Run files: write the calibration (exit 0) even if the self-check finds it does not
    /// improve the run's data.
    #[arg(long)]
    pub force: bool,
    /// Run files: the accelerometer's model (full and scale need the multi-pose procedure).
    /// `--model` is the magnetometer's.
    #[arg(long, value_enum, default_value_t = ModelArg::Auto)]
    pub accel_model: ModelArg,
    /// Prior σ of the magnetometer bias, nT (default HMR2300: 5000).
    #[arg(long)]
    pub mag_bias_prior: Option<f64>,
    /// Prior σ of the magnetometer scale factors (default HMR2300: 0.01).
    #[arg(long)]
    pub mag_scale_prior: Option<f64>,
    /// Prior σ of the magnetometer non-orthogonality, rad (default 0.01).
    #[arg(long)]
    pub mag_misalignment_prior: Option<f64>,
    /// Prior σ of the accelerometer bias, m/s² (default IMU400: 0.05 g).
    #[arg(long)]
    pub accel_bias_prior: Option<f64>,
    /// Prior σ of the accelerometer scale factors (default IMU400: 0.01).
    #[arg(long)]
    pub accel_scale_prior: Option<f64>,
    /// Prior σ of the accelerometer non-orthogonality, rad (default 0.01).
    #[arg(long)]
    pub accel_misalignment_prior: Option<f64>,
}

/// Samples read from a file.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Samples {
    /// Raw x, y, z.
    pub samples: Vec<[f64; 3]>,
    /// Per-sample reference magnitude, if the file had a `reference` column.
    pub reference: Option<Vec<f64>>,
    /// Per-sample σ, if the file had a `sigma` column.
    pub sigma: Option<Vec<f64>>,
}

/// Reads the CSV of `path`: header row naming `x`, `y`, `z` and optionally `reference`,
/// `sigma` (any order, other columns ignored); `#` lines and blank lines skipped.
pub fn read_csv(path: &Path) -> anyhow::Result<Samples> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    parse_csv(&text).with_context(|| format!("{}", path.display()))
}

/// [`read_csv`] on text.
pub fn parse_csv(text: &str) -> anyhow::Result<Samples> {
    let mut lines = text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty() && !l.trim_start().starts_with('#'));
    let Some((_, header)) = lines.next() else {
        bail!("empty file: expected a header row with x,y,z")
    };
    let names: Vec<String> = header
        .split(',')
        .map(|s| s.trim().to_ascii_lowercase())
        .collect();
    let col = |n: &str| names.iter().position(|c| c == n);
    let (Some(ix), Some(iy), Some(iz)) = (col("x"), col("y"), col("z")) else {
        bail!(
            "line 1: header must name columns x, y, z (found: {})",
            header.trim()
        );
    };
    let (iref, isig) = (col("reference"), col("sigma"));
    let mut out = Samples {
        reference: iref.map(|_| Vec::new()),
        sigma: isig.map(|_| Vec::new()),
        ..Samples::default()
    };
    for (lineno, line) in lines {
        let fields: Vec<&str> = line.split(',').map(str::trim).collect();
        let get = |i: usize, name: &str| -> anyhow::Result<f64> {
            let s = fields
                .get(i)
                .with_context(|| format!("line {}: missing column `{name}`", lineno + 1))?;
            s.parse::<f64>().with_context(|| {
                format!(
                    "line {}: column `{name}`: `{s}` is not a number",
                    lineno + 1
                )
            })
        };
        out.samples
            .push([get(ix, "x")?, get(iy, "y")?, get(iz, "z")?]);
        if let (Some(i), Some(v)) = (iref, out.reference.as_mut()) {
            v.push(get(i, "reference")?);
        }
        if let (Some(i), Some(v)) = (isig, out.sigma.as_mut()) {
            v.push(get(i, "sigma")?);
        }
    }
    if out.samples.is_empty() {
        bail!("no data rows after the header");
    }
    Ok(out)
}

/// How to solve: everything but the samples.
#[derive(Clone, Debug, PartialEq)]
pub struct Settings {
    /// The sensor.
    pub sensor: Sensor,
    /// The data's unit.
    pub unit: Unit,
    /// Constant reference magnitude (data unit) if no per-sample one.
    pub reference_magnitude: Option<f64>,
    /// Where the reference came from (for the file): `constant`, `per-sample`, `igrf`, `gravity`.
    pub reference_source: String,
    /// The reference's shared uncertainty (data unit when absolute).
    pub reference_sigma: ReferenceSigma,
    /// Constant σ if no per-sample one.
    pub sigma: Option<f64>,
    /// Inclination, rad.
    pub inclination_rad: Option<f64>,
    /// Model choice.
    pub model: ModelChoice,
    /// Robust loss.
    pub robust: RobustLoss,
    /// The sensor's prior, bias σ in the base unit (nT, m/s²): the datasheet class of the
    /// sensor (HMR2300, IMU400) with the `--*-prior` overrides, as for run files.
    pub prior: SensorPrior,
}

/// A solved calibration with what is needed to report it.
#[derive(Clone, Debug, PartialEq)]
pub struct Solved {
    /// The solver's result.
    pub calibration: Calibration,
    /// The settings it was solved with.
    pub settings: Settings,
}

/// Runs the solver.
pub fn solve(samples: &Samples, settings: &Settings) -> anyhow::Result<Solved> {
    let reference = match (&samples.reference, settings.reference_magnitude) {
        (Some(r), _) => Magnitudes::PerSample(r),
        (None, Some(h)) => Magnitudes::Constant(h),
        (None, None) => bail!(
            "no reference magnitude: give --reference-magnitude, a `reference` column, or --lat/--lon/--height{}",
            if settings.sensor == Sensor::Mag {
                "/--time"
            } else {
                ""
            }
        ),
    };
    let sigma = match (&samples.sigma, settings.sigma) {
        (Some(s), _) => Sigmas::PerSample(s),
        (None, Some(s)) => Sigmas::Constant(s),
        (None, None) => Sigmas::Unknown,
    };
    // The same solver options as a run's (MAP with the sensor's prior, geometry and time-block
    // checks); the prior's bias σ in the data's unit.
    let data_prior = SensorPrior {
        bias_std: settings.prior.bias_std / settings.unit.to_base(),
        ..settings.prior
    };
    let options = Options {
        reference_sigma: settings.reference_sigma,
        robust: settings.robust,
        inclination_rad: settings.inclination_rad,
        ..data_prior.options(settings.model)
    };
    let mut scratch = vec![0.0; samples.samples.len()];
    let input = Input {
        samples: &samples.samples,
        reference,
        sigma,
    };
    let calibration = calibrate(&input, &options, &mut scratch)
        .map_err(|e| anyhow::anyhow!("calibration failed: {e}"))?;
    Ok(Solved {
        calibration,
        settings: settings.clone(),
    })
}

/// The `cal.json` entry of a solved calibration.
pub fn to_sensor_calibration(solved: &Solved) -> SensorCalibration {
    let s = &solved.settings;
    let (sigma, kind) = match s.reference_sigma {
        ReferenceSigma::None => (0.0, "none"),
        ReferenceSigma::Relative(v) => (v, "relative"),
        ReferenceSigma::Absolute(v) => (v, "absolute"),
    };
    let reference = Reference {
        magnitude: solved.calibration.reference_mean,
        source: s.reference_source.clone(),
        sigma,
        sigma_kind: kind.to_string(),
        inclination_deg: s.inclination_rad.map(f64::to_degrees),
    };
    SensorCalibration::from_calibration(&solved.calibration, s.unit, reference)
}

/// Names of the nine parameters in the text tables.
const NAMES: [&str; 9] = [
    "bias x", "bias y", "bias z", "scale x", "scale y", "scale z", "rho", "phi", "lambda",
];

/// The parameter table of `adsim calibrate` (CSV and run files alike): one row per parameter,
/// value and σ in `unit` (angles in degrees), optionally again in the paper's unit
/// (`(name, data units per paper unit)`) and against a truth (`(value, err/σ)` per row, angles
/// in rad), then the status. Fixed-width columns, two-space indent.
pub fn parameter_table(
    c: &Calibration,
    unit: &str,
    paper: Option<(&str, f64)>,
    truth: Option<&[(f64, f64); 9]>,
) -> String {
    let mut o = String::new();
    let _ = write!(
        o,
        "  {:<12} {:>14} {:>12}",
        "parameter",
        format!("value ({unit})"),
        "sigma"
    );
    if let Some((paper_unit, _)) = paper {
        let _ = write!(o, " {:>14} {:>12}", format!("({paper_unit})"), "sigma");
    }
    if truth.is_some() {
        let _ = write!(o, " {:>14} {:>9}", "truth", "err/sigma");
    }
    let _ = writeln!(o, "  status");
    let p = c.params.to_array();
    for i in 0..9 {
        let angle = i >= 6;
        let deg = |v: f64| if angle { v.to_degrees() } else { v };
        let label = if angle {
            format!("{} (deg)", NAMES[i])
        } else {
            NAMES[i].to_string()
        };
        let _ = write!(
            o,
            "  {label:<12} {:>14.5} {:>12.5}",
            deg(p[i]),
            deg(c.std[i])
        );
        if let Some((_, per)) = paper {
            let per = if i < 3 { per } else { 1.0 };
            let _ = write!(
                o,
                " {:>14.5} {:>12.5}",
                deg(p[i]) / per,
                deg(c.std[i]) / per
            );
        }
        if let Some(t) = truth {
            let _ = write!(o, " {:>14.5} {:>9.2}", deg(t[i].0), t[i].1);
        }
        let _ = writeln!(
            o,
            "  {}",
            if c.estimated[i] {
                "estimated"
            } else {
                "held (prior sigma)"
            }
        );
    }
    o
}

/// The human-readable report: the paper's Tables 1/2 layout (value ± σ), then observability and
/// residual statistics.
pub fn report_text(solved: &Solved) -> String {
    let c = &solved.calibration;
    let s = &solved.settings;
    let u = s.unit.name();
    let mut o = String::new();
    let sensor = match s.sensor {
        Sensor::Mag => "Magnetometer",
        Sensor::Accel => "Accelerometer",
    };
    let _ = writeln!(
        o,
        "{sensor} calibration: model {} ({} samples, unit {u}, reference {:.6} {u})",
        c.model, c.samples, c.reference_mean
    );
    let _ = writeln!(o);
    o.push_str(&parameter_table(c, u, None, None));
    let _ = writeln!(o);
    if c.estimated.iter().any(|e| !e) {
        let why = match c.held_because {
            adsim_core::calib::HeldReason::NotSupported => {
                "the data do not determine them (auto model selection)"
            }
            adsim_core::calib::HeldReason::NotInModel => "not in the requested model",
            adsim_core::calib::HeldReason::None => "",
        };
        let _ = writeln!(
            o,
            "Held parameters are at their nominal values, with their prior σ carried into the others' σ: {why}."
        );
    }
    if c.mirror_ambiguous {
        let _ = writeln!(
            o,
            "Warning: yaw-only data; the sign of the vertical bias was guessed (give --inclination-deg or IGRF position/time)."
        );
    }
    let ob = &c.observability;
    let _ = writeln!(o, "Observability (full model at the solution):");
    let _ = writeln!(
        o,
        "  Fisher matrix rank {}/9, condition {:.3e}",
        ob.rank, ob.condition
    );
    let _ = write!(o, "  Cramér–Rao σ:");
    for (i, param) in Param::ALL.iter().enumerate() {
        let v = if i >= 6 {
            ob.crb_std[i].to_degrees()
        } else {
            ob.crb_std[i]
        };
        let _ = write!(o, " {param} {v:.3e}{}", if i >= 6 { "°" } else { "" });
    }
    let _ = writeln!(o);
    let d = ob.direction_spread;
    let _ = writeln!(
        o,
        "  direction spread (eigenvalues of the direction covariance; 1/3 each for a full sphere, ≈ 0 for yaw only): {:.4} {:.4} {:.4}",
        d[0], d[1], d[2]
    );
    if ob.unobservable_len == 0 {
        let _ = writeln!(o, "  all nine parameters observable");
    } else {
        let names: Vec<String> = ob.unobservable().map(|c| c.to_string()).collect();
        let _ = writeln!(o, "  unobservable: {}", names.join(", "));
    }
    let _ = writeln!(o, "Residual ‖h‖ − H ({u}):");
    for (label, r) in [("before", &c.residual_before), ("after", &c.residual_after)] {
        let _ = writeln!(
            o,
            "  {label:<6} mean {:>12.6}  std {:>12.6}  max {:>12.6}",
            r.mean, r.std, r.max_abs
        );
    }
    let _ = writeln!(
        o,
        "  outliers (> 3σ): {}, variance factor {:.4}, iterations {}",
        c.outliers, c.variance_factor, c.iterations
    );
    o
}

fn parse_reference_sigma(s: &str) -> anyhow::Result<ReferenceSigma> {
    let t = s.trim();
    let (v, relative) = match t.strip_suffix('%') {
        Some(p) => (p.trim(), true),
        None => (t, false),
    };
    let x: f64 = v
        .parse()
        .with_context(|| format!("--reference-sigma: `{s}` is not a number or a percentage"))?;
    if !(x >= 0.0) || !x.is_finite() {
        bail!("--reference-sigma: must be finite and non-negative, got `{s}`");
    }
    Ok(if relative {
        ReferenceSigma::Relative(x / 100.0)
    } else {
        ReferenceSigma::Absolute(x)
    })
}

/// Turns the arguments into [`Settings`] (without touching the samples).
pub fn settings_from_args(args: &Args) -> anyhow::Result<Settings> {
    let unit_name = args.unit.clone().unwrap_or_else(|| match args.sensor {
        Sensor::Mag => "nT".into(),
        Sensor::Accel => "m/s2".into(),
    });
    let unit = Unit::from_name(&unit_name)
        .with_context(|| format!("--unit: unknown unit `{unit_name}` (nT, uT, mG, G, m/s2, g)"))?;
    if unit.is_magnetic() != (args.sensor == Sensor::Mag) {
        bail!(
            "--unit {unit_name} is not a unit of the {:?} sensor",
            args.sensor
        );
    }
    let position =
        args.lat.is_some() || args.lon.is_some() || args.height.is_some() || args.time.is_some();
    if position && args.reference_magnitude.is_some() {
        bail!("give either --reference-magnitude or --lat/--lon/--height/--time, not both");
    }
    // Reference from the position: IGRF-14 total intensity and inclination (magnetometer) or
    // WGS-84 normal gravity (accelerometer), converted to --unit.
    let mut reference_magnitude = args.reference_magnitude;
    let mut reference_source = if args.reference_magnitude.is_some() {
        "constant"
    } else {
        "per-sample"
    };
    let mut position_inclination = None;
    if position {
        let (Some(lat), Some(height)) = (args.lat, args.height) else {
            bail!(
                "a reference from the position needs --lat and --height (and --lon, --time for IGRF)"
            );
        };
        match args.sensor {
            Sensor::Mag => {
                let (Some(lon), Some(time)) = (args.lon, args.time.as_deref()) else {
                    bail!("the IGRF reference needs --lat, --lon, --height and --time");
                };
                let year = adsim_core::time::parse_time(time)
                    .map_err(|e| anyhow::anyhow!("--time `{time}`: {e}"))?;
                let pos = adsim_core::geomag::Geodetic {
                    lat_deg: lat,
                    lon_deg: lon,
                    height_m: height,
                };
                let f = adsim_core::geomag::igrf(&pos, year)
                    .map_err(|e| anyhow::anyhow!("IGRF at --lat/--lon/--height/--time: {e}"))?;
                reference_magnitude = Some(f.total_nt / unit.to_base());
                position_inclination = Some(f.inclination_rad);
                reference_source = "igrf";
            }
            Sensor::Accel => {
                let g = adsim_core::geomag::normal_gravity_mps2(lat, height)
                    .map_err(|e| anyhow::anyhow!("gravity at --lat/--height: {e}"))?;
                reference_magnitude = Some(g / unit.to_base());
                reference_source = "gravity";
            }
        }
    }
    if let Some(h) = args.reference_magnitude
        && (!(h > 0.0) || !h.is_finite())
    {
        bail!("--reference-magnitude must be finite and positive, got {h}");
    }
    if let Some(s) = args.sigma
        && (!(s > 0.0) || !s.is_finite())
    {
        bail!("--sigma must be finite and positive, got {s}");
    }
    if let Some(i) = args.inclination_deg
        && !(i.abs() <= 90.0)
    {
        bail!("--inclination-deg must be within ±90, got {i}");
    }
    let inclination_rad = args
        .inclination_deg
        .map(f64::to_radians)
        .or(position_inclination)
        .or(match args.sensor {
            Sensor::Accel => Some(-std::f64::consts::FRAC_PI_2),
            Sensor::Mag => None,
        });
    Ok(Settings {
        sensor: args.sensor,
        unit,
        reference_magnitude,
        reference_source: reference_source.into(),
        reference_sigma: match &args.reference_sigma {
            Some(s) => parse_reference_sigma(s)?,
            None => ReferenceSigma::None,
        },
        sigma: args.sigma,
        inclination_rad,
        model: match args.model {
            ModelArg::Auto => ModelChoice::Auto,
            ModelArg::Full => ModelChoice::Fixed(Model::Full),
            ModelArg::Scale => ModelChoice::Fixed(Model::Scale),
            ModelArg::Bias => ModelChoice::Fixed(Model::Bias),
            ModelArg::Planar => ModelChoice::Fixed(Model::Planar),
            ModelArg::Horizontal => ModelChoice::Fixed(Model::Horizontal),
        },
        robust: match args.robust {
            RobustArg::Huber => RobustLoss::HUBER,
            RobustArg::Tukey => RobustLoss::TUKEY,
            RobustArg::None => RobustLoss::None,
        },
        prior: sensor_prior(args)?,
    })
}

/// The sensor's datasheet-class prior with the `--mag-*-prior` / `--accel-*-prior` overrides
/// (bias in nT or m/s²).
fn sensor_prior(args: &Args) -> anyhow::Result<SensorPrior> {
    let (mut p, [bias, scale, misalignment], names) = match args.sensor {
        Sensor::Mag => (
            prior::HMR2300,
            [
                args.mag_bias_prior,
                args.mag_scale_prior,
                args.mag_misalignment_prior,
            ],
            [
                "--mag-bias-prior",
                "--mag-scale-prior",
                "--mag-misalignment-prior",
            ],
        ),
        Sensor::Accel => (
            prior::IMU400_ACCEL,
            [
                args.accel_bias_prior,
                args.accel_scale_prior,
                args.accel_misalignment_prior,
            ],
            [
                "--accel-bias-prior",
                "--accel-scale-prior",
                "--accel-misalignment-prior",
            ],
        ),
    };
    for (k, v) in [bias, scale, misalignment].into_iter().enumerate() {
        let Some(v) = v else { continue };
        if !(v.is_finite() && v > 0.0) {
            bail!("{} must be a σ > 0, got {v}", names[k]);
        }
        match k {
            0 => p.bias_std = v,
            1 => p.scale_std = v,
            _ => p.misalignment_std_rad = v,
        }
    }
    Ok(p)
}

/// Runs `adsim calibrate`.
pub fn run(args: Args) -> anyhow::Result<()> {
    if args
        .file
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("mcap"))
    {
        return super::calibrate_run::run_from_args(&args);
    }
    let settings = settings_from_args(&args)?;
    let samples = read_csv(&args.file)?;
    if samples.reference.is_some() && settings.reference_magnitude.is_some() {
        eprintln!(
            "adsim: note: the CSV's `reference` column is used; --reference-magnitude ignored"
        );
    }
    eprintln!(
        "adsim: calibrating {} samples from {}",
        samples.samples.len(),
        args.file.display()
    );
    let solved = solve(&samples, &settings).with_context(|| format!("{}", args.file.display()))?;
    let entry = to_sensor_calibration(&solved);
    let mut file = match &args.output {
        Some(path) if path.exists() => {
            CalFile::load(path).with_context(|| format!("updating {}", path.display()))?
        }
        _ => CalFile::new(),
    };
    match settings.sensor {
        Sensor::Mag => file.magnetometer = Some(entry),
        Sensor::Accel => file.accelerometer = Some(entry),
    }
    match args.format {
        Format::Text => print!("{}", report_text(&solved)),
        Format::Json => print!("{}", file.to_json()),
    }
    if let Some(path) = &args.output {
        file.save(path)
            .with_context(|| format!("writing {}", path.display()))?;
        eprintln!("adsim: wrote {}", path.display());
    }
    Ok(())
}
