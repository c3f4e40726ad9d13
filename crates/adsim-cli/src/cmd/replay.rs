//! `adsim replay`: a recorded run's raw device bytes played back through pseudo-terminals with
//! the original timing, so `adsim live` can be re-run on a recording
//! (`adsim_io::sim::emulator::replay`).

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;

use adsim_io::sim::emulator;
use anyhow::Context;

use super::emulate::{print_events, with_flag_hint};

/// Arguments of `adsim replay`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The run file (.mcap).
    pub run: PathBuf,
    /// Play this many times faster than recorded.
    #[arg(long, default_value_t = 1.0)]
    pub speed: f64,
    /// Make symlinks DIR/mag, DIR/imu, DIR/gps to the ptys.
    #[arg(long, value_name = "DIR")]
    pub link: Option<PathBuf>,
    /// At the end, keep the ports open this many seconds so a logger reads the last bytes.
    #[arg(long, default_value_t = 0.0)]
    pub linger: f64,
}

/// Runs `adsim replay`: prints `DEVICE PATH [LINK]` per device on stdout, then plays.
pub fn run(args: Args) -> anyhow::Result<()> {
    let stop = Arc::new(AtomicBool::new(false));
    crate::live::signals::install(Arc::clone(&stop)).context("installing the signal handler")?;
    let n = emulator::replay(
        &args.run,
        args.speed,
        args.link.as_deref(),
        args.linger,
        stop,
        print_events(),
    )
    .map_err(with_flag_hint)?;
    eprintln!("replayed {n} bytes");
    Ok(())
}
