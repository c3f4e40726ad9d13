//! Standard NMEA sentences (GGA, GSA, RMC, VTG, ZDA, GSV) through the `nmea` crate, with our
//! own parsers where it fails on what the Z-12 family sends (protocols.md §4): a GSA with an
//! empty VDOP (2-D fixes), and any sentence over the crate's 102-character limit (GGA, GSA,
//! RMC; Ashtech allows longer lines).
//!
//! The crate keeps DOPs, altitudes and speeds as `f32`; they are widened through their shortest
//! decimal form, so `1.7` stays `1.7` (exact for the ≤ 7 significant digits these fields
//! carry).

use chrono::{Datelike, Timelike};
use nmea::ParseResult;

use super::line::field;
use super::{Date, Gga, Gsa, Gsv, Rmc, SatelliteInView, Sentence, Vtg, Zda};

/// A small stack buffer for formatting one number without allocating.
struct NumBuf {
    bytes: [u8; 64],
    len: usize,
}

impl core::fmt::Write for NumBuf {
    fn write_str(&mut self, s: &str) -> core::fmt::Result {
        let end = self.len + s.len();
        let slot = self.bytes.get_mut(self.len..end).ok_or(core::fmt::Error)?;
        slot.copy_from_slice(s.as_bytes());
        self.len = end;
        Ok(())
    }
}

/// The decimal value an `f32` was parsed from (its shortest round-trip form, read as f64).
fn widen(x: f32) -> f64 {
    use core::fmt::Write as _;
    let mut buf = NumBuf {
        bytes: [0; 64],
        len: 0,
    };
    if write!(buf, "{x}").is_ok()
        && let Ok(text) = core::str::from_utf8(&buf.bytes[..buf.len])
        && let Ok(v) = text.parse()
    {
        return v;
    }
    f64::from(x)
}

fn widen_opt(x: Option<f32>) -> Option<f64> {
    x.map(widen)
}

fn time_ms(t: Option<chrono::NaiveTime>) -> Option<u32> {
    t.map(|t| t.num_seconds_from_midnight() * 1000 + (t.nanosecond() + 500_000) / 1_000_000)
}

fn date(d: Option<chrono::NaiveDate>) -> Option<Date> {
    d.map(|d| Date {
        year: d.year(),
        month: d.month(),
        day: d.day(),
    })
}

/// Parses a standard sentence; `None` if `kind` is not one of ours. `text` is the whole line
/// `$...*hh`, `fields` its comma-separated body.
pub(crate) fn parse_standard(
    text: &str,
    fields: &[&str],
    kind: &str,
) -> Option<Result<Sentence, String>> {
    if !matches!(kind, "GGA" | "GSA" | "RMC" | "VTG" | "ZDA" | "GSV") {
        return None;
    }
    let parsed = match nmea::parse_str(text) {
        Ok(ParseResult::GGA(g)) => Ok(Sentence::Gga(Gga {
            time_ms: time_ms(g.fix_time),
            lat_deg: g.latitude,
            lon_deg: g.longitude,
            quality: g.fix_type.map_or(0, fix_type_code),
            satellites: g.fix_satellites.map(|n| n.min(255) as u8),
            hdop: widen_opt(g.hdop),
            altitude_msl_m: widen_opt(g.altitude),
            geoid_separation_m: widen_opt(g.geoid_separation),
        })),
        Ok(ParseResult::GSA(g)) => Ok(Sentence::Gsa(Gsa {
            automatic: matches!(g.mode1, nmea::sentences::gsa::GsaMode1::Automatic),
            fix_dimension: match g.mode2 {
                nmea::sentences::gsa::GsaMode2::NoFix => 1,
                nmea::sentences::gsa::GsaMode2::Fix2D => 2,
                nmea::sentences::gsa::GsaMode2::Fix3D => 3,
            },
            prns: g.fix_sats_prn.iter().map(|&p| p.min(255) as u8).collect(),
            pdop: widen_opt(g.pdop),
            hdop: widen_opt(g.hdop),
            vdop: widen_opt(g.vdop),
        })),
        Ok(ParseResult::RMC(r)) => Ok(Sentence::Rmc(Rmc {
            time_ms: time_ms(r.fix_time),
            date: date(r.fix_date),
            valid: matches!(
                r.status_of_fix,
                nmea::sentences::rmc::RmcStatusOfFix::Autonomous
                    | nmea::sentences::rmc::RmcStatusOfFix::Differential
            ),
            lat_deg: r.lat,
            lon_deg: r.lon,
            speed_knots: widen_opt(r.speed_over_ground),
            course_deg: widen_opt(r.true_course),
        })),
        Ok(ParseResult::VTG(v)) => Ok(Sentence::Vtg(Vtg {
            course_deg: widen_opt(v.true_course),
            speed_knots: widen_opt(v.speed_over_ground),
        })),
        Ok(ParseResult::ZDA(z)) => {
            let d = match (z.year, z.month, z.day) {
                (Some(y), Some(m), Some(d)) => {
                    field::date(i32::from(y), u32::from(m), u32::from(d))
                }
                _ => None,
            };
            Ok(Sentence::Zda(Zda {
                time_ms: time_ms(z.utc_time),
                date: d,
            }))
        }
        Ok(ParseResult::GSV(g)) => Ok(Sentence::Gsv(Gsv {
            sentences: g.number_of_sentences,
            index: g.sentence_num,
            in_view: g.sats_in_view,
            satellites: g
                .sats_info
                .iter()
                .flatten()
                .map(|s| SatelliteInView {
                    prn: s.prn(),
                    elevation_deg: widen_opt(s.elevation()),
                    azimuth_deg: widen_opt(s.azimuth()),
                    snr_dbhz: widen_opt(s.snr()),
                })
                .collect(),
        })),
        Ok(other) => Err(format!("nmea crate returned {other:?}")),
        Err(e) => Err(format!("{e}")),
    };
    Some(parsed.or_else(|nmea_reason| match kind {
        "GGA" => own_gga(&fields[1..]),
        "GSA" => own_gsa(&fields[1..]),
        "RMC" => own_rmc(&fields[1..]),
        _ => Err(nmea_reason),
    }))
}

fn fix_type_code(t: nmea::sentences::FixType) -> u8 {
    use nmea::sentences::FixType as F;
    match t {
        F::Invalid => 0,
        F::Gps => 1,
        F::DGps => 2,
        F::Pps => 3,
        F::Rtk => 4,
        F::FloatRtk => 5,
        F::Estimated => 6,
        F::Manual => 7,
        F::Simulation => 8,
    }
}

fn need_len(d: &[&str], min: usize, what: &str) -> Result<(), String> {
    if d.len() < min {
        Err(format!("{} data fields, {what} needs {min}", d.len()))
    } else {
        Ok(())
    }
}

/// GGA: time, lat, N, lon, W, quality, sats, HDOP, alt, M, sep, M[, age, station].
fn own_gga(d: &[&str]) -> Result<Sentence, String> {
    need_len(d, 11, "GGA")?;
    Ok(Sentence::Gga(Gga {
        time_ms: field::time_ms(d[0])?,
        lat_deg: field::angle(d[1], d[2], false)?,
        lon_deg: field::angle(d[3], d[4], true)?,
        quality: field::uint_opt(d[5], "fix quality", 9)?.unwrap_or(0) as u8,
        satellites: field::uint_opt(d[6], "satellites", 99)?.map(|v| v as u8),
        hdop: field::f64_opt(d[7], "HDOP")?,
        altitude_msl_m: field::f64_opt(d[8], "altitude")?,
        geoid_separation_m: field::f64_opt(d[10], "geoid separation")?,
    }))
}

/// GSA: mode, fix, 12 PRNs, PDOP, HDOP, VDOP (each DOP may be empty).
fn own_gsa(d: &[&str]) -> Result<Sentence, String> {
    need_len(d, 17, "GSA")?;
    let automatic = match d[0] {
        "A" => true,
        "M" => false,
        other => return Err(format!("mode {other:?} is not A or M")),
    };
    let fix_dimension = field::uint_opt(d[1], "fix type", 3)?
        .filter(|&v| v >= 1)
        .ok_or_else(|| format!("fix type {:?} is not 1, 2 or 3", d[1]))?
        as u8;
    let mut prns = Vec::new();
    for p in &d[2..14] {
        if let Some(v) = field::uint_opt(p, "PRN", 255)? {
            prns.push(v as u8);
        }
    }
    Ok(Sentence::Gsa(Gsa {
        automatic,
        fix_dimension,
        prns,
        pdop: field::f64_opt(d[14], "PDOP")?,
        hdop: field::f64_opt(d[15], "HDOP")?,
        vdop: field::f64_opt(d[16], "VDOP")?,
    }))
}

/// RMC: time, status, lat, N, lon, W, speed, course, date[, magvar, E/W, mode].
fn own_rmc(d: &[&str]) -> Result<Sentence, String> {
    need_len(d, 9, "RMC")?;
    let valid = match d[1] {
        "A" => true,
        "V" => false,
        other => return Err(format!("status {other:?} is not A or V")),
    };
    Ok(Sentence::Rmc(Rmc {
        time_ms: field::time_ms(d[0])?,
        date: field::date_ddmmyy(d[8])?,
        valid,
        lat_deg: field::angle(d[2], d[3], false)?,
        lon_deg: field::angle(d[4], d[5], true)?,
        speed_knots: field::f64_opt(d[6], "speed")?,
        course_deg: field::f64_opt(d[7], "course")?,
    }))
}
