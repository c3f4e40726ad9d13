//! The real Ashtech captures of gpsd's regression suite (tests/data/z12, BSD-2-Clause) against
//! gpsd's own decodes (`.chk`): positions, times, heights and DOPs; the binary PBN layout
//! confirmed against the GGA of the same epoch; the OxTS `$PASHR` sentences rejected.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use adsim_io::decode::{DecodeErrorKind, Decoder};
use adsim_io::z12::fix::days_from_civil;
use adsim_io::z12::pbn::gps_minus_utc_s;
use adsim_io::z12::{FixTracker, GpsFix, Sentence, Z12Decoder, Z12Error};

/// gpsd takes lat/lon from RMC's 4-decimal minutes (±0.00005' = 8.3e-7°); we take GGA's.
const LATLON_TOL_DEG: f64 = 2e-6;
/// gpsd's height in ac12_binary comes from `$PASHR,POS` (58.48 m), ours from GGA altitude +
/// separation (58.45 m): the two sentences round differently.
const HEIGHT_TOL_M: f64 = 0.05;

fn data(name: &str) -> Vec<u8> {
    let path = format!("{}/tests/data/z12/{name}", env!("CARGO_MANIFEST_DIR"));
    std::fs::read(&path).unwrap_or_else(|e| panic!("{path}: {e}"))
}

struct Decoded {
    sentences: Vec<Sentence>,
    errors: Vec<Z12Error>,
    decoder: Z12Decoder,
}

fn decode(bytes: &[u8], chunk: usize) -> Decoded {
    let mut decoder = Z12Decoder::new();
    let mut sentences = Vec::new();
    let mut errors = Vec::new();
    for c in bytes.chunks(chunk) {
        for item in decoder.feed(c) {
            match item {
                Ok(s) => sentences.push(s),
                Err(e) => errors.push(e),
            }
        }
        let st = decoder.stats();
        assert_eq!(
            st.bytes_in,
            st.frame_bytes + st.dropped_bytes + decoder.pending() as u64
        );
    }
    decoder.finish();
    while let Some(item) = decoder.poll() {
        match item {
            Ok(s) => sentences.push(s),
            Err(e) => errors.push(e),
        }
    }
    let st = *decoder.stats();
    assert_eq!(decoder.pending(), 0);
    assert_eq!(st.bytes_in, bytes.len() as u64);
    assert_eq!(st.bytes_in, st.frame_bytes + st.dropped_bytes);
    assert_eq!(st.frames, sentences.len() as u64);
    assert_eq!(st.total_errors(), errors.len() as u64);
    // An error's bytes end at its CR; the LF after it is dropped without a second error.
    let reported = errors.iter().map(|e| e.bytes() as u64).sum::<u64>();
    assert!(st.dropped_bytes >= reported && st.dropped_bytes <= reported + errors.len() as u64);
    Decoded {
        sentences,
        errors,
        decoder,
    }
}

fn fixes(sentences: &[Sentence]) -> Vec<GpsFix> {
    let mut tracker = FixTracker::new(5.0);
    let mut out: Vec<GpsFix> = sentences.iter().filter_map(|s| tracker.update(s)).collect();
    out.extend(tracker.finish());
    out
}

fn num(json: &str, key: &str) -> Option<f64> {
    let v: serde_json::Value = serde_json::from_str(json).unwrap();
    v.get(key).and_then(|x| x.as_f64())
}

fn time_ns(iso: &str) -> i64 {
    // 2007-12-23T19:32:21.000Z
    let p = |a: usize, b: usize| iso[a..b].parse::<i64>().unwrap();
    let days = days_from_civil(p(0, 4) as i32, p(5, 7) as u32, p(8, 10) as u32);
    let ms = (p(11, 13) * 3600 + p(14, 16) * 60) * 1000
        + (iso[17..23].parse::<f64>().unwrap() * 1000.0).round() as i64;
    (days * 86_400_000 + ms) * 1_000_000
}

/// Every gpsd TPV with a 3-D position and a time is matched by our fix of that UTC time, and
/// the SKY report that follows it by our DOPs and satellite count. Returns the matches.
fn check_against_chk(log: &str) -> usize {
    let d = decode(&data(log), 4096);
    let ours = fixes(&d.sentences);
    let chk = String::from_utf8(data(&format!("{log}.chk"))).unwrap();
    let lines: Vec<&str> = chk.lines().collect();
    let mut matched = 0;
    for (i, line) in lines.iter().enumerate() {
        if !line.starts_with("{\"class\":\"TPV\"") || num(line, "mode") != Some(3.0) {
            continue;
        }
        let v: serde_json::Value = serde_json::from_str(line).unwrap();
        let Some(t) = v.get("time").and_then(|t| t.as_str()) else {
            continue;
        };
        let t = time_ns(t);
        let fix = ours
            .iter()
            .find(|f| f.time_unix_ns == Some(t))
            .unwrap_or_else(|| panic!("{log}: no fix at gpsd's TPV time {t} ({line})"));
        let (lat, lon, h) = (
            num(line, "lat").unwrap(),
            num(line, "lon").unwrap(),
            num(line, "altHAE").unwrap(),
        );
        assert!(
            (fix.lat_deg - lat).abs() < LATLON_TOL_DEG,
            "{log} {line}: {fix:?}"
        );
        assert!(
            (fix.lon_deg - lon).abs() < LATLON_TOL_DEG,
            "{log} {line}: {fix:?}"
        );
        assert!(
            (fix.height_m - h).abs() < HEIGHT_TOL_M,
            "{log} {line}: {fix:?}"
        );
        let sky = lines[i + 1..]
            .iter()
            .find(|l| l.starts_with("{\"class\":\"SKY\""))
            .unwrap();
        for (key, ours) in [("pdop", fix.pdop), ("hdop", fix.hdop), ("vdop", fix.vdop)] {
            assert_eq!(ours, num(sky, key), "{log} {key}: {sky} vs {fix:?}");
        }
        assert_eq!(
            fix.satellites.map(f64::from),
            num(sky, "uSat"),
            "{log} {sky}"
        );
        assert!(fix.usable, "{fix:?}");
        matched += 1;
    }
    matched
}

#[test]
fn ac12_matches_gpsd() {
    assert_eq!(check_against_chk("ac12.log"), 7);
}

#[test]
fn ac12_binary_matches_gpsd() {
    assert_eq!(check_against_chk("ac12_binary.log"), 7);
}

#[test]
fn ac12_decodes_every_sentence_and_only_the_header_is_dropped() {
    let d = decode(&data("ac12.log"), 1);
    assert_eq!(d.sentences.len(), 51);
    assert_eq!(d.errors.len(), 1, "{:?}", d.errors);
    assert!(matches!(d.errors[0], Z12Error::Garbage { at: 0, .. }));
    // The header comment block ends where the first sentence starts.
    let first = data("ac12.log").iter().position(|&c| c == b'$').unwrap();
    assert_eq!(d.errors[0].bytes(), first);
    let whole = decode(&data("ac12.log"), usize::MAX);
    assert_eq!(whole.sentences, d.sentences);
    let fixes = fixes(&d.sentences);
    assert_eq!(fixes.len(), 7);
    // Times from each sentence's own UTC: GGA 193221.00 on RMC's date 23/12/07.
    assert_eq!(
        fixes[0].time_unix_ns,
        Some(time_ns("2007-12-23T19:32:21.000Z"))
    );
    assert_eq!(fixes[0].height_m, -30.40 + -13.9);
    assert_eq!(fixes[0].fix_dimension, Some(3));
}

#[test]
fn ac12_binary_decodes_pashr_and_binary_records() {
    let bytes = data("ac12_binary.log");
    let d = decode(&bytes, 1);
    let count = |name: &str| d.sentences.iter().filter(|s| s.type_name() == name).count();
    assert_eq!(count("PASHR,POS"), 5);
    assert_eq!(count("PASHR,SAT"), 4);
    assert_eq!(count("PASHR,XMG"), 4);
    assert_eq!(count("PASHR,MCA"), 12);
    assert_eq!(count("PASHR,PBN"), 4);
    assert_eq!(count("GSA"), 5);
    assert_eq!(count("GGA"), 5);
    // Only the header comment is dropped; it quotes "$PASHR" (a sentence start without a
    // checksum) in its text.
    let first = bytes.windows(6).position(|w| w == b"$GPZDA").unwrap();
    assert_eq!(d.errors.len(), 3, "{:?}", d.errors);
    assert!(matches!(
        d.errors[1],
        Z12Error::MissingChecksum { bytes: 7, .. }
    ));
    assert_eq!(d.errors.iter().map(|e| e.bytes()).sum::<usize>(), first);
    assert_eq!(d.decoder.stats().errors_of(DecodeErrorKind::Framing), 3);
    for chunk in [2, 7, 64, 1000] {
        assert_eq!(
            decode(&bytes, chunk).sentences,
            d.sentences,
            "chunk {chunk}"
        );
    }
    // The 2-D GSA with an empty VDOP: the nmea crate refuses it, our parser does not.
    let gsa = d
        .sentences
        .iter()
        .find_map(|s| match s {
            Sentence::Gsa(g) => Some(g.clone()),
            _ => None,
        })
        .unwrap();
    assert_eq!(
        (gsa.fix_dimension, gsa.pdop, gsa.hdop, gsa.vdop),
        (2, Some(2.2), Some(2.2), None)
    );
    assert_eq!(gsa.prns, vec![2, 10, 28]);
    let pos = d
        .sentences
        .iter()
        .find_map(|s| match s {
            Sentence::PashrPos(p) => Some(p.clone()),
            _ => None,
        })
        .unwrap();
    assert_eq!(pos.altitude_m, Some(58.48));
    assert_eq!(pos.firmware, "BQ00");
    assert_eq!(
        (pos.pdop, pos.hdop, pos.vdop, pos.tdop),
        (Some(2.2), Some(2.2), Some(0.0), Some(1.0))
    );
    let sat = d
        .sentences
        .iter()
        .find_map(|s| match s {
            Sentence::PashrSat(v) => Some(v.clone()),
            _ => None,
        })
        .unwrap();
    // Azimuth before elevation: PRN 28 at az 139, el 38 (GSV: 28,38,139,46).
    assert_eq!(
        (
            sat[0].prn,
            sat[0].azimuth_deg,
            sat[0].elevation_deg,
            sat[0].snr,
            sat[0].used
        ),
        (28, 139.0, 38.0, 46.0, true)
    );
}

/// PBN position within this of the same epoch's GGA (GGA has 5-decimal minutes: 8e-8°).
const PBN_LATLON_TOL_DEG: f64 = 1e-6;
/// PBN height vs GGA altitude + separation (GGA's separation has one decimal).
const PBN_HEIGHT_TOL_M: f64 = 0.1;

#[test]
fn pbn_layout_is_confirmed_by_the_gga_of_the_same_epoch() {
    let d = decode(&data("ac12_binary.log"), 1);
    let leap = gps_minus_utc_s(2007, 12, 23);
    assert_eq!(leap, 14);
    let mut matched = 0;
    for s in &d.sentences {
        let Sentence::Pbn(p) = s else { continue };
        let t = p.utc_ms_of_day(leap);
        let gga = d
            .sentences
            .iter()
            .find_map(|s| match s {
                Sentence::Gga(g) if g.time_ms == Some(t) => Some(g.clone()),
                _ => None,
            })
            .unwrap_or_else(|| panic!("no GGA at PBN time {t} ms"));
        let (lat, lon, h) = p.geodetic().expect("finite PBN position");
        let gga_h = gga.altitude_msl_m.unwrap() + gga.geoid_separation_m.unwrap();
        eprintln!(
            "PBN tow {} ms = UTC {t} ms: dlat {:.2e} deg, dlon {:.2e} deg, dh {:.3} m, PDOP {}",
            p.time_of_week_ms,
            lat - gga.lat_deg.unwrap(),
            lon - gga.lon_deg.unwrap(),
            h - gga_h,
            p.pdop
        );
        assert!((lat - gga.lat_deg.unwrap()).abs() < PBN_LATLON_TOL_DEG);
        assert!((lon - gga.lon_deg.unwrap()).abs() < PBN_LATLON_TOL_DEG);
        assert!((h - gga_h).abs() < PBN_HEIGHT_TOL_M);
        assert_eq!(p.pdop, 2.19);
        assert_eq!(p.site, "????");
        // A receiver at rest: velocity of millimetres per second.
        assert!(
            p.velocity_ned_mps()
                .expect("finite PBN position")
                .iter()
                .all(|v| v.abs() < 0.05)
        );
        matched += 1;
    }
    assert_eq!(matched, 4);
}

#[test]
fn pbn_encoding_is_byte_exact_on_the_capture() {
    let bytes = data("ac12_binary.log");
    let d = decode(&bytes, 4096);
    for s in &d.sentences {
        if let Sentence::Pbn(p) = s {
            let enc = p.to_bytes();
            assert!(bytes.windows(enc.len()).any(|w| w == enc), "{p:?}");
        }
    }
}

#[test]
fn rst39_oxts_pashr_is_rejected_not_misread() {
    let bytes = data("rst39.log");
    let d = decode(&bytes, 1);
    let oxts_lines = bytes
        .split(|&c| c == b'\n')
        .filter(|l| l.starts_with(b"$PASHR,"))
        .count();
    assert!(oxts_lines > 90);
    let rejected = d
        .errors
        .iter()
        .filter(|e| matches!(e, Z12Error::NotAshtech { .. }))
        .count();
    assert_eq!(
        rejected,
        oxts_lines,
        "{:?}",
        &d.errors[..5.min(d.errors.len())]
    );
    assert_eq!(
        d.decoder.stats().errors_of(DecodeErrorKind::Unsupported),
        oxts_lines as u64
    );
    assert!(
        d.sentences
            .iter()
            .all(|s| !s.type_name().starts_with("PASHR"))
    );
    // The rest of the stream still decodes: GGA and RMC with their positions.
    let gga = d
        .sentences
        .iter()
        .filter(|s| matches!(s, Sentence::Gga(_)))
        .count();
    assert_eq!(gga, 40);
    let other_errors: Vec<_> = d
        .errors
        .iter()
        .filter(|e| !matches!(e, Z12Error::NotAshtech { .. } | Z12Error::Garbage { .. }))
        .collect();
    assert!(other_errors.is_empty(), "{other_errors:?}");
}
