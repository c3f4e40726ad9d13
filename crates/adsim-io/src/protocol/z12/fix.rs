//! [`GpsFix`] and the [`FixTracker`] that merges one epoch's sentences into it.
//!
//! An epoch is the set of sentences with the same UTC time of day. Sentences with their own
//! time (GGA, RMC, `$PASHR,POS`, PBN) open an epoch; one with a different time closes it and
//! yields its fix. Sentences without a time (GSA, GSV, VTG, `$PASHR,SAT`) join the open
//! epoch. ZDA gives only the date: the AC12 sends its ZDA 1–2 s ahead of the GGA ("crazy
//! times", `ac12.log`), so its time never splits an epoch. [`FixTracker::finish`] yields the
//! last epoch at the end of a stream.
//!
//! Cycle end: waiting for the next epoch's first sentence would hold every fix back a whole
//! epoch (and stamp it with the next epoch's receive time). Like gpsd, the tracker learns the
//! sentence type that ends the receiver's cycle — the last type of an epoch, sent once per
//! epoch, in [`CYCLE_END_EPOCHS`] epochs in a row — and from then on yields the fix as soon as
//! that sentence arrives. A sentence that still carries the time of an epoch already yielded
//! shows the learned end was wrong (a 10 Hz GGA with a 1 Hz RMC after it): that sentence is
//! left out (counted in [`FixTracker::late_sentences`]; a fix is never yielded twice for one
//! epoch) and its type is never trusted as the end again.
//!
//! Where several sentences carry a quantity, the most precise wins: latitude/longitude from
//! GGA (5–6 decimal minutes), else `$PASHR,POS`, else PBN, else RMC (4 decimals); ellipsoidal
//! height = GGA altitude + geoid separation, else POS altitude (ellipsoidal by default), else
//! PBN; DOPs from GSA, gaps filled from POS (and HDOP from GGA, PDOP from PBN); velocity from
//! PBN (3-D), else speed and course from POS/RMC/VTG with the vertical rate from POS.

use serde::{Deserialize, Serialize};

use super::pbn::gps_minus_utc_s;
use super::{Date, Sentence};

/// The DESIGN.md limit: fixes with PDOP ≥ 5 are not used.
pub const DEFAULT_PDOP_LIMIT: f64 = 5.0;

const KNOTS_TO_MPS: f64 = 1852.0 / 3600.0;
const DAY_MS: i64 = 86_400_000;

/// One merged fix (the `/gps/fix` message of the run file).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GpsFix {
    /// UTC time of the fix, ns since the Unix epoch, when the date is known.
    pub time_unix_ns: Option<i64>,
    /// UTC time of day of the fix, ms since midnight, from the sentences' own time fields.
    #[serde(default)]
    pub time_of_day_ms: Option<u32>,
    /// Latitude, degrees north (WGS-84).
    pub lat_deg: f64,
    /// Longitude, degrees east.
    pub lon_deg: f64,
    /// Height above the WGS-84 ellipsoid, m (0 when no sentence gave one; then not usable).
    pub height_m: f64,
    /// Geoid separation from GGA, m (ellipsoidal height − MSL altitude).
    #[serde(default)]
    pub geoid_separation_m: Option<f64>,
    /// Position dilution of precision.
    pub pdop: Option<f64>,
    /// Horizontal dilution of precision.
    pub hdop: Option<f64>,
    /// Vertical dilution of precision.
    pub vdop: Option<f64>,
    /// Satellites used.
    pub satellites: Option<u8>,
    /// Velocity in NED, m/s. Down is 0 when only speed and course were sent (see
    /// `velocity_down_known`).
    pub velocity_ned_mps: Option<[f64; 3]>,
    /// Whether the down component of `velocity_ned_mps` was measured.
    #[serde(default)]
    pub velocity_down_known: bool,
    /// Fix quality in GGA's code: 0 no fix, 1 GPS, 2 differential, 3 carrier-phase
    /// differential, 4 RTK fixed, 5 RTK float, ...
    #[serde(default)]
    pub quality: u8,
    /// 2 (2-D) or 3 (3-D) from GSA, when sent.
    #[serde(default)]
    pub fix_dimension: Option<u8>,
    /// A fix, with a height, and PDOP known and below the tracker's limit.
    pub usable: bool,
}

impl GpsFix {
    /// A usable 3-D fix at a position, for simulators and tests: quality 1, the given DOPs.
    pub fn at(lat_deg: f64, lon_deg: f64, height_m: f64, time_unix_ns: Option<i64>) -> GpsFix {
        GpsFix {
            time_unix_ns,
            time_of_day_ms: time_unix_ns.map(|t| t.div_euclid(1_000_000).rem_euclid(DAY_MS) as u32),
            lat_deg,
            lon_deg,
            height_m,
            geoid_separation_m: None,
            pdop: Some(1.8),
            hdop: Some(1.0),
            vdop: Some(1.5),
            satellites: Some(8),
            velocity_ned_mps: None,
            velocity_down_known: false,
            quality: 1,
            fix_dimension: Some(3),
            usable: true,
        }
    }
}

/// Days from 1970-01-01 to a civil date (proleptic Gregorian).
pub fn days_from_civil(year: i32, month: u32, day: u32) -> i64 {
    let y = i64::from(year) - i64::from(month <= 2);
    let era = y.div_euclid(400);
    let yoe = y - era * 400;
    let m = i64::from(month);
    let doy = (153 * (if m > 2 { m - 3 } else { m + 9 }) + 2) / 5 + i64::from(day) - 1;
    let doe = yoe * 365 + yoe / 4 - yoe / 100 + doy;
    era * 146_097 + doe - 719_468
}

/// The civil date of a day count from 1970-01-01.
pub fn civil_from_days(days: i64) -> Date {
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let day = (doy - (153 * mp + 2) / 5 + 1) as u32;
    let month = if mp < 10 { mp + 3 } else { mp - 9 } as u32;
    let year = (yoe + era * 400 + i64::from(month <= 2)) as i32;
    Date { year, month, day }
}

/// The date of an instant `time_ms` (time of day) given a date known at `ref_ms`: shifted by
/// a day when the two times are more than 12 h apart (a midnight between them).
fn date_for(date: Date, ref_ms: u32, time_ms: u32) -> Date {
    let diff = i64::from(time_ms) - i64::from(ref_ms);
    let days = days_from_civil(date.year, date.month, date.day);
    if diff > DAY_MS / 2 {
        civil_from_days(days - 1)
    } else if diff < -DAY_MS / 2 {
        civil_from_days(days + 1)
    } else {
        date
    }
}

#[derive(Clone, Debug, Default)]
struct Epoch {
    time_ms: Option<u32>,
    /// (lat, lon, rank): lower rank = more precise source.
    position: Option<(f64, f64, u8)>,
    altitude_msl_m: Option<f64>,
    geoid_separation_m: Option<f64>,
    pos_altitude_m: Option<f64>,
    pbn_height_m: Option<f64>,
    gsa_dops: [Option<f64>; 3],
    pos_dops: [Option<f64>; 3],
    gga_hdop: Option<f64>,
    pbn_pdop: Option<f64>,
    gga_sats: Option<u8>,
    pos_sats: Option<u8>,
    gsa_sats: Option<u8>,
    gga_quality: Option<u8>,
    pos_quality: Option<u8>,
    pbn_seen: bool,
    rmc_valid: Option<bool>,
    fix_dimension: Option<u8>,
    speed_course: Option<(f64, f64)>,
    vertical_up_mps: Option<f64>,
    pbn_velocity: Option<[f64; 3]>,
    date: Option<(Date, u32)>,
    any: bool,
}

impl Epoch {
    fn set_position(&mut self, lat: Option<f64>, lon: Option<f64>, rank: u8) {
        if let (Some(lat), Some(lon)) = (lat, lon)
            && self.position.is_none_or(|(_, _, r)| rank < r)
        {
            self.position = Some((lat, lon, rank));
        }
    }
}

/// Epochs in a row that must end with the same sentence type (sent once in each) before the
/// tracker yields fixes at that sentence instead of at the next epoch's first.
pub const CYCLE_END_EPOCHS: u8 = 3;

/// What the tracker knows of the receiver's cycle (see the module docs).
#[derive(Clone, Debug, Default)]
struct Cycle {
    /// Sentence types of the open epoch, in order of first arrival, with their counts.
    types: Vec<(String, u32)>,
    /// The type that ended the last epochs, and in how many epochs in a row.
    candidate: Option<(String, u8)>,
    /// Types that proved not to end the cycle (a sentence of a yielded epoch came after them).
    not_end: Vec<String>,
    /// The time of the epoch yielded at its cycle end, until the next epoch's time shows up.
    closed_early_ms: Option<u32>,
    /// Sentences left out because their epoch had already been yielded.
    late: u64,
}

/// Merges sentences into fixes, one per epoch (see the module docs).
#[derive(Clone, Debug)]
pub struct FixTracker {
    pdop_limit: f64,
    accept_missing_pdop: bool,
    epoch: Epoch,
    /// The last known date and the time of day it was valid at.
    date: Option<(Date, u32)>,
    cycle: Cycle,
    /// The time (of day, and UTC where known) of the last fix yielded.
    last_yielded: Option<(u32, Option<i64>)>,
    /// Epochs with the time of the fix yielded just before, not yielded again.
    repeated: u64,
}

impl Default for FixTracker {
    fn default() -> Self {
        FixTracker::new(DEFAULT_PDOP_LIMIT)
    }
}

impl FixTracker {
    /// A tracker that marks fixes with PDOP ≥ `pdop_limit` (or no PDOP) unusable.
    pub fn new(pdop_limit: f64) -> Self {
        FixTracker {
            pdop_limit,
            accept_missing_pdop: false,
            epoch: Epoch::default(),
            date: None,
            cycle: Cycle::default(),
            last_yielded: None,
            repeated: 0,
        }
    }

    /// Epochs left out because they had the time of the fix yielded just before (a receiver
    /// sending an epoch's sentences again after others): one fix per epoch.
    pub fn repeated_epochs(&self) -> u64 {
        self.repeated
    }

    /// Sentences left out because they came after their epoch's fix had been yielded at the
    /// learned cycle end.
    pub fn late_sentences(&self) -> u64 {
        self.cycle.late
    }

    /// The sentence type the tracker has learned to end an epoch with, once trusted.
    pub fn cycle_end(&self) -> Option<&str> {
        match &self.cycle.candidate {
            Some((t, n)) if *n >= CYCLE_END_EPOCHS => Some(t),
            _ => None,
        }
    }

    /// Learns from an epoch that ends (closed by the next epoch's time, not early).
    fn learn_cycle_end(&mut self) {
        let c = &mut self.cycle;
        let last = c.types.last().cloned();
        c.types.clear();
        match last {
            Some((t, 1)) if !c.not_end.contains(&t) => match &mut c.candidate {
                Some((ct, n)) if *ct == t => *n = n.saturating_add(1),
                _ => c.candidate = Some((t, 1)),
            },
            _ => c.candidate = None,
        }
    }

    /// Whether a fix without any PDOP (a receiver sending GGA alone) may be usable (default
    /// false: the PDOP limit cannot be checked).
    pub fn accept_missing_pdop(mut self, accept: bool) -> Self {
        self.accept_missing_pdop = accept;
        self
    }

    /// Sets the date (e.g. from the host clock, for a Z-12 that sends no RMC or ZDA), valid at
    /// UTC time of day `time_ms`; later sentences' dates replace it.
    pub fn set_date(&mut self, date: Date, time_ms: u32) {
        self.date = Some((date, time_ms));
    }

    /// The PDOP limit.
    pub fn pdop_limit(&self) -> f64 {
        self.pdop_limit
    }

    fn leap_s(&self) -> i32 {
        let known = self.epoch.date.or(self.date);
        known.map_or(18, |(d, _)| gps_minus_utc_s(d.year, d.month, d.day))
    }

    /// Takes one sentence; returns the fix of the previous epoch when this one starts a new
    /// epoch.
    pub fn update(&mut self, sentence: &Sentence) -> Option<GpsFix> {
        let time = match sentence {
            Sentence::Gga(g) => g.time_ms,
            Sentence::Rmc(r) => r.time_ms,
            Sentence::PashrPos(p) => p.time_ms,
            Sentence::Pbn(p) => Some(p.utc_ms_of_day(self.leap_s())),
            _ => None,
        };
        let type_name = sentence.type_name();
        if let (Some(t), Some(closed)) = (time, self.cycle.closed_early_ms) {
            if t == closed {
                // The epoch was yielded too early: its type is no cycle end.
                self.cycle.late += 1;
                if let Some((ct, _)) = self.cycle.candidate.take()
                    && !self.cycle.not_end.contains(&ct)
                {
                    self.cycle.not_end.push(ct);
                }
                return None;
            }
            self.cycle.closed_early_ms = None;
        }
        let mut out = None;
        if let (Some(t), Some(open)) = (time, self.epoch.time_ms)
            && t != open
        {
            self.learn_cycle_end();
            out = self.close();
        }
        match self.cycle.types.iter_mut().find(|(t, _)| *t == type_name) {
            Some((_, n)) => *n += 1,
            None => self.cycle.types.push((type_name.clone(), 1)),
        }
        self.apply(sentence, time);
        if out.is_none()
            && self.cycle_end() == Some(type_name.as_str())
            && let Some(t) = self.epoch.time_ms
        {
            self.cycle.types.clear();
            self.cycle.closed_early_ms = Some(t);
            out = self.close();
        }
        out
    }

    fn apply(&mut self, sentence: &Sentence, time: Option<u32>) {
        let e = &mut self.epoch;
        if e.time_ms.is_none() {
            e.time_ms = time;
        }
        match sentence {
            Sentence::Gga(g) => {
                e.any = true;
                e.set_position(g.lat_deg, g.lon_deg, 0);
                e.altitude_msl_m = g.altitude_msl_m;
                e.geoid_separation_m = g.geoid_separation_m;
                e.gga_hdop = g.hdop;
                e.gga_sats = g.satellites;
                e.gga_quality = Some(g.quality);
            }
            Sentence::Gsa(g) => {
                e.gsa_dops = [g.pdop, g.hdop, g.vdop];
                e.fix_dimension = Some(g.fix_dimension);
                if !g.prns.is_empty() {
                    e.gsa_sats = Some(g.prns.len() as u8);
                }
            }
            Sentence::Rmc(r) => {
                e.any = true;
                e.set_position(r.lat_deg, r.lon_deg, 3);
                e.rmc_valid = Some(r.valid);
                if let (Some(s), Some(c)) = (r.speed_knots, r.course_deg) {
                    e.speed_course.get_or_insert((s, c));
                }
                if let (Some(d), Some(t)) = (r.date, r.time_ms) {
                    e.date = Some((d, t));
                }
            }
            Sentence::Vtg(v) => {
                if let (Some(s), Some(c)) = (v.speed_knots, v.course_deg) {
                    e.speed_course.get_or_insert((s, c));
                }
            }
            Sentence::Zda(z) => {
                if let (Some(d), Some(t)) = (z.date, z.time_ms)
                    && e.date.is_none()
                {
                    e.date = Some((d, t));
                }
            }
            Sentence::PashrPos(p) => {
                e.any = true;
                e.set_position(p.lat_deg, p.lon_deg, 1);
                e.pos_altitude_m = p.altitude_m;
                e.pos_dops = [p.pdop, p.hdop, p.vdop];
                e.pos_sats = p.satellites;
                e.pos_quality = Some(match p.position_type {
                    None => 0,
                    Some(0) => 1,
                    Some(1) => 2,
                    Some(2) => 5,
                    Some(_) => 4,
                });
                if let (Some(s), Some(c)) = (p.speed_knots, p.course_deg) {
                    e.speed_course = Some((s, c));
                }
                e.vertical_up_mps = p.vertical_velocity_dmps.map(|v| v / 10.0);
            }
            Sentence::Pbn(p) => {
                e.any = true;
                if let Some((lat, lon, h)) = p.geodetic() {
                    e.set_position(Some(lat), Some(lon), 2);
                    e.pbn_height_m = Some(h);
                    e.pbn_velocity = p.velocity_ned_mps();
                }
                e.pbn_pdop = Some(p.pdop);
                e.pbn_seen = true;
            }
            _ => {}
        }
    }

    /// Ends the stream: the fix of the open epoch, if it has a position.
    pub fn finish(&mut self) -> Option<GpsFix> {
        self.cycle.types.clear();
        self.cycle.closed_early_ms = None;
        self.close()
    }

    fn close(&mut self) -> Option<GpsFix> {
        let fix = self.close_epoch()?;
        if let Some(t) = fix.time_of_day_ms {
            if let Some((last_t, last_ns)) = self.last_yielded
                && last_t == t
                && (last_ns == fix.time_unix_ns || last_ns.is_none() || fix.time_unix_ns.is_none())
            {
                self.repeated += 1;
                return None;
            }
            self.last_yielded = Some((t, fix.time_unix_ns));
        }
        Some(fix)
    }

    fn close_epoch(&mut self) -> Option<GpsFix> {
        let e = std::mem::take(&mut self.epoch);
        if let Some(d) = e.date {
            self.date = Some(d);
        }
        let (lat_deg, lon_deg, _) = e.position?;
        let height = match (e.altitude_msl_m, e.geoid_separation_m) {
            (Some(a), Some(s)) => Some(a + s),
            _ => e.pos_altitude_m.or(e.pbn_height_m),
        };
        let pdop = e.gsa_dops[0].or(e.pos_dops[0]).or(e.pbn_pdop);
        let hdop = e.gsa_dops[1].or(e.pos_dops[1]).or(e.gga_hdop);
        let vdop = e.gsa_dops[2].or(e.pos_dops[2]);
        let satellites = e.gga_sats.or(e.pos_sats).or(e.gsa_sats);
        let quality = e
            .gga_quality
            .or(e.pos_quality)
            .or(e.pbn_seen.then_some(1))
            .or(e.rmc_valid.map(u8::from))
            .unwrap_or(0);
        let (velocity_ned_mps, velocity_down_known) = match (e.pbn_velocity, e.speed_course) {
            (Some(v), _) => (Some(v), true),
            (None, Some((knots, course))) => {
                let v = knots * KNOTS_TO_MPS;
                let (s, c) = course.to_radians().sin_cos();
                let down = e.vertical_up_mps.map(|u| -u);
                (Some([v * c, v * s, down.unwrap_or(0.0)]), down.is_some())
            }
            (None, None) => (None, false),
        };
        let (time_unix_ns, date_after) = match (e.time_ms, self.date) {
            (Some(t), Some((d, ref_ms))) => {
                let day = date_for(d, ref_ms, t);
                // A date outside what an i64 of ns holds (1677-2262; a ZDA's year is any four
                // digits): no time, not an overflow.
                let ns = days_from_civil(day.year, day.month, day.day)
                    .checked_mul(DAY_MS)
                    .and_then(|ms| ms.checked_add(i64::from(t)))
                    .and_then(|ms| ms.checked_mul(1_000_000));
                match ns {
                    Some(ns) => (Some(ns), Some((day, t))),
                    None => (None, self.date),
                }
            }
            _ => (None, self.date),
        };
        self.date = date_after;
        let has_fix = quality > 0 && e.fix_dimension != Some(1) && e.rmc_valid != Some(false);
        let pdop_ok = match pdop {
            Some(p) => p < self.pdop_limit,
            None => self.accept_missing_pdop,
        };
        Some(GpsFix {
            time_unix_ns,
            time_of_day_ms: e.time_ms,
            lat_deg,
            lon_deg,
            height_m: height.unwrap_or(0.0),
            geoid_separation_m: e.geoid_separation_m,
            pdop,
            hdop,
            vdop,
            satellites,
            velocity_ned_mps,
            velocity_down_known,
            quality,
            fix_dimension: e.fix_dimension,
            usable: has_fix && height.is_some() && pdop_ok,
        })
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::expect_used)]
    use super::*;

    #[test]
    fn civil_days_round_trip() {
        assert_eq!(days_from_civil(1970, 1, 1), 0);
        assert_eq!(days_from_civil(2007, 12, 23), 13_870);
        for d in [-800_000i64, -1, 0, 13_870, 20_000, 2_000_000] {
            let c = civil_from_days(d);
            assert_eq!(days_from_civil(c.year, c.month, c.day), d);
        }
    }

    #[test]
    fn date_follows_midnight() {
        let d = Date {
            year: 2007,
            month: 12,
            day: 31,
        };
        let next = date_for(d, 86_399_000, 1_000);
        assert_eq!(
            next,
            Date {
                year: 2008,
                month: 1,
                day: 1
            }
        );
        assert_eq!(date_for(next, 1_000, 86_399_000), d);
    }

    #[test]
    fn gps_fix_round_trips_through_json() {
        let mut fix = GpsFix::at(
            -23.20844975,
            -45.86138141,
            609.222,
            Some(1_000_000_000_000_000_000),
        );
        fix.velocity_ned_mps = Some([0.5, -0.25, 0.0]);
        let json = serde_json::to_string(&fix).unwrap();
        assert!(json.contains("\"lat_deg\":-23.20844975"), "{json}");
        let back: GpsFix = serde_json::from_str(&json).unwrap();
        assert_eq!(back, fix);
        // Files written before the optional fields existed still load.
        let minimal = r#"{"time_unix_ns":null,"lat_deg":1.0,"lon_deg":2.0,"height_m":3.0,"pdop":null,"hdop":null,"vdop":null,"satellites":null,"velocity_ned_mps":null,"usable":false}"#;
        let old: GpsFix = serde_json::from_str(minimal).unwrap();
        assert_eq!((old.quality, old.time_of_day_ms), (0, None));
    }
}
