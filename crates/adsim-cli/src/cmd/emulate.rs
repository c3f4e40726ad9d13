//! `adsim emulate`: an HMR2300, an IMU400 and a Z-12 on pseudo-terminals, playing a simulated
//! run, so `adsim live` can be tried without hardware. The devices are the library's
//! (`adsim_io::sim::emulator`, over the simulator's device models).

use std::io::Write;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;

use adsim_io::sim::Scenario;
use adsim_io::sim::emulator::{
    Emulator, EmulatorEvent, EmulatorOptions, EventSink, Unplug, parse_device,
};
use anyhow::Context;

/// Arguments of `adsim emulate`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// What the emulated vehicle does: `street` (the paper's towed trailer) or `table` (an
    /// air-bearing table).
    #[arg(long, default_value = "street", value_parser = parse_scenario)]
    pub scenario: Scenario,
    /// Seed of the world and the noise.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Simulated seconds per second (the links speed up too).
    #[arg(long, default_value_t = 1.0)]
    pub speed: f64,
    /// Stop after this many simulated seconds (default: the scenario's length).
    #[arg(long)]
    pub duration: Option<f64>,
    /// Emulate only these devices (comma-separated: mag,imu,gps).
    #[arg(long, value_delimiter = ',', value_parser = parse_device)]
    pub only: Vec<adsim_io::run::Device>,
    /// Make symlinks DIR/mag, DIR/imu, DIR/gps to the ptys (kept pointing at the device when
    /// it is re-created after --unplug).
    #[arg(long, value_name = "DIR")]
    pub link: Option<PathBuf>,
    /// Record every byte sent to (DIR/<dev>.out) and received from (DIR/<dev>.in) each port.
    #[arg(long, value_name = "DIR")]
    pub record: Option<PathBuf>,
    /// Unplug a device: DEVICE:AT_S:FOR_S[:renamed] (wall seconds), e.g. imu:3:1.5; with
    /// `:renamed` its port comes back under another name (the --link symlink follows).
    /// Repeatable.
    #[arg(long, value_parser = Unplug::parse)]
    pub unplug: Vec<Unplug>,
    /// Switch a device off and on again: DEVICE:AT_S:FOR_S (wall seconds), e.g. imu:3:1.5. Its
    /// port stays; it comes back in its power-up state (the HMR2300 with its start-up text, the
    /// IMU400 in voltage mode). Repeatable.
    #[arg(long, value_parser = Unplug::parse)]
    pub power_cycle: Vec<Unplug>,
    /// A device set to another baud rate than its usual one: DEVICE:BAUD, e.g. gps:19200. A
    /// host at another rate reads framing garbage, as from a real UART. Repeatable.
    #[arg(long, value_parser = parse_device_baud)]
    pub baud: Vec<(adsim_io::run::Device, u32)>,
    /// Insert a few garbage bytes after this fraction of frames (0..1), streamed or sent in
    /// reply (the IMU400's answers to polls).
    #[arg(long, default_value_t = 0.0)]
    pub garbage: f64,
    /// Line noise: overwrite 1-4 bytes of this fraction of frames (0..1) with random bytes,
    /// streamed or sent in reply.
    #[arg(long, default_value_t = 0.0)]
    pub line_noise: f64,
    /// On Ctrl-C or at the end, fall silent but keep the ports open this many seconds, so a
    /// logger reads everything that was sent.
    #[arg(long, default_value_t = 0.0)]
    pub linger: f64,
}

fn parse_device_baud(s: &str) -> Result<(adsim_io::run::Device, u32), String> {
    let (d, b) = s
        .split_once(':')
        .ok_or_else(|| format!("expected DEVICE:BAUD (e.g. gps:19200), got `{s}`"))?;
    let baud = b
        .parse::<u32>()
        .map_err(|_| format!("`{s}`: BAUD must be a whole number of bits per second"))?;
    Ok((parse_device(d)?, baud))
}

fn parse_scenario(s: &str) -> Result<Scenario, String> {
    Scenario::from_name(s)
        .ok_or_else(|| format!("unknown scenario `{s}`: expected street, table or table-slew"))
}

/// Port announcements (`DEVICE PATH [LINK]`) on stdout, at once; notes on stderr.
pub(crate) fn print_events() -> EventSink {
    Arc::new(|e: &EmulatorEvent| {
        if e.is_port() {
            let mut out = std::io::stdout().lock();
            // A closed stdout (the reader went away) must not stop the devices.
            let _ = writeln!(out, "{e}");
            let _ = out.flush();
        } else {
            eprintln!("{e}");
        }
    })
}

/// Runs `adsim emulate`: prints `DEVICE PATH [LINK]` per device on stdout, then plays.
pub fn run(args: Args) -> anyhow::Result<()> {
    let devices = if args.only.is_empty() {
        [true; 3]
    } else {
        let mut d = [false; 3];
        for x in &args.only {
            d[x.index()] = true;
        }
        d
    };
    let mut device_baud = [None; 3];
    for (d, b) in &args.baud {
        device_baud[d.index()] = Some(*b);
    }
    let options = EmulatorOptions {
        scenario: args.scenario,
        seed: args.seed,
        speed: args.speed,
        duration_s: args.duration,
        devices,
        link_dir: args.link,
        record_dir: args.record,
        unplug: args.unplug,
        power_cycle: args.power_cycle,
        device_baud,
        garbage: args.garbage,
        line_noise: args.line_noise,
        linger_s: args.linger,
    };
    let stop = Arc::new(AtomicBool::new(false));
    crate::live::signals::install(Arc::clone(&stop)).context("installing the signal handler")?;
    let emulator = Emulator::start(&options, stop, print_events()).map_err(with_flag_hint)?;
    emulator.wait()?;
    Ok(())
}

/// The library names options by their field; the command line calls them `--name`.
pub(crate) fn with_flag_hint(e: adsim_io::sim::emulator::EmulatorError) -> anyhow::Error {
    match e {
        adsim_io::sim::emulator::EmulatorError::InvalidOption { name, must, value } => {
            anyhow::anyhow!("--{name} must be {must}, got {value}")
        }
        e => e.into(),
    }
}
