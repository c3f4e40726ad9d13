//! Packet framing with resynchronisation, misconfigured-size detection, and the counter
//! tracker.
//!
//! The ublox loop: at a 0xFF header take 18 bytes and check the checksum; on success deliver,
//! on failure drop one byte and look for the next 0xFF (0xFF also occurs inside words).
//! Non-header bytes are skipped in one go. Before giving up on a header whose 18-byte checksum
//! fails, the decoder checks whether two consecutive packets of 22, 24 or 30 bytes (VG or AHRS
//! models and modes, protocols.md §2.3) have valid checksums; if so it reports
//! [`XbowError::PacketSize`] for each such packet, so a misconfigured unit is named rather than
//! shown as garbage.

use super::{HEADER, ImuPacket, PACKET_LEN, XbowError, checksum};
use crate::protocol::decode::{DecodeStats, Decoder, Drain, ProtocolError};
use crate::protocol::ring::Ring;

/// Packet lengths of related models that the decoder recognises and reports.
pub const ALTERNATE_PACKET_LENS: [usize; 3] = [22, 24, 30];

/// Temperature words a working unit can send: the word is a 12-bit ADC count,
/// °C = (raw · 5 / 4096 − 1.375) · 44.44 (protocols.md §2.4); −55 °C … +100 °C is beyond the
/// unit's operating range on both sides. Random words land here 1 time in 23.
pub const TEMP_RAW_PLAUSIBLE: core::ops::RangeInclusive<u16> = 113..=2969;
/// The largest temperature change between two packets, counts (64 = 3.5 °C): the sensor's
/// thermal mass makes that impossible within one sample period.
pub const MAX_TEMP_JUMP_RAW: i32 = 64;
/// The largest change of one accelerometer word between two packets: the whole nominal range
/// (2 g at GR = 2 g; the int16 full scale is 1.5 × the range), in a sample period.
pub const MAX_ACCEL_JUMP_RAW: i32 = 21_845;

const BUF_LEN: usize = 64;
const QUEUE_LEN: usize = 8;

type Item = Result<ImuPacket, XbowError>;

#[derive(Copy, Clone, Debug)]
struct Run {
    at_byte: u64,
    dropped: u32,
    bad_checksums: u32,
}

enum Check {
    Yes(usize),
    Partial,
    No,
}

/// Push-style decoder of IMU400 18-byte packets (both modes: the mode is not on the wire; the
/// caller's [`super::ImuConfig`] says how to read the words).
#[derive(Clone, Debug)]
pub struct Imu400Decoder {
    buf: [u8; BUF_LEN],
    len: usize,
    queue: Ring<Item, QUEUE_LEN>,
    stats: DecodeStats,
    run: Option<Run>,
    alternate_len: Option<usize>,
    overflow: u32,
    offset: u64,
    eof: bool,
    stalled: bool,
    /// The last packet delivered: the reference of the plausibility check.
    last: Option<ImuPacket>,
    /// The last candidate rejected as a jump: a next candidate close to it re-acquires (the
    /// unit really changed, e.g. across a gap in the stream).
    rejected: Option<ImuPacket>,
}

/// The first word of `to` that jumps from `from` beyond the unit's limits.
fn jump(from: &ImuPacket, to: &ImuPacket) -> Option<(&'static str, i32, i32)> {
    let (ft, tt) = (i32::from(from.temp_raw), i32::from(to.temp_raw));
    if (tt - ft).abs() > MAX_TEMP_JUMP_RAW {
        return Some(("temperature", ft, tt));
    }
    const AXES: [&str; 3] = ["accel x", "accel y", "accel z"];
    (0..3).find_map(|a| {
        let (f, t) = (i32::from(from.accel_raw[a]), i32::from(to.accel_raw[a]));
        ((t - f).abs() > MAX_ACCEL_JUMP_RAW).then_some((AXES[a], f, t))
    })
}

impl Default for Imu400Decoder {
    fn default() -> Self {
        Self::new()
    }
}

impl Imu400Decoder {
    /// A new decoder.
    pub const fn new() -> Self {
        Imu400Decoder {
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
            run: None,
            alternate_len: None,
            overflow: 0,
            offset: 0,
            eof: false,
            stalled: false,
            last: None,
            rejected: None,
        }
    }

    /// The packet length of a misconfigured unit, once seen (22, 24 or 30).
    pub fn alternate_packet_len(&self) -> Option<usize> {
        self.alternate_len
    }

    /// Ends the stream: the iterator yields what the held bytes still give and a
    /// [`XbowError::Truncated`] for the rest. Run it to its end.
    pub fn finish(&mut self) -> Finish<'_> {
        self.eof = true;
        Drain::new(self)
    }

    fn process(&mut self) {
        self.stalled = true;
        while !self.queue.is_full() {
            if self.overflow > 0 {
                let dropped = self.overflow;
                self.overflow = 0;
                self.queue.push(Err(XbowError::Overflow { dropped }));
                continue;
            }
            if !self.step() {
                self.stalled = false;
                return;
            }
        }
    }

    /// One decision; false when more bytes are needed.
    fn step(&mut self) -> bool {
        if self.len == 0 {
            if self.eof
                && let Some(run) = self.run.take()
            {
                self.emit_error(XbowError::Truncated {
                    at_byte: run.at_byte,
                    len: run.dropped,
                });
                return true;
            }
            return false;
        }
        if self.buf[0] != HEADER {
            let skip = self.buf[..self.len]
                .iter()
                .position(|&b| b == HEADER)
                .unwrap_or(self.len);
            self.drop_bytes(skip, false);
            return true;
        }
        if let Some(l) = self.alternate_len {
            // Once a misconfigured size is seen, one packet with a valid checksum is enough.
            if self.len < l {
                if !self.eof {
                    return false;
                }
            } else if checksum(&self.buf[1..l - 1]) == self.buf[l - 1] {
                return self.alternate_packet(l);
            }
        }
        if self.len < PACKET_LEN {
            if self.eof {
                self.drop_bytes(1, false);
                return true;
            }
            return false;
        }
        if checksum(&self.buf[1..PACKET_LEN - 1]) == self.buf[PACKET_LEN - 1] {
            if self.close_run() {
                return true;
            }
            let packet = self.packet();
            if !TEMP_RAW_PLAUSIBLE.contains(&packet.temp_raw) {
                self.reject(XbowError::OutOfRange {
                    at_byte: self.offset,
                    temp_raw: packet.temp_raw,
                });
                return true;
            }
            let reacquired = self
                .rejected
                .as_ref()
                .is_some_and(|r| jump(r, &packet).is_none());
            if !reacquired
                && let Some((word, from, to)) =
                    self.last.as_ref().and_then(|last| jump(last, &packet))
            {
                self.rejected = Some(packet);
                self.reject(XbowError::Implausible {
                    at_byte: self.offset,
                    word,
                    from,
                    to,
                });
                return true;
            }
            self.deliver();
            return true;
        }
        if self.later_packet() {
            // A valid 18-byte packet further on: this header was a data byte; don't wait for
            // the bytes a longer packet would need.
            self.drop_bytes(1, true);
            return true;
        }
        let mut undecided = false;
        for &l in &ALTERNATE_PACKET_LENS {
            match self.check_alternate(l) {
                Check::Yes(l) => return self.alternate_packet(l),
                Check::Partial => undecided = true,
                Check::No => {}
            }
        }
        if undecided && !self.eof {
            return false;
        }
        self.drop_bytes(1, true);
        true
    }

    fn later_packet(&self) -> bool {
        let b = &self.buf[..self.len];
        (1..b.len().saturating_sub(PACKET_LEN - 1)).any(|p| {
            b[p] == HEADER && checksum(&b[p + 1..p + PACKET_LEN - 1]) == b[p + PACKET_LEN - 1]
        })
    }

    fn check_alternate(&self, l: usize) -> Check {
        let b = &self.buf[..self.len];
        if b.len() < l {
            return if self.eof { Check::No } else { Check::Partial };
        }
        if checksum(&b[1..l - 1]) != b[l - 1] {
            return Check::No;
        }
        if b.len() == l {
            return if self.eof { Check::No } else { Check::Partial };
        }
        if b[l] != HEADER {
            return Check::No;
        }
        if b.len() < 2 * l {
            return if self.eof { Check::No } else { Check::Partial };
        }
        if checksum(&b[l + 1..2 * l - 1]) == b[2 * l - 1] {
            Check::Yes(l)
        } else {
            Check::No
        }
    }

    fn alternate_packet(&mut self, l: usize) -> bool {
        if self.close_run() {
            return true;
        }
        let at_byte = self.offset;
        self.alternate_len = Some(l);
        self.stats.dropped_bytes += l as u64;
        self.shift(l);
        self.emit_error(XbowError::PacketSize {
            at_byte,
            len: l as u32,
        });
        true
    }

    fn packet(&self) -> ImuPacket {
        let b = &self.buf;
        let word = |i: usize| i16::from_be_bytes([b[i], b[i + 1]]);
        let uword = |i: usize| u16::from_be_bytes([b[i], b[i + 1]]);
        ImuPacket {
            rate_raw: [word(1), word(3), word(5)],
            accel_raw: [word(7), word(9), word(11)],
            temp_raw: uword(13),
            counter: uword(15),
        }
    }

    /// A candidate packet the checksum let through but the values rule out: its header byte
    /// is dropped (a real packet may start inside it), with the reason.
    fn reject(&mut self, error: XbowError) {
        self.stats.dropped_bytes += 1;
        self.shift(1);
        self.emit_error(error);
    }

    fn deliver(&mut self) {
        let packet = self.packet();
        self.last = Some(packet);
        self.rejected = None;
        self.alternate_len = None;
        self.stats.frame_bytes += PACKET_LEN as u64;
        self.stats.frames += 1;
        self.shift(PACKET_LEN);
        self.queue.push(Ok(packet));
    }

    fn drop_bytes(&mut self, n: usize, bad_checksum: bool) {
        let at_byte = self.offset;
        self.stats.dropped_bytes += n as u64;
        self.shift(n);
        let run = self.run.get_or_insert(Run {
            at_byte,
            dropped: 0,
            bad_checksums: 0,
        });
        run.dropped = run.dropped.saturating_add(n as u32);
        if bad_checksum {
            run.bad_checksums = run.bad_checksums.saturating_add(1);
        }
    }

    fn close_run(&mut self) -> bool {
        match self.run.take() {
            Some(run) => {
                self.emit_error(XbowError::Resync {
                    at_byte: run.at_byte,
                    dropped: run.dropped,
                    bad_checksums: run.bad_checksums,
                });
                true
            }
            None => false,
        }
    }

    fn emit_error(&mut self, error: XbowError) {
        self.stats.count_error(error.kind());
        self.queue.push(Err(error));
    }

    fn shift(&mut self, n: usize) {
        let n = n.min(self.len);
        self.buf.copy_within(n..self.len, 0);
        self.len -= n;
        self.offset += n as u64;
    }
}

impl Decoder for Imu400Decoder {
    type Frame = ImuPacket;
    type Error = XbowError;

    fn push_byte(&mut self, byte: u8) {
        self.stats.bytes_in += 1;
        self.eof = false;
        if self.len == BUF_LEN {
            self.process();
        }
        if self.len == BUF_LEN {
            if self.overflow == 0 {
                self.stats
                    .count_error(crate::protocol::decode::DecodeErrorKind::BufferFull);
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

/// The iterator of [`Imu400Decoder::finish`].
pub type Finish<'a> = Drain<'a, Imu400Decoder>;

/// What the time counter says about one packet.
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub enum CounterEvent {
    /// The first packet seen.
    First,
    /// One tick interval after the previous packet.
    InOrder,
    /// The same counter as the previous packet: a repeated packet.
    Repeated,
    /// About `missing + 1` tick intervals after the previous packet: `missing` packets lost.
    Gap {
        /// Packets missing.
        missing: u32,
    },
    /// The counter moved the wrong way or by less than half an interval (a unit reset, or
    /// irregular polling); the interval estimate restarts.
    Irregular,
}

/// Spots dropped and repeated packets from the 16-bit time word.
///
/// The word is a free-running counter that counts down ([XB-gav]); its tick is unconfirmed,
/// so the tracker does not use it as a clock: it learns the usual interval between packets
/// (which is constant when the unit streams or is polled at a fixed rate, see
/// [`super::PollScheduler`]) and calls an interval of about k times the usual one a gap of
/// k − 1 packets. Wrap-around is handled (modular differences).
#[derive(Copy, Clone, Debug, Default)]
pub struct CounterTracker {
    counts_up: bool,
    last: Option<u16>,
    interval: Option<f64>,
    packets: u64,
    repeated: u64,
    missing: u64,
    irregular: u64,
}

impl CounterTracker {
    /// A tracker for a counter that counts down (the IMU400's).
    pub fn new() -> Self {
        CounterTracker::default()
    }

    /// A tracker for a counter that counts up.
    pub fn counting_up() -> Self {
        CounterTracker {
            counts_up: true,
            ..CounterTracker::default()
        }
    }

    /// Takes the next packet's counter.
    pub fn update(&mut self, counter: u16) -> CounterEvent {
        self.packets += 1;
        let Some(last) = self.last.replace(counter) else {
            return CounterEvent::First;
        };
        let delta = if self.counts_up {
            counter.wrapping_sub(last)
        } else {
            last.wrapping_sub(counter)
        };
        if delta == 0 {
            self.repeated += 1;
            return CounterEvent::Repeated;
        }
        if delta >= 0x8000 {
            self.irregular += 1;
            self.interval = None;
            return CounterEvent::Irregular;
        }
        let delta = f64::from(delta);
        let Some(interval) = self.interval else {
            self.interval = Some(delta);
            return CounterEvent::InOrder;
        };
        let ratio = delta / interval;
        if ratio < 0.75 {
            // Shorter than the usual interval: the first estimate spanned a gap, or the timing
            // changed. Start again from this interval.
            self.irregular += 1;
            self.interval = Some(delta);
            CounterEvent::Irregular
        } else if ratio < 1.5 {
            self.interval = Some(interval + (delta - interval) / 8.0);
            CounterEvent::InOrder
        } else {
            // ratio < 2^15, so the cast cannot overflow.
            let missing = (ratio + 0.5) as u32 - 1;
            self.missing += u64::from(missing);
            CounterEvent::Gap { missing }
        }
    }

    /// Packets seen.
    pub fn packets(&self) -> u64 {
        self.packets
    }

    /// Repeated packets seen.
    pub fn repeated(&self) -> u64 {
        self.repeated
    }

    /// Packets inferred missing.
    pub fn missing(&self) -> u64 {
        self.missing
    }

    /// Irregular steps seen.
    pub fn irregular(&self) -> u64 {
        self.irregular
    }

    /// The learned interval between packets, in counter ticks.
    pub fn interval_ticks(&self) -> Option<f64> {
        self.interval
    }
}
