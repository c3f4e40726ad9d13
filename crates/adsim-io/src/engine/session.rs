//! The live session: the logger that runs on the table, as a library type.
//!
//! A [`LiveSession`] takes a [`SessionConfig`] and a [`PortOpener`], and on its own thread
//! finds out (or is told) which device is on each port, sets the devices up, polls the IMU,
//! records everything to one run file, and computes the attitude at every epoch: QUEST
//! uncalibrated and calibrated, and the gyro-aided filter ([`super::filtered`],
//! `/attitude/filtered`, which `/tf` follows). Whoever drives it (`adsim live`, Python's
//! `adsim.live`, a test) takes [`SessionEvent`]s with [`LiveSession::next_event`], reads
//! counters with [`LiveSession::status`], and ends it with [`LiveSession::stop`], which closes
//! the run file cleanly and returns a [`SessionSummary`].
//!
//! ```ignore
//! let mut s = LiveSession::start(config, Arc::new(SystemOpener), None)?;
//! while let Some(e) = s.next_event(Duration::from_millis(50))? {
//!     if let SessionEvent::Epoch(e) = e { /* e.output.calibrated, e.filtered */ }
//! }
//! let summary = s.stop("done")?;
//! ```
//!
//! Threads: one reader per port ([`crate::serial::PortWorker`]) feeding one channel; the
//! session's thread decodes, solves and writes in arrival order, so the recording never waits
//! for the driver. Events go to the driver through a bounded queue that drops its oldest
//! event when full (counted in [`SessionStatus::events_dropped`]): a driver that falls behind
//! sees the latest attitude, and the logger never stalls. A port that fails is reopened by its
//! worker and set up again; the others go on. A port whose path is gone (not a link) is looked
//! for on the ports that appear beside it ([`SessionConfig::rescan_after`]).
//!
//! Every port must open within [`SessionConfig::open_timeout`] before the run file is created:
//! a port that never opens is an error ([`SessionError::NotOpened`]), not an empty run. What
//! the operating system buffered before an open is discarded as stale (by the worker), the
//! devices' answers to the set-up and the tail of a frame under way at the open are not decode
//! errors (by the [`Recorder`]).
//!
//! **The message tap.** [`SessionConfig::tap`] is an optional
//! `std::sync::mpsc::SyncSender<TapMessage>`: every message written to the run (topic, log
//! time, the JSON bytes of the channel's schema, [`crate::run::TopicKind::schema`]) is offered
//! to it with `try_send`, after it is written; when the receiver is full or gone the message is
//! dropped and counted ([`SessionStatus::tap_dropped`]). A viewer (a Foxglove WebSocket server)
//! attaches there without ever stalling the logger.

use std::collections::{BTreeMap, VecDeque};
use std::fmt;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError, SyncSender, TrySendError, channel};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use adsim_core::filter::{FilterConfig, FilterCounts};

use super::filtered::{FilteredAttitude, FilteredEpoch};
pub use super::latency::LatencyHistogram;
use super::session_config::{ConfigError, LiveConfig, body_from_sensor};
use crate::engine::calfile::CalFile;
use crate::engine::pipeline::{
    AttitudeOutput, AttitudeWeights, Pipeline, PipelineConfig, PipelineError, SensorNoise,
};
use crate::protocol::xbow::{Command as ImuCommand, setup_commands as imu_setup};
use crate::run::record::{MAG_RATE_METADATA_KEY, RecordStats, Recorded, Recorder};
use crate::run::{AttitudeKind, Device, LogLevel, RunError, RunWriter};
use crate::serial::{
    PortCommand, PortEvent, PortOpener, PortOptions, PortWorker, SetupStep, SpawnError, now_unix_ns,
};

/// A message written to the run, as offered to the [tap](self#the-message-tap).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct TapMessage {
    /// The channel (`/mag`, `/attitude/filtered`, `/tf`, …).
    pub topic: String,
    /// Its log time, ns since the Unix epoch (UTC).
    pub log_time_ns: u64,
    /// The message as written: JSON of the channel's schema ([`crate::run::TopicKind::schema`]).
    pub data: Vec<u8>,
}

/// A port whose device is known.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct PortRole {
    /// The device on it.
    pub device: Device,
    /// Its path (`/dev/ttyUSB0`, `/dev/pts/3`); its baud rate is the device's in
    /// [`SessionConfig::file`].
    pub path: String,
}

/// What was found on a port by a [`Detector`].
#[derive(Clone, Debug, PartialEq)]
pub struct Finding {
    /// The path.
    pub path: String,
    /// The device, the baud rate it talks at, and how it was recognised (for the log).
    pub device: Option<(Device, u32, String)>,
    /// What was tried when nothing was found, or why the port could not be used.
    pub notes: Vec<String>,
}

/// Finds out which device is on each of a set of ports (listening, then probing).
pub trait Detector: Send + Sync {
    /// One [`Finding`] per path, in order; `listen` is the listening window per baud rate.
    fn detect(&self, opener: &dyn PortOpener, paths: &[String], listen: Duration) -> Vec<Finding>;
}

/// The detector of `adsim live` and Python's `adsim.live`: listens at each baud rate, then
/// probes with each protocol's own commands and reads the answers with the logger's parsers
/// ([`crate::engine::detect`]).
#[derive(Copy, Clone, Debug, Default)]
pub struct ProbeDetector;

impl Detector for ProbeDetector {
    fn detect(&self, opener: &dyn PortOpener, paths: &[String], listen: Duration) -> Vec<Finding> {
        let timing = crate::engine::detect::DetectTiming {
            listen,
            ..crate::engine::detect::DetectTiming::default()
        };
        crate::engine::detect::detect_all(opener, paths, timing)
            .into_iter()
            .map(|f| Finding {
                path: f.path,
                device: f.detection.map(|d| (d.device, d.baud, d.how)),
                notes: f.notes,
            })
            .collect()
    }
}

/// Everything a session needs.
#[derive(Clone, Debug)]
pub struct SessionConfig {
    /// Devices, attitude settings and site: the configuration file's content. Its `output` and
    /// `cal` paths are not used here (see [`SessionConfig::output`], [`SessionConfig::calibration`]);
    /// its ports are not used either (see [`SessionConfig::ports`]).
    pub file: LiveConfig,
    /// Ports with a known device.
    pub ports: Vec<PortRole>,
    /// Ports whose device is to be found by the [`Detector`] given to [`LiveSession::start`].
    pub detect: Vec<String>,
    /// Send nothing to the devices (no set-up, no polls); needs every role in `ports`.
    pub listen_only: bool,
    /// The run file to write (created once every port is open).
    pub output: PathBuf,
    /// The calibration for the calibrated attitude (and the filter's inputs).
    pub calibration: Option<CalFile>,
    /// The gyro-aided filter's configuration; `None`: no `/attitude/filtered`.
    pub filter: Option<FilterConfig>,
    /// Silence after which a device is reported silent.
    pub silent_after: Duration,
    /// Time for every port to open at the start; later outages are waited out.
    pub open_timeout: Duration,
    /// Listening window per baud rate during detection.
    pub detect_listen: Duration,
    /// Keep the latency of every epoch (last byte read → attitude written) for the summary.
    pub keep_latency: bool,
    /// Hand out every decoded sample as an event ([`SessionEvent::Sample`]); GPS fixes (1 Hz)
    /// are handed out always.
    pub sample_events: bool,
    /// Capacity of the event queue; when full, the oldest event is dropped.
    pub event_capacity: usize,
    /// The [message tap](self#the-message-tap).
    pub tap: Option<SyncSender<TapMessage>>,
    /// The run's `source` metadata (`adsim live`, `adsim.live`).
    pub source: String,
    /// A port whose path has vanished for this long (a USB adapter that re-enumerated under
    /// another name, `/dev/ttyUSB0` → `/dev/ttyUSB1`, with no link that follows it): its
    /// device is looked for on the ports that appeared beside it since it was last open
    /// ([`crate::serial::port_siblings`]), by the [`Detector`] given to [`LiveSession::start`]
    /// (listening, then probing), again every `rescan_after` while it is missing; found, the
    /// port's reader moves there. A path given as a link (`/dev/serial/by-id/…`) is never
    /// looked for elsewhere: the link names its device and follows it. `None`, no detector,
    /// or [`SessionConfig::listen_only`]: never (the old path is still reopened when it comes
    /// back).
    pub rescan_after: Option<Duration>,
    /// Run the attitude path (this session's thread and the port readers) under `SCHED_FIFO`
    /// at this priority (1–99; needs root, `CAP_SYS_NICE` or an `RLIMIT_RTPRIO`): a loaded
    /// board's other processes then never hold an epoch back. The run file's compression and
    /// writing stay at normal priority (its thread is always at nice [`WRITER_NICE`]). Refused
    /// by the system: said on `/log`, and the session runs at normal priority. `None`: normal.
    pub realtime_priority: Option<u8>,
}

/// How long the orderly end waits for the port readers' last reads while recording them
/// (then it joins them and records what is left).
const STOP_DRAIN: Duration = Duration::from_secs(2);

/// The nice value of the run file's writing thread (compression and file I/O), so it yields
/// to the attitude path on a busy CPU; 10 (a tenth of a nice-0 thread's weight), not 19, so it
/// still keeps up with a 10× session on a loaded machine instead of dropping batches.
pub const WRITER_NICE: i32 = 10;

impl SessionConfig {
    /// A session of these ports into `output`, with every other setting at its default.
    pub fn new(ports: Vec<PortRole>, output: PathBuf) -> SessionConfig {
        SessionConfig {
            file: LiveConfig::default(),
            ports,
            detect: Vec::new(),
            listen_only: false,
            output,
            calibration: None,
            filter: Some(FilterConfig::default()),
            silent_after: Duration::from_secs(2),
            open_timeout: Duration::from_secs(10),
            detect_listen: Duration::from_millis(1300),
            keep_latency: false,
            sample_events: false,
            event_capacity: 4096,
            tap: None,
            source: "adsim live".into(),
            rescan_after: Some(Duration::from_secs(2)),
            realtime_priority: None,
        }
    }

    /// Checks what the types do not.
    pub fn check(&self) -> Result<(), SessionError> {
        self.file.check().map_err(SessionError::Config)?;
        for (name, d) in [
            ("silent_after", self.silent_after),
            ("open_timeout", self.open_timeout),
            ("detect_listen", self.detect_listen),
            ("rescan_after", self.rescan_after.unwrap_or(Duration::MAX)),
        ] {
            if d.is_zero() {
                return Err(SessionError::Setting {
                    name,
                    reason: "must be a positive time".into(),
                });
            }
        }
        if self.event_capacity == 0 {
            return Err(SessionError::Setting {
                name: "event_capacity",
                reason: "must be at least 1".into(),
            });
        }
        if self.listen_only && !self.detect.is_empty() {
            return Err(SessionError::ListenOnlyDetect {
                ports: self.detect.clone(),
            });
        }
        if self.ports.is_empty() && self.detect.is_empty() {
            return Err(SessionError::NoPorts);
        }
        let mut seen = std::collections::BTreeSet::new();
        let mut devices = std::collections::BTreeSet::new();
        for p in self.ports.iter().map(|r| &r.path).chain(&self.detect) {
            if !seen.insert(p.clone()) {
                return Err(SessionError::PortTwice { path: p.clone() });
            }
        }
        for r in &self.ports {
            if !devices.insert(r.device) {
                return Err(SessionError::DeviceTwice { device: r.device });
            }
        }
        Ok(())
    }

    fn baud(&self, device: Device) -> u32 {
        match device {
            Device::Mag => self.file.mag.baud,
            Device::Imu => self.file.imu.baud,
            Device::Gps => self.file.gps.baud,
        }
    }
}

/// A port the session could not open.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct NotOpen {
    /// The device meant to be on it.
    pub device: Device,
    /// The path.
    pub path: String,
    /// The operating system's answer, if any.
    pub error: Option<String>,
}

/// `HMR2300 magnetometer on /dev/x (why), IMU400 IMU on …`.
pub fn describe_not_open(ports: &[NotOpen]) -> String {
    ports
        .iter()
        .map(|p| {
            let why = p
                .error
                .as_deref()
                .unwrap_or("no answer from the operating system");
            format!("{} on {} ({why})", long_name(p.device), p.path)
        })
        .collect::<Vec<_>>()
        .join(", ")
}

/// Why a session could not start or go on.
#[derive(Debug)]
#[non_exhaustive]
pub enum SessionError {
    /// The configuration file's settings.
    Config(ConfigError),
    /// A session setting out of range (`name` is the [`SessionConfig`] field).
    Setting {
        /// The field.
        name: &'static str,
        /// What is wrong.
        reason: String,
    },
    /// No port given and none to detect.
    NoPorts,
    /// A port given twice.
    PortTwice {
        /// Its path.
        path: String,
    },
    /// A device given on two ports.
    DeviceTwice {
        /// The device.
        device: Device,
    },
    /// Listening only sends nothing, so it cannot probe ports.
    ListenOnlyDetect {
        /// The ports to detect.
        ports: Vec<String>,
    },
    /// Ports to detect but no [`Detector`].
    NoDetector,
    /// Detection found no device on any port.
    NoDeviceFound {
        /// The ports tried.
        ports: Vec<String>,
    },
    /// A device's set-up commands cannot be encoded from the configuration.
    Setup {
        /// The device.
        device: Device,
        /// Why.
        reason: String,
    },
    /// The attitude pipeline refused its configuration (weights, σ, calibration).
    Pipeline(PipelineError),
    /// The gyro-aided filter refused its configuration.
    Filter(adsim_core::filter::FilterError),
    /// A reader thread could not be started.
    Spawn(SpawnError),
    /// Ports not open within [`SessionConfig::open_timeout`]; no run written.
    NotOpened {
        /// The timeout.
        timeout: Duration,
        /// The ports not open.
        ports: Vec<NotOpen>,
    },
    /// Stopped while waiting for ports to open; no run written.
    StoppedBeforeOpen {
        /// The ports not open.
        ports: Vec<NotOpen>,
    },
    /// The run file could not be created.
    Create {
        /// Its path.
        path: PathBuf,
        /// Why.
        source: RunError,
    },
    /// Writing to the run file failed (`what`: which record).
    Write {
        /// What was being written.
        what: &'static str,
        /// Why.
        source: RunError,
    },
    /// A JSON attachment could not be made.
    Attachment {
        /// Its name.
        name: &'static str,
        /// Why.
        reason: String,
    },
    /// The run file could not be closed.
    Finish {
        /// Its path.
        path: PathBuf,
        /// Why.
        source: RunError,
    },
    /// The session's thread could not be started, or ended abnormally.
    Thread(String),
    /// The session had already ended with an error, reported by [`LiveSession::next_event`].
    AlreadyFailed,
}

impl fmt::Display for SessionError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            SessionError::Config(_) => f.write_str("configuration"),
            SessionError::Setting { name, reason } => write!(f, "{name} {reason}"),
            SessionError::NoPorts => {
                f.write_str("no ports: give ports to detect or the port of each device")
            }
            SessionError::PortTwice { path } => write!(f, "port {path} given twice"),
            SessionError::DeviceTwice { device } => {
                write!(f, "{} given on two ports", long_name(*device))
            }
            SessionError::ListenOnlyDetect { ports } => write!(
                f,
                "listening only sends nothing, so it cannot probe: give each port's device instead of {ports:?}"
            ),
            SessionError::NoDetector => f.write_str("ports to detect but no detector"),
            SessionError::NoDeviceFound { ports } => {
                write!(f, "no device found on {}", ports.join(", "))
            }
            SessionError::Setup { device, reason } => write!(f, "[{}]: {reason}", device.name()),
            SessionError::Pipeline(_) => f.write_str("attitude pipeline configuration"),
            SessionError::Filter(e) => write!(f, "{e}"),
            SessionError::Spawn(e) => write!(f, "{e}"),
            SessionError::NotOpened { timeout, ports } => write!(
                f,
                "not opened within the open timeout of {} s: {}; no run written",
                timeout.as_secs_f64(),
                describe_not_open(ports)
            ),
            SessionError::StoppedBeforeOpen { ports } => write!(
                f,
                "stopped while waiting for {} to open: no run written",
                describe_not_open(ports)
            ),
            SessionError::Create { path, .. } => write!(f, "creating {}", path.display()),
            SessionError::Write { what, .. } => f.write_str(what),
            SessionError::Attachment { name, reason } => write!(f, "attaching {name}: {reason}"),
            SessionError::Finish { path, .. } => write!(f, "finishing {}", path.display()),
            SessionError::Thread(why) => write!(f, "the session's thread: {why}"),
            SessionError::AlreadyFailed => f.write_str("the session had already failed"),
        }
    }
}

/// The cause, where there is one, is the [`source`](std::error::Error::source), not repeated
/// in the message (show the chain: `creating x.mcap: x.mcap: No such file or directory`).
impl std::error::Error for SessionError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            SessionError::Config(e) => Some(e),
            SessionError::Pipeline(e) => Some(e),
            SessionError::Create { source, .. }
            | SessionError::Write { source, .. }
            | SessionError::Finish { source, .. } => Some(source),
            _ => None,
        }
    }
}

/// A device's port state.
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub enum PortState {
    /// Open.
    Up,
    /// Closed after a failure, or not opening: reopening is being tried.
    Down,
}

/// A port in use, as announced by [`SessionEvent::Recording`].
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct PortInUse {
    /// The device.
    pub device: Device,
    /// The path.
    pub path: String,
    /// The baud rate the device was found at (or given).
    pub baud: u32,
    /// `given`, or how detection recognised it.
    pub how: String,
}

/// One epoch's attitude: QUEST uncalibrated and calibrated, and the filter's.
#[derive(Clone, Debug)]
pub struct LiveEpoch {
    /// The epoch and its QUEST solutions.
    pub output: AttitudeOutput,
    /// The gyro-aided filter at the same epoch, once it has initialised.
    pub filtered: Option<FilteredEpoch>,
}

/// What a session hands out.
#[derive(Clone, Debug)]
pub enum SessionEvent {
    /// A line for the person watching (progress, device events, warnings); the same text is in
    /// the run's `/log` where the run exists.
    Log {
        /// Its level.
        level: LogLevel,
        /// The text.
        message: String,
    },
    /// Every port is open and the run file exists.
    Recording {
        /// The run file.
        path: PathBuf,
        /// The ports, by device.
        ports: Vec<PortInUse>,
    },
    /// A device's port opened or failed.
    Port {
        /// The device.
        device: Device,
        /// Its state now.
        state: PortState,
    },
    /// A decoded sample: GPS fixes always, magnetometer and IMU samples with
    /// [`SessionConfig::sample_events`].
    Sample(Recorded),
    /// An epoch's attitude.
    Epoch(Box<LiveEpoch>),
    /// The session ended by itself (every port closed); [`LiveSession::stop`] gives the summary.
    Ended {
        /// Why.
        reason: String,
    },
}

/// Counters of a running session.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SessionStatus {
    /// The run file, once recording.
    pub recording: Option<PathBuf>,
    /// Bytes, reads, decoded samples and decode errors per device.
    pub stats: RecordStats,
    /// Attitude epochs written: uncalibrated, calibrated, filtered.
    pub attitudes: [u64; 3],
    /// The filter's counters (gating, initialisations), when it runs.
    pub filter: Option<FilterCounts>,
    /// Events dropped because the driver did not take them in time.
    pub events_dropped: u64,
    /// Messages the tap did not take (full or gone).
    pub tap_dropped: u64,
    /// Messages not recorded because the storage did not keep up (the run writer's queue was
    /// full; see [`RunWriter::dropped_messages`]); each stretch is also said on `/log`.
    pub write_dropped: u64,
}

/// What a finished session did.
#[derive(Clone, Debug, PartialEq)]
pub struct SessionSummary {
    /// The run file.
    pub output: PathBuf,
    /// The ports, by device.
    pub ports: Vec<PortInUse>,
    /// Why it ended.
    pub reason: String,
    /// Seconds from the start of recording to the end.
    pub wall_s: f64,
    /// The run clock ([`now_unix_ns`], ns) when the recording started (what the latencies'
    /// [`LatencyHistogram::max_at_ns`] are to be read against).
    pub recording_started_ns: i64,
    /// The final counters.
    pub status: SessionStatus,
    /// With [`SessionConfig::keep_latency`]: the epochs' latencies, last byte read → attitude
    /// written (µs), as a histogram of fixed size (quantiles to 1 %, exact maximum), of the
    /// bytes read once the recording started (earlier ones waited for the set-up).
    pub latency: LatencyHistogram,
    /// The first part of [`latency`](Self::latency): last byte read → the session's thread
    /// takes the bytes (the port thread's hand-over and the wait for the session's thread:
    /// on a loaded machine, the scheduler's).
    pub latency_waiting: LatencyHistogram,
    /// The second part: the bytes taken → attitude written (recording, alignment, QUEST, the
    /// filter, the attitude channels: the work of the attitude path itself).
    pub latency_processing: LatencyHistogram,
    /// Writing the run file failed mid-run (disk full, storage removed): what was said. The
    /// attitude went on; the file reads back up to the failure and has no summary.
    pub recording_failed: Option<String>,
}

// ---------------------------------------------------------------------------------------------
// The event queue: bounded, drops the oldest.

struct QueueInner {
    items: VecDeque<SessionEvent>,
    dropped: u64,
}

struct EventQueue {
    inner: Mutex<QueueInner>,
    ready: Condvar,
    capacity: usize,
}

impl EventQueue {
    fn new(capacity: usize) -> EventQueue {
        EventQueue {
            inner: Mutex::new(QueueInner {
                items: VecDeque::new(),
                dropped: 0,
            }),
            ready: Condvar::new(),
            capacity: capacity.max(1),
        }
    }

    fn lock(&self) -> MutexGuard<'_, QueueInner> {
        self.inner.lock().unwrap_or_else(|e| e.into_inner())
    }

    fn push(&self, e: SessionEvent) {
        let mut q = self.lock();
        if q.items.len() >= self.capacity {
            q.items.pop_front();
            q.dropped += 1;
        }
        q.items.push_back(e);
        drop(q);
        self.ready.notify_one();
    }

    fn pop(&self, timeout: Duration, finished: &AtomicBool) -> Option<SessionEvent> {
        let deadline = Instant::now() + timeout;
        let mut q = self.lock();
        loop {
            if let Some(e) = q.items.pop_front() {
                return Some(e);
            }
            let now = Instant::now();
            if now >= deadline || finished.load(Ordering::SeqCst) {
                return None;
            }
            q = match self.ready.wait_timeout(q, deadline - now) {
                Ok((g, _)) => g,
                Err(e) => e.into_inner().0,
            };
        }
    }

    fn dropped(&self) -> u64 {
        self.lock().dropped
    }
}

struct Shared {
    queue: EventQueue,
    status: Mutex<SessionStatus>,
    stop: AtomicBool,
    stop_reason: Mutex<Option<String>>,
    finished: AtomicBool,
    tap_dropped: Arc<AtomicU64>,
}

impl Shared {
    fn status(&self) -> MutexGuard<'_, SessionStatus> {
        self.status.lock().unwrap_or_else(|e| e.into_inner())
    }
}

/// A running live session. See the [module documentation](self).
pub struct LiveSession {
    shared: Arc<Shared>,
    thread: Option<JoinHandle<Result<SessionSummary, SessionError>>>,
    outcome: Option<Result<SessionSummary, SessionError>>,
    failure_reported: bool,
}

impl fmt::Debug for LiveSession {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("LiveSession")
            .field("status", &self.status())
            .finish_non_exhaustive()
    }
}

impl LiveSession {
    /// Checks the configuration and starts the session's thread, which detects, opens, sets
    /// up and records; returns at once. Errors after this point (a port that never opens)
    /// come from [`LiveSession::next_event`]. `detector` is needed when
    /// [`SessionConfig::detect`] is not empty.
    pub fn start(
        config: SessionConfig,
        opener: Arc<dyn PortOpener>,
        detector: Option<Arc<dyn Detector>>,
    ) -> Result<LiveSession, SessionError> {
        config.check()?;
        if !config.detect.is_empty() && detector.is_none() {
            return Err(SessionError::NoDetector);
        }
        let shared = Arc::new(Shared {
            queue: EventQueue::new(config.event_capacity),
            status: Mutex::new(SessionStatus::default()),
            stop: AtomicBool::new(false),
            stop_reason: Mutex::new(None),
            finished: AtomicBool::new(false),
            tap_dropped: Arc::new(AtomicU64::new(0)),
        });
        let s = Arc::clone(&shared);
        let thread = std::thread::Builder::new()
            .name("adsim live session".into())
            .spawn(move || {
                let r = run(config, opener, detector, &s);
                s.finished.store(true, Ordering::SeqCst);
                s.queue.ready.notify_all();
                r
            })
            .map_err(|e| SessionError::Thread(e.to_string()))?;
        Ok(LiveSession {
            shared,
            thread: Some(thread),
            outcome: None,
            failure_reported: false,
        })
    }

    /// The next event, waiting up to `timeout`. `Ok(None)`: nothing yet (or nothing any more,
    /// after the end). `Err`: the session failed (a port that never opened, a run file that
    /// cannot be written); it is over, the error is reported once.
    pub fn next_event(&mut self, timeout: Duration) -> Result<Option<SessionEvent>, SessionError> {
        if let Some(e) = self.shared.queue.pop(timeout, &self.shared.finished) {
            return Ok(Some(e));
        }
        if self.shared.finished.load(Ordering::SeqCst) {
            self.join();
            if !self.failure_reported && matches!(self.outcome, Some(Err(_))) {
                self.failure_reported = true;
                if let Some(Err(e)) = self.outcome.take() {
                    return Err(e);
                }
            }
        }
        Ok(None)
    }

    /// Counters now.
    pub fn status(&self) -> SessionStatus {
        let mut s = self.shared.status().clone();
        s.events_dropped = self.shared.queue.dropped();
        s.tap_dropped = self.shared.tap_dropped.load(Ordering::Relaxed);
        s
    }

    /// True once the session's thread has ended (stopped, failed, or every port closed).
    pub fn is_finished(&self) -> bool {
        self.shared.finished.load(Ordering::SeqCst)
    }

    /// Asks the session to end (`reason` goes into the run's `/log`); returns at once.
    pub fn request_stop(&self, reason: &str) {
        let mut r = self
            .shared
            .stop_reason
            .lock()
            .unwrap_or_else(|e| e.into_inner());
        if r.is_none() {
            *r = Some(reason.to_string());
        }
        self.shared.stop.store(true, Ordering::SeqCst);
    }

    /// Ends the session: the readers stop (each reads what is pending), the rest is recorded,
    /// the run file is closed. Events not yet taken stay readable with
    /// [`LiveSession::next_event`].
    pub fn stop(&mut self, reason: &str) -> Result<SessionSummary, SessionError> {
        self.request_stop(reason);
        self.join();
        match self.outcome.take() {
            Some(r) => r,
            None => Err(SessionError::AlreadyFailed),
        }
    }

    fn join(&mut self) {
        if let Some(t) = self.thread.take() {
            self.outcome = Some(match t.join() {
                Ok(r) => r,
                Err(_) => Err(SessionError::Thread("ended abnormally".into())),
            });
        }
    }
}

impl Drop for LiveSession {
    fn drop(&mut self) {
        if self.thread.is_some() {
            self.request_stop("session dropped");
            self.join();
        }
    }
}

/// The devices' names for people.
pub fn long_name(d: Device) -> &'static str {
    match d {
        Device::Mag => "HMR2300 magnetometer",
        Device::Imu => "IMU400 IMU",
        Device::Gps => "Z-12 GPS",
    }
}

// ---------------------------------------------------------------------------------------------
// The session's thread.

/// After the set-up is sent, how long reads may still carry the device's answers to it: the
/// HMR2300 answers within a few ms; the rest covers a loaded host's read latency.
const SETUP_REPLY_WINDOW_NS: i64 = 200_000_000;

/// How long the thread waits for port events before its housekeeping (silence, flush, stop).
const TICK: Duration = Duration::from_millis(50);

/// The shortest stretch of bytes decoding to nothing that the Z-12 is suspected of a wrong
/// baud rate after: four and a half periods of its once-a-second output. Its sentences come in
/// one burst a second (one read), so noise that spoils a burst's three sentences (7 of 181
/// bursts at 30 % garbage + 30 % line noise) leaves two periods between decoded sentences,
/// 2.000–2.03 s by the reads' stamps: exactly the default `silent_after`, which made the check
/// a race between the next burst and the housekeeping (every event batch, ~30 ms with three
/// devices; wider under load) that noise won now and then. Half a period clear of a whole
/// number of periods, read jitter cannot meet the threshold; four bursts lost in a row are
/// needed (0.039⁴ ≈ 2·10⁻⁶ a second at that noise), while a wrong rate, which decodes nothing,
/// is still reported within 5 s.
const Z12_UNDECODED_AFTER: Duration = Duration::from_millis(4500);

/// How long a device's bytes must decode to nothing before a wrong baud rate is suspected:
/// `silent_after`, and for the Z-12 at least [`Z12_UNDECODED_AFTER`] (the magnetometer and the
/// IMU send 20–50 frames a second: 2 s of them all spoilt is no noise).
fn undecoded_after(device: Device, silent_after: Duration) -> Duration {
    match device {
        Device::Gps => silent_after.max(Z12_UNDECODED_AFTER),
        Device::Mag | Device::Imu => silent_after,
    }
}

/// The person is told about messages the writer drops at most this often.
const WRITE_DROP_REPORT_INTERVAL: Duration = Duration::from_secs(10);

struct Role {
    device: Device,
    path: String,
    baud: u32,
    how: String,
    /// Set-up commands are sent after each open (so the device's answers are expected).
    setup: bool,
}

/// Per-device state of the loop.
#[derive(Default)]
struct DeviceState {
    connected: bool,
    last_data: Option<Instant>,
    silent_since: Option<Instant>,
    disconnected_at: Option<Instant>,
    /// The last read that decoded a sample (or the open).
    last_sample: Option<Instant>,
    /// Bytes read since then.
    bytes_since_sample: u64,
    /// Whether some of them were dropped by the decoder (garbage, not a quiet receiver).
    garbled_since_sample: bool,
    /// Since when bytes arrive that decode to nothing (reported).
    undecoded_since: Option<Instant>,
    /// When the set-up was last sent again (a silent or undecodable device).
    resetup_at: Option<Instant>,
    /// Looking for the device on other ports while its path is gone.
    rescan: RescanState,
}

/// A device whose port vanished, looked for on the ports that appeared beside it.
#[derive(Default)]
struct RescanState {
    /// The ports beside the path at the last open (and while the device was up): those
    /// were there before and are not this device under a new name.
    known: std::collections::BTreeSet<String>,
    /// The path given is a link (`/dev/serial/by-id/…`, a udev rule's name): it names its
    /// device and follows it, so a vanished link is waited for, never looked for elsewhere.
    link: bool,
    /// Ports found to hold another device: not tried again.
    not_ours: std::collections::BTreeSet<String>,
    /// A round is with the rescanning thread.
    in_flight: bool,
    /// No round before this.
    next: Option<Instant>,
    /// The candidates last said on `/log` (said again only when they change).
    logged: Vec<String>,
}

/// Ports tried in one round at most (each is listened to and probed in parallel).
const RESCAN_MAX_CANDIDATES: usize = 16;

/// How often the ports beside each port are listed (what is there while the device is on its
/// port is not the device; a name that vanishes while it is gone is forgotten).
const SIBLINGS_REFRESH: Duration = Duration::from_secs(1);

/// A round of looking for a device: its port index and the ports to try.
struct RescanRequest {
    port: usize,
    candidates: Vec<String>,
}

/// What a round found.
struct RescanResult {
    port: usize,
    findings: Vec<Finding>,
}

/// The thread that looks for vanished devices (detection blocks for seconds: not on the
/// session's thread). It ends when the session drops its request channel, after the round
/// under way; it is not joined, so a stop never waits for a round.
struct Rescanner {
    requests: std::sync::mpsc::Sender<RescanRequest>,
    results: Receiver<RescanResult>,
}

impl Rescanner {
    fn spawn(
        opener: Arc<dyn PortOpener>,
        detector: Arc<dyn Detector>,
        listen: Duration,
    ) -> Option<Rescanner> {
        let (requests, todo) = channel::<RescanRequest>();
        let (done, results) = channel::<RescanResult>();
        std::thread::Builder::new()
            .name("adsim live rescan".into())
            .spawn(move || {
                // Probing is not on the attitude path: never at the session's real-time
                // priority. (Failing leaves it where it was, which only costs latency.)
                let _ = sched::background();
                for r in todo {
                    let findings = detector.detect(opener.as_ref(), &r.candidates, listen);
                    if done
                        .send(RescanResult {
                            port: r.port,
                            findings,
                        })
                        .is_err()
                    {
                        break;
                    }
                }
            })
            .ok()?;
        Some(Rescanner { requests, results })
    }
}

/// The ports beside `path`.
fn siblings_of(path: &str) -> std::collections::BTreeSet<String> {
    crate::serial::port_siblings(path).into_iter().collect()
}

/// Where `path` leads (a link's target), if it exists.
fn resolve(path: &str) -> Option<String> {
    std::fs::canonicalize(path)
        .ok()
        .and_then(|p| p.to_str().map(str::to_string))
}

fn emit_log(shared: &Shared, level: LogLevel, message: String) {
    shared.queue.push(SessionEvent::Log { level, message });
}

fn stop_requested(shared: &Shared) -> bool {
    shared.stop.load(Ordering::SeqCst)
}

fn stop_reason(shared: &Shared) -> String {
    shared
        .stop_reason
        .lock()
        .unwrap_or_else(|e| e.into_inner())
        .clone()
        .unwrap_or_else(|| "stopped".into())
}

fn run(
    config: SessionConfig,
    opener: Arc<dyn PortOpener>,
    detector: Option<Arc<dyn Detector>>,
    shared: &Arc<Shared>,
) -> Result<SessionSummary, SessionError> {
    // This session's stamps start from the wall clock as it is now (see `anchor_run_clock`).
    crate::serial::anchor_run_clock();
    let mut early_log: Vec<(LogLevel, String)> = Vec::new();
    // Before the port readers are started: they inherit this thread's scheduling.
    if let Some(priority) = config.realtime_priority {
        match sched::realtime(priority) {
            Ok(()) => early_log.push((
                LogLevel::Info,
                format!("attitude path at real-time priority {priority} (SCHED_FIFO)"),
            )),
            Err(e) => early_log.push((
                LogLevel::Warning,
                format!("real-time priority {priority} refused ({e}): normal priority"),
            )),
        }
    }
    let mut roles = find_roles(
        &config,
        opener.as_ref(),
        detector.clone(),
        shared,
        &mut early_log,
    )?;
    roles.sort_by_key(|r| r.device.index());
    let cal = config.calibration.clone();
    let attitude_config = pipeline_config(&config.file, cal.clone());
    // The filter runs on calibrated sensors, as offline (`engine::attitude`): on raw ones a
    // magnetometer bias of 10 µT has it reject the field and lose heading.
    let filtered = match (config.filter, &cal) {
        (Some(filter), Some(_)) => {
            Some(FilteredAttitude::new(&attitude_config, filter).map_err(SessionError::Pipeline)?)
        }
        _ => None,
    };
    let pipeline = Pipeline::new(attitude_config).map_err(SessionError::Pipeline)?;

    // The ports.
    let (events_tx, events) = channel::<PortEvent>();
    let mut workers = Vec::new();
    for (i, r) in roles.iter_mut().enumerate() {
        let options = port_options(&config, r)?;
        r.setup = !options.setup.is_empty();
        let w = PortWorker::spawn(i, &r.path, Arc::clone(&opener), options, events_tx.clone())
            .map_err(SessionError::Spawn)?;
        emit_log(
            shared,
            LogLevel::Info,
            format!("{}: {} at {} baud", long_name(r.device), r.path, r.baud),
        );
        workers.push(w);
    }
    drop(events_tx);

    let pending = wait_for_opens(&config, &roles, &events, shared, &mut early_log)?;

    // The run file.
    let output = config.output.clone();
    // Made on a thread of its own that first lowers itself, so the writer's thread (which
    // compresses and writes) inherits normal scheduling at nice `WRITER_NICE` whatever this
    // thread runs at: a batch's compression never holds an epoch back.
    let (created, lowered) = std::thread::scope(|s| {
        s.spawn(|| {
            let lowered = sched::background();
            (RunWriter::create(&output), lowered)
        })
        .join()
    })
    .map_err(|_| SessionError::Thread("creating the run file's writer panicked".into()))?;
    if let Err(e) = lowered {
        early_log.push((
            LogLevel::Warning,
            format!("the run file's writer stays at the session's priority ({e})"),
        ));
    }
    let mut writer = created.map_err(|source| SessionError::Create {
        path: output.clone(),
        source,
    })?;
    // A full disk or a pulled USB stick stops the recording, not the attitude.
    writer.keep_going_on_storage_failure();
    if let Some(tap) = config.tap.clone() {
        let dropped = Arc::clone(&shared.tap_dropped);
        writer.set_tap(Some(Box::new(move |topic, log_time_ns, data| {
            let m = TapMessage {
                topic: topic.to_string(),
                log_time_ns: u64::try_from(log_time_ns).unwrap_or(0),
                data: data.to_vec(),
            };
            if let Err(TrySendError::Full(_) | TrySendError::Disconnected(_)) = tap.try_send(m) {
                dropped.fetch_add(1, Ordering::Relaxed);
            }
        })));
    }
    let mut rec = Recorder::new(writer, config.file.imu_config(), config.file.gps.pdop_limit);
    let mag_rate = mag_sample_rate(&config, &roles);
    rec.set_mag_sample_rate(mag_rate);
    write_header(
        &mut rec,
        &config,
        &roles,
        cal.as_ref(),
        &early_log,
        mag_rate,
    )?;
    let ports: Vec<PortInUse> = roles
        .iter()
        .map(|r| PortInUse {
            device: r.device,
            path: r.path.clone(),
            baud: r.baud,
            how: r.how.clone(),
        })
        .collect();
    shared.status().recording = Some(output.clone());
    shared.queue.push(SessionEvent::Recording {
        path: output.clone(),
        ports: ports.clone(),
    });

    let mut engine = Engine {
        shared: Arc::clone(shared),
        roles,
        rec,
        pipeline,
        filtered,
        states: Default::default(),
        attitudes: [0; 3],
        latency: LatencyHistogram::new(),
        latency_waiting: LatencyHistogram::new(),
        latency_processing: LatencyHistogram::new(),
        latency_from_ns: i64::MAX,
        keep_latency: config.keep_latency,
        sample_events: config.sample_events,
        storage_failure_reported: false,
        write_dropped_reported: (0, None),
        resetup: Vec::new(),
        rescanner: match (config.rescan_after, detector, config.listen_only) {
            (Some(_), Some(d), false) => {
                Rescanner::spawn(Arc::clone(&opener), d, config.detect_listen)
            }
            _ => None,
        },
        retarget: Vec::new(),
        siblings_refreshed: None,
        config: config.clone(),
    };
    let started = Instant::now();
    let recording_started_ns = now_unix_ns();
    engine.latency_from_ns = recording_started_ns;
    // Bytes read while the ports opened and the run file was set up waited for that, not for
    // the attitude path: their epochs are not counted in the latency.
    let keep_latency = std::mem::replace(&mut engine.keep_latency, false);
    for e in pending {
        engine.handle(e)?;
    }
    engine.keep_latency = keep_latency;
    let mut closed = 0usize;
    let reason = loop {
        if stop_requested(shared) {
            break stop_reason(shared);
        }
        match events.recv_timeout(TICK) {
            Ok(first) => {
                // The first event, then what is queued behind it, before the housekeeping.
                for e in std::iter::once(first).chain(events.try_iter()) {
                    if matches!(e, PortEvent::Closed { .. }) {
                        closed += 1;
                    }
                    engine.handle(e)?;
                }
            }
            Err(RecvTimeoutError::Timeout) => {}
            Err(RecvTimeoutError::Disconnected) => break "all ports closed".to_string(),
        }
        if closed >= workers.len() {
            break "all ports closed".to_string();
        }
        engine.housekeeping(started, config.silent_after)?;
        for port in engine.take_resetup() {
            if let Some(w) = workers.get(port) {
                w.command(PortCommand::Setup);
            }
        }
        for (port, path, options) in std::mem::take(&mut engine.retarget) {
            if let Some(w) = workers.get(port) {
                w.command(PortCommand::Retarget(path, Box::new(options)));
            }
        }
    };

    // Orderly end: ask every reader to stop (each reads what is pending, then says Closed)
    // and record what they hand over while they do, not after joining them one by one: the
    // last bytes' epochs then wait for the attitude path only (joining first held them up to
    // a read timeout per port, the largest latency of a session at 10×).
    for w in &workers {
        w.command(PortCommand::Close);
    }
    let deadline = Instant::now() + STOP_DRAIN;
    while closed < workers.len() {
        let left = deadline.saturating_duration_since(Instant::now());
        match events.recv_timeout(left) {
            Ok(e) => {
                if matches!(e, PortEvent::Closed { .. }) {
                    closed += 1;
                }
                engine.handle(e)?;
            }
            Err(_) => break,
        }
    }
    drop(workers);
    while let Ok(e) = events.try_recv() {
        engine.handle(e)?;
    }
    engine
        .rec
        .writer()
        .write_log(
            now_unix_ns(),
            LogLevel::Info,
            "adsim.live",
            &format!("run ended: {reason}"),
        )
        .map_err(|source| SessionError::Write {
            what: "writing /log",
            source,
        })?;
    engine.publish_status();
    let Engine {
        rec,
        latency,
        latency_waiting,
        latency_processing,
        ..
    } = engine;
    let recording_failed = match rec.finish() {
        Ok(_) => None,
        Err(e @ RunError::StorageFailed { .. }) => Some(e.to_string()),
        Err(source) => {
            return Err(SessionError::Finish {
                path: output.clone(),
                source,
            });
        }
    };
    let wall_s = started.elapsed().as_secs_f64();
    let mut status = shared.status().clone();
    status.events_dropped = shared.queue.dropped();
    status.tap_dropped = shared.tap_dropped.load(Ordering::Relaxed);
    if !stop_requested(shared) {
        shared.queue.push(SessionEvent::Ended {
            reason: reason.clone(),
        });
    }
    Ok(SessionSummary {
        output,
        ports,
        reason,
        wall_s,
        recording_started_ns,
        status,
        latency,
        latency_waiting,
        latency_processing,
        recording_failed,
    })
}

fn pipeline_config(file: &LiveConfig, calibration: Option<CalFile>) -> PipelineConfig {
    PipelineConfig {
        align: crate::engine::align::AlignConfig {
            site: file.site(),
            pdop_limit: file.gps.pdop_limit,
            ..crate::engine::align::AlignConfig::default()
        },
        weights: AttitudeWeights {
            mag: file.attitude.mag_weight,
            accel: file.attitude.accel_weight,
        },
        noise: SensorNoise {
            mag_nt: file.attitude.mag_noise_nt,
            accel_mps2: file.attitude.accel_noise_mps2,
            accel_dynamic_mps2: file.attitude.accel_dynamic_mps2,
        },
        reference_sigma: file.attitude.reference_sigma(),
        calibration,
        mag_body_from_sensor: body_from_sensor(file.mag.alignment_deg),
        accel_body_from_sensor: body_from_sensor(file.imu.alignment_deg),
    }
}

/// The roles given, then those detection finds (logged; a device found twice is not used twice).
fn find_roles(
    config: &SessionConfig,
    opener: &dyn PortOpener,
    detector: Option<Arc<dyn Detector>>,
    shared: &Shared,
    early_log: &mut Vec<(LogLevel, String)>,
) -> Result<Vec<Role>, SessionError> {
    let mut roles: Vec<Role> = config
        .ports
        .iter()
        .map(|p| Role {
            device: p.device,
            path: p.path.clone(),
            baud: config.baud(p.device),
            how: "given".into(),
            setup: false,
        })
        .collect();
    if config.detect.is_empty() {
        return Ok(roles);
    }
    let Some(detector) = detector else {
        return Err(SessionError::NoDetector);
    };
    emit_log(
        shared,
        LogLevel::Info,
        format!("detecting the devices on {}", config.detect.join(", ")),
    );
    for f in detector.detect(opener, &config.detect, config.detect_listen) {
        let (level, msg) = match f.device {
            Some((device, baud, how)) => {
                if let Some(r) = roles.iter().find(|r| r.device == device) {
                    (
                        LogLevel::Warning,
                        format!(
                            "{}: also a {} ({how}), already on {}: port not used",
                            f.path,
                            long_name(device),
                            r.path
                        ),
                    )
                } else {
                    let msg = format!("{}: {} ({how})", f.path, long_name(device));
                    roles.push(Role {
                        device,
                        path: f.path,
                        baud,
                        how,
                        setup: false,
                    });
                    (LogLevel::Info, msg)
                }
            }
            None => (
                LogLevel::Warning,
                format!("{}: no known device ({})", f.path, f.notes.join("; ")),
            ),
        };
        emit_log(shared, level, format!("detect: {msg}"));
        early_log.push((level, msg));
    }
    if roles.is_empty() {
        return Err(SessionError::NoDeviceFound {
            ports: config.detect.clone(),
        });
    }
    Ok(roles)
}

/// A device's set-up and poll, after each open (none when listening only).
fn port_options(config: &SessionConfig, r: &Role) -> Result<PortOptions, SessionError> {
    let mut options = PortOptions {
        baud: r.baud,
        ..PortOptions::default()
    };
    if config.listen_only {
        return Ok(options);
    }
    let setup_error = |device: Device| {
        move |e: &dyn fmt::Display| SessionError::Setup {
            device,
            reason: e.to_string(),
        }
    };
    match r.device {
        Device::Mag => {
            let err = setup_error(Device::Mag);
            let mag = config.file.mag_config().map_err(SessionError::Config)?;
            let mut commands = Vec::new();
            if r.baud != mag.baud {
                // Found at another baud: switch the unit, then the port.
                commands.extend(
                    mag.baud_commands()
                        .map_err(|e| err(&e))?
                        .as_slice()
                        .to_vec(),
                );
            }
            for c in &commands {
                let bytes = c.encode().map_err(|e| err(&e))?;
                options
                    .setup
                    .push(SetupStep::Send(bytes.as_bytes().to_vec()));
            }
            if r.baud != mag.baud {
                options.setup.push(SetupStep::SetBaud(mag.baud));
            }
            for c in mag.setup_commands().map_err(|e| err(&e))?.as_slice() {
                let bytes = c.encode().map_err(|e| err(&e))?;
                options
                    .setup
                    .push(SetupStep::Send(bytes.as_bytes().to_vec()));
            }
        }
        Device::Imu => {
            for c in imu_setup(config.file.imu_config().mode, true) {
                options.setup.push(SetupStep::Send(vec![c.byte()]));
            }
            options.poll = Some((
                vec![ImuCommand::GetPacket.byte()],
                Duration::from_secs_f64(1.0 / config.file.imu.poll_hz),
            ));
        }
        Device::Gps => {
            let err = setup_error(Device::Gps);
            let lines = crate::protocol::z12::command::default_setup(config.file.gps.receiver_port)
                .map_err(|e| err(&e))?;
            options.setup = lines
                .into_iter()
                .map(|l| SetupStep::Send(l.into_bytes()))
                .collect();
        }
    }
    Ok(options)
}

/// Every port open before the run file exists: a port that never opens is an error, not an
/// empty run. What arrives meanwhile is returned, to be handled once the file exists.
fn wait_for_opens(
    config: &SessionConfig,
    roles: &[Role],
    events: &Receiver<PortEvent>,
    shared: &Shared,
    early_log: &mut Vec<(LogLevel, String)>,
) -> Result<Vec<PortEvent>, SessionError> {
    let mut pending: Vec<PortEvent> = Vec::new();
    let mut opened = vec![false; roles.len()];
    let mut open_error: Vec<Option<String>> = vec![None; roles.len()];
    let open_deadline = Instant::now() + config.open_timeout;
    while opened.iter().any(|o| !o) {
        let not_open = || {
            roles
                .iter()
                .zip(&opened)
                .zip(&open_error)
                .filter(|((_, o), _)| !**o)
                .map(|((r, _), e)| NotOpen {
                    device: r.device,
                    path: r.path.clone(),
                    error: e.clone(),
                })
                .collect::<Vec<_>>()
        };
        if stop_requested(shared) {
            return Err(SessionError::StoppedBeforeOpen { ports: not_open() });
        }
        let now = Instant::now();
        if now >= open_deadline {
            return Err(SessionError::NotOpened {
                timeout: config.open_timeout,
                ports: not_open(),
            });
        }
        match events.recv_timeout((open_deadline - now).min(TICK)) {
            Ok(PortEvent::OpenFailed { port, error, .. }) => {
                if let Some(r) = roles.get(port) {
                    let msg = format!(
                        "{} on {}: cannot open: {error} (retrying for up to {} s)",
                        long_name(r.device),
                        r.path,
                        config.open_timeout.as_secs_f64()
                    );
                    emit_log(shared, LogLevel::Error, msg.clone());
                    early_log.push((LogLevel::Error, msg));
                }
                if let Some(e) = open_error.get_mut(port) {
                    *e = Some(error);
                }
            }
            Ok(e) => {
                if let PortEvent::Opened { port, .. } = &e
                    && let Some(o) = opened.get_mut(*port)
                {
                    *o = true;
                }
                pending.push(e);
            }
            Err(RecvTimeoutError::Timeout) => {}
            Err(RecvTimeoutError::Disconnected) => break,
        }
    }
    Ok(pending)
}

/// The HMR2300's sample rate when the session sets the unit up to stream at it (not when only
/// listening, nor polled): its decoder's plausibility bound is then the field's largest step
/// in one period of that rate.
fn mag_sample_rate(config: &SessionConfig, roles: &[Role]) -> Option<u16> {
    if !roles.iter().any(|r| r.device == Device::Mag && r.setup) {
        return None;
    }
    let mag = config.file.mag_config().ok()?;
    mag.continuous.then_some(mag.rate_hz)
}

fn write_header(
    rec: &mut Recorder,
    config: &SessionConfig,
    roles: &[Role],
    cal: Option<&CalFile>,
    early_log: &[(LogLevel, String)],
    mag_rate: Option<u16>,
) -> Result<(), SessionError> {
    let t0 = now_unix_ns();
    let mut meta = BTreeMap::new();
    meta.insert("source".to_string(), config.source.clone());
    meta.insert("version".to_string(), env!("CARGO_PKG_VERSION").to_string());
    for r in roles {
        meta.insert(
            format!("{}_port", r.device.name()),
            format!("{} at {} baud ({})", r.path, r.baud, r.how),
        );
    }
    meta.insert("listen_only".to_string(), config.listen_only.to_string());
    if let Some(rate) = mag_rate {
        // What `regenerate` tells the decoder, so /mag is decoded again as it was live.
        meta.insert(MAG_RATE_METADATA_KEY.to_string(), rate.to_string());
    }
    let write = |what| move |source| SessionError::Write { what, source };
    rec.put_metadata("run", &meta)
        .map_err(write("writing metadata"))?;
    let config_json = serde_json::to_value(&config.file).map_err(|e| SessionError::Attachment {
        name: "config.json",
        reason: e.to_string(),
    })?;
    rec.writer()
        .attach_json("config.json", t0, &config_json)
        .map_err(write("attaching config.json"))?;
    if let Some(c) = cal {
        let v = serde_json::to_value(c).map_err(|e| SessionError::Attachment {
            name: "cal.json",
            reason: e.to_string(),
        })?;
        rec.writer()
            .attach_json("cal.json", t0, &v)
            .map_err(write("attaching cal.json"))?;
    }
    for (level, msg) in early_log {
        rec.writer()
            .write_log(t0, *level, "adsim.live.detect", msg)
            .map_err(write("writing /log"))?;
    }
    Ok(())
}

/// The loop's state once the run file exists.
struct Engine {
    shared: Arc<Shared>,
    roles: Vec<Role>,
    rec: Recorder,
    pipeline: Pipeline,
    filtered: Option<FilteredAttitude>,
    states: [DeviceState; 3],
    attitudes: [u64; 3],
    latency: LatencyHistogram,
    latency_waiting: LatencyHistogram,
    latency_processing: LatencyHistogram,
    /// Bytes read before this (run clock, ns) waited for the set-up (the run file's creation
    /// and header), not for the attitude path: their epochs are not counted.
    latency_from_ns: i64,
    keep_latency: bool,
    sample_events: bool,
    storage_failure_reported: bool,
    /// Messages the writer had dropped when the person was last told, and when.
    write_dropped_reported: (u64, Option<Instant>),
    /// Ports whose set-up is to be run again (the loop tells their workers).
    resetup: Vec<usize>,
    /// Looks for devices whose port vanished ([`SessionConfig::rescan_after`]).
    rescanner: Option<Rescanner>,
    /// Ports whose reader is to move to another path (the loop tells their workers).
    retarget: Vec<(usize, String, PortOptions)>,
    /// When the ports beside each port were last listed.
    siblings_refreshed: Option<Instant>,
    /// The session's configuration (a moved port's set-up is built from it).
    config: SessionConfig,
}

fn writing(source: RunError) -> SessionError {
    SessionError::Write {
        what: "writing the run file",
        source,
    }
}

impl Engine {
    /// A line for the person watching and for `/log`.
    fn event_log(&mut self, level: LogLevel, msg: String) -> Result<(), SessionError> {
        self.rec
            .writer()
            .write_log(now_unix_ns(), level, "adsim.live", &msg)
            .map_err(|source| SessionError::Write {
                what: "writing /log",
                source,
            })?;
        emit_log(&self.shared, level, msg);
        Ok(())
    }

    /// A line for `/log` only.
    fn quiet_log(&mut self, msg: &str) -> Result<(), SessionError> {
        self.rec
            .writer()
            .write_log(now_unix_ns(), LogLevel::Info, "adsim.live", msg)
            .map_err(writing)
    }

    fn port(&self, device: Device, state: PortState) {
        self.shared.queue.push(SessionEvent::Port { device, state });
    }

    /// Silence, the flush promise, the status.
    fn housekeeping(
        &mut self,
        started: Instant,
        silent_after: Duration,
    ) -> Result<(), SessionError> {
        let now = Instant::now();
        let mut silent = Vec::new();
        for (port, r) in self.roles.iter().enumerate() {
            let s = &mut self.states[r.device.index()];
            if s.connected && s.silent_since.is_none() {
                let since = s.last_data.unwrap_or(started);
                if now.duration_since(since) >= silent_after {
                    s.silent_since = Some(since);
                    let mut msg = format!(
                        "{} on {}: silent for {:.1} s",
                        long_name(r.device),
                        r.path,
                        now.duration_since(since).as_secs_f64()
                    );
                    if r.setup {
                        // Switched off and on again, a device that needs a set-up is mute
                        // (the HMR2300 polled) or in its power-up mode (the IMU400's voltage
                        // mode): send it again, and again while the silence lasts.
                        msg.push_str(
                            "; sending its set-up again (it may have been switched off and on)",
                        );
                        s.resetup_at = Some(now);
                        self.resetup.push(port);
                    }
                    silent.push((LogLevel::Warning, msg));
                }
            } else if s.connected
                && r.setup
                && s.silent_since.is_some()
                && s.resetup_at
                    .is_some_and(|t| now.duration_since(t) >= 2 * silent_after)
            {
                s.resetup_at = Some(now);
                self.resetup.push(port);
            }
            // Bytes that decode to nothing: the port at another baud rate than the device
            // (a UART at the wrong rate reads framing garbage), or a device in another mode.
            if s.connected
                && s.undecoded_since.is_none()
                && s.bytes_since_sample > 0
                && s.garbled_since_sample
            {
                let since = s.last_sample.unwrap_or(started);
                if now.duration_since(since) >= undecoded_after(r.device, silent_after) {
                    s.undecoded_since = Some(since);
                    let mut msg = format!(
                        "{} on {}: {} bytes in {:.1} s and not one decoded: is the device at {} baud? (a wrong baud rate reads as garbage; detection finds the rate)",
                        long_name(r.device),
                        r.path,
                        s.bytes_since_sample,
                        now.duration_since(since).as_secs_f64(),
                        r.baud
                    );
                    if r.setup {
                        msg.push_str("; sending its set-up again");
                        s.resetup_at = Some(now);
                        self.resetup.push(port);
                    }
                    silent.push((LogLevel::Warning, msg));
                }
            }
        }
        for (level, msg) in silent {
            self.event_log(level, msg)?;
        }
        self.rescan(now)?;
        self.rec
            .writer()
            .poll_flush()
            .map_err(|source| SessionError::Write {
                what: "flushing the run file",
                source,
            })?;
        if let Some(step_ns) = crate::serial::take_clock_step() {
            self.event_log(
                LogLevel::Warning,
                format!(
                    "host clock stepped {} by {:.3} s; the run's stamps stay on the monotonic clock",
                    if step_ns > 0 { "forwards" } else { "backwards" },
                    step_ns.unsigned_abs() as f64 / 1e9
                ),
            )?;
        }
        if !self.storage_failure_reported
            && let Some((reason, _)) = self.rec.writer().storage_failure()
        {
            let msg = format!(
                "recording stopped: {reason}; attitude goes on (the file reads back up to here)"
            );
            self.storage_failure_reported = true;
            self.event_log(LogLevel::Error, msg)?;
        }
        let dropped = self.rec.writer().dropped_messages();
        let (reported, at) = self.write_dropped_reported;
        if dropped > reported && at.is_none_or(|t| t.elapsed() >= WRITE_DROP_REPORT_INTERVAL) {
            // The writer says each stretch on /log itself; this is for the person watching.
            emit_log(
                &self.shared,
                LogLevel::Warning,
                format!(
                    "recording falls behind the storage: {} messages not recorded so far ({} since the last report); attitude goes on",
                    dropped,
                    dropped - reported
                ),
            );
            self.write_dropped_reported = (dropped, Some(Instant::now()));
        }
        self.publish_status();
        Ok(())
    }

    /// Vanished ports: hands the ports that appeared beside them to the rescanning thread,
    /// and moves a port whose device was found on one of them.
    fn rescan(&mut self, now: Instant) -> Result<(), SessionError> {
        let (Some(after), Some(rescanner)) = (self.config.rescan_after, self.rescanner.as_ref())
        else {
            return Ok(());
        };
        let results: Vec<RescanResult> = rescanner.results.try_iter().collect();
        if self
            .siblings_refreshed
            .is_none_or(|t| now.duration_since(t) >= SIBLINGS_REFRESH)
        {
            self.siblings_refreshed = Some(now);
            for r in &self.roles {
                let s = &mut self.states[r.device.index()];
                if s.rescan.link {
                    continue;
                }
                let current = siblings_of(&r.path);
                if s.connected {
                    // While the device is on its port, what appears beside it is not it.
                    s.rescan.known = current;
                } else {
                    // A name that vanishes and comes back is new (numbers are reused).
                    s.rescan.known.retain(|k| current.contains(k));
                    s.rescan.not_ours.retain(|k| current.contains(k));
                }
            }
        }
        let mut requests = Vec::new();
        let mut said = Vec::new();
        // Every path in use by the other ports, as given and as resolved.
        let ours: Vec<(usize, Option<String>, String)> = self
            .roles
            .iter()
            .enumerate()
            .map(|(i, r)| (i, resolve(&r.path), r.path.clone()))
            .collect();
        for (port, r) in self.roles.iter().enumerate() {
            let s = &mut self.states[r.device.index()];
            if s.connected || s.rescan.in_flight || s.rescan.link {
                continue;
            }
            let Some(gone) = s.disconnected_at else {
                continue;
            };
            if now.duration_since(gone) < after || s.rescan.next.is_some_and(|t| now < t) {
                continue;
            }
            if resolve(&r.path).is_some() {
                // The path is there (again): the reader reopens it.
                continue;
            }
            let candidates: Vec<String> = siblings_of(&r.path)
                .into_iter()
                .filter(|c| !s.rescan.known.contains(c) && !s.rescan.not_ours.contains(c))
                .filter(|c| {
                    let rc = resolve(c);
                    !ours
                        .iter()
                        .any(|(i, op, p)| *i != port && (p == c || (op.is_some() && *op == rc)))
                })
                .take(RESCAN_MAX_CANDIDATES)
                .collect();
            s.rescan.next = Some(now + after);
            if candidates.is_empty() {
                continue;
            }
            if candidates != s.rescan.logged {
                s.rescan.logged = candidates.clone();
                said.push(format!(
                    "{} on {}: the port is gone; looking for the device on the ports that appeared beside it: {}",
                    long_name(r.device),
                    r.path,
                    candidates.join(", ")
                ));
            }
            s.rescan.in_flight = true;
            requests.push(RescanRequest { port, candidates });
        }
        for r in requests {
            // A thread that has ended finds nothing: the port waits for its old path.
            let _ = rescanner.requests.send(r);
        }
        for msg in said {
            self.event_log(LogLevel::Info, msg)?;
        }
        for res in results {
            self.rescanned(now, after, res)?;
        }
        Ok(())
    }

    /// A round's findings for one port.
    fn rescanned(
        &mut self,
        now: Instant,
        after: Duration,
        res: RescanResult,
    ) -> Result<(), SessionError> {
        let Some(r) = self.roles.get(res.port) else {
            return Ok(());
        };
        let device = r.device;
        let s = &mut self.states[device.index()];
        s.rescan.in_flight = false;
        s.rescan.next = Some(now + after);
        let mut found = None;
        let mut others = Vec::new();
        for f in res.findings {
            match f.device {
                Some((d, baud, how)) if d == device && found.is_none() => {
                    found = Some((f.path, baud, how));
                }
                Some((d, _, _)) if d == device => {}
                Some((d, _, _)) => {
                    s.rescan.not_ours.insert(f.path.clone());
                    others.push(format!("{} holds a {}", f.path, long_name(d)));
                }
                None => {}
            }
        }
        // Back by itself meanwhile (its old path returned): nothing to move.
        let back = s.connected;
        for o in others {
            self.quiet_log(&format!("{}: {o}, not tried again", long_name(device)))?;
        }
        let Some((path, baud, how)) = found.filter(|_| !back) else {
            return Ok(());
        };
        let Some(r) = self.roles.get_mut(res.port) else {
            return Ok(());
        };
        let old = std::mem::replace(&mut r.path, path.clone());
        r.baud = baud;
        r.how = format!("found again: {how}");
        match port_options(&self.config, r) {
            Ok(options) => {
                r.setup = !options.setup.is_empty();
                self.retarget.push((res.port, path.clone(), options));
                self.event_log(
                    LogLevel::Info,
                    format!(
                        "{}: found again on {path} ({how}); it was on {old}, which is gone",
                        long_name(device)
                    ),
                )
            }
            Err(e) => {
                r.path = old;
                self.event_log(
                    LogLevel::Error,
                    format!(
                        "{}: found on {path} ({how}) but not moved there: {e}",
                        long_name(device)
                    ),
                )
            }
        }
    }

    /// The ports whose set-up is to be sent again; their answers are expected from now on
    /// (until the worker says the set-up is done), not decode errors.
    fn take_resetup(&mut self) -> Vec<usize> {
        let ports = std::mem::take(&mut self.resetup);
        for &port in &ports {
            if let Some(r) = self.roles.get(port) {
                self.rec.expect_setup_replies(r.device, Some(i64::MAX));
            }
        }
        ports
    }

    fn publish_status(&self) {
        let mut s = self.shared.status();
        s.stats = self.rec.stats().clone();
        s.attitudes = self.attitudes;
        s.filter = self.filtered.as_ref().map(FilteredAttitude::counts);
        s.write_dropped = self.rec.run_writer().dropped_messages();
    }

    fn handle(&mut self, e: PortEvent) -> Result<(), SessionError> {
        let port = e.port();
        let Some((device, path)) = self.roles.get(e.port()).map(|r| (r.device, r.path.clone()))
        else {
            return Ok(());
        };
        let name = long_name(device);
        let i = device.index();
        match e {
            PortEvent::Data { t_ns, bytes, .. } => {
                let state = &mut self.states[i];
                state.last_data = Some(Instant::now());
                if let Some(since) = state.silent_since.take() {
                    let mut msg = format!(
                        "{name} on {path}: data again after {:.1} s",
                        since.elapsed().as_secs_f64()
                    );
                    if self.roles.get(port).is_some_and(|r| r.setup) {
                        // Back from a power cycle it is in its power-up state.
                        msg.push_str("; sending its set-up again");
                        self.resetup.push(port);
                        state.resetup_at = Some(Instant::now());
                    }
                    // What it sends from now on is judged afresh (a start-up text is no
                    // sign of a wrong baud rate).
                    state.last_sample = Some(Instant::now());
                    state.bytes_since_sample = 0;
                    state.garbled_since_sample = false;
                    self.event_log(LogLevel::Info, msg)?;
                }
                let dropped = |st: &RecordStats| st.decode_errors[i] + st.not_errors[i];
                let dropped_before = dropped(self.rec.stats());
                let frames_before = self.rec.frames(device);
                let samples = self.data(device, t_ns, &bytes)?;
                // Decoding: samples, or on the Z-12 a sentence that passed its checksum (a fix
                // needs several; line noise that spoils one sentence a second can keep fixes
                // from completing for seconds while the rate is right).
                let decoding = samples > 0
                    || (device == Device::Gps && self.rec.frames(device) > frames_before);
                // Garbage: bytes the decoder dropped, or, on the Z-12's NMEA (printable
                // ASCII; its decoder holds a stretch of garbage until the next sentence), a
                // byte that no sentence has.
                let garbled = dropped(self.rec.stats()) > dropped_before
                    || (device == Device::Gps
                        && bytes
                            .iter()
                            .any(|&b| b >= 0x80 || (b < 0x20 && b != b'\r' && b != b'\n')));
                let state = &mut self.states[i];
                if decoding {
                    state.last_sample = Some(Instant::now());
                    state.bytes_since_sample = 0;
                    state.garbled_since_sample = false;
                    if let Some(since) = state.undecoded_since.take() {
                        let msg = format!(
                            "{name} on {path}: decoding again after {:.1} s",
                            since.elapsed().as_secs_f64()
                        );
                        self.event_log(LogLevel::Info, msg)?;
                    }
                } else {
                    state.bytes_since_sample += bytes.len() as u64;
                    state.garbled_since_sample |= garbled;
                }
            }
            PortEvent::Sent { t_ns, bytes, .. } => {
                self.rec.tx(device, t_ns, &bytes).map_err(writing)?;
            }
            PortEvent::Opened { reopen, .. } => {
                let state = &mut self.states[i];
                state.connected = true;
                state.last_data = Some(Instant::now());
                state.last_sample = Some(Instant::now());
                state.bytes_since_sample = 0;
                state.garbled_since_sample = false;
                state.undecoded_since = None;
                let gap = state.disconnected_at.take();
                // What is beside the port now was there before any later outage.
                state.rescan.known = siblings_of(&path);
                state.rescan.link =
                    std::fs::symlink_metadata(&path).is_ok_and(|m| m.file_type().is_symlink());
                state.rescan.logged.clear();
                self.port(device, PortState::Up);
                self.rec.port_opened(device);
                if self.roles.get(e.port()).is_some_and(|r| r.setup) {
                    self.rec.expect_setup_replies(device, Some(i64::MAX));
                }
                if reopen {
                    let gap = gap.map(|t| t.elapsed().as_secs_f64()).unwrap_or(0.0);
                    self.event_log(
                        LogLevel::Info,
                        format!("{name} on {path}: reopened after {gap:.1} s"),
                    )?;
                } else {
                    self.quiet_log(&format!("{name} on {path}: opened"))?;
                }
            }
            PortEvent::OpenFailed { error, .. } => {
                self.port(device, PortState::Down);
                self.event_log(
                    LogLevel::Error,
                    format!("{name} on {path}: cannot open: {error} (retrying)"),
                )?;
            }
            PortEvent::Disconnected { error, .. } => {
                let state = &mut self.states[i];
                state.connected = false;
                state.silent_since = None;
                state.disconnected_at = Some(Instant::now());
                self.port(device, PortState::Down);
                self.event_log(
                    LogLevel::Error,
                    format!("{name} on {path}: disconnected: {error} (reopening)"),
                )?;
            }
            PortEvent::Discarded { bytes, .. } => {
                self.event_log(
                    LogLevel::Info,
                    format!(
                        "{name} on {path}: {bytes} bytes received before the port was opened discarded (stale)"
                    ),
                )?;
            }
            PortEvent::BaudFailed { baud, error, .. } => {
                self.event_log(
                    LogLevel::Error,
                    format!("{name} on {path}: cannot switch the port to {baud} baud: {error}"),
                )?;
            }
            PortEvent::SetupDone { t_ns, .. } => {
                self.rec
                    .expect_setup_replies(device, Some(t_ns.saturating_add(SETUP_REPLY_WINDOW_NS)));
                self.quiet_log(&format!("{name} on {path}: set-up sent"))?;
            }
            PortEvent::Closed { .. } => {}
        }
        Ok(())
    }

    /// Bytes read: recorded raw and decoded, then attitude for every epoch they close. Returns
    /// the number of samples they decoded to.
    fn data(&mut self, device: Device, t_ns: i64, bytes: &[u8]) -> Result<usize, SessionError> {
        let taken_ns = if self.keep_latency { now_unix_ns() } else { 0 };
        let decoded: Vec<Recorded> = self.rec.rx(device, t_ns, bytes).map_err(writing)?.to_vec();
        let samples = decoded.len();
        let mut outputs: Vec<AttitudeOutput> = Vec::new();
        for d in decoded {
            match &d {
                Recorded::Mag { t_ns, msg } => {
                    outputs.extend(self.pipeline.push_mag(*t_ns, msg.field_nt));
                }
                Recorded::Imu { t_ns, msg } => outputs.extend(self.pipeline.push_imu(
                    *t_ns,
                    msg.specific_force_mps2,
                    msg.rate_rps,
                )),
                Recorded::Fix { t_ns, fix } => self.pipeline.push_fix(*t_ns, fix),
            }
            while let Some(o) = self.pipeline.pop_output() {
                outputs.push(o);
            }
            if self.sample_events || matches!(d, Recorded::Fix { .. }) {
                self.shared.queue.push(SessionEvent::Sample(d));
            }
        }
        let n = outputs.len();
        for o in outputs {
            let filtered = self.attitude(&o)?;
            self.shared
                .queue
                .push(SessionEvent::Epoch(Box::new(LiveEpoch {
                    output: o,
                    filtered,
                })));
        }
        if self.keep_latency && n > 0 && t_ns >= self.latency_from_ns {
            let done_ns = now_unix_ns();
            let us = |from: i64, to: i64| to.saturating_sub(from) as f64 / 1e3;
            let n = n as u64;
            self.latency.record_n_at(us(t_ns, done_ns), n, t_ns);
            self.latency_waiting
                .record_n_at(us(t_ns, taken_ns), n, t_ns);
            self.latency_processing
                .record_n_at(us(taken_ns, done_ns), n, t_ns);
        }
        Ok(samples)
    }

    /// Writes an epoch's attitude channels; returns the filter's epoch.
    fn attitude(&mut self, o: &AttitudeOutput) -> Result<Option<FilteredEpoch>, SessionError> {
        let t = o.epoch.t_ns;
        let filtered = match self.filtered.as_mut().map(|f| f.push(&o.epoch)) {
            None => None,
            Some(Ok(f)) => Some(f),
            Some(Err(e)) => {
                self.event_log(LogLevel::Warning, format!("filter: epoch skipped: {e}"))?;
                None
            }
        };
        if let Some(why) = filtered.as_ref().and_then(|f| f.reinit) {
            self.event_log(LogLevel::Info, format!("filter re-initialised: {why:?}"))?;
        }
        let w = self.rec.writer();
        // The filtered attitude first: /tf follows it from its first epoch on.
        let filtered = filtered.filter(|f| f.estimate.is_some());
        if let Some(m) = filtered.as_ref().and_then(FilteredEpoch::to_message) {
            w.write_attitude(AttitudeKind::Filtered, t, &m)
                .map_err(writing)?;
            self.attitudes[2] += 1;
        }
        if let Ok(est) = &o.uncalibrated {
            w.write_attitude(
                AttitudeKind::Uncalibrated,
                t,
                &est.to_message(&o.epoch.flags),
            )
            .map_err(writing)?;
            self.attitudes[0] += 1;
        }
        if let Some(Ok(est)) = &o.calibrated {
            w.write_attitude(AttitudeKind::Calibrated, t, &est.to_message(&o.epoch.flags))
                .map_err(writing)?;
            self.attitudes[1] += 1;
        }
        Ok(filtered)
    }
}

/// The scheduling of the session's threads (Linux; elsewhere what the `thread-priority` crate
/// offers). A thread's policy and nice value are its own and are inherited by the threads it
/// starts.
mod sched {
    use thread_priority::{
        NormalThreadSchedulePolicy, RealtimeThreadSchedulePolicy, ThreadPriority,
        ThreadPriorityValue, ThreadSchedulePolicy,
    };

    /// This thread under `SCHED_FIFO` at `priority` (1–99).
    pub(super) fn realtime(priority: u8) -> Result<(), String> {
        let value = ThreadPriorityValue::try_from(priority.clamp(1, 99))?;
        thread_priority::set_thread_priority_and_policy(
            thread_priority::thread_native_id(),
            ThreadPriority::Crossplatform(value),
            ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::Fifo),
        )
        .map_err(|e| format!("{e:?}"))
    }

    /// This thread under `SCHED_OTHER` at nice [`super::WRITER_NICE`] (always allowed: it
    /// only lowers the priority).
    pub(super) fn background() -> Result<(), String> {
        // The crate maps 0–99 onto nice 19…−20; 22 is nice 10 (checked by the tests).
        let value = ThreadPriorityValue::try_from(22u8)?;
        thread_priority::set_thread_priority_and_policy(
            thread_priority::thread_native_id(),
            ThreadPriority::Crossplatform(value),
            ThreadSchedulePolicy::Normal(NormalThreadSchedulePolicy::Other),
        )
        .map_err(|e| format!("{e:?}"))
    }

    #[cfg(all(test, target_os = "linux"))]
    mod tests {
        #![allow(clippy::unwrap_used, clippy::expect_used)]

        /// (nice, policy) of the calling thread, from `/proc/thread-self/stat` (fields 19 and
        /// 41; the command name in parentheses may hold spaces).
        pub(crate) fn nice_and_policy() -> (i32, u32) {
            let stat = std::fs::read_to_string("/proc/thread-self/stat").unwrap();
            let after = &stat[stat.rfind(')').unwrap() + 2..];
            let f: Vec<&str> = after.split(' ').collect();
            (f[16].parse().unwrap(), f[38].parse().unwrap())
        }

        #[test]
        fn the_background_thread_runs_at_the_writers_nice_and_passes_it_on() {
            std::thread::spawn(|| {
                super::background().unwrap();
                assert_eq!(nice_and_policy(), (super::super::WRITER_NICE, 0));
                let child = std::thread::spawn(nice_and_policy).join().unwrap();
                assert_eq!(child, (super::super::WRITER_NICE, 0));
            })
            .join()
            .unwrap();
        }

        #[test]
        fn a_realtime_thread_is_fifo_and_its_background_child_is_not() {
            std::thread::spawn(|| {
                if super::realtime(10).is_err() {
                    // Not permitted here (no root, no CAP_SYS_NICE, no RLIMIT_RTPRIO).
                    return;
                }
                assert_eq!(nice_and_policy().1, 1, "SCHED_FIFO");
                assert_eq!(std::thread::spawn(nice_and_policy).join().unwrap().1, 1);
                let lowered = std::thread::spawn(|| {
                    super::background().unwrap();
                    nice_and_policy()
                });
                assert_eq!(lowered.join().unwrap(), (super::super::WRITER_NICE, 0));
            })
            .join()
            .unwrap();
        }
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::expect_used)]
    use super::*;

    #[test]
    fn the_queue_drops_its_oldest_event_when_full_and_counts_it() {
        let q = EventQueue::new(2);
        let done = AtomicBool::new(false);
        for k in 0..5 {
            q.push(SessionEvent::Log {
                level: LogLevel::Info,
                message: k.to_string(),
            });
        }
        assert_eq!(q.dropped(), 3);
        let texts: Vec<String> = std::iter::from_fn(|| q.pop(Duration::ZERO, &done))
            .map(|e| match e {
                SessionEvent::Log { message, .. } => message,
                _ => unreachable!(),
            })
            .collect();
        assert_eq!(texts, ["3", "4"]);
    }

    #[test]
    fn a_bad_configuration_is_a_typed_error_before_any_thread() {
        let mut c = SessionConfig::new(Vec::new(), PathBuf::from("x.mcap"));
        assert!(matches!(
            LiveSession::start(c.clone(), Arc::new(crate::serial::SystemOpener), None),
            Err(SessionError::NoPorts)
        ));
        c.ports = vec![
            PortRole {
                device: Device::Mag,
                path: "/dev/a".into(),
            },
            PortRole {
                device: Device::Imu,
                path: "/dev/a".into(),
            },
        ];
        assert!(matches!(c.check(), Err(SessionError::PortTwice { .. })));
        c.ports.truncate(1);
        c.open_timeout = Duration::ZERO;
        let e = c.check().unwrap_err().to_string();
        assert!(e.contains("open_timeout"), "{e}");
        c.open_timeout = Duration::from_secs(1);
        c.detect = vec!["/dev/b".into()];
        assert!(matches!(
            LiveSession::start(c, Arc::new(crate::serial::SystemOpener), None),
            Err(SessionError::NoDetector)
        ));
    }
}
