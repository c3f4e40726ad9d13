//! Emulated devices on pseudo-terminals: an HMR2300, an IMU400 and a Z-12 whose physics and
//! behaviour are the [`super::device`] models (the simulator's), paced at their baud rates.
//! `adsim emulate` and Python's `adsim.Emulator` run them; `adsim live` cannot tell them from
//! the real units. [`replay`] plays a recorded run's raw bytes back the same way.
//!
//! Power-up states as the manuals give them: the HMR2300 is polled and silent until `*ddC`
//! (or answers `*ddP` with one sample); the IMU400 is in voltage mode, polled, and sends one
//! packet per `G`; the Z-12 streams its NMEA sentences once a second from the start.
//!
//! Time: simulated time runs `speed` times faster than the wall clock, and so does the link
//! (a byte takes 10 bits / (baud × speed)). The GPS clock is the host's UTC at the start plus
//! the simulated time; the field is IGRF-14 at the host date, so `adsim live` (which takes the
//! reference at the host time) sees a consistent world.
//!
//! A device does not stop because nobody listens: what a full pty does not take is dropped
//! and counted ([`EmulatorEvent::Dropping`], [`EmulatorEvent::Dropped`]), never an error.
//!
//! Faults on the table, besides line noise ([`EmulatorOptions::garbage`]):
//! - **unplugged** ([`EmulatorOptions::unplug`]): the pty vanishes and comes back as another
//!   pty (another name) behind the same link symlink, the device in its power-up state;
//! - **power-cycled** ([`EmulatorOptions::power_cycle`]): the port stays, the device goes deaf
//!   and mute, then comes back in its power-up state with its start-up text (the HMR2300's
//!   `BAUD= 9600`; the IMU400 back in voltage mode, polled);
//! - **at another baud rate** ([`EmulatorOptions::device_baud`]): the device talks at its own
//!   rate; the emulator reads the rate the host set on the port (the pty's termios) and, where
//!   they differ, delivers what a UART at the host's rate reads of the device's bits (and the
//!   device reads the host's bits at its own rate): framing garbage, as on a real line
//!   ([`uart_resample`]).

use std::fmt;
use std::fs::File;
use std::io::{Read, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use adsim_core::geomag::{Geodetic, igrf};
use adsim_core::time::decimal_year_from_unix_ns;
use rand::{Rng, SeedableRng, rngs::StdRng};
use serialport::{SerialPort, TTYPort};

use super::device::hmr2300::Hmr2300Device;
use super::device::imu400::Imu400Device;
use super::device::z12::Z12Device;
use super::device::{DeviceError, DeviceModel, World};
use super::trajectory::Trajectory;
use super::{GPS_BAUD, IMU_BAUD, MAG_BAUD, Scenario, Truth};
use crate::run::{Device, RunError, RunMessage, RunReader};

/// A planned disconnect: the device's pty is closed at `at_s` (wall seconds after the start)
/// and re-created `for_s` later (behind the same link symlink).
#[derive(Copy, Clone, Debug, PartialEq)]
pub struct Unplug {
    /// Which device.
    pub device: Device,
    /// When (wall seconds after the start).
    pub at_s: f64,
    /// How long (wall seconds).
    pub for_s: f64,
    /// Whether the port comes back under another name (a USB adapter re-enumerating as
    /// ttyUSB1 while ttyUSB0 is still held open); else it takes the freed name again when the
    /// system gives it (ptys reuse the lowest free number). The link follows it either way.
    pub renamed: bool,
}

impl Unplug {
    /// `DEVICE:AT:FOR[:renamed]`, e.g. `imu:3:1.5` or `gps:2:2:renamed`.
    pub fn parse(s: &str) -> Result<Unplug, String> {
        let parts: Vec<&str> = s.split(':').collect();
        let (d, at, dur, renamed) = match parts.as_slice() {
            [d, at, dur] => (d, at, dur, false),
            [d, at, dur, r] if *r == "renamed" => (d, at, dur, true),
            _ => {
                return Err(format!(
                    "expected DEVICE:AT_S:FOR_S[:renamed] (e.g. imu:3:1.5), got `{s}`"
                ));
            }
        };
        let device = parse_device(d)?;
        let num = |v: &str| v.parse::<f64>().ok().filter(|x| x.is_finite() && *x >= 0.0);
        match (num(at), num(dur)) {
            (Some(at_s), Some(for_s)) => Ok(Unplug {
                device,
                at_s,
                for_s,
                renamed,
            }),
            _ => Err(format!(
                "`{s}`: AT_S and FOR_S must be non-negative numbers of seconds"
            )),
        }
    }
}

/// `mag`, `imu` or `gps`.
pub fn parse_device(s: &str) -> Result<Device, String> {
    Device::ALL
        .into_iter()
        .find(|d| d.name() == s)
        .ok_or_else(|| format!("unknown device `{s}`: expected mag, imu or gps"))
}

/// What to emulate.
#[derive(Clone, Debug)]
pub struct EmulatorOptions {
    /// The scenario.
    pub scenario: Scenario,
    /// Seed of the world and the noise.
    pub seed: u64,
    /// Simulated seconds per wall second (also speeds up the links).
    pub speed: f64,
    /// Length in simulated seconds (`None`: the scenario's).
    pub duration_s: Option<f64>,
    /// Which devices (mag, imu, gps).
    pub devices: [bool; 3],
    /// Directory for symlinks `mag`, `imu`, `gps` to the ptys.
    pub link_dir: Option<PathBuf>,
    /// Directory for `<dev>.out` (every byte written to the port) and `<dev>.in` (every byte
    /// received).
    pub record_dir: Option<PathBuf>,
    /// Planned disconnects.
    pub unplug: Vec<Unplug>,
    /// Planned power cycles (`at_s`: switched off, `for_s` later on again), the port staying.
    pub power_cycle: Vec<Unplug>,
    /// A device's own baud rate where it is not the usual one (mag, imu, gps): a host at
    /// another rate reads framing garbage. The HMR2300's `*99!BR=` does not change it.
    pub device_baud: [Option<u32>; 3],
    /// Garbage bytes inserted between frames, per frame (0..1): a burst of 1–11 random bytes
    /// after a frame, streamed or sent in reply (the IMU400's answer to a poll).
    pub garbage: f64,
    /// Line noise, per frame (0..1): a burst that overwrites 1–4 consecutive bytes of a frame,
    /// streamed or sent in reply, with random bytes (a frame the host must reject, or, past a
    /// weak checksum, a plausibility check).
    pub line_noise: f64,
    /// After a stop (signal or end of the scenario), keep the ports open, silent, reading
    /// what the host sends, for this long (wall seconds): the host can read everything sent.
    pub linger_s: f64,
}

impl EmulatorOptions {
    /// All three devices of `scenario`, seed 1, real time, no links, no recording.
    pub fn new(scenario: Scenario) -> EmulatorOptions {
        EmulatorOptions {
            scenario,
            seed: 1,
            speed: 1.0,
            duration_s: None,
            devices: [true; 3],
            link_dir: None,
            record_dir: None,
            unplug: Vec::new(),
            power_cycle: Vec::new(),
            device_baud: [None; 3],
            garbage: 0.0,
            line_noise: 0.0,
            linger_s: 0.0,
        }
    }
}

/// Why the emulator could not start or had to stop.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum EmulatorError {
    /// An option out of range.
    #[error("{name} must be {must}, got {value}")]
    InvalidOption {
        /// The option.
        name: &'static str,
        /// What it must be.
        must: &'static str,
        /// What it was.
        value: f64,
    },
    /// Creating a pseudo-terminal.
    #[error("creating a pseudo-terminal: {0}")]
    Pty(#[source] serialport::Error),
    /// A file or pty operation.
    #[error("{what}: {source}")]
    Io {
        /// What was being done, with the path.
        what: String,
        /// The cause.
        source: std::io::Error,
    },
    /// The world cannot be modelled (the field model refuses the host's date).
    #[error("emulated {}: {source}", .device.name())]
    Device {
        /// Which device.
        device: Device,
        /// The cause.
        source: DeviceError,
    },
    /// Reading the run to replay.
    #[error("reading {path}: {source}")]
    Run {
        /// The run file.
        path: String,
        /// The cause.
        source: RunError,
    },
    /// A run without raw device bytes.
    #[error("{path}: no raw device bytes (/mag/raw, /imu/raw, /gps/raw) to replay")]
    NothingToReplay {
        /// The run file.
        path: String,
    },
    /// A device thread ended by a panic (a bug).
    #[error("emulated {} stopped unexpectedly (a bug: please report it)", .device.name())]
    Panicked {
        /// Which device.
        device: Device,
    },
}

fn io_err(what: impl Into<String>) -> impl FnOnce(std::io::Error) -> EmulatorError {
    let what = what.into();
    move |source| EmulatorError::Io { what, source }
}

/// What the emulator reports while it runs.
#[derive(Clone, Debug, PartialEq)]
#[non_exhaustive]
pub enum EmulatorEvent {
    /// A device's port is ready at `path` (again, after an unplug), with its symlink.
    Port {
        /// Which device.
        device: Device,
        /// The pty the host opens.
        path: String,
        /// The symlink to it, if asked for.
        link: Option<PathBuf>,
    },
    /// Emulation started.
    Started {
        /// `emulating the table scenario (seed 3) for 168 s at 2x` or `replaying run.mcap at 60x`.
        what: String,
    },
    /// A device's port closed for a planned unplug.
    Unplugged {
        /// Which device.
        device: Device,
        /// For how long (wall seconds).
        for_s: f64,
    },
    /// A device switched off for a planned power cycle (its port stays).
    PoweredOff {
        /// Which device.
        device: Device,
        /// For how long (wall seconds).
        for_s: f64,
    },
    /// A device switched on again after a power cycle, in its power-up state.
    PoweredOn {
        /// Which device.
        device: Device,
    },
    /// Nobody reads a device's port: its output is being dropped.
    Dropping {
        /// Which device.
        device: Device,
        /// The pty.
        path: String,
    },
    /// At the end: bytes dropped because nobody read them.
    Dropped {
        /// Which device.
        device: Device,
        /// How many bytes.
        bytes: u64,
        /// Whether this was a replay.
        replay: bool,
    },
}

impl EmulatorEvent {
    /// Whether the event is a port announcement (`DEVICE PATH [LINK]`, for stdout) rather
    /// than a note (for stderr).
    pub fn is_port(&self) -> bool {
        matches!(self, EmulatorEvent::Port { .. })
    }
}

impl fmt::Display for EmulatorEvent {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            EmulatorEvent::Port { device, path, link } => match link {
                Some(l) => write!(f, "{} {path} {}", device.name(), l.display()),
                None => write!(f, "{} {path}", device.name()),
            },
            EmulatorEvent::Started { what } => write!(f, "{what}; Ctrl-C to stop"),
            EmulatorEvent::Unplugged { device, for_s } => {
                write!(f, "emulated {}: unplugged for {for_s} s", device.name())
            }
            EmulatorEvent::PoweredOff { device, for_s } => {
                write!(f, "emulated {}: switched off for {for_s} s", device.name())
            }
            EmulatorEvent::PoweredOn { device } => {
                write!(f, "emulated {}: switched on again", device.name())
            }
            EmulatorEvent::Dropping { device, path } => write!(
                f,
                "emulated {}: nobody reads {path}: dropping output, as a device on an unread line does",
                device.name()
            ),
            EmulatorEvent::Dropped {
                device,
                bytes,
                replay,
            } => write!(
                f,
                "{} {}: {bytes} bytes dropped because nobody read them",
                if *replay { "replayed" } else { "emulated" },
                device.name()
            ),
        }
    }
}

/// Where events go; called from the device threads.
pub type EventSink = Arc<dyn Fn(&EmulatorEvent) + Send + Sync>;

fn now_unix_ns() -> i64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| i64::try_from(d.as_nanos()).unwrap_or(i64::MAX))
}

/// The wall clock of an emulation.
struct Clock {
    start: Instant,
    speed: f64,
    duration_s: f64,
    stop: Arc<AtomicBool>,
}

impl Clock {
    fn sim_s(&self) -> f64 {
        self.start.elapsed().as_secs_f64() * self.speed
    }

    fn wall_at(&self, sim_s: f64) -> Instant {
        self.start + Duration::from_secs_f64((sim_s / self.speed).max(0.0))
    }

    fn ended(&self) -> bool {
        self.stop.load(Ordering::Relaxed) || self.sim_s() >= self.duration_s
    }

    fn byte_time(&self, baud: u32) -> Duration {
        Duration::from_secs_f64(10.0 / (f64::from(baud.max(1)) * self.speed))
    }
}

/// One device's pty: the master side the emulator writes, the slave it holds open (so that
/// bytes written before the host opens the path are kept), the recording files.
struct Link {
    device: Device,
    master: TTYPort,
    _slave: TTYPort,
    path: String,
    baud: u32,
    /// The device talks at `baud` whatever the host set: resample at the host's rate.
    mismatch: bool,
    line_free: Instant,
    out: Option<File>,
    inp: Option<File>,
    /// Bytes the host did not read in time (its buffer full), dropped as a real line drops them.
    dropped_bytes: u64,
    dropping: bool,
}

/// How long a write may wait for room in the pty before its bytes are dropped: a pty with a
/// reader never fills, so this only bounds the stall when nobody reads.
const WRITE_WAIT: Duration = Duration::from_millis(5);

/// Writes what the pty takes within [`WRITE_WAIT`]; returns how many bytes were written.
fn write_or_drop(master: &mut TTYPort, bytes: &[u8]) -> std::io::Result<usize> {
    master
        .set_timeout(WRITE_WAIT)
        .map_err(std::io::Error::from)?;
    let mut written = 0;
    while let Some(rest) = bytes.get(written..).filter(|r| !r.is_empty()) {
        match master.write(rest) {
            Ok(0) => break,
            Ok(n) => written += n,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::TimedOut | std::io::ErrorKind::WouldBlock
                ) =>
            {
                break;
            }
            Err(e) => return Err(e),
        }
    }
    Ok(written)
}

fn open_link(
    device: Device,
    baud: u32,
    link_dir: Option<&Path>,
    record_dir: Option<&Path>,
) -> Result<Link, EmulatorError> {
    open_link_on(None, device, baud, link_dir, record_dir)
}

/// As [`open_link`], on a pty pair already made (or a new one).
fn open_link_on(
    pair: Option<(TTYPort, TTYPort)>,
    device: Device,
    baud: u32,
    link_dir: Option<&Path>,
    record_dir: Option<&Path>,
) -> Result<Link, EmulatorError> {
    let (master, slave) = match pair {
        Some(p) => p,
        None => TTYPort::pair().map_err(EmulatorError::Pty)?,
    };
    let path = slave.name().ok_or_else(|| EmulatorError::Io {
        what: "the pseudo-terminal has no path".into(),
        source: std::io::Error::other("no name"),
    })?;
    let name = device.name();
    if let Some(dir) = link_dir {
        let link = dir.join(name);
        let tmp = dir.join(format!(".{name}.tmp"));
        // A stale temporary link from an earlier run; absent is the usual case.
        let _ = std::fs::remove_file(&tmp);
        std::os::unix::fs::symlink(&path, &tmp)
            .map_err(io_err(format!("creating {}", tmp.display())))?;
        std::fs::rename(&tmp, &link).map_err(io_err(format!("creating {}", link.display())))?;
    }
    let append = |ext: &str| -> Result<Option<File>, EmulatorError> {
        match record_dir {
            Some(dir) => {
                let p = dir.join(format!("{name}.{ext}"));
                let f = std::fs::OpenOptions::new()
                    .create(true)
                    .append(true)
                    .open(&p)
                    .map_err(io_err(format!("opening {}", p.display())))?;
                Ok(Some(f))
            }
            None => Ok(None),
        }
    };
    let out = append("out")?;
    let inp = append("in")?;
    Ok(Link {
        device,
        master,
        _slave: slave,
        path,
        baud,
        mismatch: false,
        line_free: Instant::now(),
        out,
        inp,
        dropped_bytes: 0,
        dropping: false,
    })
}

impl Link {
    fn port_event(&self, link_dir: Option<&Path>) -> EmulatorEvent {
        EmulatorEvent::Port {
            device: self.device,
            path: self.path.clone(),
            link: link_dir.map(|d| d.join(self.device.name())),
        }
    }

    /// Sends `bytes` as the line would: after what is already on the wire, one byte time per
    /// byte; returns when the last byte has "arrived".
    fn send(&mut self, clock: &Clock, bytes: &[u8], events: &EventSink) -> std::io::Result<()> {
        let per_byte = clock.byte_time(self.baud);
        let start = self.line_free.max(Instant::now());
        let done = start + per_byte * u32::try_from(bytes.len()).unwrap_or(u32::MAX);
        let now = Instant::now();
        if done > now {
            std::thread::sleep(done - now);
        }
        self.line_free = done;
        let resampled;
        let bytes = match self.host_baud() {
            Some(host) => {
                resampled = uart_resample(bytes, self.baud, host);
                resampled.as_slice()
            }
            None => bytes,
        };
        let written = write_or_drop(&mut self.master, bytes)?;
        self.note_dropped(bytes.len() - written, events);
        if let (Some(f), Some(sent)) = (self.out.as_mut(), bytes.get(..written)) {
            f.write_all(sent)?;
        }
        Ok(())
    }

    /// The rate the host set on the port, when the device talks at another one.
    fn host_baud(&self) -> Option<u32> {
        if !self.mismatch {
            return None;
        }
        // The master shares the host side's termios (Linux: a pty master's TCGETS reads the
        // slave's settings).
        self.master
            .baud_rate()
            .ok()
            .filter(|&b| b != self.baud && b > 0)
    }

    /// Counts bytes the host did not take, saying so once per episode.
    fn note_dropped(&mut self, lost: usize, events: &EventSink) {
        if lost == 0 {
            self.dropping = false;
            return;
        }
        self.dropped_bytes += lost as u64;
        if !self.dropping {
            self.dropping = true;
            events(&EmulatorEvent::Dropping {
                device: self.device,
                path: self.path.clone(),
            });
        }
    }

    /// Reads what the host sent, waiting at most until `until`.
    fn receive(&mut self, until: Instant, buf: &mut [u8]) -> std::io::Result<usize> {
        let wait = until
            .saturating_duration_since(Instant::now())
            .max(Duration::from_micros(200));
        self.master
            .set_timeout(wait.min(Duration::from_millis(100)))
            .map_err(std::io::Error::from)?;
        match self.master.read(buf) {
            Ok(n) => {
                if let (Some(f), Some(b)) = (self.inp.as_mut(), buf.get(..n)) {
                    f.write_all(b)?;
                }
                // What the device's UART makes of the host's bits at its own rate.
                if let Some(host) = self.host_baud() {
                    let heard = uart_resample(buf.get(..n).unwrap_or_default(), host, self.baud);
                    let m = heard.len().min(buf.len());
                    buf[..m].copy_from_slice(&heard[..m]);
                    return Ok(m);
                }
                Ok(n)
            }
            Err(e) if e.kind() == std::io::ErrorKind::TimedOut => Ok(0),
            Err(e) => Err(e),
        }
    }
}

/// What a UART at `rx_baud` reads of `bytes` sent back to back at `tx_baud` (8N1, the line idle
/// before and after): it waits for a falling edge (a start bit), samples the 8 data bits and the
/// stop bit at the middle of its own bit times, then waits for the next falling edge. A framing
/// error (the stop bit read low) still delivers the byte sampled, as Linux does in raw mode
/// (no `INPCK`); a break reads as 0x00. At the same rate this is the identity.
pub fn uart_resample(bytes: &[u8], tx_baud: u32, rx_baud: u32) -> Vec<u8> {
    if tx_baud == rx_baud || tx_baud == 0 || rx_baud == 0 {
        return bytes.to_vec();
    }
    // The line, one level per transmitted bit: start 0, data LSB first, stop 1.
    let level = |bit: usize| -> bool {
        let (byte, k) = (bit / 10, bit % 10);
        match bytes.get(byte) {
            None => true,
            Some(&b) => match k {
                0 => false,
                9 => true,
                _ => b >> (k - 1) & 1 == 1,
            },
        }
    };
    let total_bits = bytes.len() * 10;
    // Bit times as fractions: t in transmitted bits; one received bit is tx/rx of them.
    let ratio = f64::from(tx_baud) / f64::from(rx_baud);
    let at = |t: f64| level(t.max(0.0) as usize);
    let mut out = Vec::new();
    let mut from = 0usize; // the first transmitted bit the next start bit may begin at
    while from < total_bits {
        // The next falling edge: a 0 bit after a 1 (the line is idle before bit 0).
        let Some(edge) = (from..total_bits).find(|&j| !level(j) && (j == 0 || level(j - 1))) else {
            break;
        };
        let t0 = edge as f64;
        let mut byte = 0u8;
        for k in 0..8 {
            if at(t0 + (k as f64 + 1.5) * ratio) {
                byte |= 1 << k;
            }
        }
        out.push(byte);
        // After the stop bit's sample the receiver looks for the next start bit.
        let stop_sample = t0 + 9.5 * ratio;
        from = (stop_sample.floor() as usize + 1).max(edge + 1);
    }
    out
}

fn baud_of(device: Device) -> u32 {
    match device {
        Device::Mag => MAG_BAUD,
        Device::Imu => IMU_BAUD,
        Device::Gps => GPS_BAUD,
    }
}

/// Running emulated devices. Dropping it does not stop them: call [`Emulator::stop`] and
/// [`Emulator::wait`].
pub struct Emulator {
    ports: Arc<Mutex<[Option<String>; 3]>>,
    stop: Arc<AtomicBool>,
    threads: Vec<(Device, JoinHandle<Result<(), EmulatorError>>)>,
}

impl fmt::Debug for Emulator {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Emulator")
            .field("ports", &self.ports())
            .finish_non_exhaustive()
    }
}

impl Emulator {
    /// Creates the ports (announced through `events` before this returns) and starts one
    /// thread per device. The devices run until `stop` is set or the scenario ends.
    pub fn start(
        options: &EmulatorOptions,
        stop: Arc<AtomicBool>,
        events: EventSink,
    ) -> Result<Emulator, EmulatorError> {
        if !(options.speed.is_finite() && options.speed > 0.0) {
            return Err(EmulatorError::InvalidOption {
                name: "speed",
                must: "a positive number",
                value: options.speed,
            });
        }
        for (name, value) in [
            ("garbage", options.garbage),
            ("line_noise", options.line_noise),
        ] {
            if !(0.0..=1.0).contains(&value) {
                return Err(EmulatorError::InvalidOption {
                    name,
                    must: "a fraction in [0, 1]",
                    value,
                });
            }
        }
        if !(options.linger_s.is_finite() && options.linger_s >= 0.0) {
            return Err(EmulatorError::InvalidOption {
                name: "linger",
                must: "a non-negative number of seconds",
                value: options.linger_s,
            });
        }
        if let Some(&b) = options
            .device_baud
            .iter()
            .flatten()
            .find(|&&b| !(300..=1_000_000).contains(&b))
        {
            return Err(EmulatorError::InvalidOption {
                name: "baud",
                must: "a baud rate from 300 to 1000000",
                value: f64::from(b),
            });
        }
        let trajectory = Trajectory::for_scenario(options.scenario, options.seed);
        let duration_s = options
            .duration_s
            .unwrap_or_else(|| trajectory.natural_duration_s());
        if !(duration_s.is_finite() && duration_s > 0.0) {
            return Err(EmulatorError::InvalidOption {
                name: "duration",
                must: "a positive number of seconds",
                value: duration_s,
            });
        }
        for dir in [&options.link_dir, &options.record_dir]
            .into_iter()
            .flatten()
        {
            std::fs::create_dir_all(dir).map_err(io_err(format!("creating {}", dir.display())))?;
        }
        let start_unix_ns = now_unix_ns();
        let world = World {
            truth: Truth::seeded(options.seed),
            start_unix_ns,
            decimal_year: decimal_year_from_unix_ns(start_unix_ns),
            duration_s,
            trajectory,
        };
        // The field model must cover the host's date: say so now, not from a device thread.
        let [lat_deg, lon_deg, height_m] = world.trajectory.origin();
        if options.devices[Device::Mag.index()]
            && let Err(e) = igrf(
                &Geodetic {
                    lat_deg,
                    lon_deg,
                    height_m,
                },
                world.decimal_year,
            )
        {
            return Err(EmulatorError::Device {
                device: Device::Mag,
                source: DeviceError::Reference(e),
            });
        }
        let world = Arc::new(world);
        let clock = Arc::new(Clock {
            start: Instant::now(),
            speed: options.speed,
            duration_s,
            stop: Arc::clone(&stop),
        });
        let ports = Arc::new(Mutex::new([None, None, None]));
        let mut started = Vec::new();
        for device in Device::ALL {
            if !options
                .devices
                .get(device.index())
                .copied()
                .unwrap_or(false)
            {
                continue;
            }
            let model: Box<dyn DeviceModel> = match device {
                Device::Mag => Box::new(
                    Hmr2300Device::new(&world, options.seed)
                        .map_err(|source| EmulatorError::Device { device, source })?,
                ),
                Device::Imu => Box::new(
                    Imu400Device::new(&world, options.seed)
                        .map_err(|source| EmulatorError::Device { device, source })?
                        .with_time_scale(options.speed),
                ),
                Device::Gps => Box::new(Z12Device::new(
                    &world,
                    options.seed,
                    options.scenario.bad_pdop_windows(),
                )),
            };
            let own_baud = options.device_baud.get(device.index()).copied().flatten();
            let mut link = open_link(
                device,
                own_baud.unwrap_or(baud_of(device)),
                options.link_dir.as_deref(),
                options.record_dir.as_deref(),
            )?;
            link.mismatch = own_baud.is_some();
            set_port(&ports, device, Some(link.path.clone()));
            events(&link.port_event(options.link_dir.as_deref()));
            started.push((link, model));
        }
        events(&EmulatorEvent::Started {
            what: format!(
                "emulating the {} scenario (seed {}) for {duration_s:.0} s at {}x",
                options.scenario.name(),
                options.seed,
                options.speed
            ),
        });
        let mut threads = Vec::new();
        for (link, model) in started {
            let device = link.device;
            let (world, clock, ports, events) = (
                Arc::clone(&world),
                Arc::clone(&clock),
                Arc::clone(&ports),
                Arc::clone(&events),
            );
            let options = options.clone();
            let t = std::thread::Builder::new()
                .name(format!("emulated {}", device.name()))
                .spawn(move || {
                    let r = device_loop(&world, &clock, &options, link, model, &ports, &events);
                    set_port(&ports, device, None);
                    r
                })
                .map_err(io_err("starting a device thread"))?;
            threads.push((device, t));
        }
        Ok(Emulator {
            ports,
            stop,
            threads,
        })
    }

    /// The pty of each running device (`None` while unplugged or after it stopped), in the
    /// order mag, imu, gps.
    pub fn ports(&self) -> [Option<String>; 3] {
        self.ports
            .lock()
            .map(|p| p.clone())
            .unwrap_or_else(|e| e.into_inner().clone())
    }

    /// Asks the devices to stop (they linger first if asked to).
    pub fn stop(&self) {
        self.stop.store(true, Ordering::Relaxed);
    }

    /// Whether every device thread has ended.
    pub fn is_finished(&self) -> bool {
        self.threads.iter().all(|(_, t)| t.is_finished())
    }

    /// Waits for the devices to end; the first error of any.
    pub fn wait(self) -> Result<(), EmulatorError> {
        let mut first_error = None;
        for (device, t) in self.threads {
            let r = t.join().unwrap_or(Err(EmulatorError::Panicked { device }));
            if let Err(e) = r {
                first_error.get_or_insert(e);
            }
        }
        first_error.map_or(Ok(()), Err)
    }
}

fn set_port(ports: &Mutex<[Option<String>; 3]>, device: Device, path: Option<String>) {
    let mut p = ports.lock().unwrap_or_else(|e| e.into_inner());
    if let Some(slot) = p.get_mut(device.index()) {
        *slot = path;
    }
}

/// The line's noise on what a device sends (frames, or a reply): per frame (an NMEA sentence
/// of a Z-12 burst, an HMR2300 line, an IMU400 packet), a burst overwriting a few of its bytes
/// ([`EmulatorOptions::line_noise`]), then garbage after it ([`EmulatorOptions::garbage`]).
fn noise(out: &mut Vec<u8>, options: &EmulatorOptions, rng: &mut StdRng) {
    if options.line_noise <= 0.0 && options.garbage <= 0.0 {
        return;
    }
    // Sentences end with LF; other frames come one at a time.
    let mut frames: Vec<Vec<u8>> = out
        .split_inclusive(|&b| b == b'\n')
        .map(<[u8]>::to_vec)
        .collect();
    if frames.is_empty() {
        frames.push(Vec::new());
    }
    out.clear();
    for mut frame in frames {
        if options.line_noise > 0.0
            && !frame.is_empty()
            && rng.random_bool(options.line_noise.min(1.0))
        {
            let len = rng.random_range(1..=4usize).min(frame.len());
            let at = rng.random_range(0..=frame.len() - len);
            for b in frame.iter_mut().skip(at).take(len) {
                *b = rng.random();
            }
        }
        out.extend_from_slice(&frame);
        if options.garbage > 0.0 && rng.random_bool(options.garbage.min(1.0)) {
            let n = rng.random_range(1..12);
            out.extend((0..n).map(|_| rng.random::<u8>()));
        }
    }
}

fn device_loop(
    world: &World,
    clock: &Clock,
    options: &EmulatorOptions,
    mut link: Link,
    mut model: Box<dyn DeviceModel>,
    ports: &Mutex<[Option<String>; 3]>,
    events: &EventSink,
) -> Result<(), EmulatorError> {
    let device = link.device;
    let model_err = |source| EmulatorError::Device { device, source };
    model.power_up();
    let mut unplugs: Vec<Unplug> = options
        .unplug
        .iter()
        .copied()
        .filter(|u| u.device == device)
        .collect();
    unplugs.sort_by(|a, b| a.at_s.total_cmp(&b.at_s));
    let mut unplugs = unplugs.into_iter().peekable();
    let mut cycles: Vec<Unplug> = options
        .power_cycle
        .iter()
        .copied()
        .filter(|u| u.device == device)
        .collect();
    cycles.sort_by(|a, b| a.at_s.total_cmp(&b.at_s));
    let mut cycles = cycles.into_iter().peekable();
    let mut buf = [0u8; 512];
    let mut out = Vec::new();
    let mut garbage_rng = StdRng::seed_from_u64(options.seed ^ 0x6761_7262);
    while !clock.ended() {
        if let Some(u) = unplugs.peek().copied()
            && clock.start.elapsed().as_secs_f64() >= u.at_s
        {
            unplugs.next();
            events(&EmulatorEvent::Unplugged {
                device,
                for_s: u.for_s,
            });
            let (baud, mismatch) = (link.baud, link.mismatch);
            let dropped = link.dropped_bytes;
            // Renamed: the new port exists before the old one is gone, so it gets another
            // name; it is linked (announced) only when it comes back.
            let mut next = if u.renamed {
                Some(TTYPort::pair().map_err(EmulatorError::Pty)?)
            } else {
                None
            };
            // Gone, and its link with it (as udev removes a by-id link): a logger reopening
            // the link meanwhile must not reach whatever pty takes the freed number.
            unlink(options.link_dir.as_deref(), &link);
            drop(link);
            set_port(ports, device, None);
            std::thread::sleep(Duration::from_secs_f64(u.for_s));
            link = open_link_on(
                next.take(),
                device,
                baud,
                options.link_dir.as_deref(),
                options.record_dir.as_deref(),
            )?;
            link.dropped_bytes = dropped;
            link.mismatch = mismatch;
            set_port(ports, device, Some(link.path.clone()));
            events(&link.port_event(options.link_dir.as_deref()));
            model.power_up();
            continue;
        }
        if let Some(c) = cycles.peek().copied()
            && clock.start.elapsed().as_secs_f64() >= c.at_s
        {
            cycles.next();
            events(&EmulatorEvent::PoweredOff {
                device,
                for_s: c.for_s,
            });
            // Off: deaf and mute; what the host sends meanwhile is lost.
            let on_at = Instant::now() + Duration::from_secs_f64(c.for_s);
            while Instant::now() < on_at && !clock.ended() {
                link.receive(on_at, &mut buf)
                    .map_err(io_err(format!("reading {}", link.path)))?;
            }
            model.power_up();
            events(&EmulatorEvent::PoweredOn { device });
            out.clear();
            model.start_up_text(&mut out);
            if !out.is_empty() {
                link.send(clock, &out, events)
                    .map_err(io_err(format!("writing {}", link.path)))?;
            }
            continue;
        }
        let next_wall = match model.next_output_s() {
            Some(s) => clock.wall_at(s),
            None => Instant::now() + Duration::from_millis(50),
        };
        if Instant::now() < next_wall {
            let n = link
                .receive(next_wall, &mut buf)
                .map_err(io_err(format!("reading {}", link.path)))?;
            if n > 0 {
                out.clear();
                model
                    .receive(
                        world,
                        clock.sim_s(),
                        buf.get(..n).unwrap_or_default(),
                        &mut out,
                    )
                    .map_err(model_err)?;
                if !out.is_empty() {
                    noise(&mut out, options, &mut garbage_rng);
                    link.send(clock, &out, events)
                        .map_err(io_err(format!("writing {}", link.path)))?;
                }
            }
            continue;
        }
        if clock.ended() {
            break;
        }
        out.clear();
        model.output(world, &mut out).map_err(model_err)?;
        noise(&mut out, options, &mut garbage_rng);
        if !out.is_empty() {
            link.send(clock, &out, events)
                .map_err(io_err(format!("writing {}", link.path)))?;
        }
    }
    let linger_end = Instant::now() + Duration::from_secs_f64(options.linger_s.max(0.0));
    while Instant::now() < linger_end {
        if link.receive(linger_end, &mut buf).is_err() {
            break;
        }
    }
    if link.dropped_bytes > 0 {
        events(&EmulatorEvent::Dropped {
            device,
            bytes: link.dropped_bytes,
            replay: false,
        });
    }
    // The pty goes with this thread; its link must not outlive it and lead to another
    // process's pty under the same number.
    unlink(options.link_dir.as_deref(), &link);
    Ok(())
}

/// Removes the device's link if it still points to this pty.
fn unlink(link_dir: Option<&Path>, link: &Link) {
    let Some(dir) = link_dir else {
        return;
    };
    let path = dir.join(link.device.name());
    if std::fs::read_link(&path).is_ok_and(|t| t == Path::new(&link.path)) {
        // Already gone is fine: nothing else is to be done about a link we cannot remove.
        let _ = std::fs::remove_file(&path);
    }
}

/// Plays a recorded run's raw bytes back through ptys, with the original timing divided by
/// `speed`; what the host sends is read and dropped (so its writes never block). Returns the
/// bytes written.
pub fn replay(
    path: &Path,
    speed: f64,
    link_dir: Option<&Path>,
    linger_s: f64,
    stop: Arc<AtomicBool>,
    events: EventSink,
) -> Result<u64, EmulatorError> {
    if !(speed.is_finite() && speed > 0.0) {
        return Err(EmulatorError::InvalidOption {
            name: "speed",
            must: "a positive number",
            value: speed,
        });
    }
    if !(linger_s.is_finite() && linger_s >= 0.0) {
        return Err(EmulatorError::InvalidOption {
            name: "linger",
            must: "a non-negative number of seconds",
            value: linger_s,
        });
    }
    let run_err = |source| EmulatorError::Run {
        path: path.display().to_string(),
        source,
    };
    // First pass: which devices, and the first time.
    let mut present = [false; 3];
    let mut first_ns = None;
    for m in RunReader::open(path).map_err(run_err)? {
        if let Ok(RunMessage::Raw {
            device,
            log_time_ns,
            ..
        }) = m
        {
            present[device.index()] = true;
            first_ns.get_or_insert(log_time_ns);
        }
    }
    let Some(first_ns) = first_ns else {
        return Err(EmulatorError::NothingToReplay {
            path: path.display().to_string(),
        });
    };
    if let Some(dir) = link_dir {
        std::fs::create_dir_all(dir).map_err(io_err(format!("creating {}", dir.display())))?;
    }
    let mut links: [Option<Link>; 3] = [None, None, None];
    for device in Device::ALL {
        if present[device.index()] {
            let link = open_link(device, 0, link_dir, None)?;
            events(&link.port_event(link_dir));
            links[device.index()] = Some(link);
        }
    }
    events(&EmulatorEvent::Started {
        what: format!("replaying {} at {speed}x", path.display()),
    });
    let start = Instant::now();
    let mut buf = [0u8; 512];
    let mut written = 0u64;
    for m in RunReader::open(path).map_err(run_err)? {
        if stop.load(Ordering::Relaxed) {
            break;
        }
        // Only the raw device bytes are played; decoded channels and bad messages are not.
        let Ok(RunMessage::Raw {
            device,
            log_time_ns,
            bytes,
        }) = m
        else {
            continue;
        };
        let due = start
            + Duration::from_secs_f64(((log_time_ns - first_ns) as f64 / 1e9 / speed).max(0.0));
        // Drain what the host sends while waiting.
        while Instant::now() < due {
            let mut idle = true;
            for l in links.iter_mut().flatten() {
                l.master
                    .set_timeout(Duration::from_millis(1))
                    .map_err(|e| EmulatorError::Io {
                        what: format!("reading {}", l.path),
                        source: e.into(),
                    })?;
                if let Ok(n) = l.master.read(&mut buf)
                    && n > 0
                {
                    idle = false;
                }
            }
            if idle {
                std::thread::sleep(
                    due.saturating_duration_since(Instant::now())
                        .min(Duration::from_millis(5)),
                );
            }
        }
        if let Some(l) = links.get_mut(device.index()).and_then(Option::as_mut) {
            let n = write_or_drop(&mut l.master, &bytes)
                .map_err(io_err(format!("writing {}", l.path)))?;
            l.note_dropped(bytes.len() - n, &events);
            written += n as u64;
        }
    }
    // Keep the ports open (reading what the host sends) so the host can read the last bytes.
    let linger_end = Instant::now() + Duration::from_secs_f64(linger_s);
    while Instant::now() < linger_end && !stop.load(Ordering::Relaxed) {
        for l in links.iter_mut().flatten() {
            l.master
                .set_timeout(Duration::from_millis(20))
                .map_err(|e| EmulatorError::Io {
                    what: format!("reading {}", l.path),
                    source: e.into(),
                })?;
            // What the host sends during the linger is not played back: read and dropped.
            let _ = l.master.read(&mut buf);
        }
    }
    for l in links.iter().flatten() {
        if l.dropped_bytes > 0 {
            events(&EmulatorEvent::Dropped {
                device: l.device,
                bytes: l.dropped_bytes,
                replay: true,
            });
        }
    }
    Ok(written)
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::expect_used)]
    use super::*;

    #[test]
    fn unplug_specs_parse() {
        assert_eq!(
            Unplug::parse("imu:3:1.5").unwrap(),
            Unplug {
                device: Device::Imu,
                at_s: 3.0,
                for_s: 1.5,
                renamed: false,
            }
        );
        assert!(Unplug::parse("gps:2:2:renamed").unwrap().renamed);
        assert!(Unplug::parse("gps:2:2:x").is_err());
        assert!(Unplug::parse("imu:3").is_err());
        assert!(Unplug::parse("gyro:3:1").is_err());
        assert!(Unplug::parse("mag:-1:1").is_err());
    }

    #[test]
    fn a_uart_at_the_right_rate_reads_what_was_sent_and_at_another_rate_garbage() {
        let line = b"$GPGGA,123519,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,*47\r\n";
        assert_eq!(uart_resample(line, 9600, 9600), line.to_vec());
        // At twice, half or a quarter the rate: bytes, never the text.
        for (tx, rx) in [
            (19_200, 9600),
            (9600, 19_200),
            (38_400, 9600),
            (9600, 38_400),
        ] {
            let got = uart_resample(line, tx, rx);
            assert!(!got.is_empty(), "{tx} -> {rx}: nothing read");
            assert!(
                got.windows(6).all(|w| w != b"$GPGGA"),
                "{tx} -> {rx}: the text came through: {got:?}"
            );
        }
        // A slower receiver reads fewer bytes than were sent, a faster one about as many.
        assert!(uart_resample(line, 19_200, 9600).len() < line.len());
        // A rate close enough (2 %) is within a UART's tolerance: read as sent.
        assert_eq!(uart_resample(line, 9600, 9800), line.to_vec());
        assert!(uart_resample(&[], 9600, 19_200).is_empty());
    }

    #[test]
    fn events_read_as_the_cli_printed_them() {
        let e = EmulatorEvent::Dropped {
            device: Device::Gps,
            bytes: 12,
            replay: false,
        };
        assert_eq!(
            e.to_string(),
            "emulated gps: 12 bytes dropped because nobody read them"
        );
        let p = EmulatorEvent::Port {
            device: Device::Mag,
            path: "/dev/pts/3".into(),
            link: Some(PathBuf::from("/tmp/ports/mag")),
        };
        assert_eq!(p.to_string(), "mag /dev/pts/3 /tmp/ports/mag");
        assert!(p.is_port() && !e.is_port());
    }
}
