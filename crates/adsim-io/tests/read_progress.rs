//! `RunReader`'s progress reports: bytes read of the file size, in steps, finished once at the
//! end, at a drop, or for every reader through the process-wide observer.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use adsim_io::run::{Device, ProgressFn, ReadProgress, RunReader, RunWriter};

#[derive(Clone, Debug, PartialEq, Eq)]
struct Seen {
    path: PathBuf,
    reader_id: u64,
    bytes_read: u64,
    file_len: u64,
    finished: bool,
}

fn recorder() -> (ProgressFn, Arc<Mutex<Vec<Seen>>>) {
    let seen = Arc::new(Mutex::new(Vec::new()));
    let s = Arc::clone(&seen);
    let f: ProgressFn = Arc::new(move |p: &ReadProgress<'_>| {
        s.lock().unwrap().push(Seen {
            path: p.path.to_path_buf(),
            reader_id: p.reader_id,
            bytes_read: p.bytes_read,
            file_len: p.file_len,
            finished: p.finished,
        });
    });
    (f, seen)
}

/// A run of a few MB of incompressible raw bytes (so it spans many progress steps).
fn run_file(dir: &Path) -> PathBuf {
    let path = dir.join("progress.mcap");
    let mut w = RunWriter::create(&path).unwrap();
    let mut x: u64 = 0x9e37_79b9_7f4a_7c15;
    for i in 0..4000i64 {
        let bytes: Vec<u8> = (0..1000)
            .map(|_| {
                x ^= x << 13;
                x ^= x >> 7;
                x ^= x << 17;
                x as u8
            })
            .collect();
        w.write_raw(Device::Mag, 1_000_000_000 + i * 20_000_000, &bytes)
            .unwrap();
    }
    w.finish().unwrap();
    path
}

#[test]
fn progress_is_reported_in_steps_and_finished_once() {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("read_progress");
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let path = run_file(&dir);
    let len = std::fs::metadata(&path).unwrap().len();
    assert!(len > 3_000_000, "{len} bytes");

    // Per reader, read to the end.
    let (f, seen) = recorder();
    let mut reader = RunReader::open(&path).unwrap().with_progress(f);
    let mut n = 0;
    for m in reader.by_ref() {
        m.unwrap();
        n += 1;
    }
    assert_eq!(n, 4000 + 80); // + the static world → ned transform once a second (80 s)
    drop(reader);
    let s = seen.lock().unwrap().clone();
    assert!(s.len() >= 10, "{} reports for {len} bytes", s.len());
    assert!(s.iter().all(|p| p.path == path && p.file_len == len));
    assert!(s.windows(2).all(|w| w[0].bytes_read <= w[1].bytes_read));
    assert!(s.windows(2).all(|w| w[0].reader_id == w[1].reader_id));
    // Not per message: steps of at least 256 KiB between reports.
    for w in s[..s.len() - 1].windows(2) {
        assert!(w[1].bytes_read - w[0].bytes_read >= 256 << 10, "{w:?}");
    }
    let last = s.last().unwrap();
    assert!(last.finished && last.bytes_read == len, "{last:?}");
    assert_eq!(
        s.iter().filter(|p| p.finished).count(),
        1,
        "dropping after the end reports nothing more"
    );

    // A reader dropped midway says it is finished, where it stopped.
    let (f, seen) = recorder();
    let mut reader = RunReader::open(&path).unwrap().with_progress(f);
    for _ in 0..100 {
        reader.next().unwrap().unwrap();
    }
    drop(reader);
    let s = seen.lock().unwrap().clone();
    let last = s.last().unwrap();
    assert!(last.finished && last.bytes_read < len, "{last:?}");

    // The process-wide observer sees every reader opened while it is set, each its own id.
    let (f, seen) = recorder();
    RunReader::set_progress_observer(Some(f));
    let a = RunReader::open(&path).unwrap().count();
    let b = RunReader::open(&path).unwrap().count();
    RunReader::set_progress_observer(None);
    let c = RunReader::open(&path).unwrap().count();
    assert_eq!((a, b, c), (4080, 4080, 4080));
    let s = seen.lock().unwrap().clone();
    let mut ids: Vec<u64> = s.iter().map(|p| p.reader_id).collect();
    ids.dedup();
    assert_eq!(ids.len(), 2, "two readers observed, the third not: {ids:?}");
    assert_eq!(s.iter().filter(|p| p.finished).count(), 2);
}
