//! Serial ports: opening by path, one reader thread per port, reopening after a failure.
//!
//! A [`PortWorker`] owns one port. Its thread reads whatever has arrived and sends it, stamped
//! with the host time of the read, as [`PortEvent::Data`] on a channel shared by all ports; it
//! writes what the owner asks ([`PortCommand`]), runs a device's set-up sequence after every
//! open, and sends a periodic poll (the IMU400's `G`). A read error or end of file closes the
//! port and the worker tries to open the path again every [`PortOptions::reopen_interval`], so a
//! USB adapter pulled and plugged back in (or a pseudo-terminal re-created behind a symlink) comes
//! back by itself. Nothing a device sent while the port is open is dropped by the worker: every
//! read goes on the channel. What the operating system (or a USB adapter's FIFO) buffered before the
//! open is stale — it was received while nobody listened, and stamping it with the time of the read
//! would date old samples as new — so it is read, counted and discarded during a short window after
//! each open ([`PortOptions::discard_after_open`], reported as [`PortEvent::Discarded`]), before the
//! set-up starts.
//!
//! **Design decision:** ports are opened through a [`PortOpener`] trait object, so the same
//! worker runs on real UARTs, USB adapters and pseudo-terminals, and tests inject their own.
//! A read timeout is "no data", never an error (`serialport` reports it as `TimedOut`).
//!
//! Not enumerated: `serialport::available_ports()` never lists ptys and can panic without
//! `/sys/class/tty`, so every path is taken as given.

use std::fmt;
use std::io::{self, Read, Write};
use std::sync::atomic::{AtomicI64, Ordering};
use std::sync::mpsc::{Receiver, Sender, TryRecvError, channel};
use std::thread::JoinHandle;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

pub use serialport::SerialPort;

/// Host time now, ns since the Unix epoch (UTC), as the run's clock: the wall clock read at the
/// anchor ([`anchor_run_clock`]; the first call in the process anchors it too) plus the
/// monotonic time elapsed since.
///
/// Why not the wall clock at every call: NTP or a user may step it during a run, and stamps
/// that jump back or forth would break every rate, gap and alignment computed from them. A
/// step is detected by [`take_clock_step`] and logged instead; the stamps stay monotonic.
pub fn now_unix_ns() -> i64 {
    let elapsed = monotonic_ns();
    let mut offset = RUN_CLOCK_OFFSET_NS.load(Ordering::Relaxed);
    if offset == UNANCHORED {
        let first = wall_clock_unix_ns().saturating_sub(elapsed);
        offset = match RUN_CLOCK_OFFSET_NS.compare_exchange(
            UNANCHORED,
            first,
            Ordering::Relaxed,
            Ordering::Relaxed,
        ) {
            Ok(_) => first,
            Err(already) => already,
        };
    }
    elapsed.saturating_add(offset)
}

/// Re-reads the wall clock into the run's clock ([`now_unix_ns`]) and forgets the steps
/// reported so far. A live session calls it as it starts, so a session started after NTP set
/// the clock (a board without a real-time clock; a long-lived Python process) stamps with the
/// corrected time. Within a session the clock never jumps.
pub fn anchor_run_clock() {
    let offset = wall_clock_unix_ns().saturating_sub(monotonic_ns());
    RUN_CLOCK_OFFSET_NS.store(offset, Ordering::Relaxed);
    REPORTED_STEP_NS.store(0, Ordering::Relaxed);
}

/// The wall clock, ns since the Unix epoch, as the OS says now (0 before 1970).
pub fn wall_clock_unix_ns() -> i64 {
    match SystemTime::now().duration_since(UNIX_EPOCH) {
        Ok(d) => i64::try_from(d.as_nanos()).unwrap_or(i64::MAX),
        Err(_) => 0,
    }
}

/// A wall-clock step smaller than this is drift or scheduling noise, not a step.
pub const CLOCK_STEP_THRESHOLD_NS: i64 = 1_000_000_000;

/// Run clock = monotonic ns since the process's first reading + this offset.
static RUN_CLOCK_OFFSET_NS: AtomicI64 = AtomicI64::new(UNANCHORED);
const UNANCHORED: i64 = i64::MIN;
/// The wall clock's offset from the run's clock when a step was last reported.
static REPORTED_STEP_NS: AtomicI64 = AtomicI64::new(0);

fn monotonic_ns() -> i64 {
    static BASE: std::sync::OnceLock<Instant> = std::sync::OnceLock::new();
    i64::try_from(BASE.get_or_init(Instant::now).elapsed().as_nanos()).unwrap_or(i64::MAX)
}

/// How far the wall clock has moved against the run's clock ([`now_unix_ns`]) since the
/// anchor or the last step reported, if by more than [`CLOCK_STEP_THRESHOLD_NS`]: `Some(+x)`
/// when it stepped forwards by x ns, `Some(-x)` backwards. Call it now and then (the live
/// session does, once a second) and log what it returns; each step is reported once.
pub fn take_clock_step() -> Option<i64> {
    let offset = wall_clock_unix_ns().saturating_sub(now_unix_ns());
    let step = offset.saturating_sub(REPORTED_STEP_NS.load(Ordering::Relaxed));
    if step.saturating_abs() > CLOCK_STEP_THRESHOLD_NS {
        REPORTED_STEP_NS.store(offset, Ordering::Relaxed);
        Some(step)
    } else {
        None
    }
}

/// Opens a port by path at a baud rate.
pub trait PortOpener: Send + Sync {
    /// Opens `path` at `baud`, with `timeout` as the read timeout.
    fn open(&self, path: &str, baud: u32, timeout: Duration) -> io::Result<Box<dyn SerialPort>>;
}

/// Opens real ports (and ptys) through `serialport`: 8N1, no flow control, exclusive.
#[derive(Copy, Clone, Debug, Default)]
pub struct SystemOpener;

impl PortOpener for SystemOpener {
    fn open(&self, path: &str, baud: u32, timeout: Duration) -> io::Result<Box<dyn SerialPort>> {
        serialport::new(path, baud)
            .timeout(timeout)
            .data_bits(serialport::DataBits::Eight)
            .parity(serialport::Parity::None)
            .stop_bits(serialport::StopBits::One)
            .flow_control(serialport::FlowControl::None)
            .open()
            .map_err(io::Error::from)
    }
}

/// How a worker runs its port.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct PortOptions {
    /// Baud rate (default 9600).
    pub baud: u32,
    /// Longest wait in one read (default 20 ms): bounds the latency of writes and polls.
    pub read_timeout: Duration,
    /// Wait between attempts to open the path again (default 500 ms).
    pub reopen_interval: Duration,
    /// Steps run after every (re)open, one at a time (default none): a device that lost power
    /// comes back in its power-up state and needs its set-up again.
    pub setup: Vec<SetupStep>,
    /// Wait after each set-up item (default 50 ms: the HMR2300 answers in ~2 ms, and its
    /// datasheet asks for up to 20 ms between commands).
    pub setup_gap: Duration,
    /// A poll sent periodically once the set-up is done: bytes and period (default none).
    pub poll: Option<(Vec<u8>, Duration)>,
    /// Read buffer size (default 4096 bytes).
    pub buffer_bytes: usize,
    /// After each open, read and discard for this long before the set-up (default 50 ms): the
    /// backlog the OS kept while the port was closed (a pty, or a previous logger's leftovers),
    /// and what a USB adapter's FIFO held, which arrives within its latency timer (16 ms).
    pub discard_after_open: Duration,
}

impl Default for PortOptions {
    fn default() -> Self {
        PortOptions {
            baud: 9600,
            read_timeout: Duration::from_millis(20),
            reopen_interval: Duration::from_millis(500),
            setup: Vec::new(),
            setup_gap: Duration::from_millis(50),
            poll: None,
            buffer_bytes: 4096,
            discard_after_open: Duration::from_millis(50),
        }
    }
}

/// One step of a set-up sequence.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum SetupStep {
    /// Write these bytes.
    Send(Vec<u8>),
    /// Switch the port to this baud rate (after telling the device to switch).
    SetBaud(u32),
}

/// What the owner asks a worker to do.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum PortCommand {
    /// Write these bytes (reported back as [`PortEvent::Sent`]).
    Send(Vec<u8>),
    /// Change the baud rate of the open port (and of later reopens).
    SetBaud(u32),
    /// Start (or replace) the periodic poll.
    StartPoll(Vec<u8>, Duration),
    /// Stop the periodic poll.
    StopPoll,
    /// Run the set-up sequence again, as after an open (the poll pauses until it is done): a
    /// device that was switched off and on again is back in its power-up state. Ignored while
    /// the port is closed (the next open runs it anyway).
    Setup,
    /// Use another path (and these options) from now on: the device was found again under
    /// another name (a USB adapter re-enumerated as ttyUSB1 with no link to follow). A port
    /// still open is closed; the new path is opened at once and set up as after any open
    /// ([`PortEvent::Opened`] with `reopen`, since the device was there before).
    Retarget(String, Box<PortOptions>),
    /// Close the port and end the thread (after a last read of what is pending).
    Close,
}

/// What a worker reports. `port` is the index given at [`PortWorker::spawn`].
#[derive(Debug)]
pub enum PortEvent {
    /// The port was opened (`reopen`: not the first time).
    Opened {
        /// Port index.
        port: usize,
        /// Host time, ns.
        t_ns: i64,
        /// True after a failure.
        reopen: bool,
    },
    /// Opening failed; reported once per outage, not at every attempt.
    OpenFailed {
        /// Port index.
        port: usize,
        /// Host time, ns.
        t_ns: i64,
        /// Why.
        error: String,
    },
    /// Bytes read, stamped with the host time right after the read returned.
    Data {
        /// Port index.
        port: usize,
        /// Host receive time of the read's last byte, ns.
        t_ns: i64,
        /// The bytes.
        bytes: Vec<u8>,
    },
    /// Bytes written to the device.
    Sent {
        /// Port index.
        port: usize,
        /// Host time of the write, ns.
        t_ns: i64,
        /// The bytes.
        bytes: Vec<u8>,
    },
    /// The port failed (read or write error, end of file) and was closed; reopening follows.
    Disconnected {
        /// Port index.
        port: usize,
        /// Host time, ns.
        t_ns: i64,
        /// Why.
        error: String,
    },
    /// Bytes buffered before the open were read and discarded (stale: not recorded).
    Discarded {
        /// Port index.
        port: usize,
        /// Host time, ns.
        t_ns: i64,
        /// How many bytes.
        bytes: u64,
    },
    /// The port could not be switched to a baud rate (a set-up step or a command); the port is
    /// closed and reopened at that rate, as after a failure.
    BaudFailed {
        /// Port index.
        port: usize,
        /// Host time, ns.
        t_ns: i64,
        /// The rate asked for.
        baud: u32,
        /// Why.
        error: String,
    },
    /// The set-up sequence was sent after an open.
    SetupDone {
        /// Port index.
        port: usize,
        /// Host time, ns.
        t_ns: i64,
    },
    /// The worker ended (after [`PortCommand::Close`] or when its owner went away).
    Closed {
        /// Port index.
        port: usize,
    },
}

impl PortEvent {
    /// The port index.
    pub fn port(&self) -> usize {
        match self {
            PortEvent::Opened { port, .. }
            | PortEvent::OpenFailed { port, .. }
            | PortEvent::Data { port, .. }
            | PortEvent::Sent { port, .. }
            | PortEvent::Disconnected { port, .. }
            | PortEvent::Discarded { port, .. }
            | PortEvent::BaudFailed { port, .. }
            | PortEvent::SetupDone { port, .. }
            | PortEvent::Closed { port } => *port,
        }
    }
}

/// A failure to start a worker.
#[derive(Debug)]
pub struct SpawnError {
    /// The path.
    pub path: String,
    /// The error.
    pub source: io::Error,
}

impl fmt::Display for SpawnError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "starting the reader thread of {}: {}",
            self.path, self.source
        )
    }
}

impl std::error::Error for SpawnError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        Some(&self.source)
    }
}

/// One port's reader thread and its command channel.
pub struct PortWorker {
    path: String,
    commands: Sender<PortCommand>,
    thread: Option<JoinHandle<()>>,
}

impl PortWorker {
    /// Starts a thread that opens `path` with `opener` and runs it with `options`, reporting on
    /// `events` with index `port`. If the first open fails the thread keeps trying.
    pub fn spawn(
        port: usize,
        path: &str,
        opener: std::sync::Arc<dyn PortOpener>,
        options: PortOptions,
        events: Sender<PortEvent>,
    ) -> Result<PortWorker, SpawnError> {
        let (tx, rx) = channel();
        let mut run = Runner {
            port,
            path: path.to_string(),
            opener,
            options,
            events,
            commands: rx,
            serial: None,
            opened_before: false,
            failure_reported: false,
            setup_index: 0,
            next_setup: None,
            next_poll: None,
            buf: Vec::new(),
        };
        let thread = std::thread::Builder::new()
            .name(format!("port {path}"))
            .spawn(move || run.run())
            .map_err(|source| SpawnError {
                path: path.to_string(),
                source,
            })?;
        Ok(PortWorker {
            path: path.to_string(),
            commands: tx,
            thread: Some(thread),
        })
    }

    /// The path.
    pub fn path(&self) -> &str {
        &self.path
    }

    /// Sends a command; false if the thread has ended.
    pub fn command(&self, c: PortCommand) -> bool {
        self.commands.send(c).is_ok()
    }

    /// Asks the thread to close the port and waits for it.
    pub fn close(mut self) {
        self.shutdown();
    }

    fn shutdown(&mut self) {
        let _ = self.commands.send(PortCommand::Close);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

impl Drop for PortWorker {
    fn drop(&mut self) {
        self.shutdown();
    }
}

struct Runner {
    port: usize,
    path: String,
    opener: std::sync::Arc<dyn PortOpener>,
    options: PortOptions,
    events: Sender<PortEvent>,
    commands: Receiver<PortCommand>,
    serial: Option<Box<dyn SerialPort>>,
    opened_before: bool,
    failure_reported: bool,
    setup_index: usize,
    next_setup: Option<Instant>,
    next_poll: Option<Instant>,
    buf: Vec<u8>,
}

enum Flow {
    Continue,
    /// Open (the new path) now, not at the next attempt.
    OpenNow,
    Stop,
}

impl Runner {
    fn run(&mut self) {
        self.buf = vec![0u8; self.options.buffer_bytes.max(64)];
        let mut next_open = Instant::now();
        loop {
            match self.handle_commands() {
                Flow::Stop => break,
                Flow::OpenNow => next_open = Instant::now(),
                Flow::Continue => {}
            }
            if self.serial.is_none() {
                let now = Instant::now();
                if now < next_open {
                    // Wait for the next attempt, but stay responsive to commands.
                    match self.commands.recv_timeout(next_open - now) {
                        Ok(c) => match self.apply(c) {
                            Flow::Stop => break,
                            Flow::OpenNow => next_open = Instant::now(),
                            Flow::Continue => {}
                        },
                        Err(std::sync::mpsc::RecvTimeoutError::Timeout) => {}
                        Err(std::sync::mpsc::RecvTimeoutError::Disconnected) => break,
                    }
                    continue;
                }
                next_open = now + self.options.reopen_interval;
                self.try_open();
                continue;
            }
            self.run_schedule();
            if self.serial.is_some() && !self.read_once() {
                next_open = Instant::now() + self.options.reopen_interval;
            }
        }
        // Last read of what is pending, so nothing already received is lost.
        if self.serial.is_some() {
            if let Some(s) = self.serial.as_mut() {
                let _ = s.set_timeout(Duration::from_millis(1));
            }
            for _ in 0..16 {
                if !self.read_once() {
                    break;
                }
            }
        }
        self.serial = None;
        let _ = self.events.send(PortEvent::Closed { port: self.port });
    }

    fn emit(&self, e: PortEvent) -> bool {
        self.events.send(e).is_ok()
    }

    fn try_open(&mut self) {
        match self
            .opener
            .open(&self.path, self.options.baud, self.options.read_timeout)
        {
            Ok(s) => {
                self.serial = Some(s);
                self.failure_reported = false;
                self.emit(PortEvent::Opened {
                    port: self.port,
                    t_ns: now_unix_ns(),
                    reopen: self.opened_before,
                });
                self.opened_before = true;
                if !self.discard_stale() {
                    return;
                }
                self.setup_index = 0;
                self.next_setup = if self.options.setup.is_empty() {
                    None
                } else {
                    Some(Instant::now())
                };
                self.next_poll = match (&self.options.poll, self.next_setup) {
                    (Some(_), None) => Some(Instant::now()),
                    _ => None,
                };
            }
            Err(e) => {
                if !self.failure_reported {
                    self.failure_reported = true;
                    self.emit(PortEvent::OpenFailed {
                        port: self.port,
                        t_ns: now_unix_ns(),
                        error: e.to_string(),
                    });
                }
            }
        }
    }

    /// Reads and discards for [`PortOptions::discard_after_open`]; false if the port failed.
    fn discard_stale(&mut self) -> bool {
        let window = self.options.discard_after_open;
        if window.is_zero() {
            return true;
        }
        let Some(s) = self.serial.as_mut() else {
            return false;
        };
        let mut discarded = 0u64;
        let result = listen(s.as_mut(), Instant::now() + window, &mut |chunk| {
            discarded += chunk.len() as u64;
            false
        });
        if discarded > 0 {
            self.emit(PortEvent::Discarded {
                port: self.port,
                t_ns: now_unix_ns(),
                bytes: discarded,
            });
        }
        match result {
            Ok(()) => true,
            Err(e) => {
                self.fail(format!("read: {e}"));
                false
            }
        }
    }

    fn handle_commands(&mut self) -> Flow {
        let mut flow = Flow::Continue;
        loop {
            match self.commands.try_recv() {
                Ok(c) => match self.apply(c) {
                    Flow::Stop => return Flow::Stop,
                    Flow::OpenNow => flow = Flow::OpenNow,
                    Flow::Continue => {}
                },
                Err(TryRecvError::Empty) => return flow,
                Err(TryRecvError::Disconnected) => return Flow::Stop,
            }
        }
    }

    fn apply(&mut self, c: PortCommand) -> Flow {
        match c {
            PortCommand::Send(bytes) => self.write(&bytes),
            PortCommand::SetBaud(baud) => self.set_baud(baud),
            PortCommand::StartPoll(bytes, period) => {
                self.options.poll = Some((bytes, period));
                if self.next_setup.is_none() {
                    self.next_poll = Some(Instant::now());
                }
            }
            PortCommand::StopPoll => {
                self.options.poll = None;
                self.next_poll = None;
            }
            PortCommand::Setup => {
                if self.serial.is_some() && !self.options.setup.is_empty() {
                    self.setup_index = 0;
                    self.next_setup = Some(Instant::now());
                    self.next_poll = None;
                }
            }
            PortCommand::Retarget(path, options) => {
                self.serial = None;
                self.next_setup = None;
                self.next_poll = None;
                self.path = path;
                self.options = *options;
                self.failure_reported = false;
                if self.buf.len() < self.options.buffer_bytes.max(64) {
                    self.buf = vec![0u8; self.options.buffer_bytes.max(64)];
                }
                return Flow::OpenNow;
            }
            PortCommand::Close => return Flow::Stop,
        }
        Flow::Continue
    }

    /// Switches the open port (and later reopens) to `baud`. A failure is reported as
    /// [`PortEvent::BaudFailed`], then the port is closed and reopened at the new rate: the
    /// device was told to switch, so the old rate is of no use.
    fn set_baud(&mut self, baud: u32) {
        self.options.baud = baud;
        let Some(s) = self.serial.as_mut() else {
            return;
        };
        if let Err(e) = s.set_baud_rate(baud) {
            let error = e.to_string();
            self.emit(PortEvent::BaudFailed {
                port: self.port,
                t_ns: now_unix_ns(),
                baud,
                error: error.clone(),
            });
            self.fail(format!("setting {baud} baud: {error}"));
        }
    }

    fn write(&mut self, bytes: &[u8]) {
        let Some(s) = self.serial.as_mut() else {
            return;
        };
        let result = s.write_all(bytes).and_then(|()| s.flush());
        let t_ns = now_unix_ns();
        match result {
            Ok(()) => {
                self.emit(PortEvent::Sent {
                    port: self.port,
                    t_ns,
                    bytes: bytes.to_vec(),
                });
            }
            Err(e) => self.fail(format!("write: {e}")),
        }
    }

    fn fail(&mut self, error: String) {
        self.serial = None;
        self.next_setup = None;
        self.next_poll = None;
        self.emit(PortEvent::Disconnected {
            port: self.port,
            t_ns: now_unix_ns(),
            error,
        });
    }

    /// Sends the set-up items and polls that are due; sets the read timeout to the next one.
    fn run_schedule(&mut self) {
        let now = Instant::now();
        if let Some(at) = self.next_setup
            && now >= at
        {
            match self.options.setup.get(self.setup_index).cloned() {
                Some(SetupStep::Send(bytes)) => self.write(&bytes),
                Some(SetupStep::SetBaud(baud)) => self.set_baud(baud),
                None => {}
            }
            self.setup_index += 1;
            if self.setup_index >= self.options.setup.len() {
                self.next_setup = None;
                if self.serial.is_some() {
                    self.emit(PortEvent::SetupDone {
                        port: self.port,
                        t_ns: now_unix_ns(),
                    });
                    if self.options.poll.is_some() {
                        self.next_poll = Some(now + self.options.setup_gap);
                    }
                }
            } else {
                self.next_setup = Some(now + self.options.setup_gap);
            }
        }
        if let (Some(at), Some((bytes, period))) = (self.next_poll, self.options.poll.clone())
            && now >= at
        {
            self.write(&bytes);
            // Keep the schedule on its grid; after a stall, skip to the next slot.
            let mut next = at + period;
            if next <= now {
                next = now + period;
            }
            if self.serial.is_some() {
                self.next_poll = Some(next);
            }
        }
        let mut timeout = self.options.read_timeout;
        let now = Instant::now();
        for at in [self.next_setup, self.next_poll].into_iter().flatten() {
            timeout = timeout.min(at.saturating_duration_since(now));
        }
        if let Some(s) = self.serial.as_mut() {
            let _ = s.set_timeout(timeout.max(Duration::from_micros(100)));
        }
    }

    /// One read. False when the port failed (and was closed).
    fn read_once(&mut self) -> bool {
        let Some(s) = self.serial.as_mut() else {
            return false;
        };
        match s.read(&mut self.buf) {
            Ok(0) => {
                self.fail("end of file".to_string());
                false
            }
            Ok(n) => {
                let t_ns = now_unix_ns();
                let bytes = self.buf.get(..n).map(<[u8]>::to_vec).unwrap_or_default();
                self.emit(PortEvent::Data {
                    port: self.port,
                    t_ns,
                    bytes,
                });
                true
            }
            Err(e)
                if e.kind() == io::ErrorKind::TimedOut
                    || e.kind() == io::ErrorKind::Interrupted =>
            {
                true
            }
            Err(e) if e.kind() == io::ErrorKind::WouldBlock => true,
            Err(e) => {
                self.fail(format!("read: {e}"));
                false
            }
        }
    }
}

/// The ports beside `path` that could be its device under another name: the entries of its
/// directory named as it is up to a different number at the end (`/dev/ttyUSB0` →
/// `/dev/ttyUSB1`, `/dev/ttyUSB7`; `/dev/pts/5` → `/dev/pts/9`, never `/dev/pts/ptmx`), in
/// the order of that number. A name without a number at its end has none (a by-id link names
/// its device and follows it by itself). An unreadable directory has none.
///
/// Why by name: a USB serial adapter that drops off the bus and comes back while its old node
/// is still held open re-enumerates with the next free number, and nothing else (no link, no
/// serial number the kernel keeps for us) says it is the same device; the caller probes them.
pub fn port_siblings(path: &str) -> Vec<String> {
    let p = std::path::Path::new(path);
    let Some(name) = p.file_name().and_then(|n| n.to_str()) else {
        return Vec::new();
    };
    let stem = name.trim_end_matches(|c: char| c.is_ascii_digit());
    if stem.len() == name.len() {
        return Vec::new();
    }
    let dir = match p.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
        _ => std::path::PathBuf::from("."),
    };
    let Ok(entries) = std::fs::read_dir(&dir) else {
        return Vec::new();
    };
    let mut found: Vec<(u128, String)> = entries
        .filter_map(Result::ok)
        .filter_map(|e| {
            let n = e.file_name().to_str()?.to_string();
            let number = n.strip_prefix(stem)?;
            if n == name || number.is_empty() || !number.bytes().all(|b| b.is_ascii_digit()) {
                return None;
            }
            let key = number.parse::<u128>().unwrap_or(u128::MAX);
            Some((key, dir.join(&n).to_str()?.to_string()))
        })
        .collect();
    found.sort();
    found.into_iter().map(|(_, p)| p).collect()
}

/// Reads from an open port until `deadline`, calling `sink` with each chunk; a timeout is no
/// data. Used by detection, which listens before any worker runs.
pub fn listen(
    port: &mut dyn SerialPort,
    deadline: Instant,
    sink: &mut dyn FnMut(&[u8]) -> bool,
) -> io::Result<()> {
    let mut buf = [0u8; 1024];
    loop {
        let now = Instant::now();
        if now >= deadline {
            return Ok(());
        }
        port.set_timeout((deadline - now).min(Duration::from_millis(50)))?;
        match port.read(&mut buf) {
            Ok(0) => return Err(io::Error::new(io::ErrorKind::UnexpectedEof, "end of file")),
            Ok(n) => {
                if let Some(chunk) = buf.get(..n)
                    && sink(chunk)
                {
                    return Ok(());
                }
            }
            Err(e)
                if matches!(
                    e.kind(),
                    io::ErrorKind::TimedOut
                        | io::ErrorKind::Interrupted
                        | io::ErrorKind::WouldBlock
                ) => {}
            Err(e) => return Err(e),
        }
    }
}

#[cfg(all(test, unix))]
mod tests {
    #![allow(clippy::unwrap_used, clippy::expect_used)]
    use super::*;
    use serialport::TTYPort;
    use std::sync::{Arc, Mutex};

    // TTYPort::pair is not thread-safe.
    static PTY: Mutex<()> = Mutex::new(());

    fn collect(
        rx: &Receiver<PortEvent>,
        until: impl Fn(&[PortEvent]) -> bool,
        wait: Duration,
    ) -> Vec<PortEvent> {
        let end = Instant::now() + wait;
        let mut got = Vec::new();
        while Instant::now() < end && !until(&got) {
            if let Ok(e) = rx.recv_timeout(Duration::from_millis(20)) {
                got.push(e);
            }
        }
        got
    }

    fn data(events: &[PortEvent]) -> Vec<u8> {
        events
            .iter()
            .filter_map(|e| match e {
                PortEvent::Data { bytes, .. } => Some(bytes.clone()),
                _ => None,
            })
            .flatten()
            .collect()
    }

    #[test]
    fn bytes_arrive_in_order_and_setup_and_polls_are_sent() {
        let _g = PTY.lock().unwrap_or_else(|e| e.into_inner());
        let (mut master, slave) = TTYPort::pair().unwrap();
        let path = slave.name().unwrap();
        let (tx, rx) = channel();
        let options = PortOptions {
            setup: vec![
                SetupStep::Send(b"ab".to_vec()),
                SetupStep::SetBaud(19_200),
                SetupStep::Send(b"c".to_vec()),
            ],
            setup_gap: Duration::from_millis(5),
            poll: Some((b"G".to_vec(), Duration::from_millis(10))),
            ..PortOptions::default()
        };
        let discard = options.discard_after_open;
        let worker = PortWorker::spawn(3, &path, Arc::new(SystemOpener), options, tx).unwrap();
        let sent: Vec<u8> = (0..=255u8).cycle().take(5000).collect();
        // After the open and its window for stale bytes.
        std::thread::sleep(Duration::from_millis(50) + 2 * discard);
        for c in sent.chunks(97) {
            master.write_all(c).unwrap();
        }
        let got = collect(&rx, |g| data(g).len() >= sent.len(), Duration::from_secs(5));
        assert_eq!(data(&got), sent);
        assert!(matches!(
            got.first(),
            Some(PortEvent::Opened {
                port: 3,
                reopen: false,
                ..
            })
        ));
        // The device side sees the set-up, then polls.
        master.set_timeout(Duration::from_millis(200)).unwrap();
        let mut seen = Vec::new();
        let mut buf = [0u8; 64];
        while seen.len() < 6 {
            let n = master.read(&mut buf).unwrap();
            seen.extend_from_slice(&buf[..n]);
        }
        assert_eq!(&seen[..3], b"abc");
        assert!(seen[3..].iter().all(|&b| b == b'G'));
        worker.close();
        drop(slave);
    }

    struct Flaky {
        inner: SystemOpener,
        fail: Mutex<u32>,
    }

    impl PortOpener for Flaky {
        fn open(
            &self,
            path: &str,
            baud: u32,
            timeout: Duration,
        ) -> io::Result<Box<dyn SerialPort>> {
            let mut f = self.fail.lock().unwrap();
            if *f > 0 {
                *f -= 1;
                return Err(io::Error::new(io::ErrorKind::NotFound, "unplugged"));
            }
            self.inner.open(path, baud, timeout)
        }
    }

    #[test]
    fn a_failed_open_is_reported_once_and_retried() {
        let _g = PTY.lock().unwrap_or_else(|e| e.into_inner());
        let (mut master, slave) = TTYPort::pair().unwrap();
        let path = slave.name().unwrap();
        let (tx, rx) = channel();
        let opener = Arc::new(Flaky {
            inner: SystemOpener,
            fail: Mutex::new(3),
        });
        let options = PortOptions {
            reopen_interval: Duration::from_millis(10),
            ..PortOptions::default()
        };
        let worker = PortWorker::spawn(0, &path, opener, options, tx).unwrap();
        let got = collect(
            &rx,
            |g| g.iter().any(|e| matches!(e, PortEvent::Opened { .. })),
            Duration::from_secs(3),
        );
        assert_eq!(
            got.iter()
                .filter(|e| matches!(e, PortEvent::OpenFailed { .. }))
                .count(),
            1
        );
        std::thread::sleep(2 * PortOptions::default().discard_after_open);
        master.write_all(b"hello").unwrap();
        let got = collect(&rx, |g| data(g).len() >= 5, Duration::from_secs(3));
        assert_eq!(data(&got), b"hello");
        worker.close();
    }

    #[test]
    fn what_was_buffered_before_the_open_is_counted_and_discarded_not_recorded_as_new() {
        let _g = PTY.lock().unwrap_or_else(|e| e.into_inner());
        let (mut master, slave) = TTYPort::pair().unwrap();
        let path = slave.name().unwrap();
        // A device that talked while nobody had the port open: the pty kept it.
        let stale: Vec<u8> = (0..3000u32).map(|i| (i % 251) as u8).collect();
        master.write_all(&stale).unwrap();
        let (tx, rx) = channel();
        let options = PortOptions::default();
        let discard = options.discard_after_open;
        let worker = PortWorker::spawn(0, &path, Arc::new(SystemOpener), options, tx).unwrap();
        let got = collect(
            &rx,
            |g| g.iter().any(|e| matches!(e, PortEvent::Discarded { .. })),
            Duration::from_secs(3),
        );
        let discarded: u64 = got
            .iter()
            .map(|e| match e {
                PortEvent::Discarded { bytes, .. } => *bytes,
                _ => 0,
            })
            .sum();
        assert_eq!(discarded, stale.len() as u64, "{got:?}");
        std::thread::sleep(2 * discard);
        master.write_all(b"fresh").unwrap();
        let got = collect(&rx, |g| data(g).len() >= 5, Duration::from_secs(3));
        assert_eq!(data(&got), b"fresh", "only what came after the open");
        worker.close();
        drop(slave);
    }

    /// Opens a pty whose baud rate cannot be set.
    struct NoBaudChange;

    struct FixedBaud(TTYPort);

    impl PortOpener for NoBaudChange {
        fn open(&self, path: &str, baud: u32, t: Duration) -> io::Result<Box<dyn SerialPort>> {
            let p = serialport::new(path, baud).timeout(t);
            Ok(Box::new(FixedBaud(
                TTYPort::open(&p).map_err(io::Error::from)?,
            )))
        }
    }

    impl Read for FixedBaud {
        fn read(&mut self, b: &mut [u8]) -> io::Result<usize> {
            self.0.read(b)
        }
    }

    impl Write for FixedBaud {
        fn write(&mut self, b: &[u8]) -> io::Result<usize> {
            self.0.write(b)
        }
        fn flush(&mut self) -> io::Result<()> {
            self.0.flush()
        }
    }

    impl SerialPort for FixedBaud {
        fn name(&self) -> Option<String> {
            self.0.name()
        }
        fn baud_rate(&self) -> serialport::Result<u32> {
            self.0.baud_rate()
        }
        fn data_bits(&self) -> serialport::Result<serialport::DataBits> {
            self.0.data_bits()
        }
        fn flow_control(&self) -> serialport::Result<serialport::FlowControl> {
            self.0.flow_control()
        }
        fn parity(&self) -> serialport::Result<serialport::Parity> {
            self.0.parity()
        }
        fn stop_bits(&self) -> serialport::Result<serialport::StopBits> {
            self.0.stop_bits()
        }
        fn timeout(&self) -> Duration {
            self.0.timeout()
        }
        fn set_baud_rate(&mut self, baud: u32) -> serialport::Result<()> {
            Err(serialport::Error::new(
                serialport::ErrorKind::InvalidInput,
                format!("{baud} baud not supported by this adapter"),
            ))
        }
        fn set_data_bits(&mut self, d: serialport::DataBits) -> serialport::Result<()> {
            self.0.set_data_bits(d)
        }
        fn set_flow_control(&mut self, f: serialport::FlowControl) -> serialport::Result<()> {
            self.0.set_flow_control(f)
        }
        fn set_parity(&mut self, p: serialport::Parity) -> serialport::Result<()> {
            self.0.set_parity(p)
        }
        fn set_stop_bits(&mut self, s: serialport::StopBits) -> serialport::Result<()> {
            self.0.set_stop_bits(s)
        }
        fn set_timeout(&mut self, t: Duration) -> serialport::Result<()> {
            self.0.set_timeout(t)
        }
        fn write_request_to_send(&mut self, l: bool) -> serialport::Result<()> {
            self.0.write_request_to_send(l)
        }
        fn write_data_terminal_ready(&mut self, l: bool) -> serialport::Result<()> {
            self.0.write_data_terminal_ready(l)
        }
        fn read_clear_to_send(&mut self) -> serialport::Result<bool> {
            self.0.read_clear_to_send()
        }
        fn read_data_set_ready(&mut self) -> serialport::Result<bool> {
            self.0.read_data_set_ready()
        }
        fn read_ring_indicator(&mut self) -> serialport::Result<bool> {
            self.0.read_ring_indicator()
        }
        fn read_carrier_detect(&mut self) -> serialport::Result<bool> {
            self.0.read_carrier_detect()
        }
        fn bytes_to_read(&self) -> serialport::Result<u32> {
            self.0.bytes_to_read()
        }
        fn bytes_to_write(&self) -> serialport::Result<u32> {
            self.0.bytes_to_write()
        }
        fn clear(&self, b: serialport::ClearBuffer) -> serialport::Result<()> {
            self.0.clear(b)
        }
        fn try_clone(&self) -> serialport::Result<Box<dyn SerialPort>> {
            self.0.try_clone()
        }
        fn set_break(&self) -> serialport::Result<()> {
            self.0.set_break()
        }
        fn clear_break(&self) -> serialport::Result<()> {
            self.0.clear_break()
        }
    }

    #[test]
    fn a_failed_baud_change_in_the_set_up_is_reported_not_dropped() {
        let _g = PTY.lock().unwrap_or_else(|e| e.into_inner());
        let (_master, slave) = TTYPort::pair().unwrap();
        let path = slave.name().unwrap();
        let (tx, rx) = channel();
        let options = PortOptions {
            setup: vec![SetupStep::SetBaud(19_200)],
            reopen_interval: Duration::from_millis(10),
            ..PortOptions::default()
        };
        let worker = PortWorker::spawn(2, &path, Arc::new(NoBaudChange), options, tx).unwrap();
        let got = collect(
            &rx,
            |g| {
                g.iter()
                    .any(|e| matches!(e, PortEvent::Disconnected { .. }))
            },
            Duration::from_secs(3),
        );
        let failed = got.iter().find_map(|e| match e {
            PortEvent::BaudFailed {
                port: 2,
                baud,
                error,
                ..
            } => Some((*baud, error.clone())),
            _ => None,
        });
        let (baud, error) = failed.unwrap_or_else(|| panic!("no BaudFailed in {got:?}"));
        assert_eq!(baud, 19_200);
        assert!(error.contains("not supported"), "{error}");
        worker.close();
        drop(slave);
    }

    #[test]
    fn a_hang_up_disconnects_and_the_worker_keeps_trying() {
        let _g = PTY.lock().unwrap_or_else(|e| e.into_inner());
        let (master, slave) = TTYPort::pair().unwrap();
        let path = slave.name().unwrap();
        let (tx, rx) = channel();
        let options = PortOptions {
            reopen_interval: Duration::from_millis(10),
            ..PortOptions::default()
        };
        let worker = PortWorker::spawn(1, &path, Arc::new(SystemOpener), options, tx).unwrap();
        let _ = collect(&rx, |g| !g.is_empty(), Duration::from_secs(3));
        drop(master);
        drop(slave);
        let got = collect(
            &rx,
            |g| g.iter().any(|e| matches!(e, PortEvent::OpenFailed { .. })),
            Duration::from_secs(3),
        );
        assert!(
            got.iter()
                .any(|e| matches!(e, PortEvent::Disconnected { port: 1, .. })),
            "{got:?}"
        );
        worker.close();
        let rest = collect(
            &rx,
            |g| g.iter().any(|e| matches!(e, PortEvent::Closed { .. })),
            Duration::from_secs(3),
        );
        assert!(
            rest.iter()
                .any(|e| matches!(e, PortEvent::Closed { port: 1 }))
        );
    }

    #[test]
    fn a_retargeted_worker_opens_the_new_path_at_once_and_sets_it_up() {
        let _g = PTY.lock().unwrap_or_else(|e| e.into_inner());
        let (master, slave) = TTYPort::pair().unwrap();
        let path = slave.name().unwrap();
        let (tx, rx) = channel();
        let options = PortOptions {
            // Long: the move must not wait for the next attempt.
            reopen_interval: Duration::from_secs(30),
            discard_after_open: Duration::from_millis(5),
            ..PortOptions::default()
        };
        let worker = PortWorker::spawn(2, &path, Arc::new(SystemOpener), options, tx).unwrap();
        let _ = collect(
            &rx,
            |g| g.iter().any(|e| matches!(e, PortEvent::Opened { .. })),
            Duration::from_secs(3),
        );
        // The device under another name (made while the old one exists, as a USB adapter
        // re-enumerates while its old node is held).
        let (mut master2, slave2) = TTYPort::pair().unwrap();
        let path2 = slave2.name().unwrap();
        assert_ne!(path, path2);
        drop(master);
        drop(slave);
        let _ = collect(
            &rx,
            |g| {
                g.iter()
                    .any(|e| matches!(e, PortEvent::Disconnected { .. }))
            },
            Duration::from_secs(3),
        );
        // The worker is told to move, with a set-up.
        let moved = PortOptions {
            setup: vec![SetupStep::Send(b"S".to_vec())],
            setup_gap: Duration::from_millis(1),
            discard_after_open: Duration::from_millis(5),
            ..PortOptions::default()
        };
        let asked = Instant::now();
        assert!(worker.command(PortCommand::Retarget(path2.clone(), Box::new(moved))));
        let got = collect(
            &rx,
            |g| g.iter().any(|e| matches!(e, PortEvent::SetupDone { .. })),
            Duration::from_secs(5),
        );
        assert!(
            got.iter().any(|e| matches!(
                e,
                PortEvent::Opened {
                    port: 2,
                    reopen: true,
                    ..
                }
            )),
            "{got:?}"
        );
        assert!(asked.elapsed() < Duration::from_secs(5), "opened at once");
        let mut b = [0u8; 1];
        master2.set_timeout(Duration::from_secs(2)).unwrap();
        master2.read_exact(&mut b).unwrap();
        assert_eq!(&b, b"S", "the new port's set-up was sent there");
        master2.write_all(b"xyz").unwrap();
        let got = collect(&rx, |g| data(g) == b"xyz", Duration::from_secs(3));
        assert_eq!(data(&got), b"xyz", "bytes from the new port");
        worker.close();
    }

    #[test]
    fn the_ports_beside_a_port_are_those_named_as_it_up_to_their_number() {
        let dir = std::env::temp_dir().join(format!("adsim-siblings-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        for n in [
            "ttyUSB0", "ttyUSB1", "ttyUSB12", "ttyUSB2", "ttyUSBx", "ttyACM0", "ptmx", "7",
        ] {
            std::fs::write(dir.join(n), b"").unwrap();
        }
        let at = |n: &str| dir.join(n).display().to_string();
        assert_eq!(
            port_siblings(&at("ttyUSB0")),
            [at("ttyUSB1"), at("ttyUSB2"), at("ttyUSB12")],
            "by number, never another stem"
        );
        // Gone itself: still the same family.
        assert_eq!(port_siblings(&at("ttyUSB5")).len(), 4);
        // A pty's name is all number; ptmx is no sibling.
        assert_eq!(port_siblings(&at("3")), [at("7")]);
        // No number at the end (a link named for its device), no directory, no name.
        assert!(port_siblings(&at("ptmx")).is_empty());
        assert!(port_siblings("/nonexistent/dir/ttyUSB0").is_empty());
        assert!(port_siblings("/").is_empty());
        assert!(port_siblings("").is_empty());
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn the_run_clock_starts_at_the_wall_clock_and_never_goes_back() {
        anchor_run_clock();
        let run = now_unix_ns();
        let wall = wall_clock_unix_ns();
        assert!(
            (run - wall).abs() < 100_000_000,
            "{} ms apart",
            (run - wall) / 1_000_000
        );
        let mut last = run;
        for _ in 0..1000 {
            let t = now_unix_ns();
            assert!(t >= last);
            last = t;
        }
        assert_eq!(take_clock_step(), None, "no step without one");
    }
}
