//! Frames a weak checksum lets through are refused by their values, counted as drops with a
//! reason, and the byte accounting holds: the IMU400's one-byte checksum matching on random
//! bytes (once in 256 headers: "frames" reading 28 m/s²), HMR2300 binary frames (no
//! checksum) lined up by garbage that ends in 0x0D, and HMR2300 ASCII lines (no checksum
//! either) with a digit changed by line noise.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use adsim_io::decode::{DecodeErrorKind, Decoder, ProtocolError};
use adsim_io::hmr2300::{self, Hmr2300Decoder, MagSample};
use adsim_io::xbow::{self, Imu400Decoder, ImuConfig, ImuPacket, checksum};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

fn accounting<D: Decoder>(d: &D) {
    let s = d.stats();
    assert_eq!(
        s.bytes_in,
        s.frame_bytes + s.dropped_bytes + d.pending() as u64
    );
}

fn at_rest(k: u16) -> ImuPacket {
    ImuPacket {
        rate_raw: [3, -2, 1],
        accel_raw: [12, -7, 10_923],
        temp_raw: 1500 + k % 3,
        counter: 60_000 - 250 * k,
    }
}

/// Random bytes from which the one-byte checksum makes a "packet" at a 0xFF: the case seen
/// in the field. Returns the false packet's bytes and its specific force (m/s²).
fn chance_packet(rng: &mut StdRng, temp_ok: bool) -> ([u8; 18], f64) {
    loop {
        let mut p = [0u8; 18];
        p[0] = 0xFF;
        rng.fill(&mut p[1..17]);
        if temp_ok {
            p[13..15].copy_from_slice(&1510u16.to_be_bytes());
        }
        p[17] = checksum(&p[1..17]);
        let packet = ImuPacket {
            rate_raw: [0; 3],
            accel_raw: [
                i16::from_be_bytes([p[7], p[8]]),
                i16::from_be_bytes([p[9], p[10]]),
                i16::from_be_bytes([p[11], p[12]]),
            ],
            temp_raw: u16::from_be_bytes([p[13], p[14]]),
            counter: 0,
        };
        let f = ImuConfig::default().to_sample(&packet).specific_force_mps2;
        let norm = f.iter().map(|x| x * x).sum::<f64>().sqrt();
        if (25.0..31.0).contains(&norm) && p[1..].iter().all(|&b| b != 0xFF) {
            return (p, norm);
        }
    }
}

#[test]
fn imu_chance_checksum_match_reading_28_mps2_is_refused_with_a_reason() {
    let mut rng = StdRng::seed_from_u64(15);
    for temp_ok in [false, true] {
        let (false_packet, norm) = chance_packet(&mut rng, temp_ok);
        let mut stream = Vec::new();
        for k in 0..5 {
            stream.extend(xbow::encode_packet(&at_rest(k)));
        }
        stream.extend(b"\x13\x37");
        stream.extend(false_packet);
        for k in 5..10 {
            stream.extend(xbow::encode_packet(&at_rest(k)));
        }
        let mut d = Imu400Decoder::new();
        let items: Vec<_> = d.feed(&stream).collect();
        d.finish().for_each(drop);
        accounting(&d);
        let packets: Vec<ImuPacket> = items.iter().filter_map(|i| i.ok()).collect();
        assert_eq!(
            packets,
            (0..10).map(at_rest).collect::<Vec<_>>(),
            "{norm} m/s²"
        );
        let reason = if temp_ok {
            DecodeErrorKind::Implausible
        } else {
            DecodeErrorKind::Range
        };
        let refused: Vec<_> = items
            .iter()
            .filter_map(|i| i.as_ref().err())
            .filter(|e| e.kind() == reason)
            .collect();
        assert_eq!(refused.len(), 1, "{items:?}");
        assert!(
            refused[0].to_string().contains("chance match"),
            "{}",
            refused[0]
        );
        assert_eq!(d.stats().errors_of(reason), 1);
        assert_eq!(d.stats().frame_bytes, 10 * 18);
        assert_eq!(d.stats().dropped_bytes, 2 + 18);
    }
}

#[test]
fn random_bytes_give_almost_no_imu_packets() {
    // 2 MiB of noise: the checksum alone lets ~32 "packets" through.
    let mut rng = StdRng::seed_from_u64(28);
    let mut noise = vec![0u8; 2 << 20];
    rng.fill(&mut noise[..]);
    let mut d = Imu400Decoder::new();
    let delivered = d.feed(&noise).filter(|i| i.is_ok()).count();
    d.finish().for_each(drop);
    accounting(&d);
    let s = d.stats();
    let refused = s.errors_of(DecodeErrorKind::Range) + s.errors_of(DecodeErrorKind::Implausible);
    assert!(refused >= 15, "{refused} refused");
    // The first in-range one has nothing to be compared with; later ones must follow it.
    assert!(
        delivered <= 2,
        "{delivered} packets from noise ({refused} refused)"
    );
}

#[test]
fn imu_reacquires_after_a_real_change_across_a_gap() {
    // The unit is switched off, warms up elsewhere, comes back 20 °C hotter and tilted.
    let mut stream = Vec::new();
    for k in 0..3 {
        stream.extend(xbow::encode_packet(&at_rest(k)));
    }
    let hot = |k: u16| ImuPacket {
        accel_raw: [-10_923, 0, 0],
        temp_raw: 1900 + k,
        ..at_rest(k)
    };
    for k in 0..4 {
        stream.extend(xbow::encode_packet(&hot(k)));
    }
    let mut d = Imu400Decoder::new();
    let packets: Vec<ImuPacket> = d.feed(&stream).filter_map(Result::ok).collect();
    accounting(&d);
    // One packet is the price of telling a change from garbage.
    assert_eq!(packets.len(), 6);
    assert_eq!(&packets[3..], &[hot(1), hot(2), hot(3)]);
    assert_eq!(d.stats().errors_of(DecodeErrorKind::Implausible), 1);
}

fn field(k: i32) -> MagSample {
    // A table turning slowly: the horizontal field rotates, 50 samples/s.
    let a = f64::from(k) * 0.02;
    MagSample {
        counts: [(3000.0 * a.cos()) as i16, (3000.0 * a.sin()) as i16, 2500],
    }
}

#[test]
fn hmr_binary_garbage_ending_in_cr_makes_no_false_frame() {
    let mut rng = StdRng::seed_from_u64(2300);
    let mut false_frames_possible = 0;
    for trial in 0..200 {
        let mut stream = Vec::new();
        let mut sent = Vec::new();
        for k in 0..40 {
            let s = field(k + trial * 40);
            stream.extend(hmr2300::encode_binary(&s));
            sent.push(s);
            if k == 20 {
                // Garbage lined up with the frames after it: its last byte is a CR.
                let n = rng.random_range(1..12);
                let mut g = vec![0u8; n];
                rng.fill(&mut g[..]);
                g[n - 1] = b'\r';
                stream.extend(g);
                false_frames_possible += 1;
            }
        }
        let mut d = Hmr2300Decoder::new();
        let items: Vec<_> = d.feed(&stream).collect();
        let items: Vec<_> = items.into_iter().chain(d.finish()).collect();
        accounting(&d);
        let got: Vec<MagSample> = items
            .iter()
            .filter_map(|i| i.as_ref().ok().map(|f| f.sample))
            .collect();
        for g in &got {
            assert!(
                sent.contains(g),
                "trial {trial}: false frame {g:?}\n{items:?}"
            );
        }
        // No real frame is lost beyond the ones the garbage touches (alignment is re-proven
        // over three frames).
        assert!(
            got.len() >= sent.len() - 3,
            "trial {trial}: {} of {}",
            got.len(),
            sent.len()
        );
    }
    assert_eq!(false_frames_possible, 200);
}

#[test]
fn hmr_implausible_frame_is_named() {
    let mut stream = Vec::new();
    for k in 0..10 {
        stream.extend(hmr2300::encode_binary(&field(k)));
    }
    // Six garbage bytes and a CR: a 7-byte "frame" the CR after it confirms.
    stream.extend([0x80, 0x01, 0x7F, 0x10, 0x00, 0x00, b'\r']);
    for k in 10..20 {
        stream.extend(hmr2300::encode_binary(&field(k)));
    }
    let mut d = Hmr2300Decoder::new();
    let mut items: Vec<_> = d.feed(&stream).collect();
    items.extend(d.finish());
    let errors: Vec<_> = items.iter().filter_map(|i| i.as_ref().err()).collect();
    // The false frame's first byte (refused, with the reason), then the rest of the garbage.
    assert_eq!(errors.len(), 2, "{errors:?}");
    assert_eq!(errors[0].kind(), DecodeErrorKind::Implausible);
    assert_eq!(d.stats().dropped_bytes, 7);
    assert!(
        errors[0].to_string().contains("jumps from"),
        "{}",
        errors[0]
    );
    assert_eq!(items.iter().filter(|i| i.is_ok()).count(), 20);
}

fn ascii_stream(samples: &[MagSample]) -> Vec<u8> {
    samples.iter().flat_map(hmr2300::encode_ascii).collect()
}

/// Decodes `stream` with the rate set: (samples delivered, implausible drops).
fn decode_ascii(
    stream: &[u8],
    rate: Option<u16>,
) -> (Vec<MagSample>, Vec<hmr2300::Hmr2300Error>, Hmr2300Decoder) {
    let mut d = Hmr2300Decoder::new();
    d.set_sample_rate(rate);
    let mut items: Vec<_> = d.feed(stream).collect();
    items.extend(d.finish());
    accounting(&d);
    let mut got = Vec::new();
    let mut errors = Vec::new();
    for i in items {
        match i {
            Ok(f) => got.push(f.sample),
            Err(e) => errors.push(e),
        }
    }
    (got, errors, d)
}

#[test]
fn hmr_ascii_bound_is_the_fields_step_in_one_period() {
    let mut d = Hmr2300Decoder::new();
    assert_eq!(d.max_field_step_counts(), hmr2300::MAX_FIELD_JUMP_COUNTS);
    for (rate, counts) in [(10, 5000), (50, 1000), (100, 500), (154, 324), (1, 5000)] {
        d.set_sample_rate(Some(rate));
        assert_eq!(d.max_field_step_counts(), counts, "{rate} sps");
    }
    d.set_sample_rate(None);
    assert_eq!(d.max_field_step_counts(), 5000);
}

#[test]
fn hmr_ascii_line_with_a_digit_changed_is_refused_with_a_reason() {
    let sent: Vec<MagSample> = (0..20).map(field).collect();
    let mut stream = ascii_stream(&sent);
    // Line 10's X thousands digit (the field is 3000 · cos(0.2) ≈ 2940 counts: "  2,940";
    // the line before read 2951)
    // turned into an 8 by the line: still a well-formed line, 6000 counts off.
    let line = 10 * hmr2300::ASCII_FRAME_LEN;
    assert_eq!(
        stream[line + 2],
        b'2',
        "{:?}",
        String::from_utf8_lossy(&stream[line..line + 28])
    );
    stream[line + 2] = b'8';
    for rate in [None, Some(50)] {
        let (got, errors, d) = decode_ascii(&stream, rate);
        let expected: Vec<MagSample> = sent
            .iter()
            .enumerate()
            .filter(|&(k, _)| k != 10)
            .map(|(_, s)| *s)
            .collect();
        assert_eq!(got, expected, "rate {rate:?}");
        assert_eq!(errors.len(), 1, "{errors:?}");
        assert_eq!(errors[0].kind(), DecodeErrorKind::Implausible);
        let message = errors[0].to_string();
        assert!(
            message.contains("ASCII line at offset 280")
                && message.contains("X jumps from 2951 to 8940"),
            "{message}"
        );
        assert_eq!(d.stats().errors_of(DecodeErrorKind::Implausible), 1);
        assert_eq!(d.stats().dropped_bytes, 28);
    }
    // 2000 counts off (2 → 4): beyond one period of the fastest turn at 50 samples/s, not
    // beyond one at 10 (the bound when the rate is not known).
    let mut stream = ascii_stream(&sent);
    stream[line + 2] = b'4';
    let (got, _, _) = decode_ascii(&stream, None);
    assert_eq!(got.len(), 20, "a 5000-count bound lets it through");
    let (got, errors, _) = decode_ascii(&stream, Some(50));
    assert_eq!((got.len(), errors.len()), (19, 1), "{errors:?}");
}

#[test]
fn hmr_ascii_reacquires_after_a_real_change_across_a_gap() {
    // The unit is moved while the stream is down (a replugged cable): the first line after
    // the gap is refused, the next, close to it, re-acquires.
    let mut sent: Vec<MagSample> = (0..10).map(field).collect();
    let moved = |k: i32| MagSample {
        counts: [-3000 + k as i16, 1200, -2500],
    };
    sent.extend((0..10).map(moved));
    let (got, errors, _) = decode_ascii(&ascii_stream(&sent), Some(50));
    assert_eq!(errors.len(), 1, "{errors:?}");
    assert_eq!(&got[..10], &sent[..10]);
    assert_eq!(&got[10..], &sent[11..]);
}

/// Line noise as the emulator plays it (1–4 bytes of a line overwritten with random bytes) on
/// a fast turn: no clean line is refused, and a line the noise made that gets through is
/// within the bound of the truth (it differs from the last sample by no more than a real step
/// can); with the rate known fewer get through.
#[test]
fn hmr_ascii_line_noise_gets_through_only_within_the_bound() {
    let mut rng = StdRng::seed_from_u64(2301);
    // 180°/s at 50 samples/s in a 0.5 G horizontal field: 3.6° a sample, 470 counts.
    let n = 5000;
    let turn = |k: usize| {
        let a = k as f64 * 3.6f64.to_radians();
        MagSample {
            counts: [(7500.0 * a.cos()) as i16, (7500.0 * a.sin()) as i16, 2500],
        }
    };
    let sent: Vec<MagSample> = (0..n).map(turn).collect();
    let clean = ascii_stream(&sent);
    for rate in [None, Some(50)] {
        let (got, errors, _) = decode_ascii(&clean, rate);
        assert_eq!(
            (got.len(), errors.len()),
            (n, 0),
            "a clean fast turn at rate {rate:?}"
        );
    }
    let mut noisy = clean.clone();
    let mut hit = Vec::new();
    for k in 0..n {
        if rng.random_bool(0.3) {
            hit.push(k);
            for _ in 0..rng.random_range(1..=4) {
                let at =
                    k * hmr2300::ASCII_FRAME_LEN + rng.random_range(0..hmr2300::ASCII_FRAME_LEN);
                noisy[at] = rng.random();
            }
        }
    }
    let mut passed = Vec::new();
    for rate in [None, Some(50u16)] {
        let (got, errors, d) = decode_ascii(&noisy, rate);
        let bound = f64::from(d.max_field_step_counts()) + 470.0 * 2.0;
        let mut noise = 0;
        for g in &got {
            if sent.contains(g) {
                continue;
            }
            noise += 1;
            // The nearest true sample: the noise moved it by at most the bound (plus the
            // turn between the last sample and this one).
            let err = sent
                .iter()
                .map(|s| {
                    (0..3)
                        .map(|a| (f64::from(g.counts[a]) - f64::from(s.counts[a])).powi(2))
                        .sum::<f64>()
                        .sqrt()
                })
                .fold(f64::INFINITY, f64::min);
            assert!(
                err <= bound,
                "rate {rate:?}: a noise sample {err:.0} counts off (bound {bound})"
            );
        }
        let refused = errors
            .iter()
            .filter(|e| e.kind() == DecodeErrorKind::Implausible)
            .count();
        println!(
            "rate {rate:?}: {} lines hit, {} delivered, {noise} of them noise, {refused} refused as implausible",
            hit.len(),
            got.len()
        );
        assert!(
            got.len() >= n - hit.len() - 10,
            "clean lines lost at rate {rate:?}"
        );
        passed.push(noise);
    }
    assert!(
        passed[1] < passed[0],
        "the known rate lets fewer noise lines through: {passed:?}"
    );
}

/// The simulator's fastest vehicles (the table slewing and spinning at up to 30°/s, the car
/// cornering round its block) never trip the HMR2300's plausibility check at the rate the run
/// was recorded at: every line the unit sent is a sample, on seeds nobody tuned on.
#[test]
fn hmr_the_fastest_simulated_motion_never_trips_the_check() {
    use adsim_io::sim::{Scenario, SimOptions, simulate};
    let dir = std::path::PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("plausibility");
    std::fs::create_dir_all(&dir).unwrap();
    for (scenario, seed) in [
        (Scenario::TableSlew, 41),
        (Scenario::StreetDynamic, 42),
        (Scenario::Table, 43),
    ] {
        let path = dir.join(format!("{}.mcap", scenario.name()));
        let options = SimOptions {
            duration_s: Some(240.0),
            seed,
            ..SimOptions::new(scenario)
        };
        let summary = simulate(&options, &path, &mut |_| {}).unwrap();
        let mag = adsim_io::run::Device::Mag.index();
        assert_eq!(
            (
                summary.record.decoded[mag],
                summary.record.decode_errors[mag]
            ),
            (summary.frames[0], 0),
            "{}: lines sent {}",
            scenario.name(),
            summary.frames[0]
        );
        // And told the decoder its rate (what `regenerate` reads back).
        let meta = adsim_io::run::RunReader::metadata(&path).unwrap();
        let run = meta.iter().find(|m| m.name == "run").unwrap();
        assert_eq!(
            run.entries.get("mag_rate_sps").map(String::as_str),
            Some("50")
        );
        std::fs::remove_file(&path).unwrap();
    }
}
