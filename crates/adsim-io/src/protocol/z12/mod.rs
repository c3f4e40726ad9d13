//! Ashtech Z-12 GPS: NMEA 0183 and Ashtech `$PASHR` sentences, binary `$PASHR,PBN`/`MCA`
//! records, the fix tracker, encoders and set-up commands (docs: protocols.md §3–§5).
//!
//! [`Z12Decoder`] frames lines with the checksum enforced ([`line`]), hands GGA, GSA, RMC, VTG,
//! ZDA and GSV to the `nmea` crate where it copes ([`nmea`]: it cannot read a GSA with an
//! empty VDOP or any sentence over 102 characters, so those get our own parser), parses the
//! Ashtech sentences itself ([`pashr`]), decodes binary `$PASHR,PBN` PVT records ([`pbn`]) and
//! skips `$PASHR,MCA` by length. [`FixTracker`] merges one epoch's sentences into a [`GpsFix`].
//!
//! ```
//! use adsim_io::decode::Decoder;
//! use adsim_io::z12::{FixTracker, Sentence, Z12Decoder};
//!
//! let bytes = b"$GPGGA,183530.00,2037.76012,N,08704.07373,W,1,03,2.2,072.35,M,-13.9,M,,*6B\r\n";
//! let mut decoder = Z12Decoder::new();
//! let mut tracker = FixTracker::new(5.0);
//! for item in decoder.feed(bytes) {
//!     if let Ok(sentence) = item {
//!         assert!(matches!(sentence, Sentence::Gga(_)));
//!         tracker.update(&sentence);
//!     }
//! }
//! let fix = tracker.finish().unwrap();
//! assert!((fix.height_m - 58.45).abs() < 1e-9);
//! ```

use std::collections::VecDeque;

use crate::protocol::decode::{DecodeStats, Decoder, ProtocolError};

pub mod command;
pub mod encode;
mod error;
pub mod fix;
pub mod line;
pub mod nmea;
pub mod pashr;
pub mod pbn;

pub use encode::{encode_gga, encode_gsa, encode_gsa_with_prns, encode_pashr_pos, encode_rmc};
pub use error::Z12Error;
pub use fix::{FixTracker, GpsFix};
pub use line::MAX_SENTENCE_LEN;
pub use pashr::{PashrPos, ReferencePosition, Rid, SatStatus};
pub use pbn::Pbn;

use line::{BinaryRecord, Framed, Framer};

/// A UTC calendar date.
#[derive(Copy, Clone, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct Date {
    /// Year (four digits).
    pub year: i32,
    /// Month 1–12.
    pub month: u32,
    /// Day 1–31.
    pub day: u32,
}

/// `$xxGGA`: time, position, fix quality, satellites, HDOP, MSL altitude, geoid separation.
#[derive(Clone, Debug, PartialEq)]
pub struct Gga {
    /// UTC milliseconds since midnight.
    pub time_ms: Option<u32>,
    /// Latitude, degrees north.
    pub lat_deg: Option<f64>,
    /// Longitude, degrees east.
    pub lon_deg: Option<f64>,
    /// Fix quality indicator: 0 no fix, 1 GPS, 2 differential, 3 (Ashtech) carrier-phase
    /// differential / PPS, 4 RTK fixed, 5 RTK float, 6 estimated, 7 manual, 8 simulation.
    pub quality: u8,
    /// Satellites used.
    pub satellites: Option<u8>,
    /// HDOP.
    pub hdop: Option<f64>,
    /// Altitude above mean sea level (the geoid), m.
    pub altitude_msl_m: Option<f64>,
    /// Geoid separation (geoid above the WGS-84 ellipsoid), m.
    pub geoid_separation_m: Option<f64>,
}

/// `$xxGSA`: fix dimension, satellites used, DOPs.
#[derive(Clone, Debug, PartialEq)]
pub struct Gsa {
    /// `A` automatic 2-D/3-D selection (true) or `M` manual.
    pub automatic: bool,
    /// 1 no fix, 2 2-D, 3 3-D.
    pub fix_dimension: u8,
    /// PRNs of the satellites used.
    pub prns: Vec<u8>,
    /// PDOP.
    pub pdop: Option<f64>,
    /// HDOP.
    pub hdop: Option<f64>,
    /// VDOP (empty in the AC12's 2-D fixes).
    pub vdop: Option<f64>,
}

/// `$xxRMC`: time, date, status, position, speed and course.
#[derive(Clone, Debug, PartialEq)]
pub struct Rmc {
    /// UTC milliseconds since midnight.
    pub time_ms: Option<u32>,
    /// UTC date.
    pub date: Option<Date>,
    /// Status `A` (valid) rather than `V`.
    pub valid: bool,
    /// Latitude, degrees north.
    pub lat_deg: Option<f64>,
    /// Longitude, degrees east.
    pub lon_deg: Option<f64>,
    /// Speed over ground, knots.
    pub speed_knots: Option<f64>,
    /// Course over ground, degrees from true north.
    pub course_deg: Option<f64>,
}

/// `$xxVTG`: course and speed over ground.
#[derive(Clone, Debug, PartialEq)]
pub struct Vtg {
    /// Course over ground, degrees from true north.
    pub course_deg: Option<f64>,
    /// Speed over ground, knots.
    pub speed_knots: Option<f64>,
}

/// `$xxZDA`: time and date.
#[derive(Clone, Debug, PartialEq)]
pub struct Zda {
    /// UTC milliseconds since midnight.
    pub time_ms: Option<u32>,
    /// UTC date.
    pub date: Option<Date>,
}

/// One satellite of a GSV sentence.
#[derive(Clone, Debug, PartialEq)]
pub struct SatelliteInView {
    /// PRN.
    pub prn: u32,
    /// Elevation, degrees.
    pub elevation_deg: Option<f64>,
    /// Azimuth, degrees.
    pub azimuth_deg: Option<f64>,
    /// Signal-to-noise ratio, dB-Hz (empty when not tracked).
    pub snr_dbhz: Option<f64>,
}

/// `$xxGSV`: satellites in view, one part of a sequence.
#[derive(Clone, Debug, PartialEq)]
pub struct Gsv {
    /// Sentences in the sequence.
    pub sentences: u16,
    /// This sentence's number, from 1.
    pub index: u16,
    /// Satellites in view in all.
    pub in_view: u16,
    /// Up to four satellites.
    pub satellites: Vec<SatelliteInView>,
}

/// One decoded sentence or record.
#[derive(Clone, Debug, PartialEq)]
#[non_exhaustive]
pub enum Sentence {
    /// GGA.
    Gga(Gga),
    /// GSA.
    Gsa(Gsa),
    /// RMC.
    Rmc(Rmc),
    /// VTG.
    Vtg(Vtg),
    /// ZDA.
    Zda(Zda),
    /// GSV.
    Gsv(Gsv),
    /// `$PASHR,POS` in its Z-family 18-field form (a position fix with DOPs).
    PashrPos(PashrPos),
    /// `$PASHR,POS` in the older Z-12 5-field form: the stored reference (antenna) position.
    PashrRefPos(ReferencePosition),
    /// `$PASHR,SAT`: satellite status.
    PashrSat(Vec<SatStatus>),
    /// `$PASHR,RID`: receiver ID and firmware.
    PashrRid(Rid),
    /// `$PASHR,ACK`: a set-up command was accepted.
    Ack,
    /// `$PASHR,NAK`: a set-up command was refused.
    Nak,
    /// A binary `$PASHR,PBN` position/velocity/time record.
    Pbn(Pbn),
    /// A binary `$PASHR,MCA` raw measurement record (checked and skipped; not decoded).
    Mca,
    /// A valid sentence of another type: the address (`GPGLL`, `PASHR`, ...) and the fields
    /// after it.
    Other {
        /// The address field without `$`.
        address: String,
        /// The data fields.
        fields: Vec<String>,
    },
}

impl Sentence {
    /// A short name of the type: `GGA`, `PASHR,POS`, `PASHR,XMG`, `GPGLL`, ...
    pub fn type_name(&self) -> String {
        match self {
            Sentence::Gga(_) => "GGA".into(),
            Sentence::Gsa(_) => "GSA".into(),
            Sentence::Rmc(_) => "RMC".into(),
            Sentence::Vtg(_) => "VTG".into(),
            Sentence::Zda(_) => "ZDA".into(),
            Sentence::Gsv(_) => "GSV".into(),
            Sentence::PashrPos(_) => "PASHR,POS".into(),
            Sentence::PashrRefPos(_) => "PASHR,POS(ref)".into(),
            Sentence::PashrSat(_) => "PASHR,SAT".into(),
            Sentence::PashrRid(_) => "PASHR,RID".into(),
            Sentence::Ack => "PASHR,ACK".into(),
            Sentence::Nak => "PASHR,NAK".into(),
            Sentence::Pbn(_) => "PASHR,PBN".into(),
            Sentence::Mca => "PASHR,MCA".into(),
            Sentence::Other { address, fields } => match fields.first() {
                Some(sub) if address == "PASHR" => format!("PASHR,{sub}"),
                _ => address.clone(),
            },
        }
    }
}

/// Parses one complete line `$...*hh` (no terminator). `at` and `total` (the bytes of the
/// line with its terminator) go into the error.
pub fn parse_line(at: u64, text: &[u8], total: usize) -> Result<Sentence, Z12Error> {
    let body = line::check_line(at, text, total)?;
    let fields: Vec<&str> = body.split(',').collect();
    let address = fields.first().copied().unwrap_or("");
    let field_error = |sentence: String, reason: String| Z12Error::Field {
        at,
        bytes: total,
        sentence,
        reason,
    };
    if address == "PASHR" {
        return match pashr::parse(&fields) {
            Ok(s) => Ok(s),
            Err(pashr::PashrError::NotAshtech) => Err(Z12Error::NotAshtech { at, bytes: total }),
            Err(pashr::PashrError::Field(reason)) => {
                let sub = fields.get(1).copied().unwrap_or("");
                Err(field_error(format!("PASHR,{sub}"), reason))
            }
        };
    }
    if address.len() == 5 && address.bytes().all(|c| c.is_ascii_uppercase()) {
        let kind = &address[2..];
        // Printable ASCII, checked above.
        let text_str = core::str::from_utf8(text).unwrap_or("");
        if let Some(result) = nmea::parse_standard(text_str, &fields, kind) {
            return result.map_err(|reason| field_error(kind.to_string(), reason));
        }
    }
    Ok(Sentence::Other {
        address: address.to_string(),
        fields: fields.iter().skip(1).map(|f| f.to_string()).collect(),
    })
}

/// The push-style Z-12 decoder: NMEA framing with the checksum enforced, Ashtech sentences,
/// binary records by length. Any chunking gives the same output; after garbage it resyncs on
/// the next `$`. Call [`Z12Decoder::finish`] at the end of a file to flush what is held.
#[derive(Debug, Default)]
pub struct Z12Decoder {
    framer: Framer,
    stats: DecodeStats,
    out: VecDeque<Result<Sentence, Z12Error>>,
    offset: u64,
    last_was_frame: bool,
}

impl Z12Decoder {
    /// A new decoder.
    pub fn new() -> Self {
        Self::default()
    }

    /// End of input: whatever is held is delivered (a last line with a checksum but no
    /// terminator) or reported as dropped; [`Decoder::poll`] then yields it.
    pub fn finish(&mut self) {
        self.framer.finish();
        self.drain();
    }

    fn deliver(&mut self, result: Result<Sentence, Z12Error>, total: usize) {
        match result {
            Ok(s) => {
                self.stats.frames += 1;
                self.stats.frame_bytes += total as u64;
                self.last_was_frame = true;
                self.out.push_back(Ok(s));
            }
            Err(e) => self.reject(e, total),
        }
    }

    fn reject(&mut self, e: Z12Error, bytes: usize) {
        self.stats.dropped_bytes += bytes as u64;
        self.stats.count_error(e.kind());
        self.last_was_frame = false;
        self.out.push_back(Err(e));
    }

    fn drain(&mut self) {
        while let Some(framed) = self.framer.out.pop_front() {
            match framed {
                Framed::Line { at, text, total } => {
                    let result = parse_line(at, &text, total);
                    self.deliver(result, total);
                }
                Framed::Binary { at, record, bytes } => {
                    let total = bytes.len();
                    let result = match record {
                        BinaryRecord::Mca => Ok(Sentence::Mca),
                        BinaryRecord::Pbn => Pbn::from_payload(&bytes[11..total - 2])
                            .map(Sentence::Pbn)
                            .map_err(|reason| Z12Error::Field {
                                at,
                                bytes: total,
                                sentence: "PASHR,PBN".into(),
                                reason,
                            }),
                    };
                    self.deliver(result, total);
                }
                Framed::Trailer => {
                    if self.last_was_frame {
                        self.stats.frame_bytes += 1;
                    } else {
                        self.stats.dropped_bytes += 1;
                    }
                }
                Framed::Dropped(e) => {
                    let n = e.bytes();
                    self.reject(e, n);
                }
            }
        }
    }
}

impl Decoder for Z12Decoder {
    type Frame = Sentence;
    type Error = Z12Error;

    fn push_byte(&mut self, byte: u8) {
        self.stats.bytes_in += 1;
        self.framer.step(byte, self.offset);
        self.offset += 1;
        self.drain();
    }

    fn poll(&mut self) -> Option<Result<Sentence, Z12Error>> {
        self.out.pop_front()
    }

    fn pending(&self) -> usize {
        self.framer.pending()
    }

    fn stats(&self) -> &DecodeStats {
        &self.stats
    }
}

/// The Z-12's serial baud rate as adsim uses it (9600).
pub const DEFAULT_BAUD: u32 = 9_600;

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::expect_used)]
    use super::*;
    use crate::protocol::decode::DecodeErrorKind;

    fn one(bytes: &[u8]) -> (Vec<Sentence>, Vec<Z12Error>) {
        let mut d = Z12Decoder::new();
        let (mut ok, mut err) = (Vec::new(), Vec::new());
        for item in d.feed(bytes) {
            match item {
                Ok(s) => ok.push(s),
                Err(e) => err.push(e),
            }
        }
        d.finish();
        while let Some(item) = d.poll() {
            match item {
                Ok(s) => ok.push(s),
                Err(e) => err.push(e),
            }
        }
        (ok, err)
    }

    #[test]
    fn five_field_pos_is_the_reference_position() {
        let line = line::frame_line("PASHR,POS,3722.3622300,N,12159.8274100,W,+00012.34");
        let (ok, err) = one(line.as_bytes());
        assert!(err.is_empty(), "{err:?}");
        let Sentence::PashrRefPos(r) = &ok[0] else {
            panic!("{ok:?}")
        };
        assert!((r.lat_deg - (37.0 + 22.36223 / 60.0)).abs() < 1e-12);
        assert!((r.lon_deg + (121.0 + 59.82741 / 60.0)).abs() < 1e-12);
        assert_eq!(r.altitude_m, 12.34);
    }

    #[test]
    fn sentences_over_102_characters_are_read() {
        let mut body = String::from("PASHR,SAT,12");
        for prn in 1..=12 {
            body.push_str(&format!(",{prn:02},{:03},{:02},50.5,U", prn * 20, prn * 5));
        }
        let sat = line::frame_line(&body);
        assert!(sat.len() > 150);
        let gga = line::frame_line(
            "GPGGA,193221.0000,2037.727920000,N,08704.084780000,W,1,04,1.70,-30.40000000000,M,-13.9000000000,M,0000,0000",
        );
        assert!(gga.len() > 104);
        let (ok, err) = one(format!("{sat}{gga}").as_bytes());
        assert!(err.is_empty(), "{err:?}");
        let Sentence::PashrSat(s) = &ok[0] else {
            panic!()
        };
        assert_eq!(s.len(), 12);
        assert_eq!(
            (s[11].prn, s[11].azimuth_deg, s[11].elevation_deg, s[11].snr),
            (12, 240.0, 60.0, 50.5)
        );
        let Sentence::Gga(g) = &ok[1] else { panic!() };
        assert_eq!(g.time_ms, Some(70_341_000));
        assert_eq!(
            (g.altitude_msl_m, g.geoid_separation_m),
            (Some(-30.4), Some(-13.9))
        );
    }

    #[test]
    fn the_nmea_crate_refuses_an_empty_vdop_and_we_do_not() {
        let line = "$GPGSA,A,2,02,10,28,,,,,,,,,,02.2,02.2,*14";
        assert!(::nmea::parse_str(line).is_err());
        let (ok, err) = one(format!("{line}\r\n").as_bytes());
        assert!(err.is_empty());
        assert!(matches!(&ok[0], Sentence::Gsa(g) if g.vdop.is_none() && g.pdop == Some(2.2)));
    }

    #[test]
    fn bad_lines_get_their_own_error_kinds() {
        let good = "$GPZDA,183531.00,23,12,2007,00,00*6C\r\n";
        let cases: [(&str, DecodeErrorKind); 6] = [
            (
                "$GPZDA,183531.00,23,12,2007,00,00*6D\r\n",
                DecodeErrorKind::Checksum,
            ),
            (
                "$GPZDA,183531.00,23,12,2007,00,00\r\n",
                DecodeErrorKind::Framing,
            ),
            ("$GPZDA,1835", DecodeErrorKind::Framing),
            (
                "$PASHR,204132.000,010.51,T,+00.39,-00.79,-00.84,0.151,0.075,0.555,1,0*03\r\n",
                DecodeErrorKind::Unsupported,
            ),
            ("PASHR,SAT,02,28,139,38,46,U", DecodeErrorKind::Range),
            (
                "GPGGA,256161.00,2037.76012,N,08704.07373,W,1,03,2.2,072.35,M,-13.9,M,,",
                DecodeErrorKind::Range,
            ),
        ];
        for (bad, kind) in cases {
            // Bodies without `$` get a correct checksum: their fault is in a field.
            let bad = if bad.starts_with('$') {
                bad.to_string()
            } else {
                line::frame_line(bad)
            };
            let (ok, err) = one(format!("{bad}{good}").as_bytes());
            assert_eq!(ok.len(), 1, "{bad}: {ok:?} {err:?}");
            assert_eq!(err.len(), 1, "{bad}: {err:?}");
            assert_eq!(err[0].kind(), kind, "{bad}: {}", err[0]);
            assert_eq!(err[0].at(), 0);
        }
        let long = format!("${}\r\n{good}", "A".repeat(400));
        let (ok, err) = one(long.as_bytes());
        assert_eq!((ok.len(), err.len()), (1, 1));
        assert_eq!(err[0].kind(), DecodeErrorKind::BufferFull);
        assert_eq!(err[0].bytes(), 402);
    }

    #[test]
    fn an_ascii_pbn_reply_is_not_taken_for_binary() {
        let ascii = line::frame_line(
            "PASHR,PBN,66944000,????,305000.1,-6000000.2,2233000.3,0.0,0.00,0.00,0.00,0.0,219",
        );
        let (ok, err) = one(format!("{ascii}$PASHR,ACK*3D\r\n").as_bytes());
        assert!(err.is_empty(), "{err:?}");
        assert_eq!(ok.len(), 2);
        assert_eq!(ok[0].type_name(), "PASHR,PBN");
        assert!(matches!(ok[0], Sentence::Other { .. }));
        assert_eq!(ok[1], Sentence::Ack);
    }

    #[test]
    fn a_false_binary_header_loses_nothing_after_it() {
        let (ok, err) = one(b"$PASHR,MCA,\x01\x02$PASHR,ACK*3D\r\n$PASHR,NAK*30\r\n");
        assert_eq!(ok, vec![Sentence::Ack, Sentence::Nak]);
        assert_eq!(err.len(), 1);
        assert!(
            matches!(
                err[0],
                Z12Error::BinaryLength {
                    record: "MCA",
                    bytes: 13,
                    ..
                }
            ),
            "{err:?}"
        );
    }
}
