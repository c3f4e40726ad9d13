//! Foxglove over WebSocket, as the Foxglove app uses it: a real WebSocket viewer
//! (`adsim_foxglove::client::Viewer`, tungstenite) against `adsim live --foxglove` logging the
//! emulated devices on pseudo-terminals, and against `adsim foxglove` serving a recorded run.
//! The live test checks serverInfo and the advertised schemas, the attitude rate the viewer
//! receives, a viewer that vanishes without a close, a second viewer after it, and that the
//! logger kept recording throughout (complete file, the same attitude rate before and after).

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::collections::BTreeMap;
use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use adsim_foxglove::client::{Advertised, Event, Viewer};
use adsim_io::run::{AttitudeKind, RunMessage, RunReader, schema};

use crate::util::{project_root, test_dir};

/// The IMU is polled at 20 Hz; a loaded 2-core machine may drop a few polls.
const RATE_TOLERANCE: f64 = 0.15;

struct Proc(Child);

impl Drop for Proc {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

impl Proc {
    fn signal(&self, sig: &str) {
        let ok = Command::new("kill")
            .arg(format!("-{sig}"))
            .arg(self.0.id().to_string())
            .status()
            .unwrap();
        assert!(ok.success());
    }
}

fn adsim() -> Command {
    Command::new(env!("CARGO_BIN_EXE_adsim"))
}

/// Lines of a child's pipe, as they come.
fn lines(pipe: impl std::io::Read + Send + 'static) -> mpsc::Receiver<String> {
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        for l in BufReader::new(pipe).lines() {
            let Ok(l) = l else { break };
            if tx.send(l).is_err() {
                break;
            }
        }
    });
    rx
}

/// The first line containing `what` (the lines before it are kept in `seen`).
fn wait_line(rx: &mpsc::Receiver<String>, what: &str, seen: &mut Vec<String>) -> String {
    let end = Instant::now() + Duration::from_secs(30);
    while Instant::now() < end {
        if let Ok(l) = rx.recv_timeout(Duration::from_millis(100)) {
            if l.contains(what) {
                return l;
            }
            seen.push(l);
        }
    }
    panic!("no line with {what:?}:\n{}", seen.join("\n"));
}

fn ws_addr(line: &str) -> String {
    let at = line.find("ws://").expect("ws:// address") + 5;
    line[at..]
        .split(|c: char| c.is_whitespace() || c == ')' || c == ':')
        .take(2)
        .collect::<Vec<_>>()
        .join(":")
}

/// Reads events until `topic` is advertised.
fn advertised(v: &mut Viewer, topic: &str) -> Advertised {
    let end = Instant::now() + Duration::from_secs(20);
    while Instant::now() < end {
        match v.next_event().unwrap() {
            Event::Advertise(chs) => {
                if let Some(c) = chs.into_iter().find(|c| c.topic == topic) {
                    return c;
                }
            }
            Event::ServerInfo(_) | Event::Status(..) => {}
            e => panic!("unexpected {e:?}"),
        }
    }
    panic!("{topic} was never advertised");
}

/// Message-data frames of subscription `sub` for `secs` seconds: (log time, payload).
fn collect(v: &mut Viewer, sub: u32, secs: f64) -> Vec<(u64, serde_json::Value)> {
    let end = Instant::now() + Duration::from_secs_f64(secs);
    let mut out = Vec::new();
    while Instant::now() < end {
        match v.next_event().unwrap() {
            Event::Data {
                subscription_id,
                log_time_ns,
                payload,
            } => {
                assert_eq!(subscription_id, sub);
                out.push((log_time_ns, serde_json::from_slice(&payload).unwrap()));
            }
            Event::Advertise(_) => {}
            e => panic!("unexpected {e:?}"),
        }
    }
    out
}

fn rate_hz(times_ns: &[u64]) -> f64 {
    assert!(times_ns.len() > 10, "{} messages", times_ns.len());
    let span = (times_ns[times_ns.len() - 1] - times_ns[0]) as f64 * 1e-9;
    (times_ns.len() - 1) as f64 / span
}

fn check_rate(what: &str, rate: f64, want: f64) {
    assert!(
        (rate - want).abs() < want * RATE_TOLERANCE,
        "{what}: {rate:.2} Hz, expected {want}"
    );
}

/// The file's uncalibrated attitudes by log time (two epochs can share a stamp: two IMU packets
/// read in one chunk).
fn attitudes_in_file(path: &Path) -> (BTreeMap<u64, Vec<[f64; 3]>>, Option<String>) {
    let mut reader = RunReader::open(path).unwrap();
    let mut out = BTreeMap::new();
    for m in reader.by_ref() {
        if let Ok(RunMessage::Attitude {
            kind: AttitudeKind::Uncalibrated,
            log_time_ns,
            msg,
        }) = m
        {
            out.entry(log_time_ns as u64)
                .or_insert_with(Vec::new)
                .push([msg.roll_deg, msg.pitch_deg, msg.heading_deg]);
        }
    }
    (out, reader.truncated())
}

#[test]
fn live_foxglove_serves_attitude_at_the_poll_rate_and_survives_a_vanished_viewer() {
    let _g = crate::live_pty::SERIAL
        .lock()
        .unwrap_or_else(|e| e.into_inner());
    let dir = test_dir("foxglove_live");
    let mut emu = adsim()
        .args(["emulate", "--scenario", "table", "--seed", "3", "--link"])
        .arg(dir.join("ports"))
        .args(["--speed", "2", "--linger", "5"])
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let emu_out = lines(emu.stdout.take().unwrap());
    let mut seen = Vec::new();
    for d in ["mag", "imu", "gps"] {
        wait_line(&emu_out, d, &mut seen);
    }
    let emu = Proc(emu);
    let port = |d: &str| dir.join("ports").join(d).to_string_lossy().into_owned();
    let mut logger = adsim()
        .arg("live")
        .args([
            "--mag",
            &port("mag"),
            "--imu",
            &port("imu"),
            "--gps",
            &port("gps"),
        ])
        .args(["--site", "-23.2,-45.86,610", "-o", "run.mcap"])
        .args(["--foxglove", "127.0.0.1:0"])
        .current_dir(&dir)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let out = lines(logger.stdout.take().unwrap());
    let err = lines(logger.stderr.take().unwrap());
    let logger = Proc(logger);
    let mut log = Vec::new();
    let addr = ws_addr(&wait_line(&err, "foxglove: serving", &mut log));
    assert!(addr.starts_with("127.0.0.1:"), "{addr}");

    // First viewer: serverInfo, then the channels as they appear, with the run's schemas.
    let mut v1 = Viewer::connect(&addr, "foxglove.websocket.v1", Duration::from_secs(10)).unwrap();
    match v1.next_event().unwrap() {
        Event::ServerInfo(info) => {
            assert!(
                info["name"].as_str().unwrap().starts_with("adsim"),
                "{info}"
            );
            assert_eq!(info["metadata"]["source"], "adsim live");
        }
        e => panic!("expected serverInfo, got {e:?}"),
    }
    let att = advertised(&mut v1, "/attitude/uncalibrated");
    assert_eq!(att.encoding, "json");
    assert_eq!(att.schema_name, "adsim.Attitude");
    assert_eq!(att.schema_encoding.as_deref(), Some("jsonschema"));
    assert_eq!(att.schema, schema::ATTITUDE.json);
    v1.subscribe(&[(1, att.id)]).unwrap();
    let got1 = collect(&mut v1, 1, 4.0);
    let times1: Vec<u64> = got1.iter().map(|g| g.0).collect();
    check_rate("viewer 1, by log time", rate_hz(&times1), 20.0);
    assert!(
        got1.len() as f64 > 4.0 * 20.0 * (1.0 - RATE_TOLERANCE) - 2.0,
        "{} attitudes in 4 s",
        got1.len()
    );
    let cut_at = times1[times1.len() - 1];
    // Vanishes: the socket is cut, no close frame.
    let s = v1.into_stream();
    s.shutdown(std::net::Shutdown::Both).unwrap();
    drop(s);
    std::thread::sleep(Duration::from_secs(1));

    // A second viewer, after it: everything seen so far is advertised at once.
    let mut v2 = Viewer::connect(&addr, "foxglove.sdk.v1", Duration::from_secs(10)).unwrap();
    let att2 = advertised(&mut v2, "/attitude/uncalibrated");
    assert_eq!(att2.id, att.id);
    v2.subscribe(&[(9, att2.id)]).unwrap();
    let got2 = collect(&mut v2, 9, 3.0);
    let times2: Vec<u64> = got2.iter().map(|g| g.0).collect();
    check_rate("viewer 2, by log time", rate_hz(&times2), 20.0);
    v2.close();

    emu.signal("INT");
    std::thread::sleep(Duration::from_millis(800));
    logger.signal("INT");
    let mut stdout = Vec::new();
    let end = Instant::now() + Duration::from_secs(15);
    let mut logger = logger;
    let status = loop {
        if let Some(st) = logger.0.try_wait().unwrap() {
            break st;
        }
        assert!(Instant::now() < end, "adsim live did not end");
        std::thread::sleep(Duration::from_millis(50));
    };
    while let Ok(l) = out.recv_timeout(Duration::from_millis(500)) {
        stdout.push(l);
    }
    while let Ok(l) = err.recv_timeout(Duration::from_millis(100)) {
        log.push(l);
    }
    assert!(
        status.success(),
        "{status}\n{}\n{}",
        stdout.join("\n"),
        log.join("\n")
    );
    let summary = stdout
        .iter()
        .find(|l| l.starts_with("foxglove"))
        .unwrap_or_else(|| panic!("{}", stdout.join("\n")));
    assert!(summary.contains(": 2 viewers"), "{summary}");

    // The logger kept recording: a complete file, the attitude rate unchanged across the cut,
    // and what the viewers received is what the file holds.
    let (file, truncated) = attitudes_in_file(&dir.join("run.mcap"));
    assert_eq!(truncated, None);
    let before: Vec<u64> = file.keys().copied().filter(|t| *t <= cut_at).collect();
    let after: Vec<u64> = file.keys().copied().filter(|t| *t > cut_at).collect();
    check_rate("file before the cut", rate_hz(&before), 20.0);
    check_rate("file after the cut", rate_hz(&after), 20.0);
    for (t, m) in got1.iter().chain(&got2) {
        let f = file
            .get(t)
            .unwrap_or_else(|| panic!("viewer got epoch {t}, not in the file"));
        let v = [
            m["roll_deg"].as_f64().unwrap(),
            m["pitch_deg"].as_f64().unwrap(),
            m["heading_deg"].as_f64().unwrap(),
        ];
        assert!(
            f.contains(&v),
            "epoch {t}: the viewer got {v:?}, the file has {f:?}"
        );
    }
}

#[test]
fn a_recorded_run_is_served_at_its_pace_times_the_speed() {
    let run = project_root().join("data/sample-street.mcap");
    let mut server = adsim()
        .arg("foxglove")
        .arg(&run)
        .args(["--addr", "127.0.0.1:0", "--speed", "10"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let err = lines(server.stderr.take().unwrap());
    let server = Proc(server);
    let mut log = Vec::new();
    let addr = ws_addr(&wait_line(&err, "serving", &mut log));
    let mut v = Viewer::connect(&addr, "foxglove.websocket.v1", Duration::from_secs(10)).unwrap();
    let imu = advertised(&mut v, "/imu");
    assert_eq!(imu.schema_name, "adsim.Imu");
    assert_eq!(imu.schema, schema::IMU.json);
    // It waits for the first subscription, so the viewer misses nothing from the start.
    v.subscribe(&[(5, imu.id)]).unwrap();
    let started = Instant::now();
    let got = collect(&mut v, 5, 3.0);
    let wall = started.elapsed().as_secs_f64();
    // The first 4400 /imu messages of the file, in order, as stored.
    let mut file = Vec::new();
    let mut reader = RunReader::open(&run).unwrap();
    while let Some(Ok(raw)) = reader.next_raw() {
        if raw.topic == "/imu" {
            file.push((raw.log_time_ns as u64, raw.data));
        }
        if file.len() >= got.len() {
            break;
        }
    }
    assert!(got.len() > 100, "{} messages", got.len());
    for (i, (t, m)) in got.iter().enumerate() {
        assert_eq!(*t, file[i].0, "message {i}");
        let want: serde_json::Value = serde_json::from_slice(&file[i].1).unwrap();
        assert_eq!(m, &want, "message {i}");
    }
    // 20 Hz recorded, served 10 times faster: 200 per wall second (the first arrives within
    // the 0.5 s the server gives the rest of a layout to subscribe).
    let per_s = got.len() as f64 / (wall - 0.5);
    assert!(
        (per_s - 200.0).abs() < 200.0 * 0.25,
        "{} /imu messages in {wall:.2} s: {per_s:.0}/s, expected 200",
        got.len()
    );
    v.close();
    server.signal("INT");
}

/// Every topic and message path the shipped layout names is one the run file has, with a field
/// its schema declares (`/attitude/filtered` has the `adsim.Attitude` shape of the other two).
#[test]
fn the_shipped_layout_names_only_channels_and_fields_of_the_run_file() {
    use adsim_io::run::TopicKind;
    let text = std::fs::read_to_string(project_root().join("data/foxglove-layout.json")).unwrap();
    let layout: serde_json::Value = serde_json::from_str(&text).unwrap();
    let configs = layout["configById"].as_object().unwrap();
    // Every panel of the tree has a configuration, and every configuration is in the tree.
    fn leaves(node: &serde_json::Value, out: &mut Vec<String>) {
        match node {
            serde_json::Value::String(s) => out.push(s.clone()),
            serde_json::Value::Object(o) => {
                leaves(&o["first"], out);
                leaves(&o["second"], out);
            }
            other => panic!("bad layout node {other}"),
        }
    }
    let mut panels = Vec::new();
    leaves(&layout["layout"], &mut panels);
    let mut ids: Vec<&String> = configs.keys().collect();
    ids.sort();
    panels.sort();
    assert_eq!(panels.iter().collect::<Vec<_>>(), ids);

    let schema_of = |topic: &str| -> serde_json::Value {
        let def = if topic == "/attitude/filtered" {
            schema::ATTITUDE
        } else {
            TopicKind::of(topic)
                .schema()
                .unwrap_or_else(|| panic!("{topic} is not a channel of a run"))
        };
        serde_json::from_str(def.json).unwrap()
    };
    let mut paths = 0;
    let mut topics = Vec::new();
    for (id, c) in configs {
        if id.starts_with("Plot!") {
            for p in c["paths"].as_array().unwrap() {
                let value = p["value"].as_str().unwrap();
                let (topic, field) = value.split_once('.').unwrap();
                let s = schema_of(topic);
                assert!(
                    s["properties"].get(field).is_some(),
                    "{id}: {value}: {field} is not a field of {}",
                    s["title"]
                );
                topics.push(topic.to_owned());
                paths += 1;
            }
        } else if id.starts_with("map!") {
            let t = c["followTopic"].as_str().unwrap();
            assert_eq!(schema_of(t)["title"], "foxglove.LocationFix");
            topics.push(t.to_owned());
        } else if id.starts_with("RawMessages!") {
            topics.push(c["topicPath"].as_str().unwrap().to_owned());
        } else if id.starts_with("RosOut!") {
            let t = c["topicToRender"].as_str().unwrap();
            assert_eq!(schema_of(t)["title"], "foxglove.Log");
            topics.push(t.to_owned());
        } else if id.starts_with("3D!") {
            assert_eq!(c["followTf"], "world");
            for f in c["transforms"].as_object().unwrap().keys() {
                let frame = f.strip_prefix("frame:").unwrap();
                assert!(["world", "ned", "body"].contains(&frame), "{f}");
            }
        } else {
            panic!("unexpected panel {id}");
        }
    }
    for t in &topics {
        schema_of(t);
    }
    // Roll, pitch, heading × uncalibrated, calibrated, filtered; six σ; PDOP and satellites.
    assert_eq!(paths, 9 + 6 + 2);
}

#[test]
fn live_with_a_busy_foxglove_address_fails_before_it_opens_a_port_or_a_file() {
    let dir = test_dir("foxglove_busy");
    let busy = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = busy.local_addr().unwrap().to_string();
    let out = adsim()
        .args(["live", "--mag", "/dev/null-no-such-port", "-o", "run.mcap"])
        .args(["--foxglove", &addr])
        .current_dir(&dir)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(
        err.contains(&format!("listening on {addr} for Foxglove")),
        "{err}"
    );
    assert!(!dir.join("run.mcap").exists(), "no run file may be left");
}
