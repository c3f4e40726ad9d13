//! Time scales: Unix nanoseconds (UTC), the proleptic Gregorian civil calendar, and the decimal
//! year the geomagnetic model is indexed by; and a parser for the times users type.
//!
//! - **Unix time** (`i64` ns since 1970-01-01T00:00:00Z) is adsim's time base (MCAP `log_time`).
//!   Like POSIX time it does not count leap seconds: every day has 86 400 s.
//! - **Decimal year**: `t = Y + (day_of_year − 1 + fraction_of_day) / days_in_year(Y)`, with
//!   365 or 366 days. January 1, 00:00 UTC is exactly `Y.0`. This is the convention of the IAGA
//!   Fortran IGRF code and of pyIGRF (docs/geomag.md §1.4).
//!
//! Everything here is `no_std` and allocation-free.

use crate::float;
use core::fmt;

/// Nanoseconds per second.
pub const NS_PER_SECOND: i64 = 1_000_000_000;
/// Nanoseconds per day (86 400 s).
pub const NS_PER_DAY: i64 = 86_400 * NS_PER_SECOND;
const SECONDS_PER_DAY: f64 = 86_400.0;

/// Whether `year` is a Gregorian leap year.
pub const fn is_leap_year(year: i32) -> bool {
    (year % 4 == 0 && year % 100 != 0) || year % 400 == 0
}

/// 365 or 366.
pub const fn days_in_year(year: i32) -> u32 {
    if is_leap_year(year) { 366 } else { 365 }
}

/// Days in `month` (1..=12) of `year`, or `None` for an invalid month.
pub const fn days_in_month(year: i32, month: u32) -> Option<u32> {
    match month {
        1 | 3 | 5 | 7 | 8 | 10 | 12 => Some(31),
        4 | 6 | 9 | 11 => Some(30),
        2 => Some(if is_leap_year(year) { 29 } else { 28 }),
        _ => None,
    }
}

/// Days from 1970-01-01 to the civil date (proleptic Gregorian; H. Hinnant's algorithm).
/// Assumes a valid month and day.
const fn days_from_civil(year: i64, month: u32, day: u32) -> i64 {
    let y = if month <= 2 { year - 1 } else { year };
    let era = y.div_euclid(400);
    let yoe = y - era * 400; // [0, 399]
    let mp = (month as i64 + 9) % 12; // March = 0
    let doy = (153 * mp + 2) / 5 + day as i64 - 1; // [0, 365]
    let doe = yoe * 365 + yoe / 4 - yoe / 100 + doy; // [0, 146096]
    era * 146_097 + doe - 719_468
}

/// The civil date (year, month, day) of a day count from 1970-01-01.
const fn civil_from_days(days: i64) -> (i64, u32, u32) {
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097; // [0, 146096]
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365; // [0, 399]
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100); // [0, 365]
    let mp = (5 * doy + 2) / 153; // [0, 11]
    let day = (doy - (153 * mp + 2) / 5 + 1) as u32;
    let month = if mp < 10 { mp + 3 } else { mp - 9 } as u32;
    let year = yoe + era * 400 + if month <= 2 { 1 } else { 0 };
    (year, month, day)
}

/// Decimal year of a day count since 1970-01-01 plus `seconds_of_day` (may exceed a day).
fn decimal_year_from_days(days: i64, seconds_of_day: f64) -> f64 {
    let (year, _, _) = civil_from_days(days);
    // Years of an i64 day count from f64 seconds fit i32 comfortably for any time in range.
    let year32 = year as i32;
    let day_of_year0 = days - days_from_civil(year, 1, 1);
    let fraction =
        (day_of_year0 as f64 + seconds_of_day / SECONDS_PER_DAY) / days_in_year(year32) as f64;
    year as f64 + fraction
}

/// Decimal year (IGRF convention, see the module doc) of a Unix time in ns.
pub fn decimal_year_from_unix_ns(t_ns: i64) -> f64 {
    let days = t_ns.div_euclid(NS_PER_DAY);
    let ns_of_day = t_ns.rem_euclid(NS_PER_DAY);
    decimal_year_from_days(days, ns_of_day as f64 / NS_PER_SECOND as f64)
}

/// Checks civil fields; `second` may be in `[0, 61)` to admit a leap second.
fn civil_is_valid(year: i32, month: u32, day: u32, hour: u32, minute: u32, second: f64) -> bool {
    let Some(dim) = days_in_month(year, month) else {
        return false;
    };
    (1..=dim).contains(&day)
        && hour < 24
        && minute < 60
        && second.is_finite()
        && (0.0..61.0).contains(&second)
}

/// Decimal year (IGRF convention) of a UTC civil date-time, or `None` if a field is invalid
/// (month 1..=12, day within the month, hour < 24, minute < 60, 0 ≤ second < 61).
pub fn decimal_year_from_civil(
    year: i32,
    month: u32,
    day: u32,
    hour: u32,
    minute: u32,
    second: f64,
) -> Option<f64> {
    if !civil_is_valid(year, month, day, hour, minute, second) {
        return None;
    }
    let days = days_from_civil(year as i64, month, day);
    Some(decimal_year_from_days(
        days,
        hour as f64 * 3600.0 + minute as f64 * 60.0 + second,
    ))
}

/// Unix time (ns) of a UTC civil date-time, rounded to the nearest ns; `None` if a field is
/// invalid (as for [`decimal_year_from_civil`]) or the time is outside the `i64` ns range
/// (1677-09-21 … 2262-04-11). Like POSIX time, a leap second `23:59:60.x` maps onto the first
/// second of the next day.
pub fn unix_ns_from_civil(
    year: i32,
    month: u32,
    day: u32,
    hour: u32,
    minute: u32,
    second: f64,
) -> Option<i64> {
    if !civil_is_valid(year, month, day, hour, minute, second) {
        return None;
    }
    let days = days_from_civil(year as i64, month, day) as i128;
    let whole_s = (hour as i128) * 3600 + (minute as i128) * 60;
    let second_ns = float::round(second * NS_PER_SECOND as f64) as i128;
    let total = (days * 86_400 + whole_s) * NS_PER_SECOND as i128 + second_ns;
    i64::try_from(total).ok()
}

/// The UTC civil date-time `(year, month, day, hour, minute, second)` of a Unix time in ns;
/// `second` in `[0, 60)` carries the fraction.
pub fn civil_from_unix_ns(t_ns: i64) -> (i32, u32, u32, u32, u32, f64) {
    let days = t_ns.div_euclid(NS_PER_DAY);
    let ns_of_day = t_ns.rem_euclid(NS_PER_DAY);
    let (year, month, day) = civil_from_days(days);
    let hour = (ns_of_day / (3600 * NS_PER_SECOND)) as u32;
    let minute = (ns_of_day / (60 * NS_PER_SECOND) % 60) as u32;
    let second = (ns_of_day % (60 * NS_PER_SECOND)) as f64 / NS_PER_SECOND as f64;
    // i64 ns spans years 1677..=2262: always fits i32.
    (year as i32, month, day, hour, minute, second)
}

/// Unix time (ns) of a decimal year (the inverse of [`decimal_year_from_unix_ns`], to within
/// the ~10 µs resolution of an f64 decimal year); `None` if non-finite or outside the `i64` ns
/// range.
pub fn unix_ns_from_decimal_year(decimal_year: f64) -> Option<i64> {
    if !decimal_year.is_finite() || !(1678.0..2262.0).contains(&decimal_year) {
        return None;
    }
    let year = float::floor(decimal_year);
    let year32 = year as i32;
    let days0 = days_from_civil(year32 as i64, 1, 1);
    let ns_in_year = (decimal_year - year) * days_in_year(year32) as f64 * NS_PER_DAY as f64;
    let total = days0 as i128 * NS_PER_DAY as i128 + float::round(ns_in_year) as i128;
    i64::try_from(total).ok()
}

/// Why a time string could not be parsed.
#[derive(Debug, Clone, Copy, PartialEq)]
#[non_exhaustive]
pub enum TimeParseError {
    /// The string is empty (or only whitespace).
    Empty,
    /// The text does not follow the grammar at byte `position` (of the trimmed string).
    Syntax {
        /// Byte offset of the first unexpected character (the length if the text ended early).
        position: usize,
        /// What was expected there.
        expected: &'static str,
    },
    /// A field is syntactically fine but out of range (month 13, February 30, hour 25, …).
    OutOfRange {
        /// Which field: `"month"`, `"day"`, `"hour"`, `"minute"`, `"second"`, `"utc offset"`.
        field: &'static str,
        /// The value given.
        value: f64,
    },
}

impl fmt::Display for TimeParseError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            TimeParseError::Empty => f.write_str(
                "empty time (expected an ISO 8601 UTC date or date-time, or a decimal year)",
            ),
            TimeParseError::Syntax { position, expected } => write!(
                f,
                "expected {expected} at byte {position} (accepted forms: 2011-06-01, 2011-06-01T12:30:00Z, \
                 2011-06-01T12:30:00.5+02:00, 2011.4137)"
            ),
            TimeParseError::OutOfRange { field, value } => {
                write!(f, "{field} {value} is out of range")
            }
        }
    }
}

impl core::error::Error for TimeParseError {}

/// A cursor over the ASCII bytes of a time string.
struct Cursor<'a> {
    bytes: &'a [u8],
    pos: usize,
}

impl Cursor<'_> {
    fn peek(&self) -> Option<u8> {
        self.bytes.get(self.pos).copied()
    }

    fn syntax(&self, expected: &'static str) -> TimeParseError {
        TimeParseError::Syntax {
            position: self.pos,
            expected,
        }
    }

    /// Exactly `count` decimal digits.
    fn digits(&mut self, count: usize, expected: &'static str) -> Result<u32, TimeParseError> {
        let mut value = 0u32;
        for _ in 0..count {
            match self.peek() {
                Some(b @ b'0'..=b'9') => {
                    value = value * 10 + u32::from(b - b'0');
                    self.pos += 1;
                }
                _ => return Err(self.syntax(expected)),
            }
        }
        Ok(value)
    }

    fn expect(&mut self, byte: u8, expected: &'static str) -> Result<(), TimeParseError> {
        if self.peek() == Some(byte) {
            self.pos += 1;
            Ok(())
        } else {
            Err(self.syntax(expected))
        }
    }

    fn at_end(&self) -> bool {
        self.pos == self.bytes.len()
    }
}

/// Parses a time and returns its decimal year (IGRF convention). Accepted forms (leading and
/// trailing whitespace ignored):
///
/// - an ISO 8601 calendar date, `YYYY-MM-DD` (00:00 UTC that day);
/// - an ISO 8601 / RFC 3339 date-time `YYYY-MM-DDThh:mm[:ss[.fff…]]` (`T`, `t` or a space
///   between), with `Z`, no suffix (taken as UTC) or a UTC offset `±hh:mm`, `±hhmm`, `±hh`;
///   second 60 (a leap second) is accepted and counts into the next minute, as in POSIX time;
/// - a decimal year, `YYYY` or `YYYY.fff…` (digits, one optional point; e.g. `2011.4137`).
///
/// The result is not range-checked against the geomagnetic model: [`crate::geomag::igrf()`] does
/// that.
///
/// ```
/// use adsim_core::time::parse_time;
/// assert_eq!(parse_time("2011-01-01").unwrap(), 2011.0);
/// assert!((parse_time("2011-06-01T00:00:00Z").unwrap() - 2011.413698630).abs() < 1e-9);
/// assert_eq!(parse_time("2011.5").unwrap(), 2011.5);
/// assert!(parse_time("2011-02-29").is_err());
/// ```
pub fn parse_time(s: &str) -> Result<f64, TimeParseError> {
    let s = s.trim();
    if s.is_empty() {
        return Err(TimeParseError::Empty);
    }
    let bytes = s.as_bytes();
    let is_date = bytes.len() > 4 && bytes[..4].iter().all(u8::is_ascii_digit) && bytes[4] == b'-';
    if is_date {
        parse_date_time(bytes)
    } else {
        parse_decimal_year(s)
    }
}

fn parse_decimal_year(s: &str) -> Result<f64, TimeParseError> {
    let bytes = s.as_bytes();
    let mut cur = Cursor { bytes, pos: 0 };
    let mut int_digits = 0;
    while let Some(b'0'..=b'9') = cur.peek() {
        cur.pos += 1;
        int_digits += 1;
    }
    if int_digits == 0 {
        return Err(cur.syntax("a decimal year (digits) or an ISO 8601 date YYYY-MM-DD"));
    }
    if cur.peek() == Some(b'.') {
        cur.pos += 1;
        let start = cur.pos;
        while let Some(b'0'..=b'9') = cur.peek() {
            cur.pos += 1;
        }
        if cur.pos == start {
            return Err(cur.syntax("digits after the decimal point"));
        }
    }
    if !cur.at_end() {
        return Err(cur.syntax("the end of the decimal year"));
    }
    // The grammar above is a subset of what core's f64 parser accepts.
    s.parse::<f64>().map_err(|_| TimeParseError::Syntax {
        position: 0,
        expected: "a decimal year",
    })
}

fn parse_date_time(bytes: &[u8]) -> Result<f64, TimeParseError> {
    let mut cur = Cursor { bytes, pos: 0 };
    let year = cur.digits(4, "a 4-digit year")? as i32;
    cur.expect(b'-', "'-' after the year")?;
    let month = cur.digits(2, "a 2-digit month")?;
    cur.expect(b'-', "'-' after the month")?;
    let day = cur.digits(2, "a 2-digit day")?;
    let Some(dim) = days_in_month(year, month) else {
        return Err(TimeParseError::OutOfRange {
            field: "month",
            value: month as f64,
        });
    };
    if !(1..=dim).contains(&day) {
        return Err(TimeParseError::OutOfRange {
            field: "day",
            value: day as f64,
        });
    }

    let mut seconds_of_day = 0.0;
    if !cur.at_end() {
        match cur.peek() {
            Some(b'T' | b't' | b' ') => cur.pos += 1,
            _ => return Err(cur.syntax("'T' before the time of day, or the end of the date")),
        }
        let hour = cur.digits(2, "a 2-digit hour")?;
        cur.expect(b':', "':' after the hour")?;
        let minute = cur.digits(2, "a 2-digit minute")?;
        let mut second = 0.0;
        if cur.peek() == Some(b':') {
            cur.pos += 1;
            second = f64::from(cur.digits(2, "a 2-digit second")?);
            if cur.peek() == Some(b'.') || cur.peek() == Some(b',') {
                cur.pos += 1;
                let mut scale = 0.1;
                let start = cur.pos;
                while let Some(b @ b'0'..=b'9') = cur.peek() {
                    second += f64::from(b - b'0') * scale;
                    scale *= 0.1;
                    cur.pos += 1;
                }
                if cur.pos == start {
                    return Err(cur.syntax("digits of the fraction of a second"));
                }
            }
        }
        if hour >= 24 {
            return Err(TimeParseError::OutOfRange {
                field: "hour",
                value: hour as f64,
            });
        }
        if minute >= 60 {
            return Err(TimeParseError::OutOfRange {
                field: "minute",
                value: minute as f64,
            });
        }
        if second >= 61.0 {
            return Err(TimeParseError::OutOfRange {
                field: "second",
                value: second,
            });
        }
        seconds_of_day = hour as f64 * 3600.0 + minute as f64 * 60.0 + second;
        seconds_of_day -= parse_utc_offset_s(&mut cur)?;
    }
    if !cur.at_end() {
        return Err(cur.syntax("the end of the time"));
    }
    // Normalise into [0, 1 day) so an offset or a leap second can move the date.
    let mut days = days_from_civil(year as i64, month, day);
    let day_shift = float::floor(seconds_of_day / SECONDS_PER_DAY);
    days += day_shift as i64;
    seconds_of_day -= day_shift * SECONDS_PER_DAY;
    Ok(decimal_year_from_days(days, seconds_of_day))
}

/// `Z`, nothing, or `±hh[:mm]` / `±hhmm`: the offset of local time from UTC, seconds.
fn parse_utc_offset_s(cur: &mut Cursor<'_>) -> Result<f64, TimeParseError> {
    let sign = match cur.peek() {
        None => return Ok(0.0),
        Some(b'Z' | b'z') => {
            cur.pos += 1;
            return Ok(0.0);
        }
        Some(b'+') => 1.0,
        Some(b'-') => -1.0,
        Some(_) => return Err(cur.syntax("'Z', a UTC offset (+hh:mm) or the end of the time")),
    };
    cur.pos += 1;
    let hours = cur.digits(2, "a 2-digit offset hour")?;
    let mut minutes = 0;
    if cur.peek() == Some(b':') {
        cur.pos += 1;
        minutes = cur.digits(2, "2-digit offset minutes")?;
    } else if matches!(cur.peek(), Some(b'0'..=b'9')) {
        minutes = cur.digits(2, "2-digit offset minutes")?;
    }
    if hours > 23 {
        return Err(TimeParseError::OutOfRange {
            field: "utc offset",
            value: hours as f64,
        });
    }
    if minutes > 59 {
        return Err(TimeParseError::OutOfRange {
            field: "utc offset",
            value: minutes as f64,
        });
    }
    Ok(sign * (hours as f64 * 3600.0 + minutes as f64 * 60.0))
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::expect_used)]
    use super::*;

    #[test]
    fn day_count_round_trips_over_many_centuries() {
        for days in (-800_000..800_000).step_by(37) {
            let (y, m, d) = civil_from_days(days);
            assert_eq!(days_from_civil(y, m, d), days, "{y}-{m}-{d}");
        }
        assert_eq!(civil_from_days(0), (1970, 1, 1));
        assert_eq!(days_from_civil(2000, 3, 1), 11_017);
    }
}
