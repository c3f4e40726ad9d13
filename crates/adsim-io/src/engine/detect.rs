//! Which device is on a port: listen first, then probe.
//!
//! Listening: at each usual baud rate (9600, 19 200, 38 400) the port is read for a while and
//! the bytes are fed to all three decoders; a protocol wins with enough well-formed frames (its
//! framing and checksums). The HMR2300 and the IMU400 power up polled and silent, so ports that
//! stay unknown are then probed, one protocol at a time and only while still unknown: `*99ID=`
//! (HMR2300, answered `ID= nn`), then `R` (IMU400, answered `H`, confirmed by one `G` packet),
//! then `$PASHQ,RID` (Z-12, answered `$PASHR,RID`). The order matters: the Z-12 query holds
//! `P`, `S` and `R`, which are IMU400 commands, so the IMU400 must be known before it is sent;
//! the HMR2300 ignores bare letters, and the IMU400 has no command among `*99ID=`.
//!
//! The probes are the protocol modules' commands ([`Hmr2300Command::ReadDeviceId`],
//! [`ImuCommand::Ping`], [`z12::command::query_rid`]) and their answers are read with the same
//! parsers the logger uses ([`parse_reply`], [`ImuCommand::ack`], the Z-12 decoder): the
//! emulated devices answer with the same types (the simulator is not used here).

use std::time::{Duration, Instant};

use crate::protocol::decode::Decoder;
use crate::protocol::hmr2300::{
    Command as Hmr2300Command, GLOBAL_ID, Hmr2300Decoder, Reply as Hmr2300Reply, parse_reply,
};
use crate::protocol::xbow::{Command as ImuCommand, Imu400Decoder};
use crate::protocol::z12::{self, Sentence, Z12Decoder};
use crate::run::Device;
use crate::serial::{PortOpener, SerialPort, listen};

/// What was found on a port.
#[derive(Clone, Debug, PartialEq)]
pub struct Detection {
    /// The device.
    pub device: Device,
    /// The baud rate it talks at.
    pub baud: u32,
    /// How it was recognised, for the log.
    pub how: String,
}

/// How long to listen at each baud rate, and to wait for probe answers.
#[derive(Copy, Clone, Debug)]
pub struct DetectTiming {
    /// Listening window per baud rate (the Z-12 talks once a second: keep it above 1 s).
    pub listen: Duration,
    /// Wait for an answer to a probe.
    pub answer: Duration,
}

impl Default for DetectTiming {
    fn default() -> Self {
        DetectTiming {
            listen: Duration::from_millis(1300),
            answer: Duration::from_millis(400),
        }
    }
}

/// Baud rates listened at, in order.
pub const LISTEN_BAUDS: [u32; 3] = [9_600, 19_200, 38_400];
/// Frames needed to recognise a stream.
const MIN_MAG_FRAMES: u64 = 3;
const MIN_IMU_FRAMES: u64 = 3;
const MIN_GPS_SENTENCES: u64 = 1;

#[derive(Default)]
struct Votes {
    mag: Hmr2300Decoder,
    imu: Imu400Decoder,
    gps: Z12Decoder,
    n: [u64; 3],
}

impl Votes {
    fn feed(&mut self, bytes: &[u8]) -> Option<Device> {
        self.n[0] += self.mag.feed(bytes).filter(Result::is_ok).count() as u64;
        self.n[1] += self.imu.feed(bytes).filter(Result::is_ok).count() as u64;
        self.n[2] += self
            .gps
            .feed(bytes)
            .filter(|s| matches!(s, Ok(s) if !matches!(s, Sentence::Other { .. })))
            .count() as u64;
        self.winner()
    }

    fn winner(&self) -> Option<Device> {
        if self.n[2] >= MIN_GPS_SENTENCES && self.n[2] * 5 >= self.n[0].max(self.n[1]) {
            Some(Device::Gps)
        } else if self.n[0] >= MIN_MAG_FRAMES && self.n[0] > self.n[1] {
            Some(Device::Mag)
        } else if self.n[1] >= MIN_IMU_FRAMES && self.n[1] > self.n[0] {
            Some(Device::Imu)
        } else {
            None
        }
    }
}

fn open(opener: &dyn PortOpener, path: &str, baud: u32) -> Result<Box<dyn SerialPort>, String> {
    opener
        .open(path, baud, Duration::from_millis(50))
        .map_err(|e| format!("cannot open {path} at {baud} baud: {e}"))
}

/// Listens on `path` at each of [`LISTEN_BAUDS`]. `Err` when the port cannot be opened at all.
pub fn listen_for_streams(
    opener: &dyn PortOpener,
    path: &str,
    timing: DetectTiming,
) -> Result<Option<Detection>, String> {
    let mut last_err = None;
    let mut opened = false;
    for baud in LISTEN_BAUDS {
        let mut port = match open(opener, path, baud) {
            Ok(p) => p,
            Err(e) => {
                last_err = Some(e);
                continue;
            }
        };
        opened = true;
        let mut votes = Votes::default();
        let mut found = None;
        let r = listen(
            port.as_mut(),
            Instant::now() + timing.listen,
            &mut |chunk| {
                found = votes.feed(chunk);
                found.is_some()
            },
        );
        if let Err(e) = r {
            return Err(format!("{path}: {e}"));
        }
        if let Some(device) = found {
            let what = match device {
                Device::Mag => format!("{} HMR2300 lines", votes.n[0]),
                Device::Imu => format!("{} IMU400 packets", votes.n[1]),
                Device::Gps => format!("{} Z-12 sentences", votes.n[2]),
            };
            return Ok(Some(Detection {
                device,
                baud,
                how: format!("heard {what} at {baud} baud"),
            }));
        }
    }
    match (opened, last_err) {
        (false, Some(e)) => Err(e),
        _ => Ok(None),
    }
}

/// Sends `probe` at `baud` and collects the answer for `wait`; stops early when `done` says so.
fn ask(
    opener: &dyn PortOpener,
    path: &str,
    baud: u32,
    probe: &[u8],
    wait: Duration,
    done: &mut dyn FnMut(&[u8]) -> bool,
) -> Result<Vec<u8>, String> {
    let mut port = open(opener, path, baud)?;
    // Drop what is pending (an old stream, our own earlier probes' answers).
    let _ = port.clear(serialport::ClearBuffer::Input);
    port.write_all(probe)
        .map_err(|e| format!("{path}: writing a probe: {e}"))?;
    let _ = port.flush();
    let mut got = Vec::new();
    listen(port.as_mut(), Instant::now() + wait, &mut |chunk| {
        got.extend_from_slice(chunk);
        done(&got)
    })
    .map_err(|e| format!("{path}: {e}"))?;
    Ok(got)
}

/// The device ID in the first complete (CR-ended) `ID= nn` reply line of `got`, if any.
fn device_id_reply(got: &[u8]) -> Option<u8> {
    let complete = got
        .iter()
        .rposition(|&b| b == b'\r')
        .map_or(&[][..], |i| &got[..i]);
    complete
        .split(|&b| b == b'\r')
        .find_map(|line| match parse_reply(line) {
            Ok(Hmr2300Reply::DeviceId(id)) => Some(id),
            _ => None,
        })
}

/// The HMR2300 probe: `*99ID=` at 19 200 then 9600 baud, answered `ID= nn`.
pub fn probe_hmr2300(
    opener: &dyn PortOpener,
    path: &str,
    timing: DetectTiming,
) -> Result<Option<Detection>, String> {
    let probe = Hmr2300Command::ReadDeviceId
        .encode(GLOBAL_ID)
        .map_err(|e| format!("{path}: {e}"))?;
    for baud in [19_200, 9_600] {
        let got = ask(
            opener,
            path,
            baud,
            probe.as_bytes(),
            timing.answer,
            &mut |g| device_id_reply(g).is_some(),
        )?;
        if let Some(id) = device_id_reply(&got) {
            return Ok(Some(Detection {
                device: Device::Mag,
                baud,
                how: format!("answered *99ID= with ID={id:02} at {baud} baud"),
            }));
        }
    }
    Ok(None)
}

/// The IMU400 probe: `R` at 38 400 baud, answered `H`; then `G` should give one valid packet.
pub fn probe_imu400(
    opener: &dyn PortOpener,
    path: &str,
    timing: DetectTiming,
) -> Result<Option<Detection>, String> {
    let baud = 38_400;
    let ping = ImuCommand::Ping;
    let Some(ack) = ping.ack() else {
        return Ok(None);
    };
    let got = ask(
        opener,
        path,
        baud,
        &[ping.byte()],
        timing.answer,
        &mut |g| g.contains(&ack),
    )?;
    if !got.contains(&ack) {
        return Ok(None);
    }
    let mut decoder = Imu400Decoder::new();
    let mut packets = 0;
    // A unit that acknowledges R but sends no packet is still an IMU400: the count says which.
    let _ = ask(
        opener,
        path,
        baud,
        &[ImuCommand::GetPacket.byte()],
        timing.answer,
        &mut |g| {
            packets = decoder.feed(g).filter(Result::is_ok).count();
            packets > 0
        },
    )?;
    let how = if packets > 0 {
        "answered R with H and G with a packet"
    } else {
        "answered R with H (no packet to G)"
    };
    Ok(Some(Detection {
        device: Device::Imu,
        baud,
        how: format!("{how} at {baud} baud"),
    }))
}

/// The Z-12 probe: `$PASHQ,RID` at 9600 then 19 200 baud, answered `$PASHR,RID`.
pub fn probe_z12(
    opener: &dyn PortOpener,
    path: &str,
    timing: DetectTiming,
) -> Result<Option<Detection>, String> {
    let probe = z12::command::query_rid();
    for baud in [9_600, 19_200] {
        let mut decoder = Z12Decoder::new();
        let mut rid = false;
        // Whether it answered is in `rid`; the bytes themselves are not needed.
        let _ = ask(
            opener,
            path,
            baud,
            probe.as_bytes(),
            timing.answer * 3,
            &mut |g| {
                decoder = Z12Decoder::new();
                rid = decoder.feed(g).any(|s| {
                    s.ok()
                        .and_then(|s| z12::command::Reply::from_sentence(&s))
                        .is_some_and(|r| matches!(r, z12::command::Reply::Rid(_)))
                });
                rid
            },
        )?;
        if rid {
            return Ok(Some(Detection {
                device: Device::Gps,
                baud,
                how: format!("answered $PASHQ,RID at {baud} baud"),
            }));
        }
    }
    Ok(None)
}

/// The outcome for one port.
#[derive(Clone, Debug)]
pub struct PortFinding {
    /// The path.
    pub path: String,
    /// What is on it.
    pub detection: Option<Detection>,
    /// What was tried, when nothing was found, or why the port could not be used.
    pub notes: Vec<String>,
}

/// Detects the devices on `paths`: all ports listened to in parallel, then each probe in turn
/// on the ports still unknown (in parallel across ports).
pub fn detect_all(
    opener: &dyn PortOpener,
    paths: &[String],
    timing: DetectTiming,
) -> Vec<PortFinding> {
    let mut findings: Vec<PortFinding> = paths
        .iter()
        .map(|p| PortFinding {
            path: p.clone(),
            detection: None,
            notes: Vec::new(),
        })
        .collect();
    let mut usable = vec![true; paths.len()];
    type Step = fn(&dyn PortOpener, &str, DetectTiming) -> Result<Option<Detection>, String>;
    let steps: [(Step, &str); 4] = [
        (
            listen_for_streams,
            "no known stream at 9600, 19200 or 38400 baud",
        ),
        (probe_hmr2300, "no answer to *99ID="),
        (probe_imu400, "no answer to R"),
        (probe_z12, "no answer to $PASHQ,RID"),
    ];
    for (step, miss) in steps {
        let todo: Vec<usize> = (0..paths.len())
            .filter(|&i| usable[i] && findings[i].detection.is_none())
            .collect();
        if todo.is_empty() {
            break;
        }
        let results: Vec<(usize, Result<Option<Detection>, String>)> = std::thread::scope(|s| {
            let handles: Vec<_> = todo
                .iter()
                .map(|&i| {
                    let path = paths[i].as_str();
                    (i, s.spawn(move || step(opener, path, timing)))
                })
                .collect();
            handles
                .into_iter()
                .map(|(i, h)| {
                    (
                        i,
                        h.join()
                            .unwrap_or_else(|_| Err("detection thread failed".into())),
                    )
                })
                .collect()
        });
        for (i, r) in results {
            match r {
                Ok(Some(d)) => findings[i].detection = Some(d),
                Ok(None) => findings[i].notes.push(miss.to_string()),
                Err(e) => {
                    findings[i].notes.push(e);
                    usable[i] = false;
                }
            }
        }
    }
    findings
}
