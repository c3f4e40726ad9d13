//! The fuzz targets' checks (`fuzz/`, cargo-fuzz on nightly), as plain functions so the
//! committed corpora are replayed on stable by `cargo test` (tests/fuzz_corpus.rs). Each takes
//! the fuzzer's bytes and panics only on a broken invariant; any input must pass.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::io::Write;

use crate::engine::align::{AlignConfig, Aligner};
use crate::engine::calfile::CalFile;
use crate::protocol::decode::Decoder;
use crate::protocol::z12::{
    FixTracker, GpsFix, Z12Decoder, encode::encode_zda, encode_gga, encode_gsa, encode_pashr_pos,
    encode_rmc, parse_line,
};
use crate::run::RunReader;
use adsim_core::attitude::{self, Observation};
use adsim_core::calib::{Input, Magnitudes, Options, Sigmas, calibrate};
use adsim_core::math::Vector3;

fn f64_at(b: &[u8]) -> f64 {
    let mut a = [0u8; 8];
    a[..b.len().min(8)].copy_from_slice(&b[..b.len().min(8)]);
    f64::from_le_bytes(a)
}

fn f(b: &[u8], i: usize) -> f64 {
    f64_at(b.get(i..).unwrap_or(&[]))
}

/// One Z-12 line (`$...*hh`, NMEA or `$PASHR`) through `parse_line`, and the same bytes with a
/// valid checksum appended (so the fields themselves get fuzzed, not just the checksum).
pub fn z12_line(data: &[u8]) {
    let _ = parse_line(0, data, data.len() + 2);
    let body = data.strip_prefix(b"$").unwrap_or(data);
    let sum = body.iter().fold(0u8, |s, &b| s ^ b);
    let mut line = Vec::with_capacity(body.len() + 4);
    line.push(b'$');
    line.extend_from_slice(body);
    line.extend_from_slice(format!("*{sum:02X}").as_bytes());
    if let Ok(s) = parse_line(0, &line, line.len() + 2) {
        let _ = s.type_name();
    }
}

/// The fix tracker fed arbitrary sentence sequences: each input record picks a sentence type
/// and fills a fix's fields (times, positions, DOPs, non-finite values included), encoded by
/// the encoders and decoded back. No panic, and two fixes in a row never share a time (an
/// epoch is yielded once).
pub fn fix_tracker(data: &[u8]) {
    let mut bytes = Vec::new();
    for rec in data.chunks(24) {
        let kind = rec[0];
        let t_ms = u32::from(rec.get(1).copied().unwrap_or(0)) * 100
            + u32::from(rec.get(2).copied().unwrap_or(0)) * 25_600;
        let v = f64_at(rec.get(3..11).unwrap_or(&[]));
        let w = f64_at(rec.get(11..19).unwrap_or(&[]));
        let mut fix = GpsFix::at(v % 90.0, w % 180.0, v, None);
        fix.time_of_day_ms = Some(t_ms % 86_400_000);
        fix.time_unix_ns = Some(1_317_219_255_000_000_000 + i64::from(t_ms) * 1_000_000);
        fix.pdop = Some(w);
        fix.quality = rec.get(19).copied().unwrap_or(1) % 6;
        fix.velocity_ned_mps = (kind & 0x80 != 0).then_some([v, w, v - w]);
        let line = match kind % 6 {
            0 => encode_gga(&fix, w),
            1 => encode_gsa(&fix),
            2 => encode_pashr_pos(&fix),
            3 => encode_rmc(&fix),
            4 => encode_zda(&fix),
            _ => String::from_utf8_lossy(rec).into_owned(),
        };
        bytes.extend_from_slice(line.as_bytes());
    }
    let mut d = Z12Decoder::new();
    let mut t = FixTracker::new(5.0);
    let mut last: Option<u32> = None;
    let mut check = |fix: GpsFix| {
        if let (Some(a), Some(b)) = (last, fix.time_of_day_ms) {
            assert_ne!(a, b, "one epoch yielded twice in a row");
        }
        last = fix.time_of_day_ms.or(last);
    };
    for s in d.feed(&bytes).flatten() {
        if let Some(fix) = t.update(&s) {
            check(fix);
        }
    }
    if let Some(fix) = t.finish() {
        check(fix);
    }
}

/// The aligner fed arbitrary sample sequences (arrival order, times and values arbitrary,
/// non-finite included): no panic, and the open epochs stay within the configured bound.
pub fn align(data: &[u8]) {
    let mut a = Aligner::new(AlignConfig {
        max_pending: 16,
        ..AlignConfig::default()
    });
    let mut t_ns: i64 = 1_317_219_255_000_000_000;
    for rec in data.chunks(33) {
        let dt = i64::from(i16::from_le_bytes([rec[0], *rec.get(1).unwrap_or(&0)]));
        t_ns = t_ns.saturating_add(dt * 1_000_000);
        let v = [f(rec, 1), f(rec, 9), f(rec, 17)];
        match rec.get(25).copied().unwrap_or(0) % 3 {
            0 => {
                let _ = a.push_mag(t_ns, v);
            }
            1 => a.push_imu(t_ns, v, [f(rec, 25), v[0], v[1]]),
            _ => {
                let mut fix = GpsFix::at(v[0], v[1], v[2], Some(t_ns));
                fix.pdop = Some(f(rec, 25));
                a.push_fix(t_ns, &fix);
            }
        }
        while a.pop_epoch().is_some() {}
        assert!(a.open_epochs() <= 16 + 1, "{} open epochs", a.open_epochs());
        let _ = a.reference_now(t_ns);
    }
    let _ = a.stats();
}

/// A file of this process and call in the temp directory: the replay tests run targets on
/// several threads at once.
fn scratch_path(kind: &str) -> std::path::PathBuf {
    static CALLS: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
    let call = CALLS.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    std::env::temp_dir().join(format!(
        "adsim-fuzz-{kind}-{}-{call}.mcap",
        std::process::id()
    ))
}

/// The MCAP run reader on arbitrary bytes and on mutated run files (the seed corpus holds a
/// small simulated run): no panic, bounded memory; every message decodes or is an error.
pub fn run_reader(data: &[u8]) {
    // The reader opens a path, so each input goes through one file of this process, removed
    // again when the input is done: a fuzzer runs millions of inputs and must leave nothing in
    // the temp directory (the campaign points TMPDIR at a tmpfs, so this costs no disk I/O).
    struct Remove(std::path::PathBuf);
    impl Drop for Remove {
        fn drop(&mut self) {
            let _ = std::fs::remove_file(&self.0);
        }
    }
    let path = scratch_path("run");
    let guard = Remove(path);
    {
        let Ok(mut f) = std::fs::File::create(&guard.0) else {
            return;
        };
        if f.write_all(data).is_err() {
            return;
        }
    }
    if let Ok(mut reader) = RunReader::open(&guard.0) {
        let mut n = 0u64;
        for m in reader.by_ref() {
            if let Ok(m) = m {
                let _ = m.log_time_ns();
            }
            n += 1;
            assert!(n <= data.len() as u64, "more messages than bytes");
        }
        let _ = reader.truncated();
    }
}

/// The fuzzer's bytes taken a field at a time (zeros once they run out).
struct Take<'a> {
    data: &'a [u8],
}

impl<'a> Take<'a> {
    fn byte(&mut self) -> Option<u8> {
        let (&b, rest) = self.data.split_first()?;
        self.data = rest;
        Some(b)
    }
    fn bytes(&mut self, most: usize) -> &'a [u8] {
        let n = usize::from(self.byte().unwrap_or(0))
            .min(most)
            .min(self.data.len());
        let (head, rest) = self.data.split_at(n);
        self.data = rest;
        head
    }
    fn text(&mut self, most: usize) -> String {
        String::from_utf8_lossy(self.bytes(most)).into_owned()
    }
    fn u64(&mut self) -> u64 {
        let n = self.data.len().min(8);
        let mut b = [0u8; 8];
        b[..n].copy_from_slice(&self.data[..n]);
        self.data = &self.data[n..];
        u64::from_le_bytes(b)
    }
}

/// The run file's writer (`McapFile`: nothing kept per chunk, the summary's chunk indexes
/// rebuilt from the file at the end) against the `mcap` crate's writer on an arbitrary
/// sequence of the calls a run writer makes — schemas, channels (on unknown schemas too),
/// messages of any size and time (on unknown channels too), metadata, attachments and flushes,
/// with a chunk size from 1 B to 64 KiB: each call gives the same result on both, the files
/// are the same bytes, the crate reads back every message in the order written and its summary
/// counts them, and [`RunReader`] reads them all without calling the file truncated.
///
/// Schema names and topics carry the call's index: `RunWriter` adds each once, and the crate's
/// writer (not ours) hands back the id of an identical record added before. Returns the number
/// of messages read back (0 where the temp directory failed the input).
pub fn mcap_writer(data: &[u8]) -> usize {
    use crate::run::{Calls, McapFile};
    use mcap::records::{MessageHeader, Metadata};
    use mcap::{Attachment, McapError};

    struct Remove(std::path::PathBuf);
    impl Drop for Remove {
        fn drop(&mut self) {
            let _ = std::fs::remove_file(&self.0);
        }
    }
    /// Our writer's I/O errors are the temp directory's, not a finding: the input is skipped.
    fn io<T>(r: &Result<T, McapError>) -> bool {
        matches!(r, Err(McapError::Io(_)))
    }
    fn same<T: PartialEq + std::fmt::Debug>(
        call: usize,
        what: &str,
        ours: &Result<T, McapError>,
        theirs: &Result<T, McapError>,
    ) {
        let agree = match (ours, theirs) {
            (Ok(a), Ok(b)) => a == b,
            (Err(_), Err(_)) => true,
            _ => false,
        };
        assert!(
            agree,
            "call {call} ({what}): ours {ours:?}, the crate's {theirs:?}"
        );
    }

    let mut input = Take { data };
    let chunk_size =
        1 + (u64::from(input.byte().unwrap_or(0)) << 8 | u64::from(input.byte().unwrap_or(0)));
    let path = scratch_path("writer");
    let guard = Remove(path);
    let (Ok(file), Ok(read_back)) = (
        std::fs::File::create(&guard.0),
        std::fs::File::open(&guard.0),
    ) else {
        return 0;
    };
    let Ok(mut ours) = McapFile::create(file, read_back, "adsim fuzz", chunk_size) else {
        return 0;
    };
    let mut buffer = std::io::Cursor::new(Vec::new());
    let mut theirs = mcap::WriteOptions::new()
        .compression(Some(mcap::Compression::Zstd))
        .compression_threads(0)
        .chunk_size(Some(chunk_size))
        .library("adsim fuzz")
        .profile("")
        .create(&mut buffer)
        .expect("the crate's writer on a Vec");
    // What was written: (channel, sequence, log time, publish time, data).
    let mut written: Vec<(u16, u32, u64, u64, Vec<u8>)> = Vec::new();
    let mut call = 0usize;
    while let Some(op) = input.byte() {
        call += 1;
        match op % 8 {
            0 => {
                let name = format!("{}#{call}", input.text(16));
                let schema = input.bytes(64);
                let a = ours.schema(&name, schema);
                if io(&a) {
                    return 0;
                }
                same(call, "schema", &a, &theirs.schema(&name, schema));
            }
            1 => {
                let schema = u16::from(input.byte().unwrap_or(0) % 8);
                let topic = format!("/{}#{call}", input.text(16));
                let a = ours.channel(schema, &topic);
                if io(&a) {
                    return 0;
                }
                same(call, "channel", &a, &theirs.channel(schema, &topic));
            }
            2..=4 => {
                let channel_id = u16::from(input.byte().unwrap_or(0) % 8);
                let sequence = input.u64() as u32;
                let log_time = input.u64();
                let publish_time = log_time ^ u64::from(input.byte().unwrap_or(0));
                // Up to 255 bytes, or 255 times that for a message past a small chunk size.
                let mut payload = input.bytes(255).to_vec();
                if op & 0x80 != 0 {
                    payload = payload.repeat(255);
                }
                let h = MessageHeader {
                    channel_id,
                    sequence,
                    log_time,
                    publish_time,
                };
                let a = ours.message(&h, &payload);
                if io(&a) {
                    return 0;
                }
                let b = theirs.message(&h, &payload);
                same(call, "message", &a, &b);
                if a.is_ok() {
                    written.push((channel_id, sequence, log_time, publish_time, payload));
                }
            }
            5 => {
                let name = input.text(16);
                let (k, v) = (input.text(16), input.text(32));
                let m = Metadata {
                    name,
                    metadata: std::collections::BTreeMap::from([(k, v)]),
                };
                let a = ours.metadata(&m);
                if io(&a) {
                    return 0;
                }
                same(call, "metadata", &a, &theirs.metadata(&m));
            }
            6 => {
                let a = Attachment {
                    log_time: input.u64(),
                    create_time: input.u64(),
                    name: input.text(16),
                    media_type: input.text(16),
                    data: std::borrow::Cow::Borrowed(input.bytes(255)),
                };
                let r = ours.attachment(&a);
                if io(&r) {
                    return 0;
                }
                same(call, "attachment", &r, &theirs.attachment(&a));
            }
            _ => {
                let a = Calls::flush(&mut ours);
                if io(&a) {
                    return 0;
                }
                same(call, "flush", &a, &Calls::flush(&mut theirs));
            }
        }
    }
    let a = Calls::finish(&mut ours);
    if io(&a) {
        return 0;
    }
    same(call + 1, "finish", &a, &Calls::finish(&mut theirs));
    drop(theirs);
    drop(ours);
    let theirs = buffer.into_inner();
    let Ok(file) = std::fs::read(&guard.0) else {
        return 0;
    };
    let first = file.iter().zip(&theirs).position(|(x, y)| x != y);
    assert!(
        first.is_none() && file.len() == theirs.len(),
        "the files differ at byte {first:?} (lengths {} and {})",
        file.len(),
        theirs.len()
    );

    let stream = mcap::MessageStream::new(&file).expect("the crate opens our file");
    let mut n = 0usize;
    for m in stream {
        let m = m.expect("the crate reads every message of our file");
        let (channel, sequence, log_time, publish_time, payload) =
            written.get(n).expect("no more messages than written");
        assert_eq!(
            (
                m.channel.id,
                m.sequence,
                m.log_time,
                m.publish_time,
                &m.data[..]
            ),
            (*channel, *sequence, *log_time, *publish_time, &payload[..]),
            "message {n}"
        );
        n += 1;
    }
    assert_eq!(n, written.len(), "messages read back");
    let summary = mcap::Summary::read(&file)
        .expect("the summary reads")
        .expect("a summary");
    let counted = summary.stats.map(|s| s.message_count);
    assert_eq!(counted, Some(written.len() as u64), "the summary's count");

    let mut reader = RunReader::open(&guard.0).expect("RunReader opens our file");
    let items = reader.by_ref().count();
    assert_eq!(
        items,
        written.len(),
        "RunReader's messages (it stopped: {:?})",
        reader.truncated()
    );
    assert_eq!(reader.truncated(), None, "a finished file is not truncated");
    n
}

/// cal.json: parsing, validation and the model of arbitrary text.
pub fn calfile(data: &[u8]) {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    if let Ok(cal) = CalFile::from_json(text, std::path::Path::new("fuzz.json")) {
        let _ = cal.validate();
        for sensor in [&cal.magnetometer, &cal.accelerometer]
            .into_iter()
            .flatten()
        {
            let _ = sensor.model();
            let _ = sensor.unit();
        }
        let back = cal.to_json();
        let _ = CalFile::from_json(&back, std::path::Path::new("back.json"));
    }
}

/// The ellipsoid calibration on arbitrary samples (finite and non-finite), reference
/// magnitudes and σ: no panic; an Ok result is finite. The path's reference error
/// (`calib::path::path_reference_consider`) then runs on it with 1–8 cells of the path taken
/// from the samples' bits (the first byte's top three bits give the count): no panic, and a σ
/// it adds to never makes one smaller or non-finite.
pub fn calib(data: &[u8]) {
    let Some((&mode, rest)) = data.split_first() else {
        return;
    };
    let values: Vec<f64> = rest
        .chunks_exact(8)
        .map(|c| {
            let v = f64::from_le_bytes(c.try_into().unwrap_or([0; 8]));
            // Half the inputs stay near a sensible scale so the solver gets past its checks.
            if mode & 1 == 0 && v.is_finite() {
                v % 2.0e5
            } else {
                v
            }
        })
        .collect();
    let samples: Vec<[f64; 3]> = values.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect();
    if samples.len() > 4096 {
        return;
    }
    let per: Vec<f64> = values.iter().take(samples.len()).map(|v| v.abs()).collect();
    let reference = match (mode >> 1) % 3 {
        0 => Magnitudes::Constant(50_000.0),
        1 => Magnitudes::Constant(values.first().copied().unwrap_or(0.0)),
        _ if per.len() == samples.len() => Magnitudes::PerSample(&per),
        _ => Magnitudes::Constant(1.0),
    };
    let sigma = match (mode >> 3) % 3 {
        0 => Sigmas::Unknown,
        1 => Sigmas::Constant(values.last().copied().unwrap_or(1.0)),
        _ if per.len() == samples.len() => Sigmas::PerSample(&per),
        _ => Sigmas::Constant(100.0),
    };
    let input = Input {
        samples: &samples,
        reference,
        sigma,
    };
    let mut scratch = vec![0.0; samples.len()];
    if let Ok(mut cal) = calibrate(&input, &Options::default(), &mut scratch) {
        let p = cal.params;
        assert!(p.bias.iter().all(|x| x.is_finite()), "{p:?}");
        use adsim_core::calib::path::{PathCell, path_reference_consider};
        let n_cells = 1 + usize::from(mode >> 5);
        let cells: Vec<u32> = samples
            .iter()
            .map(|s| (s[0].to_bits() % n_cells as u64) as u32)
            .collect();
        let mut sums = vec![PathCell::default(); n_cells];
        if let Ok(Some(added)) =
            path_reference_consider(&input, &Options::default(), &mut cal, &cells, &mut sums)
        {
            for (i, (&after, &before)) in cal.std.iter().zip(&added.std_before).enumerate() {
                if before.is_finite() {
                    assert!(
                        after.is_finite() && after >= before * (1.0 - 1e-6),
                        "parameter {i}: σ {before} -> {after} ({added:?})"
                    );
                }
            }
        }
    }
}

/// The gyro-aided horizontal accelerometer bias (`calib::gyro_accel`) on arbitrary samples and
/// options: no panic; a result has a finite bias and a finite, symmetric covariance with a
/// non-negative diagonal. Odd first bytes give raw samples (any f64, non-finite too; times
/// as read or as sums of their magnitudes); even ones a level vehicle at 20 Hz whose yaw rate
/// and noise come from the bytes (two per sample), so turns, quasi-static nodes and the
/// Gauss–Newton iterations are reached. A first byte with bit 6 set also keeps samples out of
/// the nodes (`gyro_accel_bias_excluding`, as the GPS's accelerating samples are): every
/// sample whose index divided by 7 is a multiple of the byte's top two bits plus 2. Returns
/// the result's windows with a turn (0 without a result).
pub fn gyro_accel(data: &[u8]) -> usize {
    use adsim_core::calib::gyro_accel::{GyroAccelOptions, gyro_accel_bias_excluding};
    let mut input = Take { data };
    let mode = input.byte().unwrap_or(0);
    let mut opts = GyroAccelOptions {
        node_samples: 2 + usize::from(input.byte().unwrap_or(8) % 19),
        window_s: 0.5 + f64::from(input.byte().unwrap_or(60)) * 0.25,
        turn_settle_s: f64::from(input.byte().unwrap_or(6)) * 0.5,
        max_iterations: 1 + usize::from(input.byte().unwrap_or(23) % 24),
        ..GyroAccelOptions::default()
    };
    opts.max_window_s = opts.window_s * 3.0;
    let (mut t, mut accel, mut rate) = (Vec::new(), Vec::new(), Vec::new());
    if mode & 1 == 1 {
        let values: Vec<f64> = input
            .data
            .chunks_exact(8)
            .map(|c| f64::from_le_bytes(c.try_into().unwrap_or([0; 8])))
            .collect();
        let mut clock = 0.0;
        for v in values.chunks_exact(7).take(2000) {
            clock = if mode & 2 == 0 {
                v[0]
            } else {
                clock + v[0].abs()
            };
            t.push(clock);
            accel.push([v[1], v[2], v[3]]);
            rate.push([v[4], v[5], v[6]]);
        }
    } else {
        for (i, pair) in input.data.chunks_exact(2).take(4000).enumerate() {
            let (turn, noise) = (pair[0], f64::from(pair[1]) - 127.5);
            t.push(i as f64 * 0.05);
            accel.push([0.2 + noise * 1e-3, -0.1 - noise * 5e-4, -9.8 + noise * 1e-4]);
            let z = if turn < 128 {
                0.0
            } else {
                (f64::from(turn) - 128.0) / 127.0 * 0.8
            };
            rate.push([1e-3 + noise * 1e-5, -1e-3, z]);
        }
    }
    let excluded: Vec<bool> = if mode & 0x40 != 0 {
        let every = usize::from(mode >> 6) + 2;
        (0..t.len()).map(|i| (i / 7) % every == 0).collect()
    } else {
        Vec::new()
    };
    if let Some(r) = gyro_accel_bias_excluding(&t, &accel, &rate, &excluded, 0.05, &opts) {
        assert!(
            r.accel_bias_xy
                .iter()
                .chain(&r.gyro_bias_rps)
                .all(|x| x.is_finite()),
            "{r:?}"
        );
        let c = r.covariance;
        assert!(c.iter().all(|x| x.is_finite()), "{c:?}");
        assert!((0..5).all(|i| c[(i, i)] >= 0.0), "{c:?}");
        assert!(
            (c - c.transpose())
                .iter()
                .all(|x| x.abs() <= 1e-9 * c.norm()),
            "{c:?}"
        );
        return r.turn_windows;
    }
    0
}

/// QUEST, the q-method and QUEST's covariance on arbitrary observations (finite and
/// non-finite, zero vectors, zero or negative weights): no panic; an Ok attitude is a finite
/// unit quaternion.
pub fn quest(data: &[u8]) {
    let v: Vec<f64> = data
        .chunks_exact(8)
        .map(|c| f64::from_le_bytes(c.try_into().unwrap_or([0; 8])))
        .collect();
    let obs: Vec<Observation> = v
        .chunks_exact(8)
        .take(16)
        .map(|c| Observation {
            body: Vector3::new(c[0], c[1], c[2]),
            reference: Vector3::new(c[3], c[4], c[5]),
            weight: c[6],
            sigma_rad: c[7],
        })
        .collect();
    if let Ok(s) = attitude::quest(&obs) {
        let q = s.ned_from_body.quaternion();
        assert!(q.coords.iter().all(|x| x.is_finite()), "{s:?}");
        assert!((q.norm() - 1.0).abs() < 1e-6, "{s:?}");
    }
    let _ = attitude::q_method(&obs);
    let _ = attitude::quest_covariance(&obs);
}

/// The multiplicative EKF and the RTS smoother on arbitrary rows (times, gyro, accelerometer and
/// magnetometer samples, finite and non-finite, any magnitude) with and without a reference
/// field: no panic; every estimate of an initialised filter is a finite unit quaternion with
/// a finite bias and covariance, before and after smoothing. Returns the number of rows the
/// filter was initialised at (the seeds must reach it).
pub fn filter(data: &[u8]) -> usize {
    use adsim_core::filter::{FilterConfig, Mekf, smooth};
    let Some((&mode, rest)) = data.split_first() else {
        return 0;
    };
    let reference = match mode % 4 {
        0 => None,
        1 => Some(Vector3::new(22_000.0, 1_800.0, 42_000.0)),
        _ => Some(Vector3::new(f(rest, 0), f(rest, 8), f(rest, 16))),
    };
    let Ok(mut mekf) = Mekf::new(FilterConfig::default(), reference) else {
        return 0;
    };
    // A row: 2 bytes of time step, 1 byte of which sensors, 9 values. Values near a sensible
    // scale for half the inputs (so the filter initialises and the updates run), raw for the
    // rest (huge, tiny, subnormal, NaN, ±inf).
    let sane = mode & 4 == 0;
    let value = |rec: &[u8], i: usize, scale: f64| {
        let v = f(rec, 3 + 8 * i);
        if sane && v.is_finite() { v % scale } else { v }
    };
    let mut t_s = 0.0f64;
    let mut records = Vec::new();
    let mut rows = Vec::new();
    let check = |q: &adsim_core::math::UnitQuaternion<f64>,
                 b: &Vector3<f64>,
                 p: &adsim_core::filter::Matrix6,
                 what: &str| {
        assert!(
            q.coords.iter().all(|x| x.is_finite()),
            "{what}: attitude {q:?}"
        );
        assert!(
            (q.norm() - 1.0).abs() < 1e-6,
            "{what}: attitude norm {}",
            q.norm()
        );
        assert!(b.iter().all(|x| x.is_finite()), "{what}: bias {b:?}");
        assert!(p.iter().all(|x| x.is_finite()), "{what}: covariance {p:?}");
    };
    for rec in data.get(1..).unwrap_or(&[]).chunks(3 + 9 * 8).take(512) {
        let dt = u16::from_le_bytes([rec[0], rec.get(1).copied().unwrap_or(0)]);
        let which = rec.get(2).copied().unwrap_or(0);
        // Steps of 0.1 ms to 6.5 s; bit 3 of `which` sends the time backwards.
        let step = f64::from(dt) * 1e-4;
        t_s = if which & 8 != 0 {
            t_s - step
        } else {
            t_s + step
        };
        let v3 = |k: usize, scale: f64| {
            Vector3::new(
                value(rec, 3 * k, scale),
                value(rec, 3 * k + 1, scale),
                value(rec, 3 * k + 2, scale),
            )
        };
        let gyro = (which & 1 != 0).then(|| v3(0, 10.0));
        let accel = (which & 2 != 0).then(|| {
            // 9.8 m/s² along a direction that varies: the filter initialises.
            let a = v3(1, 20.0);
            if sane && which & 16 != 0 {
                a.try_normalize(1e-9).map_or(a, |u| u * 9.8)
            } else {
                a
            }
        });
        let mag = (which & 4 != 0).then(|| v3(2, 60_000.0));
        match mekf.step(t_s, gyro, accel, mag) {
            Ok(record) => {
                rows.push(adsim_core::filter::Row {
                    t_s,
                    gyro_rps: gyro,
                    specific_force_mps2: accel,
                    mag,
                    accel_reference_sigma_mps2: 0.0,
                });
                if record.initialised {
                    check(
                        &record.ned_from_body,
                        &record.gyro_bias_rps,
                        &record.covariance,
                        "step",
                    );
                }
                records.push(record);
            }
            Err(_) => continue,
        }
        if let Some(s) = mekf.state() {
            check(&s.ned_from_body, &s.gyro_bias_rps, &s.covariance, "state");
        }
    }
    smooth(&mut records);
    for r in records.iter().filter(|r| r.initialised) {
        check(
            &r.ned_from_body,
            &r.gyro_bias_rps,
            &r.covariance,
            "smoothed",
        );
    }
    // the smoother's second pass over the same rows
    let mut gravity = vec![None; records.len()];
    if adsim_core::filter::second_pass(
        FilterConfig::default(),
        reference,
        adsim_core::filter::ConstantErrors::default(),
        |i| rows[i],
        &mut records,
        &mut gravity,
    )
    .is_ok()
    {
        for r in records.iter().filter(|r| r.initialised) {
            check(
                &r.ned_from_body,
                &r.gyro_bias_rps,
                &r.covariance,
                "second pass",
            );
        }
    }
    records.iter().filter(|r| r.initialised).count()
}
