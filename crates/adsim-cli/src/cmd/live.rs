//! `adsim live`: the logger that runs on the table. Opens the serial ports, finds out (or is
//! told) which device is on each, sets the devices up, and records everything to one run file
//! while it decodes, aligns and computes the attitude (raw and calibrated) at every epoch, with
//! a status line on stderr. Ctrl-C, SIGTERM and SIGHUP end the file cleanly.
//!
//! Threads: one reader per port ([`adsim_io::serial::PortWorker`]) feeding one channel; this
//! thread decodes, solves and writes, in arrival order. A port that fails is reopened by its
//! worker and set up again; the others go on.

use std::collections::BTreeMap;
use std::io::IsTerminal;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{RecvTimeoutError, channel};
use std::time::{Duration, Instant};

use adsim_io::calfile::CalFile;
use adsim_io::pipeline::{
    AttitudeOutput, AttitudeWeights, Pipeline, PipelineConfig, ReferenceSigma, SensorNoise,
};
use adsim_io::record::{Recorded, Recorder};
use adsim_io::run::{AttitudeKind, Device, LogLevel, RunWriter};
use adsim_io::serial::{
    PortEvent, PortOpener, PortOptions, PortWorker, SetupStep, SystemOpener, now_unix_ns,
};
use adsim_io::xbow::{Command as ImuCommand, setup_commands as imu_setup};
use anyhow::{Context, bail};

use crate::live::config::{LiveConfig, body_from_sensor};
use crate::live::detect::{DetectTiming, detect_all};
use crate::live::status::{Status, cpu_seconds, peak_rss_kib, percentile};

/// Arguments of `adsim live`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Ports whose device is to be detected (any path: /dev/ttyUSB0, /dev/ttyS1, /dev/pts/3).
    pub ports: Vec<String>,
    /// The HMR2300 magnetometer's port, PORT[:BAUD].
    #[arg(long, value_name = "PORT[:BAUD]")]
    pub mag: Option<String>,
    /// The IMU400's port, PORT[:BAUD].
    #[arg(long, value_name = "PORT[:BAUD]")]
    pub imu: Option<String>,
    /// The Z-12's port, PORT[:BAUD].
    #[arg(long, value_name = "PORT[:BAUD]")]
    pub gps: Option<String>,
    /// Send nothing to the devices (no set-up, no polls); needs --mag/--imu/--gps.
    #[arg(long)]
    pub listen_only: bool,
    /// The run file (default: adsim-live-YYYYmmddTHHMMSSZ.mcap).
    #[arg(short, long)]
    pub output: Option<PathBuf>,
    /// Calibration (cal.json) for the calibrated attitude.
    #[arg(long)]
    pub cal: Option<PathBuf>,
    /// Configuration file (TOML; see the docs of `adsim live`); options given here win.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Reference position while no fix with PDOP < limit: LAT,LON,HEIGHT (deg, deg, m).
    #[arg(long, value_parser = crate::runargs::parse_site, allow_hyphen_values = true)]
    pub site: Option<adsim_core::geomag::Geodetic>,
    /// Fixes with PDOP at or above this are not used (default 5).
    #[arg(long)]
    pub pdop_limit: Option<f64>,
    /// QUEST weight of the magnetometer (default 0.625).
    #[arg(long)]
    pub mag_weight: Option<f64>,
    /// QUEST weight of the accelerometer (default 0.375).
    #[arg(long)]
    pub accel_weight: Option<f64>,
    /// IMU poll rate, Hz (default 20).
    #[arg(long)]
    pub imu_poll_hz: Option<f64>,
    /// Stop after this many seconds.
    #[arg(long)]
    pub duration: Option<f64>,
    /// Seconds without data after which a device is reported silent.
    #[arg(long, default_value_t = 2.0)]
    pub silent_after: f64,
    /// Seconds to wait for every port to open at the start (a USB adapter still enumerating, a
    /// pty not yet created); a port not open by then is an error and no run is written.
    /// Later outages are waited out (the port is reopened), shown as DOWN.
    #[arg(long, default_value_t = 10.0)]
    pub open_timeout: f64,
    /// Listening window per baud rate during detection, seconds.
    #[arg(long, default_value_t = 1.3)]
    pub detect_listen: f64,
    /// At the end, print the processing latency (last byte read → attitude written: p50, p99,
    /// max), CPU time and peak memory.
    #[arg(long)]
    pub latency_report: bool,
    /// Also serve the run live to Foxglove over WebSocket at HOST:PORT (or PORT on
    /// 127.0.0.1), e.g. 127.0.0.1:8765; a slow or absent viewer never delays the recording.
    #[arg(long, value_name = "HOST:PORT")]
    pub foxglove: Option<String>,
}

fn split_port(spec: &str) -> anyhow::Result<(String, Option<u32>)> {
    if let Some((path, baud)) = spec.rsplit_once(':')
        && !baud.is_empty()
        && baud.bytes().all(|b| b.is_ascii_digit())
    {
        let b: u32 = baud
            .parse()
            .with_context(|| format!("`{spec}`: bad baud rate"))?;
        if b == 0 {
            bail!("`{spec}`: the baud rate must be positive");
        }
        return Ok((path.to_string(), Some(b)));
    }
    Ok((spec.to_string(), None))
}

fn default_output() -> PathBuf {
    let (y, mo, d, h, mi, s) = adsim_core::time::civil_from_unix_ns(now_unix_ns());
    PathBuf::from(format!(
        "adsim-live-{y:04}{mo:02}{d:02}T{h:02}{mi:02}{:02}Z.mcap",
        s.floor() as u32
    ))
}

struct Role {
    device: Device,
    path: String,
    baud: u32,
    how: String,
    /// Set-up commands are sent after each open (so the device's answers are expected).
    setup: bool,
}

/// After the set-up is sent, how long reads may still carry the device's answers to it: the
/// HMR2300 answers within a few ms; the rest covers a loaded host's read latency.
const SETUP_REPLY_WINDOW_NS: i64 = 200_000_000;

/// Per-device state of the main loop.
#[derive(Default)]
struct DeviceState {
    connected: bool,
    last_data: Option<Instant>,
    silent_since: Option<Instant>,
    disconnected_at: Option<Instant>,
}

/// Runs `adsim live`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let mut config = match &args.config {
        Some(p) => LiveConfig::load(p)?,
        None => LiveConfig::default(),
    };
    // Command line over file.
    let mut explicit: Vec<(Device, String, Option<u32>)> = Vec::new();
    for (device, spec) in [
        (Device::Mag, &args.mag),
        (Device::Imu, &args.imu),
        (Device::Gps, &args.gps),
    ] {
        let from_file = match device {
            Device::Mag => config.mag.port.clone(),
            Device::Imu => config.imu.port.clone(),
            Device::Gps => config.gps.port.clone(),
        };
        match (spec, from_file) {
            (Some(s), _) => {
                let (p, b) = split_port(s)?;
                explicit.push((device, p, b));
            }
            (None, Some(p)) => explicit.push((device, p, None)),
            (None, None) => {}
        }
    }
    for (device, _, baud) in &explicit {
        if let Some(b) = baud {
            match device {
                Device::Mag => config.mag.baud = *b,
                Device::Imu => config.imu.baud = *b,
                Device::Gps => config.gps.baud = *b,
            }
        }
    }
    if let Some(v) = args.pdop_limit {
        config.gps.pdop_limit = v;
    }
    if let Some(v) = args.mag_weight {
        config.attitude.mag_weight = v;
    }
    if let Some(v) = args.accel_weight {
        config.attitude.accel_weight = v;
    }
    if let Some(v) = args.imu_poll_hz {
        config.imu.poll_hz = v;
    }
    if let Some(s) = args.site {
        config.site = Some(crate::live::config::SiteSection {
            lat_deg: s.lat_deg,
            lon_deg: s.lon_deg,
            height_m: s.height_m,
        });
    }
    if let Some(o) = &args.output {
        config.output = Some(o.clone());
    }
    if let Some(c) = &args.cal {
        config.cal = Some(c.clone());
    }
    config.check().context("configuration")?;
    if let Some(d) = args.duration
        && !(d.is_finite() && d > 0.0)
    {
        bail!("--duration must be a positive number of seconds, got {d}");
    }
    if !(args.silent_after.is_finite() && args.silent_after > 0.0) {
        bail!("--silent-after must be a positive number of seconds");
    }
    if !(args.open_timeout.is_finite() && args.open_timeout > 0.0) {
        bail!("--open-timeout must be a positive number of seconds");
    }
    if args.listen_only && !args.ports.is_empty() {
        bail!(
            "--listen-only sends nothing, so it cannot probe: give each port's role with --mag/--imu/--gps instead of {:?}",
            args.ports
        );
    }
    if explicit.is_empty() && args.ports.is_empty() {
        bail!("no ports: give PORT... to detect, or --mag/--imu/--gps PORT[:BAUD]");
    }
    let mut seen = std::collections::BTreeSet::new();
    for p in explicit.iter().map(|e| &e.1).chain(args.ports.iter()) {
        if !seen.insert(p.clone()) {
            bail!("port {p} given twice");
        }
    }
    // --- foxglove hook (issue 13 item 3): listen before any port or file is opened, so a busy
    // address fails the command cleanly; at the merge it moves onto the live session's tap.
    let foxglove = (args.foxglove.as_deref())
        .map(crate::cmd::foxglove::LiveServer::bind)
        .transpose()?;
    // --- end of the foxglove hook.
    let cal = match &config.cal {
        Some(p) => {
            Some(CalFile::load(p).with_context(|| format!("reading calibration {}", p.display()))?)
        }
        None => None,
    };

    let opener: Arc<dyn PortOpener> = Arc::new(SystemOpener);
    let mut roles: Vec<Role> = explicit
        .iter()
        .map(|(device, path, _)| Role {
            device: *device,
            path: path.clone(),
            baud: match device {
                Device::Mag => config.mag.baud,
                Device::Imu => config.imu.baud,
                Device::Gps => config.gps.baud,
            },
            how: "given".into(),
            setup: false,
        })
        .collect();
    let mut early_log: Vec<(LogLevel, String)> = Vec::new();
    if !args.ports.is_empty() {
        if !(args.detect_listen.is_finite() && args.detect_listen > 0.0) {
            bail!("--detect-listen must be a positive number of seconds");
        }
        eprintln!("detecting the devices on {}", args.ports.join(", "));
        let timing = DetectTiming {
            listen: Duration::from_secs_f64(args.detect_listen),
            ..DetectTiming::default()
        };
        for f in detect_all(opener.as_ref(), &args.ports, timing) {
            match f.detection {
                Some(d) => {
                    if let Some(r) = roles.iter().find(|r| r.device == d.device) {
                        let msg = format!(
                            "{}: also a {} ({}), already on {}: port not used",
                            f.path,
                            long_name(d.device),
                            d.how,
                            r.path
                        );
                        eprintln!("detect: {msg}");
                        early_log.push((LogLevel::Warning, msg));
                        continue;
                    }
                    let msg = format!("{}: {} ({})", f.path, long_name(d.device), d.how);
                    eprintln!("detect: {msg}");
                    early_log.push((LogLevel::Info, msg));
                    roles.push(Role {
                        device: d.device,
                        path: f.path,
                        baud: d.baud,
                        how: d.how,
                        setup: false,
                    });
                }
                None => {
                    let msg = format!("{}: no known device ({})", f.path, f.notes.join("; "));
                    eprintln!("detect: {msg}");
                    early_log.push((LogLevel::Warning, msg));
                }
            }
        }
    }
    if roles.is_empty() {
        bail!("no device found on {}", args.ports.join(", "));
    }
    roles.sort_by_key(|r| r.device.index());

    // The pipeline.
    let pipeline_config = PipelineConfig {
        align: adsim_io::align::AlignConfig {
            site: config.site(),
            pdop_limit: config.gps.pdop_limit,
            ..adsim_io::align::AlignConfig::default()
        },
        weights: AttitudeWeights {
            mag: config.attitude.mag_weight,
            accel: config.attitude.accel_weight,
        },
        noise: SensorNoise {
            mag_nt: config.attitude.mag_noise_nt,
            accel_mps2: config.attitude.accel_noise_mps2,
            accel_dynamic_mps2: config.attitude.accel_dynamic_mps2,
        },
        reference_sigma: ReferenceSigma {
            mag_nt: config.attitude.reference_sigma_nt,
            ..ReferenceSigma::default()
        },
        calibration: cal.clone(),
        mag_body_from_sensor: body_from_sensor(config.mag.alignment_deg),
        accel_body_from_sensor: body_from_sensor(config.imu.alignment_deg),
    };
    let mut pipeline = Pipeline::new(pipeline_config).context("attitude pipeline configuration")?;

    // The ports.
    let (events_tx, events) = channel::<PortEvent>();
    let mag_config = config.mag_config()?;
    let mut workers = Vec::new();
    let mut port_device = Vec::new();
    for (i, r) in roles.iter_mut().enumerate() {
        let mut options = PortOptions {
            baud: r.baud,
            ..PortOptions::default()
        };
        if !args.listen_only {
            match r.device {
                Device::Mag => {
                    if r.baud != mag_config.baud {
                        // Found at another baud: switch the unit, then the port.
                        for c in mag_config
                            .baud_commands()
                            .map_err(|e| anyhow::anyhow!("[mag]: {e}"))?
                            .as_slice()
                        {
                            options.setup.push(SetupStep::Send(
                                c.encode()
                                    .map_err(|e| anyhow::anyhow!("[mag]: {e}"))?
                                    .as_bytes()
                                    .to_vec(),
                            ));
                        }
                        options.setup.push(SetupStep::SetBaud(mag_config.baud));
                    }
                    for c in mag_config
                        .setup_commands()
                        .map_err(|e| anyhow::anyhow!("[mag]: {e}"))?
                        .as_slice()
                    {
                        options.setup.push(SetupStep::Send(
                            c.encode()
                                .map_err(|e| anyhow::anyhow!("[mag]: {e}"))?
                                .as_bytes()
                                .to_vec(),
                        ));
                    }
                }
                Device::Imu => {
                    for c in imu_setup(config.imu_config().mode, true) {
                        options.setup.push(SetupStep::Send(vec![c.byte()]));
                    }
                    options.poll = Some((
                        vec![ImuCommand::GetPacket.byte()],
                        Duration::from_secs_f64(1.0 / config.imu.poll_hz),
                    ));
                }
                Device::Gps => {
                    let lines = adsim_io::z12::command::default_setup(config.gps.receiver_port)
                        .map_err(|e| anyhow::anyhow!("[gps]: {e}"))?;
                    options.setup = lines
                        .into_iter()
                        .map(|l| SetupStep::Send(l.into_bytes()))
                        .collect();
                }
            }
        }
        r.setup = !options.setup.is_empty();
        let w = PortWorker::spawn(i, &r.path, Arc::clone(&opener), options, events_tx.clone())
            .with_context(|| format!("port {}", r.path))?;
        eprintln!("{}: {} at {} baud", long_name(r.device), r.path, r.baud);
        workers.push(w);
        port_device.push(r.device);
    }
    drop(events_tx);

    let stop = Arc::new(AtomicBool::new(false));
    crate::live::signals::install(Arc::clone(&stop)).context("installing the signal handler")?;

    // Every port open before the run file exists: a port that never opens is an error, not an
    // empty run. What arrives meanwhile waits in `pending`.
    let mut pending: Vec<PortEvent> = Vec::new();
    let mut opened = vec![false; roles.len()];
    let mut open_error: Vec<Option<String>> = vec![None; roles.len()];
    let open_deadline = Instant::now() + Duration::from_secs_f64(args.open_timeout);
    while opened.iter().any(|o| !o) {
        let not_open = || {
            roles
                .iter()
                .zip(&opened)
                .zip(&open_error)
                .filter(|((_, o), _)| !**o)
                .map(|((r, _), e)| {
                    let why = e
                        .as_deref()
                        .unwrap_or("no answer from the operating system");
                    format!("{} on {} ({why})", long_name(r.device), r.path)
                })
                .collect::<Vec<_>>()
                .join(", ")
        };
        if stop.load(Ordering::SeqCst) {
            bail!(
                "stopped while waiting for {} to open: no run written",
                not_open()
            );
        }
        let now = Instant::now();
        if now >= open_deadline {
            bail!(
                "not opened within --open-timeout {} s: {}; no run written",
                args.open_timeout,
                not_open()
            );
        }
        match events.recv_timeout((open_deadline - now).min(Duration::from_millis(50))) {
            Ok(PortEvent::OpenFailed { port, error, .. }) => {
                if let Some(r) = roles.get(port) {
                    let msg = format!(
                        "{} on {}: cannot open: {error} (retrying for up to {} s)",
                        long_name(r.device),
                        r.path,
                        args.open_timeout
                    );
                    eprintln!("{msg}");
                    early_log.push((LogLevel::Error, msg));
                }
                if let Some(e) = open_error.get_mut(port) {
                    *e = Some(error);
                }
            }
            Ok(e) => {
                if let PortEvent::Opened { port, .. } = &e
                    && let Some(o) = opened.get_mut(*port)
                {
                    *o = true;
                }
                pending.push(e);
            }
            Err(RecvTimeoutError::Timeout) => {}
            Err(RecvTimeoutError::Disconnected) => break,
        }
    }

    // The run file.
    let output = config.output.clone().unwrap_or_else(default_output);
    let mut writer =
        RunWriter::create(&output).with_context(|| format!("creating {}", output.display()))?;
    // A full disk or a pulled USB stick stops the recording, not the attitude.
    writer.keep_going_on_storage_failure();
    let mut storage_failure_reported = false;
    let mut rec = Recorder::new(writer, config.imu_config(), config.gps.pdop_limit);
    if let Some(f) = &foxglove {
        f.tap(rec.writer()); // foxglove hook: every message written is offered to the viewers
    }
    let t0 = now_unix_ns();
    let mut meta = BTreeMap::new();
    meta.insert("source".to_string(), "adsim live".to_string());
    meta.insert("version".to_string(), env!("CARGO_PKG_VERSION").to_string());
    for r in &roles {
        meta.insert(
            format!("{}_port", r.device.name()),
            format!("{} at {} baud ({})", r.path, r.baud, r.how),
        );
    }
    meta.insert("listen_only".to_string(), args.listen_only.to_string());
    rec.put_metadata("run", &meta).context("writing metadata")?;
    let config_json = serde_json::to_value(&config).context("configuration as JSON")?;
    rec.writer()
        .attach_json("config.json", t0, &config_json)
        .context("attaching config.json")?;
    if let Some(c) = &cal {
        let v = serde_json::to_value(c).context("calibration as JSON")?;
        rec.writer()
            .attach_json("cal.json", t0, &v)
            .context("attaching cal.json")?;
    }
    for (level, msg) in &early_log {
        rec.writer()
            .write_log(t0, *level, "adsim.live.detect", msg)?;
    }
    eprintln!("recording to {}", output.display());

    let tty = std::io::stderr().is_terminal();
    let mut status = Status::new(tty, &roles.iter().map(|r| r.device).collect::<Vec<_>>());
    let mut states: [DeviceState; 3] = Default::default();
    let mut latencies_us: Vec<f32> = Vec::new();
    let started = Instant::now();
    let cpu0 = cpu_seconds();
    let silent_after = Duration::from_secs_f64(args.silent_after);
    let mut attitudes = [0u64; 2];
    let mut stop_reason = "signal";
    let mut closed = 0usize;
    for e in pending {
        handle_event(
            e,
            &port_device,
            &roles,
            &mut rec,
            &mut pipeline,
            &mut states,
            &mut status,
            &mut latencies_us,
            args.latency_report,
            &mut attitudes,
        )?;
    }

    loop {
        if stop.load(Ordering::SeqCst) {
            break;
        }
        if let Some(d) = args.duration
            && started.elapsed().as_secs_f64() >= d
        {
            stop_reason = "--duration reached";
            break;
        }
        match events.recv_timeout(Duration::from_millis(50)) {
            Ok(first) => {
                // The first event, then what is queued behind it, before the housekeeping.
                for e in std::iter::once(first).chain(events.try_iter()) {
                    if matches!(e, PortEvent::Closed { .. }) {
                        closed += 1;
                    }
                    handle_event(
                        e,
                        &port_device,
                        &roles,
                        &mut rec,
                        &mut pipeline,
                        &mut states,
                        &mut status,
                        &mut latencies_us,
                        args.latency_report,
                        &mut attitudes,
                    )?;
                }
            }
            Err(RecvTimeoutError::Timeout) => {}
            Err(RecvTimeoutError::Disconnected) => {
                stop_reason = "all ports closed";
                break;
            }
        }
        if closed >= workers.len() {
            stop_reason = "all ports closed";
            break;
        }
        // Silence.
        let now = Instant::now();
        for r in &roles {
            let s = &mut states[r.device.index()];
            if s.connected && s.silent_since.is_none() {
                let since = s.last_data.unwrap_or(started);
                if now.duration_since(since) >= silent_after {
                    s.silent_since = Some(since);
                    let msg = format!(
                        "{} on {}: silent for {:.1} s",
                        long_name(r.device),
                        r.path,
                        now.duration_since(since).as_secs_f64()
                    );
                    event_log(&mut rec, &mut status, LogLevel::Warning, &msg)?;
                }
            }
        }
        if let Some(step_ns) = adsim_io::serial::take_clock_step() {
            let msg = format!(
                "host clock stepped {} by {:.3} s; the run's stamps stay on the monotonic clock",
                if step_ns > 0 { "forwards" } else { "backwards" },
                step_ns.unsigned_abs() as f64 / 1e9
            );
            event_log(&mut rec, &mut status, LogLevel::Warning, &msg)?;
        }
        rec.writer().poll_flush().context("flushing the run file")?;
        if !storage_failure_reported && let Some((reason, _)) = rec.writer().storage_failure() {
            storage_failure_reported = true;
            status.clear();
            eprintln!(
                "recording stopped: {reason}; attitude goes on (the file reads back up to here; `adsim recover` makes it whole)"
            );
        }
        status.tick(rec.stats(), &pipeline);
    }

    // Orderly end: stop the readers (each reads what is pending), record the rest.
    status.clear();
    eprintln!("stopping ({stop_reason})");
    drop(workers);
    while let Ok(e) = events.try_recv() {
        handle_event(
            e,
            &port_device,
            &roles,
            &mut rec,
            &mut pipeline,
            &mut states,
            &mut status,
            &mut latencies_us,
            args.latency_report,
            &mut attitudes,
        )?;
    }
    let t_end = now_unix_ns();
    rec.writer().write_log(
        t_end,
        LogLevel::Info,
        "adsim.live",
        &format!("run ended: {stop_reason}"),
    )?;
    let stats = rec.stats().clone();
    // The summary is printed even when the file could not be finished; the error comes after it.
    let finished = rec
        .finish()
        .with_context(|| format!("finishing {}", output.display()));

    let wall = started.elapsed().as_secs_f64();
    println!("run        {}", output.display());
    println!("duration   {wall:.1} s");
    for r in &roles {
        let i = r.device.index();
        println!(
            "{:<10} {} bytes in {} reads, {} decoded, {} decode errors ({})",
            r.device.name(),
            stats.raw_bytes[i],
            stats.raw_messages[i],
            stats.decoded[i],
            stats.decode_errors[i],
            r.path
        );
    }
    println!(
        "attitude   {} uncalibrated, {} calibrated",
        attitudes[0], attitudes[1]
    );
    if let Some(f) = &foxglove {
        println!("foxglove   {}", f.summary()); // foxglove hook
    }
    if args.latency_report {
        let cpu = cpu_seconds().zip(cpu0).map(|(a, b)| a - b);
        let mut v = latencies_us;
        v.sort_by(f32::total_cmp);
        println!(
            "latency    {} epochs: p50 {:.0} µs, p99 {:.0} µs, max {:.0} µs (last byte read → attitude written)",
            v.len(),
            percentile(&v, 0.5),
            percentile(&v, 0.99),
            v.last().copied().unwrap_or(0.0)
        );
        if let Some(c) = cpu {
            println!(
                "cpu        {c:.2} s in {wall:.1} s = {:.2} % of one core",
                100.0 * c / wall.max(1e-9)
            );
        }
        if let Some(kib) = peak_rss_kib() {
            println!("memory     peak RSS {kib} KiB");
        }
    }
    finished.map(|_| ())
}

fn long_name(d: Device) -> &'static str {
    match d {
        Device::Mag => "HMR2300 magnetometer",
        Device::Imu => "IMU400 IMU",
        Device::Gps => "Z-12 GPS",
    }
}

fn event_log(
    rec: &mut Recorder,
    status: &mut Status,
    level: LogLevel,
    msg: &str,
) -> anyhow::Result<()> {
    status.clear();
    eprintln!("{msg}");
    rec.writer()
        .write_log(now_unix_ns(), level, "adsim.live", msg)
        .context("writing /log")?;
    Ok(())
}

#[allow(clippy::too_many_arguments)]
fn handle_event(
    e: PortEvent,
    port_device: &[Device],
    roles: &[Role],
    rec: &mut Recorder,
    pipeline: &mut Pipeline,
    states: &mut [DeviceState; 3],
    status: &mut Status,
    latencies_us: &mut Vec<f32>,
    keep_latency: bool,
    attitudes: &mut [u64; 2],
) -> anyhow::Result<()> {
    let e_port = e.port();
    let Some(&device) = port_device.get(e_port) else {
        return Ok(());
    };
    let path = roles.get(e.port()).map(|r| r.path.as_str()).unwrap_or("?");
    let state = &mut states[device.index()];
    match e {
        PortEvent::Data { t_ns, bytes, .. } => {
            state.last_data = Some(Instant::now());
            if let Some(since) = state.silent_since.take() {
                let msg = format!(
                    "{} on {path}: data again after {:.1} s",
                    long_name(device),
                    since.elapsed().as_secs_f64()
                );
                event_log(rec, status, LogLevel::Info, &msg)?;
            }
            let decoded: Vec<Recorded> = rec
                .rx(device, t_ns, &bytes)
                .context("writing the run file")?
                .to_vec();
            let mut outputs: Vec<AttitudeOutput> = Vec::new();
            for d in decoded {
                match d {
                    Recorded::Mag { t_ns, msg } => {
                        outputs.extend(pipeline.push_mag(t_ns, msg.field_nt))
                    }
                    Recorded::Imu { t_ns, msg } => outputs.extend(pipeline.push_imu(
                        t_ns,
                        msg.specific_force_mps2,
                        msg.rate_rps,
                    )),
                    Recorded::Fix { t_ns, fix } => {
                        status.fix(&fix);
                        pipeline.push_fix(t_ns, &fix);
                    }
                }
                while let Some(o) = pipeline.pop_output() {
                    outputs.push(o);
                }
            }
            for o in &outputs {
                if let Ok(est) = &o.uncalibrated {
                    rec.writer().write_attitude(
                        AttitudeKind::Uncalibrated,
                        o.epoch.t_ns,
                        &est.to_message(&o.epoch.flags),
                    )?;
                    attitudes[0] += 1;
                }
                if let Some(Ok(est)) = &o.calibrated {
                    rec.writer().write_attitude(
                        AttitudeKind::Calibrated,
                        o.epoch.t_ns,
                        &est.to_message(&o.epoch.flags),
                    )?;
                    attitudes[1] += 1;
                }
                status.attitude(o);
            }
            if keep_latency && !outputs.is_empty() {
                let us = (now_unix_ns() - t_ns) as f64 / 1e3;
                latencies_us.extend(std::iter::repeat_n(us as f32, outputs.len()));
            }
        }
        PortEvent::Sent { t_ns, bytes, .. } => rec
            .tx(device, t_ns, &bytes)
            .context("writing the run file")?,
        PortEvent::Opened { reopen, .. } => {
            state.connected = true;
            state.last_data = Some(Instant::now());
            status.connected(device);
            rec.port_opened(device);
            if roles.get(e_port).is_some_and(|r| r.setup) {
                rec.expect_setup_replies(device, Some(i64::MAX));
            }
            if reopen {
                let gap = state
                    .disconnected_at
                    .take()
                    .map(|t| t.elapsed().as_secs_f64())
                    .unwrap_or(0.0);
                let msg = format!("{} on {path}: reopened after {gap:.1} s", long_name(device));
                event_log(rec, status, LogLevel::Info, &msg)?;
            } else {
                let msg = format!("{} on {path}: opened", long_name(device));
                rec.writer()
                    .write_log(now_unix_ns(), LogLevel::Info, "adsim.live", &msg)?;
            }
        }
        PortEvent::OpenFailed { error, .. } => {
            status.disconnected(device);
            let msg = format!(
                "{} on {path}: cannot open: {error} (retrying)",
                long_name(device)
            );
            event_log(rec, status, LogLevel::Error, &msg)?;
        }
        PortEvent::Disconnected { error, .. } => {
            state.connected = false;
            state.silent_since = None;
            state.disconnected_at = Some(Instant::now());
            status.disconnected(device);
            let msg = format!(
                "{} on {path}: disconnected: {error} (reopening)",
                long_name(device)
            );
            event_log(rec, status, LogLevel::Error, &msg)?;
        }
        PortEvent::Discarded { bytes, .. } => {
            let msg = format!(
                "{} on {path}: {bytes} bytes received before the port was opened discarded (stale)",
                long_name(device)
            );
            event_log(rec, status, LogLevel::Info, &msg)?;
        }
        PortEvent::BaudFailed { baud, error, .. } => {
            let msg = format!(
                "{} on {path}: cannot switch the port to {baud} baud: {error}",
                long_name(device)
            );
            event_log(rec, status, LogLevel::Error, &msg)?;
        }
        PortEvent::SetupDone { t_ns, .. } => {
            rec.expect_setup_replies(device, Some(t_ns.saturating_add(SETUP_REPLY_WINDOW_NS)));
            let msg = format!("{} on {path}: set-up sent", long_name(device));
            rec.writer()
                .write_log(now_unix_ns(), LogLevel::Info, "adsim.live", &msg)?;
        }
        PortEvent::Closed { .. } => {}
    }
    Ok(())
}
