//! `adsim demo`: the main job on the committed sample street run — calibrate it against IGRF
//! and gravity, then compute its attitude uncalibrated, calibrated and gyro-aided (filtered),
//! printing the tables and the three side by side against the truth.

use std::io::Write;
use std::path::PathBuf;

use adsim_io::engine::attitude::{Estimator, RunAttitude};
use adsim_io::offline::SolutionScore;
use anyhow::{Context, bail};

use crate::cmd::{attitude, calibrate_run};
use crate::runargs::ProcessArgs;

/// Where the sample run lives, relative to the project root.
pub const SAMPLE_RUN: &str = "data/sample-street.mcap";

/// Arguments of `adsim demo`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The run to use (default: the sample street run in data/).
    #[arg(long, default_value = SAMPLE_RUN)]
    pub run: PathBuf,
    /// Also write the calibration here (cal.json).
    #[arg(long)]
    pub cal_output: Option<PathBuf>,
    /// Also write the attitude history here (.csv or .mcap).
    #[arg(short, long)]
    pub output: Option<PathBuf>,
}

/// Runs the demo.
pub fn run(args: Args) -> anyhow::Result<()> {
    if !args.run.exists() {
        bail!(
            "{}: sample run not found (run from the project root, or give --run FILE; `adsim simulate -o run.mcap` makes one)",
            args.run.display()
        );
    }
    let process = ProcessArgs::default();
    println!("== adsim demo: {}", args.run.display());
    println!();
    println!(
        "== 1. calibration (magnetometer against IGRF along the path, accelerometer against gravity on static intervals)"
    );
    let cal = calibrate_run::calibrate_run(&args.run, &process)?;
    let stdout = std::io::stdout();
    calibrate_run::print(&cal, &mut stdout.lock())?;
    if let Some(p) = &args.cal_output {
        cal.file
            .save(p)
            .with_context(|| format!("writing {}", p.display()))?;
        eprintln!("wrote {}", p.display());
    }
    println!();
    println!(
        "== 2. attitude (QUEST, weights 0.625 magnetometer / 0.375 accelerometer), uncalibrated and calibrated"
    );
    let report = attitude::compute(&args.run, Some(cal.file.clone()), &process, None)?;
    if let Some(o) = &args.output {
        attitude::write_output(&report, &args.run, o)?;
        eprintln!("wrote {}", o.display());
    }
    attitude::print_report(&report, &mut stdout.lock())?;
    print_side_by_side(&report, &mut stdout.lock())?;
    Ok(())
}

/// QUEST raw, QUEST calibrated and the filtered attitude against the truth, one column each.
fn print_side_by_side(r: &RunAttitude, out: &mut dyn Write) -> std::io::Result<()> {
    writeln!(out)?;
    let name = match r.estimator {
        Estimator::Smoother => "smoothed",
        _ => "filtered",
    };
    writeln!(
        out,
        "== 3. QUEST raw, QUEST calibrated and {name} (gyro-aided) against the truth"
    )?;
    let Some(ev) = &r.evaluation else {
        return writeln!(
            out,
            "the run has no truth (/truth/attitude): nothing to compare"
        );
    };
    let columns: [(&str, Option<&SolutionScore>); 3] = [
        ("QUEST raw", Some(&ev.uncalibrated)),
        ("QUEST cal", ev.calibrated.as_ref()),
        (name, r.filtered_score.as_ref()),
    ];
    writeln!(
        out,
        "rms error (deg)   {:>10} {:>10} {:>10}",
        columns[0].0, columns[1].0, columns[2].0
    )?;
    let cell = |s: Option<&SolutionScore>, f: &dyn Fn(&SolutionScore) -> f64| match s {
        Some(s) => format!("{:10.3}", f(s)),
        None => format!("{:>10}", "-"),
    };
    for (i, angle) in ["roll", "pitch", "heading"].iter().enumerate() {
        writeln!(
            out,
            "  {angle:<15} {} {} {}",
            cell(columns[0].1, &|s| s.angles[i].rms_deg),
            cell(columns[1].1, &|s| s.angles[i].rms_deg),
            cell(columns[2].1, &|s| s.angles[i].rms_deg)
        )?;
    }
    writeln!(
        out,
        "  {:<15} {} {} {}",
        "total",
        cell(columns[0].1, &attitude::total_rms),
        cell(columns[1].1, &attitude::total_rms),
        cell(columns[2].1, &attitude::total_rms)
    )?;
    if r.filtered.is_none() {
        writeln!(out, "the run has no angular rates: no gyro-aided attitude")?;
    }
    Ok(())
}
