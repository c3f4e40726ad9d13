//! Set-up commands for the Z-12 (protocols.md §3.1) and the replies to them.
//!
//! Commands are sent as the Ashtech manuals show them, without a checksum (optional on input)
//! and ended by CR LF. The receiver answers `$PASHR,ACK` or `$PASHR,NAK`, which the decoder
//! delivers as [`Sentence::Ack`] / [`Sentence::Nak`]; [`Reply::from_sentence`] picks them out.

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

/// `$PASHS,NME,<msg>,<port>,ON|OFF`: enables or disables one NMEA or PASHR message on a port.
pub fn nme_on(sentence: &str, port: char, on: bool) -> Result<String, CommandError> {
    check_message(sentence)?;
    check_port(port)?;
    let state = if on { "ON" } else { "OFF" };
    Ok(format!("$PASHS,NME,{sentence},{port},{state}\r\n"))
}

/// `$PASHS,NME,PER,<x>`: the output interval, 0.5–999.5 s in 0.5 s steps.
pub fn nme_period(seconds: f64) -> Result<String, CommandError> {
    let halves = seconds * 2.0;
    if !(1.0..=1999.0).contains(&halves) || halves.fract() != 0.0 {
        return Err(CommandError::Period(seconds));
    }
    if (halves as u32).is_multiple_of(2) {
        Ok(format!("$PASHS,NME,PER,{}\r\n", halves as u32 / 2))
    } else {
        Ok(format!("$PASHS,NME,PER,{seconds:.1}\r\n"))
    }
}

/// `$PASHS,OUT,<port>,NMEA`: starts NMEA output on a port (older Z-12 firmware needs it after
/// `NME`).
pub fn out_nmea(port: char) -> Result<String, CommandError> {
    check_port(port)?;
    Ok(format!("$PASHS,OUT,{port},NMEA\r\n"))
}

/// `$PASHQ,RID`: asks for the receiver ID and firmware (log it: what the unit sends depends
/// on its firmware).
pub fn query_rid() -> String {
    "$PASHQ,RID\r\n".to_string()
}

/// `$PASHQ,<msg>[,<port>]`: asks for one message once.
pub fn query(sentence: &str, port: Option<char>) -> Result<String, CommandError> {
    check_message(sentence)?;
    match port {
        Some(p) => {
            check_port(p)?;
            Ok(format!("$PASHQ,{sentence},{p}\r\n"))
        }
        None => Ok(format!("$PASHQ,{sentence}\r\n")),
    }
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
}
