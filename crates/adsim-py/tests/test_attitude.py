"""adsim.quest and the Euler helpers against scipy, and QUEST's covariance against Monte Carlo.

Conventions (DESIGN.md): q = (w, x, y, z) is ned_from_body, v_ned = R(q) v_body. scipy's
``Rotation.align_vectors(a, b)`` finds R with a ≈ R b, so ``align_vectors(reference, body)`` is
R(q); scipy quaternions are scalar-last (x, y, z, w).
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import adsim

# Both solvers minimise the same Wahba loss to machine precision; 1e-9 rad leaves room for the
# conditioning of few-observation problems, and is far below any physical error.
SAME_SOLUTION_RAD = 1e-9
# Euler angles from the same rotation, computed two ways: rounding only.
EULER_RAD = 1e-10
# NEES Monte Carlo: the mean of M chi-square(3) draws has std sqrt(6/M); 5 sigma of it.
MC_TRIALS = 4000
NEES_TOL = 5 * np.sqrt(6 / MC_TRIALS)


def to_scipy(q_wxyz: np.ndarray) -> Rotation:
    return Rotation.from_quat(np.asarray(q_wxyz)[..., [1, 2, 3, 0]])


def random_problem(rng: np.random.Generator, k: int, rotation: Rotation, noise_rad: float):
    reference = rng.normal(size=(k, 3))
    reference /= np.linalg.norm(reference, axis=1, keepdims=True)
    body = rotation.inv().apply(reference)
    body += noise_rad * rng.normal(size=body.shape)
    body /= np.linalg.norm(body, axis=1, keepdims=True)
    weights = rng.uniform(0.1, 1.0, size=k)
    return body, reference, weights


def angle_between(q1: np.ndarray, q2: np.ndarray) -> np.ndarray:
    return (to_scipy(q1).inv() * to_scipy(q2)).magnitude()


@pytest.mark.parametrize("k", [2, 3, 5])
def test_quest_matches_scipy_align_vectors_on_random_problems(k: int) -> None:
    rng = np.random.default_rng(20260 + k)
    for _ in range(200):
        truth = Rotation.random(random_state=rng)
        body, reference, weights = random_problem(rng, k, truth, noise_rad=0.01)
        result = adsim.quest(body, reference, weights=weights)
        expected, _ = Rotation.align_vectors(reference, body, weights=weights)
        assert result.q.shape == (4,)
        assert result.q[0] >= 0
        assert np.isclose(np.linalg.norm(result.q), 1.0, atol=1e-14)
        assert angle_between(result.q, expected.as_quat()[[3, 0, 1, 2]]) < SAME_SOLUTION_RAD


def test_quest_near_180_degrees_matches_scipy() -> None:
    rng = np.random.default_rng(180)
    rotations = [Rotation.from_rotvec(np.pi * axis) for axis in np.eye(3)]
    for eps in [0.0, 1e-12, 1e-9, 1e-6, 1e-3]:
        for _ in range(20):
            axis = rng.normal(size=3)
            axis /= np.linalg.norm(axis)
            rotations.append(Rotation.from_rotvec((np.pi - eps) * axis))
    bodies, references, weights = [], [], []
    for rotation in rotations:
        body, reference, w = random_problem(rng, 2, rotation, noise_rad=1e-3)
        bodies.append(body)
        references.append(reference)
        weights.append(w)
    result = adsim.quest(np.array(bodies), np.array(references), weights=np.array(weights))
    assert result.q.shape == (len(rotations), 4)
    for i, rotation in enumerate(rotations):
        expected, _ = Rotation.align_vectors(references[i], bodies[i], weights=weights[i])
        q_expected = expected.as_quat()[[3, 0, 1, 2]]
        assert angle_between(result.q[i], q_expected) < SAME_SOLUTION_RAD, (i, rotation.magnitude())
        # and it is near the truth (noise 1e-3 rad)
        assert angle_between(result.q[i], rotation.as_quat()[[3, 0, 1, 2]]) < 0.02


def test_quest_exact_observations_recover_the_rotation_and_zero_loss() -> None:
    rng = np.random.default_rng(7)
    truth = Rotation.random(50, random_state=rng)
    reference = np.array([[17414.2, -6675.0, -13536.8], [0.0, 0.0, -9.786]])
    body = np.stack([truth.inv().apply(r) for r in reference], axis=1)  # (50, 2, 3)
    sigma = np.array([0.0167, 0.01])
    result = adsim.quest(body, reference, sigma=sigma)
    assert result.q.shape == (50, 4)
    assert result.loss.shape == (50,)
    assert result.covariance.shape == (50, 3, 3)
    assert np.all(angle_between(result.q, truth.as_quat()[:, [3, 0, 1, 2]]) < 1e-12)
    # loss = sum(a) - lambda_max: zero to rounding relative to sum(a) = sum(sigma^-2)
    assert np.all(np.abs(result.loss) < 1e-14 * np.sum(sigma**-2.0))
    # covariances are symmetric positive definite
    assert np.allclose(result.covariance, np.transpose(result.covariance, (0, 2, 1)))
    assert np.all(np.linalg.eigvalsh(result.covariance) > 0)


def nees_run(sigma: np.ndarray, weights: np.ndarray | None, seed: int):
    """MC_TRIALS noisy two-vector problems at the paper's site geometry: returns NEES and the
    sample covariance of the error next to the mean predicted covariance."""
    rng = np.random.default_rng(seed)
    mag_ned = np.array([17414.16, -6674.96, -13536.75])
    grav_ned = np.array([0.0, 0.0, -9.786])
    reference = np.stack([mag_ned / np.linalg.norm(mag_ned), grav_ned / 9.786])
    truth = Rotation.from_euler("ZYX", [210.0, 3.0, -2.0], degrees=True)  # heading, pitch, roll
    q_true = np.tile(truth.as_quat()[[3, 0, 1, 2]], (MC_TRIALS, 1))
    clean = truth.inv().apply(reference)  # (2, 3) in body
    body = np.empty((MC_TRIALS, 2, 3))
    for i in range(2):
        b = clean[i]
        # Shuster's measurement model: noise perpendicular to b, covariance sigma^2 (I - b b^T)
        projector = np.eye(3) - np.outer(b, b)
        noise = rng.normal(size=(MC_TRIALS, 3)) @ projector.T * sigma[i]
        v = b + noise
        body[:, i] = v / np.linalg.norm(v, axis=1, keepdims=True)
    result = adsim.quest(body, reference, weights=weights, sigma=sigma)
    error = adsim.attitude_error(q_true, result.q)  # (M, 3), body frame, rad
    nees = np.einsum("ni,nij,nj->n", error, np.linalg.inv(result.covariance), error)
    return nees, np.cov(error.T), result.covariance.mean(axis=0)


@pytest.mark.parametrize(
    "label,weights",
    [("optimal", None), ("paper", np.array([0.625, 0.375]))],
)
def test_quest_covariance_is_consistent_with_monte_carlo(label: str, weights) -> None:
    # the paper's accuracies: 5 mG in 300 mG for the magnetometer, 0.01 g in 1 g for the accel
    sigma = np.array([5.0 / 300.0, 0.01])
    nees, sample_cov, predicted = nees_run(sigma, weights, seed=42 if label == "optimal" else 43)
    assert abs(nees.mean() - 3.0) < NEES_TOL * 3.0, (label, nees.mean())
    # the predicted covariance matches the sample covariance (diagonal within 10 %: the sampling
    # error of a variance from 4000 draws is about 2.2 %, plus second-order terms)
    assert np.allclose(np.diag(sample_cov), np.diag(predicted), rtol=0.10), (sample_cov, predicted)


def test_paper_weights_covariance_differs_from_optimal_formula() -> None:
    # With the paper's suboptimal weights the general covariance must exceed the optimal one:
    # this checks the general formula is used, not [sum sigma^-2 (I - b b^T)]^-1.
    sigma = np.array([5.0 / 300.0, 0.01])
    _, _, optimal = nees_run(sigma, None, seed=1)
    _, _, paper = nees_run(sigma, np.array([0.625, 0.375]), seed=1)
    assert np.trace(paper) > 1.02 * np.trace(optimal)


def test_euler_matches_scipy_zyx_and_round_trips() -> None:
    rng = np.random.default_rng(321)
    rotations = Rotation.random(500, random_state=rng)
    q = rotations.as_quat()[:, [3, 0, 1, 2]]
    angles = adsim.euler(q)
    assert angles.shape == (500, 3)
    heading, pitch, roll = rotations.as_euler("ZYX").T
    assert np.allclose(angles[:, 0], roll, atol=EULER_RAD)
    assert np.allclose(angles[:, 1], pitch, atol=EULER_RAD)
    assert np.allclose(angles[:, 2], np.mod(heading, 2 * np.pi), atol=EULER_RAD)
    assert np.all((angles[:, 2] >= 0) & (angles[:, 2] < 2 * np.pi))
    back = adsim.quaternion_from_euler(angles)
    assert np.all(angle_between(back, q) < 1e-12)
    assert np.all(back[:, 0] >= 0)
    degrees = adsim.euler(q, degrees=True)
    assert np.allclose(np.radians(degrees), angles)
    assert np.allclose(adsim.quaternion_from_euler(degrees, degrees=True), back)


def test_euler_single_quaternion_and_known_values() -> None:
    # 90 deg heading: body x points east
    q = adsim.quaternion_from_euler([0.0, 0.0, 90.0], degrees=True)
    assert q.shape == (4,)
    assert np.allclose(q, [np.sqrt(0.5), 0, 0, np.sqrt(0.5)])
    assert np.allclose(adsim.euler(q, degrees=True), [0.0, 0.0, 90.0])


def test_euler_covariance_shape_and_level_case() -> None:
    q = np.array([[1.0, 0.0, 0.0, 0.0]])
    cov = np.diag([1e-4, 2e-4, 3e-4])[None]
    out = adsim.euler_covariance(q, cov)
    # at zero roll/pitch, (roll, pitch, heading) errors are the body-frame δθ components
    assert np.allclose(out[0], cov[0])


# --- errors: wrong shapes, NaN, dtypes, degenerate problems ------------------------------------


def test_quest_wrong_shapes_raise_value_error_naming_the_shape() -> None:
    with pytest.raises(ValueError, match=r"body: expected an array of shape \(N, k, 3\)"):
        adsim.quest(np.zeros((5, 4)), np.zeros((5, 4)))
    with pytest.raises(ValueError, match="reference"):
        adsim.quest(np.ones((5, 2, 3)), np.ones((4, 2, 3)))
    with pytest.raises(ValueError, match="weights"):
        adsim.quest(np.eye(3), np.eye(3), weights=[1.0, 2.0])


def test_quest_bad_values_raise_attitude_error() -> None:
    body = np.tile(np.eye(3)[:2], (4, 1, 1))
    body[2, 1, 0] = np.nan
    with pytest.raises(adsim.AttitudeError, match="epoch 2"):
        adsim.quest(body, np.eye(3)[:2])
    with pytest.raises(ValueError):  # AttitudeError is a ValueError
        adsim.quest(np.array([[1.0, 0, 0], [2.0, 0, 0]]), np.array([[1.0, 0, 0], [3.0, 0, 0]]))
    with pytest.raises(adsim.AttitudeError):
        adsim.quest(np.eye(3), np.eye(3), weights=[1.0, -1.0, 1.0])
    with pytest.raises(adsim.AttitudeError):
        adsim.quest(np.eye(3)[:1], np.eye(3)[:1])
    assert issubclass(adsim.AttitudeError, adsim.AdsimError)


def test_quest_wrong_dtypes_raise_type_error() -> None:
    with pytest.raises(TypeError, match="body: expected a real"):
        adsim.quest(np.eye(3) + 0j, np.eye(3))
    with pytest.raises(TypeError, match="reference"):
        adsim.quest(np.eye(3), [["a", "b", "c"]] * 3)


def test_quest_accepts_lists_ints_float32_and_non_contiguous() -> None:
    expected = adsim.quest(np.eye(3), np.eye(3)[[1, 2, 0]]).q
    assert np.allclose(adsim.quest(np.eye(3).tolist(), np.eye(3, dtype=int)[[1, 2, 0]]).q, expected)
    wide = np.zeros((3, 6))
    wide[:, ::2] = np.eye(3)
    assert np.allclose(adsim.quest(wide[:, ::2], np.eye(3, dtype=np.float32)[[1, 2, 0]]).q, expected)


def test_euler_bad_input() -> None:
    with pytest.raises(ValueError, match=r"\(N, 4\)"):
        adsim.euler(np.zeros((3, 3)))
    with pytest.raises(ValueError, match="zero or not finite"):
        adsim.euler(np.zeros(4))
    with pytest.raises(ValueError, match="not finite"):
        adsim.quaternion_from_euler([np.nan, 0.0, 0.0])


def test_quest_threads_do_not_change_the_numbers_or_the_error() -> None:
    rng = np.random.default_rng(99)
    n = 20000
    body = rng.normal(size=(n, 2, 3))
    reference = np.array([[0.0, 0.0, 1.0], [0.6, 0.2, 0.7]])
    one = adsim.quest(body, reference, weights=[0.375, 0.625], threads=1)
    many = adsim.quest(body, reference, weights=[0.375, 0.625], threads=4)
    for name in ["q", "loss", "covariance", "lambda_max", "iterations"]:
        assert np.array_equal(getattr(one, name), getattr(many, name)), name
    body[15000, 0] = np.nan
    body[17000, 1] = 0.0
    with pytest.raises(adsim.AttitudeError, match="epoch 15000"):
        adsim.quest(body, reference, threads=4)
    with pytest.raises(ValueError, match="threads"):
        adsim.quest(body, reference, threads=0)


def test_quest_releases_the_gil() -> None:
    import threading
    import time

    rng = np.random.default_rng(5)
    body = rng.normal(size=(400_000, 2, 3))
    reference = np.array([[0.0, 0.0, 1.0], [0.6, 0.2, 0.7]])
    span: list[float] = []

    def work() -> None:
        start = time.perf_counter()
        adsim.quest(body, reference)
        span.extend([start, time.perf_counter()])

    ticks: list[float] = []
    worker = threading.Thread(target=work)
    worker.start()
    while worker.is_alive():
        ticks.append(time.perf_counter())
    worker.join()
    inside = [t for t in ticks if span[0] < t < span[1]]
    # with the GIL held during the call, this thread could not run at all inside it
    assert len(inside) > 100, (len(inside), span[1] - span[0])


def test_quest_extreme_values_give_a_result_or_an_attitude_error() -> None:
    rng = np.random.default_rng(77)
    specials = np.array([0.0, -0.0, 1e-308, 5e-324, 1e308, -1e308, np.inf, -np.inf, np.nan, 1.0, -1.0])
    for _ in range(300):
        body = rng.choice(specials, size=(2, 3))
        reference = rng.choice(specials, size=(2, 3))
        try:
            result = adsim.quest(body, reference)
        except adsim.AttitudeError:
            continue
        assert np.all(np.isfinite(result.q)) and abs(np.linalg.norm(result.q) - 1) < 1e-12
