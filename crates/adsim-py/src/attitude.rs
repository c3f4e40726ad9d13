//! `adsim.quest`, `adsim.euler`, `adsim.quaternion_from_euler`, `adsim.euler_covariance`,
//! `adsim.attitude_error`: batches of epochs over `adsim_core::attitude`.

use adsim_core::attitude::{self as core_attitude, Euler, Observation};
use adsim_core::math::{Matrix3, Vector3, quat_from_wxyz, quat_to_wxyz};
use pyo3::prelude::*;

use crate::convert::{FloatArg, shape_error, shape_str, to_numpy};
use crate::detach::Detach;
use crate::error::{BindError, BindResult, Exc};

pub(crate) fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<PyQuestResult>()?;
    m.add_function(wrap_pyfunction!(quest, m)?)?;
    m.add_function(wrap_pyfunction!(euler, m)?)?;
    m.add_function(wrap_pyfunction!(quaternion_from_euler, m)?)?;
    m.add_function(wrap_pyfunction!(euler_covariance, m)?)?;
    m.add_function(wrap_pyfunction!(attitude_error, m)?)?;
    Ok(())
}

/// The QUEST solution of every epoch (see :func:`quest`).
///
/// For an unbatched problem ((k, 3) input) the leading N axis is absent.
#[pyclass(name = "QuestResult", module = "adsim", frozen)]
pub(crate) struct PyQuestResult {
    /// (N, 4) float64: w, x, y, z of ``ned_from_body``, w >= 0.
    #[pyo3(get)]
    q: Py<PyAny>,
    /// (N,) float64: Wahba's loss at the solution, in the units of the weights.
    #[pyo3(get)]
    loss: Py<PyAny>,
    /// (N, 3, 3) float64: covariance of the body-frame attitude error angle, rad^2.
    #[pyo3(get)]
    covariance: Py<PyAny>,
    /// (N,) float64: largest eigenvalue of Davenport's K matrix.
    #[pyo3(get)]
    lambda_max: Py<PyAny>,
    /// (N,) uint32: Newton iterations on the characteristic equation.
    #[pyo3(get)]
    iterations: Py<PyAny>,
}

#[pymethods]
impl PyQuestResult {
    fn __repr__(&self, py: Python<'_>) -> PyResult<String> {
        let shape = self.q.bind(py).getattr("shape")?.repr()?.to_string();
        Ok(format!("QuestResult(q.shape={shape})"))
    }
}

/// The observations argument: body and reference vectors for N epochs of k observations.
struct Problem<'a> {
    epochs: usize,
    k: usize,
    single: bool,
    body: &'a [[f64; 3]],
    /// Length N·k, or k when the same references serve every epoch.
    reference: &'a [[f64; 3]],
    weight: PerObs<'a>,
    sigma: PerObs<'a>,
}

/// A per-observation parameter: one value, one per observation (k), or one per epoch and
/// observation (N·k). `Derived` computes it from the other parameter.
#[derive(Copy, Clone)]
enum PerObs<'a> {
    All(f64),
    PerObservation(&'a [f64]),
    PerEpoch(&'a [f64]),
}

impl PerObs<'_> {
    #[inline]
    fn get(&self, epoch: usize, obs: usize, k: usize) -> f64 {
        match self {
            PerObs::All(v) => *v,
            PerObs::PerObservation(v) => v[obs],
            PerObs::PerEpoch(v) => v[epoch * k + obs],
        }
    }
}

fn per_obs<'a>(
    arg: &'a FloatArg<'_>,
    epochs: usize,
    k: usize,
    single: bool,
) -> BindResult<PerObs<'a>> {
    let values = arg.as_slice()?;
    match arg.shape() {
        [] => Ok(PerObs::All(values[0])),
        [n] if *n == k => Ok(PerObs::PerObservation(values)),
        [n, m] if !single && *n == epochs && *m == k => Ok(PerObs::PerEpoch(values)),
        other => Err(shape_error(
            arg.name(),
            &if single {
                format!("() or ({k},)")
            } else {
                format!("(), ({k},) or ({epochs}, {k})")
            },
            other,
        )),
    }
}

/// Solve Wahba's problem with QUEST, for every epoch, with the attitude covariance.
///
/// Parameters
/// ----------
/// body : array_like, shape (N, k, 3) or (k, 3)
///     k >= 2 observed directions per epoch in the body frame (any length: normalised inside;
///     e.g. magnetometer in nT and accelerometer in m/s^2).
/// reference : array_like, shape (N, k, 3) or (k, 3)
///     The same k directions in NED (e.g. the IGRF field and (0, 0, -g)). A (k, 3) array is
///     shared by every epoch.
/// weights : array_like, shape (), (k,) or (N, k), optional
///     Positive QUEST weights a_i (they need not sum to 1). Default: sigma**-2 (the optimal
///     weights) when ``sigma`` is given, else 1.
/// sigma : array_like, shape (), (k,) or (N, k), optional
///     Angular standard deviation of each observation, rad (Shuster's measurement model).
///     Default: weights**-0.5, i.e. the weights are taken as inverse variances in rad^-2.
///     The covariance is the general one, valid for any weights:
///     P = F^-1 (sum a_i^2 sigma_i^2 (I - b_i b_i^T)) F^-1, F = sum a_i (I - b_i b_i^T).
/// threads : int, optional
///     OS threads for large batches (default: one per core; each thread takes a block of at
///     least 4096 epochs, so small batches use one). The GIL is released either way; the
///     results do not depend on it.
///
/// Returns
/// -------
/// QuestResult
///     ``q`` (N, 4), ``loss`` (N,), ``covariance`` (N, 3, 3) rad^2, ``lambda_max`` (N,),
///     ``iterations`` (N,).
///
/// Raises
/// ------
/// ValueError
///     Wrong shapes.
/// TypeError
///     Non-real dtypes.
/// AttitudeError
///     An epoch without a solution (fewer than 2 observations, zero or non-finite vectors,
///     all vectors parallel, non-positive weights or sigmas); the message names the epoch.
#[pyfunction]
#[pyo3(signature = (body, reference, weights = None, sigma = None, *, threads = None))]
fn quest(
    py: Python<'_>,
    body: &Bound<'_, PyAny>,
    reference: &Bound<'_, PyAny>,
    weights: Option<&Bound<'_, PyAny>>,
    sigma: Option<&Bound<'_, PyAny>>,
    threads: Option<usize>,
) -> PyResult<PyQuestResult> {
    let threads = match threads {
        Some(0) => return Err(BindError::value("threads: must be at least 1").into()),
        Some(t) => t,
        // Every core for large batches (solve_all keeps ≥ MIN_EPOCHS_PER_THREAD per thread).
        None => std::thread::available_parallelism().map_or(1, |n| n.get()),
    };
    let body = FloatArg::extract(body, "body", "(N, k, 3) or (k, 3)")?;
    let reference = FloatArg::extract(reference, "reference", "(N, k, 3) or (k, 3)")?;
    let (epochs, k, single) = match body.shape() {
        [n, k, 3] => (*n, *k, false),
        [k, 3] => (1, *k, true),
        other => return Err(shape_error("body", "(N, k, 3) or (k, 3)", other).into()),
    };
    let reference_ok = reference.shape() == body.shape() || reference.shape() == [k, 3];
    // The reference is usually the fixed part (IGRF and gravity): when it is a well-formed
    // (k, 3) or (N, k, 3) array, it is the body array that does not fit it.
    match reference.shape() {
        [kr, 3] if !reference_ok => {
            let expected = format!(
                "({kr}, 3) or (N, {kr}, 3) to match reference of shape {}",
                shape_str(reference.shape())
            );
            return Err(shape_error("body", &expected, body.shape()).into());
        }
        [n, kr, 3] if !reference_ok => {
            let expected = format!(
                "({n}, {kr}, 3) to match reference of shape {}",
                shape_str(reference.shape())
            );
            return Err(shape_error("body", &expected, body.shape()).into());
        }
        _ => {}
    }
    if !reference_ok {
        let expected = if single {
            format!("({k}, 3)")
        } else {
            format!("({epochs}, {k}, 3) or ({k}, 3)")
        };
        return Err(shape_error("reference", &expected, reference.shape()).into());
    }
    let weights = weights
        .map(|w| FloatArg::extract(w, "weights", "(k,) or (N, k)"))
        .transpose()?;
    let sigma = sigma
        .map(|s| FloatArg::extract(s, "sigma", "(k,) or (N, k)"))
        .transpose()?;
    let weight = weights
        .as_ref()
        .map(|w| per_obs(w, epochs, k, single))
        .transpose()?;
    let sigma_rad = sigma
        .as_ref()
        .map(|s| per_obs(s, epochs, k, single))
        .transpose()?;
    let problem = Problem {
        epochs,
        k,
        single,
        body: body.as_vec3s("(N, k, 3)")?,
        reference: reference.as_vec3s("(N, k, 3)")?,
        weight: weight.unwrap_or(PerObs::All(f64::NAN)),
        sigma: sigma_rad.unwrap_or(PerObs::All(f64::NAN)),
    };
    let (has_weights, has_sigma) = (weights.is_some(), sigma.is_some());
    let out = py.detached(|| solve_all(&problem, has_weights, has_sigma, threads))?;
    let (n, single) = (problem.epochs, problem.single);
    let lead: &[usize] = if single { &[] } else { &[n] };
    let shape = |tail: &[usize]| [lead, tail].concat();
    Ok(PyQuestResult {
        q: to_numpy(py, &shape(&[4]), out.q)?.unbind(),
        loss: to_numpy(py, &shape(&[]), out.loss)?.unbind(),
        covariance: to_numpy(py, &shape(&[3, 3]), out.covariance)?.unbind(),
        lambda_max: to_numpy(py, &shape(&[]), out.lambda_max)?.unbind(),
        iterations: crate::convert::array_of(py, &shape(&[]), out.iterations)?.unbind(),
    })
}

struct QuestOut {
    q: Vec<f64>,
    loss: Vec<f64>,
    covariance: Vec<f64>,
    lambda_max: Vec<f64>,
    iterations: Vec<u32>,
}

/// The weight and σ of one observation, from whichever the caller gave: σ defaults to
/// `weight^-1/2`, the weight to `σ^-2` (the optimal weight), both to 1.
#[inline]
fn weight_and_sigma(
    p: &Problem<'_>,
    n: usize,
    i: usize,
    has_weights: bool,
    has_sigma: bool,
) -> (f64, f64) {
    match (has_weights, has_sigma) {
        (true, true) => (p.weight.get(n, i, p.k), p.sigma.get(n, i, p.k)),
        (true, false) => {
            let w = p.weight.get(n, i, p.k);
            (w, 1.0 / w.sqrt())
        }
        (false, true) => {
            let s = p.sigma.get(n, i, p.k);
            (1.0 / (s * s), s)
        }
        (false, false) => (1.0, 1.0),
    }
}

/// Below this many epochs per thread, splitting costs more than it saves.
const MIN_EPOCHS_PER_THREAD: usize = 4096;

/// Solves every epoch, split over `threads` OS threads in contiguous blocks (epochs are
/// independent, so the numbers do not depend on the split). The error reported is the one of
/// the earliest failing epoch.
fn solve_all(
    p: &Problem<'_>,
    has_weights: bool,
    has_sigma: bool,
    threads: usize,
) -> BindResult<QuestOut> {
    let n = p.epochs;
    let threads = threads.clamp(1, (n / MIN_EPOCHS_PER_THREAD).max(1));
    if threads == 1 {
        return solve_range(p, 0..n, has_weights, has_sigma);
    }
    let block = n.div_ceil(threads);
    let parts: Vec<BindResult<QuestOut>> = std::thread::scope(|scope| {
        let handles: Vec<_> = (0..threads)
            .map(|t| {
                let range = (t * block).min(n)..((t + 1) * block).min(n);
                scope.spawn(move || solve_range(p, range, has_weights, has_sigma))
            })
            .collect();
        handles
            .into_iter()
            .map(|h| {
                h.join().unwrap_or_else(|_| {
                    Err(BindError::value(
                        "internal error: a QUEST worker thread panicked",
                    ))
                })
            })
            .collect()
    });
    let mut out = QuestOut::with_capacity(n);
    for part in parts {
        let part = part?;
        out.q.extend(part.q);
        out.loss.extend(part.loss);
        out.covariance.extend(part.covariance);
        out.lambda_max.extend(part.lambda_max);
        out.iterations.extend(part.iterations);
    }
    Ok(out)
}

impl QuestOut {
    fn with_capacity(n: usize) -> Self {
        QuestOut {
            q: Vec::with_capacity(4 * n),
            loss: Vec::with_capacity(n),
            covariance: Vec::with_capacity(9 * n),
            lambda_max: Vec::with_capacity(n),
            iterations: Vec::with_capacity(n),
        }
    }

    /// One epoch's solution appended to the columns.
    fn push(&mut self, solution: &core_attitude::AttitudeSolution) {
        self.q
            .extend_from_slice(&quat_to_wxyz(&solution.ned_from_body));
        self.loss.push(solution.loss);
        self.covariance.extend(row_major(&solution.covariance_rad2));
        self.lambda_max.push(solution.lambda_max);
        self.iterations.push(solution.iterations);
    }
}

fn solve_range(
    p: &Problem<'_>,
    epochs: std::ops::Range<usize>,
    has_weights: bool,
    has_sigma: bool,
) -> BindResult<QuestOut> {
    let mut out = QuestOut::with_capacity(epochs.len());
    let shared_reference = p.reference.len() == p.k && p.epochs > 1;
    if p.k == 2 {
        return solve_range_pairs(p, epochs, has_weights, has_sigma, shared_reference);
    }
    let mut observations: Vec<Observation> = Vec::with_capacity(p.k);
    for epoch in epochs {
        observations.clear();
        for i in 0..p.k {
            let (weight, sigma_rad) = weight_and_sigma(p, epoch, i, has_weights, has_sigma);
            let r = if shared_reference {
                p.reference[i]
            } else {
                p.reference[epoch * p.k + i]
            };
            observations.push(Observation {
                body: Vector3::from(p.body[epoch * p.k + i]),
                reference: Vector3::from(r),
                weight,
                sigma_rad,
            });
        }
        let solution = core_attitude::quest(&observations).map_err(|e| epoch_error(p, epoch, e))?;
        out.push(&solution);
    }
    Ok(out)
}

/// Epochs per call of the core's batch entry point (inputs gathered on the stack).
const PAIR_CHUNK: usize = 64;

/// Two observations per epoch (a magnetometer and an accelerometer): the core's straight-line
/// batch entry point ([`core_attitude::quest_batch`]) on chunks of [`PAIR_CHUNK`] epochs,
/// straight into the output vectors.
fn solve_range_pairs(
    p: &Problem<'_>,
    epochs: std::ops::Range<usize>,
    has_weights: bool,
    has_sigma: bool,
    shared_reference: bool,
) -> BindResult<QuestOut> {
    let mut out = QuestOut::with_capacity(epochs.len());
    let observation = |epoch: usize, i: usize| {
        let (weight, sigma_rad) = weight_and_sigma(p, epoch, i, has_weights, has_sigma);
        let r = if shared_reference {
            p.reference[i]
        } else {
            p.reference[epoch * 2 + i]
        };
        Observation {
            body: Vector3::from(p.body[epoch * 2 + i]),
            reference: Vector3::from(r),
            weight,
            sigma_rad,
        }
    };
    if epochs.is_empty() {
        return Ok(out);
    }
    let placeholder = observation(epochs.start, 0);
    let mut chunk = [[placeholder; 2]; PAIR_CHUNK];
    let mut solved = [Err(core_attitude::AttitudeError::NoConvergence); PAIR_CHUNK];
    let mut start = epochs.start;
    while start < epochs.end {
        let len = (epochs.end - start).min(PAIR_CHUNK);
        for (j, c) in chunk[..len].iter_mut().enumerate() {
            *c = [observation(start + j, 0), observation(start + j, 1)];
        }
        core_attitude::quest_batch(&chunk[..len], &mut solved[..len]);
        for (j, r) in solved[..len].iter().enumerate() {
            let solution = r.as_ref().map_err(|e| epoch_error(p, start + j, *e))?;
            out.push(solution);
        }
        start += len;
    }
    Ok(out)
}

fn epoch_error(p: &Problem<'_>, epoch: usize, e: core_attitude::AttitudeError) -> BindError {
    let at = if p.single {
        String::new()
    } else {
        format!("epoch {epoch}: ")
    };
    BindError::adsim(Exc::Attitude, format!("{at}{e}"))
}

fn row_major(m: &Matrix3<f64>) -> [f64; 9] {
    let mut out = [0.0; 9];
    for r in 0..3 {
        for c in 0..3 {
            out[3 * r + c] = m[(r, c)];
        }
    }
    out
}

fn matrix_from_row_major(v: &[f64]) -> Matrix3<f64> {
    Matrix3::from_fn(|r, c| v[3 * r + c])
}

/// (N, 4) or (4,) quaternion rows of `q`, and whether it was a single quaternion.
fn quaternion_rows<'a>(q: &'a FloatArg<'_>) -> BindResult<(&'a [[f64; 4]], bool)> {
    let single = match q.shape() {
        [_, 4] => false,
        [4] => true,
        other => return Err(shape_error(q.name(), "(N, 4) or (4,)", other)),
    };
    Ok((q.as_vec4s("(N, 4) or (4,)")?, single))
}

/// Unit quaternions from (w, x, y, z) rows; zero or non-finite rows are an error.
fn quaternions(
    name: &str,
    rows: &[[f64; 4]],
) -> BindResult<Vec<adsim_core::math::UnitQuaternion<f64>>> {
    rows.iter()
        .enumerate()
        .map(|(i, &wxyz)| {
            quat_from_wxyz(wxyz).ok_or_else(|| {
                BindError::value(format!(
                    "{name}[{i}]: quaternion is zero or not finite: {wxyz:?}"
                ))
            })
        })
        .collect()
}

/// Euler angles (aerospace 3-2-1) of ``ned_from_body`` quaternions.
///
/// Parameters
/// ----------
/// q : array_like, shape (N, 4) or (4,)
///     w, x, y, z (normalised inside).
/// degrees : bool
///     Angles in degrees instead of radians.
///
/// Returns
/// -------
/// ndarray, float64, shape (N, 3) or (3,)
///     Roll in (-180, 180], pitch in [-90, 90], heading in [0, 360) clockwise from true north.
///
/// Raises
/// ------
/// ValueError
///     Wrong shape, or a zero or non-finite quaternion.
#[pyfunction]
#[pyo3(signature = (q, degrees = false))]
fn euler<'py>(
    py: Python<'py>,
    q: &Bound<'py, PyAny>,
    degrees: bool,
) -> PyResult<Bound<'py, PyAny>> {
    let q = FloatArg::extract(q, "q", "(N, 4) or (4,)")?;
    let n_shape = q.shape().to_vec();
    let (rows, _) = quaternion_rows(&q)?;
    let out = py.detached(|| {
        let quats = quaternions("q", rows)?;
        let scale = if degrees {
            180.0 / std::f64::consts::PI
        } else {
            1.0
        };
        Ok(quats
            .iter()
            .flat_map(|q| {
                let e = core_attitude::euler_from_quaternion(q);
                [
                    e.roll_rad * scale,
                    e.pitch_rad * scale,
                    e.heading_rad * scale,
                ]
            })
            .collect::<Vec<f64>>())
    })?;
    let mut shape = n_shape;
    if let Some(last) = shape.last_mut() {
        *last = 3;
    }
    to_numpy(py, &shape, out)
}

/// Quaternions from Euler angles (aerospace 3-2-1).
///
/// Parameters
/// ----------
/// angles : array_like, shape (N, 3) or (3,)
///     Roll, pitch, heading.
/// degrees : bool
///     Angles in degrees instead of radians.
///
/// Returns
/// -------
/// ndarray, float64, shape (N, 4) or (4,)
///     w, x, y, z of ``ned_from_body``, w >= 0.
#[pyfunction]
#[pyo3(signature = (angles, degrees = false))]
fn quaternion_from_euler<'py>(
    py: Python<'py>,
    angles: &Bound<'py, PyAny>,
    degrees: bool,
) -> PyResult<Bound<'py, PyAny>> {
    let angles = FloatArg::extract(angles, "angles", "(N, 3) or (3,)")?;
    let (rows, single) = angles.as_vec3_rows(true)?;
    let out = py.detached(|| {
        let scale = if degrees {
            std::f64::consts::PI / 180.0
        } else {
            1.0
        };
        rows.iter()
            .enumerate()
            .map(|(i, &[roll, pitch, heading])| {
                if !(roll.is_finite() && pitch.is_finite() && heading.is_finite()) {
                    return Err(BindError::value(format!("angles[{i}]: not finite")));
                }
                let e = Euler {
                    roll_rad: roll * scale,
                    pitch_rad: pitch * scale,
                    heading_rad: heading * scale,
                };
                Ok(quat_to_wxyz(&core_attitude::quaternion_from_euler(&e)))
            })
            .collect::<BindResult<Vec<[f64; 4]>>>()
    })?;
    let shape: Vec<usize> = if single { vec![4] } else { vec![rows.len(), 4] };
    to_numpy(py, &shape, out.into_iter().flatten().collect())
}

/// Covariance of (roll, pitch, heading) from the attitude covariance.
///
/// Parameters
/// ----------
/// q : array_like, shape (N, 4) or (4,)
///     The attitudes (w, x, y, z, ``ned_from_body``).
/// covariance : array_like, shape (N, 3, 3) or (3, 3)
///     Covariance of the body-frame error angle, rad^2 (``QuestResult.covariance``).
///
/// Returns
/// -------
/// ndarray, float64, shape (N, 3, 3) or (3, 3)
///     Covariance of (roll, pitch, heading), rad^2 (first order).
#[pyfunction]
fn euler_covariance<'py>(
    py: Python<'py>,
    q: &Bound<'py, PyAny>,
    covariance: &Bound<'py, PyAny>,
) -> PyResult<Bound<'py, PyAny>> {
    let q = FloatArg::extract(q, "q", "(N, 4) or (4,)")?;
    let cov = FloatArg::extract(covariance, "covariance", "(N, 3, 3) or (3, 3)")?;
    let out_shape = cov.shape().to_vec();
    let (rows, single) = quaternion_rows(&q)?;
    let expected: Vec<usize> = if single {
        vec![3, 3]
    } else {
        vec![rows.len(), 3, 3]
    };
    if cov.shape() != expected.as_slice() {
        return Err(shape_error("covariance", &shape_str(&expected), cov.shape()).into());
    }
    let values = cov.as_slice()?;
    let out = py.detached(|| {
        let quats = quaternions("q", rows)?;
        Ok(quats
            .iter()
            .zip(values.chunks_exact(9))
            .flat_map(|(q, c)| {
                row_major(&core_attitude::euler_covariance(
                    q,
                    &matrix_from_row_major(c),
                ))
            })
            .collect::<Vec<f64>>())
    })?;
    to_numpy(py, &out_shape, out)
}

/// Body-frame error angle between two attitudes: ``q_true = q_est * dq(dtheta)``.
///
/// Parameters
/// ----------
/// q_true, q_est : array_like, shape (N, 4) or (4,)
///     w, x, y, z of ``ned_from_body``.
///
/// Returns
/// -------
/// ndarray, float64, shape (N, 3) or (3,)
///     The rotation vector dtheta, rad, in the body frame.
#[pyfunction]
fn attitude_error<'py>(
    py: Python<'py>,
    q_true: &Bound<'py, PyAny>,
    q_est: &Bound<'py, PyAny>,
) -> PyResult<Bound<'py, PyAny>> {
    let q_true = FloatArg::extract(q_true, "q_true", "(N, 4) or (4,)")?;
    let q_est = FloatArg::extract(q_est, "q_est", "(N, 4) or (4,)")?;
    if q_true.shape() != q_est.shape() {
        return Err(shape_error("q_est", &shape_str(q_true.shape()), q_est.shape()).into());
    }
    let mut shape = q_true.shape().to_vec();
    let (true_rows, _) = quaternion_rows(&q_true)?;
    let (est_rows, _) = quaternion_rows(&q_est)?;
    let out = py.detached(|| {
        let t = quaternions("q_true", true_rows)?;
        let e = quaternions("q_est", est_rows)?;
        Ok(t.iter()
            .zip(&e)
            .flat_map(|(t, e)| {
                let d = core_attitude::attitude_error_rad(t, e);
                [d.x, d.y, d.z]
            })
            .collect::<Vec<f64>>())
    })?;
    if let Some(last) = shape.last_mut() {
        *last = 3;
    }
    to_numpy(py, &shape, out)
}
