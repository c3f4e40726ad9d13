//! `adsim attitude`: the attitude of a run — QUEST per aligned epoch, uncalibrated and
//! calibrated side by side, and the gyro-aided filter (or smoother) when the run has rates —
//! with σ; with truth in the run, the error statistics of each. The computation is the
//! library's run job ([`adsim_io::engine::attitude`]); this parses arguments and prints.

use std::io::Write;
use std::path::{Path, PathBuf};

use adsim_io::calfile::CalFile;
use adsim_io::engine::attitude::{
    AttitudeJob, AttitudeJobError, AttitudeSummary, Estimator, RunAttitude, attitude_of_run,
    attitude_summary_of_run, mean_std_deg,
};
use adsim_io::offline::SolutionScore;
use adsim_io::pipeline::PipelineConfig;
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

/// The job of `adsim attitude` and `adsim demo`.
fn job(cal: Option<CalFile>, process: &ProcessArgs, estimator: Option<Estimator>) -> AttitudeJob {
    AttitudeJob {
        pipeline: PipelineConfig {
            calibration: cal,
            ..process.pipeline()
        },
        estimator,
        ..AttitudeJob::default()
    }
}

/// Computes the attitude of a run, with progress on stderr and the CLI's hints on errors.
pub fn compute(
    run_path: &Path,
    cal: Option<CalFile>,
    process: &ProcessArgs,
    estimator: Option<Estimator>,
) -> anyhow::Result<RunAttitude> {
    eprintln!("reading {}", run_path.display());
    let r = attitude_of_run(run_path, &job(cal, process, estimator)).map_err(with_hint)?;
    said_what_was_read(r.truncated.as_deref(), r.run.counts, r.estimator);
    Ok(r)
}

/// [`compute`] for a report and a CSV (or no output), without keeping the epochs
/// ([`attitude_summary_of_run`]: the same report and the same bytes).
pub fn compute_summary(
    run_path: &Path,
    cal: Option<CalFile>,
    process: &ProcessArgs,
    estimator: Option<Estimator>,
    csv: Option<&Path>,
) -> anyhow::Result<AttitudeSummary> {
    eprintln!("reading {}", run_path.display());
    let job = job(cal, process, estimator);
    let r = attitude_summary_of_run(run_path, &job, csv).map_err(with_hint)?;
    said_what_was_read(r.truncated.as_deref(), r.counts, r.estimator);
    Ok(r)
}

/// What was read, on stderr: a cut, the counts and the estimator.
fn said_what_was_read(truncated: Option<&str>, counts: [usize; 3], estimator: Estimator) {
    if let Some(t) = truncated {
        eprintln!("warning: {t}; using the messages before the cut");
    }
    eprintln!(
        "aligned and solved {} mag / {} imu / {} gps samples ({})",
        counts[0],
        counts[1],
        counts[2],
        estimator.name()
    );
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
    print_summary(&r.summary(), out)
}

/// [`print_report`] from the summary alone ([`attitude_summary_of_run`] keeps no epochs).
pub fn print_summary(r: &AttitudeSummary, out: &mut dyn Write) -> std::io::Result<()> {
    let a = &r.align;
    writeln!(
        out,
        "epochs        {} (IMU rate; {} without a usable fix)",
        a.epochs, a.epochs_without_usable_fix
    )?;
    let site = r.rows.site_reference_epochs;
    if site > 0 {
        writeln!(
            out,
            "reference     configured site (--site) for {site} epochs: no usable GPS fix"
        )?;
    }
    if r.reconstructed_time {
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
    let (mu, nu) = mean_std_deg(&r.rows.uncalibrated_std_deg);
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
        mu[0],
        mu[1],
        mu[2],
        nees(false)
    )?;
    if r.rows.any_calibrated {
        let (mc, nc) = mean_std_deg(&r.rows.calibrated_std_deg);
        writeln!(
            out,
            "  calibrated        {:7.3}  {:7.3}  {:7.3}{}   ({nc} epochs)",
            mc[0],
            mc[1],
            mc[2],
            nees(true)
        )?;
    }
    if let Some(f) = &r.rows.filtered_std_deg {
        let (mf, nf) = mean_std_deg(f);
        writeln!(
            out,
            "  {filtered_name:<16}  {:7.3}  {:7.3}  {:7.3}   ({nf} epochs)",
            mf[0], mf[1], mf[2]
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
    let estimator = args.estimator.map(Into::into);
    // A CSV (or nothing) is written as the run is read; a run copy needs every epoch first.
    let csv = args
        .output
        .as_deref()
        .is_none_or(|o| o.extension().and_then(|e| e.to_str()) == Some("csv"));
    let stdout = std::io::stdout();
    if csv {
        let output = args.output.as_deref();
        let summary = compute_summary(&args.run, cal, &args.process, estimator, output)?;
        if let Some(o) = output {
            eprintln!("wrote {}", o.display());
        }
        print_summary(&summary, &mut stdout.lock())?;
        return Ok(());
    }
    let report = compute(&args.run, cal, &args.process, estimator)?;
    if let Some(o) = &args.output {
        write_output(&report, &args.run, o)?;
        eprintln!("wrote {}", o.display());
    }
    print_report(&report, &mut stdout.lock())?;
    Ok(())
}
