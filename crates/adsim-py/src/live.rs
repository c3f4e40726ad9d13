//! `adsim.live`: the live session of `adsim_io::engine::session` from Python: an iterator of
//! attitude epochs while it records the run, stoppable, the GIL released while it waits.

use std::path::PathBuf;
use std::sync::{Mutex, MutexGuard};
use std::time::{Duration, Instant};

use adsim_core::math::Matrix3;
use adsim_io::calfile::CalFile;
use adsim_io::engine::filtered::FilteredEpoch;
use adsim_io::engine::session::{
    LiveEpoch, LiveSession, PortRole, SessionConfig, SessionError, SessionEvent, SessionStatus,
    SessionSummary,
};
use adsim_io::engine::session_config::{LiveConfig, SiteSection};
use adsim_io::pipeline::{AttitudeEstimate, flag_names};
use adsim_io::run::Device;
use adsim_io::serial::SystemOpener;
use pyo3::exceptions::PyStopIteration;
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::convert::to_numpy;
use crate::error::{BindError, BindResult, Exc};

pub(crate) fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<PyLiveSession>()?;
    m.add_class::<PyLiveEpoch>()?;
    m.add_class::<PyLiveAttitude>()?;
    m.add_function(wrap_pyfunction!(live, m)?)?;
    Ok(())
}

/// How long one wait without the GIL lasts before Python's signals (Ctrl-C) are checked.
const WAIT_SLICE: Duration = Duration::from_millis(100);
/// Log lines kept for `LiveSession.log`.
const LOG_LINES: usize = 1000;

/// The error and its causes, each said once.
fn chain(e: &dyn std::error::Error) -> String {
    let mut out = e.to_string();
    let mut cause = e.source();
    while let Some(c) = cause {
        let text = c.to_string();
        if !out.contains(&text) {
            out.push_str(": ");
            out.push_str(&text);
        }
        cause = c.source();
    }
    out
}

fn session_error(e: &SessionError) -> BindError {
    let message = chain(e);
    match e {
        SessionError::Config(_)
        | SessionError::Setting { .. }
        | SessionError::NoPorts
        | SessionError::PortTwice { .. }
        | SessionError::DeviceTwice { .. }
        | SessionError::ListenOnlyDetect { .. }
        | SessionError::NoDetector
        | SessionError::Pipeline(_)
        | SessionError::Filter(_) => BindError::value(message),
        _ => BindError::adsim(Exc::Adsim, message),
    }
}

/// One attitude solution of a live epoch (QUEST uncalibrated or calibrated, or the filter).
#[pyclass(name = "LiveAttitude", module = "adsim", frozen)]
pub(crate) struct PyLiveAttitude {
    /// (4,) float64: w, x, y, z of ``ned_from_body``, w >= 0.
    #[pyo3(get)]
    q: Py<PyAny>,
    /// Roll, degrees, (-180, 180].
    #[pyo3(get)]
    roll_deg: f64,
    /// Pitch, degrees, [-90, 90].
    #[pyo3(get)]
    pitch_deg: f64,
    /// Heading, degrees, [0, 360) clockwise from true north.
    #[pyo3(get)]
    heading_deg: f64,
    /// (3,) float64: 1-sigma of roll, pitch, heading, degrees.
    #[pyo3(get)]
    std_deg: Py<PyAny>,
    /// (3, 3) float64: covariance of the body-frame attitude error angle, rad^2.
    #[pyo3(get)]
    covariance: Py<PyAny>,
    /// Filtered only: this epoch's accelerometer update was gated out (False otherwise).
    #[pyo3(get)]
    rejected_accel: bool,
    /// Filtered only: this epoch's magnetometer update was gated out or judged disturbed.
    #[pyo3(get)]
    rejected_mag: bool,
}

#[pymethods]
impl PyLiveAttitude {
    fn __repr__(&self) -> String {
        format!(
            "LiveAttitude(roll_deg={:.3}, pitch_deg={:.3}, heading_deg={:.3})",
            self.roll_deg, self.pitch_deg, self.heading_deg
        )
    }
}

fn cov_rows(p: &Matrix3<f64>) -> Vec<f64> {
    (0..3)
        .flat_map(|i| (0..3).map(move |j| p[(i, j)]))
        .collect()
}

struct Solution {
    q: [f64; 4],
    euler_deg: [f64; 3],
    std_deg: [f64; 3],
    covariance: Vec<f64>,
    rejected: [bool; 2],
}

impl Solution {
    fn quest(e: &AttitudeEstimate) -> Solution {
        Solution {
            q: e.quaternion_wxyz(),
            euler_deg: e.euler_deg(),
            std_deg: e.euler_std_rad.map(f64::to_degrees),
            covariance: cov_rows(&e.covariance_rad2),
            rejected: [false; 2],
        }
    }

    fn filtered(f: &FilteredEpoch) -> Option<Solution> {
        let mut s = Solution::quest(f.estimate.as_ref()?);
        s.rejected = [f.rejected_accel, f.rejected_mag];
        Some(s)
    }

    fn to_py(&self, py: Python<'_>) -> PyResult<Py<PyLiveAttitude>> {
        Py::new(
            py,
            PyLiveAttitude {
                q: to_numpy(py, &[4], self.q.to_vec())?.unbind(),
                roll_deg: self.euler_deg[0],
                pitch_deg: self.euler_deg[1],
                heading_deg: self.euler_deg[2],
                std_deg: to_numpy(py, &[3], self.std_deg.to_vec())?.unbind(),
                covariance: to_numpy(py, &[3, 3], self.covariance.clone())?.unbind(),
                rejected_accel: self.rejected[0],
                rejected_mag: self.rejected[1],
            },
        )
    }
}

/// One epoch of a live session: the IMU sample's time and the attitude solutions.
#[pyclass(name = "LiveEpoch", module = "adsim", frozen)]
pub(crate) struct PyLiveEpoch {
    /// Epoch time: the IMU sample's receive time, ns since the Unix epoch (UTC).
    #[pyo3(get)]
    t_ns: i64,
    /// QUEST from the uncalibrated sensors (None where it has no solution).
    #[pyo3(get)]
    uncalibrated: Option<Py<PyLiveAttitude>>,
    /// QUEST from the calibrated sensors (None without a calibration).
    #[pyo3(get)]
    calibrated: Option<Py<PyLiveAttitude>>,
    /// The gyro-aided filter (None until it has initialised, or with ``filter=False``).
    #[pyo3(get)]
    filtered: Option<Py<PyLiveAttitude>>,
    /// Conditions of the epoch: ``no_usable_fix``, ``site_reference``, ``stale_fix``.
    #[pyo3(get)]
    flags: Vec<&'static str>,
}

#[pymethods]
impl PyLiveEpoch {
    /// Epoch time, seconds since the Unix epoch (UTC).
    #[getter]
    fn t(&self) -> f64 {
        self.t_ns as f64 * 1e-9
    }

    /// The best solution there is: filtered, else calibrated, else uncalibrated (or None).
    #[getter]
    fn best(&self, py: Python<'_>) -> Option<Py<PyLiveAttitude>> {
        self.filtered
            .as_ref()
            .or(self.calibrated.as_ref())
            .or(self.uncalibrated.as_ref())
            .map(|a| a.clone_ref(py))
    }

    fn __repr__(&self) -> String {
        format!(
            "LiveEpoch(t_ns={}, calibrated={}, filtered={})",
            self.t_ns,
            self.calibrated.is_some(),
            self.filtered.is_some()
        )
    }
}

fn epoch_to_py(py: Python<'_>, e: &LiveEpoch) -> PyResult<PyLiveEpoch> {
    let o = &e.output;
    let uncalibrated = match &o.uncalibrated {
        Ok(est) => Some(Solution::quest(est).to_py(py)?),
        Err(_) => None,
    };
    let calibrated = match &o.calibrated {
        Some(Ok(est)) => Some(Solution::quest(est).to_py(py)?),
        _ => None,
    };
    let filtered = match e.filtered.as_ref().and_then(Solution::filtered) {
        Some(f) => Some(f.to_py(py)?),
        None => None,
    };
    Ok(PyLiveEpoch {
        t_ns: o.epoch.t_ns,
        uncalibrated,
        calibrated,
        filtered,
        flags: flag_names(&o.epoch.flags),
    })
}

struct Inner {
    session: LiveSession,
    log: Vec<String>,
    summary: Option<SessionSummary>,
}

impl Inner {
    fn keep_log(&mut self, message: String) {
        if self.log.len() >= LOG_LINES {
            self.log.remove(0);
        }
        self.log.push(message);
    }
}

/// What one wait without the GIL gave.
enum Got {
    Epoch(Box<LiveEpoch>),
    Recording,
    Nothing,
    Ended,
}

/// A running live session (see :func:`live`).
///
/// Iterating gives a :class:`LiveEpoch` per epoch (the IMU's rate) until the session ends;
/// each wait releases the GIL and lets Ctrl-C through. The session records on its own thread,
/// so a slow loop never stalls the recording: when more than ``buffer`` events wait, the oldest
/// are dropped (counted in ``status["events_dropped"]``) and the loop sees the latest epochs.
/// Used as a context manager it stops on exit.
#[pyclass(name = "LiveSession", module = "adsim", frozen)]
pub(crate) struct PyLiveSession {
    inner: Mutex<Inner>,
    output: PathBuf,
}

impl PyLiveSession {
    fn lock(&self) -> MutexGuard<'_, Inner> {
        self.inner.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Waits up to `slice` without the GIL for the next epoch (other events are kept or used).
    fn wait(&self, py: Python<'_>, slice: Duration) -> PyResult<Got> {
        py.detach(|| -> BindResult<Got> {
            let mut inner = self.lock();
            let deadline = Instant::now() + slice;
            loop {
                let left = deadline.saturating_duration_since(Instant::now());
                match inner.session.next_event(left) {
                    Err(e) => return Err(session_error(&e)),
                    Ok(Some(SessionEvent::Epoch(e))) => return Ok(Got::Epoch(e)),
                    Ok(Some(SessionEvent::Recording { .. })) => return Ok(Got::Recording),
                    Ok(Some(SessionEvent::Log { message, .. })) => inner.keep_log(message),
                    Ok(Some(SessionEvent::Ended { .. })) => return Ok(Got::Ended),
                    Ok(Some(_)) => {}
                    Ok(None) => {
                        if inner.session.is_finished() {
                            return Ok(Got::Ended);
                        }
                        if left.is_zero() {
                            return Ok(Got::Nothing);
                        }
                    }
                }
            }
        })
        .map_err(PyErr::from)
    }

    /// Stops (once) and returns the summary; `None` when the session had failed before.
    fn stop_session(&self, py: Python<'_>) -> PyResult<Option<SessionSummary>> {
        py.detach(|| -> BindResult<Option<SessionSummary>> {
            let mut inner = self.lock();
            if let Some(s) = &inner.summary {
                return Ok(Some(s.clone()));
            }
            match inner.session.stop("stopped from Python") {
                Ok(s) => {
                    inner.summary = Some(s.clone());
                    Ok(Some(s))
                }
                Err(SessionError::AlreadyFailed) => Ok(None),
                Err(e) => Err(session_error(&e)),
            }
        })
        .map_err(PyErr::from)
    }

    fn summary_dict<'py>(
        &self,
        py: Python<'py>,
        summary: SessionSummary,
    ) -> PyResult<Bound<'py, PyDict>> {
        let d = status_dict(py, &summary.status)?;
        d.set_item("output", self.output(py)?)?;
        d.set_item("reason", summary.reason)?;
        d.set_item("duration_s", summary.wall_s)?;
        Ok(d)
    }

    fn next_epoch(&self, py: Python<'_>, timeout: Option<f64>) -> PyResult<Option<PyLiveEpoch>> {
        let deadline = timeout.map(|t| Instant::now() + Duration::from_secs_f64(t.max(0.0)));
        loop {
            let slice = match deadline {
                Some(d) => d.saturating_duration_since(Instant::now()).min(WAIT_SLICE),
                None => WAIT_SLICE,
            };
            match self.wait(py, slice)? {
                Got::Epoch(e) => return epoch_to_py(py, &e).map(Some),
                Got::Ended => return Ok(None),
                Got::Recording | Got::Nothing => {}
            }
            py.check_signals()?;
            if deadline.is_some_and(|d| Instant::now() >= d) {
                return Ok(None);
            }
        }
    }
}

fn status_dict<'py>(py: Python<'py>, s: &SessionStatus) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    for (key, values) in [
        ("raw_bytes", s.stats.raw_bytes),
        ("decoded", s.stats.decoded),
        ("decode_errors", s.stats.decode_errors),
    ] {
        let per = PyDict::new(py);
        for dev in Device::ALL {
            per.set_item(dev.name(), values[dev.index()])?;
        }
        d.set_item(key, per)?;
    }
    let att = PyDict::new(py);
    for (k, v) in ["uncalibrated", "calibrated", "filtered"]
        .iter()
        .zip(s.attitudes)
    {
        att.set_item(*k, v)?;
    }
    d.set_item("attitudes", att)?;
    d.set_item("events_dropped", s.events_dropped)?;
    if let Some(c) = &s.filter {
        let f = PyDict::new(py);
        f.set_item("accel_rejected", c.accel_rejected)?;
        f.set_item("mag_rejected", c.mag_rejected)?;
        f.set_item("initialisations", c.initialisations)?;
        f.set_item("reinit_gap", c.reinit_gap)?;
        f.set_item("reinit_divergence", c.reinit_divergence)?;
        d.set_item("filter", f)?;
    }
    Ok(d)
}

#[pymethods]
impl PyLiveSession {
    /// The run file being written.
    #[getter]
    fn output(&self, py: Python<'_>) -> PyResult<Py<PyAny>> {
        let pathlib = py.import("pathlib")?;
        Ok(pathlib
            .getattr("Path")?
            .call1((self.output.clone(),))?
            .unbind())
    }

    /// Counters now: raw_bytes, decoded, decode_errors (per device), attitudes (per solution),
    /// events_dropped, and the filter's gating counts.
    #[getter]
    fn status<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let s = self.lock().session.status();
        status_dict(py, &s)
    }

    /// The session's log lines so far (device events, warnings), the last 1000.
    #[getter]
    fn log(&self) -> Vec<String> {
        self.lock().log.clone()
    }

    /// The next epoch, waiting up to ``timeout`` seconds (None: until there is one); None when
    /// the time is up or the session has ended.
    #[pyo3(signature = (timeout=None))]
    fn next(&self, py: Python<'_>, timeout: Option<f64>) -> PyResult<Option<PyLiveEpoch>> {
        self.next_epoch(py, timeout)
    }

    fn __iter__(slf: Bound<'_, Self>) -> Bound<'_, Self> {
        slf
    }

    fn __next__(&self, py: Python<'_>) -> PyResult<PyLiveEpoch> {
        match self.next_epoch(py, None)? {
            Some(e) => Ok(e),
            None => Err(PyStopIteration::new_err(())),
        }
    }

    /// Ends the session: the ports are closed, what was read is recorded, the run file is
    /// finished. Returns the summary (output, reason, duration_s and the final counters).
    /// Calling it again returns the same summary.
    fn stop<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        match self.stop_session(py)? {
            Some(summary) => self.summary_dict(py, summary),
            None => Err(BindError::adsim(
                Exc::Adsim,
                "the live session had already failed (the error was raised by the iteration)",
            )
            .into()),
        }
    }

    fn __enter__(slf: Bound<'_, Self>) -> Bound<'_, Self> {
        slf
    }

    #[pyo3(signature = (*_args))]
    fn __exit__(&self, py: Python<'_>, _args: &Bound<'_, pyo3::types::PyTuple>) -> PyResult<bool> {
        // A session that failed has raised its error already: nothing more to say here.
        self.stop_session(py)?;
        Ok(false)
    }

    fn __repr__(&self) -> String {
        format!(
            "LiveSession(output={:?})",
            self.output.display().to_string()
        )
    }
}

/// The calibration argument: a `CalibrationFile` or a path to a cal.json.
fn calibration_arg(c: Option<&Bound<'_, PyAny>>) -> PyResult<Option<CalFile>> {
    let Some(c) = c.filter(|c| !c.is_none()) else {
        return Ok(None);
    };
    if let Ok(f) = c.cast::<crate::calib::PyCalibrationFile>() {
        return Ok(Some(f.get().inner.clone()));
    }
    if let Ok(path) = c.extract::<PathBuf>() {
        return CalFile::load(&path)
            .map(Some)
            .map_err(|e| PyErr::from(BindError::from(e)));
    }
    Err(BindError::type_("calibration: expected a CalibrationFile, a path or None").into())
}

fn seconds(name: &'static str, v: f64) -> BindResult<Duration> {
    if v.is_finite() && v > 0.0 {
        Ok(Duration::from_secs_f64(v))
    } else {
        Err(BindError::value(format!(
            "{name}: must be a positive number of seconds, got {v}"
        )))
    }
}

/// Starts a live session and waits (without the GIL) until it records.
///
/// The same session as ``adsim live`` (``adsim_io::engine::session``): it opens the ports,
/// sets the devices up (HMR2300 continuous, IMU400 polled at 20 Hz, Z-12 NMEA) unless
/// ``listen_only``, and records everything to ``output`` while it computes QUEST attitude
/// (uncalibrated, and calibrated with ``calibration``) and, with a calibration, the gyro-aided
/// filter (``/attitude/filtered``) at every epoch.
///
/// Example::
///
///     with adsim.live(mag="/dev/ttyUSB0", imu="/dev/ttyUSB1", output="run.mcap") as s:
///         for epoch in s:
///             print(epoch.best.heading_deg)
///
/// Args:
///     mag, imu, gps: the port of each device (any path: /dev/ttyUSB0, /dev/pts/3); a device
///         left out is not used (or comes from ``config``).
///     output: the run file to write.
///     calibration: a :class:`CalibrationFile` or the path of a cal.json.
///     config: an ``adsim live`` configuration file (TOML: baud rates, ranges, alignments,
///         weights, site); the arguments given here win.
///     site: (lat_deg, lon_deg, height_m): the reference position until a usable fix arrives
///         (without it the first epochs wait for a fix).
///     listen_only: send nothing to the devices (no set-up, no polls).
///     filter: run the gyro-aided filter (``LiveEpoch.filtered``, ``/attitude/filtered``).
///     open_timeout: seconds for every port to open; a port not open by then raises and no
///         run is written.
///     buffer: events kept for a slow loop before the oldest are dropped.
///     detect: ports whose device is not known: each is found by listening at each baud rate
///         and then probing with each device's own commands, as ``adsim live PORT`` does.
///
/// Returns:
///     :class:`LiveSession`, recording.
///
/// Raises:
///     ValueError: no port, a port given twice, a bad configuration or calibration.
///     AdsimError: a port not open within ``open_timeout`` (no run written), a run file that
///         cannot be created or written.
#[pyfunction]
#[pyo3(signature = (mag=None, imu=None, gps=None, *, output, calibration=None, config=None, site=None, listen_only=false, filter=true, open_timeout=10.0, buffer=4096, detect=None))]
#[allow(clippy::too_many_arguments)]
fn live(
    py: Python<'_>,
    mag: Option<PathBuf>,
    imu: Option<PathBuf>,
    gps: Option<PathBuf>,
    output: PathBuf,
    calibration: Option<&Bound<'_, PyAny>>,
    config: Option<PathBuf>,
    site: Option<[f64; 3]>,
    listen_only: bool,
    filter: bool,
    open_timeout: f64,
    buffer: usize,
    detect: Option<Vec<PathBuf>>,
) -> PyResult<PyLiveSession> {
    let calibration = calibration_arg(calibration)?;
    let mut file = match &config {
        Some(p) => LiveConfig::load(p).map_err(|e| BindError::value(chain(&e)))?,
        None => LiveConfig::default(),
    };
    if let Some([lat_deg, lon_deg, height_m]) = site {
        file.site = Some(SiteSection {
            lat_deg,
            lon_deg,
            height_m,
        });
    }
    let mut ports = Vec::new();
    for (device, path) in [(Device::Mag, mag), (Device::Imu, imu), (Device::Gps, gps)] {
        let from_file = match device {
            Device::Mag => file.mag.port.clone(),
            Device::Imu => file.imu.port.clone(),
            Device::Gps => file.gps.port.clone(),
        };
        let path = path.map(|p| p.to_string_lossy().into_owned()).or(from_file);
        if let Some(path) = path {
            ports.push(PortRole { device, path });
        }
    }
    let mut c = SessionConfig::new(ports, output.clone());
    c.file = file;
    c.calibration = calibration;
    c.listen_only = listen_only;
    c.filter = if filter { c.filter } else { None };
    c.open_timeout = seconds("open_timeout", open_timeout)?;
    c.event_capacity = buffer;
    c.source = "adsim.live (Python)".into();
    c.detect = detect
        .unwrap_or_default()
        .iter()
        .map(|p| p.to_string_lossy().into_owned())
        .collect();
    // Detection for the ports given without a role, and for a port that vanishes and comes
    // back under another name (`SessionConfig::rescan_after`).
    let detector: Option<std::sync::Arc<dyn adsim_io::engine::session::Detector>> = Some(
        std::sync::Arc::new(adsim_io::engine::session::ProbeDetector),
    );
    let session = LiveSession::start(c, std::sync::Arc::new(SystemOpener), detector)
        .map_err(|e| PyErr::from(session_error(&e)))?;
    let s = PyLiveSession {
        inner: Mutex::new(Inner {
            session,
            log: Vec::new(),
            summary: None,
        }),
        output,
    };
    // Until the run file exists: a port that never opens raises here, with no run written.
    loop {
        match s.wait(py, WAIT_SLICE)? {
            Got::Recording => return Ok(s),
            Got::Ended => {
                return Err(BindError::adsim(
                    Exc::Adsim,
                    "the live session ended before recording",
                )
                .into());
            }
            Got::Epoch(_) | Got::Nothing => {}
        }
        py.check_signals()?;
    }
}
