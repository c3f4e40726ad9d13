//! Decode throughput of the HMR2300 (ASCII, binary) and IMU400 decoders, MB/s.
//!
//! `cargo bench --bench decode_hmr_imu -- --warm-up-time 1 --measurement-time 3`
//!
//! The devices deliver at most a few kB/s (HMR2300 binary at 154 sps: 1.1 kB/s), so a day of
//! logs is ~100 MB: the point is that replaying it takes seconds.

use adsim_io::decode::Decoder;
use adsim_io::hmr2300::{self, Hmr2300Decoder, MagSample};
use adsim_io::xbow::{self, Imu400Decoder, ImuPacket};
use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use std::hint::black_box;

const STREAM_BYTES: usize = 1 << 20;

fn mag_samples(rng: &mut StdRng) -> impl Iterator<Item = MagSample> + '_ {
    std::iter::repeat_with(move || MagSample {
        counts: [
            rng.random_range(-30_000..=30_000),
            rng.random_range(-30_000..=30_000),
            rng.random_range(-30_000..=30_000),
        ],
    })
}

fn stream_of<F: Fn(&mut StdRng) -> Vec<u8>>(f: F) -> Vec<u8> {
    let mut rng = StdRng::seed_from_u64(7);
    let mut out = Vec::with_capacity(STREAM_BYTES + 64);
    while out.len() < STREAM_BYTES {
        out.extend(f(&mut rng));
    }
    out
}

fn count_frames<D: Decoder>(decoder: &mut D, bytes: &[u8]) -> usize {
    // 4 kB reads, as from a port or a file.
    bytes
        .chunks(4096)
        .map(|c| decoder.feed(c).filter(|r| r.is_ok()).count())
        .sum()
}

fn bench(c: &mut Criterion) {
    let ascii = stream_of(|rng| {
        let s = mag_samples(rng).next().unwrap_or_default();
        hmr2300::encode_ascii(&s).to_vec()
    });
    let binary = stream_of(|rng| {
        let s = mag_samples(rng).next().unwrap_or_default();
        hmr2300::encode_binary(&s).to_vec()
    });
    let imu = stream_of(|rng| {
        xbow::encode_packet(&ImuPacket {
            rate_raw: rng.random(),
            accel_raw: rng.random(),
            temp_raw: rng.random(),
            counter: rng.random(),
        })
        .to_vec()
    });
    let mut group = c.benchmark_group("decode");
    for (name, bytes) in [("hmr2300_ascii", &ascii), ("hmr2300_binary", &binary)] {
        group.throughput(Throughput::Bytes(bytes.len() as u64));
        group.bench_function(name, |b| {
            b.iter(|| count_frames(&mut Hmr2300Decoder::new(), black_box(bytes)))
        });
    }
    group.throughput(Throughput::Bytes(imu.len() as u64));
    group.bench_function("imu400", |b| {
        b.iter(|| count_frames(&mut Imu400Decoder::new(), black_box(&imu)))
    });
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
