//! Property tests of the Z-12 decoder: random valid sentence streams (our encoders' GGA, GSA,
//! RMC, ZDA, `$PASHR,POS`, binary PBN, ACK/NAK) cut at random points, with random garbage
//! inserted, decode to exactly the encoded sentences except those the garbage touched, and
//! the byte accounting adds up. Encoded fixes decode back to their values within the
//! sentences' resolution.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use adsim_io::decode::Decoder;
use adsim_io::z12::{
    FixTracker, GpsFix, Pbn, Sentence, Z12Decoder, encode, encode_gga, encode_gsa_with_prns,
    encode_pashr_pos, encode_rmc,
};
use proptest::prelude::*;

/// 1992-01-01 .. 2030-01-01, ns.
const T0_NS: i64 = 694_224_000_000_000_000;
const T1_NS: i64 = 1_893_456_000_000_000_000;

fn fix_strategy() -> impl Strategy<Value = GpsFix> {
    (
        (-89.9f64..89.9, -179.9f64..179.9, -100.0f64..8000.0),
        (T0_NS / 10_000_000..T1_NS / 10_000_000),
        (0.5f64..30.0, 0.5f64..20.0, 0.5f64..20.0),
        (
            0u8..=12,
            prop_oneof![Just(0u8), Just(1), Just(2), Just(4), Just(5)],
        ),
        proptest::option::of((-30.0f64..30.0, -30.0f64..30.0, -5.0f64..5.0)),
    )
        .prop_map(|((lat, lon, h), t_cs, (p, hd, v), (sats, q), vel)| {
            let mut f = GpsFix::at(lat, lon, h, Some(t_cs * 10_000_000));
            f.pdop = Some(p);
            f.hdop = Some(hd);
            f.vdop = Some(v);
            f.satellites = Some(sats);
            f.quality = q;
            f.velocity_ned_mps = vel.map(|(n, e, d)| [n, e, d]);
            f.velocity_down_known = vel.is_some();
            f
        })
}

/// One encoded item of a stream.
fn item_strategy() -> impl Strategy<Value = Vec<u8>> {
    (
        fix_strategy(),
        0u8..8,
        -60.0f64..60.0,
        proptest::collection::vec(1u8..=32, 0..12),
    )
        .prop_map(|(fix, which, sep, prns)| match which {
            0 => encode_gga(&fix, sep).into_bytes(),
            1 => encode_gsa_with_prns(&fix, &prns).into_bytes(),
            2 => encode_rmc(&fix).into_bytes(),
            3 => encode::encode_zda(&fix).into_bytes(),
            4 => encode_pashr_pos(&fix).into_bytes(),
            5 => {
                let v = fix.velocity_ned_mps.unwrap_or([0.1, -0.2, 0.3]);
                Pbn {
                    time_of_week_ms: (fix.time_unix_ns.unwrap() / 1_000_000).rem_euclid(604_800_000)
                        as u32,
                    site: "ADSM".into(),
                    position_ecef_m: adsim_io::z12::pbn::ecef_from_geodetic(
                        fix.lat_deg,
                        fix.lon_deg,
                        fix.height_m,
                    ),
                    clock_offset_m: 12.5,
                    velocity_ecef_mps: adsim_io::z12::pbn::ecef_from_ned(
                        fix.lat_deg,
                        fix.lon_deg,
                        v,
                    ),
                    clock_drift_mps: -0.25,
                    pdop: (fix.pdop.unwrap() * 100.0).round() / 100.0,
                }
                .to_bytes()
                .to_vec()
            }
            6 => b"$PASHR,ACK*3D\r\n".to_vec(),
            _ => b"$PASHR,NAK*30\r\n".to_vec(),
        })
}

/// Garbage that cannot form a sentence or a binary header (no `*`, no `,`) but has `$`, CR,
/// LF, letters, digits and high bytes: it can only be dropped.
fn safe_garbage() -> impl Strategy<Value = Vec<u8>> {
    proptest::collection::vec(
        prop_oneof![
            Just(b'$'),
            Just(b'\r'),
            Just(b'\n'),
            (b'A'..=b'Z'),
            (b'0'..=b'9'),
            (0x80u8..=0xff),
            Just(b'.'),
        ],
        0..40,
    )
}

fn decode_all(bytes: &[u8], cuts: &[usize]) -> (Vec<Sentence>, Z12Decoder) {
    let mut d = Z12Decoder::new();
    let mut out = Vec::new();
    let mut start = 0;
    let mut points: Vec<usize> = cuts.iter().map(|&c| c % (bytes.len() + 1)).collect();
    points.sort_unstable();
    points.push(bytes.len());
    for p in points {
        out.extend(d.feed(&bytes[start..p]).flatten());
        let st = d.stats();
        assert_eq!(
            st.bytes_in,
            st.frame_bytes + st.dropped_bytes + d.pending() as u64
        );
        start = p;
    }
    d.finish();
    while let Some(item) = d.poll() {
        if let Ok(s) = item {
            out.push(s);
        }
    }
    (out, d)
}

fn decode_alone(bytes: &[u8]) -> Sentence {
    let (mut v, d) = decode_all(bytes, &[]);
    assert_eq!(
        d.stats().total_errors(),
        0,
        "{:?}",
        String::from_utf8_lossy(bytes)
    );
    assert_eq!(v.len(), 1);
    v.remove(0)
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    #[test]
    fn garbage_between_sentences_is_dropped_and_nothing_else(
        items in proptest::collection::vec((item_strategy(), safe_garbage()), 1..25),
        cuts in proptest::collection::vec(any::<usize>(), 0..20),
    ) {
        let mut stream = Vec::new();
        let mut expected = Vec::new();
        let (mut sentence_bytes, mut garbage_bytes) = (0u64, 0u64);
        for (item, garbage) in &items {
            stream.extend_from_slice(garbage);
            stream.extend_from_slice(item);
            expected.push(decode_alone(item));
            sentence_bytes += item.len() as u64;
            garbage_bytes += garbage.len() as u64;
        }
        let (got, d) = decode_all(&stream, &cuts);
        prop_assert_eq!(&got, &expected);
        let st = d.stats();
        prop_assert_eq!(st.frames, expected.len() as u64);
        prop_assert_eq!(st.frame_bytes, sentence_bytes);
        prop_assert_eq!(st.dropped_bytes, garbage_bytes);
        prop_assert_eq!(d.pending(), 0);
        // One byte at a time gives the same.
        let (one, _) = decode_all(&stream, &(0..stream.len()).collect::<Vec<_>>());
        prop_assert_eq!(&one, &expected);
    }

    #[test]
    fn garbage_anywhere_loses_only_the_sentences_it_touched(
        items in proptest::collection::vec(item_strategy(), 1..25),
        hits in proptest::collection::vec((any::<usize>(), proptest::collection::vec(any::<u8>(), 1..30)), 0..6),
        cuts in proptest::collection::vec(any::<usize>(), 0..20),
    ) {
        // Insertion points are byte offsets into the clean stream; a sentence is touched when
        // an insertion falls strictly inside it.
        let clean: Vec<u8> = items.concat();
        let mut bounds = Vec::new();
        let mut pos = 0;
        for it in &items {
            bounds.push((pos, pos + it.len()));
            pos += it.len();
        }
        let mut inserts: Vec<(usize, Vec<u8>)> = hits.iter().map(|(p, g)| (p % (clean.len() + 1), g.clone())).collect();
        inserts.sort_by_key(|(p, _)| *p);
        let mut stream = Vec::new();
        let mut last = 0;
        for (p, g) in &inserts {
            stream.extend_from_slice(&clean[last..*p]);
            stream.extend_from_slice(g);
            last = *p;
        }
        stream.extend_from_slice(&clean[last..]);
        let untouched: Vec<Sentence> = items
            .iter()
            .zip(&bounds)
            .filter(|(_, (a, b))| !inserts.iter().any(|(p, _)| p > a && p < b))
            .map(|(it, _)| decode_alone(it))
            .collect();
        let (got, d) = decode_all(&stream, &cuts);
        // The untouched sentences come out, in order.
        let mut k = 0;
        for s in &got {
            if k < untouched.len() && *s == untouched[k] {
                k += 1;
            }
        }
        prop_assert_eq!(k, untouched.len(), "missing untouched sentences");
        let st = d.stats();
        prop_assert_eq!(st.bytes_in, stream.len() as u64);
        prop_assert_eq!(st.bytes_in, st.frame_bytes + st.dropped_bytes);
        if inserts.is_empty() {
            prop_assert_eq!(got.len(), untouched.len());
            prop_assert_eq!(st.dropped_bytes, 0);
        }
    }

    #[test]
    fn arbitrary_bytes_never_panic_and_are_accounted(
        bytes in proptest::collection::vec(any::<u8>(), 0..600),
        cuts in proptest::collection::vec(any::<usize>(), 0..10),
    ) {
        let (_, d) = decode_all(&bytes, &cuts);
        let st = d.stats();
        prop_assert_eq!(st.bytes_in, bytes.len() as u64);
        prop_assert_eq!(st.bytes_in, st.frame_bytes + st.dropped_bytes);
    }

    #[test]
    fn encoded_fixes_decode_to_their_values(fix in fix_strategy(), sep in -60.0f64..60.0) {
        let mut tracker = FixTracker::new(5.0);
        let lines = [encode_gga(&fix, sep), encode_gsa_with_prns(&fix, &[]), encode_rmc(&fix), encode_pashr_pos(&fix)];
        let mut out = Vec::new();
        for l in &lines {
            prop_assert!(l.ends_with("\r\n"));
            prop_assert!(l.len() <= 2 + adsim_io::z12::MAX_SENTENCE_LEN);
            let s = decode_alone(l.as_bytes());
            out.extend(tracker.update(&s));
        }
        out.extend(tracker.finish());
        prop_assert_eq!(out.len(), 1);
        let got = &out[0];
        // 6-decimal minutes: 1e-6' = 1.7e-8°.
        prop_assert!((got.lat_deg - fix.lat_deg).abs() < 1e-8);
        prop_assert!((got.lon_deg - fix.lon_deg).abs() < 1e-8);
        // GGA altitude and separation with 3 decimals; f32 in the nmea crate (7 digits).
        prop_assert!((got.height_m - fix.height_m).abs() < 2e-3, "{} vs {}", got.height_m, fix.height_m);
        // hhmmss.ss.
        prop_assert_eq!(got.time_unix_ns, fix.time_unix_ns);
        for (a, b) in [(got.pdop, fix.pdop), (got.hdop, fix.hdop), (got.vdop, fix.vdop)] {
            prop_assert!((a.unwrap() - b.unwrap()).abs() <= 0.05 + 1e-9);
        }
        prop_assert_eq!(got.satellites, fix.satellites);
        prop_assert_eq!(got.quality, if fix.quality == 0 { 0 } else { fix.quality });
        if let Some(v) = fix.velocity_ned_mps {
            let g = got.velocity_ned_mps.unwrap();
            // Speed to 0.1 kn (0.05 m/s), course to 0.1°, vertical to 0.01 m/s.
            let speed = v[0].hypot(v[1]);
            prop_assert!((g[0].hypot(g[1]) - speed).abs() < 0.03);
            prop_assert!((g[2] - v[2]).abs() < 0.006);
        }
        let usable = fix.quality > 0 && fix.pdop.unwrap() < 4.95;
        if fix.pdop.unwrap() < 4.95 || fix.pdop.unwrap() > 5.05 {
            prop_assert_eq!(got.usable, usable);
        }
    }
}
