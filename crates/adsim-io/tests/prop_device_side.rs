//! Property tests: the host side and the device side of each grammar are one grammar.
//!
//! - host encode → device parse: every command the logger can write ([`hmr2300::Command`] for
//!   any address, the IMU400's single bytes, the Z-12's `$PASHS`/`$PASHQ` lines) is read back by
//!   the device side as the same typed command;
//! - device encode → host parse: every reply an emulated unit can write is read by the logger's
//!   parsers (`hmr2300::parse_reply`, `xbow::parse_serial_number`/`parse_version`, the Z-12
//!   decoder) as the same reply.
//!
//! And the device side refuses what the host cannot have sent: random bytes never panic the
//! parsers, and what they accept re-encodes to itself.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use adsim_io::decode::Decoder;
use adsim_io::hmr2300::{
    self, AddressedCommand, Command, GLOBAL_ID, OutputFormat, QueryResponse, RATE_TABLE_SPS, Reply,
    ShortText, parse_command, parse_reply,
};
use adsim_io::xbow;
use adsim_io::z12::command::{HostCommand, Reply as Z12Reply};
use adsim_io::z12::{Rid, Sentence, Z12Decoder};
use proptest::prelude::*;

fn hmr_command() -> impl Strategy<Value = Command> {
    let rate = prop::sample::select(RATE_TABLE_SPS.map(|r| r.rate_sps).to_vec());
    prop_oneof![
        prop::sample::select(vec![
            Command::WriteEnable,
            Command::FormatAscii,
            Command::FormatBinary,
            Command::Continuous,
            Command::Poll,
            Command::Escape,
            Command::ReadDeviceId,
            Command::Query,
            Command::Baud19200,
            Command::Baud9600,
            Command::ZeroOn,
            Command::ZeroOff,
            Command::AveragingOn,
            Command::AveragingOff,
            Command::SetResetOn,
            Command::SetResetOff,
            Command::SerialNumber,
            Command::SoftwareVersion,
        ]),
        rate.prop_map(Command::SampleRate),
        (0u8..GLOBAL_ID).prop_map(Command::SetDeviceId),
    ]
}

fn on_off() -> impl Strategy<Value = Option<bool>> {
    prop::option::of(any::<bool>())
}

fn query() -> impl Strategy<Value = QueryResponse> {
    (
        prop::option::of(prop::sample::select(vec![
            OutputFormat::Ascii,
            OutputFormat::Binary,
        ])),
        on_off(),
        on_off(),
        on_off(),
        on_off(),
        on_off(),
        prop::option::of(0u8..=GLOBAL_ID),
        prop::option::of(any::<u16>()),
        prop::option::of(prop::sample::select(vec![9600u32, 19_200])),
    )
        .prop_map(
            |(
                format,
                continuous,
                set_reset,
                zero,
                averaging,
                re_enter,
                device_id,
                rate_sps,
                baud,
            )| {
                QueryResponse {
                    format,
                    continuous,
                    set_reset,
                    zero,
                    averaging,
                    re_enter,
                    device_id,
                    rate_sps,
                    baud,
                }
            },
        )
        // A set-up line is recognised by at least three of its keywords.
        .prop_filter("three keywords", |q| {
            [
                q.format.is_some(),
                q.continuous.is_some(),
                q.set_reset.is_some(),
                q.zero.is_some(),
                q.averaging.is_some(),
                q.re_enter.is_some(),
                q.device_id.is_some(),
                q.rate_sps.is_some(),
                q.baud.is_some(),
            ]
            .iter()
            .filter(|&&x| x)
            .count()
                >= 3
        })
}

fn hmr_reply() -> impl Strategy<Value = Reply> {
    prop_oneof![
        prop::sample::select(vec![
            Reply::Ok,
            Reply::AsciiOn,
            Reply::BinaryOn,
            Reply::ZeroOn,
            Reply::ZeroOff,
            Reply::AveragingOn,
            Reply::AveragingOff,
            Reply::SetResetOn,
            Reply::SetResetOff,
            Reply::ReEnter,
            Reply::WriteEnableOff,
            Reply::Baud(9600),
            Reply::Baud(19_200),
        ]),
        (0u8..=GLOBAL_ID).prop_map(Reply::DeviceId),
        any::<u32>().prop_map(Reply::SerialNumber),
        // Version text as the unit prints it: no spaces at its ends, no CR.
        "[!-~]([ -~]{0,22}[!-~])?"
            .prop_map(|t| Reply::SoftwareVersion(ShortText::new(&t).unwrap())),
        query().prop_map(Reply::Query),
    ]
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(512))]

    #[test]
    fn hmr2300_host_encode_device_parse(command in hmr_command(), id in 0u8..=GLOBAL_ID) {
        let bytes = command.encode(id).unwrap();
        let parsed = parse_command(bytes.as_bytes()).unwrap();
        let address = if command == Command::Escape || command.is_global() { GLOBAL_ID } else { id };
        prop_assert_eq!(parsed, AddressedCommand { device_id: address, command });
        // Upper or lower case, the unit reads both.
        let lower = bytes.as_bytes().to_ascii_lowercase();
        prop_assert_eq!(parse_command(&lower).unwrap().command, command);
    }

    #[test]
    fn hmr2300_device_encode_host_parse(reply in hmr_reply()) {
        let bytes = reply.encode();
        prop_assert_eq!(bytes.as_bytes().last(), Some(&b'\r'));
        prop_assert_eq!(parse_reply(bytes.as_bytes()).unwrap(), reply);
    }

    #[test]
    fn hmr2300_device_parse_takes_any_bytes(bytes in prop::collection::vec(any::<u8>(), 0..16)) {
        // Whatever the device accepts is a command the host could have written.
        if let Ok(c) = parse_command(&bytes)
            && c.command != Command::Escape
            && !c.command.is_global()
        {
            let again = c.command.encode(c.device_id).unwrap();
            prop_assert_eq!(parse_command(again.as_bytes()).unwrap(), c);
        }
    }

    #[test]
    fn imu400_device_replies_read_back(serial in any::<u32>(), text in "[ -~]{1,32}") {
        prop_assert_eq!(xbow::parse_serial_number(&xbow::encode_serial_number(serial)).unwrap(), serial);
        let mut buf = [0u8; 64];
        let n = xbow::encode_version(text.as_bytes(), &mut buf).unwrap();
        prop_assert_eq!(xbow::parse_version(&buf[..n]).unwrap(), text.as_str());
    }

    #[test]
    fn z12_host_encode_device_parse(command in z12_command()) {
        let line = command.encode().unwrap();
        prop_assert_eq!(HostCommand::parse(&line).unwrap(), command.clone());
        // With the optional checksum the receiver reads the same command.
        let body = line.trim_end().trim_start_matches('$');
        let framed = adsim_io::z12::line::frame_line(body);
        prop_assert_eq!(HostCommand::parse(&framed).unwrap(), command);
    }

    #[test]
    fn z12_device_encode_host_parse(reply in z12_reply(), chunk in 1usize..20) {
        let line = reply.encode();
        let mut decoder = Z12Decoder::new();
        let mut got = Vec::new();
        for c in line.as_bytes().chunks(chunk) {
            got.extend(decoder.feed(c).map(|s| s.unwrap()));
        }
        prop_assert_eq!(got.len(), 1);
        prop_assert_eq!(Z12Reply::from_sentence(&got[0]), Some(reply));
    }

    #[test]
    fn z12_device_parse_takes_any_line(line in "\\$PASH[QS],[A-Z,0-9.]{0,20}") {
        if let Ok(c) = HostCommand::parse(&line) {
            prop_assert_eq!(HostCommand::parse(&c.encode().unwrap()).unwrap(), c);
        }
    }
}

fn message() -> impl Strategy<Value = String> {
    "[A-Z0-9]{3}"
}

fn port() -> impl Strategy<Value = char> {
    prop::sample::select(vec!['A', 'B', 'C', 'D'])
}

fn z12_command() -> impl Strategy<Value = HostCommand> {
    prop_oneof![
        (message(), port(), any::<bool>()).prop_map(|(message, port, on)| HostCommand::NmeOn {
            message,
            port,
            on
        }),
        (1u16..=1999).prop_map(|half_seconds| HostCommand::NmePeriod { half_seconds }),
        port().prop_map(|port| HostCommand::OutNmea { port }),
        (message(), prop::option::of(port()))
            .prop_map(|(message, port)| HostCommand::Query { message, port }),
    ]
}

fn z12_reply() -> impl Strategy<Value = Z12Reply> {
    prop_oneof![
        Just(Z12Reply::Ack),
        Just(Z12Reply::Nak),
        prop::collection::vec("[A-Z0-9]{0,6}", 1..6).prop_map(|fields| {
            Z12Reply::Rid(Rid {
                receiver_type: fields[0].clone(),
                fields,
            })
        }),
    ]
}

/// The experiment's set-ups, host side, through the device side and back: what `adsim live`
/// sends the HMR2300 parses as the commands it was built from.
#[test]
fn the_loggers_setup_sequences_parse_on_the_device_side() {
    let config = hmr2300::Hmr2300Config::default();
    for list in [
        config.setup_commands().unwrap(),
        config.baud_commands().unwrap(),
    ] {
        for c in list.as_slice() {
            let parsed = parse_command(c.encode().unwrap().as_bytes()).unwrap();
            assert_eq!(parsed.command, c.command);
        }
    }
    for c in xbow::setup_commands(xbow::ImuMode::Scaled, true) {
        assert_eq!(xbow::Command::from_byte(c.byte()), Some(c));
    }
    for line in adsim_io::z12::command::default_setup('A').unwrap() {
        assert_eq!(HostCommand::parse(&line).unwrap().encode().unwrap(), line);
    }
    // The Z-12 decoder delivers the RID reply as the sentence the logger looks for.
    let rid = Z12Reply::Rid(Rid {
        receiver_type: "ZX".into(),
        fields: vec!["ZX".into(), "01".into()],
    });
    let mut d = Z12Decoder::new();
    let got: Vec<_> = d.feed(rid.encode().as_bytes()).collect();
    assert!(matches!(got.as_slice(), [Ok(Sentence::PashrRid(_))]));
}
