//! The attitude of a run through `adsim_io`'s aligner and pipeline, as `adsim attitude` computes
//! it, and the calibration data `adsim calibrate` takes from a run.

use std::path::PathBuf;

use adsim_core::geomag::Geodetic;
use adsim_io::calfile::CalFile;
use adsim_io::engine::attitude::{
    AttitudeJob, AttitudeJobError, Estimator, RunAttitude, attitude_of_run,
};
use adsim_io::engine::filtered::FilteredEpoch;
use adsim_io::offline::{
    RunCalError, RunCalOptions, RunSamples, StaticDetector, accelerometer_data, calibrate_run_file,
    load_run, magnetometer_data,
};
use adsim_io::pipeline::{AttitudeEstimate, AttitudeOutput, PipelineConfig, ReferenceSigma};

use pyo3::prelude::*;
use pyo3::types::PyDict;

use super::run::{Cols, PyChannel, PyRun};
use crate::calib::{PyCalibration, PyCalibrationFile};
use crate::convert::to_numpy;
use crate::detach::Detach;
use crate::error::{BindError, BindResult, Exc};

pub(crate) fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<PyRunAttitude>()?;
    m.add_function(wrap_pyfunction!(attitude, m)?)?;
    m.add_function(wrap_pyfunction!(calibration_data, m)?)?;
    m.add_function(wrap_pyfunction!(calibrate_run, m)?)?;
    Ok(())
}

/// The run argument: a `Run` or a path.
pub(super) fn run_path(run: &Bound<'_, PyAny>) -> PyResult<PathBuf> {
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
    reference_sigma_ned_nt: Option<[f64; 3]>,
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
        // One σ given is isotropic (as `--reference-sigma-nt`); the per-axis σ otherwise.
        match (self.reference_sigma_nt, self.reference_sigma_ned_nt) {
            (Some(_), Some(_)) => {
                return Err(BindError::value(
                    "give reference_sigma_nt (one sigma on every axis) or reference_sigma_ned_nt (north, east, down), not both",
                ));
            }
            (Some(s), None) => c.reference_sigma = ReferenceSigma::isotropic(s),
            (None, Some(ned)) => {
                if let Some(v) = ned.iter().find(|v| !(v.is_finite() && **v >= 0.0)) {
                    return Err(BindError::value(format!(
                        "reference_sigma_ned_nt: each sigma must be finite and >= 0, got {v}"
                    )));
                }
                c.reference_sigma = ReferenceSigma::per_axis(ned);
            }
            (None, None) => {}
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

/// One solution's columns (without the GIL) and why each epoch's solution failed.
fn solution_cols(
    outputs: &[AttitudeOutput],
    pick: impl Fn(&AttitudeOutput) -> Option<Result<&AttitudeEstimate, String>>,
) -> (Cols, Vec<Option<String>>) {
    let n = outputs.len();
    let mut c = Cols::default();
    c.i("log_time_ns");
    c.f("q", &[4]);
    c.f("euler_deg", &[3]);
    c.f("euler_std_deg", &[3]);
    c.f("covariance", &[3, 3]);
    c.f("loss", &[]);
    c.b("valid");
    c.reserve(n);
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
    (c, errors)
}

/// The attitude of every aligned epoch of a run (see :func:`attitude`).
#[pyclass(name = "RunAttitude", module = "adsim", frozen)]
pub(crate) struct PyRunAttitude {
    /// The aligned inputs: log_time_ns (the epoch = the IMU sample's receive time); mag_nt,
    /// accel_mps2, rate_rps (N, 3), sensor frame, uncalibrated; mag_reference_ned_nt (N, 3)
    /// (IGRF-14); gravity_mps2; lat_deg, lon_deg, height_m of the reference; flags
    /// no_usable_fix, site_reference, stale_fix, reconstructed_time.
    #[pyo3(get)]
    epochs: Py<PyChannel>,
    /// QUEST on the raw vectors: log_time_ns; q (N, 4); euler_deg, euler_std_deg (N, 3)
    /// roll, pitch, heading; covariance (N, 3, 3) rad^2; loss; valid (rows are NaN where
    /// QUEST failed).
    #[pyo3(get)]
    uncalibrated: Py<PyChannel>,
    /// QUEST on the calibrated vectors, as :attr:`uncalibrated` (None without a
    /// calibration).
    #[pyo3(get)]
    calibrated: Option<Py<PyChannel>>,
    /// Why each epoch's uncalibrated solution failed (None where it did not).
    #[pyo3(get)]
    uncalibrated_errors: Vec<Option<String>>,
    /// Why each epoch's calibrated solution failed.
    #[pyo3(get)]
    calibrated_errors: Vec<Option<String>>,
    /// The aligner's counters: epochs, epochs_without_usable_fix, dropped samples by cause,
    /// fixes, usable_fixes, ...
    #[pyo3(get)]
    align_stats: Py<PyDict>,
    /// How the run file ended if it was cut.
    #[pyo3(get)]
    truncated: Option<String>,
    /// The estimator used: "quest", "filter" or "smoother".
    #[pyo3(get)]
    estimator: String,
    /// The gyro-aided filter's (or smoother's) attitude of every epoch, None for the quest
    /// estimator: log_time_ns; q (N, 4); euler_deg, euler_std_deg (N, 3); covariance
    /// (N, 3, 3) rad^2; gyro_bias_rps (N, 3); rejected_accel, rejected_mag (N,) bool (the
    /// epoch's update was gated out); valid (rows are NaN before the filter has initialised).
    #[pyo3(get)]
    filtered: Option<Py<PyChannel>>,
    /// What the filter was given, body frame: t_s (seconds since the first epoch);
    /// gyro_rps, accel_mps2 (scaled to the filter's gravity, the vehicle's acceleration from
    /// the GPS velocity removed), mag_nt (calibrated) (N, 3); accel_reference_sigma_mps2 (N,)
    /// the sigma of that acceleration (0 where none was removed). With :attr:`filter_setup`,
    /// :func:`track` on these (``accel_reference_sigma=``) gives :attr:`filtered` again.
    #[pyo3(get)]
    filter_inputs: Option<Py<PyChannel>>,
    /// The filter's set-up as :func:`track` keywords: mag_reference (NED, nT), mag_sigma,
    /// accel_sigma (rad, from the calibrated sensors' sigma including the calibration
    /// covariance), gyro_noise, gyro_bias_instability, mag_delay_sigma, mag_timing_jitter
    /// (seconds); None for the quest estimator.
    #[pyo3(get)]
    filter_setup: Option<Py<PyDict>>,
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

/// The attitude of a run, epoch by epoch: the same epochs and numbers as
/// ``adsim attitude`` (the same library job, aligner and pipeline, in Rust).
///
/// Parameters
/// ----------
/// run : Run or path
///     The run file.
/// calibration : CalibrationFile, Calibration, path to a cal.json, or None
///     With one, the calibrated solution is computed too.
/// site : (lat_deg, lon_deg, height_m), optional
///     Reference position while the run has no usable GPS fix.
/// pdop_limit, mag_weight, accel_weight, mag_noise_nt, accel_noise_mps2,
/// accel_dynamic_mps2, reference_sigma_nt : float, optional
///     As the CLI options of the same names; None keeps the CLI's default (PDOP 5, weights
///     0.625 / 0.375, 7 nT, 0.0098 m/s^2, 0.05 m/s^2). ``reference_sigma_nt`` is one sigma
///     on every axis; None: the per-axis one of ``reference_sigma_ned_nt``.
/// reference_sigma_ned_nt : (north, east, down), optional
///     Local field minus IGRF per NED axis, nT, as ``--reference-sigma-ned-nt``; None: 87, 73,
///     114 (IGRF against ground observatories). Not with ``reference_sigma_nt``.
/// estimator : {"quest", "filter", "smoother"}, optional
///     As ``adsim attitude --estimator``: "filter" or "smoother" add the gyro-aided attitude
///     (:attr:`RunAttitude.filtered`) and need a calibration. Default: "filter" when a
///     calibration is given and the run has angular rates, else "quest".
///
/// Raises
/// ------
/// FileNotFoundError, OSError
///     The file cannot be opened.
/// RunFileError
///     No magnetometer or IMU samples in the run, samples that do not decode, a file unreadable
///     well before its end, or no epoch aligned (no usable fix and no ``site``).
/// ValueError
///     Invalid options or calibration; a gyro-aided estimator without a calibration or on a run
///     without angular rates.
#[pyfunction]
#[pyo3(signature = (run, calibration = None, *, site = None, pdop_limit = None, mag_weight = None, accel_weight = None, mag_noise_nt = None, accel_noise_mps2 = None, accel_dynamic_mps2 = None, reference_sigma_nt = None, estimator = None, reference_sigma_ned_nt = None))]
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
    estimator: Option<&str>,
    reference_sigma_ned_nt: Option<[f64; 3]>,
) -> PyResult<PyRunAttitude> {
    let path = run_path(run)?;
    let estimator = match estimator {
        None => None,
        Some(name) => Some(Estimator::from_name(name).ok_or_else(|| {
            BindError::value(format!(
                "estimator: expected \"quest\", \"filter\" or \"smoother\", got {name:?}"
            ))
        })?),
    };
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
        reference_sigma_ned_nt,
    };
    let job = AttitudeJob {
        pipeline: process.config(cal)?,
        estimator,
        // Python returns no scores against a simulated run's truth: it is not read.
        unscored: true,
        ..AttitudeJob::default()
    };
    // The job and the columns without the GIL (the job's result is dropped there too);
    // with it, only the arrays are made, from the columns' vectors (no copy).
    let c = py.detached(|| {
        attitude_of_run(&path, &job)
            .map(|r| columns(&r, has_cal))
            .map_err(job_error)
    })?;
    let channel = |topic: &str, cols: Cols| -> PyResult<Py<PyChannel>> {
        Py::new(py, PyChannel::from_cols(py, topic, c.n, cols)?)
    };
    let epochs = channel("epochs", c.epochs)?;
    let uncalibrated = channel("uncalibrated", c.uncalibrated)?;
    let calibrated = c
        .calibrated
        .map(|cols| channel("calibrated", cols))
        .transpose()?;
    let (filtered, filter_inputs) = match c.filtered {
        Some((f, inputs, n)) => (
            Some(Py::new(py, PyChannel::from_cols(py, "filtered", n, f)?)?),
            Some(Py::new(
                py,
                PyChannel::from_cols(py, "filter_inputs", n, inputs)?,
            )?),
        ),
        None => (None, None),
    };
    let align_stats = PyDict::new(py);
    for (k, v) in c.align_stats {
        align_stats.set_item(k, v)?;
    }
    let filter_setup = match c.filter_setup {
        Some(setup) => {
            let d = PyDict::new(py);
            d.set_item("mag_reference", to_numpy(py, &[3], setup.mag_reference)?)?;
            d.set_item("mag_sigma", setup.mag_sigma)?;
            d.set_item("accel_sigma", setup.accel_sigma)?;
            d.set_item("gyro_noise", setup.gyro_noise)?;
            d.set_item("gyro_bias_instability", setup.gyro_bias_instability)?;
            d.set_item("mag_delay_sigma", setup.mag_delay_sigma)?;
            d.set_item("mag_timing_jitter", setup.mag_timing_jitter)?;
            if let Some([accel, mag, reference]) = setup.constant_covariances {
                d.set_item("accel_constant_cov", to_numpy(py, &[12, 12], accel)?)?;
                d.set_item("mag_constant_cov", to_numpy(py, &[12, 12], mag)?)?;
                d.set_item("mag_reference_cov", to_numpy(py, &[3, 3], reference)?)?;
            }
            Some(d.unbind())
        }
        None => None,
    };
    Ok(PyRunAttitude {
        epochs,
        uncalibrated,
        calibrated,
        uncalibrated_errors: c.uncalibrated_errors,
        calibrated_errors: c.calibrated_errors,
        align_stats: align_stats.unbind(),
        truncated: c.truncated,
        estimator: c.estimator,
        filtered,
        filter_inputs,
        filter_setup,
    })
}

/// Everything :class:`RunAttitude` holds, as Rust columns and values (made without the GIL).
struct AttitudeColumns {
    n: usize,
    epochs: Cols,
    uncalibrated: Cols,
    uncalibrated_errors: Vec<Option<String>>,
    calibrated: Option<Cols>,
    calibrated_errors: Vec<Option<String>>,
    /// The filtered attitude's and the filter inputs' columns, and their length.
    filtered: Option<(Cols, Cols, usize)>,
    filter_setup: Option<FilterSetup>,
    align_stats: Vec<(&'static str, u64)>,
    truncated: Option<String>,
    estimator: String,
}

/// :attr:`RunAttitude.filter_setup`'s values.
struct FilterSetup {
    mag_reference: Vec<f64>,
    mag_sigma: f64,
    accel_sigma: f64,
    gyro_noise: f64,
    gyro_bias_instability: f64,
    /// The magnetometer's delay σ and timing jitter (s).
    mag_delay_sigma: f64,
    mag_timing_jitter: f64,
    /// accel_constant_cov (12, 12), mag_constant_cov (12, 12), mag_reference_cov (3, 3), row
    /// by row.
    constant_covariances: Option<[Vec<f64>; 3]>,
}

fn columns(result: &RunAttitude, has_cal: bool) -> AttitudeColumns {
    let outputs = &result.outputs;
    let stats = &result.align;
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
    e.reserve(n);
    for o in outputs {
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
    let (uncalibrated, uncalibrated_errors) = solution_cols(outputs, |o| {
        Some(o.uncalibrated.as_ref().map_err(|e| e.to_string()))
    });
    let (calibrated, calibrated_errors) = if has_cal {
        let (cols, errs) = solution_cols(outputs, |o| {
            o.calibrated
                .as_ref()
                .map(|r| r.as_ref().map_err(|e| e.to_string()))
        });
        (Some(cols), errs)
    } else {
        (None, Vec::new())
    };
    let align_stats = vec![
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
    ];
    let filtered = result.filtered.as_ref().map(|f| {
        let (a, b) = filtered_cols(f);
        (a, b, f.len())
    });
    let filter_setup = result
        .filter_setup
        .as_ref()
        .map(|(config, reference)| FilterSetup {
            mag_reference: reference.to_vec(),
            mag_sigma: config.mag_sigma_rad,
            accel_sigma: config.accel_sigma_rad,
            gyro_noise: config.angle_random_walk_rad_per_sqrt_s,
            gyro_bias_instability: config.bias_instability_rps,
            mag_delay_sigma: config.mag_delay_sigma_s,
            mag_timing_jitter: config.mag_timing_jitter_s,
            constant_covariances: result.filter_sigmas.as_ref().map(|s| {
                let c = &s.constant;
                let rows = |m: &[f64]| m.to_vec();
                let t12 = |m: adsim_core::filter::Matrix12| rows(m.transpose().as_slice());
                [
                    t12(c.accel),
                    t12(c.mag),
                    rows(c.mag_reference.transpose().as_slice()),
                ]
            }),
        });
    AttitudeColumns {
        n,
        epochs: e,
        uncalibrated,
        uncalibrated_errors,
        calibrated,
        calibrated_errors,
        filtered,
        filter_setup,
        align_stats,
        truncated: result.truncated.clone(),
        estimator: result.estimator.name().to_owned(),
    }
}

/// The library job's errors as Python exceptions.
fn job_error(e: AttitudeJobError) -> BindError {
    match e {
        AttitudeJobError::Read { source, .. } => BindError::from(source),
        e @ (AttitudeJobError::BadMessages { .. }
        | AttitudeJobError::Unreadable { .. }
        | AttitudeJobError::NoSamples { .. }
        | AttitudeJobError::NoReference { .. }
        | AttitudeJobError::NoEpochs { .. }) => BindError::adsim(Exc::RunFile, e),
        e => BindError::value(e.to_string()),
    }
}

/// The filtered attitude's and the filter's inputs' columns.
fn filtered_cols(f: &[FilteredEpoch]) -> (Cols, Cols) {
    let mut c = Cols::default();
    c.i("log_time_ns");
    c.f("q", &[4]);
    c.f("euler_deg", &[3]);
    c.f("euler_std_deg", &[3]);
    c.f("covariance", &[3, 3]);
    c.f("gyro_bias_rps", &[3]);
    c.b("rejected_accel");
    c.b("rejected_mag");
    c.b("valid");
    let mut inp = Cols::default();
    inp.f("t_s", &[]);
    inp.f("gyro_rps", &[3]);
    inp.f("accel_mps2", &[3]);
    inp.f("mag_nt", &[3]);
    inp.f("accel_reference_sigma_mps2", &[]);
    c.reserve(f.len());
    inp.reserve(f.len());
    for e in f {
        c.i64s[0].1.push(e.t_ns);
        match &e.estimate {
            Some(est) => {
                c.f64s[0].2.extend(est.quaternion_wxyz());
                c.f64s[1].2.extend(est.euler_deg());
                c.f64s[2].2.extend(est.euler_std_rad.map(f64::to_degrees));
                c.f64s[3]
                    .2
                    .extend((0..9).map(|k| est.covariance_rad2[(k / 3, k % 3)]));
                c.f64s[4].2.extend(e.gyro_bias_rps);
            }
            None => {
                for (col, width) in c.f64s.iter_mut().zip([4, 3, 3, 9, 3]) {
                    col.2.extend(std::iter::repeat_n(f64::NAN, width));
                }
            }
        }
        c.bools[0].1.push(e.rejected_accel);
        c.bools[1].1.push(e.rejected_mag);
        c.bools[2].1.push(e.estimate.is_some());
        inp.f64s[0].2.push(e.input.t_s);
        inp.f64s[1].2.extend(e.input.gyro_rps);
        inp.f64s[2].2.extend(e.input.accel_mps2);
        inp.f64s[3].2.extend(e.input.mag_nt);
        inp.f64s[4].2.push(e.input.accel_reference_sigma_mps2);
    }
    (c, inp)
}

/// The calibration data ``adsim calibrate`` takes from a run.
///
/// Returns
/// -------
/// samples : ndarray, float64, shape (N, 3)
///     Magnetometer samples (nT), or accelerometer samples on static intervals (m/s^2).
/// reference : ndarray, float64, shape (N,)
///     |IGRF-14| at the latest usable fix (nT), or WGS-84 normal gravity (m/s^2).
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

/// Calibrates both sensors of a run exactly as ``adsim calibrate RUN.mcap`` does.
///
/// Magnetometer against |IGRF-14| per sample along the path (the planar model rejected when the
/// accelerometer shows tilt), accelerometer against WGS-84 gravity on static intervals (full ->
/// scale -> bias), or on level-only data its bias along gravity from the magnitude and the
/// horizontal bias from the magnetometer-accelerometer dot product.
///
/// Parameters
/// ----------
/// site : (lat_deg, lon_deg, height_m), optional
///     Reference position while the run has no usable GPS fix.
/// pdop_limit : float, optional
///     Fixes with PDOP at or above this are not used.
/// mag_noise_nt, accel_noise_mps2 : float, optional
///     Sensor noise per axis (nT, m/s^2).
/// reference_sigma_nt : float, optional
///     Local field minus IGRF (nT), one sigma on every axis; None: the per-axis one.
/// reference_sigma_ned_nt : (north, east, down), optional
///     Local field minus IGRF per NED axis (nT); None: 87, 73, 114. The magnitude the
///     magnetometer is calibrated against takes its projection on the field's direction.
///     Not with ``reference_sigma_nt``.
///
/// Returns
/// -------
/// calibration : CalibrationFile
///     What ``adsim calibrate RUN.mcap -o cal.json`` writes.
/// notes : list of str
///     How each sensor was obtained where not by the ellipsoid solver alone, prefixed by the
///     sensor ("magnetometer: planar model rejected: ...", "accelerometer: level-only data ...",
///     "accelerometer: not calibrated: ...").
///
/// Raises
/// ------
/// RunFileError
///     Not a readable run.
/// CalibrationError
///     No reference field (no usable fix and no site), or neither sensor could be calibrated.
#[pyfunction]
#[pyo3(signature = (run, *, site = None, pdop_limit = None, mag_noise_nt = None, accel_noise_mps2 = None, reference_sigma_nt = None, reference_sigma_ned_nt = None))]
#[allow(clippy::too_many_arguments)]
fn calibrate_run(
    py: Python<'_>,
    run: &Bound<'_, PyAny>,
    site: Option<[f64; 3]>,
    pdop_limit: Option<f64>,
    mag_noise_nt: Option<f64>,
    accel_noise_mps2: Option<f64>,
    reference_sigma_nt: Option<f64>,
    reference_sigma_ned_nt: Option<[f64; 3]>,
) -> PyResult<(PyCalibrationFile, Vec<String>)> {
    let path = run_path(run)?;
    for (name, v) in [
        ("mag_noise_nt", mag_noise_nt),
        ("accel_noise_mps2", accel_noise_mps2),
    ] {
        if let Some(v) = v
            && !(v.is_finite() && v > 0.0)
        {
            return Err(
                BindError::value(format!("{name}: must be finite and > 0, got {v}")).into(),
            );
        }
    }
    if let Some(v) = reference_sigma_nt
        && !(v.is_finite() && v >= 0.0)
    {
        return Err(BindError::value(format!(
            "reference_sigma_nt: must be finite and >= 0, got {v}"
        ))
        .into());
    }
    let config = Process {
        site,
        pdop_limit,
        mag_noise_nt,
        accel_noise_mps2,
        reference_sigma_nt,
        reference_sigma_ned_nt,
        ..Process::default()
    }
    .config(None)?;
    let options = RunCalOptions {
        align: config.align,
        mag_noise_nt: config.noise.mag_nt,
        accel_noise_mps2: config.noise.accel_mps2,
        ..RunCalOptions::default()
    }
    .with_mag_reference_sigma(&config.reference_sigma);
    let r = py.detached(|| {
        calibrate_run_file(&path, &options).map_err(|e| match e {
            RunCalError::Read { source, .. } => BindError::from(source),
            other => BindError::adsim(Exc::Calibration, format!("{}: {other}", path.display())),
        })
    })?;
    let mut notes = r.notes();
    for (name, s) in [("magnetometer", &r.mag), ("accelerometer", &r.accel)] {
        if let Err(e) = s {
            notes.push(format!("{name}: not calibrated: {e}"));
        }
    }
    // The self-check (also in the file's `self_check`): say when the data show no improvement.
    for p in &r.self_check.problems {
        notes.push(format!("self-check: {p}"));
    }
    Ok((PyCalibrationFile { inner: r.file }, notes))
}
