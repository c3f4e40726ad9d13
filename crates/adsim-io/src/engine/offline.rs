//! Offline processing of a recorded run: load its decoded streams in file order, select the
//! calibration data (magnetometer against IGRF along the path, accelerometer against gravity on
//! static intervals), replay it through the [`Pipeline`], and score the result against the
//! run's truth where it has one.

use std::collections::BTreeMap;
use std::path::Path;

use adsim_core::attitude::{Euler, attitude_error_rad};
pub use adsim_core::calib::accel::StaticDetector;
use adsim_core::calib::accel::detect_static;
use adsim_core::math::{UnitQuaternion, quat_from_wxyz};

use crate::engine::align::{AlignConfig, AlignStats, Aligner};
use crate::engine::gps_motion::GpsMotion;
use crate::engine::pipeline::{
    AttitudeEstimate, AttitudeOutput, Pipeline, PipelineConfig, PipelineError,
};
use crate::protocol::z12::GpsFix;
use crate::run::truth::Truth;
use crate::run::{RunError, RunMessage, RunReader, StoredMessage, TopicKind, fastjson};

pub use crate::engine::runcal::{
    RunCalError, RunCalOptions, RunCalibration, SensorResult, calibrate_run, calibrate_run_file,
};

/// One decoded sample of a run.
#[derive(Clone, Debug, PartialEq)]
pub enum Sample {
    /// `/mag`: receive time, field (nT, sensor frame).
    Mag(i64, [f64; 3]),
    /// `/imu`: receive time, specific force (m/s²), rate (rad/s).
    Imu(i64, [f64; 3], [f64; 3]),
    /// `/gps/fix`: receive time, fix (boxed: a fix is five times a sample's size, and one in
    /// seventy samples; unboxed, every sample of a run would take its size).
    Fix(i64, Box<GpsFix>),
}

/// The decoded streams of a run, in file order, plus its truth.
#[derive(Clone, Debug, Default)]
pub struct RunSamples {
    /// Samples in file (= arrival) order.
    pub samples: Vec<Sample>,
    /// True attitude at each IMU sample, keyed by the IMU sample's receive time (simulated runs).
    pub truth_attitude: BTreeMap<i64, UnitQuaternion<f64>>,
    /// The `truth_calibration.json` attachment (simulated runs).
    pub truth: Option<Truth>,
    /// Run metadata (`run` record).
    pub metadata: BTreeMap<String, String>,
    /// How the file ended, if it was cut.
    pub truncated: Option<String>,
    /// Messages of the channels read here (`/mag`, `/imu`, `/gps/fix`, `/truth/…`) that did
    /// not decode (skipped); the channels not read here are not decoded.
    pub bad_messages: u64,
    /// Of those, messages of the decoded channels (`/mag`, `/imu`, `/gps/fix`) or of the
    /// truth: each is a sample or a truth value missing.
    pub bad_samples: u64,
    /// The first of `bad_samples`' errors.
    pub first_bad_sample: Option<String>,
    /// Size of the file (bytes).
    pub file_len: u64,
    /// Bytes not read when reading stopped (0 for a complete file; for a cut file, the part
    /// after the last readable record).
    pub unread_bytes: u64,
    /// Counts of magnetometer, IMU and GPS samples.
    pub counts: [usize; 3],
}

impl RunSamples {
    /// True when the run's times were reconstructed from nominal rates (imported bare captures).
    pub fn reconstructed_time(&self) -> bool {
        self.metadata
            .get("reconstructed_time")
            .is_some_and(|v| v == "true")
    }
}

/// The part of a `/truth/attitude` message [`load_run`] keeps.
#[derive(serde::Deserialize)]
struct TruthAttitude {
    quaternion_wxyz: Option<[f64; 4]>,
}

/// The part of a `/mag` message [`load_run`] keeps (the other fields are skipped unparsed).
#[derive(serde::Deserialize)]
struct MagField {
    #[serde(deserialize_with = "crate::run::schema::de_f64_array")]
    field_nt: [f64; 3],
}

/// The part of an `/imu` message [`load_run`] keeps.
#[derive(serde::Deserialize)]
struct ImuVectors {
    #[serde(deserialize_with = "crate::run::schema::de_f64_array")]
    rate_rps: [f64; 3],
    #[serde(deserialize_with = "crate::run::schema::de_f64_array")]
    specific_force_mps2: [f64; 3],
}

// The fields used, parsed straight from the payload: the writer's shape by the fast path
// (`run::fastjson`), else serde on the part used. `None` (bad JSON, a missing field) sends the
// message to the general decoding, which says what is wrong.

fn mag_field(m: &StoredMessage<'_>) -> Option<[f64; 3]> {
    fastjson::mag(m.data())
        .map(|msg| msg.field_nt)
        .or_else(|| m.json::<MagField>().ok().map(|f| f.field_nt))
}

/// (specific force m/s², rate rad/s).
fn imu_vectors(m: &StoredMessage<'_>) -> Option<([f64; 3], [f64; 3])> {
    fastjson::imu(m.data())
        .map(|msg| (msg.specific_force_mps2, msg.rate_rps))
        .or_else(|| {
            let v = m.json::<ImuVectors>().ok()?;
            Some((v.specific_force_mps2, v.rate_rps))
        })
}

/// The quaternion alone, without building the message's JSON tree.
fn truth_quaternion(m: &StoredMessage<'_>) -> Option<[f64; 4]> {
    fastjson::truth_quaternion(m.data()).or_else(|| m.json::<TruthAttitude>().ok()?.quaternion_wxyz)
}

/// Reads a run's decoded channels, truth, metadata and attachments.
pub fn load_run(path: &Path) -> Result<RunSamples, RunError> {
    load_run_with(path, true)
}

/// [`load_run`] without the true attitude ([`RunSamples::truth_attitude`] stays empty): what
/// a calibration needs, read faster and kept in less memory. (`calibrate_run_file` keeps even
/// less: [`load_run_compact`] streams the run into the arrays the calibration iterates over.)
pub fn load_run_for_calibration(path: &Path) -> Result<RunSamples, RunError> {
    load_run_with(path, false)
}

fn load_run_with(path: &Path, truth_attitude: bool) -> Result<RunSamples, RunError> {
    let mut samples = Vec::new();
    let mut out = read_run(path, truth_attitude, &mut |s| samples.push(s))?;
    out.samples = samples;
    Ok(out)
}

/// Reads a run, handing each decoded sample to `sink` in file order instead of keeping it:
/// the returned [`RunSamples`] has everything but [`RunSamples::samples`] (empty).
pub fn stream_run(
    path: &Path,
    truth_attitude: bool,
    sink: &mut dyn FnMut(Sample),
) -> Result<RunSamples, RunError> {
    read_run(path, truth_attitude, sink)
}

fn read_run(
    path: &Path,
    truth_attitude: bool,
    sink: &mut dyn FnMut(Sample),
) -> Result<RunSamples, RunError> {
    read_run_seeing_truth(path, truth_attitude, &mut |s, _| sink(s))
}

/// The true attitude by epoch (ns) read so far, as a streaming sink sees it.
pub(crate) type TruthSoFar = BTreeMap<i64, UnitQuaternion<f64>>;

/// [`stream_run`] whose sink also sees the true attitude read so far (every `/truth/attitude`
/// message before the sample in file order; the returned [`RunSamples::truth_attitude`] is
/// the whole run's): what a consumer that scores epochs as they are closed needs.
pub(crate) fn stream_run_seeing_truth(
    path: &Path,
    sink: &mut dyn FnMut(Sample, &TruthSoFar),
) -> Result<RunSamples, RunError> {
    read_run_seeing_truth(path, true, sink)
}

fn read_run_seeing_truth(
    path: &Path,
    truth_attitude: bool,
    sink: &mut dyn FnMut(Sample, &TruthSoFar),
) -> Result<RunSamples, RunError> {
    let mut out = RunSamples::default();
    let mut reader = RunReader::open(path)?;
    let mut truth_message: Option<Truth> = None;
    while let Some(item) = reader.next_stored() {
        let stored = match item {
            Ok(m) => m,
            Err(_) => {
                out.bad_messages += 1;
                continue;
            }
        };
        // Only the channels used here are decoded: the raw bytes, the other truth channels,
        // transforms and locations are most of a run and are skipped undecoded.
        let json = stored.message_encoding() == "json";
        match stored.kind() {
            // The fields used, parsed straight into the sample (`mag_field`, …); anything else
            // takes the general decoding below, which says what is wrong.
            TopicKind::Mag if json => {
                if let Some(field_nt) = mag_field(&stored) {
                    out.counts[0] += 1;
                    sink(
                        Sample::Mag(stored.log_time_ns(), field_nt),
                        &out.truth_attitude,
                    );
                    continue;
                }
            }
            TopicKind::Imu if json => {
                if let Some((specific_force_mps2, rate_rps)) = imu_vectors(&stored) {
                    out.counts[1] += 1;
                    sink(
                        Sample::Imu(stored.log_time_ns(), specific_force_mps2, rate_rps),
                        &out.truth_attitude,
                    );
                    continue;
                }
            }
            TopicKind::Mag | TopicKind::Imu | TopicKind::Fix => {}
            TopicKind::Truth(suffix) if suffix == "calibration" => {}
            TopicKind::Truth(suffix) if suffix == "attitude" && !truth_attitude => continue,
            TopicKind::Truth(suffix) if suffix == "attitude" => {
                if let Some(q) = truth_quaternion(&stored) {
                    if let Some(q) = quat_from_wxyz(q) {
                        out.truth_attitude.insert(stored.log_time_ns(), q);
                    }
                    continue;
                }
            }
            _ => continue,
        }
        match stored.decode() {
            Ok(RunMessage::Mag { log_time_ns, msg }) => {
                out.counts[0] += 1;
                sink(Sample::Mag(log_time_ns, msg.field_nt), &out.truth_attitude);
            }
            Ok(RunMessage::Imu { log_time_ns, msg }) => {
                out.counts[1] += 1;
                sink(
                    Sample::Imu(log_time_ns, msg.specific_force_mps2, msg.rate_rps),
                    &out.truth_attitude,
                );
            }
            Ok(RunMessage::Fix {
                log_time_ns, fix, ..
            }) => {
                out.counts[2] += 1;
                sink(Sample::Fix(log_time_ns, Box::new(fix)), &out.truth_attitude);
            }
            Ok(RunMessage::Truth {
                topic_suffix,
                value,
                ..
            }) if topic_suffix == "calibration" => {
                // The same truth as the attachment, near the start: a cut run keeps it.
                truth_message = serde_json::from_value(value).ok();
            }
            Ok(RunMessage::Truth {
                topic_suffix,
                log_time_ns,
                value,
            }) if topic_suffix == "attitude" => {
                let q = value
                    .get("quaternion_wxyz")
                    .and_then(|v| serde_json::from_value::<[f64; 4]>(v.clone()).ok());
                if let Some(q) = q.and_then(quat_from_wxyz) {
                    out.truth_attitude.insert(log_time_ns, q);
                }
            }
            Ok(_) => {}
            Err(e) => {
                out.bad_messages += 1;
                let sample = match &e {
                    RunError::BadMessage { topic, .. } => {
                        [
                            crate::run::topic::MAG,
                            crate::run::topic::IMU,
                            crate::run::topic::GPS_FIX,
                        ]
                        .contains(&topic.as_str())
                            || topic.starts_with(crate::run::topic::TRUTH_PREFIX)
                    }
                    _ => true,
                };
                if sample {
                    out.bad_samples += 1;
                    out.first_bad_sample.get_or_insert_with(|| e.to_string());
                }
            }
        }
    }
    out.truncated = reader.truncated();
    out.file_len = reader.file_len();
    out.unread_bytes = reader.file_len().saturating_sub(reader.bytes_read());
    // Metadata and attachments: a cut file may have lost them; that is not an error here.
    out.metadata = run_metadata(path);
    if let Ok(atts) = RunReader::attachments(path) {
        out.truth = atts
            .iter()
            .find(|a| a.name == "truth_calibration.json")
            .and_then(|a| a.json().ok())
            .and_then(|v| serde_json::from_value(v).ok());
    }
    if out.truth.is_none() {
        out.truth = truth_message;
    }
    Ok(out)
}

/// The run's `run` metadata record ([`RunSamples::metadata`]); empty when the file has none
/// or has lost its summary (a cut file).
pub fn run_metadata(path: &Path) -> BTreeMap<String, String> {
    let mut out = BTreeMap::new();
    if let Ok(meta) = RunReader::metadata(path) {
        for m in meta.into_iter().filter(|m| m.name == "run") {
            out.extend(m.entries);
        }
    }
    out
}

/// Calibration data of one sensor: samples (sensor frame), per-sample reference magnitude.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct CalibrationData {
    /// Samples (nT or m/s²).
    pub samples: Vec<[f64; 3]>,
    /// Reference magnitude at each sample.
    pub reference: Vec<f64>,
    /// Latitude and longitude (deg) of each sample's reference (its fix, or the site), beside
    /// [`CalibrationData::samples`]: where the reference field's error along the path is the
    /// same ([`adsim_core::calib::path`]). Empty when not recorded (the accelerometer's data).
    pub position_deg: Vec<[f64; 2]>,
    /// Samples whose reference came from the configured site (no usable fix yet).
    pub from_site: usize,
    /// Samples whose reference came from an older fix while the latest was unusable.
    pub without_current_fix: usize,
    /// Samples left out (no reference yet).
    pub skipped: usize,
    /// Static intervals used (accelerometer only).
    pub intervals: usize,
}

/// Aligned epochs in struct-of-arrays form: the magnetometer field interpolated to each IMU
/// time (nT) and that IMU sample's specific force (m/s²), both uncalibrated, sensor frame.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct EpochPairs {
    /// Field at the epoch (nT).
    pub mag_nt: Vec<[f64; 3]>,
    /// Specific force at the epoch (m/s²).
    pub accel_mps2: Vec<[f64; 3]>,
}

impl EpochPairs {
    fn push(&mut self, (m, f): ([f64; 3], [f64; 3])) {
        self.mag_nt.push(m);
        self.accel_mps2.push(f);
    }

    /// Number of epochs.
    pub fn len(&self) -> usize {
        self.mag_nt.len()
    }

    /// True when there are none.
    pub fn is_empty(&self) -> bool {
        self.mag_nt.is_empty()
    }
}

/// What the calibration of a run keeps of it, built while streaming through the run
/// ([`CalibrationRunBuilder`]): no decoded messages, only the per-sample arrays the solver and
/// the self-check iterate over.
#[derive(Clone, Debug, Default)]
pub struct CalibrationRun {
    /// [`magnetometer_data`]: every `/mag` sample with |IGRF| at it.
    pub mag: CalibrationData,
    /// [`accelerometer_data`] with the builder's detector: static IMU samples with gravity.
    pub accel: CalibrationData,
    /// Every IMU specific force, in file order (the tilt spread: its mean direction is known
    /// only at the end, so the angles to it are taken then).
    pub specific_force: Vec<[f64; 3]>,
    /// Every IMU sample's time (s since the run's first IMU sample), in file order, beside
    /// [`CalibrationRun::specific_force`].
    pub imu_time_s: Vec<f64>,
    /// Every IMU sample's angular rate (rad/s), beside [`CalibrationRun::specific_force`]: the
    /// gyro-aided horizontal accelerometer bias ([`adsim_core::calib::gyro_accel`]).
    pub rate_rps: Vec<[f64; 3]>,
    /// Beside [`CalibrationRun::specific_force`]: true for the IMU samples around which the GPS
    /// velocity changed faster than a quasi-static sample allows
    /// ([`crate::engine::gps_motion`]). They are left out of [`CalibrationRun::accel`], of the
    /// quasi-static epochs and of the gyro path's nodes. Empty when no fix carried a velocity.
    pub gps_accelerating: Vec<bool>,
    /// Aligned epochs that are quasi-static by [`StaticDetector::default`] on their specific
    /// force alone (the dip-angle check).
    pub quiet_epochs: EpochPairs,
    /// Aligned epochs quasi-static by the level-road detector
    /// ([`LevelAccelOptions::default`]); `None` when that detector judges as the dip check's
    /// does (the same epochs: [`CalibrationRun::level_epochs`]).
    pub level_quiet_epochs: Option<EpochPairs>,
    /// IGRF inclination (rad) at the last magnetometer sample, from the last usable fix (or
    /// the site): the mirror choice and the planar model's reference.
    pub inclination_rad: Option<f64>,
    /// The IGRF field (NED, nT) at the same place and time as
    /// [`CalibrationRun::inclination_rad`]: the direction on which the reference field's
    /// per-axis σ is projected for a magnitude's and the inclination's σ
    /// ([`crate::engine::pipeline::ReferenceSigma::magnitude_sigma_nt`]).
    pub reference_ned_nt: Option<[f64; 3]>,
    /// The run's truth (simulated runs).
    pub truth: Option<Truth>,
    /// How the file ended, if it was cut.
    pub truncated: Option<String>,
    /// Counts of magnetometer, IMU and GPS samples.
    pub counts: [usize; 3],
}

impl CalibrationRun {
    /// The quasi-static epochs of the level-road detector.
    pub fn level_epochs(&self) -> &EpochPairs {
        self.level_quiet_epochs
            .as_ref()
            .unwrap_or(&self.quiet_epochs)
    }
}

/// [`adsim_core::calib::accel::detect_static`] over a stream: each sample's verdict is given
/// once the half window after it has arrived (or at [`StaticStream::finish`]), with the same
/// window, the same truncation at both ends and the same arithmetic, so the same verdicts.
/// Memory: one window.
struct StaticStream<T> {
    config: StaticDetector,
    valid: bool,
    use_rate: bool,
    half: usize,
    /// The last samples: specific force, rate within the limit, payload.
    buf: std::collections::VecDeque<([f64; 3], bool, T)>,
    /// Index of `buf[0]`.
    first: usize,
    /// Samples pushed.
    n: usize,
    /// Next sample to judge.
    next: usize,
    scratch: Vec<[f64; 3]>,
}

impl<T: Copy> StaticStream<T> {
    fn new(config: StaticDetector, use_rate: bool) -> Self {
        let valid =
            config.window >= 3 && config.max_rate_rps >= 0.0 && config.max_accel_std_mps2 >= 0.0;
        StaticStream {
            config,
            valid,
            use_rate,
            half: config.window / 2,
            buf: std::collections::VecDeque::new(),
            first: 0,
            n: 0,
            next: 0,
            scratch: Vec::new(),
        }
    }

    /// True when this stream gives the verdicts `other` gives (rates are not used by either).
    fn judges_as(&self, other: &Self) -> bool {
        !self.use_rate
            && !other.use_rate
            && self.valid == other.valid
            && (!self.valid
                || (self.config.window == other.config.window
                    && self.config.max_accel_std_mps2.to_bits()
                        == other.config.max_accel_std_mps2.to_bits()))
    }

    fn push(
        &mut self,
        accel: [f64; 3],
        rate: [f64; 3],
        payload: T,
        emit: &mut impl FnMut(T, bool),
    ) {
        let rate_ok = !self.use_rate || {
            let r =
                adsim_core::float::sqrt(rate[0] * rate[0] + rate[1] * rate[1] + rate[2] * rate[2]);
            r.is_finite() && r <= self.config.max_rate_rps
        };
        self.buf.push_back((accel, rate_ok, payload));
        self.n += 1;
        while self.next + self.half < self.n {
            self.judge(self.next + self.half + 1, emit);
        }
        let keep_from = self.next.saturating_sub(self.half);
        while self.first < keep_from {
            self.buf.pop_front();
            self.first += 1;
        }
    }

    fn finish(&mut self, emit: &mut impl FnMut(T, bool)) {
        while self.next < self.n {
            self.judge(self.n, emit);
        }
    }

    /// The verdict of sample `next`, whose window ends before `hi`.
    fn judge(&mut self, hi: usize, emit: &mut impl FnMut(T, bool)) {
        let k = self.next;
        self.next += 1;
        let lo = k.saturating_sub(self.half);
        let window = self.buf.range(lo - self.first..hi - self.first);
        let len = (hi - lo) as f64;
        let mut ok = self.valid && hi - lo >= 3;
        if ok && self.use_rate {
            ok = window.clone().all(|s| s.1);
        }
        if ok {
            self.scratch.clear();
            self.scratch.extend(window.map(|s| s.0));
            let accel = &self.scratch[..];
            for axis in 0..3 {
                let mean = accel.iter().map(|f| f[axis]).sum::<f64>() / len;
                let var = accel
                    .iter()
                    .map(|f| (f[axis] - mean) * (f[axis] - mean))
                    .sum::<f64>()
                    / (len - 1.0);
                // False for a NaN spread too, as in `detect_static`.
                let within = adsim_core::float::sqrt(var) <= self.config.max_accel_std_mps2;
                if !within {
                    ok = false;
                    break;
                }
            }
        }
        emit(self.buf[k - self.first].2, ok);
    }
}

/// A static IMU sample's payload: specific force and the reference gravity with its flags
/// (site reference, no usable fix), if there was a reference.
type ImuPayload = ([f64; 3], Option<(f64, bool, bool)>);

/// Builds a [`CalibrationRun`] from a run's samples in file order, keeping O(1) state besides
/// the arrays it returns: the same reference logic as [`magnetometer_data`],
/// [`accelerometer_data`], the self-check's aligned epochs and [`level_accel_bias`], each with
/// its own [`Aligner`] as they have.
pub struct CalibrationRunBuilder {
    /// References for the magnetometer samples.
    mag_ref: Aligner,
    /// References for the IMU samples.
    imu_ref: Aligner,
    /// Aligned epochs (dip check, level road).
    epochs: Aligner,
    /// Fixes only: the inclination at the end.
    fixes: Aligner,
    last_mag_ns: Option<i64>,
    first_imu_ns: Option<i64>,
    accel_static: StaticStream<(usize, i64, ImuPayload)>,
    /// The accelerometer detector's static samples (index, receive time, payload), judged
    /// against the GPS velocity at the end.
    accel_statics: Vec<(usize, i64, ImuPayload)>,
    imu_count: usize,
    quiet: StaticStream<(EpochPair, i64)>,
    level: Option<StaticStream<(EpochPair, i64)>>,
    /// The quasi-static epochs of `quiet` and `level` with their times, judged against the
    /// GPS velocity at the end.
    quiet_pending: Vec<(EpochPair, i64)>,
    level_pending: Vec<(EpochPair, i64)>,
    gps: GpsMotion,
    out: CalibrationRun,
}

/// One aligned epoch's field (nT) and specific force (m/s²).
type EpochPair = ([f64; 3], [f64; 3]);

impl CalibrationRunBuilder {
    /// A builder with the references of `align` and the accelerometer's static detector
    /// `detector` (the run calibration's [`crate::engine::runcal::RunCalOptions`]).
    pub fn new(align: &AlignConfig, detector: &StaticDetector) -> Self {
        // The calibration takes magnitudes (|IGRF|, gravity) and the measured specific force,
        // never the accelerometer's reference vector: the vehicle's acceleration in it is not
        // computed (a third of the builder's work on an hour's run).
        let align = &AlignConfig {
            vehicle_acceleration: None,
            ..align.clone()
        };
        let quiet = StaticStream::new(StaticDetector::default(), false);
        let level = StaticStream::new(LevelAccelOptions::default().detector, false);
        CalibrationRunBuilder {
            mag_ref: Aligner::new(align.clone()),
            imu_ref: Aligner::new(align.clone()),
            epochs: Aligner::new(align.clone()),
            fixes: Aligner::new(align.clone()),
            last_mag_ns: None,
            first_imu_ns: None,
            accel_static: StaticStream::new(*detector, true),
            accel_statics: Vec::new(),
            imu_count: 0,
            quiet_pending: Vec::new(),
            level_pending: Vec::new(),
            gps: GpsMotion::new(),
            out: CalibrationRun {
                level_quiet_epochs: (!level.judges_as(&quiet)).then(EpochPairs::default),
                ..CalibrationRun::default()
            },
            level: (!level.judges_as(&quiet)).then_some(level),
            quiet,
        }
    }

    /// The next sample of the run (file order).
    pub fn push(&mut self, s: &Sample) {
        match s {
            Sample::Mag(t, m) => {
                self.last_mag_ns = Some(*t);
                let d = &mut self.out.mag;
                match self.mag_ref.reference_now(*t) {
                    Some((r, flags)) => {
                        let b = r.mag_in_ned_nt;
                        d.samples.push(*m);
                        d.reference
                            .push((b[0] * b[0] + b[1] * b[1] + b[2] * b[2]).sqrt());
                        d.position_deg
                            .push([r.position.lat_deg, r.position.lon_deg]);
                        d.from_site += usize::from(flags.site_reference);
                        d.without_current_fix +=
                            usize::from(flags.no_usable_fix && !flags.site_reference);
                    }
                    None => d.skipped += 1,
                }
                let e = self.epochs.push_mag(*t, *m);
                if let Some(e) = e {
                    self.epoch(&e);
                }
            }
            Sample::Imu(t, f, w) => {
                self.out.specific_force.push(*f);
                let t0 = *self.first_imu_ns.get_or_insert(*t);
                self.out.imu_time_s.push(t.saturating_sub(t0) as f64 * 1e-9);
                self.out.rate_rps.push(*w);
                let r = self
                    .imu_ref
                    .reference_now(*t)
                    .map(|(r, fl)| (r.gravity_mps2, fl.site_reference, fl.no_usable_fix));
                let statics = &mut self.accel_statics;
                self.accel_static
                    .push(*f, *w, (self.imu_count, *t, (*f, r)), &mut |p, st| {
                        if st {
                            statics.push(p);
                        }
                    });
                self.imu_count += 1;
                self.epochs.push_imu(*t, *f, *w);
            }
            Sample::Fix(t, fix) => {
                self.mag_ref.push_fix(*t, fix);
                self.imu_ref.push_fix(*t, fix);
                self.epochs.push_fix(*t, fix);
                self.fixes.push_fix(*t, fix);
                self.gps.push(*t, fix);
            }
        }
        while let Some(e) = self.epochs.pop_epoch() {
            self.epoch(&e);
        }
    }

    fn epoch(&mut self, e: &crate::engine::align::Epoch) {
        let pair = ((e.mag_nt, e.accel_mps2), e.t_ns);
        let quiet = &mut self.quiet_pending;
        self.quiet.push(e.accel_mps2, [0.0; 3], pair, &mut |p, q| {
            if q {
                quiet.push(p);
            }
        });
        if let Some(level) = &mut self.level {
            let out = &mut self.level_pending;
            level.push(e.accel_mps2, [0.0; 3], pair, &mut |p, q| {
                if q {
                    out.push(p);
                }
            });
        }
    }

    /// The compact run (with the loaded run's truth, cut and counts as given by the reader
    /// in `header`, whose samples are not used).
    pub fn finish(mut self, header: &RunSamples) -> CalibrationRun {
        let statics = &mut self.accel_statics;
        self.accel_static.finish(&mut |p, st| {
            if st {
                statics.push(p);
            }
        });
        let gps = &self.gps;
        self.out.accel = static_accel_data(self.accel_statics.drain(..), gps);
        let quiet = &mut self.quiet_pending;
        self.quiet.finish(&mut |p, q| {
            if q {
                quiet.push(p);
            }
        });
        let still = |(_, t): &(EpochPair, i64)| !gps.accelerating(*t);
        for (p, _) in self.quiet_pending.iter().filter(|x| still(x)) {
            self.out.quiet_epochs.push(*p);
        }
        if let Some(level) = &mut self.level {
            let pending = &mut self.level_pending;
            level.finish(&mut |p, q| {
                if q {
                    pending.push(p);
                }
            });
            let out = self
                .out
                .level_quiet_epochs
                .get_or_insert_with(EpochPairs::default);
            for (p, _) in self.level_pending.iter().filter(|x| still(x)) {
                out.push(*p);
            }
        }
        if !gps.is_empty() {
            let t0 = self.first_imu_ns.unwrap_or(0);
            self.out.gps_accelerating = self
                .out
                .imu_time_s
                .iter()
                .map(|s| gps.accelerating(t0.saturating_add((s * 1e9).round() as i64)))
                .collect();
        }
        self.out.reference_ned_nt = self
            .last_mag_ns
            .and_then(|t| Some(self.fixes.reference_now(t)?.0.mag_in_ned_nt));
        self.out.inclination_rad = self
            .out
            .reference_ned_nt
            .map(|[n, e, d]| d.atan2(n.hypot(e)));
        self.out.truth = header.truth.clone();
        self.out.truncated = header.truncated.clone();
        self.out.counts = header.counts;
        self.out.specific_force.shrink_to_fit();
        self.out.imu_time_s.shrink_to_fit();
        self.out.rate_rps.shrink_to_fit();
        self.out
    }
}

/// The accelerometer's calibration data from its static detector's verdicts (each static
/// sample's index, receive time and payload, in order), without the samples the GPS saw
/// accelerating: an interval is a run of consecutive samples kept.
fn static_accel_data(
    statics: impl IntoIterator<Item = (usize, i64, ImuPayload)>,
    gps: &GpsMotion,
) -> CalibrationData {
    let mut d = CalibrationData::default();
    let mut last: Option<usize> = None;
    for (k, t, (f, r)) in statics {
        if gps.accelerating(t) {
            continue;
        }
        if last.is_none_or(|l| l + 1 != k) {
            d.intervals += 1;
        }
        last = Some(k);
        match r {
            Some((g, site, no_usable_fix)) => {
                d.samples.push(f);
                d.reference.push(g);
                d.from_site += usize::from(site);
                d.without_current_fix += usize::from(no_usable_fix && !site);
            }
            None => d.skipped += 1,
        }
    }
    d
}

/// Reads a run file into its [`CalibrationRun`], streaming: no decoded sample is kept.
pub fn load_run_compact(
    path: &Path,
    align: &AlignConfig,
    detector: &StaticDetector,
) -> Result<CalibrationRun, RunError> {
    let mut b = CalibrationRunBuilder::new(align, detector);
    let header = read_run(path, false, &mut |s| b.push(&s))?;
    Ok(b.finish(&header))
}

/// The [`CalibrationRun`] of a loaded run.
pub fn compact_run(
    run: &RunSamples,
    align: &AlignConfig,
    detector: &StaticDetector,
) -> CalibrationRun {
    let mut b = CalibrationRunBuilder::new(align, detector);
    for s in &run.samples {
        b.push(s);
    }
    b.finish(run)
}

/// The magnetometer's calibration data: every `/mag` sample with |IGRF| at the latest usable
/// fix (the same reference logic as the aligner; per-sample magnitude along the path).
pub fn magnetometer_data(run: &RunSamples, align: &AlignConfig) -> CalibrationData {
    let mut aligner = Aligner::new(align.clone());
    let mut d = CalibrationData::default();
    for s in &run.samples {
        match s {
            Sample::Fix(t, fix) => aligner.push_fix(*t, fix),
            Sample::Mag(t, m) => match aligner.reference_now(*t) {
                Some((r, flags)) => {
                    let b = r.mag_in_ned_nt;
                    d.samples.push(*m);
                    d.reference
                        .push((b[0] * b[0] + b[1] * b[1] + b[2] * b[2]).sqrt());
                    d.position_deg
                        .push([r.position.lat_deg, r.position.lon_deg]);
                    d.from_site += usize::from(flags.site_reference);
                    d.without_current_fix +=
                        usize::from(flags.no_usable_fix && !flags.site_reference);
                }
                None => d.skipped += 1,
            },
            Sample::Imu(..) => {}
        }
    }
    d
}

/// The accelerometer's calibration data: IMU samples inside static windows (the core's
/// detector: small rate and small accelerometer spread), with the WGS-84 normal gravity at the
/// latest usable fix as reference magnitude.
pub fn accelerometer_data(
    run: &RunSamples,
    align: &AlignConfig,
    detector: &StaticDetector,
) -> CalibrationData {
    let mut aligner = Aligner::new(align.clone());
    let mut gps = GpsMotion::new();
    let mut accel = Vec::new();
    let mut rate = Vec::new();
    let mut times = Vec::new();
    let mut refs = Vec::new();
    for s in &run.samples {
        match s {
            Sample::Fix(t, fix) => {
                aligner.push_fix(*t, fix);
                gps.push(*t, fix);
            }
            Sample::Imu(t, f, w) => {
                accel.push(*f);
                rate.push(*w);
                times.push(*t);
                refs.push(
                    aligner.reference_now(*t).map(|(r, flags)| {
                        (r.gravity_mps2, flags.site_reference, flags.no_usable_fix)
                    }),
                );
            }
            Sample::Mag(..) => {}
        }
    }
    let mut is_static = vec![false; accel.len()];
    if detect_static(&rate, &accel, detector, &mut is_static).is_err() {
        return CalibrationData::default();
    }
    let statics = (0..accel.len())
        .filter(|&k| is_static[k])
        .map(|k| (k, times[k], (accel[k], refs[k])));
    static_accel_data(statics, &gps)
}

/// Replays a run through a pipeline: all attitude outputs, in order, and the aligner's counts.
pub fn replay(
    run: &RunSamples,
    mut config: PipelineConfig,
) -> Result<(Vec<AttitudeOutput>, AlignStats), PipelineError> {
    config.align.reconstructed_time |= run.reconstructed_time();
    let mut p = Pipeline::new(config)?;
    let mut out = Vec::new();
    for s in &run.samples {
        let o = match s {
            Sample::Mag(t, m) => p.push_mag(*t, *m),
            Sample::Imu(t, f, w) => p.push_imu(*t, *f, *w),
            Sample::Fix(t, fix) => {
                p.push_fix(*t, fix);
                None
            }
        };
        out.extend(o);
        while let Some(o) = p.pop_output() {
            out.push(o);
        }
    }
    Ok((out, p.aligner().stats()))
}

/// Error statistics of one angle (degrees).
#[derive(Copy, Clone, Debug, PartialEq, Default)]
pub struct AngleStats {
    /// Root mean square of the error.
    pub rms_deg: f64,
    /// Smallest (most negative) error.
    pub min_deg: f64,
    /// Largest error.
    pub max_deg: f64,
    /// Mean reported σ.
    pub mean_std_deg: f64,
    /// Fraction of epochs with |error| ≤ 3σ.
    pub within_3sigma: f64,
}

/// Scores of one attitude solution against the truth.
#[derive(Copy, Clone, Debug, PartialEq, Default)]
pub struct SolutionScore {
    /// Roll, pitch, heading error statistics (estimate − truth).
    pub angles: [AngleStats; 3],
    /// Mean NEES of the attitude error (3 for an honest covariance).
    pub nees_mean: f64,
    /// Fraction of epochs with NEES below the χ²₃ 99 % point (11.34).
    pub nees_within_99: f64,
    /// Epochs scored.
    pub epochs: usize,
}

/// χ²₃ 99 % point.
pub const CHI2_3DOF_99: f64 = 11.345;

/// Scores of both solutions; `None` without truth or without matching epochs.
#[derive(Copy, Clone, Debug, PartialEq, Default)]
pub struct Evaluation {
    /// Uncalibrated.
    pub uncalibrated: SolutionScore,
    /// Calibrated (when computed).
    pub calibrated: Option<SolutionScore>,
}

fn wrap_deg(d: f64) -> f64 {
    rem_euclid_360(d + 180.0) - 180.0
}

/// `x.rem_euclid(360.0)`, the same value to the bit, without its remainder's loop for
/// `−360 < x < 720` (an angle in degrees or one difference of two): there the remainder is
/// `x` or `x − 360` (exact, `360 ≤ x < 2·360`) and a negative one has 360 added, as
/// `rem_euclid` adds it.
pub(crate) fn rem_euclid_360(x: f64) -> f64 {
    if (0.0..360.0).contains(&x) {
        x
    } else if (360.0..720.0).contains(&x) {
        x - 360.0
    } else if x > -360.0 && x < 0.0 {
        x + 360.0
    } else {
        x.rem_euclid(360.0)
    }
}

/// Errors (deg) of an estimate against the truth: roll, pitch, heading (wrapped to ±180°).
pub fn euler_errors_deg(est: &AttitudeEstimate, q_true: &UnitQuaternion<f64>) -> [f64; 3] {
    euler_errors_deg_from(est, &adsim_core::attitude::euler_from_quaternion(q_true))
}

/// [`euler_errors_deg`] against the true Euler angles already taken (a caller that scores
/// several estimates at one epoch takes them once).
pub fn euler_errors_deg_from(est: &AttitudeEstimate, t: &Euler) -> [f64; 3] {
    let e = est.euler;
    [
        wrap_deg((e.roll_rad - t.roll_rad).to_degrees()),
        (e.pitch_rad - t.pitch_rad).to_degrees(),
        wrap_deg((e.heading_rad - t.heading_rad).to_degrees()),
    ]
}

/// Scores estimates paired with the true attitude at their epochs.
pub fn score_estimates(pairs: &[(&AttitudeEstimate, &UnitQuaternion<f64>)]) -> SolutionScore {
    let mut sums = ScoreSums::default();
    for (est, q) in pairs {
        sums.add(est, q, &adsim_core::attitude::euler_from_quaternion(q));
    }
    sums.score()
}

/// [`score_estimates`] one pair at a time, in order (the same sums in the same order, so the
/// same score bit for bit): for a caller that scores epochs as they come and keeps none.
#[derive(Copy, Clone, Debug)]
pub struct ScoreSums {
    angles: [AngleStats; 3],
    nees_sum: f64,
    nees_n: usize,
    nees_ok: usize,
    n: usize,
}

impl Default for ScoreSums {
    fn default() -> Self {
        ScoreSums {
            angles: [AngleStats {
                min_deg: f64::INFINITY,
                max_deg: f64::NEG_INFINITY,
                ..AngleStats::default()
            }; 3],
            nees_sum: 0.0,
            nees_n: 0,
            nees_ok: 0,
            n: 0,
        }
    }
}

impl ScoreSums {
    /// Adds an estimate with the true attitude at its epoch, `truth_euler` being
    /// `euler_from_quaternion(q_true)` (taken once by a caller that scores several estimates
    /// at one epoch).
    pub fn add(
        &mut self,
        est: &AttitudeEstimate,
        q_true: &UnitQuaternion<f64>,
        truth_euler: &Euler,
    ) {
        self.add_errors(est, q_true, &euler_errors_deg_from(est, truth_euler));
    }

    /// [`ScoreSums::add`] with the estimate's errors already taken: `err` is
    /// `euler_errors_deg_from(est, truth_euler)` (a caller that also writes them takes them
    /// once).
    pub fn add_errors(
        &mut self,
        est: &AttitudeEstimate,
        q_true: &UnitQuaternion<f64>,
        err: &[f64; 3],
    ) {
        self.n += 1;
        for ((a, &e), std_rad) in self.angles.iter_mut().zip(err).zip(est.euler_std_rad) {
            let s = std_rad.to_degrees();
            a.rms_deg += e * e;
            a.min_deg = a.min_deg.min(e);
            a.max_deg = a.max_deg.max(e);
            a.mean_std_deg += s;
            a.within_3sigma += f64::from(u8::from(e.abs() <= 3.0 * s));
        }
        if let Some(v) = est.nees(q_true)
            && v.is_finite()
        {
            self.nees_sum += v;
            self.nees_n += 1;
            self.nees_ok += usize::from(v <= CHI2_3DOF_99);
        }
    }

    /// Estimates added so far.
    pub fn len(&self) -> usize {
        self.n
    }

    /// True before the first [`ScoreSums::add`].
    pub fn is_empty(&self) -> bool {
        self.n == 0
    }

    /// The score of what was added (the default score when nothing was).
    pub fn score(&self) -> SolutionScore {
        let n = self.n;
        if n == 0 {
            return SolutionScore::default();
        }
        let mut angles = self.angles;
        for a in &mut angles {
            a.rms_deg = (a.rms_deg / n as f64).sqrt();
            a.mean_std_deg /= n as f64;
            a.within_3sigma /= n as f64;
        }
        let (nees_sum, nees_n, nees_ok) = (self.nees_sum, self.nees_n, self.nees_ok);
        SolutionScore {
            angles,
            nees_mean: if nees_n > 0 {
                nees_sum / nees_n as f64
            } else {
                f64::NAN
            },
            nees_within_99: if nees_n > 0 {
                nees_ok as f64 / nees_n as f64
            } else {
                f64::NAN
            },
            epochs: n,
        }
    }
}

/// [`evaluate`] one output at a time, in order (bit for bit the same scores).
#[derive(Copy, Clone, Debug, Default)]
pub struct EvaluationSums {
    uncalibrated: ScoreSums,
    calibrated: ScoreSums,
    any_calibrated: bool,
}

impl EvaluationSums {
    /// Adds an output with the true attitude at its epoch (`None`: the truth has none there)
    /// and, with it, its Euler angles (`euler_from_quaternion`).
    pub fn add(&mut self, o: &AttitudeOutput, truth: Option<(&UnitQuaternion<f64>, &Euler)>) {
        let Some((q, t)) = truth else {
            return;
        };
        let errors = [
            o.uncalibrated.as_ref().ok(),
            o.calibrated.as_ref().and_then(|c| c.as_ref().ok()),
        ]
        .map(|e| e.map(|e| euler_errors_deg_from(e, t)));
        self.add_errors(o, q, &errors);
    }

    /// [`EvaluationSums::add`] with the errors already taken: `errors` are
    /// `euler_errors_deg_from` of the uncalibrated and the calibrated estimate against the
    /// true attitude `q_true` (`None` where the output has no such estimate).
    pub fn add_errors(
        &mut self,
        o: &AttitudeOutput,
        q_true: &UnitQuaternion<f64>,
        errors: &[Option<[f64; 3]>; 2],
    ) {
        if let (Ok(e), Some(err)) = (&o.uncalibrated, &errors[0]) {
            self.uncalibrated.add_errors(e, q_true, err);
        }
        if let Some(c) = &o.calibrated {
            self.any_calibrated = true;
            if let (Ok(e), Some(err)) = (c, &errors[1]) {
                self.calibrated.add_errors(e, q_true, err);
            }
        }
    }

    /// The evaluation, given whether the run has any truth attitude at all (`None` without).
    pub fn evaluation(&self, run_has_truth: bool) -> Option<Evaluation> {
        if !run_has_truth || self.uncalibrated.is_empty() {
            return None;
        }
        Some(Evaluation {
            uncalibrated: self.uncalibrated.score(),
            calibrated: self.any_calibrated.then(|| self.calibrated.score()),
        })
    }
}

/// Scores the outputs against the truth attitude at the same epoch times.
pub fn evaluate(
    outputs: &[AttitudeOutput],
    truth: &BTreeMap<i64, UnitQuaternion<f64>>,
) -> Option<Evaluation> {
    if truth.is_empty() {
        return None;
    }
    let mut sums = EvaluationSums::default();
    for o in outputs {
        if let Some(q) = truth.get(&o.epoch.t_ns) {
            let t = adsim_core::attitude::euler_from_quaternion(q);
            sums.add(o, Some((q, &t)));
        }
    }
    sums.evaluation(true)
}

/// The body-frame attitude error of an estimate (rad), for callers that want the vector.
pub fn attitude_error(est: &AttitudeEstimate, q_true: &UnitQuaternion<f64>) -> [f64; 3] {
    attitude_error_rad(q_true, &est.ned_from_body).into()
}

/// Accelerometer bias from level-only data (a car on a flat road): the component along gravity
/// from the magnitude, the horizontal components from the magnetometer–accelerometer
/// dot-product invariant `h·f = B_ned·f_ned = −g·B_down`, which holds whatever the heading. Over a
/// run whose headings go round the circle (the turns), `h·b` varies with heading and the
/// horizontal bias becomes observable; the magnitude alone can never see it.
#[derive(Copy, Clone, Debug, PartialEq)]
pub struct LevelAccelBias {
    /// Bias estimate (m/s², sensor frame).
    pub bias: [f64; 3],
    /// Its covariance (m/s²)².
    pub covariance: adsim_core::math::Matrix3<f64>,
    /// True when the horizontal components were determined (σ below the prior).
    pub horizontal_estimated: bool,
    /// Static samples used for the vertical component.
    pub static_samples: usize,
    /// Quasi-static samples used for the dot-product fit.
    pub dot_samples: usize,
    /// Fraction of the heading circle covered by the dot-product samples (0..=1).
    pub heading_coverage: f64,
    /// RMS of the dot-product residual (nT·m/s²).
    pub dot_residual_rms: f64,
}

/// Options of [`level_accel_bias`].
#[derive(Copy, Clone, Debug, PartialEq)]
pub struct LevelAccelOptions {
    /// Quasi-static detector for the dot-product samples (no rate limit: turning in place is
    /// allowed, accelerating is not).
    pub detector: StaticDetector,
    /// σ of the rotation between the magnetometer and accelerometer frames beyond their
    /// configured alignment (rad): the invariant assumes the two are aligned; a misalignment δ
    /// biases the horizontal bias by about g·δ. Default 0: the configured alignment is taken as
    /// exact, as the attitude pipeline takes it (the magnetometer's own axis tilt is
    /// [`LevelAccelOptions::mag_tilt_sigma_rad`]).
    pub alignment_sigma_rad: f64,
    /// σ of the calibrated magnetometer's z axis tilt toward its x and toward its y axis (rad):
    /// its non-orthogonality angles λ and φ, held at their prior on a road. The invariant
    /// cannot tell them from the horizontal bias: a tilt adds `−g·(λ, φ)` to the estimate of
    /// `(b_x, b_y)` (the calibrated field's vertical part then has `λ·h_x + φ·h_y` in it, and
    /// `h·f ≈ h_z·(−g)`), so roll and pitch are no better than φ and λ. Default: the HMR2300
    /// prior (0.01 rad).
    pub mag_tilt_sigma_rad: [f64; 2],
    /// Prior σ of a held horizontal bias component (m/s²).
    pub prior_sigma_mps2: f64,
    /// Scale σ of the held z scale factor (its error enters the vertical bias as g·σ).
    pub scale_sigma: f64,
    /// Accelerometer noise per axis (m/s²).
    pub noise_mps2: f64,
}

impl Default for LevelAccelOptions {
    fn default() -> Self {
        LevelAccelOptions {
            detector: StaticDetector {
                window: 20,
                max_rate_rps: f64::INFINITY,
                max_accel_std_mps2: 0.05,
            },
            alignment_sigma_rad: 0.0,
            mag_tilt_sigma_rad: [adsim_core::calib::prior::HMR2300.misalignment_std_rad; 2],
            prior_sigma_mps2: 0.05 * adsim_core::geomag::STANDARD_GRAVITY_MPS2,
            scale_sigma: 0.02,
            noise_mps2: 0.0098,
        }
    }
}

/// True when the static specific-force directions all lie within `max_deg` of their mean: the
/// data observe only the component of the bias along gravity (level-only).
pub fn is_level_only(data: &CalibrationData, max_deg: f64) -> bool {
    let mut mean = adsim_core::math::Vector3::zeros();
    for s in &data.samples {
        let v = adsim_core::math::Vector3::from(*s);
        if v.norm() > 0.0 {
            mean += v.normalize();
        }
    }
    if mean.norm() == 0.0 {
        return false;
    }
    let mean = mean.normalize();
    let cos_max = max_deg.to_radians().cos();
    data.samples.iter().all(|s| {
        let v = adsim_core::math::Vector3::from(*s);
        v.norm() > 0.0 && v.normalize().dot(&mean) >= cos_max
    })
}

/// Estimates the accelerometer bias of a level-only run (see [`LevelAccelBias`]).
/// `mag_params` is the magnetometer calibration (nT) used to correct the field; `statics` the
/// static accelerometer data (for the vertical component).
pub fn level_accel_bias(
    run: &RunSamples,
    align: &AlignConfig,
    mag_params: &adsim_core::calib::CalibrationParams,
    statics: &CalibrationData,
    options: &LevelAccelOptions,
) -> Option<LevelAccelBias> {
    // Aligned epochs of the run.
    let mut aligner = Aligner::new(align.clone());
    let mut gps = GpsMotion::new();
    let mut epochs = Vec::new();
    for s in &run.samples {
        let e = match s {
            Sample::Mag(t, m) => aligner.push_mag(*t, *m),
            Sample::Imu(t, f, w) => {
                aligner.push_imu(*t, *f, *w);
                None
            }
            Sample::Fix(t, fix) => {
                aligner.push_fix(*t, fix);
                gps.push(*t, fix);
                None
            }
        };
        epochs.extend(e);
        while let Some(e) = aligner.pop_epoch() {
            epochs.push(e);
        }
    }
    let accel: Vec<[f64; 3]> = epochs.iter().map(|e| e.accel_mps2).collect();
    let mut quiet = vec![false; accel.len()];
    let ok = detect_static(&[], &accel, &options.detector, &mut quiet).is_ok();
    let mut pairs = EpochPairs::default();
    for (e, &q) in epochs.iter().zip(&quiet) {
        if ok && q && !gps.accelerating(e.t_ns) {
            pairs.push((e.mag_nt, e.accel_mps2));
        }
    }
    level_accel_bias_quiet(&pairs, mag_params, statics, options)
}

/// The static specific force's mean direction and the accelerometer bias along it, the mean of
/// `|f| − g` (the magnitude sees a bias across gravity only at second order). `statics` must
/// not be empty.
pub(crate) fn static_vertical_bias(
    statics: &CalibrationData,
) -> (adsim_core::math::Vector3<f64>, f64) {
    static_vertical_bias_after(statics, &adsim_core::math::Vector3::zeros())
}

/// [`static_vertical_bias`] of the static samples with `offset` (a bias already known, e.g.
/// the gyros' horizontal one) removed first.
pub(crate) fn static_vertical_bias_after(
    statics: &CalibrationData,
    offset: &adsim_core::math::Vector3<f64>,
) -> (adsim_core::math::Vector3<f64>, f64) {
    let mut mean_dir = adsim_core::math::Vector3::zeros();
    let mut excess = 0.0;
    for (s, g) in statics.samples.iter().zip(&statics.reference) {
        let v = adsim_core::math::Vector3::from(*s) - offset;
        mean_dir += v / v.norm().max(1e-12);
        excess += v.norm() - g;
    }
    (mean_dir.normalize(), excess / statics.samples.len() as f64)
}

/// [`level_accel_bias`] from the run's aligned epochs that are quasi-static by
/// `options.detector` (as [`CalibrationRun::level_epochs`] holds them).
pub fn level_accel_bias_quiet(
    quiet: &EpochPairs,
    mag_params: &adsim_core::calib::CalibrationParams,
    statics: &CalibrationData,
    options: &LevelAccelOptions,
) -> Option<LevelAccelBias> {
    use adsim_core::math::{Matrix3, Vector3};
    if statics.samples.is_empty() {
        return None;
    }
    // Vertical: along the mean static direction, |f| − g.
    let n_s = statics.samples.len();
    let (along, b_along) = static_vertical_bias(statics);
    let g_mean = statics.reference.iter().sum::<f64>() / n_s as f64;
    // Normal equations of [h_x, h_y, −1]·[b_x, b_y, k] = h·f − h_z·b_z (k = g·B_down).
    let mut rows = Vec::new();
    let mut bins = [false; 36];
    for (m, f) in quiet.mag_nt.iter().zip(&quiet.accel_mps2) {
        let h = mag_params.correct(&Vector3::from(*m));
        let f = Vector3::from(*f);
        // The bias along the static specific force is known; the part across it is not.
        let hz = h.dot(&along);
        let a = Vector3::new(h.x - hz * along.x, h.y - hz * along.y, -1.0);
        rows.push((a, h.dot(&f), hz));
        let az = h.y.atan2(h.x).rem_euclid(2.0 * core::f64::consts::PI);
        bins[((az / (2.0 * core::f64::consts::PI) * 36.0) as usize).min(35)] = true;
    }
    let n_d = rows.len();
    let coverage = bins.iter().filter(|b| **b).count() as f64 / 36.0;
    let mut bias = along * b_along;
    let mut cov = Matrix3::zeros();
    let var_along = (options.noise_mps2.powi(2) * options.detector.window as f64 / n_s as f64)
        + (options.scale_sigma * g_mean).powi(2)
        + 5e-4_f64.powi(2);
    let prior = options.prior_sigma_mps2.powi(2);
    let mut horizontal_estimated = false;
    let mut rms = f64::NAN;
    let mut b_along = b_along;
    let mut ata = Matrix3::zeros();
    for (a, _, _) in &rows {
        ata += a * a.transpose();
    }
    if n_d > 3 * options.detector.window
        && let Some(inv) = ata.try_inverse()
    {
        // The magnitude sees a horizontal bias b_h at second order, |f| ≈ g + b_along +
        // |b_h|²/(2g): a 0.9 m/s² horizontal bias reads as 0.04 m/s² along gravity. So the
        // along-gravity bias is taken from |f − b_h| − g once b_h is known, and the invariant
        // refitted with it (the second pass changes b_h by far less than its σ).
        let mut x = Vector3::zeros();
        for _pass in 0..2 {
            let mut atb = Vector3::zeros();
            for (a, hf, hz) in &rows {
                atb += a * (hf - hz * b_along);
            }
            x = inv * atb;
            let b_h = Vector3::new(x[0], x[1], 0.0);
            b_along = statics
                .samples
                .iter()
                .zip(&statics.reference)
                .map(|(s, g)| (Vector3::from(*s) - b_h).norm() - g)
                .sum::<f64>()
                / n_s as f64;
        }
        let rss: f64 = rows
            .iter()
            .map(|(a, hf, hz)| (a.dot(&x) - (hf - hz * b_along)).powi(2))
            .sum();
        rms = (rss / n_d as f64).sqrt();
        // Residuals are correlated over about one detector window: inflate by its length.
        let s2 = rss / (n_d as f64 - 3.0).max(1.0) * options.detector.window as f64;
        let cxy = inv * s2;
        let align_var = (options.alignment_sigma_rad * g_mean).powi(2);
        let [tilt_x, tilt_y] = options.mag_tilt_sigma_rad.map(|s| (s * g_mean).powi(2));
        let var_x = cxy[(0, 0)] + align_var + tilt_x;
        let var_y = cxy[(1, 1)] + align_var + tilt_y;
        if var_x.max(var_y) < prior / 4.0 {
            horizontal_estimated = true;
            // The fit's x/y are in the sensor frame's x–y plane (level: `along` ≈ −z).
            bias = Vector3::new(x[0], x[1], 0.0) + along * b_along;
            cov[(0, 0)] = var_x;
            cov[(1, 1)] = var_y;
            cov[(0, 1)] = cxy[(0, 1)];
            cov[(1, 0)] = cxy[(1, 0)];
        }
    }
    if !horizontal_estimated {
        cov[(0, 0)] = prior;
        cov[(1, 1)] = prior;
    }
    cov[(2, 2)] = var_along;
    Some(LevelAccelBias {
        bias: bias.into(),
        covariance: cov,
        horizontal_estimated,
        static_samples: n_s,
        dot_samples: n_d,
        heading_coverage: coverage,
        dot_residual_rms: rms,
    })
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::expect_used)]
    use super::*;
    use adsim_core::calib::CalibrationParams;

    #[test]
    fn rem_euclid_360_is_rem_euclid_to_the_bit() {
        let mut xs = vec![
            0.0,
            -0.0,
            360.0,
            -360.0,
            720.0,
            -720.0,
            1080.0,
            f64::NAN,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::MIN_POSITIVE,
            -f64::MIN_POSITIVE,
            1e-300,
            -1e-300,
            1e300,
            -1e300,
        ];
        for edge in [-720.0_f64, -360.0, 0.0, 360.0, 720.0, 1080.0] {
            let (mut up, mut down) = (edge, edge);
            for _ in 0..4 {
                up = up.next_up();
                down = down.next_down();
                xs.extend([up, down]);
            }
        }
        let mut rng = StdRng::seed_from_u64(360);
        let wide = Normal::new(0.0, 400.0).unwrap();
        xs.extend((0..100_000).map(|_| wide.sample(&mut rng)));
        for x in xs {
            assert_eq!(
                rem_euclid_360(x).to_bits(),
                x.rem_euclid(360.0).to_bits(),
                "{x:e}"
            );
        }
    }
    use adsim_core::geomag::Geodetic;
    use adsim_core::math::Vector3;
    use rand::{SeedableRng, rngs::StdRng};
    use rand_distr::{Distribution, Normal};

    /// The site of [`level_run`] for the aligner.
    fn level_align() -> AlignConfig {
        AlignConfig {
            site: Some(Geodetic {
                lat_deg: -23.2084,
                lon_deg: -45.8614,
                height_m: 609.0,
            }),
            ..AlignConfig::default()
        }
    }

    /// A static detector that ignores the rate ([`level_run`]'s samples are all static poses).
    fn level_detector() -> StaticDetector {
        StaticDetector {
            max_rate_rps: f64::INFINITY,
            ..StaticDetector::default()
        }
    }

    /// A level sensor turning slowly through `turns` full yaw circles, at rest: IGRF field,
    /// gravity, an accelerometer bias, noise.
    fn level_run(bias: [f64; 3], turns: f64) -> RunSamples {
        let site = Geodetic {
            lat_deg: -23.2084,
            lon_deg: -45.8614,
            height_m: 609.0,
        };
        let t0: i64 = 1_317_219_255_000_000_000;
        let mut aligner = Aligner::new(AlignConfig {
            site: Some(site),
            ..AlignConfig::default()
        });
        let (r, _) = aligner.reference_now(t0).unwrap();
        let b = Vector3::from(r.mag_in_ned_nt);
        let g = r.gravity_mps2;
        let mut rng = StdRng::seed_from_u64(9);
        let n_mag = Normal::new(0.0, 7.0).unwrap();
        let n_acc = Normal::new(0.0, 0.0098).unwrap();
        let mut samples = Vec::new();
        let duration_s = 120.0;
        for k in 0..(duration_s * 50.0) as i64 {
            let t = k as f64 / 50.0;
            let yaw = turns * 2.0 * core::f64::consts::PI * t / duration_s;
            let q = adsim_core::math::UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw);
            let m = q.inverse() * b;
            samples.push(Sample::Mag(
                t0 + (t * 1e9) as i64,
                [0, 1, 2].map(|i| m[i] + n_mag.sample(&mut rng)),
            ));
            if k % 5 == 2 {
                let f = q.inverse() * Vector3::new(0.0, 0.0, -g);
                let f = [0, 1, 2].map(|i| f[i] + bias[i] + n_acc.sample(&mut rng));
                samples.push(Sample::Imu(
                    t0 + (t * 1e9) as i64 + 1_000_000,
                    f,
                    [0.0, 0.0, 0.1],
                ));
            }
        }
        RunSamples {
            samples,
            ..RunSamples::default()
        }
    }

    /// [`level_run`] with a burst of motion (spread above the detector's threshold), a rate
    /// above the calibration detector's limit for a while and GPS fixes, so that the static
    /// detectors switch on and off and the references change.
    fn busy_run() -> RunSamples {
        let mut run = level_run([0.2, -0.1, 0.05], 1.5);
        let mut rng = StdRng::seed_from_u64(3);
        let burst = Normal::new(0.0, 0.4).unwrap();
        let t0 = run.samples.iter().find_map(|s| match s {
            Sample::Mag(t, _) => Some(*t),
            _ => None,
        });
        let t0 = t0.unwrap();
        let mut out = Vec::new();
        let mut next_fix = t0 + 500_000_000;
        for s in run.samples.drain(..) {
            let t = match &s {
                Sample::Mag(t, _) | Sample::Imu(t, ..) | Sample::Fix(t, _) => *t,
            };
            if t >= next_fix {
                let k = (next_fix - t0) / 1_000_000_000;
                let mut f = GpsFix::at(-23.2084 + 1e-3 * k as f64, -45.8614, 609.0, Some(t));
                // Every seventh fix is not usable (PDOP above the limit).
                f.pdop = Some(if k % 7 == 3 { 8.0 } else { 2.0 });
                f.usable = k % 7 != 3;
                out.push(Sample::Fix(t, Box::new(f)));
                next_fix += 1_000_000_000;
            }
            let secs = (t - t0) as f64 * 1e-9;
            out.push(match s {
                Sample::Imu(t, f, w) if (40.0..55.0).contains(&secs) => {
                    Sample::Imu(t, f.map(|x| x + burst.sample(&mut rng)), w)
                }
                Sample::Imu(t, f, _) if (70.0..80.0).contains(&secs) => {
                    Sample::Imu(t, f, [0.0, 0.0, 0.2])
                }
                s => s,
            });
        }
        run.samples = out;
        run
    }

    /// The compact form built while streaming holds what the collecting functions compute
    /// from the whole run: the same calibration data, the same quasi-static epochs (the
    /// streamed detector judges as `detect_static` does, window ends included) and the same
    /// level-road bias.
    #[test]
    fn the_streamed_compact_run_equals_what_the_collected_run_gives() {
        let run = busy_run();
        let align = AlignConfig::default();
        let det = StaticDetector {
            max_rate_rps: 0.15,
            ..StaticDetector::default()
        };
        let c = compact_run(&run, &align, &det);
        let mag = magnetometer_data(&run, &align);
        assert!(mag.skipped > 0 && mag.without_current_fix > 0, "{mag:?}");
        assert_eq!(c.mag, mag);
        let accel = accelerometer_data(&run, &align, &det);
        assert!(accel.intervals >= 2, "{}", accel.intervals);
        assert_eq!(c.accel, accel);
        let imu: Vec<[f64; 3]> = run
            .samples
            .iter()
            .filter_map(|s| match s {
                Sample::Imu(_, f, _) => Some(*f),
                _ => None,
            })
            .collect();
        assert_eq!(c.specific_force, imu);
        // The quiet epochs, collected: align everything, then detect.
        let mut aligner = Aligner::new(align.clone());
        let mut epochs = Vec::new();
        for s in &run.samples {
            match s {
                Sample::Mag(t, m) => epochs.extend(aligner.push_mag(*t, *m)),
                Sample::Imu(t, f, w) => aligner.push_imu(*t, *f, *w),
                Sample::Fix(t, fix) => aligner.push_fix(*t, fix),
            }
            while let Some(e) = aligner.pop_epoch() {
                epochs.push(e);
            }
        }
        let acc: Vec<[f64; 3]> = epochs.iter().map(|e| e.accel_mps2).collect();
        let mut quiet = vec![false; acc.len()];
        detect_static(&[], &acc, &StaticDetector::default(), &mut quiet).unwrap();
        let mut want = EpochPairs::default();
        for (e, q) in epochs.iter().zip(&quiet) {
            if *q {
                want.push((e.mag_nt, e.accel_mps2));
            }
        }
        assert!(!want.is_empty() && want.len() < epochs.len());
        assert_eq!(c.quiet_epochs, want);
        // The default level-road detector judges as the dip check's: one set, shared.
        assert!(c.level_quiet_epochs.is_none());
        assert_eq!(c.level_epochs(), &want);
        let opts = LevelAccelOptions::default();
        let p = CalibrationParams::IDENTITY;
        assert_eq!(
            level_accel_bias_quiet(c.level_epochs(), &p, &accel, &opts),
            level_accel_bias(&run, &align, &p, &accel, &opts)
        );
        assert!(c.inclination_rad.is_some_and(|i| i < 0.0));
        // A detector that judges otherwise gets its own epochs.
        let mut b = CalibrationRunBuilder::new(&align, &det);
        b.level = Some(StaticStream::new(
            StaticDetector {
                window: 7,
                ..opts.detector
            },
            false,
        ));
        b.out.level_quiet_epochs = Some(EpochPairs::default());
        for s in &run.samples {
            b.push(s);
        }
        let c7 = b.finish(&run);
        let mut q7 = vec![false; acc.len()];
        let d7 = StaticDetector {
            window: 7,
            ..opts.detector
        };
        detect_static(&[], &acc, &d7, &mut q7).unwrap();
        assert_eq!(c7.level_epochs().len(), q7.iter().filter(|q| **q).count());
        assert_ne!(c7.level_epochs().len(), c7.quiet_epochs.len());
    }

    /// The streamed detector at the run's ends and on runs shorter than a window.
    #[test]
    fn the_streamed_detector_judges_as_detect_static_on_short_and_odd_windows() {
        let mut rng = StdRng::seed_from_u64(5);
        let n = Normal::new(0.0, 0.03).unwrap();
        for len in [0usize, 1, 2, 3, 5, 11, 40] {
            for window in [2usize, 3, 4, 9, 20] {
                let accel: Vec<[f64; 3]> = (0..len)
                    .map(|k| {
                        let jump = if k % 13 > 9 { 1.0 } else { 0.0 };
                        [0, 1, 2].map(|_| n.sample(&mut rng) + jump)
                    })
                    .collect();
                let rate: Vec<[f64; 3]> = (0..len)
                    .map(|k| [0.0, 0.0, if k % 17 == 4 { 0.5 } else { 0.0 }])
                    .collect();
                let det = StaticDetector {
                    window,
                    max_rate_rps: 0.1,
                    max_accel_std_mps2: 0.05,
                };
                for use_rate in [false, true] {
                    let mut want = vec![false; len];
                    let r: &[[f64; 3]] = if use_rate { &rate } else { &[] };
                    if detect_static(r, &accel, &det, &mut want).is_err() {
                        want.iter_mut().for_each(|w| *w = false);
                    }
                    let mut got = Vec::new();
                    let mut s = StaticStream::new(det, use_rate);
                    for (k, (f, w)) in accel.iter().zip(&rate).enumerate() {
                        s.push(*f, *w, k, &mut |k, v| got.push((k, v)));
                    }
                    s.finish(&mut |k, v| got.push((k, v)));
                    let got_k: Vec<usize> = got.iter().map(|g| g.0).collect();
                    assert_eq!(got_k, (0..len).collect::<Vec<_>>());
                    let got: Vec<bool> = got.iter().map(|g| g.1).collect();
                    assert_eq!(got, want, "len {len} window {window} rate {use_rate}");
                }
            }
        }
    }

    #[test]
    fn level_accelerometer_bias_from_the_dot_product_over_a_full_turn() {
        let align = level_align();
        let bias = [0.3503, -0.1962, -0.0322];
        let run = level_run(bias, 1.0);
        // Every sample is a static level pose (rate is ignored by this detector).
        let det = level_detector();
        let statics = accelerometer_data(&run, &align, &det);
        assert!(is_level_only(&statics, 10.0));
        let opts = LevelAccelOptions::default();
        let lb =
            level_accel_bias(&run, &align, &CalibrationParams::IDENTITY, &statics, &opts).unwrap();
        assert!(lb.horizontal_estimated && lb.heading_coverage > 0.95);
        for (i, truth) in bias.iter().enumerate() {
            let z = (lb.bias[i] - truth) / lb.covariance[(i, i)].sqrt();
            assert!(
                z.abs() < 3.0,
                "axis {i}: {} vs {truth} ({z:.2}σ)",
                lb.bias[i]
            );
        }
        // The horizontal σ is the magnetometer's z-axis tilt allowance (g · 0.01 rad), not the
        // accelerometer's prior (0.49 m/s²).
        let sx = lb.covariance[(0, 0)].sqrt();
        assert!(sx > 0.09 && sx < 0.11, "{sx}");
    }

    /// A large horizontal bias reads in the magnitude at second order (|b_h|²/2g = 0.043 m/s²
    /// for 0.92 m/s²): the along-gravity bias must be taken with it removed, or the calibrated
    /// |f| is worse than the raw one (street seed 6 was refused for that).
    #[test]
    fn a_large_horizontal_bias_does_not_leak_into_the_vertical_one() {
        let align = level_align();
        let bias = [0.60, -0.70, -0.045];
        let run = level_run(bias, 1.0);
        let det = level_detector();
        let statics = accelerometer_data(&run, &align, &det);
        let opts = LevelAccelOptions::default();
        let lb =
            level_accel_bias(&run, &align, &CalibrationParams::IDENTITY, &statics, &opts).unwrap();
        assert!(lb.horizontal_estimated);
        // No scale error in these data: the vertical bias is known to the noise's average.
        assert!(
            (lb.bias[2] - bias[2]).abs() < 0.003,
            "vertical bias {} vs {}",
            lb.bias[2],
            bias[2]
        );
        let b = Vector3::from(lb.bias);
        let n = statics.samples.len() as f64;
        let mean_residual = statics
            .samples
            .iter()
            .zip(&statics.reference)
            .map(|(s, g)| (Vector3::from(*s) - b).norm() - g)
            .sum::<f64>()
            / n;
        assert!(mean_residual.abs() < 0.003, "{mean_residual}");
    }

    #[test]
    fn without_heading_change_the_horizontal_bias_stays_at_its_prior() {
        let align = level_align();
        let run = level_run([0.3, -0.2, 0.0], 0.0);
        let det = level_detector();
        let statics = accelerometer_data(&run, &align, &det);
        let opts = LevelAccelOptions::default();
        let lb =
            level_accel_bias(&run, &align, &CalibrationParams::IDENTITY, &statics, &opts).unwrap();
        assert!(!lb.horizontal_estimated);
        // Only the small along-gravity part of the bias has a horizontal component.
        assert!(lb.bias[0].abs() < 0.01, "{}", lb.bias[0]);
        assert!((lb.covariance[(0, 0)].sqrt() - opts.prior_sigma_mps2).abs() < 1e-12);
    }
}
