//! The clap definitions: one variant per subcommand, whose `Args` live in `cmd/<name>.rs`.

use clap::{Parser, Subcommand};

use crate::cmd;

/// adsim: attitude determination for satellite attitude simulators and ADCS benches.
#[derive(Debug, Parser)]
#[command(name = "adsim", version, about, long_about = None)]
pub struct Cli {
    /// No progress bars on stderr (they are drawn only when stderr is a terminal anyway);
    /// warnings and errors are still printed.
    #[arg(short, long, global = true)]
    pub quiet: bool,
    /// The subcommand.
    #[command(subcommand)]
    pub command: Command,
}

/// The subcommands.
#[derive(Debug, Subcommand)]
pub enum Command {
    // Each subcommand adds its variant here: `Name(cmd::name::Args)`.
    /// Log the serial devices live: detect, set up, decode, attitude, record to a run file.
    Live(cmd::live::Args),
    /// Emulated HMR2300, IMU400 and Z-12 on pseudo-terminals, playing a simulated run.
    Emulate(cmd::emulate::Args),
    /// Play a run's raw device bytes back through pseudo-terminals.
    Replay(cmd::replay::Args),
    /// Simulate a run (street or air-bearing table), recorded as the live logger records.
    Simulate(cmd::simulate::Args),
    /// QUEST attitude per epoch of a run, uncalibrated and calibrated, with σ.
    Attitude(cmd::attitude::Args),
    /// Import raw captures (bare, or host-timestamped) into a run file.
    Import(cmd::import::Args),
    /// The main job on the sample street run: calibrate, then attitude.
    Demo(cmd::demo::Args),
    /// What a run holds: channels, rates, duration, gaps, decode errors, truncation.
    Info(cmd::info::Args),
    /// One channel of a run as CSV or JSON lines.
    Export(cmd::export::Args),
    /// IGRF-14 geomagnetic field at a position and time.
    Field(cmd::field::Args),
    /// WGS-84 normal gravity at a latitude and height.
    Gravity(cmd::gravity::Args),
    /// Decode a raw device capture to CSV or JSON lines.
    Decode(cmd::decode::Args),
    /// Calibrate a run (magnetometer against IGRF, accelerometer against gravity) or a CSV of raw samples.
    Calibrate(Box<cmd::calibrate::Args>),
    /// One self-contained HTML report of a run: path, attitude, calibration, GPS, data health.
    Report(cmd::report::Args),
    /// Serve a recorded run to Foxglove over WebSocket, at its recorded pace.
    Foxglove(cmd::foxglove::Args),
    /// Rebuild a complete, indexed run file from a truncated one (killed logger, power loss).
    Recover(cmd::recover::Args),
}
