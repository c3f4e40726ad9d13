//! `adsim attitude`: the attitude of a run — QUEST per aligned epoch, uncalibrated and
//! calibrated side by side, and the gyro-aided filter (or smoother) when the run has rates —
//! with σ; with truth in the run, the error statistics of each. The computation is the
//! library's run job ([`adsim_io::engine::attitude`]); this parses arguments and prints.

use std::io::Write;
use std::path::{Path, PathBuf};

use adsim_io::calfile::CalFile;
use adsim_io::engine::attitude::{
    AttitudeJob, AttitudeJobError, Estimator, RunAttitude, attitude_of_run,
};
use adsim_io::offline::SolutionScore;
use adsim_io::pipeline::{AttitudeEstimate, AttitudeOutput, PipelineConfig};
use anyhow::Context;

use crate::runargs::ProcessArgs;

/// `--estimator`.
#[derive(Copy, Clone, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum EstimatorArg {
    /// QUEST per epoch only (uncalibrated and calibrated).
    Quest,
    /// Also the gyro-aided filter (causal, as `adsim live`).
    Filter,
    /// Also the filter followed by the RTS smoother, in two passes (post-processed).
    Smoother,
}

impl From<EstimatorArg> for Estimator {
    fn from(e: EstimatorArg) -> Estimator {
        match e {
            EstimatorArg::Quest => Estimator::Quest,
            EstimatorArg::Filter => Estimator::Filter,
            EstimatorArg::Smoother => Estimator::Smoother,
        }
    }
}

/// Arguments of `adsim attitude`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The run file (.mcap).
    pub run: PathBuf,
    /// Calibration (cal.json) for the calibrated solution.
    #[arg(long)]
    pub cal: Option<PathBuf>,
    /// Write the attitude history: `.csv` (one row per epoch) or `.mcap` (the run plus
    /// `/attitude/…` and `/tf`).
    #[arg(short, long)]
    pub output: Option<PathBuf>,
    /// Attitude estimator added to QUEST [default: filter when the run has angular rates and
    /// --cal is given, else quest].
    #[arg(long, value_enum)]
    pub estimator: Option<EstimatorArg>,
    /// Reference, weights and noise.
    #[command(flatten)]
    pub process: ProcessArgs,
}

/// Computes the attitude of a run, with progress on stderr and the CLI's hints on errors.
pub fn compute(
    run_path: &Path,
    cal: Option<CalFile>,
    process: &ProcessArgs,
    estimator: Option<Estimator>,
) -> anyhow::Result<RunAttitude> {
    eprintln!("reading {}", run_path.display());
    let job = AttitudeJob {
        pipeline: PipelineConfig {
            calibration: cal,
            ..process.pipeline()
        },
        estimator,
        ..AttitudeJob::default()
    };
    let r = attitude_of_run(run_path, &job).map_err(with_hint)?;
    if let Some(t) = &r.truncated {
        eprintln!("warning: {t}; using the messages before the cut");
    }
    eprintln!(
        "aligned and solved {} mag / {} imu / {} gps samples ({})",
        r.run.counts[0],
        r.run.counts[1],
        r.run.counts[2],
        r.estimator.name()
    );
    Ok(r)
}

/// The library error with what the user can do about it, in CLI terms.
fn with_hint(e: AttitudeJobError) -> anyhow::Error {
    let hint = match &e {
        AttitudeJobError::NoReference { .. } => Some("give --site LAT,LON,HEIGHT"),
        AttitudeJobError::Unreadable { .. } => {
            Some("`adsim recover RUN -o fixed.mcap` keeps what can be read")
        }
        AttitudeJobError::NoRates { .. } => Some("use --estimator quest"),
        AttitudeJobError::NoCalibration { .. } => {
            Some("give --cal cal.json (`adsim calibrate RUN -o cal.json`) or use --estimator quest")
        }
        _ => None,
    };
    match hint {
        Some(h) => anyhow::anyhow!("{e}; {h}"),
        None => anyhow::Error::new(e),
    }
}

fn sigma_row(e: &AttitudeEstimate) -> [f64; 6] {
    let d = e.euler_deg();
    let s = e.euler_std_rad.map(f64::to_degrees);
    [d[0], d[1], d[2], s[0], s[1], s[2]]
}

fn mean6<'a>(rows: impl Iterator<Item = &'a AttitudeEstimate>) -> ([f64; 6], usize) {
    let v: Vec<[f64; 6]> = rows.map(sigma_row).collect();
    let n = v.len().max(1) as f64;
    let mut m = [0.0; 6];
    for x in &v {
        for i in 0..6 {
            m[i] += x[i] / n;
        }
    }
    (m, v.len())
}

fn score_table(out: &mut dyn Write, name: &str, s: &SolutionScore) -> std::io::Result<()> {
    for (i, angle) in ["roll", "pitch", "heading"].iter().enumerate() {
        let a = &s.angles[i];
        writeln!(
            out,
            "  {:<14} {:<7} {:8.3} {:8.3} {:8.3} {:8.3} {:7.1}%",
            if i == 0 { name } else { "" },
            angle,
            a.rms_deg,
            a.min_deg,
            a.max_deg,
            a.mean_std_deg,
            100.0 * a.within_3sigma
        )?;
    }
    writeln!(
        out,
        "  {:<14} NEES mean {:.2} (3 if σ is honest), {:.1}% below the χ²₃ 99% point, {} epochs",
        "",
        s.nees_mean,
        100.0 * s.nees_within_99,
        s.epochs
    )
}

/// Prints the summary tables to stdout.
pub fn print_report(r: &RunAttitude, out: &mut dyn Write) -> std::io::Result<()> {
    let a = &r.align;
    writeln!(
        out,
        "epochs        {} (IMU rate; {} without a usable fix)",
        a.epochs, a.epochs_without_usable_fix
    )?;
    let site = r
        .outputs
        .iter()
        .filter(|o| o.epoch.flags.site_reference)
        .count();
    if site > 0 {
        writeln!(
            out,
            "reference     configured site (--site) for {site} epochs: no usable GPS fix"
        )?;
    }
    if r.run.reconstructed_time() {
        writeln!(
            out,
            "time          reconstructed from nominal rates (imported bare captures)"
        )?;
    }
    let dropped = a.dropped_before_first_mag
        + a.dropped_mag_gap
        + a.dropped_no_reference
        + a.dropped_overflow;
    if dropped > 0 {
        writeln!(
            out,
            "dropped       {dropped} IMU samples (before first mag {}, mag gap {}, no reference {}, overflow {})",
            a.dropped_before_first_mag,
            a.dropped_mag_gap,
            a.dropped_no_reference,
            a.dropped_overflow
        )?;
    }
    let filtered_name = match r.estimator {
        Estimator::Smoother => "smoothed",
        _ => "filtered",
    };
    let (mu, nu) = mean6(
        r.outputs
            .iter()
            .filter_map(|o| o.uncalibrated.as_ref().ok()),
    );
    // With a truth, the NEES beside each σ says which σ is honest (3 when it is).
    let nees = |calibrated: bool| {
        r.evaluation
            .as_ref()
            .and_then(|ev| {
                if calibrated {
                    ev.calibrated.as_ref()
                } else {
                    Some(&ev.uncalibrated)
                }
            })
            .map_or(String::new(), |s| format!("  NEES {:7.2}", s.nees_mean))
    };
    writeln!(out)?;
    writeln!(
        out,
        "mean sigma (deg)       roll    pitch  heading{}",
        if r.evaluation.is_some() {
            "   (NEES: 3 if the sigma is honest)"
        } else {
            ""
        }
    )?;
    writeln!(
        out,
        "  uncalibrated      {:7.3}  {:7.3}  {:7.3}{}   ({nu} epochs)",
        mu[3],
        mu[4],
        mu[5],
        nees(false)
    )?;
    if r.outputs.iter().any(|o| o.calibrated.is_some()) {
        let (mc, nc) = mean6(r.outputs.iter().filter_map(calibrated));
        writeln!(
            out,
            "  calibrated        {:7.3}  {:7.3}  {:7.3}{}   ({nc} epochs)",
            mc[3],
            mc[4],
            mc[5],
            nees(true)
        )?;
    }
    if let Some(f) = &r.filtered {
        let (mf, nf) = mean6(f.iter().filter_map(|e| e.estimate.as_ref()));
        writeln!(
            out,
            "  {filtered_name:<16}  {:7.3}  {:7.3}  {:7.3}   ({nf} epochs)",
            mf[3], mf[4], mf[5]
        )?;
    }
    if let Some(ev) = &r.evaluation {
        writeln!(out)?;
        writeln!(out, "error against truth (estimate - truth, deg)")?;
        writeln!(
            out,
            "                  angle      rms      min      max   mean σ  |e|<=3σ"
        )?;
        score_table(out, "uncalibrated", &ev.uncalibrated)?;
        if let Some(c) = &ev.calibrated {
            score_table(out, "calibrated", c)?;
            let ratio = ev.uncalibrated.angles[2].rms_deg / c.angles[2].rms_deg.max(1e-12);
            writeln!(out, "  heading rms: calibrated is {ratio:.1}x smaller")?;
        }
        if let Some(fs) = &r.filtered_score {
            score_table(out, filtered_name, fs)?;
            let quest = ev.calibrated.as_ref().unwrap_or(&ev.uncalibrated);
            let ratio = total_rms(quest) / total_rms(fs).max(1e-12);
            writeln!(
                out,
                "  attitude rms: {filtered_name} is {ratio:.1}x smaller than QUEST {}",
                if ev.calibrated.is_some() {
                    "calibrated"
                } else {
                    "uncalibrated"
                }
            )?;
        }
    }
    if let (Some(c), Some(s)) = (&r.filter_counts, &r.filter_sigmas) {
        writeln!(
            out,
            "filter        σ mag {:.3}° accel {:.3}°; rejected accel {} of {}, mag {} of {}; re-initialised {} (gap {}, divergence {})",
            s.mag_rad.to_degrees(),
            s.accel_rad.to_degrees(),
            c.accel_rejected,
            c.accel_accepted + c.accel_rejected,
            c.mag_rejected,
            c.mag_accepted + c.mag_rejected,
            c.reinit_gap + c.reinit_divergence,
            c.reinit_gap,
            c.reinit_divergence
        )?;
    }
    for l in &r.limitations {
        writeln!(out, "note: {l}")?;
    }
    Ok(())
}

fn calibrated(o: &AttitudeOutput) -> Option<&AttitudeEstimate> {
    o.calibrated.as_ref().and_then(|c| c.as_ref().ok())
}

/// Root of the summed squared rms of roll, pitch and heading (deg).
pub fn total_rms(s: &SolutionScore) -> f64 {
    s.angles
        .iter()
        .map(|a| a.rms_deg * a.rms_deg)
        .sum::<f64>()
        .sqrt()
}

/// Writes the attitude history to `path` (.csv or .mcap), saying on stderr what of the input
/// could not be copied.
pub fn write_output(r: &RunAttitude, input: &Path, path: &Path) -> anyhow::Result<()> {
    let notes = adsim_io::engine::attitude::write_output(r, input, path)?;
    for n in &notes.not_copied {
        eprintln!(
            "adsim attitude: {}: not copied to {}: {n}",
            input.display(),
            path.display()
        );
    }
    Ok(())
}

/// Runs `adsim attitude`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let cal = match &args.cal {
        Some(p) => {
            Some(CalFile::load(p).with_context(|| format!("reading calibration {}", p.display()))?)
        }
        None => None,
    };
    let report = compute(
        &args.run,
        cal,
        &args.process,
        args.estimator.map(Into::into),
    )?;
    if let Some(o) = &args.output {
        write_output(&report, &args.run, o)?;
        eprintln!("wrote {}", o.display());
    }
    let stdout = std::io::stdout();
    print_report(&report, &mut stdout.lock())?;
    Ok(())
}
