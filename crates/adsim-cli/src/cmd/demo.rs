//! `adsim demo`: the main job on the committed sample street run — calibrate it against IGRF
//! and gravity, then compute its attitude uncalibrated and calibrated, printing the tables.

use std::path::PathBuf;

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
    let report = attitude::compute(&args.run, Some(cal.file.clone()), &process)?;
    if let Some(o) = &args.output {
        attitude::write_output(&report, &args.run, o)?;
        eprintln!("wrote {}", o.display());
    }
    attitude::print_report(&report, &mut stdout.lock())?;
    Ok(())
}
