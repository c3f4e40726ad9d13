//! `adsim.Emulator`: the emulated HMR2300, IMU400 and Z-12 of `adsim emulate` on
//! pseudo-terminals, from Python, for testing user code (a table controller, a notebook that
//! reads ports) without hardware. The devices are the library's (`adsim_io::sim::emulator`):
//! the same physics as `adsim simulate`, the same command grammar as the logger.

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};

use adsim_io::run::Device;
use adsim_io::sim::Scenario;
use adsim_io::sim::emulator::{
    Emulator, EmulatorError, EmulatorEvent, EmulatorOptions, EventSink, Unplug, parse_device,
};
use pyo3::exceptions::PyOSError;
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::detach::Detach;
use crate::error::{BindError, Exc};

pub(crate) fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<PyEmulator>()?;
    Ok(())
}

fn bind_error(e: EmulatorError) -> BindError {
    match e {
        EmulatorError::InvalidOption { .. } => BindError::value(e.to_string()),
        EmulatorError::Io { what, source } => {
            BindError::Python(PyOSError::new_err(format!("{what}: {source}")))
        }
        EmulatorError::Pty(_) => BindError::Python(PyOSError::new_err(e.to_string())),
        e => BindError::adsim(Exc::Adsim, e),
    }
}

/// Emulated devices on pseudo-terminals: an HMR2300, an IMU400 and a Z-12 playing a simulated
/// run, as ``adsim emulate`` does, for testing code that talks to the devices without hardware.
///
/// The devices start when the object is made and answer on their ports as the real units do
/// (same power-up states, commands and replies as the logger expects; the physics of
/// ``adsim simulate`` for the same scenario and seed). Stop them with :meth:`stop`, or use the
/// object as a context manager.
#[pyclass(name = "Emulator", module = "adsim", frozen)]
pub(crate) struct PyEmulator {
    inner: Mutex<Option<Emulator>>,
    stop: Arc<AtomicBool>,
    log: Arc<Mutex<Vec<String>>>,
}

impl Drop for PyEmulator {
    fn drop(&mut self) {
        // The device threads end on their own once asked to; nothing waits for them here.
        self.stop.store(true, Ordering::Relaxed);
    }
}

#[pymethods]
impl PyEmulator {
    /// Start the emulated devices.
    ///
    /// Parameters
    /// ----------
    /// scenario : {"street", "table", "table-slew"}
    ///     What the emulated vehicle does.
    /// seed : int
    ///     Seed of the world and the noise (the world of ``adsim simulate --seed``).
    /// speed : float
    ///     Simulated seconds per wall second; the links speed up too.
    /// duration : float, optional
    ///     Stop after this many simulated seconds (default: the scenario's length).
    /// devices : sequence of {"mag", "imu", "gps"}
    ///     Which devices to emulate (default: all three).
    /// link_dir : path, optional
    ///     Make symlinks ``link_dir/mag``, ``imu``, ``gps`` to the ports.
    /// record_dir : path, optional
    ///     Record every byte sent (``<dev>.out``) and received (``<dev>.in``).
    /// garbage : float
    ///     Insert a few garbage bytes after this fraction of frames (0..1), streamed or sent
    ///     in reply (the IMU400's answers to polls).
    /// line_noise : float
    ///     Overwrite 1-4 bytes of this fraction of frames (0..1) with random bytes, streamed
    ///     or sent in reply.
    /// unplug : sequence of str
    ///     Unplug a device, ``"DEVICE:AT_S:FOR_S[:renamed]"`` in wall seconds (e.g.
    ///     ``"imu:3:1.5"``), as ``adsim emulate --unplug``: its port vanishes and comes back,
    ///     the device in its power-up state; with ``:renamed`` under another name (the
    ///     ``link_dir`` link follows; the link is gone while the device is).
    /// power_cycle : sequence of str
    ///     Switch a device off and on, ``"DEVICE:AT_S:FOR_S"`` (e.g. ``"mag:8:3"``), as
    ///     ``adsim emulate --power-cycle``: the port stays, the device comes back in its
    ///     power-up state (the HMR2300 with its start-up text, the IMU400 in voltage mode).
    /// baud : dict of str to int, optional
    ///     A device set to another baud rate than its usual one (e.g. ``{"gps": 19200}``), as
    ///     ``adsim emulate --baud``: a host at another rate reads framing garbage.
    /// linger : float
    ///     After :meth:`stop` or the end, keep the ports open and silent this many seconds,
    ///     so a logger reads everything that was sent.
    ///
    /// Raises
    /// ------
    /// ValueError
    ///     An unknown scenario or device, or an option out of range.
    /// OSError
    ///     The pseudo-terminals or the directories could not be made.
    #[new]
    #[pyo3(signature = (scenario = "table", *, seed = 1, speed = 1.0, duration = None, devices = vec!["mag".to_string(), "imu".to_string(), "gps".to_string()], link_dir = None, record_dir = None, garbage = 0.0, line_noise = 0.0, unplug = Vec::new(), power_cycle = Vec::new(), baud = None, linger = 0.0))]
    #[allow(clippy::too_many_arguments)] // the keyword arguments of one Python constructor
    fn new(
        py: Python<'_>,
        scenario: &str,
        seed: u64,
        speed: f64,
        duration: Option<f64>,
        devices: Vec<String>,
        link_dir: Option<PathBuf>,
        record_dir: Option<PathBuf>,
        garbage: f64,
        line_noise: f64,
        unplug: Vec<String>,
        power_cycle: Vec<String>,
        baud: Option<std::collections::BTreeMap<String, u32>>,
        linger: f64,
    ) -> PyResult<Self> {
        let scenario = Scenario::from_name(scenario).ok_or_else(|| {
            BindError::value(format!(
                "scenario: expected street, table or table-slew, got {scenario:?}"
            ))
        })?;
        let mut on = [false; 3];
        for d in &devices {
            let device = parse_device(d).map_err(|e| BindError::value(format!("devices: {e}")))?;
            on[device.index()] = true;
        }
        if !on.contains(&true) {
            return Err(BindError::value("devices: name at least one of mag, imu, gps").into());
        }
        let unplug = unplug
            .iter()
            .map(|u| Unplug::parse(u).map_err(|e| BindError::value(format!("unplug: {e}"))))
            .collect::<Result<Vec<_>, _>>()?;
        let power_cycle = power_cycle
            .iter()
            .map(|u| match Unplug::parse(u) {
                Ok(c) if c.renamed => Err(BindError::value(format!(
                    "power_cycle: `{u}`: a power cycle keeps the port (`:renamed` is for unplug)"
                ))),
                Ok(c) => Ok(c),
                Err(e) => Err(BindError::value(format!("power_cycle: {e}"))),
            })
            .collect::<Result<Vec<_>, _>>()?;
        let mut device_baud = [None; 3];
        for (d, b) in baud.unwrap_or_default() {
            let device = parse_device(&d).map_err(|e| BindError::value(format!("baud: {e}")))?;
            device_baud[device.index()] = Some(b);
        }
        let options = EmulatorOptions {
            scenario,
            seed,
            speed,
            duration_s: duration,
            devices: on,
            link_dir,
            record_dir,
            unplug,
            power_cycle,
            device_baud,
            garbage,
            line_noise,
            linger_s: linger,
        };
        let stop = Arc::new(AtomicBool::new(false));
        let log = Arc::new(Mutex::new(Vec::new()));
        let sink: EventSink = {
            let log = Arc::clone(&log);
            Arc::new(move |e: &EmulatorEvent| {
                if !e.is_port() {
                    log.lock()
                        .unwrap_or_else(|p| p.into_inner())
                        .push(e.to_string());
                }
            })
        };
        let flag = Arc::clone(&stop);
        let emulator =
            py.detached(move || Emulator::start(&options, flag, sink).map_err(bind_error))?;
        Ok(PyEmulator {
            inner: Mutex::new(Some(emulator)),
            stop,
            log,
        })
    }

    /// The pseudo-terminal of each running device, by name (``"mag"``, ``"imu"``,
    /// ``"gps"``). Open it as a serial port (any baud rate: a pseudo-terminal has none).
    /// Empty once stopped.
    #[getter]
    fn paths<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let d = PyDict::new(py);
        let inner = self.inner.lock().unwrap_or_else(|p| p.into_inner());
        if let Some(e) = inner.as_ref() {
            for device in Device::ALL {
                if let Some(Some(path)) = e.ports().get(device.index()) {
                    d.set_item(device.name(), path)?;
                }
            }
        }
        Ok(d)
    }

    /// Whether any device is still running (False after :meth:`stop` or the end of the
    /// scenario).
    #[getter]
    fn running(&self) -> bool {
        let inner = self.inner.lock().unwrap_or_else(|p| p.into_inner());
        inner.as_ref().is_some_and(|e| !e.is_finished())
    }

    /// What the devices reported (e.g. output dropped because nobody read a port).
    #[getter]
    fn log(&self) -> Vec<String> {
        self.log.lock().unwrap_or_else(|p| p.into_inner()).clone()
    }

    /// Stop the devices and wait for them (the GIL is released meanwhile). Calling it again
    /// does nothing.
    ///
    /// Raises
    /// ------
    /// AdsimError
    ///     A device failed while running (the message says which and why).
    /// OSError
    ///     A port could not be read or written.
    fn stop(&self, py: Python<'_>) -> PyResult<()> {
        self.stop.store(true, Ordering::Relaxed);
        let taken = self.inner.lock().unwrap_or_else(|p| p.into_inner()).take();
        match taken {
            Some(e) => py.detached(move || e.wait().map_err(bind_error)),
            None => Ok(()),
        }
    }

    fn __enter__(slf: Py<Self>) -> Py<Self> {
        slf
    }

    /// Stops the devices; an exception in the block goes on.
    #[pyo3(signature = (*args))]
    fn __exit__(&self, py: Python<'_>, args: &Bound<'_, pyo3::types::PyTuple>) -> PyResult<bool> {
        let _ = args; // the exception, if any: not ours to handle
        self.stop(py)?;
        Ok(false)
    }

    fn __repr__(&self) -> String {
        let inner = self.inner.lock().unwrap_or_else(|p| p.into_inner());
        match inner.as_ref() {
            Some(e) => {
                let ports: Vec<String> = Device::ALL
                    .iter()
                    .filter_map(|d| {
                        e.ports()
                            .get(d.index())
                            .cloned()
                            .flatten()
                            .map(|p| format!("{}={p}", d.name()))
                    })
                    .collect();
                format!("Emulator({})", ports.join(", "))
            }
            None => "Emulator(stopped)".to_string(),
        }
    }
}
