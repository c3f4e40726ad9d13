//! `adsim decode`: decodes a raw capture (bytes as a terminal program saved them) of one
//! device; one record per frame on stdout (CSV or JSON lines), a summary on stderr.

use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use adsim_io::decode::{DecodeErrorKind, DecodeStats, Decoder};
use adsim_io::hmr2300::{Hmr2300Decoder, MagFrame};
use adsim_io::xbow::{CounterTracker, Imu400Decoder, ImuConfig, ImuMode, ImuPacket};
use anyhow::Context;

/// The device whose bytes the file holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Device {
    /// Honeywell HMR2300 (ASCII or binary, recognised from the bytes).
    Hmr2300,
    /// Crossbow IMU400 family, 18-byte packets.
    Imu400,
    /// Ashtech Z-12 (NMEA and $PASHR).
    Z12,
}

/// Output record format.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Format {
    /// Comma-separated values with a header row.
    Csv,
    /// One JSON object per line.
    Jsonl,
}

/// The IMU400 output mode of the capture.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum ImuModeArg {
    /// Scaled sensor mode (`c`).
    Scaled,
    /// Voltage mode (`r`): words reported as volts.
    Voltage,
}

/// Arguments of `adsim decode`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The device that produced the capture.
    #[arg(long, value_enum)]
    pub device: Device,
    /// The raw capture file.
    pub file: PathBuf,
    /// Output format.
    #[arg(long, value_enum, default_value = "csv")]
    pub format: Format,
    /// HMR2300: the unit's sample rate when the capture was made (`*ddR=`), samples/s. An ASCII
    /// line or binary frame whose field jumps further than the field can turn in one period is
    /// dropped as implausible; without the rate the check allows one period of the slowest rate
    /// (10/s), which lets more noise through. Give it only if the unit ran at that rate: a unit
    /// running slower would have its real steps at a fast turn refused.
    #[arg(long, value_parser = clap::value_parser!(u16).range(1..))]
    pub mag_rate_sps: Option<u16>,
    /// IMU400: the mode the unit was in.
    #[arg(long, value_enum, default_value = "scaled")]
    pub imu_mode: ImuModeArg,
    /// IMU400: accelerometer range GR, g (±2 g → 2).
    #[arg(long, default_value_t = ImuConfig::default().accel_range_g)]
    pub accel_range_g: f64,
    /// IMU400: rate-sensor range RR, °/s (IMU400CD-200: 200).
    #[arg(long, default_value_t = ImuConfig::default().rate_range_dps)]
    pub rate_range_dps: f64,
    /// IMU400: +1 or -1 applied to the acceleration words; the default -1 makes a level unit
    /// at rest read (0, 0, -g).
    #[arg(long, default_value_t = ImuConfig::default().accel_sign, allow_hyphen_values = true)]
    pub accel_sign: f64,
    /// Z-12: fixes with PDOP at or above this are marked unusable.
    #[arg(long, default_value_t = adsim_io::z12::fix::DEFAULT_PDOP_LIMIT)]
    pub pdop_limit: f64,
    /// Also print every decode error on stderr.
    #[arg(long)]
    pub show_errors: bool,
}

/// Decodes the file.
pub fn run(args: Args) -> anyhow::Result<()> {
    let bytes =
        std::fs::read(&args.file).with_context(|| format!("reading {}", args.file.display()))?;
    let stdout = std::io::stdout();
    let mut out = BufWriter::new(stdout.lock());
    let stats = match args.device {
        Device::Hmr2300 => decode_hmr2300(&args, &bytes, &mut out)?,
        Device::Imu400 => decode_imu400(&args, &bytes, &mut out)?,
        Device::Z12 => decode_z12(&args, &bytes, &mut out)?,
    };
    out.flush().context("writing to stdout")?;
    if stats.frames == 0 {
        return Err(nothing_decoded(args.device, &args.file, &bytes).into());
    }
    Ok(())
}

impl Device {
    /// The `--device` value.
    fn arg_name(self) -> &'static str {
        match self {
            Device::Hmr2300 => "hmr2300",
            Device::Imu400 => "imu400",
            Device::Z12 => "z12",
        }
    }

    /// Frames the whole capture yields when decoded as this device's output.
    fn frames_in(self, bytes: &[u8]) -> u64 {
        match self {
            Device::Hmr2300 => {
                let mut d = Hmr2300Decoder::new();
                d.feed(bytes).for_each(drop);
                d.finish().for_each(drop);
                d.stats().frames
            }
            Device::Imu400 => {
                let mut d = Imu400Decoder::new();
                d.feed(bytes).for_each(drop);
                d.finish().for_each(drop);
                d.stats().frames
            }
            Device::Z12 => {
                let mut d = adsim_io::z12::Z12Decoder::new();
                d.feed(bytes).for_each(drop);
                d.finish();
                while d.poll().is_some() {}
                d.stats().frames
            }
        }
    }
}

/// A capture of which not one frame decoded: an error, not an empty success.
#[derive(Debug)]
pub struct NothingDecoded {
    /// The file.
    pub file: PathBuf,
    /// The device asked for.
    pub device: Device,
    /// Bytes in the file.
    pub bytes: usize,
    /// The other device whose decoder finds the most frames in it, and how many.
    pub looks_like: Option<(Device, u64)>,
}

impl std::fmt::Display for NothingDecoded {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let file = self.file.display();
        let asked = self.device.arg_name();
        if self.bytes == 0 {
            return write!(f, "{file}: empty, nothing to decode");
        }
        write!(
            f,
            "{file}: nothing decoded as {asked}: all {} bytes dropped",
            self.bytes
        )?;
        match self.looks_like {
            Some((d, n)) => write!(
                f,
                "; the bytes look like {} output ({n} frames decode as such): try --device {}",
                d.arg_name(),
                d.arg_name()
            ),
            None => f.write_str("; no other device's decoder finds a frame in them either"),
        }
    }
}

impl std::error::Error for NothingDecoded {}

fn nothing_decoded(device: Device, file: &Path, bytes: &[u8]) -> NothingDecoded {
    let looks_like = [Device::Hmr2300, Device::Imu400, Device::Z12]
        .into_iter()
        .filter(|d| *d != device)
        .map(|d| (d, d.frames_in(bytes)))
        .filter(|(_, n)| *n > 0)
        .max_by_key(|(_, n)| *n);
    NothingDecoded {
        file: file.to_path_buf(),
        device,
        bytes: bytes.len(),
        looks_like,
    }
}

/// Feeds the whole capture and ends the stream; calls `frame` for each frame and reports errors.
fn drive<D: Decoder>(
    decoder: &mut D,
    bytes: &[u8],
    show_errors: bool,
    mut frame: impl FnMut(D::Frame) -> anyhow::Result<()>,
    finish: impl FnOnce(&mut D) -> Vec<Result<D::Frame, D::Error>>,
) -> anyhow::Result<()> {
    let mut handle = |item: Result<D::Frame, D::Error>| -> anyhow::Result<()> {
        match item {
            Ok(f) => frame(f),
            Err(e) => {
                if show_errors {
                    eprintln!("{e}");
                }
                Ok(())
            }
        }
    };
    for item in decoder.feed(bytes) {
        handle(item)?;
    }
    for item in finish(decoder) {
        handle(item)?;
    }
    Ok(())
}

fn summary(device: &str, file: &Path, stats: &DecodeStats, extra: &str) {
    let mut errors = String::new();
    for kind in DecodeErrorKind::ALL {
        let n = stats.errors_of(kind);
        if n > 0 {
            if !errors.is_empty() {
                errors.push_str(", ");
            }
            errors.push_str(&format!("{kind} {n}"));
        }
    }
    if errors.is_empty() {
        errors.push_str("none");
    }
    eprintln!(
        "{device} {}: {} frames, {} bytes in, {} bytes dropped; errors: {errors}{extra}",
        file.display(),
        stats.frames,
        stats.bytes_in,
        stats.dropped_bytes
    );
}

fn decode_hmr2300(args: &Args, bytes: &[u8], out: &mut impl Write) -> anyhow::Result<DecodeStats> {
    let mut decoder = Hmr2300Decoder::new();
    decoder.set_sample_rate(args.mag_rate_sps);
    const COLUMNS: &str = "x_counts,y_counts,z_counts,x_nt,y_nt,z_nt,format,saturated";
    if args.format == Format::Csv {
        writeln!(out, "{COLUMNS}")?;
    }
    let (mut ascii, mut binary) = (0u64, 0u64);
    drive(
        &mut decoder,
        bytes,
        args.show_errors,
        |f: MagFrame| {
            let c = f.sample.counts;
            let nt = f.sample.field_in_sensor_nt();
            match f.format {
                adsim_io::hmr2300::OutputFormat::Ascii => ascii += 1,
                adsim_io::hmr2300::OutputFormat::Binary => binary += 1,
            }
            match args.format {
                Format::Csv => writeln!(
                    out,
                    "{},{},{},{},{},{},{},{}",
                    c[0],
                    c[1],
                    c[2],
                    nt[0],
                    nt[1],
                    nt[2],
                    f.format.name(),
                    f.saturated
                )?,
                Format::Jsonl => writeln!(
                    out,
                    "{}",
                    serde_json::json!({
                        "x_counts": c[0], "y_counts": c[1], "z_counts": c[2],
                        "x_nt": nt[0], "y_nt": nt[1], "z_nt": nt[2],
                        "format": f.format.name(), "saturated": f.saturated,
                    })
                )?,
            }
            Ok(())
        },
        |d| d.finish().collect(),
    )?;
    summary(
        "hmr2300",
        &args.file,
        decoder.stats(),
        &format!("; {ascii} ascii, {binary} binary"),
    );
    Ok(*decoder.stats())
}

fn decode_imu400(args: &Args, bytes: &[u8], out: &mut impl Write) -> anyhow::Result<DecodeStats> {
    let config = ImuConfig {
        mode: match args.imu_mode {
            ImuModeArg::Scaled => ImuMode::Scaled,
            ImuModeArg::Voltage => ImuMode::Voltage,
        },
        accel_range_g: args.accel_range_g,
        rate_range_dps: args.rate_range_dps,
        accel_sign: args.accel_sign,
    };
    config
        .validate()
        .context("--accel-range-g, --rate-range-dps, --accel-sign")?;
    const RAW: &str =
        "rate_x_raw,rate_y_raw,rate_z_raw,accel_x_raw,accel_y_raw,accel_z_raw,temp_raw,counter";
    if args.format == Format::Csv {
        match config.mode {
            ImuMode::Scaled => writeln!(
                out,
                "{RAW},rate_x_rps,rate_y_rps,rate_z_rps,accel_x_mps2,accel_y_mps2,accel_z_mps2,temperature_c"
            )?,
            ImuMode::Voltage => writeln!(
                out,
                "{RAW},gyro_x_v,gyro_y_v,gyro_z_v,accel_x_v,accel_y_v,accel_z_v,temp_v,temperature_c"
            )?,
        }
    }
    let mut counter = CounterTracker::new();
    let mut decoder = Imu400Decoder::new();
    drive(
        &mut decoder,
        bytes,
        args.show_errors,
        |p: ImuPacket| {
            counter.update(p.counter);
            let (r, a) = (p.rate_raw, p.accel_raw);
            let s = config.to_sample(&p);
            match (args.format, config.mode) {
                (Format::Csv, ImuMode::Scaled) => {
                    let (w, f) = (s.rate_rps, s.specific_force_mps2);
                    writeln!(
                        out,
                        "{},{},{},{},{},{},{},{},{},{},{},{},{},{},{}",
                        r[0],
                        r[1],
                        r[2],
                        a[0],
                        a[1],
                        a[2],
                        p.temp_raw,
                        p.counter,
                        w[0],
                        w[1],
                        w[2],
                        f[0],
                        f[1],
                        f[2],
                        s.temperature_c
                    )?
                }
                (Format::Csv, ImuMode::Voltage) => {
                    let v = config.to_voltages(&p);
                    writeln!(
                        out,
                        "{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{}",
                        r[0],
                        r[1],
                        r[2],
                        a[0],
                        a[1],
                        a[2],
                        p.temp_raw,
                        p.counter,
                        v.gyro_v[0],
                        v.gyro_v[1],
                        v.gyro_v[2],
                        v.accel_v[0],
                        v.accel_v[1],
                        v.accel_v[2],
                        v.temp_v,
                        s.temperature_c
                    )?
                }
                (Format::Jsonl, ImuMode::Scaled) => writeln!(
                    out,
                    "{}",
                    serde_json::json!({
                        "rate_x_raw": r[0], "rate_y_raw": r[1], "rate_z_raw": r[2],
                        "accel_x_raw": a[0], "accel_y_raw": a[1], "accel_z_raw": a[2],
                        "temp_raw": p.temp_raw, "counter": p.counter,
                        "rate_rps": s.rate_rps, "specific_force_mps2": s.specific_force_mps2,
                        "temperature_c": s.temperature_c,
                    })
                )?,
                (Format::Jsonl, ImuMode::Voltage) => {
                    let v = config.to_voltages(&p);
                    writeln!(
                        out,
                        "{}",
                        serde_json::json!({
                            "rate_x_raw": r[0], "rate_y_raw": r[1], "rate_z_raw": r[2],
                            "accel_x_raw": a[0], "accel_y_raw": a[1], "accel_z_raw": a[2],
                            "temp_raw": p.temp_raw, "counter": p.counter,
                            "gyro_v": v.gyro_v, "accel_v": v.accel_v, "temp_v": v.temp_v,
                            "temperature_c": s.temperature_c,
                        })
                    )?
                }
            }
            Ok(())
        },
        |d| d.finish().collect(),
    )?;
    let mut extra = format!(
        "; counter: {} repeated, {} missing, {} irregular",
        counter.repeated(),
        counter.missing(),
        counter.irregular()
    );
    if let Some(len) = decoder.alternate_packet_len() {
        extra.push_str(&format!(
            "; {len}-byte packets seen: not an IMU400 in scaled/voltage mode?"
        ));
    }
    summary("imu400", &args.file, decoder.stats(), &extra);
    Ok(*decoder.stats())
}

/// Ashtech Z-12: filled in by the Z-12 decoder's author.
/// Z-12: one row per fix (the epoch's sentences merged), summary with sentences by type.
fn decode_z12(args: &Args, bytes: &[u8], out: &mut impl Write) -> anyhow::Result<DecodeStats> {
    let counts = super::decode_z12::decode_to(
        bytes,
        args.format == Format::Jsonl,
        args.pdop_limit,
        out,
        args.show_errors,
    )?;
    let extra = super::decode_z12::summary_extra(&counts);
    summary("z12", &args.file, &counts.stats, &extra);
    Ok(counts.stats)
}
