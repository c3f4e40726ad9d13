//! Ashtech `$PASHR` sentences: POS (18-field Z-family fix and 5-field Z-12 reference
//! position), SAT, RID, ACK/NAK. Others (XMG, ...) come back as [`Sentence::Other`]; the
//! OxTS attitude sentence that shares the `$PASHR` header is rejected (protocols.md §3.4).

use super::Sentence;
use super::line::field;

/// Why a `$PASHR` sentence was not read.
#[derive(Debug)]
pub(crate) enum PashrError {
    /// Not an Ashtech sentence at all (OxTS `$PASHR,hhmmss.sss,heading,T,...`).
    NotAshtech,
    /// A bad field, with the reason.
    Field(String),
}

impl From<String> for PashrError {
    fn from(s: String) -> Self {
        PashrError::Field(s)
    }
}

/// `$PASHR,POS` in the Z-family form (protocols.md §3.2).
#[derive(Clone, Debug, PartialEq)]
pub struct PashrPos {
    /// Position type: 0 autonomous, 1 RTCM differential, 2 CPD float, 3 CPD fixed; `None`
    /// (empty field) means no fix.
    pub position_type: Option<u8>,
    /// Satellites used.
    pub satellites: Option<u8>,
    /// UTC milliseconds since midnight.
    pub time_ms: Option<u32>,
    /// Latitude, degrees north.
    pub lat_deg: Option<f64>,
    /// Longitude, degrees east.
    pub lon_deg: Option<f64>,
    /// Altitude, m: ellipsoidal unless `$PASHS,HGT` selected geoidal.
    pub altitude_m: Option<f64>,
    /// Field 9: reserved (Z-family), age of corrections in later receivers.
    pub reserved: String,
    /// Course over ground, degrees from true north.
    pub course_deg: Option<f64>,
    /// Speed over ground, knots (Z-TRM; gpsd reads km/h, wrongly).
    pub speed_knots: Option<f64>,
    /// Vertical velocity, decimetres per second, up positive (Z-TRM; gpsd reads m/s).
    pub vertical_velocity_dmps: Option<f64>,
    /// PDOP.
    pub pdop: Option<f64>,
    /// HDOP.
    pub hdop: Option<f64>,
    /// VDOP.
    pub vdop: Option<f64>,
    /// TDOP.
    pub tdop: Option<f64>,
    /// Firmware version ID (4 characters, e.g. `BQ00`).
    pub firmware: String,
}

/// The older Z-12 `$PASHR,POS` reply to `$PASHQ,POS`: the stored reference position.
#[derive(Clone, Debug, PartialEq)]
pub struct ReferencePosition {
    /// Latitude, degrees north.
    pub lat_deg: f64,
    /// Longitude, degrees east.
    pub lon_deg: f64,
    /// Altitude, m.
    pub altitude_m: f64,
}

/// One satellite of `$PASHR,SAT` (note: azimuth before elevation).
#[derive(Clone, Debug, PartialEq)]
pub struct SatStatus {
    /// PRN.
    pub prn: u8,
    /// Azimuth, degrees.
    pub azimuth_deg: f64,
    /// Elevation, degrees.
    pub elevation_deg: f64,
    /// Signal-to-noise ratio (integer in [Z-RT], dB-Hz with a decimal in [Z-TRM]).
    pub snr: f64,
    /// `U`: used in the position.
    pub used: bool,
}

/// `$PASHR,RID`: receiver ID. The layout varies with the firmware, so the fields are kept.
#[derive(Clone, Debug, PartialEq)]
pub struct Rid {
    /// The first field (the receiver type code).
    pub receiver_type: String,
    /// All data fields after `RID`, as sent.
    pub fields: Vec<String>,
}

/// Parses the fields of a `$PASHR` sentence (`fields[0] == "PASHR"`).
pub(crate) fn parse(fields: &[&str]) -> Result<Sentence, PashrError> {
    let sub = fields.get(1).copied().unwrap_or("");
    if sub.len() != 3 || !sub.bytes().all(|c| c.is_ascii_uppercase()) {
        // Ashtech sentences name themselves with a letter code; OxTS starts with the time.
        return Err(PashrError::NotAshtech);
    }
    let data = &fields[2..];
    match sub {
        "POS" => parse_pos(data),
        "SAT" => parse_sat(data),
        "RID" => Ok(Sentence::PashrRid(Rid {
            receiver_type: data.first().copied().unwrap_or("").to_string(),
            fields: data.iter().map(|s| s.to_string()).collect(),
        })),
        "ACK" => Ok(Sentence::Ack),
        "NAK" => Ok(Sentence::Nak),
        _ => Ok(Sentence::Other {
            address: "PASHR".into(),
            fields: fields[1..].iter().map(|s| s.to_string()).collect(),
        }),
    }
}

fn parse_pos(d: &[&str]) -> Result<Sentence, PashrError> {
    match d.len() {
        17 => {
            let u8_field = |s: &str, name: &str| -> Result<Option<u8>, String> {
                Ok(field::uint_opt(s, name, 99)?.map(|v| v as u8))
            };
            Ok(Sentence::PashrPos(PashrPos {
                position_type: u8_field(d[0], "position type")?,
                satellites: u8_field(d[1], "satellites")?,
                time_ms: field::time_ms(d[2])?,
                lat_deg: field::angle(d[3], d[4], false)?,
                lon_deg: field::angle(d[5], d[6], true)?,
                altitude_m: field::f64_opt(d[7], "altitude")?,
                reserved: d[8].to_string(),
                course_deg: field::f64_opt(d[9], "course")?,
                speed_knots: field::f64_opt(d[10], "speed")?,
                vertical_velocity_dmps: field::f64_opt(d[11], "vertical velocity")?,
                pdop: field::f64_opt(d[12], "PDOP")?,
                hdop: field::f64_opt(d[13], "HDOP")?,
                vdop: field::f64_opt(d[14], "VDOP")?,
                tdop: field::f64_opt(d[15], "TDOP")?,
                firmware: d[16].to_string(),
            }))
        }
        5 => {
            let need = |v: Option<f64>, name: &str| v.ok_or_else(|| format!("{name} is empty"));
            Ok(Sentence::PashrRefPos(ReferencePosition {
                lat_deg: need(field::angle(d[0], d[1], false)?, "latitude")?,
                lon_deg: need(field::angle(d[2], d[3], true)?, "longitude")?,
                altitude_m: need(field::f64_opt(d[4], "altitude")?, "altitude")?,
            }))
        }
        n => Err(PashrError::Field(format!(
            "{n} data fields; POS has 17 (Z-family fix) or 5 (Z-12 reference position)"
        ))),
    }
}

fn parse_sat(d: &[&str]) -> Result<Sentence, PashrError> {
    let count = field::uint_opt(d.first().copied().unwrap_or(""), "satellite count", 32)?
        .ok_or_else(|| "satellite count is empty".to_string())? as usize;
    if d.len() != 1 + 5 * count {
        return Err(PashrError::Field(format!(
            "{count} satellites need {} fields, found {}",
            1 + 5 * count,
            d.len()
        )));
    }
    let mut sats = Vec::with_capacity(count);
    for g in d[1..].chunks_exact(5) {
        let need = |v: Option<f64>, name: &str| v.ok_or_else(|| format!("{name} is empty"));
        let prn = field::uint_opt(g[0], "PRN", 255)?.ok_or_else(|| "PRN is empty".to_string())?;
        let azimuth_deg = need(field::f64_opt(g[1], "azimuth")?, "azimuth")?;
        let elevation_deg = need(field::f64_opt(g[2], "elevation")?, "elevation")?;
        if !(0.0..360.0).contains(&azimuth_deg) || !(-90.0..=90.0).contains(&elevation_deg) {
            return Err(PashrError::Field(format!(
                "PRN {prn}: azimuth {azimuth_deg} or elevation {elevation_deg} out of range"
            )));
        }
        let snr = field::f64_opt(g[3], "SNR")?.unwrap_or(0.0);
        let used = match g[4] {
            "U" => true,
            "-" => false,
            other => {
                return Err(PashrError::Field(format!(
                    "PRN {prn}: used flag {other:?} is not U or -"
                )));
            }
        };
        sats.push(SatStatus {
            prn: prn as u8,
            azimuth_deg,
            elevation_deg,
            snr,
            used,
        });
    }
    Ok(Sentence::PashrSat(sats))
}
