//! `adsim.track`: the gyro-aided filter (or smoother) of `adsim_core::filter` over recorded
//! arrays.
//!
//! Accelerometer convention (the one place it is handled): `accel` is the specific force, which
//! reads +g upwards at rest, i.e. `(0, 0, −g)` in NED: the same quantity and sign as adsim's own
//! devices after their decoder's `accel_sign` (DESIGN.md), so it goes to the filter unchanged.

use adsim_core::filter::{
    ConstantErrors, FilterConfig, FilterError, Matrix6, Matrix12, Mekf, Row, StepRecord,
    second_pass, smooth,
};
use adsim_core::math::Matrix3;
use adsim_core::math::{UnitQuaternion, Vector3, quat_to_wxyz};
use pyo3::prelude::*;

use crate::convert::{FloatArg, shape_error, to_numpy};
use crate::detach::Detach;
use crate::error::{BindError, BindResult};

pub(crate) fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<PyTrack>()?;
    m.add_function(wrap_pyfunction!(track, m)?)?;
    Ok(())
}

/// The gyro-aided attitude of every input row (see :func:`track`).
///
/// Rows before the filter has initialised (it waits for an accelerometer and a magnetometer
/// sample) and rows after a gap until it re-initialises are NaN.
#[pyclass(name = "Track", module = "adsim", frozen)]
pub(crate) struct PyTrack {
    /// (N, 4) float64: w, x, y, z of ``ned_from_body``, w >= 0.
    #[pyo3(get)]
    q: Py<PyAny>,
    /// (N, 3, 3) float64: covariance of the body-frame attitude error angle, rad^2.
    #[pyo3(get)]
    covariance: Py<PyAny>,
    /// (N, 3) float64: estimated gyro bias, rad/s (the gyro reads rate + bias).
    #[pyo3(get)]
    gyro_bias: Py<PyAny>,
    /// (N,) bool: the row's accelerometer sample was gated out.
    #[pyo3(get)]
    rejected_accel: Py<PyAny>,
    /// (N,) bool: the row's magnetometer sample was gated out or judged disturbed.
    #[pyo3(get)]
    rejected_mag: Py<PyAny>,
}

#[pymethods]
impl PyTrack {
    fn __repr__(&self, py: Python<'_>) -> PyResult<String> {
        let shape = self.q.bind(py).getattr("shape")?.repr()?.to_string();
        Ok(format!("Track(q.shape={shape})"))
    }
}

fn vec3(v: &[f64; 3]) -> Option<Vector3<f64>> {
    if v.iter().all(|x| x.is_finite()) {
        Some(Vector3::new(v[0], v[1], v[2]))
    } else {
        None
    }
}

struct Inputs<'a> {
    t: &'a [f64],
    gyro: &'a [[f64; 3]],
    accel: &'a [[f64; 3]],
    mag: &'a [[f64; 3]],
    /// Per row: σ of the vehicle's acceleration removed from `accel` (m/s²), if given.
    accel_reference_sigma: Option<&'a [f64]>,
}

struct TrackOut {
    q: Vec<f64>,
    covariance: Vec<f64>,
    gyro_bias: Vec<f64>,
    rejected_accel: Vec<bool>,
    rejected_mag: Vec<bool>,
}

fn run(
    inputs: &Inputs<'_>,
    config: FilterConfig,
    mag_reference: Option<Vector3<f64>>,
    constant: ConstantErrors,
    smoother: bool,
) -> BindResult<TrackOut> {
    let mut mekf = Mekf::new(config, mag_reference)
        .map_err(|e| BindError::value(format!("mag_reference: {e}")))?
        .with_constant_errors(constant)
        .map_err(|e| BindError::value(format!("{e} (not a covariance)")))?;
    let n = inputs.t.len();
    let mut out = TrackOut {
        q: Vec::with_capacity(4 * n),
        covariance: Vec::with_capacity(9 * n),
        gyro_bias: Vec::with_capacity(3 * n),
        rejected_accel: Vec::with_capacity(n),
        rejected_mag: Vec::with_capacity(n),
    };
    let row = |i: usize| {
        (
            inputs.t[i],
            vec3(&inputs.gyro[i]),
            vec3(&inputs.accel[i]),
            vec3(&inputs.mag[i]),
        )
    };
    let sigma = |i: usize| inputs.accel_reference_sigma.map_or(0.0, |s| s[i]);
    let err = |i: usize, e: FilterError| BindError::value(format!("row {i}: {e}"));
    if !smoother {
        // the filter alone: no smoother records (about 1 kB a row), the estimate straight out
        for i in 0..n {
            let (t, g, f, m) = row(i);
            mekf.set_accel_reference_sigma(sigma(i));
            let flags = mekf.advance(t, g, f, m).map_err(|e| err(i, e))?;
            match mekf.state() {
                Some(s) => out.push(&s.ned_from_body, &s.covariance, &s.gyro_bias_rps),
                None => out.push_missing(),
            }
            out.rejected_accel.push(flags.rejected_accel);
            out.rejected_mag.push(flags.rejected_mag);
        }
        return Ok(out);
    }
    let mut records: Vec<StepRecord> = Vec::with_capacity(n);
    for i in 0..n {
        let (t, g, f, m) = row(i);
        mekf.set_accel_reference_sigma(sigma(i));
        records.push(mekf.step(t, g, f, m).map_err(|e| err(i, e))?);
    }
    smooth(&mut records);
    // the second pass: the magnetometer's delay removed, gravity low-passed both ways
    let mut gravity = vec![None; n];
    let rows = |i: usize| {
        let (t_s, gyro_rps, specific_force_mps2, mag) = row(i);
        Row {
            t_s,
            gyro_rps,
            specific_force_mps2,
            mag,
            accel_reference_sigma_mps2: sigma(i),
        }
    };
    second_pass(
        config,
        mag_reference,
        *mekf.constant_errors(),
        rows,
        &mut records,
        &mut gravity,
    )
    .map_err(|e| BindError::value(format!("smoother's second pass: {e}")))?;
    for r in &records {
        if r.initialised {
            out.push(&r.ned_from_body, &r.covariance, &r.gyro_bias_rps);
        } else {
            out.push_missing();
        }
        out.rejected_accel.push(r.rejected_accel);
        out.rejected_mag.push(r.rejected_mag);
    }
    Ok(out)
}

impl TrackOut {
    fn push(&mut self, q: &UnitQuaternion<f64>, p: &Matrix6, bias: &Vector3<f64>) {
        self.q.extend(quat_to_wxyz(q));
        for i in 0..3 {
            for j in 0..3 {
                self.covariance.push(p[(i, j)]);
            }
        }
        self.gyro_bias.extend(bias.iter());
    }

    fn push_missing(&mut self) {
        self.q.extend([f64::NAN; 4]);
        self.covariance.extend([f64::NAN; 9]);
        self.gyro_bias.extend([f64::NAN; 3]);
    }
}

/// An optional (N, N) float array, row by row.
fn square<const N: usize>(
    a: Option<&Bound<'_, PyAny>>,
    name: &'static str,
) -> BindResult<Option<Vec<f64>>> {
    let Some(a) = a else { return Ok(None) };
    let expected = format!("({N}, {N})");
    let arr = FloatArg::extract(a, name, &expected)?;
    match arr.shape() {
        [r, c] if *r == N && *c == N => Ok(Some(arr.as_slice()?.to_vec())),
        other => Err(shape_error(name, &expected, other)),
    }
}

fn positive(name: &str, v: Option<f64>) -> BindResult<Option<f64>> {
    match v {
        Some(x) if !(x.is_finite() && x >= 0.0) => Err(BindError::value(format!(
            "{name}: must be a finite number >= 0, got {x}"
        ))),
        other => Ok(other),
    }
}

/// Gyro-aided attitude: a multiplicative EKF over the gyro rates, or its RTS smoother.
///
/// The filter (``adsim_core::filter``) propagates the attitude with the gyro, corrects it with
/// the gravity direction (the specific force low-passed in an almost-inertial frame) and with
/// the magnetic field, gates outliers with a chi-square test, down-weights the accelerometer
/// when ``|f|`` departs from g or the rate implies a centripetal acceleration, rejects the
/// magnetometer when ``|m|`` or the dip departs from the reference, and learns the gyro bias
/// (also from rest). It starts from QUEST and re-initialises after a gyro gap (> 1 s).
///
/// Args:
///     t: (N,) seconds, non-decreasing.
///     gyro: (N, 3) angular rate, rad/s, body frame; rows with NaN are missing samples.
///     accel: (N, 3) specific force, m/s^2, body frame: reads +g upwards at rest
///         (``(0, 0, -g)`` in NED, as adsim's devices); NaN rows are missing samples.
///     mag: (N, 3) magnetic field in any unit, body frame; NaN rows where there is no sample.
///     mag_reference: (3,) NED reference field in the unit of ``mag``; then the field is a
///         full vector observation (heading-only when the dip is disturbed). ``None``: heading
///         from the horizontal component (magnetic north), the dip estimated from the data.
///     mode: ``"filter"`` (causal, as ``adsim live``) or ``"smoother"`` (forward filter and
///         backward Rauch-Tung-Striebel pass, with its covariance, run twice: the second pass
///         removes the magnetometer's delay behind the gyro estimated from the first, and
///         uses the specific force low-passed forwards and backwards).
///     gyro_noise: angle random walk, rad/sqrt(s) (default: the IMU400's 2.25 deg/sqrt(h)).
///     gyro_bias_instability: bias instability, rad/s (default 0.01 deg/s over 100 s).
///     accel_sigma: direction sigma of the low-passed specific force, rad (default 0.0015).
///     mag_sigma: direction sigma of the time-decorrelating part of the magnetic field's
///         error, rad (default 0.04; the orientation-dependent part, 0.02 rad, adds to it).
///     accel_constant_cov: (12, 12) covariance of the accelerometer's constant error, carried
///         as Schmidt consider states so that the filter's sigma covers it: the corrected
///         vector is ``h + G h + d`` (a calibration's error), the 12 values ``d/|h|`` and ``G``
///         row by row, body frame. ``None``: none (the sigma then averages every error).
///     mag_constant_cov: the same for the magnetometer.
///     mag_reference_cov: (3, 3) covariance (rad^2, NED) of the reference field's direction
///         error, with ``mag_reference`` only.
///     accel_reference_sigma: (N,) sigma, m/s^2 per horizontal axis, of the vehicle's own
///         acceleration already removed from each row's ``accel`` (as :func:`attitude` does
///         with the GPS velocity: its ``filter_inputs.accel_reference_sigma_mps2``); added to
///         the accelerometer update's variance as a tilt sigma/g. ``None``: zero (nothing
///         removed).
///     mag_delay_sigma: sigma, seconds, of the magnetometer's constant delay behind the gyro,
///         carried as a consider state whose sensitivity is the field's turn ``w x m`` (a
///         delayed field during a turn is trusted less). ``None``: 0 (none). :func:`attitude`
///         uses the HMR2300 ASCII frame's 14.6 ms (its ``filter_setup``).
///     mag_timing_jitter: sigma, seconds, of the field's age from one sample to the next
///         (a serial read's latency), white: adds ``(sigma |w x m|)^2`` to the magnetometer
///         update's variance. ``None``: 0 (none). :func:`attitude` uses 6.5 ms (a USB
///         adapter's 16 ms latency timer on both stamps).
///
/// Returns:
///     :class:`Track`.
///
/// Raises:
///     ValueError: wrong shapes, ``t`` not finite or decreasing, an unknown ``mode``, a
///         negative or non-finite noise parameter, a zero or non-finite ``mag_reference``, a
///         constant-error covariance that is not symmetric positive semi-definite, an
///         ``accel_reference_sigma`` value that is negative or not finite.
#[pyfunction]
#[pyo3(signature = (t, gyro, accel, mag, *, mag_reference = None, mode = "filter", gyro_noise = None, gyro_bias_instability = None, accel_sigma = None, mag_sigma = None, accel_constant_cov = None, mag_constant_cov = None, mag_reference_cov = None, accel_reference_sigma = None, mag_delay_sigma = None, mag_timing_jitter = None))]
#[allow(clippy::too_many_arguments)]
fn track(
    py: Python<'_>,
    t: &Bound<'_, PyAny>,
    gyro: &Bound<'_, PyAny>,
    accel: &Bound<'_, PyAny>,
    mag: &Bound<'_, PyAny>,
    mag_reference: Option<&Bound<'_, PyAny>>,
    mode: &str,
    gyro_noise: Option<f64>,
    gyro_bias_instability: Option<f64>,
    accel_sigma: Option<f64>,
    mag_sigma: Option<f64>,
    accel_constant_cov: Option<&Bound<'_, PyAny>>,
    mag_constant_cov: Option<&Bound<'_, PyAny>>,
    mag_reference_cov: Option<&Bound<'_, PyAny>>,
    accel_reference_sigma: Option<&Bound<'_, PyAny>>,
    mag_delay_sigma: Option<f64>,
    mag_timing_jitter: Option<f64>,
) -> PyResult<PyTrack> {
    let smoother = match mode {
        "filter" => false,
        "smoother" => true,
        other => {
            return Err(BindError::value(format!(
                "mode: expected \"filter\" or \"smoother\", got {other:?}"
            ))
            .into());
        }
    };
    let t = FloatArg::extract(t, "t", "(N,)")?;
    let gyro = FloatArg::extract(gyro, "gyro", "(N, 3)")?;
    let accel = FloatArg::extract(accel, "accel", "(N, 3)")?;
    let mag = FloatArg::extract(mag, "mag", "(N, 3)")?;
    let n = match t.shape() {
        [n] => *n,
        other => return Err(shape_error("t", "(N,)", other).into()),
    };
    let rows = |a: &FloatArg<'_>, name: &str| -> BindResult<()> {
        match a.shape() {
            [m, 3] if *m == n => Ok(()),
            other => Err(shape_error(name, &format!("({n}, 3)"), other)),
        }
    };
    rows(&gyro, "gyro")?;
    rows(&accel, "accel")?;
    rows(&mag, "mag")?;
    let times = t.as_slice()?;
    for (i, w) in times.windows(2).enumerate() {
        if w[1].is_nan() || w[1] < w[0] {
            return Err(BindError::value(format!(
                "t: must be finite and non-decreasing; t[{}] = {} after t[{i}] = {}",
                i + 1,
                w[1],
                w[0]
            ))
            .into());
        }
    }
    if let Some(t0) = times.first()
        && !t0.is_finite()
    {
        return Err(BindError::value("t: t[0] is not finite").into());
    }
    let reference = match mag_reference {
        None => None,
        Some(r) => {
            let r = FloatArg::extract(r, "mag_reference", "(3,)")?;
            match (r.shape(), r.as_slice()?) {
                ([3], [x, y, z]) => Some(Vector3::new(*x, *y, *z)),
                (other, _) => return Err(shape_error("mag_reference", "(3,)", other).into()),
            }
        }
    };
    let mut config = FilterConfig::default();
    if let Some(v) = positive("gyro_noise", gyro_noise)? {
        config.angle_random_walk_rad_per_sqrt_s = v;
    }
    if let Some(v) = positive("gyro_bias_instability", gyro_bias_instability)? {
        config.bias_instability_rps = v;
    }
    if let Some(v) = positive("accel_sigma", accel_sigma)? {
        config.accel_sigma_rad = v;
    }
    if let Some(v) = positive("mag_sigma", mag_sigma)? {
        config.mag_sigma_rad = v;
    }
    if let Some(v) = positive("mag_delay_sigma", mag_delay_sigma)? {
        config.mag_delay_sigma_s = v;
    }
    if let Some(v) = positive("mag_timing_jitter", mag_timing_jitter)? {
        config.mag_timing_jitter_s = v;
    }
    let constant = ConstantErrors {
        accel: square::<12>(accel_constant_cov, "accel_constant_cov")?
            .map_or(Matrix12::zeros(), |v| Matrix12::from_row_slice(&v)),
        mag: square::<12>(mag_constant_cov, "mag_constant_cov")?
            .map_or(Matrix12::zeros(), |v| Matrix12::from_row_slice(&v)),
        mag_reference: square::<3>(mag_reference_cov, "mag_reference_cov")?
            .map_or(Matrix3::zeros(), |v| Matrix3::from_row_slice(&v)),
        mag_accel: Matrix12::zeros(),
    };
    let reference_sigma = match accel_reference_sigma {
        None => None,
        Some(a) => Some(FloatArg::extract(a, "accel_reference_sigma", "(N,)")?),
    };
    let reference_sigma = match &reference_sigma {
        None => None,
        Some(a) => {
            if a.shape() != [n] {
                return Err(
                    shape_error("accel_reference_sigma", &format!("({n},)"), a.shape()).into(),
                );
            }
            let v = a.as_slice()?;
            if let Some((i, x)) = v
                .iter()
                .enumerate()
                .find(|(_, x)| !(x.is_finite() && **x >= 0.0))
            {
                return Err(BindError::value(format!(
                    "accel_reference_sigma: must be finite and >= 0; row {i} is {x}"
                ))
                .into());
            }
            Some(v)
        }
    };
    let inputs = Inputs {
        t: times,
        gyro: gyro.as_vec3s("(N, 3)")?,
        accel: accel.as_vec3s("(N, 3)")?,
        mag: mag.as_vec3s("(N, 3)")?,
        accel_reference_sigma: reference_sigma,
    };
    let out = py.detached(|| run(&inputs, config, reference, constant, smoother))?;
    Ok(PyTrack {
        q: to_numpy(py, &[n, 4], out.q)?.unbind(),
        covariance: to_numpy(py, &[n, 3, 3], out.covariance)?.unbind(),
        gyro_bias: to_numpy(py, &[n, 3], out.gyro_bias)?.unbind(),
        rejected_accel: crate::convert::array_of(py, &[n], out.rejected_accel)?.unbind(),
        rejected_mag: crate::convert::array_of(py, &[n], out.rejected_mag)?.unbind(),
    })
}
