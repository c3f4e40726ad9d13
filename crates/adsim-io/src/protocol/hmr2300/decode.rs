//! Framing of the 28-byte ASCII and 7-byte binary formats, with resynchronisation.
//!
//! At every buffer position the decoder asks two questions: do the next 28 bytes make an ASCII
//! line (strict structure: sign, digits or leading spaces, commas at 3, 12 and 21, separator
//! spaces, CR at 27), and do the next bytes make binary frames (CR at offset 6 of three
//! consecutive 7-byte frames, or of one frame once the stream is locked to binary)? The two
//! are exclusive (an ASCII line has a digit where a binary frame has its CR). When neither can
//! still be true, one byte is dropped and the question is asked again one byte later: the
//! smallest safe step, so a frame right after garbage is not lost. Consecutive dropped bytes
//! make one error. While the stream is ASCII, binary frames are not looked for inside what may
//! be a line (fewer than 28 bytes after a CR): a switch to binary output begins after the CR
//! of the `BINARY ON` reply.

use super::{Hmr2300Error, MagFrame, MagSample, OutputFormat};
use crate::protocol::decode::{DecodeErrorKind, DecodeStats, Decoder, Drain, ProtocolError};
use crate::protocol::ring::Ring;

/// Bytes of an ASCII sample line, CR included.
pub const ASCII_FRAME_LEN: usize = 28;
/// Bytes of a binary sample frame, CR included.
pub const BINARY_FRAME_LEN: usize = 7;
/// Consecutive binary frames whose CR must line up before an unlocked decoder trusts the
/// alignment (a data byte can be 0x0D, so one CR proves little).
pub const BINARY_CONFIRM_FRAMES: usize = 3;

/// The largest change of the field vector between two samples that a real field can give at
/// the unit's slowest rate (10 samples/s), counts (5000 = 0.33 G, the length of the difference
/// vector): with the Earth's field at most 0.65 G, that is a turn of 30° within 0.1 s
/// (300°/s), ten times an air-bearing table's slew or a car's cornering. At a known rate the
/// bound is this step per 0.1 s scaled to the sample period
/// ([`Hmr2300Decoder::max_field_step_counts`]). Frames that jump further are noise: binary
/// frames (no checksum) lined up by garbage that ends in 0x0D, ASCII lines (no checksum
/// either) with a digit changed into another digit.
pub const MAX_FIELD_JUMP_COUNTS: i32 = 5_000;

/// The rate [`MAX_FIELD_JUMP_COUNTS`] is the step at: the unit's slowest, so the bound holds at
/// any rate when the rate is not known.
const SLOWEST_RATE_SPS: u16 = 10;

/// A pause in the stream at least this long, s, is counted by the clock
/// ([`Hmr2300Decoder::stream_paused`]): no unit streaming at 10–154 samples/s falls silent
/// that long, while a pulled cable or a power cycle does. Shorter pauses are the host's read
/// cadence, which the bytes already account for.
pub const PAUSE_COUNTED_S: f64 = 0.5;

const CR: u8 = b'\r';
const LF: u8 = b'\n';
const BUF_LEN: usize = 2 * ASCII_FRAME_LEN;
const QUEUE_LEN: usize = 8;

type Item = Result<MagFrame, Hmr2300Error>;

#[derive(Copy, Clone, Debug)]
struct Run {
    at_byte: u64,
    dropped: u32,
}

/// Push-style HMR2300 decoder: ASCII or binary, recognised from the bytes (see the module
/// docs of [`crate::protocol::hmr2300`]).
///
/// A LF directly after an ASCII line (a terminal program saving CR as CR LF) is taken as part
/// of the line's terminator and counted in the frame bytes. At the end of a stream call
/// [`Hmr2300Decoder::finish`]: it delivers binary frames still waiting for confirmation
/// (if their CRs line up as far as the bytes go) and reports what is left as truncated.
#[derive(Clone, Debug)]
pub struct Hmr2300Decoder {
    buf: [u8; BUF_LEN],
    len: usize,
    queue: Ring<Item, QUEUE_LEN>,
    stats: DecodeStats,
    binary_locked: bool,
    ascii_locked: bool,
    after_ascii_frame: bool,
    run: Option<Run>,
    overflow: u32,
    offset: u64,
    eof: bool,
    since_line_start: usize,
    /// Bytes from `buf[0]` already known to fit an ASCII line's layout.
    ascii_checked: usize,
    /// Whether `process` stopped with a full queue (so `poll` must resume it).
    stalled: bool,
    /// The last sample delivered: the reference of the plausibility check.
    last: Option<MagSample>,
    /// The last candidate rejected as implausible: a next candidate close to it re-acquires
    /// (the field really moved, e.g. across a gap in the stream).
    rejected: Option<MagSample>,
    /// The unit's sample rate, when known: the plausibility bound is the field's largest step
    /// in one sample period.
    rate_sps: Option<u16>,
    /// Stream offset just after the last sample delivered: the bytes from there to a candidate
    /// tell how many sample periods at least lie between them.
    last_end: u64,
    /// Sample periods the stream was silent for since the last sample delivered
    /// ([`Hmr2300Decoder::stream_paused`]).
    paused_periods: u64,
}

impl Default for Hmr2300Decoder {
    fn default() -> Self {
        Self::new()
    }
}

enum Check {
    Frame(MagSample),
    OutOfRange { axis: u8, value: i32 },
    Partial,
    No,
}

enum Step {
    Progress,
    NeedMore,
}

impl Hmr2300Decoder {
    /// A decoder that does not yet know the format.
    pub const fn new() -> Self {
        Hmr2300Decoder {
            buf: [0; BUF_LEN],
            len: 0,
            queue: Ring::new(),
            stats: DecodeStats {
                bytes_in: 0,
                frame_bytes: 0,
                dropped_bytes: 0,
                frames: 0,
                errors: [0; 8],
            },
            binary_locked: false,
            ascii_locked: false,
            after_ascii_frame: false,
            run: None,
            overflow: 0,
            offset: 0,
            eof: false,
            since_line_start: 0,
            ascii_checked: 0,
            stalled: false,
            last: None,
            rejected: None,
            rate_sps: None,
            last_end: 0,
            paused_periods: 0,
        }
    }

    /// Tells the decoder the unit's sample rate (`*ddR=`), or that it is not known (`None`,
    /// the default): the plausibility check then allows the field's step in one period of
    /// this rate instead of one of the slowest rate. A rate below the slowest counts as the
    /// slowest. Set it only when the unit was set up at that rate: a unit running slower than
    /// told would have its real steps at a fast turn refused.
    pub fn set_sample_rate(&mut self, rate_sps: Option<u16>) {
        self.rate_sps = rate_sps;
    }

    /// No bytes came for `seconds` before the ones about to be fed (a caller that stamps its
    /// reads tells the decoder the time between them): a cable pulled and plugged back in, a
    /// unit power-cycled. The field may have moved by the largest step of every sample period
    /// in that time (the unit turned while its stream was down), so the plausibility bound of
    /// the next candidate widens by them and the first sample after the pause is delivered
    /// instead of refused. Pauses shorter than [`PAUSE_COUNTED_S`] (and non-finite or negative
    /// values, e.g. a host clock stepped back) change nothing.
    pub fn stream_paused(&mut self, seconds: f64) {
        if seconds >= PAUSE_COUNTED_S {
            let rate = self
                .rate_sps
                .unwrap_or(SLOWEST_RATE_SPS)
                .max(SLOWEST_RATE_SPS);
            // A float to integer `as` saturates: an absurd pause gives u64::MAX, not a panic.
            let periods = (seconds * f64::from(rate)) as u64;
            self.paused_periods = self.paused_periods.saturating_add(periods);
        }
    }

    /// The sample rate the plausibility check assumes, if one was set.
    pub fn sample_rate(&self) -> Option<u16> {
        self.rate_sps
    }

    /// The largest field step between two consecutive samples the decoder takes for real,
    /// counts (length of the difference vector): [`MAX_FIELD_JUMP_COUNTS`] per 0.1 s, i.e.
    /// 300°/s of the strongest Earth field, over one sample period (1000 counts at 50
    /// samples/s, 5000 when the rate is not known).
    pub fn max_field_step_counts(&self) -> i32 {
        let rate = self
            .rate_sps
            .unwrap_or(SLOWEST_RATE_SPS)
            .max(SLOWEST_RATE_SPS);
        MAX_FIELD_JUMP_COUNTS * i32::from(SLOWEST_RATE_SPS) / i32::from(rate)
    }

    /// When the field jumps from `from` to `to` by more than `limit` counts: the axis that
    /// jumped most, with its two values.
    fn jump(from: &MagSample, to: &MagSample, limit: i64) -> Option<(u8, i16, i16)> {
        let d = |a: usize| i64::from(to.counts[a]) - i64::from(from.counts[a]);
        let squared: i64 = (0..3).map(|a| d(a) * d(a)).sum();
        if squared <= limit.saturating_mul(limit) {
            return None;
        }
        let axis = (0..3).max_by_key(|&a| d(a).abs()).unwrap_or(0);
        Some((axis as u8, from.counts[axis], to.counts[axis]))
    }

    /// The format of the last frame delivered, if any.
    pub fn format(&self) -> Option<OutputFormat> {
        if self.binary_locked {
            Some(OutputFormat::Binary)
        } else if self.ascii_locked {
            Some(OutputFormat::Ascii)
        } else {
            None
        }
    }

    /// Ends the stream: the returned iterator yields what the held bytes still give (binary
    /// frames short of confirmation, then a [`Hmr2300Error::Truncated`] for the rest). Run it
    /// to its end. Bytes pushed afterwards start a new stretch of stream.
    pub fn finish(&mut self) -> Finish<'_> {
        self.eof = true;
        Drain::new(self)
    }

    fn process(&mut self) {
        loop {
            if self.queue.is_full() {
                self.stalled = true;
                return;
            }
            if self.overflow > 0 {
                let dropped = self.overflow;
                self.overflow = 0;
                self.queue.push(Err(Hmr2300Error::Overflow { dropped }));
                continue;
            }
            if let Step::NeedMore = self.step() {
                self.stalled = false;
                return;
            }
        }
    }

    fn step(&mut self) -> Step {
        if self.len == 0 {
            if self.eof
                && let Some(run) = self.run.take()
            {
                self.emit_error(Hmr2300Error::Truncated {
                    at_byte: run.at_byte,
                    len: run.dropped,
                });
                return Step::Progress;
            }
            return Step::NeedMore;
        }
        let eof = self.eof;
        if self.after_ascii_frame {
            self.after_ascii_frame = false;
            if self.buf[0] == LF {
                self.stats.frame_bytes += 1;
                self.shift(1);
                return Step::Progress;
            }
        }
        let ascii = check_ascii(&self.buf[..self.len], self.ascii_checked);
        if let Check::Partial = ascii {
            self.ascii_checked = self.len;
        }
        match ascii {
            Check::Frame(sample) => {
                if self.close_run() {
                    return Step::Progress;
                }
                if let Some((axis, from, to)) = self.implausible(&sample, OutputFormat::Ascii) {
                    // The line's structure is certain (28 bytes to its CR): it goes whole.
                    self.rejected = Some(sample);
                    let at_byte = self.offset;
                    self.stats.dropped_bytes += ASCII_FRAME_LEN as u64;
                    self.shift(ASCII_FRAME_LEN);
                    self.ascii_locked = true;
                    self.binary_locked = false;
                    self.emit_error(Hmr2300Error::ImplausibleLine {
                        at_byte,
                        axis,
                        from,
                        to,
                    });
                    return Step::Progress;
                }
                self.deliver(sample, OutputFormat::Ascii);
                return Step::Progress;
            }
            Check::OutOfRange { axis, value } => {
                if self.close_run() {
                    return Step::Progress;
                }
                let at_byte = self.offset;
                self.stats.dropped_bytes += ASCII_FRAME_LEN as u64;
                self.shift(ASCII_FRAME_LEN);
                self.ascii_locked = true;
                self.binary_locked = false;
                self.emit_error(Hmr2300Error::OutOfRange {
                    at_byte,
                    axis,
                    value,
                });
                return Step::Progress;
            }
            Check::Partial | Check::No => {}
        }
        let confirm = if self.binary_locked {
            1
        } else {
            BINARY_CONFIRM_FRAMES
        };
        // In an ASCII stream, binary output starts after the CR of the `BINARY ON` reply; a
        // window in the middle of what may be a line (`ARY ON` + CR) is not a frame.
        let inside_line = self.since_line_start > 0 && self.since_line_start < ASCII_FRAME_LEN;
        let binary = if self.ascii_locked && inside_line {
            Check::No
        } else {
            check_binary(&self.buf[..self.len], confirm, eof)
        };
        if let Check::Frame(sample) = binary {
            if let Some((axis, from, to)) = self.implausible(&sample, OutputFormat::Binary) {
                if self.close_run() {
                    return Step::Progress;
                }
                self.rejected = Some(sample);
                let at_byte = self.offset;
                self.binary_locked = false;
                self.stats.dropped_bytes += 1;
                self.shift(1);
                self.emit_error(Hmr2300Error::Implausible {
                    at_byte,
                    axis,
                    from,
                    to,
                });
                return Step::Progress;
            }
            if self.close_run() {
                return Step::Progress;
            }
            self.deliver(sample, OutputFormat::Binary);
            return Step::Progress;
        }
        let undecided = matches!(ascii, Check::Partial) || matches!(binary, Check::Partial);
        if undecided && !eof {
            return Step::NeedMore;
        }
        self.drop_one()
    }

    /// A candidate (of `format`, at the current offset) that jumps from the last sample beyond
    /// [`Self::max_field_step_counts`] per sample period between them, unless it is close to
    /// the last candidate refused (then the field really moved). The periods are counted from
    /// the bytes in between: a line lost to noise took its time on the wire, so the sample
    /// after it may have moved twice as far (garbage inserted counts too, which only widens
    /// the bound), plus the periods of a pause in the stream the caller reported
    /// ([`Self::stream_paused`]).
    fn implausible(&self, sample: &MagSample, format: OutputFormat) -> Option<(u8, i16, i16)> {
        let between = self.offset.saturating_sub(self.last_end);
        let periods = (1 + between / format.frame_len() as u64).saturating_add(self.paused_periods);
        let limit = i64::from(self.max_field_step_counts())
            .saturating_mul(i64::try_from(periods).unwrap_or(i64::MAX));
        let jump = self
            .last
            .as_ref()
            .and_then(|last| Self::jump(last, sample, limit));
        let reacquired = self
            .rejected
            .as_ref()
            .is_some_and(|r| Self::jump(r, sample, limit).is_none());
        if reacquired { None } else { jump }
    }

    fn deliver(&mut self, sample: MagSample, format: OutputFormat) {
        let len = format.frame_len();
        self.stats.frame_bytes += len as u64;
        self.stats.frames += 1;
        self.last = Some(sample);
        self.rejected = None;
        let saturated = sample.is_saturated();
        if saturated {
            self.stats.count_error(DecodeErrorKind::Saturation);
        }
        self.shift(len);
        self.last_end = self.offset;
        self.paused_periods = 0;
        self.binary_locked = format == OutputFormat::Binary;
        self.ascii_locked = format == OutputFormat::Ascii;
        self.after_ascii_frame = self.ascii_locked;
        self.queue.push(Ok(MagFrame {
            sample,
            format,
            saturated,
        }));
    }

    fn drop_one(&mut self) -> Step {
        let byte = self.buf[0];
        let at_byte = self.offset;
        self.binary_locked = false;
        self.stats.dropped_bytes += 1;
        self.shift(1);
        let run = self.run.get_or_insert(Run {
            at_byte,
            dropped: 0,
        });
        run.dropped = run.dropped.saturating_add(1);
        if byte == CR && self.ascii_locked {
            // While the stream is ASCII, a CR ends whatever line was being dropped.
            let run = *run;
            self.run = None;
            let error = if run.dropped as usize == ASCII_FRAME_LEN {
                Hmr2300Error::Resync {
                    at_byte: run.at_byte,
                    dropped: run.dropped,
                }
            } else {
                Hmr2300Error::LineLength {
                    at_byte: run.at_byte,
                    len: run.dropped,
                }
            };
            self.emit_error(error);
        }
        Step::Progress
    }

    /// Queues the open run of dropped bytes as one error; true if there was one.
    fn close_run(&mut self) -> bool {
        match self.run.take() {
            Some(run) => {
                self.emit_error(Hmr2300Error::Resync {
                    at_byte: run.at_byte,
                    dropped: run.dropped,
                });
                true
            }
            None => false,
        }
    }

    fn emit_error(&mut self, error: Hmr2300Error) {
        self.stats.count_error(error.kind());
        self.after_ascii_frame = false;
        self.queue.push(Err(error));
    }

    fn shift(&mut self, n: usize) {
        let n = n.min(self.len);
        for &b in &self.buf[..n] {
            self.since_line_start = if matches!(b, CR | LF) {
                0
            } else {
                self.since_line_start.saturating_add(1)
            };
        }
        self.buf.copy_within(n..self.len, 0);
        self.len -= n;
        self.offset += n as u64;
        self.ascii_checked = 0;
    }
}

impl Decoder for Hmr2300Decoder {
    type Frame = MagFrame;
    type Error = Hmr2300Error;

    fn push_byte(&mut self, byte: u8) {
        self.stats.bytes_in += 1;
        self.eof = false;
        if self.len == BUF_LEN {
            self.process();
        }
        if self.len == BUF_LEN {
            if self.overflow == 0 {
                self.stats.count_error(DecodeErrorKind::BufferFull);
            }
            self.overflow = self.overflow.saturating_add(1);
            self.stats.dropped_bytes += 1;
            return;
        }
        self.buf[self.len] = byte;
        self.len += 1;
        self.process();
    }

    fn poll(&mut self) -> Option<Item> {
        if let Some(item) = self.queue.pop() {
            return Some(item);
        }
        if self.stalled || self.eof {
            self.process();
        }
        self.queue.pop()
    }

    fn pending(&self) -> usize {
        self.len
    }

    fn stats(&self) -> &DecodeStats {
        &self.stats
    }
}

/// The iterator of [`Hmr2300Decoder::finish`].
pub type Finish<'a> = Drain<'a, Hmr2300Decoder>;

fn ascii_char_ok(i: usize, c: u8) -> bool {
    if i == ASCII_FRAME_LEN - 1 {
        return c == CR;
    }
    match i % 9 {
        0 => c == b' ' || c == b'-',
        3 => c == b',',
        7 | 8 => c == b' ',
        _ => c == b' ' || c.is_ascii_digit(),
    }
}

/// `checked`: bytes of `b` already known to fit the layout.
fn check_ascii(b: &[u8], checked: usize) -> Check {
    let n = b.len().min(ASCII_FRAME_LEN);
    let from = checked.min(n);
    if !b[from..n]
        .iter()
        .enumerate()
        .all(|(i, &c)| ascii_char_ok(from + i, c))
    {
        return Check::No;
    }
    if n < ASCII_FRAME_LEN {
        return Check::Partial;
    }
    let mut counts = [0i16; 3];
    for (axis, count) in counts.iter_mut().enumerate() {
        let field = &b[axis * 9..axis * 9 + 7];
        let mut value: i32 = 0;
        let mut seen_digit = false;
        for &c in &field[1..] {
            match c {
                b',' => {}
                b' ' if !seen_digit => {}
                b'0'..=b'9' => {
                    seen_digit = true;
                    value = value * 10 + i32::from(c - b'0');
                }
                // A space after a digit: not the unit's layout.
                _ => return Check::No,
            }
        }
        if !seen_digit {
            return Check::No;
        }
        if field[0] == b'-' {
            value = -value;
        }
        match i16::try_from(value) {
            Ok(v) => *count = v,
            Err(_) => {
                return Check::OutOfRange {
                    axis: axis as u8,
                    value,
                };
            }
        }
    }
    Check::Frame(MagSample { counts })
}

fn check_binary(b: &[u8], confirm: usize, eof: bool) -> Check {
    for k in 0..confirm {
        let end = k * BINARY_FRAME_LEN + BINARY_FRAME_LEN - 1;
        if end >= b.len() {
            // At the end of the stream, what is there must line up; one frame at least.
            return if eof && k >= 1 {
                break_frame(b)
            } else if eof {
                Check::No
            } else {
                Check::Partial
            };
        }
        if b[end] != CR {
            return Check::No;
        }
    }
    break_frame(b)
}

fn break_frame(b: &[u8]) -> Check {
    Check::Frame(MagSample {
        counts: [
            i16::from_be_bytes([b[0], b[1]]),
            i16::from_be_bytes([b[2], b[3]]),
            i16::from_be_bytes([b[4], b[5]]),
        ],
    })
}
