//! `adsim.calibrate`, the `Calibration` class, and `cal.json` through `adsim_io::calfile`.
//!
//! A `Calibration` wraps one sensor's [`SensorCalibration`] exactly as the file holds it, so
//! load → save writes the same file. Its array properties are in nT (magnetometer) or m/s²
//! (accelerometer) whatever unit the file uses; `unit` says the file's own.

use std::path::PathBuf;

use adsim_core::calib::prior::{self, SensorPrior};
use adsim_core::calib::{
    self as core_calib, Magnitudes, Model, ModelChoice, Options, ReferenceSigma, RobustLoss, Sigmas,
};
use adsim_core::math::Vector3;
use adsim_io::calfile::{CalFile, CalFileError, Reference, SensorCalibration, Unit};
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::convert::{FloatArg, array_of, shape_error, to_numpy};
use crate::detach::Detach;
use crate::error::{BindError, BindResult, Exc};

pub(crate) fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<PyCalibration>()?;
    m.add_class::<PyCalibrationFile>()?;
    m.add_function(wrap_pyfunction!(calibrate, m)?)?;
    m.add_function(wrap_pyfunction!(load_calibration, m)?)?;
    m.add_function(wrap_pyfunction!(save_calibration, m)?)?;
    Ok(())
}

impl From<CalFileError> for BindError {
    fn from(e: CalFileError) -> Self {
        match e {
            // Bytes that are not UTF-8 text: not a cal.json at all (a binary file, a run).
            CalFileError::Io { path, source }
                if source.kind() == std::io::ErrorKind::InvalidData =>
            {
                BindError::adsim(
                    Exc::Calibration,
                    format!(
                        "{}: not a cal.json (calibration file): the file is not UTF-8 JSON text ({source})",
                        path.display()
                    ),
                )
            }
            CalFileError::Io { path, source } => BindError::Io { path, source },
            other => BindError::adsim(Exc::Calibration, other),
        }
    }
}

/// Which sensor a calibration is for.
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
enum Sensor {
    Mag,
    Accel,
}

impl Sensor {
    fn parse(name: &str) -> BindResult<Sensor> {
        match name {
            "mag" | "magnetometer" => Ok(Sensor::Mag),
            "accel" | "accelerometer" => Ok(Sensor::Accel),
            other => Err(BindError::value(format!(
                "sensor: expected \"mag\" or \"accel\", got {other:?}"
            ))),
        }
    }

    fn name(self) -> &'static str {
        match self {
            Sensor::Mag => "mag",
            Sensor::Accel => "accel",
        }
    }

    fn base_unit(self) -> Unit {
        match self {
            Sensor::Mag => Unit::NanoTesla,
            Sensor::Accel => Unit::MetrePerSecond2,
        }
    }
}

/// One sensor's calibration, h = T^-1 S^-1 (m - o), in the sensor frame (before the
/// sensor-to-body alignment). Model and parameters of docs/calibration.md s1.1.
///
/// The array properties are in nT (magnetometer) or m/s^2 (accelerometer), whatever unit the
/// calibration file uses (``unit``).
#[pyclass(name = "Calibration", module = "adsim", frozen)]
#[derive(Clone)]
pub(crate) struct PyCalibration {
    pub(crate) inner: SensorCalibration,
    sensor: Sensor,
}

impl PyCalibration {
    fn from_file_entry(inner: SensorCalibration, sensor: Sensor) -> Self {
        PyCalibration { inner, sensor }
    }

    pub(crate) fn sensor_name(&self) -> &'static str {
        self.sensor.name()
    }

    /// The file's unit in nT or m/s² (1 for nT and m/s²).
    fn to_base(&self) -> f64 {
        self.inner.unit().map_or(1.0, Unit::to_base)
    }
}

fn vec3<'py>(py: Python<'py>, v: [f64; 3]) -> PyResult<Bound<'py, PyAny>> {
    to_numpy(py, &[3], v.to_vec())
}

fn residual_dict<'py>(
    py: Python<'py>,
    r: &adsim_io::calfile::Residuals,
    k: f64,
) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("mean", r.mean * k)?;
    d.set_item("std", r.std * k)?;
    d.set_item("max_abs", r.max_abs * k)?;
    d.set_item("samples", r.samples)?;
    Ok(d)
}

#[pymethods]
impl PyCalibration {
    /// Which sensor.
    #[getter]
    fn sensor(&self) -> &'static str {
        self.sensor.name()
    }

    /// "full", "scale", "bias", "planar" or "horizontal".
    #[getter]
    fn model(&self) -> &str {
        &self.inner.model
    }

    /// The unit of the calibration file ("nT", "uT", "mG", "G", "m/s2", "g").
    #[getter]
    fn unit(&self) -> &str {
        &self.inner.unit
    }

    /// (3,) float64: bias o, nT or m/s^2.
    #[getter]
    fn bias<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        vec3(py, self.inner.bias.map(|b| b * self.to_base()))
    }

    /// (3,) float64: standard deviation of the bias, nT or m/s^2.
    #[getter]
    fn bias_std<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        vec3(py, self.inner.bias_std.map(|b| b * self.to_base()))
    }

    /// (3,) float64: scale factors (a, b, c).
    #[getter]
    fn scale<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        vec3(py, self.inner.scale)
    }

    /// (3,) float64: their standard deviations.
    #[getter]
    fn scale_std<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        vec3(py, self.inner.scale_std)
    }

    /// (3,) float64: non-orthogonality angles (rho, phi, lambda), rad.
    #[getter]
    fn misalignment<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        vec3(py, self.inner.misalignment_rad)
    }

    /// (3,) float64: their standard deviations, rad.
    #[getter]
    fn misalignment_std<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        vec3(py, self.inner.misalignment_std_rad)
    }

    /// Which parameters were estimated (the others were held at nominal values):
    /// {"bias": (3,), "scale": (3,), "misalignment": (3,)} bool arrays.
    #[getter]
    fn estimated<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let e = &self.inner.estimated;
        let d = PyDict::new(py);
        d.set_item("bias", array_of(py, &[3], e.bias.to_vec())?)?;
        d.set_item("scale", array_of(py, &[3], e.scale.to_vec())?)?;
        d.set_item("misalignment", array_of(py, &[3], e.misalignment.to_vec())?)?;
        Ok(d)
    }

    /// (9, 9) float64: joint covariance in the order bias xyz (nT or m/s^2), scale xyz,
    /// rho phi lambda (rad), including the consider terms of held parameters.
    #[getter]
    fn covariance<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let c = self.inner.covariance_nt_or_mps2();
        to_numpy(py, &[9, 9], c.iter().flatten().copied().collect())
    }

    /// Radial residual |m| - H of the raw data: mean, std, max_abs (nT or m/s^2), samples.
    #[getter]
    fn residual_before<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        residual_dict(py, &self.inner.residual_before, self.to_base())
    }

    /// Radial residual |h| - H after calibration.
    #[getter]
    fn residual_after<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        residual_dict(py, &self.inner.residual_after, self.to_base())
    }

    /// Mean reference magnitude sqrt(mean H^2), nT or m/s^2.
    #[getter]
    fn reference_magnitude(&self) -> f64 {
        self.inner.reference.magnitude * self.to_base()
    }

    /// Samples used.
    #[getter]
    fn samples(&self) -> usize {
        self.inner.samples
    }

    /// Samples beyond 3 robust sigma at the solution.
    #[getter]
    fn outliers(&self) -> usize {
        self.inner.outliers
    }

    /// Why parameters were held: "none", "not-in-model" or "not-supported".
    #[getter]
    fn held_because(&self) -> &str {
        &self.inner.held_because
    }

    /// Parameter combinations the data could not determine.
    #[getter]
    fn unobservable(&self) -> Vec<String> {
        self.inner.unobservable.clone()
    }

    /// Correct raw samples.
    ///
    /// Parameters
    /// ----------
    /// samples : array_like, shape (N, 3) or (3,)
    ///     Raw measurements in the sensor frame, nT or m/s^2.
    ///
    /// Returns
    /// -------
    /// ndarray, float64, same shape
    ///     h = T^-1 S^-1 (m - o).
    fn apply<'py>(
        &self,
        py: Python<'py>,
        samples: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let arg = FloatArg::extract(samples, "samples", "(N, 3) or (3,)")?;
        let (rows, single) = arg.as_vec3_rows(true)?;
        let params = self.inner.params_nt_or_mps2();
        let out = py.detached(|| {
            Ok(rows
                .iter()
                .flat_map(|m| {
                    let h = params.correct(&Vector3::from(*m));
                    [h.x, h.y, h.z]
                })
                .collect::<Vec<f64>>())
        })?;
        let shape: Vec<usize> = if single { vec![3] } else { vec![rows.len(), 3] };
        to_numpy(py, &shape, out)
    }

    /// This sensor's object of cal.json, as JSON text.
    fn to_json(&self) -> PyResult<String> {
        serde_json::to_string_pretty(&self.inner)
            .map_err(|e| BindError::value(format!("cannot serialise the calibration: {e}")).into())
    }

    fn __repr__(&self) -> String {
        let k = self.to_base();
        let unit = self.sensor.base_unit().name();
        format!(
            "Calibration(sensor={:?}, model={:?}, bias=[{:.4}, {:.4}, {:.4}] {unit}, scale=[{:.6}, {:.6}, {:.6}], samples={})",
            self.sensor_name(),
            self.inner.model,
            self.inner.bias[0] * k,
            self.inner.bias[1] * k,
            self.inner.bias[2] * k,
            self.inner.scale[0],
            self.inner.scale[1],
            self.inner.scale[2],
            self.inner.samples
        )
    }
}

/// A cal.json: a magnetometer and/or an accelerometer calibration (either may be None).
#[pyclass(name = "CalibrationFile", module = "adsim", frozen)]
#[derive(Clone)]
pub(crate) struct PyCalibrationFile {
    pub(crate) inner: CalFile,
}

#[pymethods]
impl PyCalibrationFile {
    #[new]
    #[pyo3(signature = (magnetometer = None, accelerometer = None))]
    fn new(
        magnetometer: Option<PyRef<'_, PyCalibration>>,
        accelerometer: Option<PyRef<'_, PyCalibration>>,
    ) -> PyResult<Self> {
        Ok(PyCalibrationFile {
            inner: cal_file(magnetometer.as_deref(), accelerometer.as_deref())?,
        })
    }

    /// Format version (1).
    #[getter]
    fn version(&self) -> u32 {
        self.inner.version
    }

    /// The magnetometer's calibration.
    #[getter]
    fn magnetometer(&self) -> Option<PyCalibration> {
        self.inner
            .magnetometer
            .clone()
            .map(|c| PyCalibration::from_file_entry(c, Sensor::Mag))
    }

    /// The accelerometer's calibration.
    #[getter]
    fn accelerometer(&self) -> Option<PyCalibration> {
        self.inner
            .accelerometer
            .clone()
            .map(|c| PyCalibration::from_file_entry(c, Sensor::Accel))
    }

    /// Write the file (pretty JSON; every number reads back to the same float64).
    fn save(&self, py: Python<'_>, path: PathBuf) -> PyResult<()> {
        let file = &self.inner;
        py.detached(|| file.save(&path).map_err(BindError::from))
    }

    /// The file's JSON text.
    fn to_json(&self) -> String {
        self.inner.to_json()
    }

    fn __repr__(&self) -> String {
        format!(
            "CalibrationFile(magnetometer={}, accelerometer={})",
            if self.inner.magnetometer.is_some() {
                "..."
            } else {
                "None"
            },
            if self.inner.accelerometer.is_some() {
                "..."
            } else {
                "None"
            }
        )
    }
}

fn cal_file(mag: Option<&PyCalibration>, accel: Option<&PyCalibration>) -> BindResult<CalFile> {
    let mut file = CalFile::new();
    if let Some(m) = mag {
        if m.sensor != Sensor::Mag {
            return Err(BindError::value(
                "magnetometer: this is an accelerometer calibration",
            ));
        }
        file.magnetometer = Some(m.inner.clone());
    }
    if let Some(a) = accel {
        if a.sensor != Sensor::Accel {
            return Err(BindError::value(
                "accelerometer: this is a magnetometer calibration",
            ));
        }
        file.accelerometer = Some(a.inner.clone());
    }
    Ok(file)
}

/// Read a cal.json (as written by ``adsim calibrate`` or :func:`save_calibration`).
///
/// Raises
/// ------
/// FileNotFoundError, PermissionError, OSError
///     The file cannot be read.
/// CalibrationError
///     Not a valid calibration file (the message names the file and the field).
#[pyfunction]
fn load_calibration(py: Python<'_>, path: PathBuf) -> PyResult<PyCalibrationFile> {
    let inner = py.detached(|| CalFile::load(&path).map_err(BindError::from))?;
    Ok(PyCalibrationFile { inner })
}

/// Write a cal.json with either or both sensors (the CLI and the logger read it).
///
/// Raises
/// ------
/// ValueError
///     Neither calibration given, or a calibration given for the other sensor.
/// OSError
///     The file cannot be written.
#[pyfunction]
#[pyo3(signature = (path, magnetometer = None, accelerometer = None))]
fn save_calibration(
    py: Python<'_>,
    path: PathBuf,
    magnetometer: Option<PyRef<'_, PyCalibration>>,
    accelerometer: Option<PyRef<'_, PyCalibration>>,
) -> PyResult<()> {
    if magnetometer.is_none() && accelerometer.is_none() {
        return Err(BindError::value(
            "save_calibration: give a magnetometer and/or an accelerometer calibration",
        )
        .into());
    }
    let file = cal_file(magnetometer.as_deref(), accelerometer.as_deref())?;
    py.detached(|| file.save(&path).map_err(BindError::from))
}

/// A scalar or per-sample (N,) float argument.
fn scalar_or_per_sample<'a>(arg: &'a FloatArg<'_>, n: usize) -> BindResult<Result<f64, &'a [f64]>> {
    let values = arg.as_slice()?;
    match arg.shape() {
        [] => Ok(Ok(values[0])),
        [m] if *m == n => Ok(Err(values)),
        other => Err(shape_error(arg.name(), &format!("() or ({n},)"), other)),
    }
}

/// Attitude-independent ellipsoid calibration (Foster & Elkaim; maximum likelihood).
///
/// Parameters
/// ----------
/// samples : array_like, shape (N, 3)
///     Raw measurements, sensor frame: nT (magnetometer) or m/s^2 (accelerometer, static
///     samples).
/// reference : float or array_like, shape (N,)
///     Reference magnitude H: |IGRF| (nT) or local gravity (m/s^2), one for all or one per
///     sample.
/// sigma : float or array_like, shape (N,), optional
///     Per-axis noise of the samples (same unit). Default: estimated from the residuals.
/// model : str
///     "auto" picks the largest model the data determine (full, scale, planar, horizontal, bias) and holds
///     the rest at nominal values, carrying their prior sigma into the covariance.
/// sensor : str
///     "mag" or "accel".
/// reference_sigma : float, optional
///     Shared uncertainty of the reference magnitude itself (e.g. 93 nT for IGRF versus the
///     local field), carried into the covariance.
/// inclination_deg : float, optional
///     Inclination of the reference below the horizontal (IGRF's for a magnetometer; -90 for an
///     accelerometer, the default there): needed by the planar model and to resolve the mirror
///     solution of yaw-only data.
/// robust : bool
///     Huber-weighted refinement (outliers down-weighted).
/// bias_prior_std, scale_prior_std, misalignment_prior_std : float, optional
///     Prior standard deviations of the parameters (bias in the data unit; scale factors;
///     angles in rad). Default: the sensor's datasheet class, as for ``adsim calibrate`` on a
///     run (HMR2300: 5000 nT, 0.01, 0.01 rad; IMU400 accelerometer: 0.05 g, 0.01, 0.01 rad).
///     Held parameters stay at their nominal values with this sigma, carried into the
///     covariance.
/// support_ratio : float, optional
///     A parameter counts as determined by the data when its Cramer-Rao sigma is at most
///     this fraction of its prior sigma (default 0.5); ``model="auto"`` uses it.
/// map_prior : bool
///     MAP estimate with the prior (default, as for runs): a result more than 5 prior sigma
///     from nominal is refused. False: bare maximum likelihood.
/// stability_blocks : int
///     Consecutive time blocks (samples in time order) that must agree before ``"auto"``
///     picks a model larger than bias (default 4, as for runs; 0 turns the check off).
///
/// Returns
/// -------
/// Calibration
///
/// Raises
/// ------
/// CalibrationError
///     Too few or degenerate samples, non-finite values, no convergence, or a fixed model the
///     data cannot determine.
/// ValueError
///     Wrong shapes, or an unknown model or sensor name.
/// TypeError
///     Non-real dtypes.
#[pyfunction]
#[pyo3(signature = (samples, reference, sigma = None, model = "auto", sensor = "mag", *, reference_sigma = None, inclination_deg = None, robust = true, bias_prior_std = None, scale_prior_std = None, misalignment_prior_std = None, support_ratio = None, map_prior = true, stability_blocks = 4))]
#[allow(clippy::too_many_arguments)]
fn calibrate(
    py: Python<'_>,
    samples: &Bound<'_, PyAny>,
    reference: &Bound<'_, PyAny>,
    sigma: Option<&Bound<'_, PyAny>>,
    model: &str,
    sensor: &str,
    reference_sigma: Option<f64>,
    inclination_deg: Option<f64>,
    robust: bool,
    bias_prior_std: Option<f64>,
    scale_prior_std: Option<f64>,
    misalignment_prior_std: Option<f64>,
    support_ratio: Option<f64>,
    map_prior: bool,
    stability_blocks: usize,
) -> PyResult<PyCalibration> {
    for (name, value) in [
        ("bias_prior_std", bias_prior_std),
        ("scale_prior_std", scale_prior_std),
        ("misalignment_prior_std", misalignment_prior_std),
        ("support_ratio", support_ratio),
    ] {
        if let Some(v) = value
            && !(v.is_finite() && v > 0.0)
        {
            return Err(
                BindError::value(format!("{name}: must be finite and > 0, got {v}")).into(),
            );
        }
    }
    let sensor = Sensor::parse(sensor)?;
    let model = match model {
        "auto" => ModelChoice::Auto,
        name => ModelChoice::Fixed(Model::from_name(name).ok_or_else(|| {
            BindError::value(format!(
                "model: expected \"auto\", \"full\", \"scale\", \"bias\" or \"planar\", got {name:?}"
            ))
        })?),
    };
    let samples = FloatArg::extract(samples, "samples", "(N, 3)")?;
    let (rows, _) = samples.as_vec3_rows(false)?;
    let n = rows.len();
    let reference = FloatArg::extract(reference, "reference", "() or (N,)")?;
    let reference = scalar_or_per_sample(&reference, n)?;
    let sigma = sigma
        .map(|s| FloatArg::extract(s, "sigma", "() or (N,)"))
        .transpose()?;
    let sigma = sigma
        .as_ref()
        .map(|s| scalar_or_per_sample(s, n))
        .transpose()?;
    if let Some(s) = reference_sigma
        && !(s.is_finite() && s >= 0.0)
    {
        return Err(
            BindError::value(format!("reference_sigma: must be finite and >= 0, got {s}")).into(),
        );
    }
    let inclination_rad = match (inclination_deg, sensor) {
        (Some(d), _) => Some(d.to_radians()),
        // the specific force of a level accelerometer at rest points straight up
        (None, Sensor::Accel) => Some(-std::f64::consts::FRAC_PI_2),
        (None, Sensor::Mag) => None,
    };
    // The same solver options as `adsim calibrate` on a run: the sensor's datasheet prior
    // (MAP), the geometry test and the time blocks, with the keywords' overrides.
    let class = match sensor {
        Sensor::Mag => prior::HMR2300,
        Sensor::Accel => prior::IMU400_ACCEL,
    };
    let class = SensorPrior {
        bias_std: bias_prior_std.unwrap_or(class.bias_std),
        scale_std: scale_prior_std.unwrap_or(class.scale_std),
        misalignment_std_rad: misalignment_prior_std.unwrap_or(class.misalignment_std_rad),
        ..class
    };
    let defaults = class.options(model);
    let options = Options {
        map_prior,
        stability_blocks,
        support_ratio: support_ratio.unwrap_or(defaults.support_ratio),
        reference_sigma: match reference_sigma {
            Some(s) if s > 0.0 => ReferenceSigma::Absolute(s),
            _ => ReferenceSigma::None,
        },
        robust: if robust {
            RobustLoss::HUBER
        } else {
            RobustLoss::None
        },
        inclination_rad,
        ..defaults
    };
    let inner = py.detached(|| {
        let input = core_calib::Input {
            samples: rows,
            reference: match reference {
                Ok(h) => Magnitudes::Constant(h),
                Err(h) => Magnitudes::PerSample(h),
            },
            sigma: match sigma {
                None => Sigmas::Unknown,
                Some(Ok(s)) => Sigmas::Constant(s),
                Some(Err(s)) => Sigmas::PerSample(s),
            },
        };
        let mut scratch = vec![0.0; core_calib::scratch_len(n)];
        let cal = core_calib::calibrate(&input, &options, &mut scratch)
            .map_err(|e| BindError::adsim(Exc::Calibration, e))?;
        let reference = Reference {
            magnitude: cal.reference_mean,
            source: if reference.is_ok() {
                "constant"
            } else {
                "per-sample"
            }
            .to_string(),
            sigma: reference_sigma.unwrap_or(0.0),
            sigma_kind: if matches!(options.reference_sigma, ReferenceSigma::None) {
                "none"
            } else {
                "absolute"
            }
            .to_string(),
            inclination_deg: inclination_rad.map(f64::to_degrees),
        };
        Ok(SensorCalibration::from_calibration(
            &cal,
            sensor.base_unit(),
            reference,
        ))
    })?;
    Ok(PyCalibration::from_file_entry(inner, sensor))
}
