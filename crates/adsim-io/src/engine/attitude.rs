//! The attitude of a recorded run, and copying a run with its attitude added: the run jobs
//! behind `adsim attitude`, `adsim demo` and `adsim.attitude`.
//!
//! [`attitude_of_run`] loads the run's decoded streams, replays them through the causal
//! [`Pipeline`](crate::engine::pipeline::Pipeline) (QUEST uncalibrated and calibrated per aligned epoch)
//! and, for the gyro-aided estimators, through [`FilteredAttitude`] (and the RTS smoother), and
//! scores every solution against the run's truth where it has one. [`write_csv`] writes one row
//! per epoch; [`copy_with_attitude`] writes the run again with `/attitude/…` and `/tf`
//! regenerated.
//!
//! **Read errors are errors.** A message of the decoded channels that does not decode, or a
//! file that cannot be read past a point well before its end (a corrupt record), would silently
//! cost epochs: both are [`AttitudeJobError`]s. A file cut at its end (a killed logger loses at
//! most its last, unfinished chunk) is read up to the cut and said in
//! [`RunAttitude::truncated`].

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::mpsc::{SyncSender, sync_channel};
use std::sync::{Arc, Mutex};

use adsim_core::attitude::{Euler, FullObservation, euler_from_quaternion};
use adsim_core::filter::{FilterConfig, FilterCounts, FilterError, Row, second_pass, smooth};
use adsim_core::math::UnitQuaternion;
use adsim_core::math::Vector3;

use super::filtered::{FilterSigmas, FilteredAttitude, FilteredEpoch};

mod stream;
use crate::engine::align::{AlignStats, Aligner, Epoch};
use crate::engine::fixed::{push_fixed, push_i64};
use crate::engine::offline::{
    Evaluation, RunSamples, Sample, SolutionScore, euler_errors_deg_from, evaluate, load_run,
    rem_euclid_360, run_metadata, score_estimates, stream_run,
};
use crate::engine::pipeline::{
    AttitudeEstimate, AttitudeOutput, EpochSolver, PipelineConfig, PipelineError, flag_names,
};
use crate::run::{AttitudeKind, RunError, RunMessage, RunReader, RunWriter};
pub use stream::attitude_summary_of_run;

/// Which attitude estimator a run's attitude is computed with (the QUEST solutions are always
/// computed; the others add the filtered attitude).
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub enum Estimator {
    /// QUEST per epoch only.
    Quest,
    /// The gyro-aided MEKF, causal (what a live session gives).
    Filter,
    /// The MEKF followed by the Rauch–Tung–Striebel smoother, in two passes (post-processed;
    /// `adsim_core::filter::second_pass`).
    Smoother,
}

impl Estimator {
    /// Its name: `quest`, `filter`, `smoother`.
    pub fn name(self) -> &'static str {
        match self {
            Estimator::Quest => "quest",
            Estimator::Filter => "filter",
            Estimator::Smoother => "smoother",
        }
    }

    /// From its name.
    pub fn from_name(name: &str) -> Option<Estimator> {
        [Estimator::Quest, Estimator::Filter, Estimator::Smoother]
            .into_iter()
            .find(|e| e.name() == name)
    }
}

/// What to compute.
#[derive(Clone, Debug, Default)]
pub struct AttitudeJob {
    /// Aligner, QUEST weights, noise, reference σ and calibration.
    pub pipeline: PipelineConfig,
    /// The estimator; `None`: the filter when the run has angular rates and a calibration is
    /// given (the filter fuses calibrated sensors), QUEST otherwise.
    pub estimator: Option<Estimator>,
    /// The gyro-aided filter's configuration (its vector σ and gravity are set from the
    /// pipeline, see [`FilteredAttitude`]).
    pub filter: FilterConfig,
    /// Leave `/truth/attitude` unread, so nothing is scored against it
    /// ([`RunAttitude::evaluation`] and `filtered_score` are `None`): for a caller that shows
    /// no scores (Python's `adsim.attitude`), which saves parsing a simulated run's truth
    /// message of every epoch. The attitude is the same either way.
    pub unscored: bool,
}

/// Why the attitude of a run could not be computed or written.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum AttitudeJobError {
    /// The run file could not be opened or read (the message names the file).
    #[error("reading run: {source}")]
    Read {
        /// The file.
        path: PathBuf,
        /// Why.
        source: RunError,
    },
    /// Messages of the decoded channels did not decode: their epochs would be missing.
    #[error(
        "{path}: {count} messages of the decoded channels could not be read (first: {first}); their epochs would be silently missing"
    )]
    BadMessages {
        /// The file.
        path: PathBuf,
        /// How many.
        count: u64,
        /// The first one's error.
        first: String,
    },
    /// The file cannot be read past a point well before its end (a corrupt record, not a cut).
    #[error(
        "{path}: unreadable after byte {at_byte} of {file_len} ({reason}): the rest of the run would be silently missing"
    )]
    Unreadable {
        /// The file.
        path: PathBuf,
        /// Where reading stopped.
        at_byte: u64,
        /// The file's size.
        file_len: u64,
        /// The reader's account.
        reason: String,
    },
    /// No decoded samples of a sensor.
    #[error("{path}: no decoded {sensor} samples: nothing to align")]
    NoSamples {
        /// The file.
        path: PathBuf,
        /// `magnetometer (/mag)` or `IMU (/imu)`.
        sensor: &'static str,
    },
    /// The pipeline's configuration is invalid.
    #[error("attitude pipeline: {0}")]
    Pipeline(#[from] PipelineError),
    /// No reference field: no usable fix and no site configured.
    #[error(
        "{path}: no usable GPS fix (PDOP < {pdop_limit}) in the run and no site configured: the reference field is unknown"
    )]
    NoReference {
        /// The file.
        path: PathBuf,
        /// The PDOP limit in force.
        pdop_limit: f64,
    },
    /// No epoch could be aligned.
    #[error("{path}: no epoch could be aligned ({stats:?})")]
    NoEpochs {
        /// The file.
        path: PathBuf,
        /// The aligner's counters.
        stats: AlignStats,
    },
    /// A gyro-aided estimator was asked for on a run without angular rates.
    #[error(
        "{path}: the run has no angular rates (all /imu rates are zero): the {estimator} estimator needs the gyro"
    )]
    NoRates {
        /// The file.
        path: PathBuf,
        /// The estimator asked for.
        estimator: &'static str,
    },
    /// A gyro-aided estimator was asked for without a calibration: the filter fuses calibrated
    /// sensors (a raw magnetometer's hard-iron bias is thousands of nT: its field is rejected
    /// as disturbed and heading drifts with the gyro).
    #[error("the {estimator} estimator needs a calibration: it fuses calibrated sensors")]
    NoCalibration {
        /// The estimator asked for.
        estimator: &'static str,
    },
    /// The filter refused its configuration or an epoch.
    #[error("gyro-aided filter: {0}")]
    Filter(#[from] FilterError),
    /// The output's extension is neither `.csv` nor `.mcap`.
    #[error("{0}: output must end in .csv or .mcap")]
    OutputKind(PathBuf),
    /// The output is the input.
    #[error("{0}: the output must not be the input run")]
    SameFile(PathBuf),
    /// Writing the CSV.
    #[error("writing {path}: {source}")]
    Write {
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// Writing the run copy.
    #[error("writing {path}: {source}")]
    WriteRun {
        /// The file.
        path: PathBuf,
        /// Why.
        source: RunError,
    },
}

/// A cut within this many bytes of the end is a killed writer's unfinished last chunk (the
/// writer's chunks are at most 1 MiB before compression, and it flushes once a second); reading
/// that stops earlier met a corrupt record.
const CUT_TAIL_BYTES: u64 = 1 << 20;

/// The MCAP magic, which ends a file the writer finished.
const MCAP_MAGIC: &[u8; 8] = b"\x89MCAP0\r\n";

/// True when the file ends with the MCAP magic: the writer finished it, so a stop before its
/// end is a corrupt record, not a cut.
fn ends_with_magic(path: &Path) -> bool {
    use std::io::{Read, Seek, SeekFrom};
    let mut tail = [0u8; 8];
    File::open(path)
        .and_then(|mut f| {
            f.seek(SeekFrom::End(-8))?;
            f.read_exact(&mut tail)
        })
        .is_ok()
        && &tail == MCAP_MAGIC
}

/// The attitude of a run.
#[derive(Clone, Debug)]
pub struct RunAttitude {
    /// The file.
    pub path: PathBuf,
    /// The decoded streams and truth.
    pub run: RunSamples,
    /// Every epoch's QUEST solutions, in order.
    pub outputs: Vec<AttitudeOutput>,
    /// The filtered (or smoothed) attitude of every epoch, one per output; `None` for
    /// [`Estimator::Quest`].
    pub filtered: Option<Vec<FilteredEpoch>>,
    /// The filter's configuration (with the σ it was given) and reference field (NED, nT).
    pub filter_setup: Option<(FilterConfig, [f64; 3])>,
    /// The estimator used.
    pub estimator: Estimator,
    /// The aligner's counters.
    pub align: AlignStats,
    /// Scores of the QUEST solutions against the truth.
    pub evaluation: Option<Evaluation>,
    /// Score of the filtered attitude against the truth.
    pub filtered_score: Option<SolutionScore>,
    /// The filter's counters.
    pub filter_counts: Option<FilterCounts>,
    /// The σ given to the filter's vector updates.
    pub filter_sigmas: Option<FilterSigmas>,
    /// What limits the calibrated attitude.
    pub limitations: Vec<String>,
    /// How the file ended if it was cut at its end (the messages before the cut are used).
    pub truncated: Option<String>,
}

impl RunAttitude {
    /// The filtered epoch of output `i`, if any.
    pub fn filtered_at(&self, i: usize) -> Option<&FilteredEpoch> {
        self.filtered.as_ref().and_then(|f| f.get(i))
    }

    /// What a report of the run's attitude says ([`AttitudeSummary`]).
    pub fn summary(&self) -> AttitudeSummary {
        let mut rows = SummaryRows::new(self.filtered.is_some());
        for (i, o) in self.outputs.iter().enumerate() {
            rows.add(o, self.filtered_at(i));
        }
        AttitudeSummary {
            path: self.path.clone(),
            counts: self.run.counts,
            reconstructed_time: self.run.reconstructed_time(),
            estimator: self.estimator,
            align: self.align,
            rows,
            evaluation: self.evaluation,
            filtered_score: self.filtered_score,
            filter_counts: self.filter_counts,
            filter_sigmas: self.filter_sigmas,
            limitations: self.limitations.clone(),
            truncated: self.truncated.clone(),
            streamed: false,
        }
    }
}

/// What a report of a run's attitude says (`adsim attitude`'s tables): the run's counts, the
/// estimator, the aligner's and the filter's counters, the scores against the truth, and the
/// σ of every epoch's solutions — everything of [`RunAttitude`] but the epochs themselves, so
/// [`attitude_summary_of_run`] can give it without keeping them.
#[derive(Clone, Debug)]
pub struct AttitudeSummary {
    /// The file.
    pub path: PathBuf,
    /// Counts of magnetometer, IMU and GPS samples ([`RunSamples::counts`]).
    pub counts: [usize; 3],
    /// The run's times were reconstructed from nominal rates
    /// ([`RunSamples::reconstructed_time`]).
    pub reconstructed_time: bool,
    /// The estimator used.
    pub estimator: Estimator,
    /// The aligner's counters.
    pub align: AlignStats,
    /// Per epoch, what the report averages.
    pub rows: SummaryRows,
    /// Scores of the QUEST solutions against the truth.
    pub evaluation: Option<Evaluation>,
    /// Score of the filtered attitude against the truth.
    pub filtered_score: Option<SolutionScore>,
    /// The filter's counters.
    pub filter_counts: Option<FilterCounts>,
    /// The σ given to the filter's vector updates.
    pub filter_sigmas: Option<FilterSigmas>,
    /// What limits the calibrated attitude.
    pub limitations: Vec<String>,
    /// How the file ended if it was cut at its end.
    pub truncated: Option<String>,
    /// The epochs were streamed ([`attitude_summary_of_run`] without falling back to
    /// [`attitude_of_run`]), not collected.
    pub streamed: bool,
}

/// The per-epoch part of an [`AttitudeSummary`]: the Euler σ (degrees) of each solution, in
/// epoch order (a mean of them divides each by the count before adding, as the report has
/// always done, so they are kept rather than summed), and counts.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SummaryRows {
    /// Epochs.
    pub epochs: usize,
    /// Epochs whose reference came from the configured site (no usable fix).
    pub site_reference_epochs: usize,
    /// Some epoch has a calibrated solution (a calibration was given).
    pub any_calibrated: bool,
    /// Roll, pitch, heading σ (deg) of each uncalibrated solution.
    pub uncalibrated_std_deg: Vec<[f64; 3]>,
    /// The same of each calibrated solution.
    pub calibrated_std_deg: Vec<[f64; 3]>,
    /// The same of each filtered (or smoothed) estimate; `None` without the filter.
    pub filtered_std_deg: Option<Vec<[f64; 3]>>,
}

impl SummaryRows {
    fn new(filtered: bool) -> Self {
        SummaryRows {
            filtered_std_deg: filtered.then(Vec::new),
            ..SummaryRows::default()
        }
    }

    fn add(&mut self, o: &AttitudeOutput, filtered: Option<&FilteredEpoch>) {
        let std_deg = |e: &AttitudeEstimate| e.euler_std_rad.map(f64::to_degrees);
        self.epochs += 1;
        self.site_reference_epochs += usize::from(o.epoch.flags.site_reference);
        if let Ok(e) = &o.uncalibrated {
            self.uncalibrated_std_deg.push(std_deg(e));
        }
        if let Some(c) = &o.calibrated {
            self.any_calibrated = true;
            if let Ok(e) = c {
                self.calibrated_std_deg.push(std_deg(e));
            }
        }
        if let (Some(rows), Some(e)) = (
            &mut self.filtered_std_deg,
            filtered.and_then(|f| f.estimate.as_ref()),
        ) {
            rows.push(std_deg(e));
        }
    }
}

/// The mean of σ rows as the report takes it (each divided by the count, then added, in
/// order), and the count.
pub fn mean_std_deg(rows: &[[f64; 3]]) -> ([f64; 3], usize) {
    let n = rows.len().max(1) as f64;
    let mut m = [0.0; 3];
    for x in rows {
        for i in 0..3 {
            m[i] += x[i] / n;
        }
    }
    (m, rows.len())
}

/// True when some IMU sample has a non-zero angular rate.
pub fn has_rates(run: &RunSamples) -> bool {
    run.samples.iter().any(sample_has_rate)
}

/// True for an IMU sample with a non-zero angular rate.
fn sample_has_rate(s: &Sample) -> bool {
    matches!(s, Sample::Imu(_, _, w) if w.iter().any(|x| x.is_finite() && *x != 0.0))
}

/// Reads a run for its attitude: [`load_run`] with read errors made errors (see the module
/// documentation).
pub fn load_run_checked(path: &Path) -> Result<RunSamples, AttitudeJobError> {
    checked(path, load_run(path))
}

/// A run as read, with read errors made errors (see the module documentation).
fn checked(
    path: &Path,
    read: Result<RunSamples, RunError>,
) -> Result<RunSamples, AttitudeJobError> {
    let run = read.map_err(|source| AttitudeJobError::Read {
        path: path.to_path_buf(),
        source,
    })?;
    if run.bad_samples > 0 {
        return Err(AttitudeJobError::BadMessages {
            path: path.to_path_buf(),
            count: run.bad_samples,
            first: run.first_bad_sample.clone().unwrap_or_default(),
        });
    }
    if run.truncated.is_some() && (run.unread_bytes > CUT_TAIL_BYTES || ends_with_magic(path)) {
        return Err(AttitudeJobError::Unreadable {
            path: path.to_path_buf(),
            at_byte: run.file_len - run.unread_bytes,
            file_len: run.file_len,
            reason: run.truncated.clone().unwrap_or_default(),
        });
    }
    for (i, sensor) in [(0, "magnetometer (/mag)"), (1, "IMU (/imu)")] {
        if run.counts[i] == 0 {
            return Err(AttitudeJobError::NoSamples {
                path: path.to_path_buf(),
                sensor,
            });
        }
    }
    Ok(run)
}

/// The filter over a run's epochs.
#[derive(Clone, Debug)]
pub struct FilterRun {
    /// One per output. Their [`FilteredEpoch::record`] is the smoother's when smoothed, else
    /// the posterior only ([`FilteredAttitude::without_smoother_records`]).
    pub epochs: Vec<FilteredEpoch>,
    /// The filter's counters.
    pub counts: FilterCounts,
    /// The σ of its vector updates.
    pub sigmas: Option<FilterSigmas>,
    /// Its configuration, with those σ.
    pub config: FilterConfig,
    /// The reference field (NED, nT) it was started with.
    pub mag_reference_nt: Option<[f64; 3]>,
}

/// The filtered attitude of every output (in order), smoothed for [`Estimator::Smoother`].
pub fn filter_outputs(
    outputs: &[AttitudeOutput],
    pipeline: &PipelineConfig,
    filter: FilterConfig,
    smoothed: bool,
) -> Result<FilterRun, AttitudeJobError> {
    let mut f = filter_runner(pipeline, filter, smoothed)?;
    let mut epochs = Vec::with_capacity(outputs.len());
    for o in outputs {
        epochs.push(f.push(&o.epoch)?);
    }
    finish_filter(&f, epochs, smoothed)
}

/// The filter's runner: with the smoother's records only when they will be smoothed.
fn filter_runner(
    pipeline: &PipelineConfig,
    filter: FilterConfig,
    smoothed: bool,
) -> Result<FilteredAttitude, PipelineError> {
    let f = FilteredAttitude::new(pipeline, filter)?;
    Ok(if smoothed {
        f
    } else {
        f.without_smoother_records()
    })
}

/// The filter's run from its epochs: smoothed (the RTS smoother, then the second pass) for
/// [`Estimator::Smoother`].
fn finish_filter(
    f: &FilteredAttitude,
    mut epochs: Vec<FilteredEpoch>,
    smoothed: bool,
) -> Result<FilterRun, AttitudeJobError> {
    if smoothed {
        let mut records: Vec<_> = epochs.iter().map(|e| e.record).collect();
        smooth(&mut records);
        // the second pass over what the filter was given (as `adsim.track` does with
        // `filter_inputs`): the magnetometer's delay removed, gravity low-passed both ways
        let rows = |i: usize| {
            let input = &epochs[i].input;
            Row {
                t_s: input.t_s,
                gyro_rps: Some(Vector3::from(input.gyro_rps)),
                specific_force_mps2: Some(Vector3::from(input.accel_mps2)),
                mag: Some(Vector3::from(input.mag_nt)),
                accel_reference_sigma_mps2: input.accel_reference_sigma_mps2,
            }
        };
        let mut gravity = vec![None; records.len()];
        second_pass(
            f.config(),
            f.mag_reference_nt().map(Vector3::from),
            f.sigmas().map(|s| s.constant).unwrap_or_default(),
            rows,
            &mut records,
            &mut gravity,
        )?;
        for (e, r) in epochs.iter_mut().zip(records) {
            *e = e.with_record(r);
        }
    }
    Ok(FilterRun {
        epochs,
        counts: f.counts(),
        sigmas: f.sigmas(),
        config: f.config(),
        mag_reference_nt: f.mag_reference_nt(),
    })
}

/// Epochs handed to the filter's thread at a time, with their observations.
const FILTER_BATCH: usize = 512;

/// Batches the filter's thread may be behind by (so memory stays bounded: the reading waits).
const FILTER_BATCHES_AHEAD: usize = 4;

/// One epoch for the filter: the epoch and its observations
/// ([`EpochSolver::solve_observed`]).
type FilterItem = (Epoch, [FullObservation; 2]);

/// The filter on a thread of its own, fed epochs as the aligner closes them (see
/// [`attitude_of_run`]).
struct FilterFeed {
    tx: Option<SyncSender<Vec<FilterItem>>>,
    batch: Vec<FilterItem>,
}

impl FilterFeed {
    /// The feed and the thread's body: it filters every epoch it is given, in order, stops at
    /// the first error (so the feed's sends fail and are ignored), and smooths at the end.
    fn new(
        pipeline: &PipelineConfig,
        filter: FilterConfig,
        smoothed: bool,
    ) -> (
        FilterFeed,
        impl FnOnce() -> Result<FilterRun, AttitudeJobError> + Send + use<>,
    ) {
        let (tx, rx) = sync_channel::<Vec<FilterItem>>(FILTER_BATCHES_AHEAD);
        let made = filter_runner(pipeline, filter, smoothed);
        let work = move || {
            let mut f = made?;
            let mut epochs = Vec::new();
            for batch in rx {
                for (epoch, observations) in batch {
                    epochs.push(f.push_observed(&epoch, observations)?);
                }
            }
            finish_filter(&f, epochs, smoothed)
        };
        let feed = FilterFeed {
            tx: Some(tx),
            batch: Vec::with_capacity(FILTER_BATCH),
        };
        (feed, work)
    }

    fn push(&mut self, item: FilterItem) {
        self.batch.push(item);
        if self.batch.len() >= FILTER_BATCH {
            self.flush();
        }
    }

    fn flush(&mut self) {
        let Some(tx) = &self.tx else {
            self.batch.clear();
            return;
        };
        if self.batch.is_empty() {
            return;
        }
        let batch = std::mem::replace(&mut self.batch, Vec::with_capacity(FILTER_BATCH));
        if tx.send(batch).is_err() {
            // The filter stopped at an error, which its thread hands back.
            self.tx = None;
        }
    }

    /// Hands over the last batch and closes the feed: the thread finishes what it was given.
    fn close(mut self) {
        self.flush();
    }
}

/// The aligner and the epoch solver over a run's samples in file order (what
/// [`replay`](crate::engine::offline::replay) does), feeding each epoch's observations to the filter's thread when there is one.
struct Replay<'a> {
    aligner: Aligner,
    solver: &'a EpochSolver,
    outputs: Vec<AttitudeOutput>,
    filter: Option<FilterFeed>,
}

impl Replay<'_> {
    fn push(&mut self, s: &Sample) {
        match s {
            Sample::Mag(t, m) => {
                if let Some(e) = self.aligner.push_mag(*t, *m) {
                    self.solve(&e);
                }
            }
            Sample::Imu(t, f, w) => self.aligner.push_imu(*t, *f, *w),
            Sample::Fix(t, fix) => self.aligner.push_fix(*t, fix),
        }
        while let Some(e) = self.aligner.pop_epoch() {
            self.solve(&e);
        }
    }

    fn solve(&mut self, e: &Epoch) {
        match &mut self.filter {
            Some(feed) => {
                let (o, observations) = self.solver.solve_observed(e);
                self.outputs.push(o);
                feed.push((*e, observations));
            }
            None => self.outputs.push(self.solver.solve(e)),
        }
    }
}

/// What the estimator will be once the run is read (the filter's thread starts before:
/// `None` from `job.estimator` is the filter when the run has rates).
fn filter_wanted(job: &AttitudeJob) -> bool {
    job.pipeline.calibration.is_some() && job.estimator != Some(Estimator::Quest)
}

/// Computes the attitude of the run at `path` (see the module documentation).
///
/// The work is spread over threads, each doing its part in order, so the result is the same,
/// bit for bit, as doing it all on one: the run's reader decompresses chunks on its own thread
/// (`run::reader`); this thread decodes the samples, aligns them and solves QUEST as they are
/// read; the gyro-aided filter (when the job may need it: a calibration and no `--estimator
/// quest`) runs on a thread of its own, fed each epoch with the calibrated observations QUEST
/// used, through a bounded queue (the reading waits when the filter is behind). If the run
/// then turns out to have no rates (so the estimator is QUEST) the filter's result is dropped.
/// Errors are those, and in the order, of reading the run first and computing after.
pub fn attitude_of_run(path: &Path, job: &AttitudeJob) -> Result<RunAttitude, AttitudeJobError> {
    let Ok(solver) = EpochSolver::new(&job.pipeline) else {
        // The configuration is refused: the error comes after the run's own (read first).
        let run = load_run_checked(path)?;
        return attitude_of_samples(path, run, job);
    };
    let metadata = run_metadata(path);
    let reconstructed = metadata
        .get("reconstructed_time")
        .is_some_and(|v| v == "true");
    std::thread::scope(|scope| {
        let (feed, filter) = if filter_wanted(job) {
            let smoothed = job.estimator == Some(Estimator::Smoother);
            let (feed, work) = FilterFeed::new(&job.pipeline, job.filter, smoothed);
            (Some(feed), Some(spawn_in(scope, "adsim-filter", work)))
        } else {
            (None, None)
        };
        let mut align = job.pipeline.align.clone();
        align.reconstructed_time |= reconstructed;
        let mut replay = Replay {
            aligner: Aligner::new(align),
            solver: &solver,
            outputs: Vec::new(),
            filter: feed,
        };
        let mut samples = Vec::new();
        let read = stream_run(path, !job.unscored, &mut |s| {
            replay.push(&s);
            samples.push(s);
        });
        if let Some(feed) = replay.filter.take() {
            feed.close();
        }
        let read = read.map(|mut run| {
            run.samples = samples;
            run
        });
        let run = checked(path, read)?;
        let outputs = replay.outputs;
        let stats = replay.aligner.stats();
        finish(path, run, job, &solver, outputs, stats, filter)
    })
}

/// Runs `work` on a named thread of `scope`; where no thread can be made, here, at once.
fn spawn_in<'scope, T: Send + 'scope>(
    scope: &'scope std::thread::Scope<'scope, '_>,
    name: &str,
    work: impl FnOnce() -> T + Send + 'scope,
) -> Worker<'scope, T> {
    let slot = Arc::new(Mutex::new(Some(work)));
    let theirs = Arc::clone(&slot);
    let spawned = std::thread::Builder::new()
        .name(name.into())
        .spawn_scoped(scope, move || take_and_run(&theirs));
    match spawned {
        Ok(handle) => Worker::Thread(handle),
        // The closure was not run: the work is still in its slot.
        Err(_) => Worker::Done(take_and_run(&slot)),
    }
}

/// Runs the work in `slot` if it is still there.
fn take_and_run<T>(slot: &Mutex<Option<impl FnOnce() -> T>>) -> Option<T> {
    let taken = match slot.lock() {
        Ok(mut w) => w.take(),
        Err(poisoned) => poisoned.into_inner().take(),
    };
    taken.map(|w| w())
}

/// Work on a scoped thread, or done already.
enum Worker<'scope, T> {
    Thread(std::thread::ScopedJoinHandle<'scope, Option<T>>),
    Done(Option<T>),
}

impl<T> Worker<'_, T> {
    /// Its result (a panic on the thread goes on here, as if the work had run on this one).
    fn join(self) -> Option<T> {
        match self {
            Worker::Thread(h) => match h.join() {
                Ok(v) => v,
                Err(panic) => std::panic::resume_unwind(panic),
            },
            Worker::Done(v) => v,
        }
    }
}

/// [`attitude_of_run`] on streams already read.
pub fn attitude_of_samples(
    path: &Path,
    run: RunSamples,
    job: &AttitudeJob,
) -> Result<RunAttitude, AttitudeJobError> {
    let estimator = estimator_of(path, &run, job)?;
    let solver = EpochSolver::new(&job.pipeline)?;
    let mut align = job.pipeline.align.clone();
    align.reconstructed_time |= run.reconstructed_time();
    std::thread::scope(|scope| {
        let (feed, filter) = if estimator != Estimator::Quest {
            let smoothed = job.estimator == Some(Estimator::Smoother);
            let (feed, work) = FilterFeed::new(&job.pipeline, job.filter, smoothed);
            (Some(feed), Some(spawn_in(scope, "adsim-filter", work)))
        } else {
            (None, None)
        };
        let mut replay = Replay {
            aligner: Aligner::new(align),
            solver: &solver,
            outputs: Vec::new(),
            filter: feed,
        };
        for s in &run.samples {
            replay.push(s);
        }
        if let Some(feed) = replay.filter.take() {
            feed.close();
        }
        let outputs = replay.outputs;
        let stats = replay.aligner.stats();
        finish(path, run, job, &solver, outputs, stats, filter)
    })
}

/// The estimator of a job on a run, or why it cannot be used.
fn estimator_of(
    path: &Path,
    run: &RunSamples,
    job: &AttitudeJob,
) -> Result<Estimator, AttitudeJobError> {
    estimator_given_rates(path, has_rates(run), job)
}

/// [`estimator_of`] for a run that has angular rates (`rates`: [`has_rates`]) or not.
fn estimator_given_rates(
    path: &Path,
    rates: bool,
    job: &AttitudeJob,
) -> Result<Estimator, AttitudeJobError> {
    let calibrated = job.pipeline.calibration.is_some();
    let estimator = match job.estimator {
        Some(e) => e,
        None if calibrated && rates => Estimator::Filter,
        None => Estimator::Quest,
    };
    if estimator != Estimator::Quest && !calibrated {
        return Err(AttitudeJobError::NoCalibration {
            estimator: estimator.name(),
        });
    }
    if estimator != Estimator::Quest && !rates {
        return Err(AttitudeJobError::NoRates {
            path: path.to_path_buf(),
            estimator: estimator.name(),
        });
    }
    Ok(estimator)
}

/// The rest of the job once the run is read and solved: the checks, the filter's result and
/// the scores.
#[allow(clippy::too_many_arguments)]
fn finish(
    path: &Path,
    run: RunSamples,
    job: &AttitudeJob,
    solver: &EpochSolver,
    outputs: Vec<AttitudeOutput>,
    align: AlignStats,
    filter: Option<Worker<'_, Result<FilterRun, AttitudeJobError>>>,
) -> Result<RunAttitude, AttitudeJobError> {
    let estimator = estimator_of(path, &run, job)?;
    let limitations = solver.limitations(job.pipeline.calibration.as_ref());
    if outputs.is_empty() {
        return Err(no_epochs_error(path, job, align));
    }
    // Scored here while the filter's thread finishes.
    let evaluation = evaluate(&outputs, &run.truth_attitude);
    let filter = filter.and_then(Worker::join);
    let (filtered, filter_counts, filter_sigmas, filter_setup) = match (estimator, filter) {
        (Estimator::Quest, _) => (None, None, None, None),
        (_, Some(f)) => {
            let f = f?;
            let setup = f.mag_reference_nt.map(|r| (f.config, r));
            (Some(f.epochs), Some(f.counts), f.sigmas, setup)
        }
        // Not started (it always is when the estimator is not QUEST): on this thread.
        (e, None) => {
            let f = filter_outputs(
                &outputs,
                &job.pipeline,
                job.filter,
                e == Estimator::Smoother,
            )?;
            let setup = f.mag_reference_nt.map(|r| (f.config, r));
            (Some(f.epochs), Some(f.counts), f.sigmas, setup)
        }
    };
    let filtered_score = filtered.as_ref().and_then(|f| {
        let pairs: Vec<(&AttitudeEstimate, &UnitQuaternion<f64>)> = f
            .iter()
            .filter_map(|e| Some((e.estimate.as_ref()?, run.truth_attitude.get(&e.t_ns)?)))
            .collect();
        (!pairs.is_empty()).then(|| score_estimates(&pairs))
    });
    let truncated = run.truncated.clone();
    Ok(RunAttitude {
        path: path.to_path_buf(),
        run,
        outputs,
        filtered,
        filter_setup,
        estimator,
        align,
        evaluation,
        filtered_score,
        filter_counts,
        filter_sigmas,
        limitations,
        truncated,
    })
}

/// Appends `,x` for each value, with 5 decimals as `{:.5}` prints them.
fn push_cells5(line: &mut Vec<u8>, values: &[f64]) {
    for &v in values {
        line.push(b',');
        push_fixed(line, v, 5);
    }
}

/// The six cells of an estimate (Euler angles and their σ, degrees, 5 decimals), each after
/// a comma; six empty cells without one.
fn push_estimate_cells(line: &mut Vec<u8>, e: Option<&AttitudeEstimate>) {
    match e {
        Some(e) => {
            push_cells5(line, &e.euler_deg());
            push_cells5(line, &e.euler_std_rad.map(f64::to_degrees));
        }
        None => line.extend_from_slice(b",,,,,,"),
    }
}

/// The CSV's `filt_…` columns, after all the others.
const FILTERED_COLUMNS: &str = ",filt_roll_deg,filt_pitch_deg,filt_heading_deg,filt_roll_std_deg,filt_pitch_std_deg,filt_heading_std_deg,filt_qw,filt_qx,filt_qy,filt_qz,filt_gyro_bias_x_rps,filt_gyro_bias_y_rps,filt_gyro_bias_z_rps,filt_accel_rejected,filt_mag_rejected";

/// Writes one row per epoch: time, flags, the uncalibrated and calibrated Euler angles with σ,
/// with truth their errors, and with a filtered attitude its `filt_…` columns (Euler angles
/// and σ, quaternion w x y z, gyro bias, gating flags 0/1; and with truth `filt_err_…`).
pub fn write_csv(r: &RunAttitude, path: &Path) -> Result<(), AttitudeJobError> {
    let werr = |source| AttitudeJobError::Write {
        path: path.to_path_buf(),
        source,
    };
    let f = File::create(path).map_err(werr)?;
    let mut w = BufWriter::new(f);
    write_csv_to(r, &mut w).map_err(werr)?;
    w.flush().map_err(werr)
}

/// The CSV's header line: the truth's columns with `truth`, the `filt_…` columns with
/// `filtered`.
fn write_csv_header(w: &mut dyn Write, truth: bool, filtered: bool) -> std::io::Result<()> {
    write!(
        w,
        "t_ns,flags,roll_deg,pitch_deg,heading_deg,roll_std_deg,pitch_std_deg,heading_std_deg,cal_roll_deg,cal_pitch_deg,cal_heading_deg,cal_roll_std_deg,cal_pitch_std_deg,cal_heading_std_deg"
    )?;
    if truth {
        write!(
            w,
            ",true_roll_deg,true_pitch_deg,true_heading_deg,err_roll_deg,err_pitch_deg,err_heading_deg,cal_err_roll_deg,cal_err_pitch_deg,cal_err_heading_deg"
        )?;
    }
    if filtered {
        write!(w, "{FILTERED_COLUMNS}")?;
        if truth {
            write!(
                w,
                ",filt_err_roll_deg,filt_err_pitch_deg,filt_err_heading_deg"
            )?;
        }
    }
    writeln!(w)
}

fn write_csv_to(r: &RunAttitude, w: &mut dyn Write) -> std::io::Result<()> {
    let truth = !r.run.truth_attitude.is_empty();
    write_csv_header(w, truth, r.filtered.is_some())?;
    let n = r.outputs.len();
    let blocks = n.div_ceil(CSV_BLOCK_ROWS);
    if blocks < 2 {
        let mut text = Vec::new();
        push_rows(r, truth, 0..n, &mut text);
        return w.write_all(&text);
    }
    // The rows' text is made in blocks, the odd ones on a second thread, and written in order:
    // the same bytes as one thread makes. A block's buffer goes back to the thread that fills
    // it, so memory stays a few blocks whatever the run's length.
    let rows = |b: usize| b * CSV_BLOCK_ROWS..((b + 1) * CSV_BLOCK_ROWS).min(n);
    std::thread::scope(|scope| {
        let (full_tx, full_rx) = sync_channel::<Vec<u8>>(2);
        let (empty_tx, empty_rx) = sync_channel::<Vec<u8>>(4);
        let odd = move || {
            for b in (1..blocks).step_by(2) {
                let mut text = empty_rx.try_recv().unwrap_or_default();
                text.clear();
                push_rows(r, truth, rows(b), &mut text);
                if full_tx.send(text).is_err() {
                    // The writing failed: its error is returned below.
                    return;
                }
            }
        };
        let helper = std::thread::Builder::new()
            .name("adsim-csv".into())
            .spawn_scoped(scope, odd);
        let mut text = Vec::new();
        for b in 0..blocks {
            let from_helper = if b % 2 == 1 && helper.is_ok() {
                full_rx.recv().ok()
            } else {
                None
            };
            match from_helper {
                Some(t) => {
                    w.write_all(&t)?;
                    // A full queue only means the helper is done with buffers.
                    let _ = empty_tx.try_send(t);
                }
                // Even blocks, and every block when no helper could be made (or it ended).
                None => {
                    text.clear();
                    push_rows(r, truth, rows(b), &mut text);
                    w.write_all(&text)?;
                }
            }
        }
        Ok(())
    })
}

/// Rows of the CSV in one block (see [`write_csv_to`]).
const CSV_BLOCK_ROWS: usize = 2048;

/// Appends the CSV rows of `outputs[range]` (see [`write_csv`]).
fn push_rows(r: &RunAttitude, truth: bool, range: std::ops::Range<usize>, line: &mut Vec<u8>) {
    for i in range {
        let o = &r.outputs[i];
        // The true attitude's Euler angles, once per row (the errors of every estimate are
        // taken against them).
        let true_euler = truth
            .then(|| r.run.truth_attitude.get(&o.epoch.t_ns))
            .flatten()
            .map(euler_from_quaternion);
        let filtered = r.filtered_at(i);
        let errors = true_euler.as_ref().map(|t| row_errors(o, filtered, t));
        push_row(
            line,
            o,
            truth,
            true_euler.as_ref().zip(errors.as_ref()),
            filtered,
        );
    }
}

/// The errors (deg, [`euler_errors_deg_from`]) of an epoch's uncalibrated, calibrated and
/// filtered estimates against the true Euler angles, `None` where there is no such estimate:
/// taken once for the row and the scores.
pub(crate) type RowErrors = [Option<[f64; 3]>; 3];

/// The [`RowErrors`] of an output and its filtered estimate against `truth`.
pub(crate) fn row_errors(
    o: &AttitudeOutput,
    filtered: Option<&FilteredEpoch>,
    truth: &Euler,
) -> RowErrors {
    let err = |e: Option<&AttitudeEstimate>| e.map(|e| euler_errors_deg_from(e, truth));
    [
        err(o.uncalibrated.as_ref().ok()),
        err(o.calibrated.as_ref().and_then(|c| c.as_ref().ok())),
        err(filtered.and_then(|f| f.estimate.as_ref())),
    ]
}

/// Appends the CSV row of one output: with `truth` the truth's columns (empty without
/// `true_euler`, the true attitude's Euler angles at the epoch with the estimates' errors
/// against them, [`row_errors`]), with `filtered` the `filt_…` columns (see [`write_csv`]).
fn push_row(
    line: &mut Vec<u8>,
    o: &AttitudeOutput,
    truth: bool,
    true_euler: Option<(&Euler, &RowErrors)>,
    filtered: Option<&FilteredEpoch>,
) {
    // The numbers' text is std's (`fixed`), made without the formatting machinery.
    let u = o.uncalibrated.as_ref().ok();
    let c = o.calibrated.as_ref().and_then(|c| c.as_ref().ok());
    push_i64(line, o.epoch.t_ns);
    line.push(b',');
    for (k, name) in flag_names(&o.epoch.flags).iter().enumerate() {
        if k > 0 {
            line.push(b'|');
        }
        line.extend_from_slice(name.as_bytes());
    }
    push_estimate_cells(line, u);
    push_estimate_cells(line, c);
    if truth {
        match true_euler {
            Some((t, errors)) => {
                let h = rem_euclid_360(t.heading_rad.to_degrees());
                push_cells5(
                    line,
                    &[t.roll_rad.to_degrees(), t.pitch_rad.to_degrees(), h],
                );
                push_errors(line, &errors[0]);
                push_errors(line, &errors[1]);
            }
            None => line.extend_from_slice(b",,,,,,,,,"),
        }
    }
    if let Some(fe) = filtered {
        let e = fe.estimate.as_ref();
        push_estimate_cells(line, e);
        match e {
            Some(e) => {
                let q = e.quaternion_wxyz();
                let b = fe.gyro_bias_rps;
                for v in q.into_iter().chain(b) {
                    line.push(b',');
                    push_fixed(line, v, 9);
                }
            }
            None => line.extend_from_slice(b",,,,,,,"),
        }
        line.push(b',');
        line.push(if fe.rejected_accel { b'1' } else { b'0' });
        line.push(b',');
        line.push(if fe.rejected_mag { b'1' } else { b'0' });
        if truth {
            match true_euler {
                Some((_, errors)) => push_errors(line, &errors[2]),
                None => line.extend_from_slice(b",,,"),
            }
        }
    }
    line.push(b'\n');
}

/// The three error cells of an estimate against the true Euler angles (empty without one).
fn push_errors(line: &mut Vec<u8>, errors: &Option<[f64; 3]>) {
    match errors {
        Some(e) => push_cells5(line, e),
        None => line.extend_from_slice(b",,,"),
    }
}

/// What [`copy_with_attitude`] could not copy (said, not silently dropped).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct CopyNotes {
    /// Parts of the input not copied, each with why.
    pub not_copied: Vec<String>,
}

/// Writes the run at `input` again to `output` with its attitude: every message but the old
/// `/attitude/…`, `/tf` and `/gps/location` (regenerated), metadata and attachments, and per
/// epoch `/attitude/uncalibrated`, `/attitude/filtered` (when computed), `/attitude/calibrated`
/// and `/tf` (following the filtered attitude when there is one).
pub fn copy_with_attitude(
    r: &RunAttitude,
    input: &Path,
    output: &Path,
) -> Result<CopyNotes, AttitudeJobError> {
    if let (Ok(a), Ok(b)) = (input.canonicalize(), output.canonicalize())
        && a == b
    {
        return Err(AttitudeJobError::SameFile(output.to_path_buf()));
    }
    let read = |source| AttitudeJobError::Read {
        path: input.to_path_buf(),
        source,
    };
    let wr = |source| AttitudeJobError::WriteRun {
        path: output.to_path_buf(),
        source,
    };
    let mut notes = CopyNotes::default();
    let mut w = RunWriter::create(output).map_err(wr)?;
    match RunReader::metadata(input) {
        Ok(metadata) => {
            for m in metadata {
                w.put_metadata(&m.name, &m.entries).map_err(wr)?;
            }
        }
        Err(e) => notes.not_copied.push(format!("metadata: {e}")),
    }
    match RunReader::attachments(input) {
        Ok(attachments) => {
            for a in attachments {
                match a.json() {
                    Ok(v) => w.attach_json(&a.name, a.log_time_ns, &v).map_err(wr)?,
                    Err(e) => notes.not_copied.push(format!("attachment {}: {e}", a.name)),
                }
            }
        }
        Err(e) => notes.not_copied.push(format!("attachments: {e}")),
    }
    let mut next = 0usize;
    let mut write_until = |w: &mut RunWriter, t: i64| -> Result<(), RunError> {
        while let Some(o) = r.outputs.get(next).filter(|o| o.epoch.t_ns <= t) {
            let t = o.epoch.t_ns;
            if let Ok(e) = &o.uncalibrated {
                w.write_attitude(AttitudeKind::Uncalibrated, t, &e.to_message(&o.epoch.flags))?;
            }
            if let Some(m) = r.filtered_at(next).and_then(FilteredEpoch::to_message) {
                w.write_attitude(AttitudeKind::Filtered, t, &m)?;
            }
            if let Some(Ok(e)) = &o.calibrated {
                w.write_attitude(AttitudeKind::Calibrated, t, &e.to_message(&o.epoch.flags))?;
            }
            next += 1;
        }
        Ok(())
    };
    let mut reader = RunReader::open(input).map_err(read)?;
    let mut unreadable = 0u64;
    let mut first_error = None;
    for m in reader.by_ref() {
        let m = match m {
            Ok(m) => m,
            Err(e) => {
                unreadable += 1;
                first_error.get_or_insert_with(|| e.to_string());
                continue;
            }
        };
        write_until(&mut w, m.log_time_ns()).map_err(wr)?;
        match m {
            RunMessage::Raw {
                device,
                log_time_ns,
                bytes,
            } => w.write_raw(device, log_time_ns, &bytes),
            RunMessage::Tx {
                device,
                log_time_ns,
                bytes,
            } => w.write_tx(device, log_time_ns, &bytes),
            RunMessage::Mag { log_time_ns, msg } => w.write_mag(log_time_ns, &msg),
            RunMessage::Imu { log_time_ns, msg } => w.write_imu(log_time_ns, &msg),
            RunMessage::Fix {
                log_time_ns,
                publish_time_ns,
                fix,
            } => w.write_fix(log_time_ns, publish_time_ns, &fix),
            RunMessage::Log {
                log_time_ns,
                level,
                name,
                message,
            } => w.write_log(log_time_ns, level, &name, &message),
            RunMessage::Truth {
                topic_suffix,
                log_time_ns,
                value,
            } => w.write_truth_json(&topic_suffix, log_time_ns, &value),
            // Old attitude, /tf and /gps/location are regenerated.
            _ => Ok(()),
        }
        .map_err(wr)?;
    }
    if let Some(e) = first_error {
        notes
            .not_copied
            .push(format!("{unreadable} unreadable messages (first: {e})"));
    }
    if let Some(why) = reader.truncated() {
        notes
            .not_copied
            .push(format!("the part after the cut: {why}"));
    }
    write_until(&mut w, i64::MAX).map_err(wr)?;
    w.finish().map_err(wr)?;
    Ok(notes)
}

/// Writes the attitude to `output`: `.csv` ([`write_csv`]) or `.mcap` ([`copy_with_attitude`]).
pub fn write_output(
    r: &RunAttitude,
    input: &Path,
    output: &Path,
) -> Result<CopyNotes, AttitudeJobError> {
    match output.extension().and_then(|e| e.to_str()) {
        Some("csv") => write_csv(r, output).map(|()| CopyNotes::default()),
        Some("mcap") => copy_with_attitude(r, input, output),
        _ => Err(AttitudeJobError::OutputKind(output.to_path_buf())),
    }
}

/// Why a run gave no epoch: no usable reference (the fixes' PDOP) when the aligner dropped
/// samples for that, else the aligner's counters.
pub(super) fn no_epochs_error(
    path: &Path,
    job: &AttitudeJob,
    align: AlignStats,
) -> AttitudeJobError {
    if align.dropped_no_reference > 0 {
        return AttitudeJobError::NoReference {
            path: path.to_path_buf(),
            pdop_limit: job.pipeline.align.pdop_limit,
        };
    }
    AttitudeJobError::NoEpochs {
        path: path.to_path_buf(),
        stats: align,
    }
}
