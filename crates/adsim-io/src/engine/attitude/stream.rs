//! The attitude of a run as a report and a CSV, streamed: [`attitude_summary_of_run`] (what
//! `adsim attitude` runs) gives what [`attitude_of_run`] and [`write_csv`] give, the same
//! report and the same bytes, without keeping the run's epochs.
//!
//! Three threads: the run's reader decompresses (`run::reader`), this one decodes, aligns and
//! solves QUEST, and `adsim-rows` runs the filter on each epoch, scores it and formats its CSV
//! row, writing the text in blocks. Each does its work in order, so everything is as one
//! thread makes it. Memory stays a few batches and blocks, plus three σ per solution and
//! epoch for the report's means (the true attitude is kept as [`attitude_of_run`] keeps it).
//!
//! **What is decided before the run is read, and checked after.** A row's columns depend on
//! the whole run: the truth's columns are there when the run has any true attitude, the
//! filter's when the estimator is a filter, which (without `--estimator`) needs a run with
//! angular rates. A row is formatted when its epoch closes, so the stream takes the truth's
//! columns when the run has a true attitude by the first epoch, and a row's truth as read by
//! then; and the filter when the job may want it (a calibration). At the end it checks both:
//! the run's truth was there from the first epoch, no epoch's truth came after its row, and
//! the estimator is what was assumed. Otherwise (a run whose truth comes late, a calibrated
//! run without rates) the stream's result is dropped and the run is read again the collecting
//! way: the same output, at twice the cost, for runs adsim does not write.
//!
//! The CSV is written to a temporary file beside the output and renamed over it at the end, so
//! an error (a bad message, no epochs, the filter's) leaves the output as it was, as when the
//! whole job ran before the CSV was opened. Errors are those, and in that order, of
//! [`attitude_of_run`] and then [`write_csv`]. The smoother needs every epoch before its first
//! row, a configuration the solver refuses or a filter without a calibration fails before any
//! row: those take [`attitude_of_run`] and [`write_csv`] as they are; so does an output that
//! exists and is not a plain file (a symlink, a device), which a rename would replace.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::mpsc::{Receiver, SyncSender, sync_channel};

use adsim_core::attitude::{FullObservation, euler_from_quaternion};
use adsim_core::math::UnitQuaternion;

use super::{
    AttitudeJob, AttitudeJobError, AttitudeSummary, Estimator, FilteredAttitude, SummaryRows,
    attitude_of_run, checked, estimator_given_rates, filter_wanted, push_row, row_errors,
    sample_has_rate, spawn_in, write_csv, write_csv_header,
};
use crate::engine::align::{AlignStats, Aligner, Epoch};
use crate::engine::filtered::FilterSigmas;
use crate::engine::offline::{
    EvaluationSums, RunSamples, Sample, ScoreSums, run_metadata, stream_run_seeing_truth,
};
use crate::engine::pipeline::{AttitudeOutput, EpochSolver};
use adsim_core::filter::FilterCounts;

/// Epochs handed to the rows' thread at a time.
const BATCH: usize = 512;

/// Batches the rows' thread may be behind by (the reading waits beyond).
const BATCHES_AHEAD: usize = 4;

/// CSV text written to the file at a time.
const CSV_BLOCK_BYTES: usize = 1 << 20;

/// Computes the attitude of the run at `path` as [`attitude_of_run`] does and, with `csv`,
/// writes its CSV there as [`write_csv`] does, without keeping the epochs: the report
/// ([`AttitudeSummary`], what [`RunAttitude::summary`](super::RunAttitude::summary) gives) and
/// the file's bytes are the same (see the module documentation).
pub fn attitude_summary_of_run(
    path: &Path,
    job: &AttitudeJob,
    csv: Option<&Path>,
) -> Result<AttitudeSummary, AttitudeJobError> {
    if let Some(summary) = try_stream(path, job, csv)? {
        return Ok(summary);
    }
    let r = attitude_of_run(path, job)?;
    if let Some(csv) = csv {
        write_csv(&r, csv)?;
    }
    Ok(r.summary())
}

/// One epoch for the rows' thread.
struct RowItem {
    output: AttitudeOutput,
    /// The filter's observations (those QUEST used), when the filter runs.
    observations: Option<[FullObservation; 2]>,
    /// The true attitude at the epoch, as read when it closed.
    truth: Option<UnitQuaternion<f64>>,
}

/// A batch of epochs, with whether the rows have the truth's columns.
struct Batch {
    truth_columns: bool,
    items: Vec<RowItem>,
}

/// The temporary file the CSV goes to, renamed over the output at the end.
struct CsvTarget {
    path: PathBuf,
    temporary: PathBuf,
    file: File,
}

impl CsvTarget {
    /// The temporary file beside `path`, or `None` where the stream does not write (an output
    /// that exists and is not a plain file, a directory that refuses the file): the
    /// collecting path then writes it as it always has.
    fn create(path: &Path) -> Option<CsvTarget> {
        let existing = match std::fs::symlink_metadata(path) {
            Ok(m) if m.file_type().is_file() => Some(m.permissions()),
            Ok(_) => return None,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => None,
            Err(_) => return None,
        };
        let name = path.file_name()?.to_string_lossy().into_owned();
        let temporary = path.with_file_name(format!(".{name}.{}.partial", std::process::id()));
        let file = File::options()
            .write(true)
            .create_new(true)
            .open(&temporary)
            .ok()?;
        if let Some(p) = existing {
            // What the old file allowed (a failure leaves the default, as a new file has).
            let _ = file.set_permissions(p);
        }
        Some(CsvTarget {
            path: path.to_path_buf(),
            temporary,
            file,
        })
    }

    fn discard(self) {
        drop(self.file);
        let _ = std::fs::remove_file(&self.temporary);
    }

    /// Renames the written file over the output.
    fn commit(self) -> Result<(), AttitudeJobError> {
        let werr = |source| AttitudeJobError::Write {
            path: self.path.clone(),
            source,
        };
        let done = self
            .file
            .sync_data()
            .and_then(|()| std::fs::rename(&self.temporary, &self.path));
        if let Err(e) = done {
            let _ = std::fs::remove_file(&self.temporary);
            return Err(werr(e));
        }
        Ok(())
    }
}

/// What the rows' thread hands back.
struct RowsResult {
    rows: SummaryRows,
    evaluation: EvaluationSums,
    filtered_score: ScoreSums,
    /// The filter's counters and σ, or its error; `None` without the filter.
    filter: Option<Result<(FilterCounts, Option<FilterSigmas>), AttitudeJobError>>,
    /// The first write error.
    write_error: Option<std::io::Error>,
}

/// The rows' thread: filters, scores and formats each epoch in order.
fn rows_thread(
    rx: Receiver<Batch>,
    mut filter: Option<Result<FilteredAttitude, AttitudeJobError>>,
    mut file: Option<&File>,
) -> RowsResult {
    let mut out = RowsResult {
        rows: SummaryRows::new(filter.is_some()),
        evaluation: EvaluationSums::default(),
        filtered_score: ScoreSums::default(),
        filter: None,
        write_error: None,
    };
    let filtered_columns = filter.is_some();
    let mut text = Vec::with_capacity(CSV_BLOCK_BYTES + 4096);
    let mut header = false;
    let mut failed: Option<AttitudeJobError> = None;
    for batch in rx {
        if file.is_some() && !header {
            header = true;
            // Into a Vec: cannot fail.
            let _ = write_csv_header(&mut text, batch.truth_columns, filtered_columns);
        }
        // By reference: an item is a few kB, moving each out of the batch was a copy of it.
        for item in &batch.items {
            let o = &item.output;
            let fe = match (&mut filter, item.observations) {
                (Some(Ok(f)), Some(obs)) => match f.push_observed(&o.epoch, obs) {
                    Ok(fe) => Some(fe),
                    Err(e) => {
                        failed = Some(e.into());
                        filter = None;
                        None
                    }
                },
                _ => None,
            };
            if failed.is_some() {
                // The job fails: nothing more is written; the rest is only read.
                file = None;
                continue;
            }
            // The true Euler angles and every estimate's errors against them, once for the
            // scores and the row.
            let truth_euler = item.truth.as_ref().map(euler_from_quaternion);
            let errors = truth_euler.as_ref().map(|t| row_errors(o, fe.as_ref(), t));
            out.rows.add(o, fe.as_ref());
            if let (Some(q), Some([u, c, filtered])) = (item.truth.as_ref(), &errors) {
                out.evaluation.add_errors(o, q, &[*u, *c]);
                if let (Some(e), Some(err)) =
                    (fe.as_ref().and_then(|f| f.estimate.as_ref()), filtered)
                {
                    out.filtered_score.add_errors(e, q, err);
                }
            }
            if let Some(f) = file {
                push_row(
                    &mut text,
                    o,
                    batch.truth_columns,
                    truth_euler.as_ref().zip(errors.as_ref()),
                    fe.as_ref(),
                );
                if text.len() >= CSV_BLOCK_BYTES {
                    let mut w: &File = f;
                    if let Err(e) = w.write_all(&text) {
                        out.write_error = Some(e);
                        file = None;
                    }
                    text.clear();
                }
            }
        }
    }
    if let Some(mut w) = file
        && let Err(e) = w.write_all(&text)
    {
        out.write_error = Some(e);
    }
    out.filter = match (failed, filter) {
        (Some(e), _) => Some(Err(e)),
        (None, Some(Ok(f))) => Some(Ok((f.counts(), f.sigmas()))),
        (None, Some(Err(e))) => Some(Err(e)),
        (None, None) => None,
    };
    out
}

/// The reading side: aligns, solves and hands each epoch on in batches.
struct Feed<'a> {
    aligner: Aligner,
    solver: &'a EpochSolver,
    filter: bool,
    tx: Option<SyncSender<Batch>>,
    batch: Vec<RowItem>,
    /// Whether the rows have the truth's columns: the run had a true attitude when the first
    /// epoch closed.
    truth_columns: Option<bool>,
    /// Epochs whose truth was not there when they closed (with the truth's columns).
    missed: Vec<i64>,
    rates: bool,
    epochs: usize,
}

impl Feed<'_> {
    fn push(&mut self, s: &Sample, truth: &BTreeMap<i64, UnitQuaternion<f64>>) {
        match s {
            Sample::Mag(t, m) => {
                if let Some(e) = self.aligner.push_mag(*t, *m) {
                    self.solve(&e, truth);
                }
            }
            Sample::Imu(t, f, w) => {
                self.rates = self.rates || sample_has_rate(s);
                self.aligner.push_imu(*t, *f, *w);
            }
            Sample::Fix(t, fix) => self.aligner.push_fix(*t, fix),
        }
        while let Some(e) = self.aligner.pop_epoch() {
            self.solve(&e, truth);
        }
    }

    fn solve(&mut self, e: &Epoch, truth: &BTreeMap<i64, UnitQuaternion<f64>>) {
        let (output, observations) = if self.filter {
            let (o, obs) = self.solver.solve_observed(e);
            (o, Some(obs))
        } else {
            (self.solver.solve(e), None)
        };
        self.epochs += 1;
        let truth_columns = *self.truth_columns.get_or_insert(!truth.is_empty());
        let truth = if truth_columns {
            let q = truth.get(&e.t_ns).copied();
            if q.is_none() {
                self.missed.push(e.t_ns);
            }
            q
        } else {
            None
        };
        self.batch.push(RowItem {
            output,
            observations,
            truth,
        });
        if self.batch.len() >= BATCH {
            self.flush();
        }
    }

    fn flush(&mut self) {
        if self.batch.is_empty() {
            return;
        }
        let items = std::mem::replace(&mut self.batch, Vec::with_capacity(BATCH));
        let batch = Batch {
            truth_columns: self.truth_columns.unwrap_or(false),
            items,
        };
        if let Some(tx) = &self.tx
            && tx.send(batch).is_err()
        {
            // The rows' thread is gone (it cannot stop early): what it has is kept.
            self.tx = None;
        }
    }
}

/// The stream (see the module documentation); `None`: take the collecting path.
fn try_stream(
    path: &Path,
    job: &AttitudeJob,
    csv: Option<&Path>,
) -> Result<Option<AttitudeSummary>, AttitudeJobError> {
    let calibrated = job.pipeline.calibration.is_some();
    let streamable = match job.estimator {
        Some(Estimator::Smoother) => false,
        Some(Estimator::Filter) => calibrated,
        Some(Estimator::Quest) | None => true,
    };
    if !streamable {
        return Ok(None);
    }
    let Ok(solver) = EpochSolver::new(&job.pipeline) else {
        return Ok(None);
    };
    let target = match csv {
        Some(p) => match CsvTarget::create(p) {
            Some(t) => Some(t),
            None => return Ok(None),
        },
        None => None,
    };
    let streamed = stream(
        path,
        job,
        &solver,
        target.as_ref().map(|t| (&t.file, &*t.path)),
    );
    match (streamed, target) {
        (Ok(Some(summary)), Some(t)) => t.commit().map(|()| Some(summary)),
        (other, None) => other,
        (other, Some(t)) => {
            t.discard();
            other
        }
    }
}

/// Reads, solves, filters and writes; `Ok(None)` when what was assumed before reading turned
/// out wrong.
fn stream(
    path: &Path,
    job: &AttitudeJob,
    solver: &EpochSolver,
    csv: Option<(&File, &Path)>,
) -> Result<Option<AttitudeSummary>, AttitudeJobError> {
    let filter = filter_wanted(job);
    let file = csv.map(|(f, _)| f);
    let metadata = run_metadata(path);
    let reconstructed = metadata
        .get("reconstructed_time")
        .is_some_and(|v| v == "true");
    let mut align = job.pipeline.align.clone();
    align.reconstructed_time |= reconstructed;
    std::thread::scope(|scope| {
        let (tx, rx) = sync_channel::<Batch>(BATCHES_AHEAD);
        // No smoother reads the stream's records (a smoothed job takes the collecting path).
        let made = filter.then(|| {
            FilteredAttitude::new(&job.pipeline, job.filter)
                .map(FilteredAttitude::without_smoother_records)
                .map_err(AttitudeJobError::from)
        });
        let rows = spawn_in(scope, "adsim-rows", move || rows_thread(rx, made, file));
        let mut feed = Feed {
            aligner: Aligner::new(align),
            solver,
            filter,
            tx: Some(tx),
            batch: Vec::with_capacity(BATCH),
            truth_columns: None,
            missed: Vec::new(),
            rates: false,
            epochs: 0,
        };
        let read = stream_run_seeing_truth(path, &mut |s, truth| feed.push(&s, truth));
        feed.flush();
        feed.tx = None;
        let rows = rows.join();
        let run = checked(path, read)?;
        let Some(rows) = rows else {
            // The rows' thread could not run its work (it always does): collect instead.
            return Ok(None);
        };
        let csv_path = csv.map(|(_, p)| p);
        finish(path, csv_path, job, solver, run, &feed, rows)
    })
}

/// The checks and the summary once the run is read ([`super::finish`]'s order).
fn finish(
    path: &Path,
    csv: Option<&Path>,
    job: &AttitudeJob,
    solver: &EpochSolver,
    run: RunSamples,
    feed: &Feed<'_>,
    rows: RowsResult,
) -> Result<Option<AttitudeSummary>, AttitudeJobError> {
    let align: AlignStats = feed.aligner.stats();
    let estimator = estimator_given_rates(path, feed.rates, job)?;
    if feed.filter != (estimator != Estimator::Quest) {
        return Ok(None);
    }
    let has_truth = !run.truth_attitude.is_empty();
    let truth_as_read = feed.truth_columns.is_none_or(|t| t == has_truth)
        && feed
            .missed
            .iter()
            .all(|t| !run.truth_attitude.contains_key(t));
    if !truth_as_read {
        return Ok(None);
    }
    if feed.epochs == 0 {
        return Err(super::no_epochs_error(path, job, align));
    }
    let (filter_counts, filter_sigmas) = match rows.filter {
        Some(f) => {
            let (counts, sigmas) = f?;
            (Some(counts), sigmas)
        }
        None => (None, None),
    };
    if let Some(source) = rows.write_error {
        return Err(AttitudeJobError::Write {
            path: csv.unwrap_or(path).to_path_buf(),
            source,
        });
    }
    let filtered_score =
        (feed.filter && !rows.filtered_score.is_empty()).then(|| rows.filtered_score.score());
    Ok(Some(AttitudeSummary {
        path: path.to_path_buf(),
        counts: run.counts,
        reconstructed_time: run.reconstructed_time(),
        estimator,
        align,
        rows: rows.rows,
        evaluation: rows.evaluation.evaluation(has_truth),
        filtered_score,
        filter_counts,
        filter_sigmas,
        limitations: solver.limitations(job.pipeline.calibration.as_ref()),
        truncated: run.truncated,
        streamed: true,
    }))
}
