//! Run files (MCAP) as numpy arrays: read once, in file order, with the GIL released, into one
//! set of columns per channel.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::OnceLock;

use adsim_io::run::{
    AttitudeKind, KeptPayload, RunError, RunMessage, RunReader, StoredMessage, TopicKind,
};
use pyo3::intern;
use pyo3::prelude::*;
use pyo3::sync::PyOnceLock;
use pyo3::types::{PyBytes, PyDict, PyList};

use crate::convert::{array_of, to_numpy};
use crate::detach::Detach;
use crate::error::{BindError, BindResult, Exc};

pub(crate) fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<PyChannel>()?;
    m.add_class::<PyRun>()?;
    m.add_function(wrap_pyfunction!(read_run, m)?)?;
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

// --- run files ----------------------------------------------------------------------------------

/// Typed columns of one channel, filled without the GIL.
#[derive(Default)]
pub(super) struct Cols {
    /// (name, trailing shape, values).
    pub(super) f64s: Vec<(&'static str, Vec<usize>, Vec<f64>)>,
    pub(super) i64s: Vec<(&'static str, Vec<i64>)>,
    pub(super) i16s: Vec<(&'static str, Vec<usize>, Vec<i16>)>,
    pub(super) u16s: Vec<(&'static str, Vec<u16>)>,
    pub(super) bools: Vec<(&'static str, Vec<bool>)>,
}

impl Cols {
    pub(super) fn f(&mut self, name: &'static str, tail: &[usize]) -> usize {
        self.f64s.push((name, tail.to_vec(), Vec::new()));
        self.f64s.len() - 1
    }
    pub(super) fn i(&mut self, name: &'static str) -> usize {
        self.i64s.push((name, Vec::new()));
        self.i64s.len() - 1
    }
    pub(super) fn b(&mut self, name: &'static str) -> usize {
        self.bools.push((name, Vec::new()));
        self.bools.len() - 1
    }
    /// Room for `n` more rows in every column.
    pub(super) fn reserve(&mut self, n: usize) {
        let rows = |tail: &[usize]| n.saturating_mul(tail.iter().product());
        for (_, tail, v) in &mut self.f64s {
            v.reserve(rows(tail));
        }
        for (_, tail, v) in &mut self.i16s {
            v.reserve(rows(tail));
        }
        for (_, v) in &mut self.i64s {
            v.reserve(n);
        }
        for (_, v) in &mut self.u16s {
            v.reserve(n);
        }
        for (_, v) in &mut self.bools {
            v.reserve(n);
        }
    }
}

/// One channel of a run: named numpy columns of equal length N, in file order.
///
/// Columns are attributes (``run.mag.field_nt``) and items (``run.mag["field_nt"]``);
/// ``keys()`` lists them. ``log_time_ns`` (int64, ns since the Unix epoch, UTC) is the host
/// receive time of each message.
#[pyclass(name = "Channel", module = "adsim", frozen)]
pub(crate) struct PyChannel {
    topic: String,
    pub(super) len: usize,
    /// (name, array), in a fixed order: time columns first.
    columns: Vec<(String, Py<PyAny>)>,
}

impl PyChannel {
    pub(super) fn from_cols(
        py: Python<'_>,
        topic: &str,
        len: usize,
        cols: Cols,
    ) -> PyResult<PyChannel> {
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
    /// The MCAP topic (or "epochs", "uncalibrated", "calibrated").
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

    /// A pandas DataFrame indexed by the log time (UTC, named "time"); (N, k) columns
    /// become ``name_x/y/z`` (``q_w/x/y/z``, ``euler_deg_roll/pitch/heading``) or
    /// ``name_0..``. Needs pandas.
    fn to_pandas<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let pandas = import_pandas(py)?;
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
    attitude: [(usize, Cols); 3],
    log: Vec<(i64, String, String, String)>,
    /// The truth, raw and tx payloads as stored, decoded on the first look.
    truth: Kept,
    raw: Kept,
    tx: Kept,
    /// Messages that did not decode while reading, with their place in the file.
    bad_messages: Vec<(u64, String)>,
    truncated: Option<String>,
    metadata: Vec<(String, BTreeMap<String, String>)>,
    attachments: Vec<(String, String, Vec<u8>)>,
}

/// The channel of kept payloads: what decoding them needs.
struct KeptChannel {
    kind: TopicKind,
    topic: String,
    message_encoding: String,
}

/// Payloads of some channels copied out of the reader as stored (one buffer), decoded on the
/// first look through [`KeptPayload`], the reader's own code: the same values and the same
/// errors as decoding them while reading, in a fraction of the reading's time for those who
/// never look (the raw bytes and the truth texts are most of a run's messages).
#[derive(Default)]
pub(crate) struct Kept {
    channels: Vec<KeptChannel>,
    /// Per message: its index among all the file's messages (the order of bad messages),
    /// its channel in `channels`, its log time and the end of its payload in `data`.
    seq: Vec<u64>,
    channel: Vec<u16>,
    times: Vec<i64>,
    ends: Vec<usize>,
    data: Vec<u8>,
    /// The channel of a topic seen while reading, by the address of the reader's topic
    /// string (stable while the reader lives; cleared when it is dropped).
    seen: Vec<(usize, usize, u16)>,
}

impl Kept {
    fn push(&mut self, seq: u64, stored: &StoredMessage<'_>) {
        let (topic, encoding) = (stored.topic(), stored.message_encoding());
        let key = (topic.as_ptr() as usize, encoding.as_ptr() as usize);
        let channel = match self.seen.iter().find(|(t, e, _)| (*t, *e) == key) {
            Some(&(_, _, c)) => c,
            None => {
                let c = match self
                    .channels
                    .iter()
                    .position(|c| c.topic == topic && c.message_encoding == encoding)
                {
                    Some(c) => c,
                    None => {
                        self.channels.push(KeptChannel {
                            kind: stored.kind().clone(),
                            topic: topic.to_owned(),
                            message_encoding: encoding.to_owned(),
                        });
                        self.channels.len() - 1
                    }
                };
                // More distinct channels than a u16 channel id can name do not exist.
                let c = u16::try_from(c).unwrap_or(u16::MAX);
                self.seen.push((key.0, key.1, c));
                c
            }
        };
        self.seq.push(seq);
        self.channel.push(channel);
        self.times.push(stored.log_time_ns());
        self.data.extend_from_slice(stored.data());
        self.ends.push(self.data.len());
    }

    /// Done reading: the reader's addresses are no longer valid keys.
    fn reader_closed(&mut self) {
        self.seen = Vec::new();
    }

    fn len(&self) -> usize {
        self.seq.len()
    }

    /// Message `i` as the reader gave it (the publish time is not kept: decoding the raw, tx
    /// and truth channels does not read it).
    fn payload(&self, i: usize) -> Option<KeptPayload<'_>> {
        let start = if i == 0 { 0 } else { *self.ends.get(i - 1)? };
        let c = self.channels.get(usize::from(*self.channel.get(i)?))?;
        let t = *self.times.get(i)?;
        Some(KeptPayload {
            kind: &c.kind,
            topic: &c.topic,
            message_encoding: &c.message_encoding,
            log_time_ns: t,
            publish_time_ns: t,
            data: self.data.get(start..*self.ends.get(i)?)?,
        })
    }
}

/// The raw or tx channels decoded: device -> chunks, and the messages that did not decode.
pub(crate) struct ChunkPart {
    chunks: BTreeMap<&'static str, Chunks>,
    bad: Vec<(u64, String)>,
}

/// Decodes kept raw or tx payloads as `read_run` did while reading: each device's chunks in
/// one buffer (a device is listed once one of its messages is seen, even if none decodes).
fn decode_chunks(kept: &Kept) -> ChunkPart {
    let mut part = ChunkPart {
        chunks: BTreeMap::new(),
        bad: Vec::new(),
    };
    for i in 0..kept.len() {
        let Some(p) = kept.payload(i) else { continue };
        let (TopicKind::Raw(device) | TopicKind::Tx(device)) = p.kind else {
            continue;
        };
        let chunks = part.chunks.entry(device.name()).or_insert_with(Chunks::new);
        if let Err(e) = chunks.push(&p) {
            part.bad.push((kept.seq[i], e.to_string()));
        }
    }
    part
}

/// The truth channels decoded: suffix -> texts, and the messages that did not decode.
pub(crate) struct TruthPart {
    texts: BTreeMap<String, TruthTexts>,
    bad: Vec<(u64, String)>,
}

/// Decodes kept truth payloads as `read_run` did while reading: a JSON text as stored once it
/// is checked to be JSON (what parsing it and writing it again gives, for the compact JSON
/// adsim writes, without building the tree), anything else through the reader's decoding
/// (its value written again, or why it is not JSON).
fn decode_truth(kept: &Kept) -> TruthPart {
    let mut part = TruthPart {
        texts: BTreeMap::new(),
        bad: Vec::new(),
    };
    for i in 0..kept.len() {
        let Some(p) = kept.payload(i) else { continue };
        let TopicKind::Truth(suffix) = p.kind else {
            continue;
        };
        if p.message_encoding == "json"
            && let Some(text) = p.json_text()
        {
            part.texts
                .entry(suffix.clone())
                .or_default()
                .push(p.log_time_ns, text);
            continue;
        }
        match p.decode() {
            Ok(RunMessage::Truth {
                topic_suffix,
                log_time_ns,
                value,
            }) => part
                .texts
                .entry(topic_suffix)
                .or_default()
                .push(log_time_ns, &value.to_string()),
            Ok(_) => {}
            Err(e) => part.bad.push((kept.seq[i], e.to_string())),
        }
    }
    part
}

/// The byte chunks of one raw or tx channel, in one buffer: chunk `i` is
/// `data[offsets[i]..offsets[i + 1]]`, received at `times[i]`.
pub(crate) struct Chunks {
    times: Vec<i64>,
    data: Vec<u8>,
    offsets: Vec<i64>,
}

impl Chunks {
    fn new() -> Self {
        Chunks {
            times: Vec::new(),
            data: Vec::new(),
            offsets: vec![0],
        }
    }

    /// Appends the chunk of a raw or tx message (left as it was on an error).
    fn push(&mut self, kept: &KeptPayload<'_>) -> Result<(), RunError> {
        kept.append_bytes(&mut self.data)?;
        self.times.push(kept.log_time_ns);
        // A buffer in memory is far below i64::MAX bytes.
        self.offsets
            .push(i64::try_from(self.data.len()).unwrap_or(i64::MAX));
        Ok(())
    }
}

/// The JSON texts of one truth channel, as stored, joined by commas (the elements of a JSON
/// array), with their times: parsed once, on the first look at :attr:`Run.truth`.
#[derive(Default)]
pub(crate) struct TruthTexts {
    times: Vec<i64>,
    joined: String,
}

impl TruthTexts {
    fn push(&mut self, t: i64, text: &str) {
        if !self.times.is_empty() {
            self.joined.push(',');
        }
        self.joined.push_str(text);
        self.times.push(t);
    }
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
        "accel_rejected",
        "mag_rejected",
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
        attitude: [
            (0, attitude_cols()),
            (0, attitude_cols()),
            (0, attitude_cols()),
        ],
        log: Vec::new(),
        truth: Kept::default(),
        raw: Kept::default(),
        tx: Kept::default(),
        bad_messages: Vec::new(),
        truncated: None,
        metadata: Vec::new(),
        attachments: Vec::new(),
    };
    let mut reader = RunReader::open(path)?;
    // The index of each message in the file (the order of bad messages).
    let mut seq: u64 = 0;
    while let Some(item) = reader.next_stored() {
        let this = seq;
        seq += 1;
        let decoded = item.and_then(|stored| {
            // Truth, raw and tx payloads are kept as stored and decoded on the first look.
            let kept = match stored.kind() {
                TopicKind::Truth(_) => Some(&mut data.truth),
                TopicKind::Raw(_) => Some(&mut data.raw),
                TopicKind::Tx(_) => Some(&mut data.tx),
                _ => None,
            };
            if let Some(kept) = kept {
                kept.push(this, &stored);
                return Ok(None);
            }
            stored.decode().map(Some)
        });
        let message = match decoded {
            Ok(Some(m)) => m,
            Ok(None) => continue,
            Err(e @ RunError::BadMessage { .. }) => {
                data.bad_messages.push((this, e.to_string()));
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
                    AttitudeKind::Filtered => 2,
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
                    f.accel_rejected,
                    f.mag_rejected,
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
            _ => {}
        }
    }
    data.truncated = reader.truncated();
    drop(reader);
    for kept in [&mut data.truth, &mut data.raw, &mut data.tx] {
        kept.reader_closed();
    }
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

/// A run file read into memory (see :func:`read_run`).
#[pyclass(name = "Run", module = "adsim", frozen)]
pub(crate) struct PyRun {
    /// The file.
    #[pyo3(get)]
    pub(super) path: PathBuf,
    /// ``/mag``: log_time_ns; field_nt (N, 3) float64 (sensor frame, uncalibrated); counts
    /// (N, 3) int16; saturated (N,) bool.
    #[pyo3(get)]
    mag: Py<PyChannel>,
    /// ``/imu``: log_time_ns; rate_rps, specific_force_mps2 (N, 3); temperature_c (N,);
    /// counter (N,) uint16.
    #[pyo3(get)]
    imu: Py<PyChannel>,
    /// ``/gps/fix``: log_time_ns, publish_time_ns (the fix's UTC time); lat_deg, lon_deg,
    /// height_m (WGS-84 ellipsoidal); pdop, hdop, vdop, satellites (NaN where absent);
    /// velocity_ned_mps (N, 3); usable (N,) bool.
    #[pyo3(get)]
    gps: Py<PyChannel>,
    /// ``/attitude/uncalibrated``: log_time_ns; q (N, 4) w, x, y, z; euler_deg,
    /// euler_std_deg (N, 3) roll, pitch, heading; covariance (N, 3, 3) rad^2; loss;
    /// no_fix, stale_fix, reconstructed_time, degenerate_geometry, accel_rejected,
    /// mag_rejected (N,) bool (the last two: the filter's gating, false elsewhere).
    #[pyo3(get)]
    attitude_uncalibrated: Py<PyChannel>,
    /// ``/attitude/calibrated``: as :attr:`attitude_uncalibrated`.
    #[pyo3(get)]
    attitude_calibrated: Py<PyChannel>,
    /// ``/attitude/filtered``: the gyro-aided filter's attitude, as
    /// :attr:`attitude_uncalibrated` (loss is NaN; accel_rejected, mag_rejected: the epoch's
    /// update was gated out).
    #[pyo3(get)]
    attitude_filtered: Py<PyChannel>,
    /// ``/log``: (log_time_ns, level, name, message).
    #[pyo3(get)]
    log: Py<PyList>,
    /// The truth, raw and tx payloads as stored, decoded on the first look at any of
    /// :attr:`truth`, :attr:`raw`, :attr:`tx`, :attr:`raw_buffers`, :attr:`tx_buffers` or
    /// :attr:`bad_messages` (without the GIL; each part once).
    kept_truth: Kept,
    kept_raw: Kept,
    kept_tx: Kept,
    truth_part: OnceLock<TruthPart>,
    raw_part: OnceLock<ChunkPart>,
    tx_part: OnceLock<ChunkPart>,
    /// The truth's texts parsed (one `json.loads` per channel).
    truth: PyOnceLock<Py<PyDict>>,
    /// The raw and tx channels as one buffer each.
    raw_chunks: PyOnceLock<Vec<ChunkChannel>>,
    tx_chunks: PyOnceLock<Vec<ChunkChannel>>,
    /// Their chunks as a list of bytes each, made on the first look at :attr:`raw` / :attr:`tx`.
    raw: PyOnceLock<Py<PyDict>>,
    tx: PyOnceLock<Py<PyDict>>,
    /// The messages that did not decode while reading, with their place in the file.
    bad_while_reading: Vec<(u64, String)>,
    bad_messages: OnceLock<Vec<String>>,
    /// How the file ended if it was cut (a killed logger); the messages before the cut are
    /// all there. None for a clean file.
    #[pyo3(get)]
    truncated: Option<String>,
    /// MCAP metadata records (clean files only).
    #[pyo3(get)]
    metadata: Py<PyDict>,
    /// Attachments by name, e.g. "config.json", "cal.json" (clean files only).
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

    /// ``/truth/<suffix>`` of simulated runs: suffix -> [(log_time_ns, value)].
    #[getter]
    fn truth(&self, py: Python<'_>) -> PyResult<Py<PyDict>> {
        self.truth
            .get_or_try_init(py, || truth_dict(py, &self.truth_part(py).texts))
            .map(|d| d.clone_ref(py))
    }

    /// ``/<device>/raw``: device ("mag", "imu", "gps") -> (log_time_ns, chunks as read).
    #[getter]
    fn raw(&self, py: Python<'_>) -> PyResult<Py<PyDict>> {
        self.raw
            .get_or_try_init(py, || chunk_lists(py, self.raw_chunks(py)?))
            .map(|d| d.clone_ref(py))
    }

    /// ``/<device>/tx``: bytes sent to each device, as :attr:`raw`.
    #[getter]
    fn tx(&self, py: Python<'_>) -> PyResult<Py<PyDict>> {
        self.tx
            .get_or_try_init(py, || chunk_lists(py, self.tx_chunks(py)?))
            .map(|d| d.clone_ref(py))
    }

    /// ``/<device>/raw`` in one buffer per device: device -> (log_time_ns (N,) int64, data
    /// bytes, offsets (N + 1,) int64); chunk ``i`` is ``data[offsets[i]:offsets[i + 1]]``
    /// (what ``raw[device][1][i]`` holds), and ``data`` is the device's byte stream.
    #[getter]
    fn raw_buffers(&self, py: Python<'_>) -> PyResult<Py<PyDict>> {
        buffer_dict(py, self.raw_chunks(py)?)
    }

    /// ``/<device>/tx`` in one buffer per device, as :attr:`raw_buffers`.
    #[getter]
    fn tx_buffers(&self, py: Python<'_>) -> PyResult<Py<PyDict>> {
        buffer_dict(py, self.tx_chunks(py)?)
    }

    /// Messages whose payload did not decode (skipped).
    #[getter]
    fn bad_messages(&self, py: Python<'_>) -> Vec<String> {
        let parts = (self.truth_part(py), self.raw_part(py), self.tx_part(py));
        py.detach(|| {
            self.bad_messages
                .get_or_init(|| {
                    let mut all: Vec<&(u64, String)> = self
                        .bad_while_reading
                        .iter()
                        .chain(&parts.0.bad)
                        .chain(&parts.1.bad)
                        .chain(&parts.2.bad)
                        .collect();
                    // in file order, as they were met when everything was decoded while reading
                    all.sort_by_key(|(seq, _)| *seq);
                    all.into_iter().map(|(_, m)| m.clone()).collect()
                })
                .clone()
        })
    }

    /// The six channels as pandas DataFrames, by attribute name. Needs pandas.
    fn to_pandas<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let d = PyDict::new(py);
        for (name, ch) in [
            ("mag", &self.mag),
            ("imu", &self.imu),
            ("gps", &self.gps),
            ("attitude_uncalibrated", &self.attitude_uncalibrated),
            ("attitude_calibrated", &self.attitude_calibrated),
            ("attitude_filtered", &self.attitude_filtered),
        ] {
            d.set_item(name, ch.get().to_pandas(py)?)?;
        }
        Ok(d)
    }
}

impl PyRun {
    /// The truth decoded (once; the GIL is released while it is, and while another thread
    /// is decoding it, so the two never wait on each other).
    fn truth_part(&self, py: Python<'_>) -> &TruthPart {
        py.detach(|| {
            self.truth_part
                .get_or_init(|| decode_truth(&self.kept_truth))
        })
    }

    fn raw_part(&self, py: Python<'_>) -> &ChunkPart {
        py.detach(|| self.raw_part.get_or_init(|| decode_chunks(&self.kept_raw)))
    }

    fn tx_part(&self, py: Python<'_>) -> &ChunkPart {
        py.detach(|| self.tx_part.get_or_init(|| decode_chunks(&self.kept_tx)))
    }

    fn raw_chunks(&self, py: Python<'_>) -> PyResult<&[ChunkChannel]> {
        self.raw_chunks
            .get_or_try_init(py, || chunk_channels(py, &self.raw_part(py).chunks))
            .map(Vec::as_slice)
    }

    fn tx_chunks(&self, py: Python<'_>) -> PyResult<&[ChunkChannel]> {
        self.tx_chunks
            .get_or_try_init(py, || chunk_channels(py, &self.tx_part(py).chunks))
            .map(Vec::as_slice)
    }
}

/// pandas, or a `ModuleNotFoundError` that says how to get it (the package's `pandas` extra).
fn import_pandas(py: Python<'_>) -> PyResult<Bound<'_, PyModule>> {
    py.import(intern!(py, "pandas")).map_err(|e| {
        if e.is_instance_of::<pyo3::exceptions::PyImportError>(py) {
            let err = pyo3::exceptions::PyModuleNotFoundError::new_err(
                "to_pandas() needs pandas, which is not installed: pip install pandas, or install \
                 adsim with its pandas extra: pip install './crates/adsim-py[pandas]' \
                 (a wheel: pip install --find-links dist 'adsim[pandas]')",
            );
            err.set_cause(py, Some(e));
            err
        } else {
            e
        }
    })
}

/// One raw or tx channel as Python objects: its times, its one buffer and the offsets of its
/// chunks (kept here too, so the list of chunks is cut from what was read whatever a caller
/// does to the arrays it was handed).
struct ChunkChannel {
    device: &'static str,
    times: Py<PyAny>,
    data: Py<PyBytes>,
    offsets_array: Py<PyAny>,
    offsets: Vec<i64>,
}

fn chunk_channels(
    py: Python<'_>,
    channels: &BTreeMap<&'static str, Chunks>,
) -> PyResult<Vec<ChunkChannel>> {
    channels
        .iter()
        .map(|(device, c)| {
            let n = c.times.len();
            Ok(ChunkChannel {
                device,
                times: array_of(py, &[n], c.times.clone())?.unbind(),
                data: PyBytes::new(py, &c.data).unbind(),
                offsets_array: array_of(py, &[n + 1], c.offsets.clone())?.unbind(),
                offsets: c.offsets.clone(),
            })
        })
        .collect()
}

/// device -> (times, data, offsets).
fn buffer_dict(py: Python<'_>, channels: &[ChunkChannel]) -> PyResult<Py<PyDict>> {
    let d = PyDict::new(py);
    for c in channels {
        d.set_item(
            c.device,
            (
                c.times.clone_ref(py),
                c.data.clone_ref(py),
                c.offsets_array.clone_ref(py),
            ),
        )?;
    }
    Ok(d.unbind())
}

/// device -> (times, [chunk bytes]) (the same times array as [`buffer_dict`]'s).
fn chunk_lists(py: Python<'_>, channels: &[ChunkChannel]) -> PyResult<Py<PyDict>> {
    let d = PyDict::new(py);
    for c in channels {
        let bytes = c.data.bind(py).as_bytes();
        let chunk = |w: &[i64]| -> PyResult<Bound<'_, PyBytes>> {
            let range = usize::try_from(w[0])
                .ok()
                .zip(usize::try_from(w[1]).ok())
                .and_then(|(a, b)| bytes.get(a..b))
                .ok_or_else(|| BindError::value(format!("offsets {w:?} outside the data")))?;
            Ok(PyBytes::new(py, range))
        };
        let chunks = c
            .offsets
            .windows(2)
            .map(chunk)
            .collect::<PyResult<Vec<_>>>()?;
        d.set_item(c.device, (c.times.clone_ref(py), PyList::new(py, chunks)?))?;
    }
    Ok(d.unbind())
}

/// suffix -> [(log_time_ns, value)], each channel's texts parsed by one `json.loads` of the
/// JSON array they make. (A serde visitor that builds the Python objects itself was measured
/// slower than Python's parser on an hour run, 0.94 s against 0.84 s: Python's parser shares
/// repeated keys and parses numbers fast.)
fn truth_dict(py: Python<'_>, texts: &BTreeMap<String, TruthTexts>) -> PyResult<Py<PyDict>> {
    let json = py.import(intern!(py, "json"))?;
    let truth = PyDict::new(py);
    for (suffix, t) in texts {
        let array = format!("[{}]", t.joined);
        let values = json
            .call_method1(intern!(py, "loads"), (array,))?
            .cast_into::<PyList>()?;
        if values.len() != t.times.len() {
            return Err(BindError::value(format!(
                "/truth/{suffix}: {} texts parsed into {} values",
                t.times.len(),
                values.len()
            ))
            .into());
        }
        let items = t
            .times
            .iter()
            .zip(values.iter())
            .map(|(time, v)| (*time, v));
        truth.set_item(suffix, PyList::new(py, items)?)?;
    }
    Ok(truth.unbind())
}

/// Read a run file (MCAP, as written by ``adsim live`` or ``adsim simulate``).
///
/// A file cut short (a killed logger) reads up to the cut: :attr:`Run.truncated` says where.
///
/// Raises
/// ------
/// FileNotFoundError, PermissionError, OSError
///     The file cannot be opened.
/// RunFileError
///     Not an MCAP file, or unreadable MCAP.
#[pyfunction]
fn read_run(py: Python<'_>, path: PathBuf) -> PyResult<PyRun> {
    let data = py.detached(|| read_run_data(&path))?;
    let channel = |(n, cols): (usize, Cols), topic: &str| -> PyResult<Py<PyChannel>> {
        Py::new(py, PyChannel::from_cols(py, topic, n, cols)?)
    };
    let [att_uncal, att_cal, att_filt] = data.attitude;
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
        attitude_filtered: channel(att_filt, "/attitude/filtered")?,
        log: PyList::new(py, data.log)?.unbind(),
        kept_truth: data.truth,
        kept_raw: data.raw,
        kept_tx: data.tx,
        truth_part: OnceLock::new(),
        raw_part: OnceLock::new(),
        tx_part: OnceLock::new(),
        truth: PyOnceLock::new(),
        raw_chunks: PyOnceLock::new(),
        tx_chunks: PyOnceLock::new(),
        raw: PyOnceLock::new(),
        tx: PyOnceLock::new(),
        bad_while_reading: data.bad_messages,
        bad_messages: OnceLock::new(),
        truncated: data.truncated,
        metadata: metadata.unbind(),
        attachments: attachments.unbind(),
    })
}
