//! Commands to the unit, their replies, the datasheet's rate table and the set-up sequence
//! (docs/protocols.md §1.5, §1.6).

use super::{Hmr2300Error, OutputFormat};

/// The global device ID: every unit on the bus answers it.
pub const GLOBAL_ID: u8 = 99;

/// A command, without its address. [`Command::encode`] adds `*dd` and the CR.
///
/// Settings (format, rate, zero, averaging, set/reset, ID, baud) are write-protected: send
/// [`Command::WriteEnable`] to the same address before each (the safe rule of protocols.md
/// §1.5; [`Hmr2300Config::setup_commands`] does).
#[derive(Copy, Clone, Debug, PartialEq, Eq, Hash)]
#[non_exhaustive]
pub enum Command {
    /// `*ddWE`, answered `OK`.
    WriteEnable,
    /// `*ddA`: ASCII output, answered `ASCII ON`.
    FormatAscii,
    /// `*ddB`: binary output, answered `BINARY ON`.
    FormatBinary,
    /// `*ddR=nnn`: sample rate in samples/s (one of [`RATE_TABLE_SPS`]), answered `OK`.
    SampleRate(u16),
    /// `*ddC`: stream continuously at the sample rate.
    Continuous,
    /// `*ddP`: one sample (polled mode).
    Poll,
    /// Esc (0x1B, no CR): stop a continuous stream. No reply.
    Escape,
    /// `*99ID=`: read the device ID, answered `ID= nn`. Always sent to the global address.
    ReadDeviceId,
    /// `*ddID=nn`: set the device ID (00–98), answered `OK`.
    SetDeviceId(u8),
    /// `*ddQ`: query the set-up, answered with a set-up line ([`QueryResponse`]).
    Query,
    /// `*99!BR=F`: 19 200 baud, answered `OK` then `BAUD= 19,200`. Always global.
    Baud19200,
    /// `*99!BR=S`: 9600 baud, answered `OK` then `BAUD= 9600`. Always global.
    Baud9600,
    /// `*ddZN`: zero reading on (stores the current reading as an offset), `ZERO ON`.
    ZeroOn,
    /// `*ddZF`: zero reading off, `ZERO OFF` (keep off for calibration work).
    ZeroOff,
    /// `*ddVN`: averaging on, `AVG ON` (an IIR filter: lag).
    AveragingOn,
    /// `*ddVF`: averaging off, `AVG OFF` (keep off for calibration work).
    AveragingOff,
    /// `*ddTN`: automatic set/reset pulses on, `S/R ON`.
    SetResetOn,
    /// `*ddTF`: automatic set/reset pulses off, `S/R OFF`.
    SetResetOff,
    /// `*dd#`: serial number, `SER# nnnn`.
    SerialNumber,
    /// `*ddF`: software version, `S/W vers: nnnn`.
    SoftwareVersion,
}

/// A command's bytes (at most 12).
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub struct CommandBytes {
    bytes: [u8; 12],
    len: usize,
}

impl CommandBytes {
    /// The bytes to write to the port.
    pub fn as_bytes(&self) -> &[u8] {
        &self.bytes[..self.len]
    }
}

impl Command {
    /// Whether the unit needs `*ddWE` right before this command.
    pub fn needs_write_enable(&self) -> bool {
        matches!(
            self,
            Command::FormatAscii
                | Command::FormatBinary
                | Command::SampleRate(_)
                | Command::SetDeviceId(_)
                | Command::Baud19200
                | Command::Baud9600
                | Command::ZeroOn
                | Command::ZeroOff
                | Command::AveragingOn
                | Command::AveragingOff
                | Command::SetResetOn
                | Command::SetResetOff
        )
    }

    /// Whether the command always goes to the global address 99, whatever the unit's ID.
    pub fn is_global(&self) -> bool {
        matches!(
            self,
            Command::ReadDeviceId | Command::Baud19200 | Command::Baud9600
        )
    }

    /// The bytes for the unit with ID `device_id` (00–99): `*dd…` and CR, or Esc alone.
    pub fn encode(&self, device_id: u8) -> Result<CommandBytes, Hmr2300Error> {
        let mut out = CommandBytes {
            bytes: [0; 12],
            len: 0,
        };
        out.len = self.to_bytes(device_id, &mut out.bytes)?;
        Ok(out)
    }

    /// Writes the bytes into `out`; returns how many.
    pub fn to_bytes(&self, device_id: u8, out: &mut [u8]) -> Result<usize, Hmr2300Error> {
        if device_id > GLOBAL_ID {
            return Err(Hmr2300Error::InvalidDeviceId { id: device_id });
        }
        let mut w = Writer { out, len: 0 };
        if let Command::Escape = self {
            w.put(&[0x1B])?;
            return Ok(w.len);
        }
        let id = if self.is_global() {
            GLOBAL_ID
        } else {
            device_id
        };
        w.put(b"*")?;
        w.two_digits(id)?;
        match *self {
            Command::WriteEnable => w.put(b"WE")?,
            Command::FormatAscii => w.put(b"A")?,
            Command::FormatBinary => w.put(b"B")?,
            Command::SampleRate(rate) => {
                if !RATE_TABLE_SPS.iter().any(|r| r.rate_sps == rate) {
                    return Err(Hmr2300Error::InvalidRate { rate_sps: rate });
                }
                w.put(b"R=")?;
                w.decimal(rate)?;
            }
            Command::Continuous => w.put(b"C")?,
            Command::Poll => w.put(b"P")?,
            Command::Escape => {}
            Command::ReadDeviceId => w.put(b"ID=")?,
            Command::SetDeviceId(new_id) => {
                if new_id >= GLOBAL_ID {
                    return Err(Hmr2300Error::InvalidDeviceId { id: new_id });
                }
                w.put(b"ID=")?;
                w.two_digits(new_id)?;
            }
            Command::Query => w.put(b"Q")?,
            Command::Baud19200 => w.put(b"!BR=F")?,
            Command::Baud9600 => w.put(b"!BR=S")?,
            Command::ZeroOn => w.put(b"ZN")?,
            Command::ZeroOff => w.put(b"ZF")?,
            Command::AveragingOn => w.put(b"VN")?,
            Command::AveragingOff => w.put(b"VF")?,
            Command::SetResetOn => w.put(b"TN")?,
            Command::SetResetOff => w.put(b"TF")?,
            Command::SerialNumber => w.put(b"#")?,
            Command::SoftwareVersion => w.put(b"F")?,
        }
        w.put(b"\r")?;
        Ok(w.len)
    }
}

struct Writer<'a> {
    out: &'a mut [u8],
    len: usize,
}

impl Writer<'_> {
    fn put(&mut self, bytes: &[u8]) -> Result<(), Hmr2300Error> {
        let end = self.len + bytes.len();
        let slot = self
            .out
            .get_mut(self.len..end)
            .ok_or(Hmr2300Error::CommandBufferTooSmall { needed: end })?;
        slot.copy_from_slice(bytes);
        self.len = end;
        Ok(())
    }

    fn two_digits(&mut self, v: u8) -> Result<(), Hmr2300Error> {
        self.put(&[b'0' + v / 10 % 10, b'0' + v % 10])
    }

    fn decimal(&mut self, v: u16) -> Result<(), Hmr2300Error> {
        let mut digits = [0u8; 5];
        let mut n = 0;
        let mut rest = v;
        loop {
            digits[n] = b'0' + (rest % 10) as u8;
            n += 1;
            rest /= 10;
            if rest == 0 {
                break;
            }
        }
        digits[..n].reverse();
        self.put(&digits[..n])
    }
}

/// A command with the ID it is sent to.
#[derive(Copy, Clone, Debug, PartialEq, Eq, Hash)]
pub struct AddressedCommand {
    /// The unit's ID (ignored by global commands, which always use 99).
    pub device_id: u8,
    /// The command.
    pub command: Command,
}

impl AddressedCommand {
    /// The bytes to send.
    pub fn encode(&self) -> Result<CommandBytes, Hmr2300Error> {
        self.command.encode(self.device_id)
    }
}

/// A short fixed list of commands (no allocation).
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub struct CommandList {
    items: [AddressedCommand; 12],
    len: usize,
}

impl CommandList {
    fn new() -> Self {
        CommandList {
            items: [AddressedCommand {
                device_id: 0,
                command: Command::Escape,
            }; 12],
            len: 0,
        }
    }

    fn push(&mut self, device_id: u8, command: Command) {
        if let Some(slot) = self.items.get_mut(self.len) {
            *slot = AddressedCommand { device_id, command };
            self.len += 1;
        }
    }

    fn push_protected(&mut self, device_id: u8, command: Command) {
        let we_id = if command.is_global() {
            GLOBAL_ID
        } else {
            device_id
        };
        self.push(we_id, Command::WriteEnable);
        self.push(device_id, command);
    }

    /// The commands, in the order to send them.
    pub fn as_slice(&self) -> &[AddressedCommand] {
        &self.items[..self.len]
    }
}

/// One row of the datasheet's sample-rate table (protocols.md §1.6).
#[derive(Copy, Clone, Debug, PartialEq)]
pub struct RateRow {
    /// Samples per second.
    pub rate_sps: u16,
    /// Allowed in ASCII at 9600 baud.
    pub ascii_9600: bool,
    /// Allowed in ASCII at 19 200 baud.
    pub ascii_19200: bool,
    /// Allowed in binary at 9600 baud.
    pub binary_9600: bool,
    /// Allowed in binary at 19 200 baud.
    pub binary_19200: bool,
    /// −3 dB bandwidth of the unit's filter, Hz.
    pub f3db_hz: u16,
}

const fn row(rate_sps: u16, a96: bool, a192: bool, b96: bool, b192: bool, f3db_hz: u16) -> RateRow {
    RateRow {
        rate_sps,
        ascii_9600: a96,
        ascii_19200: a192,
        binary_9600: b96,
        binary_19200: b192,
        f3db_hz,
    }
}

/// The datasheet's table of sample rates against format and baud ([HMR-DS]).
pub const RATE_TABLE_SPS: [RateRow; 10] = [
    row(10, true, true, true, true, 17),
    row(20, true, true, true, true, 17),
    row(25, true, true, true, true, 21),
    row(30, true, true, true, true, 26),
    row(40, false, true, true, true, 34),
    row(50, false, true, true, true, 42),
    row(60, false, false, true, true, 51),
    row(100, false, false, true, true, 85),
    row(123, false, false, false, true, 104),
    row(154, false, false, false, true, 131),
];

/// The baud rates of the unit.
#[derive(Copy, Clone, Debug, PartialEq, Eq, Hash)]
pub enum BaudRate {
    /// 9600 baud (factory default).
    B9600,
    /// 19 200 baud.
    B19200,
}

impl BaudRate {
    /// From bits per second.
    pub fn from_bps(baud: u32) -> Result<BaudRate, Hmr2300Error> {
        match baud {
            9600 => Ok(BaudRate::B9600),
            19_200 => Ok(BaudRate::B19200),
            _ => Err(Hmr2300Error::InvalidBaud { baud }),
        }
    }

    /// Bits per second.
    pub fn bps(self) -> u32 {
        match self {
            BaudRate::B9600 => 9600,
            BaudRate::B19200 => 19_200,
        }
    }
}

/// Whether the datasheet's table allows `rate_sps` at this format and baud. False for a rate
/// the unit does not offer.
pub fn rate_supported(rate_sps: u16, format: OutputFormat, baud: BaudRate) -> bool {
    RATE_TABLE_SPS
        .iter()
        .find(|r| r.rate_sps == rate_sps)
        .is_some_and(|r| match (format, baud) {
            (OutputFormat::Ascii, BaudRate::B9600) => r.ascii_9600,
            (OutputFormat::Ascii, BaudRate::B19200) => r.ascii_19200,
            (OutputFormat::Binary, BaudRate::B9600) => r.binary_9600,
            (OutputFormat::Binary, BaudRate::B19200) => r.binary_19200,
        })
}

/// The highest rate the table allows at this format and baud (30, 50, 100 or 154).
pub fn max_rate_sps(format: OutputFormat, baud: BaudRate) -> u16 {
    RATE_TABLE_SPS
        .iter()
        .filter(|r| rate_supported(r.rate_sps, format, baud))
        .map(|r| r.rate_sps)
        .max()
        .unwrap_or(0)
}

/// How the unit is set up. The default is the experiment's (DESIGN.md): ASCII at 19 200 baud,
/// 50 samples/s, continuous, zero and averaging off, ID 00.
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "std", derive(serde::Serialize, serde::Deserialize))]
pub struct Hmr2300Config {
    /// Serial baud rate: 9600 or 19 200.
    pub baud: u32,
    /// Samples per second, one of [`RATE_TABLE_SPS`].
    pub rate_hz: u16,
    /// Output format.
    pub format: OutputFormat,
    /// The unit's ID, 00–98, or 99 to address every unit.
    pub device_id: u8,
    /// Stream continuously (`*ddC`) rather than answer polls (`*ddP`).
    pub continuous: bool,
    /// Zero-reading offset on (`*ddZN`); off (`*ddZF`) for calibration work.
    pub zero: bool,
    /// Averaging filter on (`*ddVN`); off (`*ddVF`) for calibration work.
    pub averaging: bool,
}

impl Default for Hmr2300Config {
    fn default() -> Self {
        Hmr2300Config {
            baud: 19_200,
            rate_hz: 50,
            format: OutputFormat::Ascii,
            device_id: 0,
            continuous: true,
            zero: false,
            averaging: false,
        }
    }
}

impl Hmr2300Config {
    /// Checks ID, baud and rate against the datasheet's table.
    pub fn validate(&self) -> Result<(), Hmr2300Error> {
        if self.device_id > GLOBAL_ID {
            return Err(Hmr2300Error::InvalidDeviceId { id: self.device_id });
        }
        let baud = BaudRate::from_bps(self.baud)?;
        if !RATE_TABLE_SPS.iter().any(|r| r.rate_sps == self.rate_hz) {
            return Err(Hmr2300Error::InvalidRate {
                rate_sps: self.rate_hz,
            });
        }
        if !rate_supported(self.rate_hz, self.format, baud) {
            return Err(Hmr2300Error::RateNotSupported {
                rate_sps: self.rate_hz,
                format: self.format,
                baud: self.baud,
                max_sps: max_rate_sps(self.format, baud),
            });
        }
        Ok(())
    }

    /// The commands that put a unit already talking at `self.baud` into this configuration:
    /// Esc (stop any stream), then format, rate, zero and averaging (each after `*ddWE`), then
    /// `*ddC` if continuous. Changing the baud itself is [`Hmr2300Config::baud_commands`].
    pub fn setup_commands(&self) -> Result<CommandList, Hmr2300Error> {
        self.validate()?;
        let id = self.device_id;
        let mut list = CommandList::new();
        list.push(id, Command::Escape);
        list.push_protected(
            id,
            match self.format {
                OutputFormat::Ascii => Command::FormatAscii,
                OutputFormat::Binary => Command::FormatBinary,
            },
        );
        list.push_protected(id, Command::SampleRate(self.rate_hz));
        list.push_protected(
            id,
            if self.zero {
                Command::ZeroOn
            } else {
                Command::ZeroOff
            },
        );
        list.push_protected(
            id,
            if self.averaging {
                Command::AveragingOn
            } else {
                Command::AveragingOff
            },
        );
        if self.continuous {
            list.push(id, Command::Continuous);
        }
        Ok(list)
    }

    /// The commands, sent at the unit's current baud, that switch it to `self.baud`: Esc,
    /// `*99WE`, `*99!BR=F` or `S`. The unit answers `OK` and `BAUD= …`; the host then
    /// switches its port.
    pub fn baud_commands(&self) -> Result<CommandList, Hmr2300Error> {
        let baud = BaudRate::from_bps(self.baud)?;
        let mut list = CommandList::new();
        list.push(self.device_id, Command::Escape);
        list.push_protected(
            self.device_id,
            match baud {
                BaudRate::B9600 => Command::Baud9600,
                BaudRate::B19200 => Command::Baud19200,
            },
        );
        Ok(list)
    }
}

/// A reply line of the unit. Underscores of the datasheet are spaces on the wire; both are
/// accepted, as is upper or lower case.
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub enum Reply {
    /// `OK`.
    Ok,
    /// `ASCII ON`.
    AsciiOn,
    /// `BINARY ON`.
    BinaryOn,
    /// `ID= nn`.
    DeviceId(u8),
    /// `BAUD= 9600` or `BAUD= 19,200`.
    Baud(u32),
    /// `ZERO ON`.
    ZeroOn,
    /// `ZERO OFF`.
    ZeroOff,
    /// `AVG ON`.
    AveragingOn,
    /// `AVG OFF`.
    AveragingOff,
    /// `S/R ON`.
    SetResetOn,
    /// `S/R OFF`.
    SetResetOff,
    /// `SER# nnnn`.
    SerialNumber(u32),
    /// `S/W vers: …` (the text after the colon).
    SoftwareVersion(ShortText),
    /// `Re-enter`: the unit did not understand the command.
    ReEnter,
    /// `WE OFF`: a protected command was sent without `*ddWE`.
    WriteEnableOff,
    /// The `*ddQ` set-up line.
    Query(QueryResponse),
}

/// Up to 24 bytes of reply text.
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub struct ShortText {
    bytes: [u8; 24],
    len: usize,
}

impl ShortText {
    /// Reply text of up to 24 bytes; `None` if longer.
    pub fn new(text: &str) -> Option<ShortText> {
        let b = text.as_bytes();
        let mut bytes = [0u8; 24];
        bytes.get_mut(..b.len())?.copy_from_slice(b);
        Some(ShortText {
            bytes,
            len: b.len(),
        })
    }

    /// The text (lossy: non-UTF-8 gives "").
    pub fn as_str(&self) -> &str {
        core::str::from_utf8(&self.bytes[..self.len]).unwrap_or("")
    }
}

/// The set-up the unit reports for `*ddQ`. The exact text is unconfirmed (protocols.md §1.5):
/// the parser looks for the datasheet's keywords (`ASCII`/`BINARY`, `POLLED`/`CONT`, `S/R ON`,
/// `ZERO OFF`, `AVG OFF`, `R ON`, `ID=00`, `20 sps`, `9600 baud`) in any order, and leaves out
/// what it does not find.
#[derive(Copy, Clone, Debug, Default, PartialEq, Eq)]
pub struct QueryResponse {
    /// Output format.
    pub format: Option<OutputFormat>,
    /// Continuous (true) or polled (false).
    pub continuous: Option<bool>,
    /// Automatic set/reset pulses.
    pub set_reset: Option<bool>,
    /// Zero-reading offset.
    pub zero: Option<bool>,
    /// Averaging.
    pub averaging: Option<bool>,
    /// "Re-enter" error replies.
    pub re_enter: Option<bool>,
    /// Device ID.
    pub device_id: Option<u8>,
    /// Samples per second.
    pub rate_sps: Option<u16>,
    /// Baud rate.
    pub baud: Option<u32>,
}

fn norm(c: u8) -> u8 {
    if c == b'_' {
        b' '
    } else {
        c.to_ascii_uppercase()
    }
}

fn eq_reply(line: &[u8], text: &[u8]) -> bool {
    line.len() == text.len() && line.iter().zip(text).all(|(&a, &b)| norm(a) == b)
}

fn strip_prefix<'a>(line: &'a [u8], prefix: &[u8]) -> Option<&'a [u8]> {
    if line.len() >= prefix.len() && eq_reply(&line[..prefix.len()], prefix) {
        Some(&line[prefix.len()..])
    } else {
        None
    }
}

fn parse_number(text: &[u8]) -> Option<u32> {
    let mut value: u32 = 0;
    let mut seen = false;
    for &c in text {
        match c {
            b'0'..=b'9' => {
                seen = true;
                value = value.checked_mul(10)?.checked_add(u32::from(c - b'0'))?;
            }
            b',' if seen => {}
            b' ' | b'_' if !seen => {}
            _ => return None,
        }
    }
    seen.then_some(value)
}

fn trim(line: &[u8]) -> &[u8] {
    let mut s = line;
    while let [rest @ .., last] = s {
        if matches!(last, b'\r' | b'\n' | b' ') {
            s = rest;
        } else {
            break;
        }
    }
    while let [first, rest @ ..] = s {
        if matches!(first, b'\r' | b'\n' | b' ') {
            s = rest;
        } else {
            break;
        }
    }
    s
}

/// Parses one reply line (with or without its CR). `OK¬BAUD=_9600¬` is two lines: parse each.
pub fn parse_reply(line: &[u8]) -> Result<Reply, Hmr2300Error> {
    let line = trim(line);
    let fixed: [(&[u8], Reply); 12] = [
        (b"OK", Reply::Ok),
        (b"ASCII ON", Reply::AsciiOn),
        (b"BINARY ON", Reply::BinaryOn),
        (b"ZERO ON", Reply::ZeroOn),
        (b"ZERO OFF", Reply::ZeroOff),
        (b"AVG ON", Reply::AveragingOn),
        (b"AVG OFF", Reply::AveragingOff),
        (b"S/R ON", Reply::SetResetOn),
        (b"S/R OFF", Reply::SetResetOff),
        (b"RE-ENTER", Reply::ReEnter),
        (b"WE OFF", Reply::WriteEnableOff),
        (b"WE_OFF", Reply::WriteEnableOff),
    ];
    if let Some((_, reply)) = fixed.iter().find(|(text, _)| eq_reply(line, text)) {
        return Ok(*reply);
    }
    if let Some(rest) = strip_prefix(line, b"ID=") {
        let id = parse_number(rest).ok_or(Hmr2300Error::BadReplyValue)?;
        return u8::try_from(id)
            .ok()
            .filter(|&id| id <= GLOBAL_ID)
            .map(Reply::DeviceId)
            .ok_or(Hmr2300Error::BadReplyValue);
    }
    if let Some(rest) = strip_prefix(line, b"BAUD=") {
        return match parse_number(rest) {
            Some(baud @ (9600 | 19_200)) => Ok(Reply::Baud(baud)),
            _ => Err(Hmr2300Error::BadReplyValue),
        };
    }
    if let Some(rest) = strip_prefix(line, b"SER#") {
        return parse_number(rest)
            .map(Reply::SerialNumber)
            .ok_or(Hmr2300Error::BadReplyValue);
    }
    if let Some(rest) = strip_prefix(line, b"S/W VERS:") {
        let rest = trim(rest);
        let mut text = ShortText {
            bytes: [0; 24],
            len: rest.len().min(24),
        };
        text.bytes[..text.len].copy_from_slice(&rest[..text.len]);
        return Ok(Reply::SoftwareVersion(text));
    }
    if let Some(query) = parse_query(line) {
        return Ok(Reply::Query(query));
    }
    Err(Hmr2300Error::UnknownReply { len: line.len() })
}

fn on_off(word: &[u8]) -> Option<bool> {
    if eq_reply(word, b"ON") {
        Some(true)
    } else if eq_reply(word, b"OFF") {
        Some(false)
    } else {
        None
    }
}

/// Parses a `*ddQ` set-up line; `None` unless at least three of its keywords are there.
pub fn parse_query(line: &[u8]) -> Option<QueryResponse> {
    let mut q = QueryResponse::default();
    let mut found = 0;
    let mut words = line
        .split(|&c| c == b' ' || c == b'\r' || c == b'\n' || c == b'_' || c == b'\t')
        .filter(|w| !w.is_empty())
        .map(|w| w.strip_suffix(b",").unwrap_or(w))
        .peekable();
    while let Some(word) = words.next() {
        if eq_reply(word, b"ASCII") {
            q.format = Some(OutputFormat::Ascii);
        } else if eq_reply(word, b"BINARY") {
            q.format = Some(OutputFormat::Binary);
        } else if eq_reply(word, b"POLLED") || eq_reply(word, b"POLL") {
            q.continuous = Some(false);
        } else if eq_reply(word, b"CONT") || eq_reply(word, b"CONTINUOUS") {
            q.continuous = Some(true);
        } else if eq_reply(word, b"S/R")
            || eq_reply(word, b"ZERO")
            || eq_reply(word, b"AVG")
            || eq_reply(word, b"R")
        {
            let Some(value) = words.peek().and_then(|w| on_off(w)) else {
                continue;
            };
            words.next();
            let slot = if eq_reply(word, b"S/R") {
                &mut q.set_reset
            } else if eq_reply(word, b"ZERO") {
                &mut q.zero
            } else if eq_reply(word, b"AVG") {
                &mut q.averaging
            } else {
                &mut q.re_enter
            };
            *slot = Some(value);
        } else if let Some(rest) = strip_prefix(word, b"ID=") {
            let id = if rest.is_empty() {
                words.next().and_then(parse_number)
            } else {
                parse_number(rest)
            };
            q.device_id = id.and_then(|id| u8::try_from(id).ok());
        } else if let Some(value) = parse_number(word) {
            match words.peek() {
                Some(unit) if eq_reply(unit, b"SPS") => {
                    q.rate_sps = u16::try_from(value).ok();
                    words.next();
                }
                Some(unit) if eq_reply(unit, b"BAUD") => {
                    q.baud = Some(value);
                    words.next();
                }
                _ => continue,
            }
        } else {
            continue;
        }
        found += 1;
    }
    (found >= 3).then_some(q)
}
