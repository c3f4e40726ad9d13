//! Serial ports: opening by path, one reader thread per port, reopening after a failure.
//!
//! A [`PortWorker`] owns one port. Its thread reads whatever has arrived and sends it, stamped
//! with the host time of the read, as [`PortEvent::Data`] on a channel shared by all ports; it
//! writes what the owner asks ([`PortCommand`]), runs a device's set-up sequence after every
//! open, and sends a periodic poll (the IMU400's `G`). A read error or end of file closes the
//! port and the worker tries to open the path again every [`PortOptions::reopen_interval`], so a
//! USB adapter pulled and plugged back in (or a pseudo-terminal re-created behind a symlink) comes
//! back by itself. Nothing a device sent is dropped by the worker: every read goes on the channel.
//!
//! **Design decision:** ports are opened through a [`PortOpener`] trait object, so the same
//! worker runs on real UARTs, USB adapters and pseudo-terminals, and tests inject their own.
//! A read timeout is "no data", never an error (`serialport` reports it as `TimedOut`).
//!
//! Not enumerated: `serialport::available_ports()` never lists ptys and can panic without
//! `/sys/class/tty`, so every path is taken as given.

use std::fmt;
use std::io::{self, Read, Write};
use std::sync::mpsc::{Receiver, Sender, TryRecvError, channel};
use std::thread::JoinHandle;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

pub use serialport::SerialPort;

/// Host time now, ns since the Unix epoch (UTC).
pub fn now_unix_ns() -> i64 {
    match SystemTime::now().duration_since(UNIX_EPOCH) {
        Ok(d) => i64::try_from(d.as_nanos()).unwrap_or(i64::MAX),
        Err(_) => 0,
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
#[derive(Clone, Debug)]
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
    Stop,
}

impl Runner {
    fn run(&mut self) {
        self.buf = vec![0u8; self.options.buffer_bytes.max(64)];
        let mut next_open = Instant::now();
        loop {
            if let Flow::Stop = self.handle_commands() {
                break;
            }
            if self.serial.is_none() {
                let now = Instant::now();
                if now < next_open {
                    // Wait for the next attempt, but stay responsive to commands.
                    match self.commands.recv_timeout(next_open - now) {
                        Ok(c) => {
                            if let Flow::Stop = self.apply(c) {
                                break;
                            }
                        }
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

    fn handle_commands(&mut self) -> Flow {
        loop {
            match self.commands.try_recv() {
                Ok(c) => {
                    if let Flow::Stop = self.apply(c) {
                        return Flow::Stop;
                    }
                }
                Err(TryRecvError::Empty) => return Flow::Continue,
                Err(TryRecvError::Disconnected) => return Flow::Stop,
            }
        }
    }

    fn apply(&mut self, c: PortCommand) -> Flow {
        match c {
            PortCommand::Send(bytes) => self.write(&bytes),
            PortCommand::SetBaud(baud) => {
                self.options.baud = baud;
                if let Some(s) = self.serial.as_mut()
                    && let Err(e) = s.set_baud_rate(baud)
                {
                    let error = format!("setting {baud} baud: {e}");
                    self.fail(error);
                }
            }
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
            PortCommand::Close => return Flow::Stop,
        }
        Flow::Continue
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
                Some(SetupStep::SetBaud(baud)) => {
                    let _ = self.apply(PortCommand::SetBaud(baud));
                }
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
        let worker = PortWorker::spawn(3, &path, Arc::new(SystemOpener), options, tx).unwrap();
        let sent: Vec<u8> = (0..=255u8).cycle().take(5000).collect();
        std::thread::sleep(Duration::from_millis(50));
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
        master.write_all(b"hello").unwrap();
        let got = collect(&rx, |g| data(g).len() >= 5, Duration::from_secs(3));
        assert_eq!(data(&got), b"hello");
        worker.close();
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
}
