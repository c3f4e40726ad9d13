//! Framing: bytes → `$...*hh` lines and length-framed binary `$PASHR,MCA`/`$PASHR,PBN` records.
//!
//! A byte-at-a-time state machine. Lines end at CR or LF (an LF right after the CR belongs to
//! the same line; `ac12.log` uses LF alone). A `$` inside a line starts a new sentence and drops
//! the old one as truncated. Binary records are read by length after their 11-byte header,
//! because their payload holds `$`, CR and LF bytes; one that does not end in CR LF (or fails
//! its checksum) at its length is read again as an ASCII line (the `$PASHQ,PBN` reply is ASCII),
//! so nothing is lost to a false header.

use std::collections::VecDeque;

use super::error::Z12Error;
use super::pbn::{MCA_LEN, PBN_LEN, mca_checksum_ok, pbn_checksum};

/// Longest line the framer holds, `$` to the checksum (a 12-satellite `$PASHR,SAT` is ~180).
pub const MAX_SENTENCE_LEN: usize = 255;

/// The binary Ashtech records framed by length.
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub(crate) enum BinaryRecord {
    Mca,
    Pbn,
}

impl BinaryRecord {
    fn from_header(header: &[u8]) -> Option<BinaryRecord> {
        match header {
            b"$PASHR,MCA," => Some(BinaryRecord::Mca),
            b"$PASHR,PBN," => Some(BinaryRecord::Pbn),
            _ => None,
        }
    }

    pub(crate) fn total_len(self) -> usize {
        match self {
            BinaryRecord::Mca => MCA_LEN,
            BinaryRecord::Pbn => PBN_LEN,
        }
    }

    pub(crate) fn name(self) -> &'static str {
        match self {
            BinaryRecord::Mca => "MCA",
            BinaryRecord::Pbn => "PBN",
        }
    }
}

/// What the framer hands to the decoder.
#[derive(Debug)]
pub(crate) enum Framed {
    /// A line `$...` without its terminator; `total` counts the terminator bytes too.
    Line {
        at: u64,
        text: Vec<u8>,
        total: usize,
    },
    /// A complete binary record (header, payload, CR LF) that passed its checks.
    Binary {
        at: u64,
        record: BinaryRecord,
        bytes: Vec<u8>,
    },
    /// An LF following the CR that ended the previous line: it belongs to that line.
    Trailer,
    /// Bytes dropped, with the reason.
    Dropped(Z12Error),
}

#[derive(Copy, Clone, Debug, PartialEq, Eq)]
enum State {
    Idle,
    Line,
    /// A line grown beyond the buffer: skipped to its end; `.1` bytes so far.
    Skip(u64, usize),
    Binary(BinaryRecord),
}

/// The framing state machine.
#[derive(Debug)]
pub(crate) struct Framer {
    buf: [u8; MAX_SENTENCE_LEN],
    len: usize,
    /// Stream offset of `buf[0]`.
    start: u64,
    state: State,
    /// Set while re-reading a failed binary record as ASCII: its header is not binary again.
    replay: Option<BinaryRecord>,
    /// The next 11-byte header is not to be read as binary (set with `replay`).
    no_binary: bool,
    /// A run of garbage bytes not yet reported: (offset, count).
    garbage: Option<(u64, usize)>,
    after_cr: bool,
    pub(crate) out: VecDeque<Framed>,
}

impl Default for Framer {
    fn default() -> Self {
        Framer {
            buf: [0; MAX_SENTENCE_LEN],
            len: 0,
            start: 0,
            state: State::Idle,
            replay: None,
            no_binary: false,
            garbage: None,
            after_cr: false,
            out: VecDeque::new(),
        }
    }
}

impl Framer {
    /// Bytes held: a partial frame, or garbage not yet reported.
    pub(crate) fn pending(&self) -> usize {
        let held = match self.state {
            State::Skip(_, n) => n,
            _ => self.len,
        };
        held + self.garbage.map_or(0, |(_, n)| n)
    }

    fn flush_garbage(&mut self) {
        if let Some((at, bytes)) = self.garbage.take() {
            self.out
                .push_back(Framed::Dropped(Z12Error::Garbage { at, bytes }));
        }
    }

    fn begin(&mut self, off: u64) {
        self.buf[0] = b'$';
        self.len = 1;
        self.start = off;
        self.state = State::Line;
    }

    /// The first line of a replayed binary record failed too: say it was the binary record.
    fn line_failed(&mut self, err: Z12Error) {
        let err = match self.replay.take() {
            Some(record) => Z12Error::BinaryLength {
                at: err.at(),
                bytes: err.bytes(),
                record: record.name(),
            },
            None => err,
        };
        self.out.push_back(Framed::Dropped(err));
    }

    /// Takes one byte at stream offset `off`.
    pub(crate) fn step(&mut self, b: u8, off: u64) {
        match self.state {
            State::Idle => {
                if b == b'$' {
                    self.flush_garbage();
                    self.after_cr = false;
                    self.begin(off);
                } else if self.after_cr && b == b'\n' {
                    self.after_cr = false;
                    self.out.push_back(Framed::Trailer);
                } else {
                    self.after_cr = false;
                    match &mut self.garbage {
                        Some((_, n)) => *n += 1,
                        None => self.garbage = Some((off, 1)),
                    }
                }
            }
            State::Line => {
                if b == b'$' {
                    let err = Z12Error::Truncated {
                        at: self.start,
                        bytes: self.len,
                    };
                    self.line_failed(err);
                    self.begin(off);
                } else if b == b'\r' || b == b'\n' {
                    self.replay = None;
                    self.out.push_back(Framed::Line {
                        at: self.start,
                        text: self.buf[..self.len].to_vec(),
                        total: self.len + 1,
                    });
                    self.len = 0;
                    self.state = State::Idle;
                    self.after_cr = b == b'\r';
                } else if self.len == MAX_SENTENCE_LEN {
                    self.state = State::Skip(self.start, self.len + 1);
                    self.len = 0;
                } else {
                    self.buf[self.len] = b;
                    self.len += 1;
                    if self.len == 11 {
                        if let Some(record) = BinaryRecord::from_header(&self.buf[..11])
                            && !self.no_binary
                        {
                            self.state = State::Binary(record);
                        }
                        self.no_binary = false;
                    }
                }
            }
            State::Skip(at, n) => {
                if b == b'$' || b == b'\r' || b == b'\n' {
                    let bytes = if b == b'$' { n } else { n + 1 };
                    self.line_failed(Z12Error::TooLong { at, bytes });
                    self.state = State::Idle;
                    if b == b'$' {
                        self.begin(off);
                    } else {
                        self.after_cr = b == b'\r';
                    }
                } else {
                    self.state = State::Skip(at, n + 1);
                }
            }
            State::Binary(record) => {
                // Binary records are shorter than the buffer (69 < 255).
                self.buf[self.len] = b;
                self.len += 1;
                if self.len == record.total_len() {
                    self.binary_complete(record);
                }
            }
        }
    }

    fn binary_complete(&mut self, record: BinaryRecord) {
        let n = self.len;
        let bytes = &self.buf[..n];
        let framed_ok = bytes[n - 2..] == *b"\r\n";
        if framed_ok {
            let payload = &bytes[11..n - 2];
            let check = match record {
                BinaryRecord::Mca => {
                    if mca_checksum_ok(payload) {
                        Ok(())
                    } else {
                        let found = u16::from(payload[payload.len() - 1]);
                        let computed = payload[..payload.len() - 1].iter().fold(0u8, |a, &c| a ^ c);
                        Err((u16::from(computed), found))
                    }
                }
                BinaryRecord::Pbn => {
                    let (computed, found) = pbn_checksum(payload);
                    if computed == found {
                        Ok(())
                    } else {
                        Err((computed, found))
                    }
                }
            };
            match check {
                Ok(()) => {
                    self.out.push_back(Framed::Binary {
                        at: self.start,
                        record,
                        bytes: bytes.to_vec(),
                    });
                    self.len = 0;
                    self.state = State::Idle;
                    return;
                }
                Err((computed, found)) if !looks_ascii(payload) => {
                    // Right length, right terminator, wrong sum: a corrupted record.
                    self.out
                        .push_back(Framed::Dropped(Z12Error::BinaryChecksum {
                            at: self.start,
                            bytes: n,
                            record: record.name(),
                            computed,
                            found,
                        }));
                    self.len = 0;
                    self.state = State::Idle;
                    return;
                }
                Err(_) => {}
            }
        }
        // Not a binary record after all: read the same bytes again as ASCII.
        let mut copy = [0u8; MAX_SENTENCE_LEN];
        copy[..n].copy_from_slice(bytes);
        let start = self.start;
        self.len = 0;
        self.state = State::Idle;
        self.replay = Some(record);
        self.no_binary = true;
        for (i, &c) in copy[..n].iter().enumerate() {
            self.step(c, start + i as u64);
        }
    }

    /// End of input: reports what is held. A last line with a checksum but no terminator is
    /// delivered.
    pub(crate) fn finish(&mut self) {
        match self.state {
            State::Idle => {}
            State::Line => {
                let text = &self.buf[..self.len];
                if text.len() >= 4 && text[text.len() - 3] == b'*' {
                    self.replay = None;
                    self.out.push_back(Framed::Line {
                        at: self.start,
                        text: text.to_vec(),
                        total: self.len,
                    });
                } else {
                    let err = Z12Error::Truncated {
                        at: self.start,
                        bytes: self.len,
                    };
                    self.line_failed(err);
                }
            }
            State::Binary(record) => {
                // Cut short: maybe not binary at all. Read it again as ASCII, then finish.
                let n = self.len;
                let mut copy = [0u8; MAX_SENTENCE_LEN];
                copy[..n].copy_from_slice(&self.buf[..n]);
                let start = self.start;
                self.len = 0;
                self.state = State::Idle;
                self.replay = Some(record);
                self.no_binary = true;
                for (i, &c) in copy[..n].iter().enumerate() {
                    self.step(c, start + i as u64);
                }
                self.finish();
                return;
            }
            State::Skip(at, bytes) => self.line_failed(Z12Error::TooLong { at, bytes }),
        }
        self.len = 0;
        self.state = State::Idle;
        self.replay = None;
        self.no_binary = false;
        self.after_cr = false;
        self.flush_garbage();
    }
}

/// An ASCII-form record (printable, with a `*`) rather than binary data.
fn looks_ascii(payload: &[u8]) -> bool {
    payload.iter().all(|&c| (0x20..0x7f).contains(&c)) && payload.contains(&b'*')
}

/// XOR of the bytes between `$` and `*` (exclusive).
pub fn nmea_checksum(body: &[u8]) -> u8 {
    body.iter().fold(0, |a, &c| a ^ c)
}

/// Checks a line `$body*hh` (no terminator) and returns `body`.
pub(crate) fn check_line(at: u64, text: &[u8], total: usize) -> Result<&str, Z12Error> {
    if !text.iter().all(|&c| (0x20..0x7f).contains(&c)) {
        return Err(Z12Error::NotAscii { at, bytes: total });
    }
    let n = text.len();
    if n < 4 || text[n - 3] != b'*' {
        return Err(Z12Error::MissingChecksum { at, bytes: total });
    }
    let found = match (hex_digit(text[n - 2]), hex_digit(text[n - 1])) {
        (Some(h), Some(l)) => (h << 4) | l,
        _ => return Err(Z12Error::MissingChecksum { at, bytes: total }),
    };
    let body = &text[1..n - 3];
    let computed = nmea_checksum(body);
    if computed != found {
        return Err(Z12Error::Checksum {
            at,
            bytes: total,
            computed,
            found,
        });
    }
    // All printable ASCII, so valid UTF-8.
    core::str::from_utf8(body).map_err(|_| Z12Error::NotAscii { at, bytes: total })
}

fn hex_digit(c: u8) -> Option<u8> {
    match c {
        b'0'..=b'9' => Some(c - b'0'),
        b'A'..=b'F' => Some(c - b'A' + 10),
        b'a'..=b'f' => Some(c - b'a' + 10),
        _ => None,
    }
}

/// Wraps `body` (without `$`) into a full line `$body*hh\r\n`.
pub fn frame_line(body: &str) -> String {
    format!("${body}*{:02X}\r\n", nmea_checksum(body.as_bytes()))
}

/// Field readers shared by the sentence parsers: empty fields are `None`, bad ones an error
/// naming the field.
pub(crate) mod field {
    /// An optional float.
    pub(crate) fn f64_opt(s: &str, name: &str) -> Result<Option<f64>, String> {
        if s.is_empty() {
            return Ok(None);
        }
        match s.parse::<f64>() {
            Ok(v) if v.is_finite() => Ok(Some(v)),
            _ => Err(format!("{name} {s:?} is not a number")),
        }
    }

    /// An optional unsigned integer of at most `max`.
    pub(crate) fn uint_opt(s: &str, name: &str, max: u32) -> Result<Option<u32>, String> {
        if s.is_empty() {
            return Ok(None);
        }
        match s.parse::<u32>() {
            Ok(v) if v <= max => Ok(Some(v)),
            _ => Err(format!("{name} {s:?} is not an integer in 0..={max}")),
        }
    }

    /// `hhmmss[.sss]` → UTC ms since midnight.
    pub(crate) fn time_ms(s: &str) -> Result<Option<u32>, String> {
        if s.is_empty() {
            return Ok(None);
        }
        let bad = || format!("UTC time {s:?} is not hhmmss.ss");
        if s.len() < 6 || !s.as_bytes()[..6].iter().all(u8::is_ascii_digit) {
            return Err(bad());
        }
        let num = |a: usize| {
            u32::from(s.as_bytes()[a] - b'0') * 10 + u32::from(s.as_bytes()[a + 1] - b'0')
        };
        let (h, m) = (num(0), num(2));
        let sec: f64 = s[4..].parse().map_err(|_| bad())?;
        // 60 allows a leap second.
        if h > 23 || m > 59 || !(0.0..61.0).contains(&sec) {
            return Err(bad());
        }
        Ok(Some(
            (h * 3600 + m * 60) * 1000 + (sec * 1000.0).round() as u32,
        ))
    }

    /// `ddmm.mmmm` / `dddmm.mmmm` with hemisphere → signed degrees.
    pub(crate) fn angle(value: &str, hemi: &str, lon: bool) -> Result<Option<f64>, String> {
        let what = if lon { "longitude" } else { "latitude" };
        if value.is_empty() && hemi.is_empty() {
            return Ok(None);
        }
        let deg_digits = if lon { 3 } else { 2 };
        let bad = || {
            format!(
                "{what} {value:?},{hemi:?} is not d{}mm.mmm,H",
                "d".repeat(deg_digits - 1)
            )
        };
        let dot = value.find('.').unwrap_or(value.len());
        if dot < deg_digits + 2 || !value.as_bytes()[..dot].iter().all(u8::is_ascii_digit) {
            return Err(bad());
        }
        let deg: f64 = value[..dot - 2].parse().map_err(|_| bad())?;
        let min: f64 = value[dot - 2..].parse().map_err(|_| bad())?;
        let limit = if lon { 180.0 } else { 90.0 };
        let v = deg + min / 60.0;
        if min >= 60.0 || v > limit {
            return Err(bad());
        }
        let sign = match (hemi, lon) {
            ("N", false) | ("E", true) => 1.0,
            ("S", false) | ("W", true) => -1.0,
            _ => return Err(bad()),
        };
        Ok(Some(sign * v))
    }

    /// `ddmmyy` → date (years 80–99 are 19xx).
    pub(crate) fn date_ddmmyy(s: &str) -> Result<Option<super::super::Date>, String> {
        if s.is_empty() {
            return Ok(None);
        }
        let bad = || format!("date {s:?} is not ddmmyy");
        if s.len() != 6 || !s.bytes().all(|c| c.is_ascii_digit()) {
            return Err(bad());
        }
        let num = |a: usize| {
            u32::from(s.as_bytes()[a] - b'0') * 10 + u32::from(s.as_bytes()[a + 1] - b'0')
        };
        let (day, month, yy) = (num(0), num(2), num(4));
        let year = if yy >= 80 { 1900 + yy } else { 2000 + yy } as i32;
        date(year, month, day).map(Some).ok_or_else(bad)
    }

    /// A valid calendar date.
    pub(crate) fn date(year: i32, month: u32, day: u32) -> Option<super::super::Date> {
        let days = match month {
            1 | 3 | 5 | 7 | 8 | 10 | 12 => 31,
            4 | 6 | 9 | 11 => 30,
            2 if (year % 4 == 0 && year % 100 != 0) || year % 400 == 0 => 29,
            2 => 28,
            _ => return None,
        };
        (1..=days)
            .contains(&day)
            .then_some(super::super::Date { year, month, day })
    }
}
