//! The unit's side of the grammar (docs/protocols.md §1.5): [`parse_command`] reads what a host
//! sends into the same [`Command`] the logger encodes, and [`Reply::encode`] writes the reply
//! text the logger's [`super::parse_reply`] reads. An emulated unit built on these two cannot
//! misread the manual differently from the logger: the round trips are pinned by
//! `tests/prop_device_side.rs`.

use core::fmt::{self, Write};

use super::command::{AddressedCommand, Command, GLOBAL_ID, QueryResponse, RATE_TABLE_SPS, Reply};
use super::{Hmr2300Error, OutputFormat};

/// Longest command line the unit buffers (without the CR); a longer one is answered
/// `Re-enter` ([HMR-silva]: `#` and 10 or more characters give "Re-enter").
pub const MAX_COMMAND_LEN: usize = 10;

fn upper(c: u8) -> u8 {
    c.to_ascii_uppercase()
}

fn eq_ci(a: &[u8], b: &[u8]) -> bool {
    a.len() == b.len() && a.iter().zip(b).all(|(&x, &y)| upper(x) == upper(y))
}

fn strip_prefix_ci<'a>(s: &'a [u8], prefix: &[u8]) -> Option<&'a [u8]> {
    (s.len() >= prefix.len() && eq_ci(&s[..prefix.len()], prefix)).then(|| &s[prefix.len()..])
}

fn digits(s: &[u8]) -> Option<u32> {
    if s.is_empty() || s.len() > 5 {
        return None;
    }
    s.iter().try_fold(0u32, |v, &c| {
        c.is_ascii_digit().then(|| v * 10 + u32::from(c - b'0'))
    })
}

/// Parses one command as the unit reads it: `*dd…` (upper or lower case, the CR optional,
/// surrounding spaces ignored), or Esc alone.
///
/// Esc carries no address: it is returned as addressed to [`GLOBAL_ID`] (every unit stops).
/// The global commands (`ID=`, `!BR=`) carry the address they were sent to (99 when the
/// logger's [`Command::encode`] wrote them). Errors: [`Hmr2300Error::UnknownCommand`] for text
/// that is no command of the unit, [`Hmr2300Error::InvalidRate`] and
/// [`Hmr2300Error::InvalidDeviceId`] for a known command with a value out of range.
pub fn parse_command(line: &[u8]) -> Result<AddressedCommand, Hmr2300Error> {
    let unknown = Hmr2300Error::UnknownCommand { len: line.len() };
    let mut s = line;
    while let [rest @ .., b'\r' | b'\n' | b' '] = s {
        s = rest;
    }
    while let [b' ' | b'\n', rest @ ..] = s {
        s = rest;
    }
    if s == [0x1B] {
        return Ok(AddressedCommand {
            device_id: GLOBAL_ID,
            command: Command::Escape,
        });
    }
    let [b'*', d1 @ b'0'..=b'9', d2 @ b'0'..=b'9', body @ ..] = s else {
        return Err(unknown);
    };
    let device_id = (d1 - b'0') * 10 + (d2 - b'0');
    let fixed: [(&[u8], Command); 17] = [
        (b"WE", Command::WriteEnable),
        (b"A", Command::FormatAscii),
        (b"B", Command::FormatBinary),
        (b"C", Command::Continuous),
        (b"P", Command::Poll),
        (b"ID=", Command::ReadDeviceId),
        (b"Q", Command::Query),
        (b"!BR=F", Command::Baud19200),
        (b"!BR=S", Command::Baud9600),
        (b"ZN", Command::ZeroOn),
        (b"ZF", Command::ZeroOff),
        (b"VN", Command::AveragingOn),
        (b"VF", Command::AveragingOff),
        (b"TN", Command::SetResetOn),
        (b"TF", Command::SetResetOff),
        (b"#", Command::SerialNumber),
        (b"F", Command::SoftwareVersion),
    ];
    let command = if let Some((_, c)) = fixed.iter().find(|(text, _)| eq_ci(body, text)) {
        *c
    } else if let Some(value) = strip_prefix_ci(body, b"R=") {
        let rate = digits(value)
            .and_then(|r| u16::try_from(r).ok())
            .ok_or(unknown)?;
        if !RATE_TABLE_SPS.iter().any(|r| r.rate_sps == rate) {
            return Err(Hmr2300Error::InvalidRate { rate_sps: rate });
        }
        Command::SampleRate(rate)
    } else if let Some(value) = strip_prefix_ci(body, b"ID=") {
        let [a @ b'0'..=b'9', b @ b'0'..=b'9'] = *value else {
            return Err(unknown);
        };
        let new_id = (a - b'0') * 10 + (b - b'0');
        if new_id >= GLOBAL_ID {
            return Err(Hmr2300Error::InvalidDeviceId { id: new_id });
        }
        Command::SetDeviceId(new_id)
    } else {
        return Err(unknown);
    };
    Ok(AddressedCommand { device_id, command })
}

/// A reply's bytes (at most 96), ended by CR.
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub struct ReplyBytes {
    bytes: [u8; 96],
    len: usize,
}

impl ReplyBytes {
    /// The bytes the unit writes.
    pub fn as_bytes(&self) -> &[u8] {
        &self.bytes[..self.len]
    }
}

impl Write for ReplyBytes {
    fn write_str(&mut self, s: &str) -> fmt::Result {
        let end = self.len + s.len();
        let slot = self.bytes.get_mut(self.len..end).ok_or(fmt::Error)?;
        slot.copy_from_slice(s.as_bytes());
        self.len = end;
        Ok(())
    }
}

fn on_off(on: bool) -> &'static str {
    if on { "ON" } else { "OFF" }
}

/// The `*ddQ` set-up line in the datasheet's keywords, the fields present in this order:
/// format, mode, S/R, zero, averaging, "Re-enter", rate, baud, ID (what
/// [`super::parse_query`] reads back).
fn write_query(w: &mut ReplyBytes, q: &QueryResponse) -> fmt::Result {
    let mut sep = "";
    let mut word = |w: &mut ReplyBytes, args: fmt::Arguments<'_>| -> fmt::Result {
        w.write_str(sep)?;
        sep = " ";
        w.write_fmt(args)
    };
    if let Some(f) = q.format {
        let name = match f {
            OutputFormat::Ascii => "ASCII",
            OutputFormat::Binary => "BINARY",
        };
        word(w, format_args!("{name}"))?;
    }
    if let Some(c) = q.continuous {
        word(w, format_args!("{}", if c { "CONT" } else { "POLLED" }))?;
    }
    for (name, value) in [
        ("S/R", q.set_reset),
        ("ZERO", q.zero),
        ("AVG", q.averaging),
        ("R", q.re_enter),
    ] {
        if let Some(v) = value {
            word(w, format_args!("{name} {}", on_off(v)))?;
        }
    }
    if let Some(r) = q.rate_sps {
        word(w, format_args!("{r} sps"))?;
    }
    if let Some(b) = q.baud {
        word(w, format_args!("{b} baud"))?;
    }
    if let Some(id) = q.device_id {
        word(w, format_args!("ID= {id:02}"))?;
    }
    Ok(())
}

impl Reply {
    /// The unit's text for this reply, ended by CR, as the datasheet shows it (its `_` are
    /// spaces on the wire): `OK`, `ASCII ON`, `ID= 05`, `BAUD= 19,200`, `SER# 1234`,
    /// `S/W vers: 2.10`, `Re-enter`, `WE OFF`, or the `*ddQ` set-up line.
    pub fn encode(&self) -> ReplyBytes {
        let mut w = ReplyBytes {
            bytes: [0; 96],
            len: 0,
        };
        // Every reply fits in 96 bytes (the longest, a full set-up line, is under 80).
        let _ = self.write_to(&mut w);
        let _ = w.write_str("\r");
        w
    }

    fn write_to(&self, w: &mut ReplyBytes) -> fmt::Result {
        match self {
            Reply::Ok => w.write_str("OK"),
            Reply::AsciiOn => w.write_str("ASCII ON"),
            Reply::BinaryOn => w.write_str("BINARY ON"),
            Reply::DeviceId(id) => write!(w, "ID= {id:02}"),
            Reply::Baud(19_200) => w.write_str("BAUD= 19,200"),
            Reply::Baud(b) => write!(w, "BAUD= {b}"),
            Reply::ZeroOn => w.write_str("ZERO ON"),
            Reply::ZeroOff => w.write_str("ZERO OFF"),
            Reply::AveragingOn => w.write_str("AVG ON"),
            Reply::AveragingOff => w.write_str("AVG OFF"),
            Reply::SetResetOn => w.write_str("S/R ON"),
            Reply::SetResetOff => w.write_str("S/R OFF"),
            Reply::SerialNumber(n) => write!(w, "SER# {n}"),
            Reply::SoftwareVersion(text) => write!(w, "S/W vers: {}", text.as_str()),
            Reply::ReEnter => w.write_str("Re-enter"),
            Reply::WriteEnableOff => w.write_str("WE OFF"),
            Reply::Query(q) => write_query(w, q),
        }
    }
}

impl Command {
    /// The reply the unit sends to this command when it accepts it, for the commands whose
    /// reply does not depend on the unit's state or data (`None` for those that answer with
    /// data or a stream, `P`, `C`, `Q`, `#`, `F`, `ID=`, and for Esc, which has no reply).
    /// The baud commands answer `OK` and then `BAUD= …`: this is the second line.
    pub fn fixed_reply(&self) -> Option<Reply> {
        Some(match self {
            Command::WriteEnable | Command::SampleRate(_) | Command::SetDeviceId(_) => Reply::Ok,
            Command::FormatAscii => Reply::AsciiOn,
            Command::FormatBinary => Reply::BinaryOn,
            Command::Baud19200 => Reply::Baud(19_200),
            Command::Baud9600 => Reply::Baud(9600),
            Command::ZeroOn => Reply::ZeroOn,
            Command::ZeroOff => Reply::ZeroOff,
            Command::AveragingOn => Reply::AveragingOn,
            Command::AveragingOff => Reply::AveragingOff,
            Command::SetResetOn => Reply::SetResetOn,
            Command::SetResetOff => Reply::SetResetOff,
            Command::Continuous
            | Command::Poll
            | Command::Escape
            | Command::ReadDeviceId
            | Command::Query
            | Command::SerialNumber
            | Command::SoftwareVersion => return None,
        })
    }
}

impl OutputFormat {
    /// The command that selects this format.
    pub fn command(self) -> Command {
        match self {
            OutputFormat::Ascii => Command::FormatAscii,
            OutputFormat::Binary => Command::FormatBinary,
        }
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::expect_used)]
    use super::*;
    use crate::protocol::hmr2300::parse_reply;

    #[test]
    fn commands_parse_as_the_manual_writes_them() {
        let p = |s: &[u8]| parse_command(s).map(|a| (a.device_id, a.command));
        assert_eq!(p(b"*00WE\r"), Ok((0, Command::WriteEnable)));
        assert_eq!(p(b"*05r=50\r"), Ok((5, Command::SampleRate(50))));
        assert_eq!(p(b"*99ID=\r"), Ok((99, Command::ReadDeviceId)));
        assert_eq!(p(b"*00ID=07"), Ok((0, Command::SetDeviceId(7))));
        assert_eq!(p(b"*99!br=s\r"), Ok((99, Command::Baud9600)));
        assert_eq!(p(&[0x1B]), Ok((99, Command::Escape)));
        assert_eq!(
            p(b"*00R=55\r"),
            Err(Hmr2300Error::InvalidRate { rate_sps: 55 })
        );
        assert_eq!(
            p(b"*00ID=99\r"),
            Err(Hmr2300Error::InvalidDeviceId { id: 99 })
        );
        for bad in [
            &b"*0WE\r"[..],
            b"00WE\r",
            b"*00XX\r",
            b"*00R=\r",
            b"*00R=999999\r",
            b"",
        ] {
            assert!(
                matches!(p(bad), Err(Hmr2300Error::UnknownCommand { .. })),
                "{bad:?}"
            );
        }
    }

    #[test]
    fn replies_are_the_datasheet_text() {
        assert_eq!(Reply::Ok.encode().as_bytes(), b"OK\r");
        assert_eq!(Reply::DeviceId(5).encode().as_bytes(), b"ID= 05\r");
        assert_eq!(Reply::Baud(19_200).encode().as_bytes(), b"BAUD= 19,200\r");
        assert_eq!(Reply::Baud(9600).encode().as_bytes(), b"BAUD= 9600\r");
        assert_eq!(Reply::ReEnter.encode().as_bytes(), b"Re-enter\r");
        let q = QueryResponse {
            format: Some(OutputFormat::Ascii),
            continuous: Some(false),
            set_reset: Some(true),
            zero: Some(false),
            averaging: Some(false),
            re_enter: Some(true),
            device_id: Some(0),
            rate_sps: Some(20),
            baud: Some(9600),
        };
        let line = Reply::Query(q).encode();
        assert_eq!(
            line.as_bytes(),
            &b"ASCII POLLED S/R ON ZERO OFF AVG OFF R ON 20 sps 9600 baud ID= 00\r"[..]
        );
        assert_eq!(parse_reply(line.as_bytes()), Ok(Reply::Query(q)));
    }
}
