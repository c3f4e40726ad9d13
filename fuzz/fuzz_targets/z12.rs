//! Fuzz target: the Ashtech Z-12 decoder and fix tracker on arbitrary bytes, fed whole and in
//! chunks whose sizes come from the input. Nothing may panic; the byte accounting must hold
//! (`bytes_in = frame_bytes + dropped_bytes + pending`) and any chunking must give the same
//! sentences. `cargo +nightly fuzz run z12 fuzz/corpus/z12` (see the README).
#![no_main]

use adsim_io::decode::Decoder;
use adsim_io::z12::{FixTracker, Z12Decoder};
use libfuzzer_sys::fuzz_target;

fn run(data: &[u8], chunk: usize) -> Vec<adsim_io::z12::Sentence> {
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
    let st = d.stats();
    assert_eq!(d.pending(), 0);
    assert_eq!(st.bytes_in, data.len() as u64);
    assert_eq!(st.bytes_in, st.frame_bytes + st.dropped_bytes);
    out
}

fuzz_target!(|data: &[u8]| {
    let whole = run(data, usize::MAX);
    let chunk = data.first().map_or(1, |&b| usize::from(b % 17) + 1);
    assert_eq!(run(data, chunk), whole);
});
