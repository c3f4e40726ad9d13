//! Set-up commands for the Z-12 (protocols.md §3.1) and the replies to them, host and
//! receiver side.
//!
//! Commands are sent as the Ashtech manuals show them, without a checksum (optional on input)
//! and ended by CR LF. The receiver answers `$PASHR,ACK` or `$PASHR,NAK`, which the decoder
//! delivers as [`Sentence::Ack`] / [`Sentence::Nak`]; [`Reply::from_sentence`] picks them out.
//!
//! One grammar for both sides: [`HostCommand`] is what the host's builders ([`nme_on`],
//! [`nme_period`], …) write and what an emulated receiver reads back with
//! [`HostCommand::parse`]; [`Reply::encode`] writes the receiver's answers the decoder reads.

use core::fmt;

use super::Sentence;
use super::pashr::Rid;

/// A command argument out of range.
#[derive(Clone, Debug, PartialEq)]
pub enum CommandError {
    /// The message name is not three letters or digits (e.g. `GGA`, `POS`).
    Message(String),
    /// The port is not A–D.
    Port(char),
    /// The output period is not 0.5–999.5 s in 0.5 s steps.
    Period(f64),
    /// A line that is no set-up command or query of the receiver (receiver side).
    Unknown(String),
}

impl fmt::Display for CommandError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            CommandError::Message(m) => {
                write!(f, "message {m:?} is not a 3-letter NMEA/PASHR name")
            }
            CommandError::Port(p) => write!(f, "port {p:?} is not A, B, C or D"),
            CommandError::Period(s) => {
                write!(
                    f,
                    "output period {s} s is not 0.5 to 999.5 s in 0.5 s steps"
                )
            }
            CommandError::Unknown(line) => {
                write!(f, "{line:?} is not a Z-12 set-up command or query")
            }
        }
    }
}

impl std::error::Error for CommandError {}

fn check_message(sentence: &str) -> Result<(), CommandError> {
    if sentence.len() == 3
        && sentence
            .bytes()
            .all(|c| c.is_ascii_uppercase() || c.is_ascii_digit())
    {
        Ok(())
    } else {
        Err(CommandError::Message(sentence.to_string()))
    }
}

fn check_port(port: char) -> Result<(), CommandError> {
    if matches!(port, 'A'..='D') {
        Ok(())
    } else {
        Err(CommandError::Port(port))
    }
}

/// A command of the host to the receiver, typed.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum HostCommand {
    /// `$PASHS,NME,<msg>,<port>,ON|OFF`: one NMEA or PASHR message on or off on a port.
    NmeOn {
        /// The message (three upper-case letters or digits: `GGA`, `POS`).
        message: String,
        /// The port, A–D.
        port: char,
        /// On or off.
        on: bool,
    },
    /// `$PASHS,NME,PER,<x>`: the output interval, in half seconds (1–1999: 0.5–999.5 s).
    NmePeriod {
        /// The interval in half seconds.
        half_seconds: u16,
    },
    /// `$PASHS,OUT,<port>,NMEA`: start NMEA output on a port.
    OutNmea {
        /// The port, A–D.
        port: char,
    },
    /// `$PASHQ,<msg>[,<port>]`: ask for one message once (`RID`: the receiver ID).
    Query {
        /// The message.
        message: String,
        /// The port, if named.
        port: Option<char>,
    },
}

fn check_half_seconds(half_seconds: u16) -> Result<(), CommandError> {
    if (1..=1999).contains(&half_seconds) {
        Ok(())
    } else {
        Err(CommandError::Period(f64::from(half_seconds) / 2.0))
    }
}

fn port_of(field: &str) -> Result<char, CommandError> {
    let mut chars = field.chars();
    match (chars.next(), chars.next()) {
        (Some(p), None) => check_port(p).map(|()| p),
        _ => Err(CommandError::Port(field.chars().next().unwrap_or(' '))),
    }
}

impl HostCommand {
    /// The line to send, ended by CR LF. Errors for arguments out of range.
    pub fn encode(&self) -> Result<String, CommandError> {
        match self {
            HostCommand::NmeOn { message, port, on } => {
                check_message(message)?;
                check_port(*port)?;
                let state = if *on { "ON" } else { "OFF" };
                Ok(format!("$PASHS,NME,{message},{port},{state}\r\n"))
            }
            HostCommand::NmePeriod { half_seconds } => {
                check_half_seconds(*half_seconds)?;
                let whole = half_seconds / 2;
                if half_seconds.is_multiple_of(2) {
                    Ok(format!("$PASHS,NME,PER,{whole}\r\n"))
                } else {
                    Ok(format!("$PASHS,NME,PER,{whole}.5\r\n"))
                }
            }
            HostCommand::OutNmea { port } => {
                check_port(*port)?;
                Ok(format!("$PASHS,OUT,{port},NMEA\r\n"))
            }
            HostCommand::Query { message, port } => {
                check_message(message)?;
                match port {
                    Some(p) => {
                        check_port(*p)?;
                        Ok(format!("$PASHQ,{message},{p}\r\n"))
                    }
                    None => Ok(format!("$PASHQ,{message}\r\n")),
                }
            }
        }
    }

    /// Reads one line as the receiver does (the receiver side of [`HostCommand::encode`]):
    /// `$PASHS,…` or `$PASHQ,…`, the CR LF and a `*hh` checksum optional (checked when
    /// present), letters in upper or lower case.
    pub fn parse(line: &str) -> Result<HostCommand, CommandError> {
        let unknown = || CommandError::Unknown(line.to_string());
        let text = line.trim_end_matches(['\r', '\n']).trim();
        let body = text.strip_prefix('$').ok_or_else(unknown)?;
        let body = match body.rsplit_once('*') {
            Some((b, sum)) => {
                let want = u8::from_str_radix(sum, 16).map_err(|_| unknown())?;
                if sum.len() != 2 || super::line::nmea_checksum(b.as_bytes()) != want {
                    return Err(unknown());
                }
                b
            }
            None => body,
        };
        let upper = body.to_ascii_uppercase();
        let fields: Vec<&str> = upper.split(',').collect();
        match fields.as_slice() {
            ["PASHS", "NME", "PER", x] => {
                let (whole, half) = match x.split_once('.') {
                    None => (*x, false),
                    Some((w, "5")) => (w, true),
                    Some((w, "0")) => (w, false),
                    Some(_) => return Err(CommandError::Period(x.parse().unwrap_or(f64::NAN))),
                };
                let whole: u16 = whole
                    .parse()
                    .map_err(|_| CommandError::Period(x.parse().unwrap_or(f64::NAN)))?;
                let half_seconds = whole
                    .checked_mul(2)
                    .map(|h| h + u16::from(half))
                    .ok_or(CommandError::Period(f64::from(whole)))?;
                check_half_seconds(half_seconds)?;
                Ok(HostCommand::NmePeriod { half_seconds })
            }
            ["PASHS", "NME", message, port, state @ ("ON" | "OFF")] => {
                check_message(message)?;
                Ok(HostCommand::NmeOn {
                    message: (*message).to_string(),
                    port: port_of(port)?,
                    on: *state == "ON",
                })
            }
            ["PASHS", "OUT", port, "NMEA"] => Ok(HostCommand::OutNmea {
                port: port_of(port)?,
            }),
            ["PASHQ", message] => {
                check_message(message)?;
                Ok(HostCommand::Query {
                    message: (*message).to_string(),
                    port: None,
                })
            }
            ["PASHQ", message, port] => {
                check_message(message)?;
                Ok(HostCommand::Query {
                    message: (*message).to_string(),
                    port: Some(port_of(port)?),
                })
            }
            _ => Err(unknown()),
        }
    }
}

/// `$PASHS,NME,<msg>,<port>,ON|OFF`: enables or disables one NMEA or PASHR message on a port.
pub fn nme_on(sentence: &str, port: char, on: bool) -> Result<String, CommandError> {
    HostCommand::NmeOn {
        message: sentence.to_string(),
        port,
        on,
    }
    .encode()
}

/// `$PASHS,NME,PER,<x>`: the output interval, 0.5–999.5 s in 0.5 s steps.
pub fn nme_period(seconds: f64) -> Result<String, CommandError> {
    let halves = seconds * 2.0;
    if !(1.0..=1999.0).contains(&halves) || halves.fract() != 0.0 {
        return Err(CommandError::Period(seconds));
    }
    HostCommand::NmePeriod {
        half_seconds: halves as u16,
    }
    .encode()
}

/// `$PASHS,OUT,<port>,NMEA`: starts NMEA output on a port (older Z-12 firmware needs it after
/// `NME`).
pub fn out_nmea(port: char) -> Result<String, CommandError> {
    HostCommand::OutNmea { port }.encode()
}

/// `$PASHQ,RID`: asks for the receiver ID and firmware (log it: what the unit sends depends
/// on its firmware).
pub fn query_rid() -> String {
    "$PASHQ,RID\r\n".to_string()
}

/// `$PASHQ,<msg>[,<port>]`: asks for one message once.
pub fn query(sentence: &str, port: Option<char>) -> Result<String, CommandError> {
    HostCommand::Query {
        message: sentence.to_string(),
        port,
    }
    .encode()
}

/// The DESIGN.md set-up for the experiment: GGA, GSA and `$PASHR,POS` on, once a second
/// (PER set explicitly: the manual's defaults disagree), preceded by `$PASHQ,RID`.
pub fn default_setup(port: char) -> Result<Vec<String>, CommandError> {
    let mut out = vec![query_rid()];
    for s in ["GGA", "GSA", "POS"] {
        out.push(nme_on(s, port, true)?);
    }
    out.push(nme_period(1.0)?);
    out.push(out_nmea(port)?);
    Ok(out)
}

/// A reply to a command.
#[derive(Clone, Debug, PartialEq)]
pub enum Reply {
    /// `$PASHR,ACK`.
    Ack,
    /// `$PASHR,NAK`.
    Nak,
    /// `$PASHR,RID,...`.
    Rid(Rid),
}

impl Reply {
    /// The receiver's line for this reply (`$PASHR,ACK*hh` CR LF; `RID` with its fields as
    /// they were read), what the decoder delivers back as the same reply.
    pub fn encode(&self) -> String {
        match self {
            Reply::Ack => super::line::frame_line("PASHR,ACK"),
            Reply::Nak => super::line::frame_line("PASHR,NAK"),
            Reply::Rid(r) => super::line::frame_line(&format!("PASHR,RID,{}", r.fields.join(","))),
        }
    }

    /// The reply a decoded sentence is, if any.
    pub fn from_sentence(sentence: &Sentence) -> Option<Reply> {
        match sentence {
            Sentence::Ack => Some(Reply::Ack),
            Sentence::Nak => Some(Reply::Nak),
            Sentence::PashrRid(r) => Some(Reply::Rid(r.clone())),
            _ => None,
        }
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::expect_used)]
    use super::*;

    #[test]
    fn commands_are_the_manual_text() {
        assert_eq!(nme_on("GGA", 'A', true).unwrap(), "$PASHS,NME,GGA,A,ON\r\n");
        assert_eq!(
            nme_on("POS", 'B', false).unwrap(),
            "$PASHS,NME,POS,B,OFF\r\n"
        );
        assert_eq!(nme_period(1.0).unwrap(), "$PASHS,NME,PER,1\r\n");
        assert_eq!(nme_period(0.5).unwrap(), "$PASHS,NME,PER,0.5\r\n");
        assert_eq!(query_rid(), "$PASHQ,RID\r\n");
        assert!(nme_period(0.2).is_err());
        assert!(nme_period(1000.0).is_err());
        assert!(nme_period(1.25).is_err());
        assert!(nme_on("gga", 'A', true).is_err());
        assert!(nme_on("GGA", 'E', true).is_err());
    }

    #[test]
    fn the_receiver_reads_what_the_host_writes() {
        for line in default_setup('A').unwrap() {
            let c = HostCommand::parse(&line).unwrap();
            assert_eq!(c.encode().unwrap(), line);
        }
        assert_eq!(
            HostCommand::parse("$pashs,nme,per,0.5").unwrap(),
            HostCommand::NmePeriod { half_seconds: 1 }
        );
        let framed = super::super::line::frame_line("PASHQ,RID");
        assert_eq!(
            HostCommand::parse(&framed).unwrap(),
            HostCommand::Query {
                message: "RID".into(),
                port: None
            }
        );
        assert!(matches!(
            HostCommand::parse("$PASHQ,RID*00"),
            Err(CommandError::Unknown(_))
        ));
        assert!(matches!(
            HostCommand::parse("$PASHS,ELM,10"),
            Err(CommandError::Unknown(_))
        ));
        assert_eq!(
            HostCommand::parse("$PASHS,NME,GGA,E,ON"),
            Err(CommandError::Port('E'))
        );
        assert!(matches!(
            HostCommand::parse("$PASHS,NME,PER,0.2"),
            Err(CommandError::Period(_))
        ));
        assert!(matches!(
            HostCommand::parse("$PASHS,NME,PER,1000"),
            Err(CommandError::Period(_))
        ));
    }
}
