//! `adsim import`: separate raw captures of one run into one run file.
//!
//! Two inputs are accepted:
//!
//! - **Bare captures** (`--mag FILE --imu FILE --gps FILE`, any subset), as a terminal program
//!   saves them: the bytes and nothing else. Times are reconstructed: each device's stream starts
//!   at `--start` and advances at its nominal rate (`--mag-rate`, default 50 Hz, one HMR2300
//!   frame per sample; `--imu-rate`, default 20 Hz, one 18-byte packet per sample; the GPS one
//!   epoch per second, an epoch starting at each GGA). `--start` may be left out when the GPS
//!   capture gives full UTC (date and time, e.g. from RMC/ZDA): the streams are then anchored to
//!   the first fix's UTC. The run's metadata says `reconstructed_time=true` and every epoch
//!   computed from it is flagged.
//! - **A host-timestamped log** (`--log FILE`): one read per line,
//!   `T_NS DEVICE DIRECTION HEX`, where `T_NS` is the host receive (or send) time in ns since
//!   the Unix epoch (UTC), `DEVICE` is `mag`, `imu` or `gps`, `DIRECTION` is `rx` (read from
//!   the device) or `tx` (sent to it), and `HEX` the bytes in hexadecimal. Blank lines and lines
//!   starting with `#` are ignored. Example: `1317219255004123456 mag rx 2d20342c3033302020`.
//!
//! Either way the bytes go through the live logger's recording path (raw channel, decoders,
//! decoded channels).

use std::collections::BTreeMap;
use std::fs;
use std::path::{Path, PathBuf};

use adsim_core::time::{parse_time, unix_ns_from_decimal_year};
use adsim_io::record::Recorder;
use adsim_io::run::{Device, RunWriter};
use adsim_io::xbow::ImuConfig;
use anyhow::{Context, bail};

/// Arguments of `adsim import`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Bare HMR2300 capture (ASCII or binary output, as saved by a terminal program).
    #[arg(long)]
    pub mag: Option<PathBuf>,
    /// Bare IMU400 capture (18-byte packets).
    #[arg(long)]
    pub imu: Option<PathBuf>,
    /// Bare Z-12 capture (NMEA / $PASHR text).
    #[arg(long)]
    pub gps: Option<PathBuf>,
    /// Host-timestamped log (`T_NS DEVICE rx|tx HEX` per line) instead of bare captures.
    #[arg(long, conflicts_with_all = ["mag", "imu", "gps"])]
    pub log: Option<PathBuf>,
    /// Start of the bare captures, UTC (ISO 8601 date-time, e.g. 2011-09-28T14:14:15Z).
    #[arg(long)]
    pub start: Option<String>,
    /// Nominal magnetometer rate of a bare capture (samples/s).
    #[arg(long, default_value_t = 50.0)]
    pub mag_rate: f64,
    /// Nominal IMU rate of a bare capture (packets/s).
    #[arg(long, default_value_t = 20.0)]
    pub imu_rate: f64,
    /// The run file to write (.mcap).
    #[arg(short, long)]
    pub output: PathBuf,
}

/// One read or write of a host log: time (ns), device, sent (tx) rather than read, the bytes.
pub type HostRead = (i64, Device, bool, Vec<u8>);

fn read(path: &Path) -> anyhow::Result<Vec<u8>> {
    fs::read(path).with_context(|| format!("reading capture {}", path.display()))
}

fn device_of(name: &str) -> Option<Device> {
    match name {
        "mag" => Some(Device::Mag),
        "imu" => Some(Device::Imu),
        "gps" => Some(Device::Gps),
        _ => None,
    }
}

fn hex(s: &str) -> Option<Vec<u8>> {
    if !s.len().is_multiple_of(2) {
        return None;
    }
    (0..s.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(s.get(i..i + 2)?, 16).ok())
        .collect()
}

/// Parses a host-timestamped log into (time, device, is_tx, bytes), in file order.
pub fn parse_host_log(text: &str, path: &Path) -> anyhow::Result<Vec<HostRead>> {
    let mut out = Vec::new();
    for (n, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let at = || format!("{}:{}", path.display(), n + 1);
        let f: Vec<&str> = line.split_whitespace().collect();
        let [t, dev, dir, data] = f.as_slice() else {
            bail!("{}: expected `T_NS DEVICE rx|tx HEX`, got `{line}`", at());
        };
        let t: i64 = t
            .parse()
            .with_context(|| format!("{}: time `{t}` is not an integer of ns", at()))?;
        let Some(device) = device_of(dev) else {
            bail!("{}: device `{dev}` is not mag, imu or gps", at());
        };
        let tx = match *dir {
            "rx" => false,
            "tx" => true,
            _ => bail!("{}: direction `{dir}` is not rx or tx", at()),
        };
        let Some(bytes) = hex(data) else {
            bail!(
                "{}: `{data}` is not an even number of hexadecimal digits",
                at()
            );
        };
        out.push((t, device, tx, bytes));
    }
    Ok(out)
}

/// The reads of a bare capture with reconstructed times: one chunk per nominal frame.
fn bare_chunks(
    device: Device,
    bytes: &[u8],
    start_ns: i64,
    rate_hz: f64,
    frame_len: usize,
) -> Vec<HostRead> {
    let period = 1e9 / rate_hz;
    bytes
        .chunks(frame_len.max(1))
        .enumerate()
        .map(|(k, c)| {
            (
                start_ns + (k as f64 * period).round() as i64,
                device,
                false,
                c.to_vec(),
            )
        })
        .collect()
}

/// GPS lines, an epoch advancing at each GGA.
fn gps_chunks(bytes: &[u8], start_ns: i64) -> Vec<HostRead> {
    let mut out = Vec::new();
    let mut epoch: i64 = -1;
    for line in bytes.split_inclusive(|&b| b == b'\n') {
        if line.windows(4).any(|w| w == b"GGA,") {
            epoch += 1;
        }
        out.push((
            start_ns + epoch.max(0) * 1_000_000_000,
            Device::Gps,
            false,
            line.to_vec(),
        ));
    }
    out
}

/// Mag frame length: ASCII 28 bytes unless the capture looks binary (7-byte frames ending in CR).
fn mag_frame_len(bytes: &[u8]) -> usize {
    let ascii = bytes
        .iter()
        .take(280)
        .all(|&b| b == b'\r' || b == b'\n' || (0x20..0x7f).contains(&b));
    if ascii { 28 } else { 7 }
}

/// Runs `adsim import`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let mut reads: Vec<HostRead>;
    let reconstructed;
    if let Some(log) = &args.log {
        let text = String::from_utf8(read(log)?)
            .with_context(|| format!("{}: not UTF-8 text", log.display()))?;
        reads = parse_host_log(&text, log)?;
        reconstructed = false;
    } else {
        if args.mag.is_none() && args.imu.is_none() && args.gps.is_none() {
            bail!("nothing to import: give --mag, --imu and/or --gps captures, or --log");
        }
        for (name, r) in [("--mag-rate", args.mag_rate), ("--imu-rate", args.imu_rate)] {
            if !(r.is_finite() && r > 0.0) {
                bail!("{name} must be a rate > 0 samples/s, got {r}");
            }
        }
        let start_ns = match &args.start {
            Some(s) => {
                let year = parse_time(s).map_err(|e| anyhow::anyhow!("--start `{s}`: {e}"))?;
                unix_ns_from_decimal_year(year)
                    .with_context(|| format!("--start `{s}` is out of range"))?
            }
            None => {
                let gps = args.gps.as_ref().map(|p| read(p)).transpose()?;
                anchor_from_gps(gps.as_deref()).context(
                    "no --start given and the GPS capture has no full UTC (date and time): give --start YYYY-MM-DDTHH:MM:SSZ",
                )?
            }
        };
        reads = Vec::new();
        if let Some(p) = &args.mag {
            let b = read(p)?;
            reads.extend(bare_chunks(
                Device::Mag,
                &b,
                start_ns,
                args.mag_rate,
                mag_frame_len(&b),
            ));
        }
        if let Some(p) = &args.imu {
            reads.extend(bare_chunks(
                Device::Imu,
                &read(p)?,
                start_ns,
                args.imu_rate,
                18,
            ));
        }
        if let Some(p) = &args.gps {
            reads.extend(gps_chunks(&read(p)?, start_ns));
        }
        reconstructed = true;
    }
    reads.sort_by_key(|r| r.0);
    let writer = RunWriter::create(&args.output)
        .with_context(|| format!("creating {}", args.output.display()))?;
    let mut rec = Recorder::new(
        writer,
        ImuConfig::default(),
        adsim_io::align::DEFAULT_PDOP_LIMIT,
    );
    let mut meta = BTreeMap::new();
    meta.insert("source".to_string(), "adsim import".to_string());
    meta.insert("reconstructed_time".to_string(), reconstructed.to_string());
    for (k, p) in [
        ("mag_capture", &args.mag),
        ("imu_capture", &args.imu),
        ("gps_capture", &args.gps),
        ("host_log", &args.log),
    ] {
        if let Some(p) = p {
            meta.insert(k.to_string(), p.display().to_string());
        }
    }
    if reconstructed {
        meta.insert("mag_rate_hz".into(), args.mag_rate.to_string());
        meta.insert("imu_rate_hz".into(), args.imu_rate.to_string());
    }
    rec.put_metadata("run", &meta)?;
    let mut progress = crate::progress::Counter::new("importing reads", reads.len() as u64);
    for (t, device, tx, bytes) in &reads {
        progress.inc();
        if *tx {
            rec.tx(*device, *t, bytes)?;
        } else {
            rec.rx(*device, *t, bytes)?;
        }
    }
    let s = rec
        .finish()
        .with_context(|| format!("finishing {}", args.output.display()))?;
    println!("run        {}", args.output.display());
    println!(
        "time       {}",
        if reconstructed {
            "reconstructed from --start and nominal rates (flagged)"
        } else {
            "host timestamps"
        }
    );
    for (i, name) in ["mag", "imu", "gps"].iter().enumerate() {
        println!(
            "{name:<10} {} bytes in {} reads, {} decoded, {} decode errors",
            s.raw_bytes[i], s.raw_messages[i], s.decoded[i], s.decode_errors[i]
        );
    }
    Ok(())
}

/// The first fix's full UTC in a GPS capture, if it has one.
fn anchor_from_gps(bytes: Option<&[u8]>) -> Option<i64> {
    use adsim_io::decode::Decoder;
    let bytes = bytes?;
    let mut dec = adsim_io::z12::Z12Decoder::new();
    let mut tracker = adsim_io::z12::FixTracker::new(adsim_io::align::DEFAULT_PDOP_LIMIT);
    for s in dec.feed(bytes).flatten() {
        if let Some(t) = tracker.update(&s).and_then(|f| f.time_unix_ns) {
            return Some(t);
        }
    }
    None
}
