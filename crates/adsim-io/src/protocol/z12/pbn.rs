//! The binary `$PASHR,PBN` position/velocity/time record (and the length of `$PASHR,MCA`).
//!
//! Layout (Ashtech "PBEN" structure, Z-family / G12 / ADU5 technical references), big-endian,
//! after the 11-byte header `$PASHR,PBN,`:
//!
//! | bytes | type | field |
//! | --- | --- | --- |
//! | 0–3 | u32 | receive time, GPS time of week, ms |
//! | 4–7 | 4 chars | site name |
//! | 8–31 | 3 × f64 | antenna position, ECEF x, y, z (m) |
//! | 32–35 | f32 | receiver clock offset (m) |
//! | 36–47 | 3 × f32 | velocity, ECEF x, y, z (m/s) |
//! | 48–51 | f32 | receiver clock drift (m/s) |
//! | 52–53 | u16 | PDOP × 100 |
//! | 54–55 | u16 | checksum: sum of the 27 big-endian u16 words of bytes 0–53, mod 2¹⁶ |
//!
//! then CR LF: 69 bytes in all. Confirmed on the AC12 capture (`tests/z12_captures.rs`): all
//! four records pass the checksum, their positions agree with the GGA of the same epoch to
//! about 1e-7° and 0.04 m in height, the time of week is the GGA's UTC + 14 s (GPS − UTC in
//! 2007), and PDOP × 100 = 219 against the sentences' 2.2.
//!
//! `$PASHR,MCA,` + 37 bytes + CR LF (50 bytes) is a raw measurement record; it is checked (its
//! last payload byte is the XOR of the 36 before, as the AC12 capture confirms) and skipped.

use adsim_core::geomag::{self, Geodetic};
use adsim_core::math::Vector3;
use serde::{Deserialize, Serialize};

/// Bytes of a binary `$PASHR,PBN` record, header and CR LF included.
pub const PBN_LEN: usize = 69;
/// Bytes of a binary `$PASHR,MCA` record, header and CR LF included.
pub const MCA_LEN: usize = 50;
/// Bytes of the PBN payload between header and CR LF.
pub const PBN_PAYLOAD_LEN: usize = 56;

/// GPS time minus UTC (leap seconds), s, with the UTC date each value took effect (GPS time
/// began equal to UTC on 1980-01-06). From the IERS Bulletin C leap-second history.
const LEAP_SECONDS: [((i32, u32, u32), i32); 18] = [
    ((1981, 7, 1), 1),
    ((1982, 7, 1), 2),
    ((1983, 7, 1), 3),
    ((1985, 7, 1), 4),
    ((1988, 1, 1), 5),
    ((1990, 1, 1), 6),
    ((1991, 1, 1), 7),
    ((1992, 7, 1), 8),
    ((1993, 7, 1), 9),
    ((1994, 7, 1), 10),
    ((1996, 1, 1), 11),
    ((1997, 7, 1), 12),
    ((1999, 1, 1), 13),
    ((2006, 1, 1), 14),
    ((2009, 1, 1), 15),
    ((2012, 7, 1), 16),
    ((2015, 7, 1), 17),
    ((2017, 1, 1), 18),
];

/// GPS − UTC in seconds on a given UTC date (0 before mid-1981; 18 since 2017).
pub fn gps_minus_utc_s(year: i32, month: u32, day: u32) -> i32 {
    let mut offset = 0;
    for &(date, s) in &LEAP_SECONDS {
        if (year, month, day) >= date {
            offset = s;
        }
    }
    offset
}

/// A decoded `$PASHR,PBN` record.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Pbn {
    /// GPS time of week of the measurement, ms.
    pub time_of_week_ms: u32,
    /// The 4-character site name (non-ASCII bytes replaced by `?`).
    pub site: String,
    /// Antenna position, ECEF (WGS-84), m.
    pub position_ecef_m: [f64; 3],
    /// Receiver clock offset, m.
    pub clock_offset_m: f64,
    /// Antenna velocity, ECEF, m/s.
    pub velocity_ecef_mps: [f64; 3],
    /// Receiver clock drift, m/s.
    pub clock_drift_mps: f64,
    /// PDOP (sent × 100).
    pub pdop: f64,
}

fn be_u16(b: &[u8], i: usize) -> u16 {
    u16::from_be_bytes([b[i], b[i + 1]])
}
fn be_u32(b: &[u8], i: usize) -> u32 {
    u32::from_be_bytes([b[i], b[i + 1], b[i + 2], b[i + 3]])
}
fn be_f32(b: &[u8], i: usize) -> f64 {
    f64::from(f32::from_bits(be_u32(b, i)))
}
fn be_f64(b: &[u8], i: usize) -> f64 {
    let mut w = [0u8; 8];
    w.copy_from_slice(&b[i..i + 8]);
    f64::from_be_bytes(w)
}

/// (computed, sent) checksum of a 56-byte PBN payload (other lengths give (0, 1)).
pub(crate) fn pbn_checksum(payload: &[u8]) -> (u16, u16) {
    if payload.len() != PBN_PAYLOAD_LEN {
        return (0, 1);
    }
    let computed = (0..27).fold(0u16, |a, k| a.wrapping_add(be_u16(payload, 2 * k)));
    (computed, be_u16(payload, 54))
}

/// True if the 37-byte MCA payload's last byte is the XOR of the others.
pub(crate) fn mca_checksum_ok(payload: &[u8]) -> bool {
    match payload.split_last() {
        Some((&last, rest)) => rest.iter().fold(0u8, |a, &c| a ^ c) == last,
        None => false,
    }
}

impl Pbn {
    /// Decodes a 56-byte payload (checksum already checked by the framer). Errors name the
    /// field that is not a finite number or is out of range.
    pub fn from_payload(p: &[u8]) -> Result<Pbn, String> {
        if p.len() != PBN_PAYLOAD_LEN {
            return Err(format!(
                "payload is {} bytes, not {PBN_PAYLOAD_LEN}",
                p.len()
            ));
        }
        let time_of_week_ms = be_u32(p, 0);
        if time_of_week_ms >= 604_800_000 {
            return Err(format!("time of week {time_of_week_ms} ms is past a week"));
        }
        let site = p[4..8]
            .iter()
            .map(|&c| {
                if (0x20..0x7f).contains(&c) {
                    char::from(c)
                } else {
                    '?'
                }
            })
            .collect();
        let position_ecef_m = [be_f64(p, 8), be_f64(p, 16), be_f64(p, 24)];
        let clock_offset_m = be_f32(p, 32);
        let velocity_ecef_mps = [be_f32(p, 36), be_f32(p, 40), be_f32(p, 44)];
        let clock_drift_mps = be_f32(p, 48);
        let all = position_ecef_m
            .iter()
            .chain(&velocity_ecef_mps)
            .chain([&clock_offset_m, &clock_drift_mps]);
        if all.clone().any(|v| !v.is_finite()) {
            return Err("a position, velocity or clock field is not a finite number".into());
        }
        let r = position_ecef_m.iter().map(|v| v * v).sum::<f64>().sqrt();
        if r > 1.0e8 {
            return Err(format!(
                "ECEF position radius {r:.0} m is not near the Earth"
            ));
        }
        Ok(Pbn {
            time_of_week_ms,
            site,
            position_ecef_m,
            clock_offset_m,
            velocity_ecef_mps,
            clock_drift_mps,
            pdop: f64::from(be_u16(p, 52)) / 100.0,
        })
    }

    /// Encodes the record, header and CR LF included (for tests and the emulator).
    pub fn to_bytes(&self) -> [u8; PBN_LEN] {
        let mut out = [0u8; PBN_LEN];
        out[..11].copy_from_slice(b"$PASHR,PBN,");
        let p = &mut out[11..11 + PBN_PAYLOAD_LEN];
        p[0..4].copy_from_slice(&self.time_of_week_ms.to_be_bytes());
        let site = self.site.as_bytes();
        for (k, slot) in p[4..8].iter_mut().enumerate() {
            *slot = site.get(k).copied().unwrap_or(b' ');
        }
        for (k, v) in self.position_ecef_m.iter().enumerate() {
            p[8 + 8 * k..16 + 8 * k].copy_from_slice(&v.to_be_bytes());
        }
        p[32..36].copy_from_slice(&(self.clock_offset_m as f32).to_be_bytes());
        for (k, v) in self.velocity_ecef_mps.iter().enumerate() {
            p[36 + 4 * k..40 + 4 * k].copy_from_slice(&(*v as f32).to_be_bytes());
        }
        p[48..52].copy_from_slice(&(self.clock_drift_mps as f32).to_be_bytes());
        let pdop = (self.pdop * 100.0).round().clamp(0.0, 65535.0) as u16;
        p[52..54].copy_from_slice(&pdop.to_be_bytes());
        let sum = (0..27).fold(0u16, |a, k| {
            a.wrapping_add(u16::from_be_bytes([p[2 * k], p[2 * k + 1]]))
        });
        p[54..56].copy_from_slice(&sum.to_be_bytes());
        out[PBN_LEN - 2] = b'\r';
        out[PBN_LEN - 1] = b'\n';
        out
    }

    /// The position as WGS-84 geodetic (lat °, lon °, ellipsoidal height m); `None` when the
    /// record's ECEF position is not finite.
    pub fn geodetic(&self) -> Option<(f64, f64, f64)> {
        geodetic_from_ecef(self.position_ecef_m)
    }

    /// The velocity rotated into the local NED frame at the record's position, m/s.
    pub fn velocity_ned_mps(&self) -> Option<[f64; 3]> {
        let (lat, lon, _) = self.geodetic()?;
        Some(ned_from_ecef(lat, lon, self.velocity_ecef_mps))
    }

    /// UTC milliseconds of the day, given GPS − UTC in seconds.
    pub fn utc_ms_of_day(&self, gps_minus_utc_s: i32) -> u32 {
        let ms = i64::from(self.time_of_week_ms) - i64::from(gps_minus_utc_s) * 1000;
        ms.rem_euclid(86_400_000) as u32
    }
}

/// WGS-84 ECEF (m) → (lat °, lon °, ellipsoidal height m); `None` for a non-finite position.
/// Delegates to [`adsim_core::geomag::geodetic_from_ecef`].
pub fn geodetic_from_ecef(ecef_m: [f64; 3]) -> Option<(f64, f64, f64)> {
    let g = geomag::geodetic_from_ecef(&Vector3::from(ecef_m)).ok()?;
    Some((g.lat_deg, g.lon_deg, g.height_m))
}

/// WGS-84 (lat °, lon °, ellipsoidal height m) → ECEF m.
/// Delegates to [`adsim_core::geomag::ecef_from_geodetic`].
pub fn ecef_from_geodetic(lat_deg: f64, lon_deg: f64, height_m: f64) -> [f64; 3] {
    geomag::ecef_from_geodetic(&Geodetic {
        lat_deg,
        lon_deg,
        height_m,
    })
    .into()
}

/// Rotates an ECEF vector into NED at (lat °, lon °).
pub fn ned_from_ecef(lat_deg: f64, lon_deg: f64, v: [f64; 3]) -> [f64; 3] {
    (geomag::ned_from_ecef(lat_deg, lon_deg) * Vector3::from(v)).into()
}

/// Rotates a NED vector into ECEF at (lat °, lon °).
pub fn ecef_from_ned(lat_deg: f64, lon_deg: f64, v: [f64; 3]) -> [f64; 3] {
    (geomag::ned_from_ecef(lat_deg, lon_deg).transpose() * Vector3::from(v)).into()
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::expect_used)]
    use super::*;

    #[test]
    fn geodetic_round_trip_and_ned_rotation_is_orthogonal() {
        for &(lat, lon, h) in &[
            (-23.2, -45.86, 609.2),
            (89.9, 10.0, -50.0),
            (0.0, 179.0, 1e4),
        ] {
            let (la, lo, hh) = geodetic_from_ecef(ecef_from_geodetic(lat, lon, h)).unwrap();
            assert!((la - lat).abs() < 1e-9 && (lo - lon).abs() < 1e-9 && (hh - h).abs() < 1e-4);
            let v = [1.0, -2.0, 3.0];
            let back = ecef_from_ned(lat, lon, ned_from_ecef(lat, lon, v));
            for k in 0..3 {
                assert!((back[k] - v[k]).abs() < 1e-12);
            }
        }
    }

    #[test]
    fn leap_seconds_by_date() {
        assert_eq!(gps_minus_utc_s(2007, 12, 23), 14);
        assert_eq!(gps_minus_utc_s(2016, 12, 31), 17);
        assert_eq!(gps_minus_utc_s(2026, 1, 1), 18);
        assert_eq!(gps_minus_utc_s(1995, 1, 1), 10);
    }
}
