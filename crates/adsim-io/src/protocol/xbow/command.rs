//! Single-byte commands ([XB-AHRS] Appendix D), reply parsers, the start-up sequence and the
//! poll scheduler.

use super::{HEADER, ImuMode, XbowError, checksum};

/// A command: one ASCII byte.
#[derive(Copy, Clone, Debug, PartialEq, Eq, Hash)]
#[non_exhaustive]
pub enum Command {
    /// `R`: reset to voltage mode, polled; answered `H`, so it doubles as the ping.
    Ping,
    /// `r`: voltage mode, answered `R`.
    Voltage,
    /// `c`: scaled sensor mode, answered `C`.
    Scaled,
    /// `P`: polled mode (one packet per `G`); no reply.
    Polled,
    /// `C`: continuous mode (packets streamed); no reply. Sending `G` stops the stream.
    Continuous,
    /// `G`: get one packet (and stop a continuous stream).
    GetPacket,
    /// `S`: serial number, a 6-byte reply ([`parse_serial_number`]).
    SerialNumber,
    /// `v`: version string, a framed reply ([`parse_version`]).
    Version,
}

impl Command {
    /// The byte to send.
    pub fn byte(self) -> u8 {
        match self {
            Command::Ping => b'R',
            Command::Voltage => b'r',
            Command::Scaled => b'c',
            Command::Polled => b'P',
            Command::Continuous => b'C',
            Command::GetPacket => b'G',
            Command::SerialNumber => b'S',
            Command::Version => b'v',
        }
    }

    /// The command a byte stands for.
    pub fn from_byte(byte: u8) -> Option<Command> {
        Some(match byte {
            b'R' => Command::Ping,
            b'r' => Command::Voltage,
            b'c' => Command::Scaled,
            b'P' => Command::Polled,
            b'C' => Command::Continuous,
            b'G' => Command::GetPacket,
            b'S' => Command::SerialNumber,
            b'v' => Command::Version,
            _ => return None,
        })
    }

    /// The one-byte acknowledgement the unit sends, for the commands that have one
    /// (`R` → `H`, `r` → `R`, `c` → `C`).
    pub fn ack(self) -> Option<u8> {
        match self {
            Command::Ping => Some(b'H'),
            Command::Voltage => Some(b'R'),
            Command::Scaled => Some(b'C'),
            _ => None,
        }
    }

    /// The command that selects `mode`.
    pub fn for_mode(mode: ImuMode) -> Command {
        match mode {
            ImuMode::Scaled => Command::Scaled,
            ImuMode::Voltage => Command::Voltage,
        }
    }
}

/// The start-up sequence both public drivers use: `G` (stop any stream), `R` (ping: repeat
/// until `H` comes back, flushing input between tries), the mode (`c` → `C` or `r` → `R`),
/// then `P` for polling (then `G` per sample) or `C` to stream.
pub fn setup_commands(mode: ImuMode, polled: bool) -> [Command; 4] {
    [
        Command::GetPacket,
        Command::Ping,
        Command::for_mode(mode),
        if polled {
            Command::Polled
        } else {
            Command::Continuous
        },
    ]
}

/// Parses the 6-byte reply to `S`: 0xFF, the serial number MSB first, checksum of the four.
pub fn parse_serial_number(reply: &[u8]) -> Result<u32, XbowError> {
    let [HEADER, a, b, c, d, sum] = *reply else {
        return Err(XbowError::BadReply { len: reply.len() });
    };
    let computed = checksum(&[a, b, c, d]);
    if computed != sum {
        return Err(XbowError::ReplyChecksum {
            found: sum,
            computed,
        });
    }
    Ok(u32::from_be_bytes([a, b, c, d]))
}

/// Parses the reply to `v`: 0xFF, printable ASCII text, checksum of the text. Returns the text.
pub fn parse_version(reply: &[u8]) -> Result<&str, XbowError> {
    let [HEADER, text @ .., sum] = reply else {
        return Err(XbowError::BadReply { len: reply.len() });
    };
    let computed = checksum(text);
    if computed != *sum {
        return Err(XbowError::ReplyChecksum {
            found: *sum,
            computed,
        });
    }
    if !text.iter().all(|c| (0x20..0x7F).contains(c)) {
        return Err(XbowError::BadReply { len: reply.len() });
    }
    core::str::from_utf8(text).map_err(|_| XbowError::BadReply { len: reply.len() })
}

/// When to send the next `G`, for polling at a fixed rate. Pure: the caller passes the time.
///
/// Polls are due at t₀, t₀ + T, t₀ + 2T, … (t₀ the first call), so the rate does not drift
/// with loop latency. A caller that falls more than a period behind gets one poll, not a
/// burst; the skipped slots are counted.
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub struct PollScheduler {
    period_ns: i64,
    next_ns: Option<i64>,
    skipped: u64,
}

impl PollScheduler {
    /// Polls at `rate_hz` (the experiment: 20 Hz).
    pub fn new(rate_hz: f64) -> Result<PollScheduler, XbowError> {
        if !(rate_hz.is_finite() && rate_hz > 0.0 && rate_hz <= 1e6) {
            return Err(XbowError::InvalidConfig { field: "poll rate" });
        }
        Ok(PollScheduler {
            period_ns: ((1e9 / rate_hz) + 0.5) as i64,
            next_ns: None,
            skipped: 0,
        })
    }

    /// The poll period, ns.
    pub fn period_ns(&self) -> i64 {
        self.period_ns
    }

    /// Whether a `G` is due at `now_ns`; if so, the schedule moves on (send it now).
    pub fn due(&mut self, now_ns: i64) -> bool {
        match self.next_ns {
            None => {
                self.next_ns = Some(now_ns.saturating_add(self.period_ns));
                true
            }
            Some(next) if now_ns >= next => {
                let behind = (now_ns - next) / self.period_ns;
                self.skipped += behind as u64;
                self.next_ns = Some(next.saturating_add((behind + 1) * self.period_ns));
                true
            }
            Some(_) => false,
        }
    }

    /// When the next `G` is due (`None` before the first [`PollScheduler::due`]: now).
    pub fn next_poll_ns(&self) -> Option<i64> {
        self.next_ns
    }

    /// How long to wait from `now_ns` before the next `G` (0 if due).
    pub fn wait_ns(&self, now_ns: i64) -> i64 {
        self.next_ns.map_or(0, |next| (next - now_ns).max(0))
    }

    /// Poll slots skipped because the caller was late.
    pub fn skipped(&self) -> u64 {
        self.skipped
    }
}
