//! Z-12 decode throughput (MB/s) on the AC12 captures replayed: the decoder alone, and the
//! decoder plus the fix tracker. The device sends ~1 kB/s, so a day of logs is ~90 MB.
//!
//! `cargo bench --bench decode_z12 -- --warm-up-time 1 --measurement-time 3`

use adsim_io::decode::Decoder;
use adsim_io::z12::{FixTracker, Z12Decoder};
use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use std::hint::black_box;

fn capture(name: &str) -> Vec<u8> {
    let path = format!(
        "{}/crates/adsim-io/tests/data/z12/{name}",
        env!("CARGO_MANIFEST_DIR")
    );
    std::fs::read(&path).unwrap_or_else(|e| panic!("{path}: {e}"))
}

/// About 1 MB of a capture repeated, header comments and all.
fn replay(name: &str) -> Vec<u8> {
    let one = capture(name);
    let mut out = Vec::with_capacity(1 << 20);
    while out.len() < 1 << 20 {
        out.extend_from_slice(&one);
    }
    out
}

fn bench(c: &mut Criterion) {
    let mut g = c.benchmark_group("decode_z12");
    for name in ["ac12.log", "ac12_binary.log"] {
        let bytes = replay(name);
        g.throughput(Throughput::Bytes(bytes.len() as u64));
        g.bench_function(format!("decoder/{name}"), |b| {
            b.iter(|| {
                let mut d = Z12Decoder::new();
                let n = d.feed(black_box(&bytes)).filter(|r| r.is_ok()).count();
                black_box(n)
            })
        });
        g.bench_function(format!("decoder+tracker/{name}"), |b| {
            b.iter(|| {
                let mut d = Z12Decoder::new();
                let mut t = FixTracker::new(5.0);
                let mut fixes = 0usize;
                for s in d.feed(black_box(&bytes)).flatten() {
                    fixes += usize::from(t.update(&s).is_some());
                }
                black_box(fixes)
            })
        });
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
