//! The device decoders over `bytes` and run files (MCAP) as numpy arrays.
//!
//! Decoders are the `adsim_io` ones, fed chunk by chunk exactly as the logger feeds them; each
//! `feed` returns the frames it completed as arrays and the errors it met as items (never as an
//! exception: a bad byte stretch is data about the link). A run is read once, in file order,
//! with the GIL released, into one set of columns per channel.

use std::collections::BTreeMap;
use std::path::PathBuf;

use adsim_io::decode::{DecodeErrorKind, DecodeStats, Decoder, ProtocolError};
use adsim_io::hmr2300::{Hmr2300Decoder, MagFrame};
use adsim_io::run::{AttitudeKind, Device, RunError, RunMessage, RunReader};
use adsim_io::xbow::{Imu400Decoder, ImuConfig, ImuMode, ImuPacket};
use adsim_io::z12::{FixTracker, GpsFix, Z12Decoder};
use pyo3::intern;
use pyo3::prelude::*;
use pyo3::types::{PyByteArray, PyBytes, PyDict, PyList};

use crate::convert::{array_of, to_numpy};
use crate::detach::Detach;
use crate::error::{BindError, BindResult, Exc};

pub(crate) fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<PyHmr2300Decoder>()?;
    m.add_class::<PyImu400Decoder>()?;
    m.add_class::<PyZ12Decoder>()?;
    m.add_class::<PyChannel>()?;
    m.add_class::<PyRun>()?;
    m.add_function(wrap_pyfunction!(read_run, m)?)?;
    m.add_class::<PyRunAttitude>()?;
    m.add_function(wrap_pyfunction!(attitude, m)?)?;
    m.add_function(wrap_pyfunction!(calibration_data, m)?)?;
    Ok(())
}

impl From<RunError> for BindError {
    fn from(e: RunError) -> Self {
        match e {
            RunError::Io { path, source } => BindError::Io {
                path: PathBuf::from(path),
                source,
            },
            other => BindError::adsim(Exc::RunFile, other),
        }
    }
}

/// The bytes of a `bytes` or `bytearray` argument.
fn bytes_of(data: &Bound<'_, PyAny>) -> PyResult<Vec<u8>> {
    if let Ok(b) = data.cast::<PyBytes>() {
        return Ok(b.as_bytes().to_vec());
    }
    if let Ok(b) = data.cast::<PyByteArray>() {
        return Ok(b.to_vec());
    }
    Err(BindError::type_(format!(
        "data: expected bytes or bytearray, got {}",
        data.get_type().name()?
    ))
    .into())
}

fn stats_dict<'py>(py: Python<'py>, s: &DecodeStats) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("bytes_in", s.bytes_in)?;
    d.set_item("frame_bytes", s.frame_bytes)?;
    d.set_item("dropped_bytes", s.dropped_bytes)?;
    d.set_item("frames", s.frames)?;
    let errors = PyDict::new(py);
    for kind in DecodeErrorKind::ALL {
        errors.set_item(kind.name(), s.errors_of(kind))?;
    }
    d.set_item("errors", errors)?;
    Ok(d)
}

/// Errors met while decoding: (kind, message) pairs.
type ErrorItems = Vec<(&'static str, String)>;

fn error_item(e: &impl ProtocolError) -> (&'static str, String) {
    (e.kind().name(), e.to_string())
}

fn errors_list<'py>(py: Python<'py>, errors: ErrorItems) -> PyResult<Bound<'py, PyList>> {
    PyList::new(py, errors)
}

// --- HMR2300 ------------------------------------------------------------------------------------

/// Streaming decoder of Honeywell HMR2300 output (ASCII or binary, detected from the bytes).
#[pyclass(name = "Hmr2300Decoder", module = "adsim")]
pub(crate) struct PyHmr2300Decoder {
    inner: Hmr2300Decoder,
}

fn mag_frames<'py>(
    py: Python<'py>,
    frames: Vec<MagFrame>,
    errors: ErrorItems,
) -> PyResult<Bound<'py, PyDict>> {
    let n = frames.len();
    let d = PyDict::new(py);
    d.set_item(
        "counts",
        array_of(
            py,
            &[n, 3],
            frames
                .iter()
                .flat_map(|f| f.sample.counts)
                .collect::<Vec<i16>>(),
        )?,
    )?;
    d.set_item(
        "field_nt",
        to_numpy(
            py,
            &[n, 3],
            frames
                .iter()
                .flat_map(|f| f.sample.field_in_sensor_nt())
                .collect(),
        )?,
    )?;
    d.set_item(
        "saturated",
        array_of(
            py,
            &[n],
            frames.iter().map(|f| f.saturated).collect::<Vec<bool>>(),
        )?,
    )?;
    d.set_item("errors", errors_list(py, errors)?)?;
    Ok(d)
}

#[pymethods]
impl PyHmr2300Decoder {
    #[new]
    fn new() -> Self {
        PyHmr2300Decoder {
            inner: Hmr2300Decoder::new(),
        }
    }

    /// Feeds a chunk; returns the frames completed and the errors met.
    fn feed<'py>(
        &mut self,
        py: Python<'py>,
        data: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyDict>> {
        let data = bytes_of(data)?;
        let decoder = &mut self.inner;
        let (frames, errors) = py.detached(|| {
            let (mut frames, mut errors) = (Vec::new(), ErrorItems::new());
            for item in decoder.feed(&data) {
                match item {
                    Ok(f) => frames.push(f),
                    Err(e) => errors.push(error_item(&e)),
                }
            }
            Ok((frames, errors))
        })?;
        mag_frames(py, frames, errors)
    }

    /// End of input: delivers or drops what is held.
    fn finish<'py>(&mut self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let (mut frames, mut errors) = (Vec::new(), ErrorItems::new());
        for item in self.inner.finish() {
            match item {
                Ok(f) => frames.push(f),
                Err(e) => errors.push(error_item(&e)),
            }
        }
        mag_frames(py, frames, errors)
    }

    /// "ascii" or "binary" once detected, else None.
    #[getter]
    fn format(&self) -> Option<&'static str> {
        self.inner.format().map(|f| f.name())
    }

    /// Bytes held, waiting for the rest of a frame.
    #[getter]
    fn pending(&self) -> usize {
        self.inner.pending()
    }

    /// Byte and error accounting: bytes_in, frame_bytes, dropped_bytes, frames, errors by kind.
    #[getter]
    fn stats<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        stats_dict(py, self.inner.stats())
    }
}

// --- IMU400 -------------------------------------------------------------------------------------

/// Streaming decoder of Crossbow IMU400-family packets (0xFF header, 18 bytes).
#[pyclass(name = "Imu400Decoder", module = "adsim")]
pub(crate) struct PyImu400Decoder {
    inner: Imu400Decoder,
    config: ImuConfig,
}

impl PyImu400Decoder {
    fn packets<'py>(
        &self,
        py: Python<'py>,
        packets: Vec<ImuPacket>,
        errors: ErrorItems,
    ) -> PyResult<Bound<'py, PyDict>> {
        let n = packets.len();
        let d = PyDict::new(py);
        d.set_item(
            "rate_raw",
            array_of(
                py,
                &[n, 3],
                packets
                    .iter()
                    .flat_map(|p| p.rate_raw)
                    .collect::<Vec<i16>>(),
            )?,
        )?;
        d.set_item(
            "accel_raw",
            array_of(
                py,
                &[n, 3],
                packets
                    .iter()
                    .flat_map(|p| p.accel_raw)
                    .collect::<Vec<i16>>(),
            )?,
        )?;
        d.set_item(
            "temp_raw",
            array_of(
                py,
                &[n],
                packets.iter().map(|p| p.temp_raw).collect::<Vec<u16>>(),
            )?,
        )?;
        d.set_item(
            "counter",
            array_of(
                py,
                &[n],
                packets.iter().map(|p| p.counter).collect::<Vec<u16>>(),
            )?,
        )?;
        match self.config.mode {
            ImuMode::Scaled => {
                let samples: Vec<_> = packets.iter().map(|p| self.config.to_sample(p)).collect();
                d.set_item(
                    "rate_rps",
                    to_numpy(
                        py,
                        &[n, 3],
                        samples.iter().flat_map(|s| s.rate_rps).collect(),
                    )?,
                )?;
                d.set_item(
                    "specific_force_mps2",
                    to_numpy(
                        py,
                        &[n, 3],
                        samples.iter().flat_map(|s| s.specific_force_mps2).collect(),
                    )?,
                )?;
                d.set_item(
                    "temperature_c",
                    to_numpy(py, &[n], samples.iter().map(|s| s.temperature_c).collect())?,
                )?;
            }
            ImuMode::Voltage => {
                let volts: Vec<_> = packets.iter().map(|p| self.config.to_voltages(p)).collect();
                d.set_item(
                    "gyro_v",
                    to_numpy(py, &[n, 3], volts.iter().flat_map(|v| v.gyro_v).collect())?,
                )?;
                d.set_item(
                    "accel_v",
                    to_numpy(py, &[n, 3], volts.iter().flat_map(|v| v.accel_v).collect())?,
                )?;
                d.set_item(
                    "temp_v",
                    to_numpy(py, &[n], volts.iter().map(|v| v.temp_v).collect())?,
                )?;
            }
        }
        d.set_item("errors", errors_list(py, errors)?)?;
        Ok(d)
    }
}

#[pymethods]
impl PyImu400Decoder {
    #[new]
    #[pyo3(signature = (mode = "scaled", accel_range_g = None, rate_range_dps = None, accel_sign = None))]
    fn new(
        mode: &str,
        accel_range_g: Option<f64>,
        rate_range_dps: Option<f64>,
        accel_sign: Option<f64>,
    ) -> PyResult<Self> {
        let defaults = ImuConfig::default();
        let config = ImuConfig {
            mode: match mode {
                "scaled" => ImuMode::Scaled,
                "voltage" => ImuMode::Voltage,
                other => {
                    return Err(BindError::value(format!(
                        "mode: expected \"scaled\" or \"voltage\", got {other:?}"
                    ))
                    .into());
                }
            },
            accel_range_g: accel_range_g.unwrap_or(defaults.accel_range_g),
            rate_range_dps: rate_range_dps.unwrap_or(defaults.rate_range_dps),
            accel_sign: accel_sign.unwrap_or(defaults.accel_sign),
        };
        config
            .validate()
            .map_err(|e| BindError::value(format!("IMU configuration: {e}")))?;
        Ok(PyImu400Decoder {
            inner: Imu400Decoder::new(),
            config,
        })
    }

    /// Feeds a chunk; returns the packets completed (raw words and, in scaled mode, rad/s,
    /// m/s² and °C; in voltage mode volts) and the errors met.
    fn feed<'py>(
        &mut self,
        py: Python<'py>,
        data: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyDict>> {
        let data = bytes_of(data)?;
        let decoder = &mut self.inner;
        let (packets, errors) = py.detached(|| {
            let (mut packets, mut errors) = (Vec::new(), ErrorItems::new());
            for item in decoder.feed(&data) {
                match item {
                    Ok(p) => packets.push(p),
                    Err(e) => errors.push(error_item(&e)),
                }
            }
            Ok((packets, errors))
        })?;
        self.packets(py, packets, errors)
    }

    /// End of input: delivers or drops what is held.
    fn finish<'py>(&mut self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let (mut packets, mut errors) = (Vec::new(), ErrorItems::new());
        for item in self.inner.finish() {
            match item {
                Ok(p) => packets.push(p),
                Err(e) => errors.push(error_item(&e)),
            }
        }
        self.packets(py, packets, errors)
    }

    /// Bytes held, waiting for the rest of a packet.
    #[getter]
    fn pending(&self) -> usize {
        self.inner.pending()
    }

    /// Byte and error accounting.
    #[getter]
    fn stats<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        stats_dict(py, self.inner.stats())
    }
}

// --- Z-12 ---------------------------------------------------------------------------------------

/// Streaming decoder of Ashtech Z-12 output (NMEA and $PASHR), merging sentences into fixes.
#[pyclass(name = "Z12Decoder", module = "adsim")]
pub(crate) struct PyZ12Decoder {
    inner: Z12Decoder,
    tracker: FixTracker,
}

fn fix_dicts<'py>(py: Python<'py>, fixes: &[GpsFix]) -> PyResult<Bound<'py, PyList>> {
    let json = py.import(intern!(py, "json"))?;
    let list = PyList::empty(py);
    for fix in fixes {
        let text = serde_json::to_string(fix).map_err(|e| BindError::value(format!("fix: {e}")))?;
        list.append(json.call_method1(intern!(py, "loads"), (text,))?)?;
    }
    Ok(list)
}

#[pymethods]
impl PyZ12Decoder {
    #[new]
    #[pyo3(signature = (pdop_limit = None))]
    fn new(pdop_limit: Option<f64>) -> PyResult<Self> {
        let pdop_limit = pdop_limit.unwrap_or(adsim_io::align::DEFAULT_PDOP_LIMIT);
        if !(pdop_limit.is_finite() && pdop_limit > 0.0) {
            return Err(BindError::value(format!(
                "pdop_limit: must be finite and > 0, got {pdop_limit}"
            ))
            .into());
        }
        Ok(PyZ12Decoder {
            inner: Z12Decoder::new(),
            tracker: FixTracker::new(pdop_limit),
        })
    }

    /// Feeds a chunk; returns {"sentences": type names, "fixes": fix dicts, "errors": [...]}.
    fn feed<'py>(
        &mut self,
        py: Python<'py>,
        data: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyDict>> {
        let data = bytes_of(data)?;
        let (decoder, tracker) = (&mut self.inner, &mut self.tracker);
        let (sentences, fixes, errors) = py.detached(|| {
            let (mut sentences, mut fixes, mut errors) =
                (Vec::new(), Vec::new(), ErrorItems::new());
            for item in decoder.feed(&data) {
                match item {
                    Ok(s) => {
                        sentences.push(s.type_name());
                        if let Some(fix) = tracker.update(&s) {
                            fixes.push(fix);
                        }
                    }
                    Err(e) => errors.push(error_item(&e)),
                }
            }
            Ok((sentences, fixes, errors))
        })?;
        let d = PyDict::new(py);
        d.set_item("sentences", PyList::new(py, sentences)?)?;
        d.set_item("fixes", fix_dicts(py, &fixes)?)?;
        d.set_item("errors", errors_list(py, errors)?)?;
        Ok(d)
    }

    /// End of input: the last line and the last epoch's fix, if any.
    fn finish<'py>(&mut self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        self.inner.finish();
        let (mut sentences, mut fixes, mut errors) = (Vec::new(), Vec::new(), ErrorItems::new());
        while let Some(item) = self.inner.poll() {
            match item {
                Ok(s) => {
                    sentences.push(s.type_name());
                    if let Some(fix) = self.tracker.update(&s) {
                        fixes.push(fix);
                    }
                }
                Err(e) => errors.push(error_item(&e)),
            }
        }
        fixes.extend(self.tracker.finish());
        let d = PyDict::new(py);
        d.set_item("sentences", PyList::new(py, sentences)?)?;
        d.set_item("fixes", fix_dicts(py, &fixes)?)?;
        d.set_item("errors", errors_list(py, errors)?)?;
        Ok(d)
    }

    /// Byte and error accounting.
    #[getter]
    fn stats<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        stats_dict(py, self.inner.stats())
    }
}

// --- run files ----------------------------------------------------------------------------------

/// Typed columns of one channel, filled without the GIL.
#[derive(Default)]
struct Cols {
    /// (name, trailing shape, values).
    f64s: Vec<(&'static str, Vec<usize>, Vec<f64>)>,
    i64s: Vec<(&'static str, Vec<i64>)>,
    i16s: Vec<(&'static str, Vec<usize>, Vec<i16>)>,
    u16s: Vec<(&'static str, Vec<u16>)>,
    bools: Vec<(&'static str, Vec<bool>)>,
}

impl Cols {
    fn f(&mut self, name: &'static str, tail: &[usize]) -> usize {
        self.f64s.push((name, tail.to_vec(), Vec::new()));
        self.f64s.len() - 1
    }
    fn i(&mut self, name: &'static str) -> usize {
        self.i64s.push((name, Vec::new()));
        self.i64s.len() - 1
    }
    fn b(&mut self, name: &'static str) -> usize {
        self.bools.push((name, Vec::new()));
        self.bools.len() - 1
    }
}

/// One channel of a run: named numpy columns, all of the same length, in file order.
#[pyclass(name = "Channel", module = "adsim", frozen)]
pub(crate) struct PyChannel {
    topic: String,
    len: usize,
    /// (name, array), in a fixed order: time columns first.
    columns: Vec<(String, Py<PyAny>)>,
}

impl PyChannel {
    fn from_cols(py: Python<'_>, topic: &str, len: usize, cols: Cols) -> PyResult<PyChannel> {
        let mut columns: Vec<(String, Py<PyAny>)> = Vec::new();
        for (name, values) in cols.i64s {
            columns.push((name.to_string(), array_of(py, &[len], values)?.unbind()));
        }
        for (name, tail, values) in cols.f64s {
            let shape = [&[len][..], &tail].concat();
            columns.push((name.to_string(), to_numpy(py, &shape, values)?.unbind()));
        }
        for (name, tail, values) in cols.i16s {
            let shape = [&[len][..], &tail].concat();
            columns.push((name.to_string(), array_of(py, &shape, values)?.unbind()));
        }
        for (name, values) in cols.u16s {
            columns.push((name.to_string(), array_of(py, &[len], values)?.unbind()));
        }
        for (name, values) in cols.bools {
            columns.push((name.to_string(), array_of(py, &[len], values)?.unbind()));
        }
        Ok(PyChannel {
            topic: topic.to_string(),
            len,
            columns,
        })
    }
}

#[pymethods]
impl PyChannel {
    /// The MCAP topic.
    #[getter]
    fn topic(&self) -> &str {
        &self.topic
    }

    /// Column names.
    fn keys(&self) -> Vec<String> {
        self.columns.iter().map(|(n, _)| n.clone()).collect()
    }

    fn __len__(&self) -> usize {
        self.len
    }

    fn __getattr__(&self, py: Python<'_>, name: &str) -> PyResult<Py<PyAny>> {
        self.columns
            .iter()
            .find(|(n, _)| n == name)
            .map(|(_, a)| a.clone_ref(py))
            .ok_or_else(|| {
                pyo3::exceptions::PyAttributeError::new_err(format!(
                    "channel {} has no column {name:?} (columns: {})",
                    self.topic,
                    self.keys().join(", ")
                ))
            })
    }

    fn __getitem__(&self, py: Python<'_>, name: &str) -> PyResult<Py<PyAny>> {
        self.columns
            .iter()
            .find(|(n, _)| n == name)
            .map(|(_, a)| a.clone_ref(py))
            .ok_or_else(|| pyo3::exceptions::PyKeyError::new_err(name.to_string()))
    }

    fn __dir__(&self) -> Vec<String> {
        let mut names = self.keys();
        names.extend(["topic", "keys", "to_pandas"].map(String::from));
        names
    }

    fn __repr__(&self) -> String {
        format!(
            "Channel({:?}, {} messages, columns: {})",
            self.topic,
            self.len,
            self.keys().join(", ")
        )
    }

    /// A pandas DataFrame indexed by the log time (UTC); (N, k) columns become `name_0..` (or
    /// `name_x/y/z`, `q_w/x/y/z` where that is what they are). Needs pandas.
    fn to_pandas<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let pandas = py.import(intern!(py, "pandas"))?;
        let data = PyDict::new(py);
        let mut index = None;
        for (name, array) in &self.columns {
            let array = array.bind(py);
            let ndim: usize = array.getattr(intern!(py, "ndim"))?.extract()?;
            if name == "log_time_ns" {
                let kwargs = PyDict::new(py);
                kwargs.set_item("unit", "ns")?;
                kwargs.set_item("utc", true)?;
                index = Some(pandas.call_method(
                    intern!(py, "to_datetime"),
                    (array,),
                    Some(&kwargs),
                )?);
                data.set_item(name, array)?;
                continue;
            }
            if ndim == 1 {
                data.set_item(name, array)?;
                continue;
            }
            let shape: Vec<usize> = array.getattr(intern!(py, "shape"))?.extract()?;
            let cols: usize = shape.iter().skip(1).product();
            let names: Vec<String> = match (name.as_str(), shape.as_slice()) {
                ("q", [_, 4]) => ["w", "x", "y", "z"].map(String::from).to_vec(),
                ("euler_deg" | "euler_std_deg", [_, 3]) => {
                    ["roll", "pitch", "heading"].map(String::from).to_vec()
                }
                (_, [_, 3]) => ["x", "y", "z"].map(String::from).to_vec(),
                _ => (0..cols).map(|i| i.to_string()).collect(),
            };
            let flat = array.call_method1(intern!(py, "reshape"), ((self.len, cols),))?;
            for (j, suffix) in names.iter().enumerate() {
                let column = flat.get_item((pyo3::types::PySlice::full(py), j))?;
                data.set_item(format!("{name}_{suffix}"), column)?;
            }
        }
        let kwargs = PyDict::new(py);
        if let Some(index) = index {
            kwargs.set_item(
                "index",
                index.call_method1(intern!(py, "rename"), ("time",))?,
            )?;
        }
        pandas.call_method(intern!(py, "DataFrame"), (data,), Some(&kwargs))
    }
}

/// Everything read from a run file, before it becomes Python objects.
struct RunData {
    mag: (usize, Cols),
    imu: (usize, Cols),
    gps: (usize, Cols),
    attitude: [(usize, Cols); 2],
    log: Vec<(i64, String, String, String)>,
    truth: BTreeMap<String, Vec<(i64, String)>>,
    raw: BTreeMap<&'static str, (Vec<i64>, Vec<Vec<u8>>)>,
    tx: BTreeMap<&'static str, (Vec<i64>, Vec<Vec<u8>>)>,
    bad_messages: Vec<String>,
    truncated: Option<String>,
    metadata: Vec<(String, BTreeMap<String, String>)>,
    attachments: Vec<(String, String, Vec<u8>)>,
}

fn mag_cols() -> Cols {
    let mut c = Cols::default();
    c.i("log_time_ns");
    c.f("field_nt", &[3]);
    c.i16s.push(("counts", vec![3], Vec::new()));
    c.b("saturated");
    c
}

fn imu_cols() -> Cols {
    let mut c = Cols::default();
    c.i("log_time_ns");
    c.f("rate_rps", &[3]);
    c.f("specific_force_mps2", &[3]);
    c.f("temperature_c", &[]);
    c.u16s.push(("counter", Vec::new()));
    c
}

fn gps_cols() -> Cols {
    let mut c = Cols::default();
    c.i("log_time_ns");
    c.i("publish_time_ns");
    for name in [
        "lat_deg",
        "lon_deg",
        "height_m",
        "pdop",
        "hdop",
        "vdop",
        "satellites",
    ] {
        c.f(name, &[]);
    }
    c.f("velocity_ned_mps", &[3]);
    c.b("usable");
    c
}

fn attitude_cols() -> Cols {
    let mut c = Cols::default();
    c.i("log_time_ns");
    c.f("q", &[4]);
    c.f("euler_deg", &[3]);
    c.f("euler_std_deg", &[3]);
    c.f("covariance", &[3, 3]);
    c.f("loss", &[]);
    for name in [
        "no_fix",
        "stale_fix",
        "reconstructed_time",
        "degenerate_geometry",
    ] {
        c.b(name);
    }
    c
}

fn opt(v: Option<f64>) -> f64 {
    v.unwrap_or(f64::NAN)
}

fn read_run_data(path: &std::path::Path) -> BindResult<RunData> {
    let mut data = RunData {
        mag: (0, mag_cols()),
        imu: (0, imu_cols()),
        gps: (0, gps_cols()),
        attitude: [(0, attitude_cols()), (0, attitude_cols())],
        log: Vec::new(),
        truth: BTreeMap::new(),
        raw: BTreeMap::new(),
        tx: BTreeMap::new(),
        bad_messages: Vec::new(),
        truncated: None,
        metadata: Vec::new(),
        attachments: Vec::new(),
    };
    let mut reader = RunReader::open(path)?;
    for item in reader.by_ref() {
        let message = match item {
            Ok(m) => m,
            Err(e @ RunError::BadMessage { .. }) => {
                data.bad_messages.push(e.to_string());
                continue;
            }
            Err(e) => return Err(e.into()),
        };
        match message {
            RunMessage::Mag { log_time_ns, msg } => {
                let (n, c) = &mut data.mag;
                *n += 1;
                c.i64s[0].1.push(log_time_ns);
                c.f64s[0].2.extend(msg.field_nt);
                c.i16s[0].2.extend(msg.counts);
                c.bools[0].1.push(msg.saturated);
            }
            RunMessage::Imu { log_time_ns, msg } => {
                let (n, c) = &mut data.imu;
                *n += 1;
                c.i64s[0].1.push(log_time_ns);
                c.f64s[0].2.extend(msg.rate_rps);
                c.f64s[1].2.extend(msg.specific_force_mps2);
                c.f64s[2].2.push(msg.temperature_c);
                c.u16s[0].1.push(msg.counter);
            }
            RunMessage::Fix {
                log_time_ns,
                publish_time_ns,
                fix,
            } => {
                let (n, c) = &mut data.gps;
                *n += 1;
                c.i64s[0].1.push(log_time_ns);
                c.i64s[1].1.push(publish_time_ns);
                let values = [
                    fix.lat_deg,
                    fix.lon_deg,
                    fix.height_m,
                    opt(fix.pdop),
                    opt(fix.hdop),
                    opt(fix.vdop),
                    fix.satellites.map_or(f64::NAN, f64::from),
                ];
                for (col, v) in c.f64s.iter_mut().zip(values) {
                    col.2.push(v);
                }
                c.f64s[7]
                    .2
                    .extend(fix.velocity_ned_mps.unwrap_or([f64::NAN; 3]));
                c.bools[0].1.push(fix.usable);
            }
            RunMessage::Attitude {
                kind,
                log_time_ns,
                msg,
            } => {
                let (n, c) = &mut data.attitude[match kind {
                    AttitudeKind::Uncalibrated => 0,
                    AttitudeKind::Calibrated => 1,
                }];
                *n += 1;
                c.i64s[0].1.push(log_time_ns);
                c.f64s[0].2.extend(msg.quaternion_wxyz);
                c.f64s[1]
                    .2
                    .extend([msg.roll_deg, msg.pitch_deg, msg.heading_deg]);
                c.f64s[2]
                    .2
                    .extend([msg.roll_std_deg, msg.pitch_std_deg, msg.heading_std_deg]);
                c.f64s[3].2.extend(msg.covariance_rad2);
                c.f64s[4].2.push(msg.loss);
                let f = &msg.flags;
                for (col, v) in c.bools.iter_mut().zip([
                    f.no_fix,
                    f.stale_fix,
                    f.reconstructed_time,
                    f.degenerate_geometry,
                ]) {
                    col.1.push(v);
                }
            }
            RunMessage::Log {
                log_time_ns,
                level,
                name,
                message,
            } => {
                data.log.push((
                    log_time_ns,
                    format!("{level:?}").to_lowercase(),
                    name,
                    message,
                ));
            }
            RunMessage::Truth {
                topic_suffix,
                log_time_ns,
                value,
            } => {
                data.truth
                    .entry(topic_suffix)
                    .or_default()
                    .push((log_time_ns, value.to_string()));
            }
            RunMessage::Raw {
                device,
                log_time_ns,
                bytes,
            } => {
                let e = data.raw.entry(device_name(device)).or_default();
                e.0.push(log_time_ns);
                e.1.push(bytes);
            }
            RunMessage::Tx {
                device,
                log_time_ns,
                bytes,
            } => {
                let e = data.tx.entry(device_name(device)).or_default();
                e.0.push(log_time_ns);
                e.1.push(bytes);
            }
            _ => {}
        }
    }
    data.truncated = reader.truncated();
    if data.truncated.is_none() {
        // the summary section (metadata, attachments) exists only in a cleanly finished file
        data.metadata = RunReader::metadata(path)?
            .into_iter()
            .map(|m| (m.name, m.entries))
            .collect();
        data.attachments = RunReader::attachments(path)?
            .into_iter()
            .map(|a| (a.name, a.media_type, a.data))
            .collect();
    }
    Ok(data)
}

fn device_name(device: Device) -> &'static str {
    device.name()
}

/// A run file read into memory: one [`PyChannel`] per decoded channel.
#[pyclass(name = "Run", module = "adsim", frozen)]
pub(crate) struct PyRun {
    /// The file.
    #[pyo3(get)]
    path: PathBuf,
    /// `/mag`: log_time_ns, field_nt (N, 3), counts (N, 3) int16, saturated.
    #[pyo3(get)]
    mag: Py<PyChannel>,
    /// `/imu`: log_time_ns, rate_rps (N, 3), specific_force_mps2 (N, 3), temperature_c, counter.
    #[pyo3(get)]
    imu: Py<PyChannel>,
    /// `/gps/fix`: log_time_ns, publish_time_ns, lat_deg, lon_deg, height_m, pdop, hdop, vdop,
    /// satellites (NaN where absent), velocity_ned_mps (N, 3), usable.
    #[pyo3(get)]
    gps: Py<PyChannel>,
    /// `/attitude/uncalibrated`: log_time_ns, q (N, 4), euler_deg, euler_std_deg (N, 3),
    /// covariance (N, 3, 3) rad², loss, flags.
    #[pyo3(get)]
    attitude_uncalibrated: Py<PyChannel>,
    /// `/attitude/calibrated`: as `attitude_uncalibrated`.
    #[pyo3(get)]
    attitude_calibrated: Py<PyChannel>,
    /// `/log`: (log_time_ns, level, name, message) tuples.
    #[pyo3(get)]
    log: Py<PyList>,
    /// `/truth/<suffix>` (simulated runs): suffix → list of (log_time_ns, value).
    #[pyo3(get)]
    truth: Py<PyDict>,
    /// `/<device>/raw`: device → (log_time_ns int64 array, list of bytes).
    #[pyo3(get)]
    raw: Py<PyDict>,
    /// `/<device>/tx`: bytes sent to each device, as `raw`.
    #[pyo3(get)]
    tx: Py<PyDict>,
    /// Messages whose payload did not decode (skipped), as messages.
    #[pyo3(get)]
    bad_messages: Vec<String>,
    /// How the file ended if it was cut (a killed logger), else None.
    #[pyo3(get)]
    truncated: Option<String>,
    /// MCAP metadata records: name → {key: value} (clean files only).
    #[pyo3(get)]
    metadata: Py<PyDict>,
    /// Attachments: name → bytes (e.g. "config.json", "cal.json") (clean files only).
    #[pyo3(get)]
    attachments: Py<PyDict>,
}

#[pymethods]
impl PyRun {
    fn __repr__(&self) -> String {
        format!(
            "Run({:?}: mag {}, imu {}, gps {}, attitude {}/{}{})",
            self.path.display().to_string(),
            self.mag.get().len,
            self.imu.get().len,
            self.gps.get().len,
            self.attitude_uncalibrated.get().len,
            self.attitude_calibrated.get().len,
            if self.truncated.is_some() {
                ", truncated"
            } else {
                ""
            }
        )
    }

    /// The channels as pandas DataFrames: {"mag": ..., "imu": ..., "gps": ...,
    /// "attitude_uncalibrated": ..., "attitude_calibrated": ...}. Needs pandas.
    fn to_pandas<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let d = PyDict::new(py);
        for (name, ch) in [
            ("mag", &self.mag),
            ("imu", &self.imu),
            ("gps", &self.gps),
            ("attitude_uncalibrated", &self.attitude_uncalibrated),
            ("attitude_calibrated", &self.attitude_calibrated),
        ] {
            d.set_item(name, ch.get().to_pandas(py)?)?;
        }
        Ok(d)
    }
}

fn bytes_channels<'py>(
    py: Python<'py>,
    channels: BTreeMap<&'static str, (Vec<i64>, Vec<Vec<u8>>)>,
) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    for (device, (times, chunks)) in channels {
        let n = times.len();
        let list = PyList::new(py, chunks.iter().map(|c| PyBytes::new(py, c)))?;
        d.set_item(device, (array_of(py, &[n], times)?, list))?;
    }
    Ok(d)
}

/// Reads a run file.
#[pyfunction]
fn read_run(py: Python<'_>, path: PathBuf) -> PyResult<PyRun> {
    let data = py.detached(|| read_run_data(&path))?;
    let json = py.import(intern!(py, "json"))?;
    let channel = |(n, cols): (usize, Cols), topic: &str| -> PyResult<Py<PyChannel>> {
        Py::new(py, PyChannel::from_cols(py, topic, n, cols)?)
    };
    let [att_uncal, att_cal] = data.attitude;
    let truth = PyDict::new(py);
    for (suffix, items) in data.truth {
        let list = PyList::empty(py);
        for (t, text) in items {
            list.append((t, json.call_method1(intern!(py, "loads"), (text,))?))?;
        }
        truth.set_item(suffix, list)?;
    }
    let metadata = PyDict::new(py);
    for (name, entries) in data.metadata {
        metadata.set_item(name, entries)?;
    }
    let attachments = PyDict::new(py);
    for (name, _media_type, bytes) in data.attachments {
        attachments.set_item(name, PyBytes::new(py, &bytes))?;
    }
    Ok(PyRun {
        path: path.clone(),
        mag: channel(data.mag, "/mag")?,
        imu: channel(data.imu, "/imu")?,
        gps: channel(data.gps, "/gps/fix")?,
        attitude_uncalibrated: channel(att_uncal, "/attitude/uncalibrated")?,
        attitude_calibrated: channel(att_cal, "/attitude/calibrated")?,
        log: PyList::new(py, data.log)?.unbind(),
        truth: truth.unbind(),
        raw: bytes_channels(py, data.raw)?.unbind(),
        tx: bytes_channels(py, data.tx)?.unbind(),
        bad_messages: data.bad_messages,
        truncated: data.truncated,
        metadata: metadata.unbind(),
        attachments: attachments.unbind(),
    })
}

// --- the attitude of a run: the pipeline of `adsim attitude` ------------------------------------

use adsim_core::geomag::Geodetic;
use adsim_io::calfile::CalFile;
use adsim_io::offline::{
    RunSamples, StaticDetector, accelerometer_data, load_run, magnetometer_data, replay,
};
use adsim_io::pipeline::{AttitudeEstimate, AttitudeOutput, PipelineConfig};

use crate::calib::{PyCalibration, PyCalibrationFile};

/// The run argument: a `Run` or a path.
fn run_path(run: &Bound<'_, PyAny>) -> PyResult<PathBuf> {
    if let Ok(r) = run.cast::<PyRun>() {
        return Ok(r.get().path.clone());
    }
    run.extract::<PathBuf>().map_err(|_| {
        BindError::type_(format!(
            "run: expected a Run or a path, got {}",
            run.get_type()
                .name()
                .map(|n| n.to_string())
                .unwrap_or_default()
        ))
        .into()
    })
}

/// The calibration argument: a `CalibrationFile`, a `Calibration`, a path to a cal.json, or None.
fn calibration_arg(
    py: Python<'_>,
    calibration: Option<&Bound<'_, PyAny>>,
) -> PyResult<Option<CalFile>> {
    let Some(c) = calibration else {
        return Ok(None);
    };
    if c.is_none() {
        return Ok(None);
    }
    if let Ok(f) = c.cast::<PyCalibrationFile>() {
        return Ok(Some(f.get().inner.clone()));
    }
    if let Ok(one) = c.cast::<PyCalibration>() {
        let one = one.get();
        let mut file = CalFile::new();
        match one.sensor_name() {
            "mag" => file.magnetometer = Some(one.inner.clone()),
            _ => file.accelerometer = Some(one.inner.clone()),
        }
        return Ok(Some(file));
    }
    if let Ok(path) = c.extract::<PathBuf>() {
        let file = py.detached(|| CalFile::load(&path).map_err(BindError::from))?;
        return Ok(Some(file));
    }
    Err(
        BindError::type_("calibration: expected a CalibrationFile, a Calibration, a path or None")
            .into(),
    )
}

/// The processing options of `adsim attitude` (`ProcessArgs`); None keeps the pipeline's default.
#[derive(Clone, Default)]
struct Process {
    site: Option<[f64; 3]>,
    pdop_limit: Option<f64>,
    mag_weight: Option<f64>,
    accel_weight: Option<f64>,
    mag_noise_nt: Option<f64>,
    accel_noise_mps2: Option<f64>,
    accel_dynamic_mps2: Option<f64>,
    reference_sigma_nt: Option<f64>,
}

impl Process {
    fn config(&self, calibration: Option<CalFile>) -> BindResult<PipelineConfig> {
        let mut c = PipelineConfig::default();
        if let Some([lat_deg, lon_deg, height_m]) = self.site {
            if !(lat_deg.abs() <= 90.0 && lon_deg.is_finite() && height_m.is_finite()) {
                return Err(BindError::value(format!(
                    "site: latitude must be in [-90, 90] and longitude, height finite, got {:?}",
                    self.site
                )));
            }
            c.align.site = Some(Geodetic {
                lat_deg,
                lon_deg,
                height_m,
            });
        }
        if let Some(p) = self.pdop_limit {
            c.align.pdop_limit = p;
        }
        if let Some(w) = self.mag_weight {
            c.weights.mag = w;
        }
        if let Some(w) = self.accel_weight {
            c.weights.accel = w;
        }
        if let Some(s) = self.mag_noise_nt {
            c.noise.mag_nt = s;
        }
        if let Some(s) = self.accel_noise_mps2 {
            c.noise.accel_mps2 = s;
        }
        if let Some(s) = self.accel_dynamic_mps2 {
            c.noise.accel_dynamic_mps2 = s;
        }
        if let Some(s) = self.reference_sigma_nt {
            c.reference_sigma.mag_nt = s;
        }
        c.calibration = calibration;
        Ok(c)
    }
}

fn load_samples(path: &std::path::Path) -> BindResult<RunSamples> {
    let run = load_run(path)?;
    if run.counts[0] == 0 || run.counts[1] == 0 {
        return Err(BindError::adsim(
            Exc::RunFile,
            format!(
                "{}: no decoded {} samples: nothing to align",
                path.display(),
                if run.counts[0] == 0 {
                    "magnetometer (/mag)"
                } else {
                    "IMU (/imu)"
                }
            ),
        ));
    }
    Ok(run)
}

fn solution_channel(
    py: Python<'_>,
    topic: &str,
    outputs: &[AttitudeOutput],
    pick: impl Fn(&AttitudeOutput) -> Option<Result<&AttitudeEstimate, String>>,
) -> PyResult<(Py<PyChannel>, Vec<Option<String>>)> {
    let n = outputs.len();
    let mut c = Cols::default();
    c.i("log_time_ns");
    c.f("q", &[4]);
    c.f("euler_deg", &[3]);
    c.f("euler_std_deg", &[3]);
    c.f("covariance", &[3, 3]);
    c.f("loss", &[]);
    c.b("valid");
    let mut errors = Vec::with_capacity(n);
    for o in outputs {
        c.i64s[0].1.push(o.epoch.t_ns);
        match pick(o) {
            Some(Ok(e)) => {
                c.f64s[0].2.extend(e.quaternion_wxyz());
                c.f64s[1].2.extend(e.euler_deg());
                c.f64s[2].2.extend(e.euler_std_rad.map(f64::to_degrees));
                c.f64s[3]
                    .2
                    .extend((0..9).map(|k| e.covariance_rad2[(k / 3, k % 3)]));
                c.f64s[4].2.push(e.loss);
                c.bools[0].1.push(true);
                errors.push(None);
            }
            other => {
                for (col, width) in c.f64s.iter_mut().zip([4, 3, 3, 9, 1]) {
                    col.2.extend(std::iter::repeat_n(f64::NAN, width));
                }
                c.bools[0].1.push(false);
                errors.push(other.and_then(Result::err));
            }
        }
    }
    Ok((Py::new(py, PyChannel::from_cols(py, topic, n, c)?)?, errors))
}

/// The attitude of every aligned epoch of a run, raw and calibrated (see `attitude`).
#[pyclass(name = "RunAttitude", module = "adsim", frozen)]
pub(crate) struct PyRunAttitude {
    /// Epoch inputs: log_time_ns (the IMU sample's), mag_nt, accel_mps2, rate_rps (N, 3), sensor
    /// frame, uncalibrated; mag_reference_ned_nt (N, 3); gravity_mps2; lat_deg, lon_deg, height_m
    /// of the reference; flags no_usable_fix, site_reference, stale_fix, reconstructed_time.
    #[pyo3(get)]
    epochs: Py<PyChannel>,
    /// QUEST on the raw vectors: log_time_ns, q (N, 4), euler_deg, euler_std_deg (N, 3),
    /// covariance (N, 3, 3) rad², loss, valid (NaN rows where QUEST failed).
    #[pyo3(get)]
    uncalibrated: Py<PyChannel>,
    /// QUEST on the calibrated vectors (None without a calibration).
    #[pyo3(get)]
    calibrated: Option<Py<PyChannel>>,
    /// Why an epoch's uncalibrated solution failed (None where it did not).
    #[pyo3(get)]
    uncalibrated_errors: Vec<Option<String>>,
    /// Why an epoch's calibrated solution failed.
    #[pyo3(get)]
    calibrated_errors: Vec<Option<String>>,
    /// The aligner's counters (epochs, dropped samples, fixes, ...).
    #[pyo3(get)]
    align_stats: Py<PyDict>,
    /// How the run file ended if it was cut.
    #[pyo3(get)]
    truncated: Option<String>,
}

#[pymethods]
impl PyRunAttitude {
    fn __len__(&self) -> usize {
        self.epochs.get().len
    }

    fn __repr__(&self) -> String {
        format!(
            "RunAttitude({} epochs, calibrated: {})",
            self.epochs.get().len,
            if self.calibrated.is_some() {
                "yes"
            } else {
                "no"
            }
        )
    }
}

/// The attitude of a run, epoch by epoch, exactly as `adsim attitude` computes it.
#[pyfunction]
#[pyo3(signature = (run, calibration = None, *, site = None, pdop_limit = None, mag_weight = None, accel_weight = None, mag_noise_nt = None, accel_noise_mps2 = None, accel_dynamic_mps2 = None, reference_sigma_nt = None))]
#[allow(clippy::too_many_arguments)]
fn attitude(
    py: Python<'_>,
    run: &Bound<'_, PyAny>,
    calibration: Option<&Bound<'_, PyAny>>,
    site: Option<[f64; 3]>,
    pdop_limit: Option<f64>,
    mag_weight: Option<f64>,
    accel_weight: Option<f64>,
    mag_noise_nt: Option<f64>,
    accel_noise_mps2: Option<f64>,
    accel_dynamic_mps2: Option<f64>,
    reference_sigma_nt: Option<f64>,
) -> PyResult<PyRunAttitude> {
    let path = run_path(run)?;
    let cal = calibration_arg(py, calibration)?;
    let has_cal = cal.is_some();
    let process = Process {
        site,
        pdop_limit,
        mag_weight,
        accel_weight,
        mag_noise_nt,
        accel_noise_mps2,
        accel_dynamic_mps2,
        reference_sigma_nt,
    };
    let config = process.config(cal)?;
    let (samples, outputs, stats) = py.detached(|| {
        let samples = load_samples(&path)?;
        let (outputs, stats) = replay(&samples, config)
            .map_err(|e| BindError::value(format!("attitude pipeline: {e}")))?;
        Ok((samples, outputs, stats))
    })?;
    let n = outputs.len();
    let mut e = Cols::default();
    e.i("log_time_ns");
    for name in ["mag_nt", "accel_mps2", "rate_rps", "mag_reference_ned_nt"] {
        e.f(name, &[3]);
    }
    for name in ["gravity_mps2", "lat_deg", "lon_deg", "height_m"] {
        e.f(name, &[]);
    }
    for name in [
        "no_usable_fix",
        "site_reference",
        "stale_fix",
        "reconstructed_time",
    ] {
        e.b(name);
    }
    for o in &outputs {
        let ep = &o.epoch;
        e.i64s[0].1.push(ep.t_ns);
        e.f64s[0].2.extend(ep.mag_nt);
        e.f64s[1].2.extend(ep.accel_mps2);
        e.f64s[2].2.extend(ep.rate_rps);
        e.f64s[3].2.extend(ep.reference.mag_in_ned_nt);
        e.f64s[4].2.push(ep.reference.gravity_mps2);
        e.f64s[5].2.push(ep.reference.position.lat_deg);
        e.f64s[6].2.push(ep.reference.position.lon_deg);
        e.f64s[7].2.push(ep.reference.position.height_m);
        let f = &ep.flags;
        for (col, v) in e.bools.iter_mut().zip([
            f.no_usable_fix,
            f.site_reference,
            f.stale_fix,
            f.reconstructed_time,
        ]) {
            col.1.push(v);
        }
    }
    let epochs = Py::new(py, PyChannel::from_cols(py, "epochs", n, e)?)?;
    let (uncalibrated, uncalibrated_errors) =
        solution_channel(py, "uncalibrated", &outputs, |o| {
            Some(o.uncalibrated.as_ref().map_err(|e| e.to_string()))
        })?;
    let (calibrated, calibrated_errors) = if has_cal {
        let (ch, errs) = solution_channel(py, "calibrated", &outputs, |o| {
            o.calibrated
                .as_ref()
                .map(|r| r.as_ref().map_err(|e| e.to_string()))
        })?;
        (Some(ch), errs)
    } else {
        (None, Vec::new())
    };
    let align_stats = PyDict::new(py);
    for (k, v) in [
        ("epochs", stats.epochs),
        ("epochs_without_usable_fix", stats.epochs_without_usable_fix),
        ("dropped_before_first_mag", stats.dropped_before_first_mag),
        ("dropped_mag_gap", stats.dropped_mag_gap),
        ("dropped_no_reference", stats.dropped_no_reference),
        ("dropped_overflow", stats.dropped_overflow),
        ("mag_out_of_order", stats.mag_out_of_order),
        ("fixes", stats.fixes),
        ("usable_fixes", stats.usable_fixes),
        ("reference_errors", stats.reference_errors),
    ] {
        align_stats.set_item(k, v)?;
    }
    Ok(PyRunAttitude {
        epochs,
        uncalibrated,
        calibrated,
        uncalibrated_errors,
        calibrated_errors,
        align_stats: align_stats.unbind(),
        truncated: samples.truncated,
    })
}

/// The calibration data `adsim calibrate` takes from a run: samples and per-sample reference
/// magnitude (|IGRF| at the latest usable fix for the magnetometer; normal gravity on static
/// intervals for the accelerometer).
#[pyfunction]
#[pyo3(signature = (run, sensor = "mag", *, site = None, pdop_limit = None))]
fn calibration_data<'py>(
    py: Python<'py>,
    run: &Bound<'py, PyAny>,
    sensor: &str,
    site: Option<[f64; 3]>,
    pdop_limit: Option<f64>,
) -> PyResult<(Bound<'py, PyAny>, Bound<'py, PyAny>)> {
    let path = run_path(run)?;
    let accel = match sensor {
        "mag" | "magnetometer" => false,
        "accel" | "accelerometer" => true,
        other => {
            return Err(BindError::value(format!(
                "sensor: expected \"mag\" or \"accel\", got {other:?}"
            ))
            .into());
        }
    };
    let config = Process {
        site,
        pdop_limit,
        ..Process::default()
    }
    .config(None)?;
    let data = py.detached(|| {
        let samples = load_samples(&path)?;
        Ok(if accel {
            accelerometer_data(&samples, &config.align, &StaticDetector::default())
        } else {
            magnetometer_data(&samples, &config.align)
        })
    })?;
    let n = data.samples.len();
    Ok((
        to_numpy(
            py,
            &[n, 3],
            data.samples.iter().flatten().copied().collect(),
        )?,
        to_numpy(py, &[n], data.reference)?,
    ))
}
