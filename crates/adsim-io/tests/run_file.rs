//! The MCAP run file: round trip of every channel, truncation, the crash-loss bound, streaming.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use adsim_io::run::schema::{FrameTransform, Quaternion};
use adsim_io::run::{
    AttitudeFlags, AttitudeKind, AttitudeMessage, Device, FLUSH_INTERVAL_NS, GpsFix, ImuMessage,
    LogLevel, MagMessage, RunError, RunMessage, RunReader, RunWriter, TopicKind,
};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

/// 2025-12-12T00:00:00Z, a plausible run start.
const T0_NS: i64 = 1_765_497_600_000_000_000;
const MS: i64 = 1_000_000;

fn dir(name: &str) -> PathBuf {
    let d = PathBuf::from(env!("CARGO_TARGET_TMPDIR"))
        .join("run_file")
        .join(name);
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn mag(i: i64) -> MagMessage {
    let c = (i % 30_000) as i16;
    MagMessage {
        field_nt: [f64::from(c) * 100.0 / 15.0, -2.5e3, 1.0e4 + i as f64],
        counts: [c, -375, 1500],
        saturated: i % 7 == 0,
    }
}

fn imu(i: i64) -> ImuMessage {
    ImuMessage {
        rate_rps: [1e-3 * i as f64, -0.02, 0.5],
        specific_force_mps2: [0.1, -0.2, -9.79],
        temperature_c: if i % 5 == 0 { f64::NAN } else { 24.5 },
        counter: (i % 65_536) as u16,
    }
}

fn fix(i: i64, with_dops: bool) -> GpsFix {
    GpsFix {
        pdop: with_dops.then_some(2.5),
        hdop: with_dops.then_some(1.4),
        vdop: with_dops.then_some(2.0),
        satellites: Some(7),
        velocity_ned_mps: with_dops.then_some([0.3, -0.1, 0.01]),
        usable: with_dops,
        ..GpsFix::at(
            -23.20844975,
            -45.86138141,
            609.222,
            Some(T0_NS + i * 1_000 * MS),
        )
    }
}

fn attitude(i: i64) -> AttitudeMessage {
    let a = 0.01 * i as f64;
    let (s, c) = (a / 2.0).sin_cos();
    AttitudeMessage {
        quaternion_wxyz: [c, 0.0, 0.0, s],
        roll_deg: 0.5,
        pitch_deg: -1.0,
        heading_deg: a.to_degrees(),
        roll_std_deg: 0.1,
        pitch_std_deg: 0.1,
        heading_std_deg: 0.8,
        covariance_rad2: [3e-6, 0.0, 0.0, 0.0, 3e-6, 0.0, 0.0, 0.0, 2e-4],
        loss: 1e-4,
        flags: AttitudeFlags {
            no_fix: i == 0,
            ..AttitudeFlags::default()
        },
    }
}

/// Messages equal, NaN counting as equal to NaN.
fn same(a: &RunMessage, b: &RunMessage) -> bool {
    format!("{a:?}") == format!("{b:?}")
}

/// Writes one of every channel, `n` rounds 20 ms apart, and returns what a reader must yield
/// (besides `/tf` and `/gps/location`, which the writer derives).
fn write_every_channel(path: &Path, n: i64) -> Vec<RunMessage> {
    let mut w = RunWriter::create(path).unwrap();
    let mut expected = Vec::new();
    let mut meta = BTreeMap::new();
    meta.insert("port".to_string(), "/dev/ttyUSB0".to_string());
    meta.insert("baud".to_string(), "19200".to_string());
    w.put_metadata("device.mag", &meta).unwrap();
    w.attach_json("cal.json", T0_NS, &serde_json::json!({"version": 1}))
        .unwrap();
    for i in 0..n {
        let t = T0_NS + i * 20 * MS;
        for (k, d) in Device::ALL.into_iter().enumerate() {
            // Every byte value, in reads of varying length, including the empty read.
            let bytes: Vec<u8> = (0..(i as usize * 7 + k) % 300).map(|b| b as u8).collect();
            w.write_raw(d, t, &bytes).unwrap();
            expected.push(RunMessage::Raw {
                device: d,
                log_time_ns: t,
                bytes: bytes.clone(),
            });
            w.write_tx(d, t, &bytes[..bytes.len().min(5)]).unwrap();
            expected.push(RunMessage::Tx {
                device: d,
                log_time_ns: t,
                bytes: bytes[..bytes.len().min(5)].to_vec(),
            });
        }
        w.write_mag(t, &mag(i)).unwrap();
        expected.push(RunMessage::Mag {
            log_time_ns: t,
            msg: mag(i),
        });
        w.write_imu(t, &imu(i)).unwrap();
        expected.push(RunMessage::Imu {
            log_time_ns: t,
            msg: imu(i),
        });
        let f = fix(i, i % 2 == 0);
        let publish = f.time_unix_ns.unwrap();
        w.write_fix(t, publish, &f).unwrap();
        expected.push(RunMessage::Fix {
            log_time_ns: t,
            publish_time_ns: publish,
            fix: f.clone(),
        });
        for kind in [AttitudeKind::Uncalibrated, AttitudeKind::Calibrated] {
            w.write_attitude(kind, t, &attitude(i)).unwrap();
            expected.push(RunMessage::Attitude {
                kind,
                log_time_ns: t,
                msg: attitude(i),
            });
        }
        w.write_log(t, LogLevel::Warning, "decode/mag", "checksum: bad frame")
            .unwrap();
        expected.push(RunMessage::Log {
            log_time_ns: t,
            level: LogLevel::Warning,
            name: "decode/mag".into(),
            message: "checksum: bad frame".into(),
        });
        let v = serde_json::json!({"quaternion_wxyz": [1.0, 0.0, 0.0, 0.0], "i": i});
        w.write_truth_json("attitude", t, &v).unwrap();
        expected.push(RunMessage::Truth {
            topic_suffix: "attitude".into(),
            log_time_ns: t,
            value: v,
        });
    }
    w.finish().unwrap();
    expected
}

#[test]
fn every_channel_round_trips() {
    let path = dir("round_trip").join("run.mcap");
    let expected = write_every_channel(&path, 120);
    let mut reader = RunReader::open(&path).unwrap();
    let mut got = Vec::new();
    let mut transforms = Vec::new();
    let mut locations = Vec::new();
    for m in reader.by_ref() {
        match m.unwrap() {
            RunMessage::Transform {
                log_time_ns,
                transform,
            } => transforms.push((log_time_ns, transform)),
            RunMessage::Location {
                log_time_ns,
                location,
            } => locations.push((log_time_ns, location)),
            other => got.push(other),
        }
    }
    assert_eq!(reader.truncated(), None);
    assert_eq!(got.len(), expected.len());
    for (g, e) in got.iter().zip(&expected) {
        assert!(same(g, e), "got {g:?}\nexpected {e:?}");
    }

    // One ned → body per calibrated attitude, rotation = q in x, y, z, w order.
    let body: Vec<&FrameTransform> = transforms
        .iter()
        .map(|(_, t)| t)
        .filter(|t| t.parent_frame_id == "ned" && t.child_frame_id == "body")
        .collect();
    assert_eq!(body.len(), 120);
    let q = attitude(37).quaternion_wxyz;
    assert_eq!(body[37].rotation, Quaternion::from_wxyz(q));
    assert_eq!(body[37].rotation.w, q[0]);
    // The static world → ned: at the start and about once a second (120 × 20 ms = 2.4 s).
    let statics: Vec<i64> = transforms
        .iter()
        .filter(|(_, t)| t.parent_frame_id == "world" && t.child_frame_id == "ned")
        .map(|(t, _)| *t)
        .collect();
    assert_eq!(statics.first(), Some(&T0_NS));
    assert_eq!(statics.len(), 3, "{statics:?}");
    // world is z-up (ENU): NED's north is world y, east is world x, down is world −z.
    let r = transforms
        .iter()
        .find(|(_, t)| t.parent_frame_id == "world")
        .unwrap()
        .1
        .rotation;
    let rotate = |v: [f64; 3]| {
        let (qv, w) = ([r.x, r.y, r.z], r.w);
        let cross = |a: [f64; 3], b: [f64; 3]| {
            [
                a[1] * b[2] - a[2] * b[1],
                a[2] * b[0] - a[0] * b[2],
                a[0] * b[1] - a[1] * b[0],
            ]
        };
        let t = cross(qv, v).map(|x| 2.0 * x);
        let c = cross(qv, t);
        [0, 1, 2].map(|i| v[i] + w * t[i] + c[i])
    };
    let close = |a: [f64; 3], b: [f64; 3]| a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-12);
    assert!(close(rotate([1.0, 0.0, 0.0]), [0.0, 1.0, 0.0]));
    assert!(close(rotate([0.0, 1.0, 0.0]), [1.0, 0.0, 0.0]));
    assert!(close(rotate([0.0, 0.0, 1.0]), [0.0, 0.0, -1.0]));

    // /gps/location: one per fix, 9 covariance entries, DOP-based where DOPs are known.
    assert_eq!(locations.len(), 120);
    let (_, with) = &locations[0];
    assert_eq!(with.position_covariance_type, 1);
    assert!(with.position_covariance[8] > 0.0);
    assert_eq!(with.timestamp.to_unix_ns(), T0_NS);
    let v = with.velocity.unwrap();
    assert_eq!((v.x, v.y, v.z), (-0.1, 0.3, -0.01), "ENU from NED");
    assert_eq!(locations[1].1.position_covariance_type, 0);

    let meta = RunReader::metadata(&path).unwrap();
    assert_eq!(meta.len(), 1);
    assert_eq!(meta[0].name, "device.mag");
    assert_eq!(meta[0].entries["baud"], "19200");
    let att = RunReader::attachments(&path).unwrap();
    assert_eq!(att.len(), 1);
    assert_eq!(att[0].name, "cal.json");
    assert_eq!(att[0].json().unwrap()["version"], 1);
}

/// The borrowed view of the reader (`next_stored`: channel classified once, payload not
/// copied) gives what the owned message (`next_raw`) and the iterator give, message by message,
/// and a payload parsed in part (`json`) is the same numbers as the whole message.
#[test]
fn the_stored_view_decodes_as_the_owned_message() {
    let path = dir("stored_view").join("run.mcap");
    write_every_channel(&path, 40);
    let decoded: Vec<RunMessage> = RunReader::open(&path)
        .unwrap()
        .map(|m| m.unwrap())
        .collect();
    let mut raw_reader = RunReader::open(&path).unwrap();
    let mut reader = RunReader::open(&path).unwrap();
    let mut n = 0;
    let mut mags = 0;
    while let Some(stored) = reader.next_stored() {
        let stored = stored.unwrap();
        let raw = raw_reader.next_raw().unwrap().unwrap();
        assert_eq!(stored.to_raw(), raw);
        assert_eq!(stored.topic(), raw.topic);
        assert_eq!(*stored.kind(), TopicKind::of(&raw.topic));
        assert_eq!(stored.log_time_ns(), raw.log_time_ns);
        assert_eq!(stored.publish_time_ns(), raw.publish_time_ns);
        assert_eq!(stored.data(), &raw.data[..]);
        let (a, b) = (stored.decode().unwrap(), raw.decode().unwrap());
        assert!(same(&a, &b), "{a:?}\n{b:?}");
        assert!(same(&a, &decoded[n]), "{a:?}\n{:?}", decoded[n]);
        if let RunMessage::Mag { msg, .. } = &a {
            #[derive(serde::Deserialize)]
            struct Field {
                field_nt: [f64; 3],
            }
            assert_eq!(stored.json::<Field>().unwrap().field_nt, msg.field_nt);
            mags += 1;
        }
        n += 1;
    }
    assert!(raw_reader.next_raw().is_none());
    assert_eq!(n, decoded.len());
    assert_eq!(mags, 40);
    assert_eq!(reader.messages_read(), n as u64);
    assert_eq!(reader.truncated(), None);
}

/// `append_bytes` puts each raw or tx message's bytes after the others in one buffer, the
/// same bytes `decode` gives; a payload that is not base64 JSON is the same error and leaves
/// the buffer as it was.
#[test]
fn raw_chunks_appended_to_one_buffer_are_the_decoded_bytes() {
    let path = dir("append_bytes").join("run.mcap");
    let mut rng = StdRng::seed_from_u64(14);
    let mut chunks: Vec<Vec<u8>> = Vec::new();
    {
        let mut w = RunWriter::create(&path).unwrap();
        for i in 0..300i64 {
            // Every length mod 3 (base64 padding), empty chunks and every byte value.
            let len = rng.random_range(0..40usize);
            let chunk: Vec<u8> = (0..len).map(|_| rng.random()).collect();
            if i % 5 == 0 {
                w.write_tx(Device::Imu, T0_NS + i * MS, &chunk).unwrap();
            } else {
                w.write_raw(Device::Mag, T0_NS + i * MS, &chunk).unwrap();
            }
            w.write_mag(T0_NS + i * MS, &mag(i)).unwrap();
            chunks.push(chunk);
        }
        w.finish().unwrap();
    }
    let mut reader = RunReader::open(&path).unwrap();
    let mut joined = Vec::new();
    let mut offsets = vec![0];
    while let Some(stored) = reader.next_stored() {
        let stored = stored.unwrap();
        let bytes = match stored.decode().unwrap() {
            RunMessage::Raw { bytes, .. } | RunMessage::Tx { bytes, .. } => bytes,
            _ => continue,
        };
        stored.append_bytes(&mut joined).unwrap();
        assert_eq!(&joined[*offsets.last().unwrap()..], &bytes[..]);
        offsets.push(joined.len());
    }
    assert_eq!(joined, chunks.concat());
    assert_eq!(offsets.len(), chunks.len() + 1);

    let bad = dir("append_bytes").join("bad.mcap");
    {
        let file = std::io::BufWriter::new(std::fs::File::create(&bad).unwrap());
        let mut w = mcap::Writer::new(file).unwrap();
        let s = w.add_schema("adsim.RawBytes", "jsonschema", b"{}").unwrap();
        let raw = w
            .add_channel(s, "/mag/raw", "json", &BTreeMap::new())
            .unwrap();
        let cbor = w
            .add_channel(s, "/imu/raw", "cbor", &BTreeMap::new())
            .unwrap();
        let payloads: [(u16, &[u8]); 5] = [
            (raw, br#"{"data":"AAEC"}"#),
            (raw, br#"{"data":"!!!!"}"#),
            (raw, br#"{"data":"AAE"}"#),
            (raw, br#"{"bytes":"AAEC"}"#),
            (cbor, br#"{"data":"AAEC"}"#),
        ];
        for (k, (ch, data)) in payloads.into_iter().enumerate() {
            let h = mcap::records::MessageHeader {
                channel_id: ch,
                sequence: 0,
                log_time: (T0_NS + k as i64) as u64,
                publish_time: (T0_NS + k as i64) as u64,
            };
            w.write_to_known_channel(&h, data).unwrap();
        }
        w.finish().unwrap();
    }
    let mut reader = RunReader::open(&bad).unwrap();
    let mut buffer = vec![7u8];
    let mut results = Vec::new();
    while let Some(stored) = reader.next_stored() {
        let stored = stored.unwrap();
        let before = buffer.clone();
        let appended = stored.append_bytes(&mut buffer);
        match (&appended, stored.decode()) {
            (Ok(()), Ok(RunMessage::Raw { bytes, .. })) => {
                assert_eq!(buffer[before.len()..], bytes[..]);
            }
            (Err(a), Err(d)) => {
                assert_eq!(a.to_string(), d.to_string());
                assert_eq!(buffer, before, "an error leaves the buffer as it was");
            }
            (a, d) => panic!("append_bytes {a:?}, decode {d:?}"),
        }
        results.push(appended.is_ok());
    }
    assert_eq!(results, [true, false, false, false, false]);
    assert_eq!(buffer, [7, 0, 1, 2]);
}

/// Arrays of the wrong length are refused with the length found, nulls read as NaN.
#[test]
fn a_vector_of_the_wrong_length_is_a_bad_message() {
    let mut good = serde_json::to_value(imu(1)).unwrap();
    good["rate_rps"] = serde_json::json!([null, 0.5, 1]);
    let m: ImuMessage = serde_json::from_value(good.clone()).unwrap();
    assert!(m.rate_rps[0].is_nan());
    assert_eq!(&m.rate_rps[1..], &[0.5, 1.0]);
    for (bad, len) in [
        (serde_json::json!([0.1, 0.2]), 2),
        (serde_json::json!([0.1, 0.2, 0.3, 0.4, null]), 5),
        (serde_json::json!([]), 0),
    ] {
        let mut v = good.clone();
        v["rate_rps"] = bad;
        let text = serde_json::to_string(&v).unwrap();
        let err = serde_json::from_str::<ImuMessage>(&text)
            .unwrap_err()
            .to_string();
        assert!(
            err.contains(&format!(
                "invalid length {len}, expected an array of 3 numbers"
            )),
            "{err}"
        );
    }
    let mut v = good;
    v["rate_rps"] = serde_json::json!([0.1, "x", 0.3]);
    assert!(serde_json::from_value::<ImuMessage>(v).is_err());
}

/// Writes a foreign channel and a bad payload with the `mcap` crate itself.
#[test]
fn unknown_topics_are_other_and_bad_json_is_an_item() {
    let path = dir("foreign").join("run.mcap");
    {
        let file = std::io::BufWriter::new(std::fs::File::create(&path).unwrap());
        let mut w = mcap::Writer::new(file).unwrap();
        let s = w.add_schema("adsim.Imu", "jsonschema", b"{}").unwrap();
        let imu_ch = w.add_channel(s, "/imu", "json", &BTreeMap::new()).unwrap();
        let cam = w
            .add_channel(0, "/camera", "raw", &BTreeMap::new())
            .unwrap();
        let put = |w: &mut mcap::Writer<_>, ch, t: i64, data: &[u8]| {
            let h = mcap::records::MessageHeader {
                channel_id: ch,
                sequence: 0,
                log_time: t as u64,
                publish_time: t as u64,
            };
            w.write_to_known_channel(&h, data).unwrap();
        };
        put(&mut w, cam, T0_NS, b"\x00\x01");
        put(&mut w, imu_ch, T0_NS + 1, b"{not json");
        let good = serde_json::to_vec(&imu(3)).unwrap();
        put(&mut w, imu_ch, T0_NS + 2, &good);
        w.finish().unwrap();
    }
    let mut reader = RunReader::open(&path).unwrap();
    let items: Vec<_> = reader.by_ref().collect();
    assert_eq!(items.len(), 3);
    assert!(
        matches!(&items[0], Ok(RunMessage::Other { topic, log_time_ns }) if topic == "/camera" && *log_time_ns == T0_NS)
    );
    match &items[1] {
        Err(RunError::BadMessage {
            topic, log_time_ns, ..
        }) => {
            assert_eq!(topic, "/imu");
            assert_eq!(*log_time_ns, T0_NS + 1);
        }
        other => panic!("{other:?}"),
    }
    let msg = items[1].as_ref().unwrap_err().to_string();
    assert!(
        msg.contains("/imu") && msg.contains(&(T0_NS + 1).to_string()),
        "{msg}"
    );
    assert!(matches!(&items[2], Ok(RunMessage::Imu { msg, .. }) if msg.counter == 3));
    assert_eq!(reader.truncated(), None);
}

#[test]
fn not_an_mcap_file_is_an_error() {
    let d = dir("not_mcap");
    for (name, content) in [
        ("empty.mcap", &b""[..]),
        ("text.mcap", b"hello world, not mcap"),
    ] {
        let p = d.join(name);
        std::fs::write(&p, content).unwrap();
        let err = RunReader::open(&p).err().expect("must fail");
        assert!(matches!(err, RunError::NotMcap { .. }), "{err}");
    }
    let err = RunReader::open(&d.join("missing.mcap")).err().unwrap();
    assert!(err.to_string().contains("missing.mcap"), "{err}");
}

fn read_all(path: &Path) -> (Vec<RunMessage>, Option<String>) {
    let mut reader = RunReader::open(path).unwrap();
    let got: Vec<RunMessage> = reader.by_ref().map(|m| m.unwrap()).collect();
    (got, reader.truncated())
}

#[test]
fn a_cut_file_reads_up_to_the_cut_and_says_so() {
    let d = dir("truncated");
    let path = d.join("full.mcap");
    write_every_channel(&path, 400);
    let bytes = std::fs::read(&path).unwrap();
    let (full, end) = read_all(&path);
    assert_eq!(end, None);
    let mut rng = StdRng::seed_from_u64(5);
    let mut longest = 0;
    for k in 0..25 {
        let cut = rng.random_range(8..bytes.len() - 1);
        let p = d.join(format!("cut{k}.mcap"));
        std::fs::write(&p, &bytes[..cut]).unwrap();
        let (got, truncated) = read_all(&p);
        let why = truncated.unwrap_or_else(|| panic!("cut at {cut} not reported"));
        assert!(why.contains("stopped after"), "{why}");
        assert!(got.len() <= full.len());
        for (g, e) in got.iter().zip(&full) {
            assert!(same(g, e), "cut at {cut}: {g:?} vs {e:?}");
        }
        // Flushes every second of log time: at most about one second (50 rounds) plus one
        // chunk's worth can be lost before the cut.
        if cut > bytes.len() * 3 / 4 {
            longest = longest.max(got.len());
        }
        let meta = RunReader::metadata(&p).unwrap();
        assert!(meta.len() <= 1);
    }
    assert!(longest > full.len() / 2, "{longest} of {}", full.len());

    // Damaged bytes (not a cut): the reader stops or reports items, and never panics.
    for k in 0..25 {
        let mut damaged = bytes.clone();
        for _ in 0..=k % 3 {
            let at = rng.random_range(8..bytes.len());
            damaged[at] ^= 1 << rng.random_range(0..8);
        }
        let p = d.join(format!("damaged{k}.mcap"));
        std::fs::write(&p, &damaged).unwrap();
        let mut reader = RunReader::open(&p).unwrap();
        let n = reader.by_ref().count();
        assert!(n <= full.len() + 10);
        let _ = RunReader::metadata(&p).unwrap();
    }
}

#[test]
fn a_killed_writer_loses_at_most_about_a_second() {
    let d = dir("killed");
    let path = d.join("live.mcap");
    let mut w = RunWriter::create(&path).unwrap();
    let mut checked = 0;
    // 100 Hz for 10 s of log time, written as fast as possible (so the wall clock never
    // triggers a flush: the log-time rule alone must keep the promise).
    for i in 0..1000 {
        let t = T0_NS + i * 10 * MS;
        w.write_imu(t, &imu(i)).unwrap();
        if i % 97 == 50 {
            // What a SIGKILL now would leave once the writing thread has done what it was
            // given (a few milliseconds behind in a live run): the bytes in the file, no summary.
            w.wait_written().unwrap();
            let snapshot = d.join(format!("snap{i}.mcap"));
            std::fs::copy(&path, &snapshot).unwrap();
            let (got, truncated) = read_all(&snapshot);
            assert!(truncated.is_some(), "a file without its summary is cut");
            let times: Vec<i64> = got
                .iter()
                .filter(|m| matches!(m, RunMessage::Imu { .. }))
                .map(RunMessage::log_time_ns)
                .collect();
            let expected: Vec<i64> = (0..=i)
                .map(|j| T0_NS + j * 10 * MS)
                .filter(|&tj| tj <= t - FLUSH_INTERVAL_NS)
                .collect();
            assert!(
                times.len() >= expected.len() && times[..expected.len()] == expected[..],
                "after {i}: {} readable, {} expected",
                times.len(),
                expected.len()
            );
            checked += 1;
        }
    }
    assert!(checked >= 10);
    w.finish().unwrap();
    let (got, truncated) = read_all(&path);
    let imus = got
        .iter()
        .filter(|m| matches!(m, RunMessage::Imu { .. }))
        .count();
    assert_eq!((imus, truncated), (1000, None));
}

#[test]
fn reading_streams_a_large_run() {
    let path = dir("large").join("large.mcap");
    let mut w = RunWriter::create(&path).unwrap();
    let n = 200_000;
    let mut rng = StdRng::seed_from_u64(1);
    for i in 0..n {
        let t = T0_NS + i * 5 * MS;
        // Random bytes do not compress: the file is as large as the data.
        let bytes: Vec<u8> = (0..28).map(|_| rng.random()).collect();
        w.write_raw(Device::Mag, t, &bytes).unwrap();
    }
    w.finish().unwrap();
    let mut reader = RunReader::open(&path).unwrap();
    let first = reader.next().unwrap().unwrap();
    assert_eq!(first.log_time_ns(), T0_NS);
    // After the first message only the first chunk or so has been pulled from the file.
    assert!(
        reader.bytes_read() * 20 < reader.file_len(),
        "{} of {} bytes read for one message",
        reader.bytes_read(),
        reader.file_len()
    );
    let mut count = 1;
    let mut last = T0_NS;
    for m in reader.by_ref() {
        let m = m.unwrap();
        assert!(m.log_time_ns() >= last);
        last = m.log_time_ns();
        count += 1;
    }
    // + the static transforms, one per second of log time.
    assert_eq!(count, n + n * 5 / 1000);
    assert_eq!(reader.truncated(), None);
}

#[test]
fn bad_inputs_to_the_writer_are_errors() {
    let path = dir("writer_errors").join("run.mcap");
    let mut w = RunWriter::create(&path).unwrap();
    assert!(matches!(
        w.write_imu(-1, &imu(0)),
        Err(RunError::NegativeTime { t_ns: -1 })
    ));
    for bad in ["", "/x", "x/", "a//b"] {
        assert!(
            matches!(
                w.write_truth_json(bad, T0_NS, &serde_json::json!({})),
                Err(RunError::BadTopic { .. })
            ),
            "{bad:?}"
        );
    }
    w.finish().unwrap();
    let err = RunWriter::create(Path::new("/nonexistent-dir/x.mcap"))
        .err()
        .unwrap();
    assert!(err.to_string().contains("/nonexistent-dir/x.mcap"), "{err}");
}

/// A line protocol `x,y,z\n` of counts, for the regeneration plumbing (the device decoders
/// are tested in their own modules).
struct CountsLines {
    line: Vec<u8>,
}

impl adsim_io::run::RawDecoder for CountsLines {
    fn device(&self) -> Device {
        Device::Mag
    }

    fn decode(&mut self, bytes: &[u8], out: &mut Vec<adsim_io::run::Decoded>) {
        for &b in bytes {
            if b != b'\n' {
                self.line.push(b);
                continue;
            }
            let text = String::from_utf8_lossy(&self.line).to_string();
            self.line.clear();
            let counts: Vec<i16> = text.split(',').filter_map(|s| s.parse().ok()).collect();
            out.push(match counts[..] {
                [x, y, z] => adsim_io::run::Decoded::Mag(MagMessage {
                    field_nt: [x, y, z].map(|c| f64::from(c) * 1e5 / 15_000.0),
                    counts: [x, y, z],
                    saturated: false,
                }),
                _ => adsim_io::run::Decoded::Error {
                    kind: adsim_io::decode::DecodeErrorKind::Framing,
                    detail: format!("bad line {text:?}"),
                },
            });
        }
    }
}

#[test]
fn regeneration_redecodes_raw_and_keeps_the_rest() {
    let d = dir("regenerate");
    let input = d.join("old.mcap");
    let mut w = RunWriter::create(&input).unwrap();
    let mut meta = BTreeMap::new();
    meta.insert("baud".to_string(), "9600".to_string());
    w.put_metadata("device.mag", &meta).unwrap();
    w.attach_json("cal.json", T0_NS, &serde_json::json!({"version": 1}))
        .unwrap();
    w.write_tx(Device::Mag, T0_NS, b"*99C\r").unwrap();
    // Lines split across reads, one garbage line.
    let chunks: [&[u8]; 4] = [b"150,-3", b"00,45\n1,2,", b"3\ngarbage\n", b"7,8,9\n"];
    for (i, c) in chunks.iter().enumerate() {
        let t = T0_NS + i as i64 * 10 * MS;
        w.write_raw(Device::Mag, t, c).unwrap();
        w.write_mag(t, &mag(99)).unwrap(); // what an old, wrong decoder made of it
        w.write_attitude(AttitudeKind::Calibrated, t, &attitude(1))
            .unwrap();
        w.write_log(t, LogLevel::Warning, "decode/mag", "checksum: stale")
            .unwrap();
    }
    w.write_log(T0_NS + 50 * MS, LogLevel::Info, "live", "stopped")
        .unwrap();
    w.write_truth_json("field", T0_NS + 50 * MS, &serde_json::json!({"x": 1}))
        .unwrap();
    w.finish().unwrap();

    let output = d.join("new.mcap");
    let mut decoders: Vec<Box<dyn adsim_io::run::RawDecoder>> =
        vec![Box::new(CountsLines { line: Vec::new() })];
    let summary = adsim_io::run::regenerate_decoded_with(&input, &output, &mut decoders).unwrap();
    assert_eq!(summary.raw_messages, 5);
    assert_eq!(summary.decoded_messages, 3);
    assert_eq!(summary.decode_errors, 1);
    assert_eq!(summary.truncated, None);

    let (got, truncated) = read_all(&output);
    assert_eq!(truncated, None);
    let raws: Vec<Vec<u8>> = got
        .iter()
        .filter_map(|m| match m {
            RunMessage::Raw { bytes, .. } => Some(bytes.clone()),
            _ => None,
        })
        .collect();
    assert_eq!(
        raws,
        chunks.map(<[u8]>::to_vec).to_vec(),
        "raw copied byte for byte"
    );
    let mags: Vec<(i64, [i16; 3])> = got
        .iter()
        .filter_map(|m| match m {
            RunMessage::Mag { log_time_ns, msg } => Some((*log_time_ns, msg.counts)),
            _ => None,
        })
        .collect();
    // Each sample carries the log time of the read that completed it.
    assert_eq!(
        mags,
        vec![
            (T0_NS + 10 * MS, [150, -300, 45]),
            (T0_NS + 20 * MS, [1, 2, 3]),
            (T0_NS + 30 * MS, [7, 8, 9])
        ]
    );
    let logs: Vec<(String, String)> = got
        .iter()
        .filter_map(|m| match m {
            RunMessage::Log { name, message, .. } => Some((name.clone(), message.clone())),
            _ => None,
        })
        .collect();
    assert!(logs.iter().all(|(_, m)| m != "checksum: stale"), "{logs:?}");
    assert!(logs.contains(&("decode/mag".into(), "framing: bad line \"garbage\"".into())));
    assert!(logs.contains(&("live".into(), "stopped".into())));
    assert!(!got.iter().any(|m| matches!(m, RunMessage::Attitude { .. })));
    assert!(
        got.iter().any(
            |m| matches!(m, RunMessage::Truth { topic_suffix, .. } if topic_suffix == "field")
        )
    );
    assert!(got.iter().any(|m| matches!(m, RunMessage::Tx { .. })));
    assert_eq!(
        RunReader::metadata(&output).unwrap()[0].entries["baud"],
        "9600"
    );
    assert_eq!(RunReader::attachments(&output).unwrap()[0].name, "cal.json");
    // Log times stay in order.
    let times: Vec<i64> = got.iter().map(RunMessage::log_time_ns).collect();
    assert!(times.windows(2).all(|w| w[0] <= w[1]), "{times:?}");
}

#[test]
fn regeneration_with_the_device_decoders() {
    use adsim_io::hmr2300::{MagSample, encode_ascii};
    use adsim_io::xbow::{ImuConfig, ImuPacket, encode_packet};

    let d = dir("regenerate_devices");
    let input = d.join("old.mcap");
    let mut rng = StdRng::seed_from_u64(12);
    let mut mag_stream = Vec::new();
    let mut samples = Vec::new();
    // Anywhere in the range, with steps a real field can make (the decoder refuses lines that
    // jump further than its plausibility bound, 5000 counts at an unknown rate).
    let base: [i16; 3] = [0; 3].map(|_| rng.random_range(-18_000..18_000));
    for _ in 0..60 {
        let s = MagSample {
            counts: base.map(|b| b + rng.random_range(-1_400..1_400)),
        };
        samples.push(s);
        mag_stream.extend_from_slice(&encode_ascii(&s));
    }
    let mut imu_stream = Vec::new();
    let mut packets = Vec::new();
    for i in 0..30u16 {
        let p = ImuPacket {
            rate_raw: [0; 3].map(|_| rng.random_range(-3000..3000)),
            accel_raw: [0; 3].map(|_| rng.random_range(-3000..3000)),
            temp_raw: 1500,
            counter: 60_000 - i,
        };
        packets.push(p);
        imu_stream.extend_from_slice(&encode_packet(&p));
        if i == 10 {
            imu_stream.extend_from_slice(b"\x13\x37junk"); // bytes the decoder must drop
        }
    }
    let mut gps_stream = Vec::new();
    for k in 0..4 {
        let f = GpsFix::at(-23.2, -45.86, 610.0, Some(T0_NS + k * 1_000 * MS));
        gps_stream.extend_from_slice(adsim_io::z12::encode_gga(&f, -5.6).as_bytes());
        gps_stream.extend_from_slice(adsim_io::z12::encode_gsa(&f).as_bytes());
    }
    let mut w = RunWriter::create(&input).unwrap();
    // Reads of random sizes, as a port gives them.
    let mut t = T0_NS;
    for stream in [
        (Device::Mag, &mag_stream),
        (Device::Imu, &imu_stream),
        (Device::Gps, &gps_stream),
    ] {
        let mut rest = &stream.1[..];
        while !rest.is_empty() {
            let n = rng.random_range(1..=40).min(rest.len());
            w.write_raw(stream.0, t, &rest[..n]).unwrap();
            rest = &rest[n..];
            t += MS;
        }
    }
    w.finish().unwrap();

    let output = d.join("new.mcap");
    let summary = adsim_io::run::regenerate_decoded(
        &input,
        &output,
        adsim_io::run::RegenerateOptions::default(),
    )
    .unwrap();
    let fixes: Vec<GpsFix> = {
        let (got, _) = read_all(&output);
        got.into_iter()
            .filter_map(|m| match m {
                RunMessage::Fix { fix, .. } => Some(fix),
                _ => None,
            })
            .collect()
    };
    assert!(fixes.len() >= 3, "{fixes:?}");
    for f in &fixes {
        assert!(
            (f.lat_deg + 23.2).abs() < 1e-6 && (f.lon_deg + 45.86).abs() < 1e-6,
            "{f:?}"
        );
    }
    assert_eq!(
        summary.decoded_messages,
        90 + fixes.len() as u64,
        "{summary:?}"
    );
    assert!(summary.decode_errors >= 1, "{summary:?}");
    let (got, _) = read_all(&output);
    let mags: Vec<MagMessage> = got
        .iter()
        .filter_map(|m| match m {
            RunMessage::Mag { msg, .. } => Some(*msg),
            _ => None,
        })
        .collect();
    assert_eq!(mags.len(), 60);
    for (m, s) in mags.iter().zip(&samples) {
        assert_eq!(m.counts, s.counts);
        assert_eq!(m.field_nt, s.field_in_sensor_nt());
    }
    let config = ImuConfig::default();
    let imus: Vec<ImuMessage> = got
        .iter()
        .filter_map(|m| match m {
            RunMessage::Imu { msg, .. } => Some(*msg),
            _ => None,
        })
        .collect();
    assert_eq!(imus.len(), 30);
    for (m, p) in imus.iter().zip(&packets) {
        let s = config.to_sample(p);
        assert_eq!(m.rate_rps, s.rate_rps);
        assert_eq!(m.specific_force_mps2, s.specific_force_mps2);
        assert_eq!(m.counter, p.counter);
    }
    assert!(
        got.iter()
            .any(|m| matches!(m, RunMessage::Log { name, .. } if name == "decode/imu"))
    );
}

/// A magnetometer unplugged while the table turned (the field moved 7900 counts, beyond the
/// plausibility bound of one sample period): after a 3 s pause the first line is a sample,
/// both as recorded and when the raw channel is decoded again, because the clock and not only
/// the bytes bounds how far the field can have moved. The same jump after a 0.1 s pause (a
/// host's read cadence) is still refused as implausible.
#[test]
fn a_magnetometer_turned_while_unplugged_loses_no_sample_after_the_pause() {
    use adsim_io::hmr2300::{MagSample, encode_ascii};
    use adsim_io::run::record::Recorder;
    let before = |k: i16| MagSample {
        counts: [3000 + k, 0, 2500],
    };
    let after = |k: i16| MagSample {
        counts: [-3000 + k, 1200, -2500],
    };
    for (pause_ms, delivered, refused) in [(3_000, 20, 0), (100, 19, 1)] {
        let d = dir(&format!("mag_pause_{pause_ms}"));
        let input = d.join("run.mcap");
        let writer = RunWriter::create(&input).unwrap();
        let mut rec = Recorder::new(writer, adsim_io::xbow::ImuConfig::default(), 6.0);
        let mut t = T0_NS;
        for k in 0..10 {
            rec.rx(Device::Mag, t, &encode_ascii(&before(k))).unwrap();
            t += 20 * MS;
        }
        t += pause_ms * MS;
        for k in 0..10 {
            rec.rx(Device::Mag, t, &encode_ascii(&after(k))).unwrap();
            t += 20 * MS;
        }
        let stats = rec.finish().unwrap();
        let mag = Device::Mag.index();
        assert_eq!(
            (stats.decoded[mag], stats.decode_errors[mag]),
            (delivered, refused),
            "pause {pause_ms} ms: {stats:?}"
        );
        let output = d.join("again.mcap");
        let summary = adsim_io::run::regenerate_decoded(
            &input,
            &output,
            adsim_io::run::RegenerateOptions::default(),
        )
        .unwrap();
        let (got, _) = read_all(&output);
        let counts: Vec<[i16; 3]> = got
            .iter()
            .filter_map(|m| match m {
                RunMessage::Mag { msg, .. } => Some(msg.counts),
                _ => None,
            })
            .collect();
        assert_eq!(
            counts.len() as u64,
            delivered,
            "pause {pause_ms} ms, decoded again: {summary:?}"
        );
        assert_eq!(counts.last(), Some(&after(9).counts));
    }
}
