//! [`GpsFix`] → sentences as a Z-12 sends them (for the simulator, the emulator, the property
//! tests and the fuzz seeds). Each function returns a full line: `$`, fields, `*hh`, CR LF.
//! Unknown values are empty fields. Formats follow the Ashtech tables of protocols.md §3:
//! latitude/longitude with 6-decimal minutes, UTC `hhmmss.ss`, DOPs with one decimal.

use super::fix::{GpsFix, civil_from_days};
use super::line::frame_line;

const KNOTS_TO_MPS: f64 = 1852.0 / 3600.0;
const DAY_MS: i64 = 86_400_000;
/// The firmware ID the encoders put in `$PASHR,POS` (4 characters, as the receiver's).
pub const FIRMWARE_ID: &str = "ADS0";

fn time_of_day_ms(fix: &GpsFix) -> Option<u32> {
    fix.time_of_day_ms.or_else(|| {
        fix.time_unix_ns
            .map(|t| t.div_euclid(1_000_000).rem_euclid(DAY_MS) as u32)
    })
}

/// `hhmmss.ss` (rounded to 10 ms).
fn time_field(fix: &GpsFix) -> String {
    match time_of_day_ms(fix) {
        Some(ms) => {
            let cs = (ms + 5) / 10;
            let cs = cs.min(8_639_999);
            let (h, rest) = (cs / 360_000, cs % 360_000);
            let (m, rest) = (rest / 6000, rest % 6000);
            format!("{h:02}{m:02}{:02}.{:02}", rest / 100, rest % 100)
        }
        None => String::new(),
    }
}

/// `ddmm.mmmmmm,N` or `dddmm.mmmmmm,E`.
fn angle_fields(value_deg: f64, lon: bool) -> String {
    if !value_deg.is_finite() {
        return ",".into();
    }
    let hemi = match (lon, value_deg < 0.0) {
        (false, false) => 'N',
        (false, true) => 'S',
        (true, false) => 'E',
        (true, true) => 'W',
    };
    let micro_min = (value_deg.abs() * 60.0 * 1e6).round() as u64;
    let deg = micro_min / 60_000_000;
    let rest = micro_min % 60_000_000;
    let (min, frac) = (rest / 1_000_000, rest % 1_000_000);
    if lon {
        format!("{deg:03}{min:02}.{frac:06},{hemi}")
    } else {
        format!("{deg:02}{min:02}.{frac:06},{hemi}")
    }
}

fn opt(v: Option<f64>, decimals: usize) -> String {
    v.filter(|x| x.is_finite())
        .map_or(String::new(), |x| format!("{x:.decimals$}"))
}

fn speed_course(fix: &GpsFix) -> (Option<f64>, Option<f64>) {
    match fix.velocity_ned_mps {
        Some([n, e, _]) => {
            let knots = n.hypot(e) / KNOTS_TO_MPS;
            let mut course = e.atan2(n).to_degrees();
            if course < 0.0 {
                course += 360.0;
            }
            // 359.96 would print as 360.0.
            if course >= 359.95 {
                course = 0.0;
            }
            (Some(knots), Some(course))
        }
        None => (None, None),
    }
}

/// GGA. `geoid_sep_m` is the geoid's height above the ellipsoid: the altitude sent is
/// `height_m − geoid_sep_m` (MSL), and the separation field carries `geoid_sep_m`.
pub fn encode_gga(fix: &GpsFix, geoid_sep_m: f64) -> String {
    let sats = fix.satellites.map_or(String::new(), |n| format!("{n:02}"));
    let body = format!(
        "GPGGA,{},{},{},{},{},{},{:.3},M,{:.3},M,,",
        time_field(fix),
        angle_fields(fix.lat_deg, false),
        angle_fields(fix.lon_deg, true),
        fix.quality,
        sats,
        opt(fix.hdop, 1),
        fix.height_m - geoid_sep_m,
        geoid_sep_m
    );
    frame_line(&body)
}

/// GSA with empty PRN fields (a [`GpsFix`] holds no PRNs); see [`encode_gsa_with_prns`].
pub fn encode_gsa(fix: &GpsFix) -> String {
    encode_gsa_with_prns(fix, &[])
}

/// GSA listing up to 12 PRNs. Fix type: the fix's `fix_dimension`, else 3 with a fix and 1
/// without.
pub fn encode_gsa_with_prns(fix: &GpsFix, prns: &[u8]) -> String {
    let dim = fix
        .fix_dimension
        .unwrap_or(if fix.quality > 0 { 3 } else { 1 });
    let mut body = format!("GPGSA,A,{dim}");
    for k in 0..12 {
        body.push(',');
        if let Some(p) = prns.get(k) {
            body.push_str(&format!("{p:02}"));
        }
    }
    body.push_str(&format!(
        ",{},{},{}",
        opt(fix.pdop, 1),
        opt(fix.hdop, 1),
        opt(fix.vdop, 1)
    ));
    frame_line(&body)
}

/// RMC: status `A` with a fix (quality > 0), else `V`; date from `time_unix_ns` (empty
/// without); speed and course from the NED velocity (empty without).
pub fn encode_rmc(fix: &GpsFix) -> String {
    let date = fix.time_unix_ns.map_or(String::new(), |t| {
        let d = civil_from_days(t.div_euclid(1_000_000).div_euclid(DAY_MS));
        format!("{:02}{:02}{:02}", d.day, d.month, d.year.rem_euclid(100))
    });
    let (knots, course) = speed_course(fix);
    let valid = fix.quality > 0;
    let body = format!(
        "GPRMC,{},{},{},{},{},{},{},,,{}",
        time_field(fix),
        if valid { 'A' } else { 'V' },
        angle_fields(fix.lat_deg, false),
        angle_fields(fix.lon_deg, true),
        opt(knots, 1),
        opt(course, 1),
        date,
        if valid { 'A' } else { 'N' }
    );
    frame_line(&body)
}

/// ZDA (time and date from `time_unix_ns`; empty without), local zone 00,00.
pub fn encode_zda(fix: &GpsFix) -> String {
    let date = fix.time_unix_ns.map_or(",,".to_string(), |t| {
        let d = civil_from_days(t.div_euclid(1_000_000).div_euclid(DAY_MS));
        format!("{:02},{:02},{:04}", d.day, d.month, d.year)
    });
    frame_line(&format!("GPZDA,{},{date},00,00", time_field(fix)))
}

/// `$PASHR,POS` in the Z-family 18-field form: altitude ellipsoidal (`height_m`), speed in
/// knots, vertical velocity in dm/s (up), TDOP empty, firmware [`FIRMWARE_ID`].
pub fn encode_pashr_pos(fix: &GpsFix) -> String {
    let position_type = match fix.quality {
        0 => String::new(),
        2 => "1".into(),
        5 => "2".into(),
        3 | 4 => "3".into(),
        _ => "0".into(),
    };
    let sats = fix.satellites.map_or(String::new(), |n| format!("{n:02}"));
    let (knots, course) = speed_course(fix);
    let vertical = match fix.velocity_ned_mps {
        Some([_, _, down]) if fix.velocity_down_known => format!("{:+06.1}", -down * 10.0),
        _ => String::new(),
    };
    let body = format!(
        "PASHR,POS,{position_type},{sats},{},{},{},{:.2},,{},{},{vertical},{},{},{},,{FIRMWARE_ID}",
        time_field(fix),
        angle_fields(fix.lat_deg, false),
        angle_fields(fix.lon_deg, true),
        fix.height_m,
        opt(course, 1),
        opt(knots, 1),
        opt(fix.pdop, 1),
        opt(fix.hdop, 1),
        opt(fix.vdop, 1)
    );
    frame_line(&body)
}
