//! `adsim live` end to end on pseudo-terminals: `adsim emulate` plays three devices (the
//! project's encoders, paced at the baud rates, answering set-up and polls), `adsim live`
//! logs them, and the run file is checked against what the emulator wrote, against
//! `adsim attitude` on the same file, and after faults and signals. Serialised: each test runs
//! two processes with several threads on a 2-core machine, and TTYPort::pair is not thread-safe.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::Mutex;
use std::time::{Duration, Instant};

use adsim_io::engine::filtered::FilteredAttitude;
use adsim_io::engine::session::{LiveSession, PortRole, SessionConfig, SessionEvent};
use adsim_io::run::{AttitudeKind, Device, RunMessage, RunReader, frame};
use adsim_io::serial::SystemOpener;
use serialport::SerialPort;

use crate::util::{Adsim, test_dir};

pub(crate) static SERIAL: Mutex<()> = Mutex::new(());

/// Attitude rate: the IMU is polled at 20 Hz; a loaded 2-core CI machine may drop a few polls.
const RATE_TOLERANCE: f64 = 0.15;
/// `adsim attitude -o x.csv` prints angles with 5 decimals.
const CSV_ANGLE_TOLERANCE_DEG: f64 = 2e-5;

pub(crate) struct Proc {
    pub(crate) child: Child,
    pub(crate) name: &'static str,
}

impl Proc {
    pub(crate) fn signal(&self, sig: &str) {
        let ok = Command::new("kill")
            .arg(format!("-{sig}"))
            .arg(self.child.id().to_string())
            .status()
            .unwrap();
        assert!(ok.success(), "kill -{sig} {}", self.name);
    }

    pub(crate) fn wait(mut self, limit: Duration) -> (std::process::ExitStatus, String, String) {
        let end = Instant::now() + limit;
        loop {
            if let Some(st) = self.child.try_wait().unwrap() {
                let mut out = String::new();
                let mut err = String::new();
                use std::io::Read;
                if let Some(mut o) = self.child.stdout.take() {
                    o.read_to_string(&mut out).unwrap();
                }
                if let Some(mut e) = self.child.stderr.take() {
                    e.read_to_string(&mut err).unwrap();
                }
                return (st, out, err);
            }
            if Instant::now() > end {
                let _ = self.child.kill();
                panic!("{} did not end within {limit:?}", self.name);
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn adsim_bin() -> &'static str {
    env!("CARGO_BIN_EXE_adsim")
}

/// Starts `adsim emulate` with links and recording in `dir`; returns when the ports exist.
pub(crate) fn emulate(dir: &Path, extra: &[&str]) -> Proc {
    let mut cmd = Command::new(adsim_bin());
    cmd.args(["emulate", "--scenario", "table", "--seed", "3", "--link"])
        .arg(dir.join("ports"))
        .arg("--record")
        .arg(dir.join("rec"))
        .args(extra)
        .stdout(Stdio::piped())
        .stderr(Stdio::null());
    let mut child = cmd.spawn().unwrap();
    let stdout = child.stdout.take().unwrap();
    let mut lines = BufReader::new(stdout).lines();
    let want = extra
        .iter()
        .position(|a| *a == "--only")
        .and_then(|i| extra.get(i + 1))
        .map_or(3, |l| l.split(',').count());
    let mut seen = 0;
    while seen < want {
        match lines.next() {
            Some(Ok(l)) if l.split_whitespace().count() >= 2 => seen += 1,
            Some(Ok(_)) => {}
            _ => break,
        }
    }
    // Keep draining stdout (re-announcements after --unplug) so the emulator never blocks.
    std::thread::spawn(move || for _ in lines {});
    Proc {
        child,
        name: "adsim emulate",
    }
}

pub(crate) fn live(dir: &Path, args: &[&str]) -> Proc {
    let child = Command::new(adsim_bin())
        .arg("live")
        .args(args)
        .current_dir(dir)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    Proc {
        child,
        name: "adsim live",
    }
}

fn port(dir: &Path, d: &str) -> String {
    dir.join("ports").join(d).to_string_lossy().into_owned()
}

pub(crate) fn roles(dir: &Path) -> Vec<String> {
    vec![
        "--mag".into(),
        port(dir, "mag"),
        "--imu".into(),
        port(dir, "imu"),
        "--gps".into(),
        port(dir, "gps"),
    ]
}

/// A calibration of the emulated world (seed 3): simulate a table run, calibrate it.
fn calibration(dir: &Path) -> PathBuf {
    let sim = dir.join("sim.mcap");
    let cal = dir.join("cal.json");
    Adsim::new([
        "simulate",
        "--scenario",
        "table",
        "--seed",
        "3",
        "--duration",
        "120",
        "-o",
        sim.to_str().unwrap(),
    ])
    .ok();
    Adsim::new([
        "calibrate",
        sim.to_str().unwrap(),
        "-o",
        cal.to_str().unwrap(),
    ])
    .ok();
    cal
}

#[derive(Default)]
pub(crate) struct Run {
    pub(crate) raw: [Vec<u8>; 3],
    pub(crate) tx: [Vec<u8>; 3],
    pub(crate) raw_times: [Vec<i64>; 3],
    pub(crate) imu_times: Vec<i64>,
    pub(crate) attitude: Vec<(AttitudeKind, i64, [f64; 3])>,
    pub(crate) logs: Vec<String>,
    /// Log times of the ned → body transforms of `/tf`.
    pub(crate) body_tf_times: Vec<i64>,
    pub(crate) truncated: Option<String>,
    pub(crate) last_ns: i64,
}

fn di(d: Device) -> usize {
    d.index()
}

pub(crate) fn read_run(path: &Path) -> Run {
    let mut run = Run::default();
    let mut reader = RunReader::open(path).unwrap();
    for m in reader.by_ref() {
        let Ok(m) = m else { break };
        run.last_ns = run.last_ns.max(m.log_time_ns());
        match m {
            RunMessage::Raw {
                device,
                log_time_ns,
                bytes,
            } => {
                run.raw[di(device)].extend_from_slice(&bytes);
                run.raw_times[di(device)].push(log_time_ns);
            }
            RunMessage::Tx { device, bytes, .. } => run.tx[di(device)].extend_from_slice(&bytes),
            RunMessage::Imu { log_time_ns, .. } => run.imu_times.push(log_time_ns),
            RunMessage::Attitude {
                kind,
                log_time_ns,
                msg,
            } => run.attitude.push((
                kind,
                log_time_ns,
                [msg.roll_deg, msg.pitch_deg, msg.heading_deg],
            )),
            RunMessage::Log { message, .. } => run.logs.push(message),
            RunMessage::Transform {
                log_time_ns,
                transform,
            } if transform.child_frame_id == frame::BODY => run.body_tf_times.push(log_time_ns),
            _ => {}
        }
    }
    run.truncated = reader.truncated();
    run
}

const LONG_NAMES: [&str; 3] = ["HMR2300 magnetometer", "IMU400 IMU", "Z-12 GPS"];

/// Bytes the logger discarded as stale at the opens of a device's port (from /log).
fn discarded(run: &Run, long_name: &str) -> u64 {
    run.logs
        .iter()
        .filter(|l| l.starts_with(long_name) && l.ends_with("discarded (stale)"))
        .map(|l| {
            let n = l.split(": ").nth(1).unwrap().split(' ').next().unwrap();
            n.parse::<u64>().unwrap_or_else(|_| panic!("{l}"))
        })
        .sum()
}

fn read(dir: &Path, name: &str) -> Vec<u8> {
    std::fs::read(dir.join("rec").join(name)).unwrap_or_default()
}

#[test]
fn three_emulated_devices_are_logged_byte_for_byte_with_attitude_matching_the_offline_pipeline() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = test_dir("live_three_devices");
    let cal = calibration(&dir);
    let emu = emulate(&dir, &["--speed", "2", "--linger", "5"]);
    let mut args = roles(&dir);
    args.extend([
        "--cal".into(),
        cal.to_string_lossy().into_owned(),
        "-o".into(),
        "run.mcap".into(),
    ]);
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let logger = live(&dir, &args);
    std::thread::sleep(Duration::from_secs(6));
    // The devices fall silent (ports stay open), the logger reads the rest, then stops.
    emu.signal("INT");
    std::thread::sleep(Duration::from_millis(800));
    logger.signal("INT");
    let (st, out, err) = logger.wait(Duration::from_secs(10));
    assert!(st.success(), "live failed: {st}\n{out}\n{err}");
    drop(emu);
    let run = read_run(&dir.join("run.mcap"));
    assert_eq!(run.truncated, None, "SIGINT must leave a complete file");

    // Every byte the devices sent after the port opened is in the raw channels, in order;
    // what they sent before (the Z-12 streams from power-up; the HMR2300 and IMU400 are
    // silent until set up) was counted and discarded as stale; every command the devices
    // received was logged as sent.
    for (i, d) in ["mag", "imu", "gps"].iter().enumerate() {
        let sent = read(&dir, &format!("{d}.out"));
        assert!(!sent.is_empty(), "{d}: the emulator sent nothing\n{err}");
        let stale = discarded(&run, LONG_NAMES[i]);
        if *d != "gps" {
            assert_eq!(stale, 0, "{d} is silent before its set-up");
        }
        assert_eq!(
            run.raw[i].len() as u64 + stale,
            sent.len() as u64,
            "{d}: raw bytes in the file + discarded at the open vs written to the port"
        );
        assert!(
            sent.ends_with(&run.raw[i]),
            "{d}: raw bytes differ from what was written to the port"
        );
        let received = read(&dir, &format!("{d}.in"));
        assert!(
            run.tx[i].starts_with(&received),
            "{d}: /tx must hold what the device received, in order"
        );
        assert!(
            !received.is_empty(),
            "{d}: nothing sent to the device (set-up)"
        );
    }
    // The set-up sequences went out: HMR2300 continuous, IMU400 scaled, Z-12 NMEA on.
    let tx = |i: usize| String::from_utf8_lossy(&run.tx[i]).into_owned();
    assert!(
        tx(0).contains("*00C\r") && tx(0).contains("*00R=50\r"),
        "{}",
        tx(0)
    );
    assert!(tx(1).starts_with("GRcP"), "{}", tx(1));
    assert!(tx(2).contains("$PASHS,NME,GGA,A,ON"), "{}", tx(2));
    // The devices' answers to the set-up ("OK", the IMU400's "H") are not decode errors.
    for d in ["mag", "imu", "gps"] {
        let line = out
            .lines()
            .find(|l| l.starts_with(d))
            .unwrap_or_else(|| panic!("{out}"));
        assert!(
            line.contains(" 0 decode errors"),
            "{line}\n{}",
            run.logs.join("\n")
        );
    }
    assert!(
        run.logs
            .iter()
            .any(|l| l.contains("answer to a set-up command, not a decode error")),
        "{}",
        run.logs.join("\n")
    );

    // Attitude at the IMU poll rate.
    let unc: Vec<i64> = run
        .attitude
        .iter()
        .filter(|a| a.0 == AttitudeKind::Uncalibrated)
        .map(|a| a.1)
        .collect();
    assert!(unc.len() > 50, "{} attitudes\n{err}", unc.len());
    let span_s = (unc[unc.len() - 1] - unc[0]) as f64 / 1e9;
    let rate = (unc.len() - 1) as f64 / span_s;
    assert!(
        (rate - 20.0).abs() < 20.0 * RATE_TOLERANCE,
        "attitude at {rate:.2} Hz, expected 20"
    );

    // The calibrated attitude is what `adsim attitude` computes from the same file.
    let csv = dir.join("att.csv");
    Adsim::new([
        "attitude",
        dir.join("run.mcap").to_str().unwrap(),
        "--cal",
        cal.to_str().unwrap(),
        "-o",
        csv.to_str().unwrap(),
    ])
    .ok();
    let text = std::fs::read_to_string(&csv).unwrap();
    // Epochs by time, in file order: two IMU packets read in one read share their host
    // receive time, so one time can hold two epochs (more often on a loaded machine).
    let mut offline: std::collections::BTreeMap<i64, Vec<[f64; 3]>> = Default::default();
    let mut offline_rows = 0;
    for line in text.lines().skip(1) {
        let c: Vec<&str> = line.split(',').collect();
        if let (Ok(t), Ok(r), Ok(p), Ok(h)) = (
            c[0].parse::<i64>(),
            c[8].parse::<f64>(),
            c[9].parse::<f64>(),
            c[10].parse::<f64>(),
        ) {
            offline.entry(t).or_default().push([r, p, h]);
            offline_rows += 1;
        }
    }
    let cal_live: Vec<_> = run
        .attitude
        .iter()
        .filter(|a| a.0 == AttitudeKind::Calibrated)
        .collect();
    assert!(cal_live.len() > 50);
    let mut matched = 0;
    let mut seen: std::collections::BTreeMap<i64, usize> = Default::default();
    for (_, t, e) in &cal_live {
        let nth = seen.entry(*t).or_default();
        let o = offline
            .get(t)
            .and_then(|rows| rows.get(*nth))
            .unwrap_or_else(|| {
                panic!("epoch {t} (#{nth} at that time) of the live run is missing offline")
            });
        *nth += 1;
        for k in 0..3 {
            let mut d = (e[k] - o[k]).abs();
            if k == 2 {
                d = d.min(360.0 - d);
            }
            assert!(
                d < CSV_ANGLE_TOLERANCE_DEG,
                "epoch {t}: live {e:?} vs offline {o:?}"
            );
        }
        matched += 1;
    }
    assert_eq!(
        matched, offline_rows,
        "offline has epochs the live run did not write"
    );

    // The live filter is the offline one: engine::filtered over the epochs the offline
    // pipeline computes from the same file gives every /attitude/filtered message, exactly.
    let calfile = adsim_io::calfile::CalFile::load(&cal).unwrap();
    let samples = adsim_io::offline::load_run(&dir.join("run.mcap")).unwrap();
    let config = adsim_io::pipeline::PipelineConfig {
        calibration: Some(calfile.clone()),
        ..Default::default()
    };
    let mut filter =
        FilteredAttitude::new(&config, adsim_core::filter::FilterConfig::default()).unwrap();
    let (outputs, _) = adsim_io::offline::replay(&samples, config).unwrap();
    // In epoch order (one time can hold two epochs, as above).
    let offline_filtered: Vec<(i64, [f64; 3])> = outputs
        .iter()
        .filter_map(|o| filter.push(&o.epoch).ok())
        .filter_map(|f| f.estimate.map(|e| (f.t_ns, e.euler_deg())))
        .collect();
    let live_filtered: Vec<_> = run
        .attitude
        .iter()
        .filter(|a| a.0 == AttitudeKind::Filtered)
        .collect();
    assert!(live_filtered.len() > 50, "{}", live_filtered.len());
    assert_eq!(live_filtered.len(), offline_filtered.len());
    for ((_, t, e), (t_offline, o)) in live_filtered.iter().zip(&offline_filtered) {
        assert_eq!(
            t, t_offline,
            "the live filter's epochs are the offline ones, in order"
        );
        for k in 0..3 {
            assert!(
                (e[k] - o[k]).abs() < 1e-9,
                "epoch {t}: live {e:?} vs offline {o:?}"
            );
        }
    }
    // /tf follows the filtered attitude once there is one (the calibrated epoch written just
    // before the first filtered one, at the same time, still drove it).
    let first_filtered = live_filtered[0].1;
    let tf_after: Vec<i64> = run
        .body_tf_times
        .iter()
        .copied()
        .filter(|&t| t > first_filtered)
        .collect();
    let filtered_times: Vec<i64> = live_filtered[1..].iter().map(|a| a.1).collect();
    assert_eq!(tf_after, filtered_times);
}

/// A library session on the emulator's three ports of `dir`, at the emulated site, recording
/// to `dir/file`.
fn session_on_the_emulator(dir: &Path, file: &str) -> SessionConfig {
    let ports = [Device::Mag, Device::Imu, Device::Gps]
        .into_iter()
        .map(|device| PortRole {
            device,
            path: port(dir, device.name()),
        })
        .collect();
    let mut config = SessionConfig::new(ports, dir.join(file));
    config.file.site = Some(adsim_io::engine::session_config::SiteSection {
        lat_deg: -23.2,
        lon_deg: -45.86,
        height_m: 610.0,
    });
    config
}

/// The session from the library, in-process: epochs with the filter while it records, and a
/// message tap nobody reads for a while fills, drops and counts, without stalling the logger.
#[test]
fn the_library_session_hands_out_epochs_and_a_full_tap_never_stalls_it() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = test_dir("live_library_session");
    let cal = calibration(&dir);
    let emu = emulate(&dir, &["--speed", "2"]);
    let mut config = session_on_the_emulator(&dir, "lib.mcap");
    // The filter runs on calibrated sensors (as offline).
    config.calibration = Some(adsim_io::calfile::CalFile::load(&cal).unwrap());
    let (tap, tapped) = std::sync::mpsc::sync_channel(64);
    config.tap = Some(tap);
    let mut session = LiveSession::start(config, std::sync::Arc::new(SystemOpener), None).unwrap();
    let mut epochs = 0;
    let mut filtered = 0;
    let mut recording = false;
    let end = Instant::now() + Duration::from_secs(20);
    while filtered < 60 && Instant::now() < end {
        match session.next_event(Duration::from_millis(100)).unwrap() {
            Some(SessionEvent::Recording { path, ports }) => {
                assert_eq!(path, dir.join("lib.mcap"));
                assert_eq!(ports.len(), 3);
                recording = true;
            }
            Some(SessionEvent::Epoch(e)) => {
                epochs += 1;
                filtered += usize::from(e.filtered.is_some());
            }
            _ => {}
        }
    }
    assert!(
        recording && filtered >= 60,
        "{epochs} epochs, {filtered} filtered"
    );
    let status = session.status();
    assert!(
        status.tap_dropped > 0,
        "the tap (64) was never read: {status:?}"
    );
    let summary = session.stop("test done").unwrap();
    drop(emu);
    let got: Vec<_> = tapped.try_iter().collect();
    assert_eq!(got.len(), 64);
    assert!(got.iter().all(|m| !m.data.is_empty() && m.log_time_ns > 0));
    assert!(summary.status.tap_dropped >= status.tap_dropped);
    assert!(summary.status.attitudes[2] >= 60);
    assert_eq!(summary.reason, "test done");
    // What the tap saw first is what the run holds first.
    let run = read_run(&dir.join("lib.mcap"));
    assert_eq!(run.truncated, None);
    assert!(
        run.attitude
            .iter()
            .filter(|a| a.0 == AttitudeKind::Filtered)
            .count()
            >= 60
    );
    let first = &got[0];
    let reader_first = RunReader::open(&dir.join("lib.mcap"))
        .unwrap()
        .next_raw()
        .unwrap()
        .unwrap();
    assert_eq!(first.topic, reader_first.topic);
    assert_eq!(first.data, reader_first.data);
}

/// (comm, nice, policy) of every thread of this process (`/proc/self/task/*/stat`).
fn threads_nice_and_policy() -> Vec<(String, i32, u32)> {
    let mut out = Vec::new();
    for task in std::fs::read_dir("/proc/self/task").unwrap().flatten() {
        let Ok(stat) = std::fs::read_to_string(task.path().join("stat")) else {
            continue;
        };
        let (Some(open), Some(close)) = (stat.find('('), stat.rfind(')')) else {
            continue;
        };
        let f: Vec<&str> = stat[close + 2..].split(' ').collect();
        out.push((
            stat[open + 1..close].to_string(),
            f[16].parse().unwrap(),
            f[38].parse().unwrap(),
        ));
    }
    out
}

#[test]
fn the_writer_runs_at_nice_10_beside_a_realtime_attitude_path_and_the_latency_splits() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = test_dir("live_realtime");
    let emu = emulate(&dir, &["--speed", "2"]);
    let mut config = session_on_the_emulator(&dir, "rt.mcap");
    config.keep_latency = true;
    config.realtime_priority = Some(10);
    let mut session = LiveSession::start(config, std::sync::Arc::new(SystemOpener), None).unwrap();
    let mut epochs = 0;
    let mut threads = Vec::new();
    let end = Instant::now() + Duration::from_secs(20);
    while epochs < 40 && Instant::now() < end {
        if let Some(SessionEvent::Epoch(_)) =
            session.next_event(Duration::from_millis(100)).unwrap()
        {
            epochs += 1;
            if epochs == 20 {
                threads = threads_nice_and_policy();
            }
        }
    }
    let summary = session.stop("test done").unwrap();
    drop(emu);
    assert!(epochs >= 40, "{epochs} epochs");
    // The writer (compression, file I/O) at SCHED_OTHER, nice 10, whatever the session got.
    let writer: Vec<_> = threads
        .iter()
        .filter(|(name, ..)| name.starts_with("adsim-run-write"))
        .collect();
    assert_eq!(writer.len(), 1, "{threads:?}");
    assert_eq!((writer[0].1, writer[0].2), (10, 0), "{threads:?}");
    let session_thread = threads
        .iter()
        .find(|(name, ..)| name.starts_with("adsim live sess"))
        .unwrap();
    let run = read_run(&dir.join("rt.mcap"));
    let log = run.logs.join("\n");
    if log.contains("attitude path at real-time priority 10 (SCHED_FIFO)") {
        assert_eq!(session_thread.2, 1, "SCHED_FIFO: {threads:?}");
        let ports: Vec<_> = threads
            .iter()
            .filter(|(n, ..)| n.starts_with("port "))
            .collect();
        assert_eq!(ports.len(), 3, "{threads:?}");
        assert!(ports.iter().all(|p| p.2 == 1), "{threads:?}");
    } else {
        assert!(log.contains("real-time priority 10 refused"), "{log}");
        assert_eq!(session_thread.2, 0, "{threads:?}");
    }
    // Every epoch's latency is split in two parts that add up to it.
    let (all, w, p) = (
        &summary.latency,
        &summary.latency_waiting,
        &summary.latency_processing,
    );
    assert!(all.len() >= 40);
    assert_eq!((w.len(), p.len()), (all.len(), all.len()));
    assert!(w.max_us() <= all.max_us() && p.max_us() <= all.max_us());
    assert!(all.max_us() <= w.max_us() + p.max_us() + 1.0);
    for h in [all, w, p] {
        let at = h.max_at_ns().unwrap();
        assert!(at >= summary.recording_started_ns, "{at}");
    }
}

#[test]
fn an_unplugged_device_comes_back_and_the_others_go_on() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = test_dir("live_unplug");
    let emu = emulate(
        &dir,
        &["--speed", "2", "--unplug", "imu:2.5:1.5", "--linger", "5"],
    );
    let mut args = roles(&dir);
    args.extend([
        "--site".into(),
        "-23.2,-45.86,610".into(),
        "-o".into(),
        "run.mcap".into(),
    ]);
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let logger = live(&dir, &args);
    std::thread::sleep(Duration::from_secs(7));
    emu.signal("INT");
    std::thread::sleep(Duration::from_millis(500));
    logger.signal("TERM");
    let (st, out, err) = logger.wait(Duration::from_secs(10));
    assert!(st.success(), "{st}\n{out}\n{err}");
    let run = read_run(&dir.join("run.mcap"));
    assert_eq!(run.truncated, None, "SIGTERM must leave a complete file");
    let log = run.logs.join("\n");
    assert!(
        log.contains("IMU400 IMU") && log.contains("disconnected"),
        "the unplug is logged:\n{log}"
    );
    assert!(
        log.contains("reopened after"),
        "the return is logged:\n{log}"
    );
    assert!(
        err.contains("disconnected") && err.contains("reopened"),
        "and shown on stderr:\n{err}"
    );
    assert!(
        err.contains("| imu DOWN"),
        "the status line says so:\n{err}"
    );
    // The IMU has a gap of about the unplug (1.5 s) and samples after it.
    let gap = run.imu_times.windows(2).map(|w| w[1] - w[0]).max().unwrap() as f64 / 1e9;
    assert!(gap > 1.2, "IMU gap {gap} s");
    let (gap_start, gap_end) = run
        .imu_times
        .windows(2)
        .find(|w| (w[1] - w[0]) as f64 / 1e9 == gap)
        .map(|w| (w[0], w[1]))
        .unwrap();
    assert!(
        run.imu_times.iter().filter(|&&t| t > gap_end).count() > 20,
        "IMU samples after it comes back"
    );
    // The magnetometer went on reading through the gap, without a hole.
    let mag_in_gap = run.raw_times[0]
        .iter()
        .filter(|&&t| t > gap_start && t < gap_end)
        .count();
    assert!(
        mag_in_gap as f64 > 0.5 * 50.0 * gap,
        "{mag_in_gap} magnetometer reads during the {gap} s IMU gap"
    );
    let mag_gap = run.raw_times[0]
        .windows(2)
        .map(|w| w[1] - w[0])
        .max()
        .unwrap() as f64
        / 1e9;
    assert!(mag_gap < 0.5, "magnetometer gap {mag_gap} s");
    // Its bytes are still all there.
    assert!(run.raw[0] == read(&dir, "mag.out"));
    // Attitude resumes after the IMU returns.
    assert!(run.attitude.iter().any(|a| a.1 > gap_end));
}

#[test]
fn sigkill_leaves_a_file_readable_up_to_the_last_second() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = test_dir("live_sigkill");
    let _emu = emulate(&dir, &["--speed", "2"]);
    let mut args = roles(&dir);
    args.extend([
        "--site".into(),
        "-23.2,-45.86,610".into(),
        "-o".into(),
        "run.mcap".into(),
    ]);
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let logger = live(&dir, &args);
    std::thread::sleep(Duration::from_millis(4500));
    let killed_ns = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_nanos() as i64;
    logger.signal("KILL");
    let (st, _, _) = logger.wait(Duration::from_secs(5));
    assert!(!st.success());
    let run = read_run(&dir.join("run.mcap"));
    assert!(
        run.truncated.is_some(),
        "a killed logger cannot have written the summary"
    );
    let lost_s = (killed_ns - run.last_ns) as f64 / 1e9;
    // The promise: flushed at least once a second. Allow the reader's own chunking slack.
    assert!(lost_s < 1.5, "the file ends {lost_s:.2} s before the kill");
    assert!(run.attitude.len() > 20);
}

#[test]
fn detection_finds_each_device_and_names_a_port_that_carries_nothing() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = test_dir("live_detect");
    let emu = emulate(&dir, &["--speed", "1"]);
    // A port with nothing on it: a pty nobody writes to.
    let (_master, slave) = serialport::TTYPort::pair().unwrap();
    let silent = slave.name().unwrap();
    // Out of order, so the detector cannot go by position.
    let (g, i, m) = (port(&dir, "gps"), port(&dir, "imu"), port(&dir, "mag"));
    let logger = live(
        &dir,
        &[
            &i,
            &silent,
            &g,
            &m,
            "--duration",
            "6",
            "--site",
            "-23.2,-45.86,610",
            "-o",
            "run.mcap",
        ],
    );
    let (st, out, err) = logger.wait(Duration::from_secs(40));
    drop(emu);
    assert!(st.success(), "{st}\n{out}\n{err}");
    assert!(
        err.contains(&format!(
            "detect: {m}: HMR2300 magnetometer (answered *99ID="
        )),
        "{err}"
    );
    assert!(
        err.contains(&format!(
            "detect: {i}: IMU400 IMU (answered R with H and G with a packet"
        )),
        "{err}"
    );
    assert!(
        err.contains(&format!("detect: {g}: Z-12 GPS (heard")),
        "{err}"
    );
    assert!(
        err.contains(&format!("detect: {silent}: no known device")),
        "{err}"
    );
    let run = read_run(&dir.join("run.mcap"));
    let log = run.logs.join("\n");
    assert!(log.contains(&format!("{silent}: no known device")), "{log}");
    assert!(!run.raw[0].is_empty() && !run.raw[1].is_empty() && !run.raw[2].is_empty());
    assert!(run.attitude.len() > 20, "{}", run.attitude.len());
}

#[test]
fn listen_only_sends_nothing_and_needs_roles() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let err = Adsim::new(["live", "--listen-only", "/dev/ttyS0"]).fails(1);
    assert!(err.contains("--listen-only"), "{err}");
    let dir = test_dir("live_listen_only");
    let emu = emulate(&dir, &["--speed", "1", "--only", "gps"]);
    let g = port(&dir, "gps");
    let logger = live(
        &dir,
        &[
            "--gps",
            &g,
            "--listen-only",
            "--duration",
            "3",
            "-o",
            "run.mcap",
        ],
    );
    let (st, out, err) = logger.wait(Duration::from_secs(20));
    drop(emu);
    assert!(st.success(), "{st}\n{out}\n{err}");
    let run = read_run(&dir.join("run.mcap"));
    assert!(
        run.tx.iter().all(Vec::is_empty),
        "listen-only wrote to a device"
    );
    assert!(!run.raw[2].is_empty(), "the GPS streams on its own");
}

#[test]
fn replay_plays_a_run_back_byte_for_byte() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = test_dir("live_replay");
    let sim = dir.join("sim.mcap");
    Adsim::new([
        "simulate",
        "--scenario",
        "street",
        "--seed",
        "4",
        "--duration",
        "8",
        "-o",
        sim.to_str().unwrap(),
    ])
    .ok();
    let original = read_run(&sim);
    let mut cmd = Command::new(adsim_bin());
    cmd.args([
        "replay",
        sim.to_str().unwrap(),
        "--speed",
        "4",
        "--linger",
        "4",
        "--link",
    ])
    .arg(dir.join("ports"))
    .stdout(Stdio::piped())
    .stderr(Stdio::null());
    let mut child = cmd.spawn().unwrap();
    let mut lines = BufReader::new(child.stdout.take().unwrap()).lines();
    for _ in 0..3 {
        lines.next().unwrap().unwrap();
    }
    let replayer = Proc {
        child,
        name: "adsim replay",
    };
    let mut args = roles(&dir);
    args.extend([
        "--listen-only".into(),
        "--site".into(),
        "-23.2,-45.86,610".into(),
        "-o".into(),
        "run.mcap".into(),
    ]);
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let logger = live(&dir, &args);
    // 8 s at 4x, then the linger.
    let (st, _, _) = replayer.wait(Duration::from_secs(20));
    assert!(st.success());
    logger.signal("INT");
    let (st, out, err) = logger.wait(Duration::from_secs(10));
    assert!(st.success(), "{st}\n{out}\n{err}");
    let run = read_run(&dir.join("run.mcap"));
    // Played from the start: what came before the logger opened a port is discarded as stale
    // (counted in /log), as with a real device; the rest is logged byte for byte.
    for (i, d) in ["mag", "imu", "gps"].iter().enumerate() {
        assert!(!original.raw[i].is_empty());
        let stale = discarded(&run, LONG_NAMES[i]);
        assert!(
            original.raw[i].ends_with(&run.raw[i])
                && run.raw[i].len() as u64 + stale == original.raw[i].len() as u64,
            "{d}: {} bytes replayed and logged + {stale} discarded, {} in the original",
            run.raw[i].len(),
            original.raw[i].len()
        );
    }
    assert!(run.attitude.len() > 50, "{}", run.attitude.len());
}

#[test]
fn the_config_file_gives_ports_and_options_and_sighup_ends_the_run_cleanly() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = test_dir("live_config");
    // A combination the HMR2300 datasheet forbids is refused, naming the section.
    let bad = dir.join("bad.toml");
    std::fs::write(&bad, "[mag]\nbaud = 9600\nrate_hz = 50\n").unwrap();
    let err = Adsim::new([
        "live",
        "--config",
        bad.to_str().unwrap(),
        "--mag",
        "/dev/null",
    ])
    .fails(1);
    assert!(err.contains("[mag]") && err.contains("bad.toml"), "{err}");
    let typo = dir.join("typo.toml");
    std::fs::write(&typo, "[gps]\nbaudrate = 9600\n").unwrap();
    let err = Adsim::new(["live", "--config", typo.to_str().unwrap()]).fails(1);
    assert!(err.contains("typo.toml"), "{err}");

    let emu = emulate(&dir, &["--speed", "1", "--only", "gps"]);
    let good = dir.join("table.toml");
    std::fs::write(
        &good,
        format!("output = \"from-config.mcap\"\n[gps]\nport = \"{}\"\npdop_limit = 4\n[site]\nlat_deg = -23.2\nlon_deg = -45.86\nheight_m = 610\n", port(&dir, "gps")),
    )
    .unwrap();
    let logger = live(&dir, &["--config", good.to_str().unwrap(), "--listen-only"]);
    std::thread::sleep(Duration::from_secs(3));
    logger.signal("HUP");
    let (st, out, err) = logger.wait(Duration::from_secs(10));
    drop(emu);
    assert!(st.success(), "{st}\n{out}\n{err}");
    let run = read_run(&dir.join("from-config.mcap"));
    assert_eq!(run.truncated, None, "SIGHUP must leave a complete file");
    assert!(!run.raw[2].is_empty());
    let att = RunReader::attachments(&dir.join("from-config.mcap")).unwrap();
    let config = att
        .iter()
        .find(|a| a.name == "config.json")
        .expect("config.json attached")
        .json()
        .unwrap();
    assert_eq!(config["gps"]["pdop_limit"], 4.0);
}

/// A port that does not exist: an error within --open-timeout, exit 1, and no empty run.
#[test]
fn a_port_that_never_opens_is_an_error_and_leaves_no_run() {
    let dir = test_dir("live_no_port");
    let missing = dir.join("no-such-dir").join("ttyUSB9");
    let missing = missing.to_str().unwrap();
    let started = Instant::now();
    let err = Adsim::new(["live", "--mag", missing, "--open-timeout", "1"])
        .current_dir(&dir)
        .fails(1);
    assert!(started.elapsed() < Duration::from_secs(10));
    assert!(
        err.contains("not opened within --open-timeout 1 s")
            && err.contains(missing)
            && err.contains("no run written"),
        "{err}"
    );
    assert_eq!(err.matches("cannot open").count(), 1, "{err}");
    let left: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .filter(|n| n.to_string_lossy().ends_with(".mcap"))
        .collect();
    assert!(left.is_empty(), "{left:?}");
    let err = Adsim::new(["live", "--mag", missing, "--open-timeout", "0"]).fails(1);
    assert!(err.contains("--open-timeout"), "{err}");
}

/// A device does not stop because nobody listens: the emulator drops (and counts) what the
/// full pty does not take, instead of dying with "Operation timed out".
#[test]
fn emulate_and_replay_go_on_when_nobody_reads() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = test_dir("live_nobody_reads");
    // 630 simulated s of Z-12 sentences (~140 kB) in about 2 s: more than a pty holds.
    let out = Command::new(adsim_bin())
        .args([
            "emulate",
            "--only",
            "gps",
            "--scenario",
            "street",
            "--speed",
            "300",
            "--record",
        ])
        .arg(dir.join("rec"))
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    assert!(err.contains("nobody reads"), "{err}");
    let dropped: u64 = err
        .lines()
        .find(|l| l.contains("bytes dropped because nobody read them"))
        .and_then(|l| l.split_whitespace().nth(2))
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("{err}"));
    assert!(dropped > 0);
    // What the emulator records as sent is only what the pty took.
    assert!(read(&dir, "gps.out").len() < 200_000);

    let sim = dir.join("sim.mcap");
    Adsim::new([
        "simulate",
        "--scenario",
        "street",
        "--duration",
        "120",
        "-o",
        sim.to_str().unwrap(),
    ])
    .ok();
    let out = Command::new(adsim_bin())
        .args(["replay", sim.to_str().unwrap(), "--speed", "60"])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    assert!(
        err.contains("bytes dropped because nobody read them"),
        "{err}"
    );
}

/// A second logger on the same (still streaming) devices: what the pty kept while nobody had
/// it open is discarded, not recorded as new samples at a burst rate with decode errors.
#[test]
fn a_second_session_does_not_record_the_stale_backlog() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = test_dir("live_second_session");
    let emu = emulate(&dir, &["--speed", "1", "--only", "mag"]);
    let m = port(&dir, "mag");
    let site = "-23.2,-45.86,610";
    let first = live(
        &dir,
        &[
            "--mag",
            &m,
            "--site",
            site,
            "--duration",
            "2",
            "-o",
            "first.mcap",
        ],
    );
    let (st, out, err) = first.wait(Duration::from_secs(20));
    assert!(st.success(), "{st}\n{out}\n{err}");
    // The HMR2300 is now in continuous mode and streams into the pty, unread.
    std::thread::sleep(Duration::from_secs(2));
    let second = live(
        &dir,
        &[
            "--mag",
            &m,
            "--site",
            site,
            "--duration",
            "3",
            "-o",
            "second.mcap",
        ],
    );
    let (st, out, err) = second.wait(Duration::from_secs(20));
    drop(emu);
    assert!(st.success(), "{st}\n{out}\n{err}");
    let run = read_run(&dir.join("second.mcap"));
    let stale = discarded(&run, LONG_NAMES[0]);
    // About 2 s of 50 Hz frames (28 bytes) waited in the pty.
    assert!(
        stale > 1000,
        "{stale} bytes discarded\n{}",
        run.logs.join("\n")
    );
    let line = out.lines().find(|l| l.starts_with("mag")).unwrap();
    assert!(line.contains(" 0 decode errors"), "{line}");
    // No burst: the bytes recorded are what 50 Hz of 28-byte lines gives, not a backlog on top.
    let t = &run.raw_times[0];
    let span_s = (t[t.len() - 1] - t[0]) as f64 / 1e9;
    let rate = run.raw[0].len() as f64 / span_s;
    assert!(rate < 1.25 * 50.0 * 28.0, "{rate} bytes/s over {span_s} s");
}
