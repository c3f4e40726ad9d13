//! Replays the `z12` fuzz target's seed corpus (fuzz/corpus/z12) on stable Rust, with the
//! target's checks: no panic, byte accounting, chunking-independence.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use adsim_io::decode::Decoder;
use adsim_io::z12::command::Reply;
use adsim_io::z12::{FixTracker, Sentence, Z12Decoder};

fn run(data: &[u8], chunk: usize) -> Vec<Sentence> {
    let mut d = Z12Decoder::new();
    let mut t = FixTracker::new(5.0);
    let mut out = Vec::new();
    for c in data.chunks(chunk.max(1)) {
        for s in d.feed(c).flatten() {
            let _ = t.update(&s);
            out.push(s);
        }
        let st = d.stats();
        assert_eq!(
            st.bytes_in,
            st.frame_bytes + st.dropped_bytes + d.pending() as u64
        );
    }
    d.finish();
    while let Some(item) = d.poll() {
        if let Ok(s) = item {
            out.push(s);
        }
    }
    let _ = t.finish();
    assert_eq!(d.pending(), 0);
    assert_eq!(d.stats().bytes_in, data.len() as u64);
    out
}

fn corpus() -> Vec<(String, Vec<u8>)> {
    let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/../../fuzz/corpus/z12");
    let mut files: Vec<_> = std::fs::read_dir(dir)
        .unwrap_or_else(|e| panic!("{dir}: {e}"))
        .map(|e| e.unwrap().path())
        .collect();
    files.sort();
    files
        .into_iter()
        .map(|p| (p.display().to_string(), std::fs::read(&p).unwrap()))
        .collect()
}

#[test]
fn seed_corpus_replays_cleanly() {
    let seeds = corpus();
    assert!(seeds.len() >= 5);
    for (name, data) in &seeds {
        let whole = run(data, usize::MAX);
        for chunk in [1, 3, 17] {
            assert_eq!(run(data, chunk), whole, "{name} chunk {chunk}");
        }
        // Truncated and bit-flipped variants too.
        for cut in [data.len() / 3, data.len() / 2] {
            run(&data[..cut], 5);
        }
        let mut flipped = data.clone();
        for k in (0..flipped.len()).step_by(37) {
            flipped[k] ^= 0x5a;
        }
        run(&flipped, 7);
    }
}

#[test]
fn replies_seed_holds_ack_nak_and_rid() {
    let data = std::fs::read(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../fuzz/corpus/z12/replies.nmea"
    ))
    .unwrap();
    let replies: Vec<Reply> = run(&data, 1)
        .iter()
        .filter_map(Reply::from_sentence)
        .collect();
    assert_eq!(replies.len(), 3);
    assert_eq!(replies[0], Reply::Ack);
    assert_eq!(replies[1], Reply::Nak);
    let Reply::Rid(rid) = &replies[2] else {
        panic!("{replies:?}")
    };
    assert_eq!(rid.receiver_type, "ZX");
    assert_eq!(rid.fields, ["ZX", "00", "BQ00", "UC00"]);
}
