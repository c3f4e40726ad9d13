"""Python under abuse: property-based tests (hypothesis) of every public function.

Wrong dtypes, wrong shapes, NaN and inf, empty and large arrays, non-contiguous views. The rule
for every call: it returns, or it raises a Python exception that says what was wrong (a
``ValueError``/``TypeError`` naming the argument, or an ``adsim.AdsimError``); never a crash,
never a Rust panic (pyo3's ``PanicException`` derives from ``BaseException``, so it is caught
here and fails the test), and a non-contiguous view gives exactly the result of its copy.
"""

from __future__ import annotations

import math
from typing import Any, Callable

import numpy as np
import pytest

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402
from hypothesis.extra import numpy as hnp  # noqa: E402

import adsim  # noqa: E402

ABUSE = settings(
    max_examples=120,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
    database=None,
)

# What a clear error may be: the argument's fault (ValueError/TypeError) or adsim's own.
CLEAR = (ValueError, TypeError, adsim.AdsimError)


def outcome(call: Callable[[], Any]) -> tuple[str, Any]:
    """Run `call`; return ("ok", result) or ("error", exception). A crash of any other kind
    (a Rust panic, SystemError, an exception outside the documented ones) fails the test."""
    try:
        return "ok", call()
    except CLEAR as e:
        message = str(e)
        assert message.strip(), f"{type(e).__name__} without a message"
        return "error", e
    except BaseException as e:  # noqa: BLE001  (that is the point: nothing else may escape)
        pytest.fail(f"{type(e).__module__}.{type(e).__name__} escaped: {e!r}")


def finite_floats(lo: float = -1e6, hi: float = 1e6) -> st.SearchStrategy[float]:
    return st.floats(lo, hi, allow_nan=False, allow_infinity=False)


def any_floats() -> st.SearchStrategy[float]:
    """Floats with NaN, +-inf, subnormals and the extremes."""
    return st.floats(allow_nan=True, allow_infinity=True, width=64)


def shaped(shape: tuple[int, ...], elements: st.SearchStrategy[float]) -> st.SearchStrategy[np.ndarray]:
    return hnp.arrays(np.float64, shape, elements=elements)


# Values that are wrong in kind: other dtypes and Python objects.
BAD_KINDS = st.sampled_from(
    [
        np.zeros((4, 3), dtype=np.complex128),
        np.array([["a", "b", "c"]] * 4),
        np.array([[None, 1.0, 2.0]] * 4, dtype=object),
        np.array([[b"x", b"y", b"z"]] * 4),
        "not an array",
        {"a": 1},
        object(),
        [[1.0, 2.0], [3.0]],  # ragged
    ]
)

# Shapes that are wrong for an (N, 3) or (N, 4) argument, including empty and 0-d.
ODD_SHAPES = st.sampled_from(
    [(), (0,), (3,), (5,), (2, 2), (2, 5), (0, 0), (3, 3, 3, 3), (1, 1, 1), (7, 2), (2, 3, 1)]
)


def non_contiguous(a: np.ndarray) -> np.ndarray:
    """The same values as `a`, as a strided, Fortran-ordered view of a larger array."""
    big = np.zeros((a.shape[0] * 2,) + a.shape[1:], dtype=a.dtype)
    big[::2] = a
    view = big[::2]
    assert not view.flags.c_contiguous or a.shape[0] <= 1
    return view


def unit_quaternions(n: int) -> st.SearchStrategy[np.ndarray]:
    return shaped((n, 4), finite_floats(-1, 1)).filter(
        lambda q: bool(np.all(np.linalg.norm(q, axis=1) > 0.1))
    )


# --- quest ------------------------------------------------------------------------------------

REF2 = np.array([[20000.0, -5000.0, 15000.0], [0.0, 0.0, -9.81]])


@ABUSE
@given(n=st.integers(0, 6), data=st.data())
def test_quest_any_floats_never_crash(n: int, data: st.DataObject) -> None:
    body = data.draw(shaped((n, 2, 3), any_floats()))
    kind, result = outcome(lambda: adsim.quest(body, REF2))
    if kind == "ok":
        assert result.q.shape == (n, 4)
        assert np.all(np.isfinite(result.q))
    else:
        assert isinstance(result, (adsim.AttitudeError, ValueError))


@ABUSE
@given(shape=ODD_SHAPES)
def test_quest_wrong_shape_names_the_argument(shape: tuple[int, ...]) -> None:
    kind, e = outcome(lambda: adsim.quest(np.ones(shape), REF2))
    assert kind == "error" and isinstance(e, ValueError), shape
    assert "body" in str(e), str(e)
    good = np.tile(REF2, (3, 1, 1))
    kind, e = outcome(lambda: adsim.quest(good, np.ones(shape)))
    if kind == "error":
        assert "reference" in str(e), str(e)


@ABUSE
@given(bad=BAD_KINDS)
def test_quest_wrong_kind_is_a_type_or_value_error(bad: Any) -> None:
    kind, e = outcome(lambda: adsim.quest(bad, REF2))
    assert kind == "error" and isinstance(e, (TypeError, ValueError))
    assert "body" in str(e), str(e)
    kind, e = outcome(lambda: adsim.quest(np.tile(REF2, (4, 1, 1)), REF2, weights=bad))
    assert kind == "error" and isinstance(e, (TypeError, ValueError))
    assert "weights" in str(e), str(e)


@ABUSE
@given(data=st.data(), n=st.integers(1, 8))
def test_quest_non_contiguous_equals_copy(data: st.DataObject, n: int) -> None:
    q = data.draw(unit_quaternions(n))
    body = np.stack(
        [
            np.einsum("nji,j->ni", rotation(q), REF2[0]),
            np.einsum("nji,j->ni", rotation(q), REF2[1]),
        ],
        axis=1,
    )
    contiguous = adsim.quest(body, REF2, sigma=[1e-3, 2e-3])
    view = adsim.quest(non_contiguous(body), REF2, sigma=[1e-3, 2e-3])
    np.testing.assert_array_equal(contiguous.q, view.q)
    np.testing.assert_array_equal(contiguous.covariance, view.covariance)
    # A transposed (Fortran-ordered) copy of the same values.
    fortran = np.asfortranarray(body)
    np.testing.assert_array_equal(contiguous.q, adsim.quest(fortran, REF2, sigma=[1e-3, 2e-3]).q)


@ABUSE
@given(weights=any_floats(), sigma=any_floats())
def test_quest_bad_weights_and_sigma(weights: float, sigma: float) -> None:
    body = np.tile(REF2, (2, 1, 1)) + np.array([1.0, 2.0, 3.0])
    for kwargs in ({"weights": [weights, 1.0]}, {"sigma": [sigma, 1e-3]}):
        kind, e = outcome(lambda: adsim.quest(body, REF2, **kwargs))
        value = next(iter(kwargs.values()))[0]
        if not (math.isfinite(value) and value > 0):
            assert kind == "error", (kwargs, "accepted")


def test_quest_large_batch() -> None:
    n = 1_000_000
    rng = np.random.default_rng(5)
    body = np.tile(REF2, (n, 1, 1)) + rng.normal(0, 1e-3, (n, 2, 3))
    r = adsim.quest(body, REF2)
    assert r.q.shape == (n, 4) and np.all(np.isfinite(r.q))


def rotation(q: np.ndarray) -> np.ndarray:
    """R(q) of ned_from_body for (N, 4) w,x,y,z, normalised."""
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q.T
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


# --- euler and friends ------------------------------------------------------------------------


@ABUSE
@given(n=st.integers(0, 6), data=st.data())
def test_euler_family_any_floats(n: int, data: st.DataObject) -> None:
    q = data.draw(shaped((n, 4), any_floats()))
    angles = data.draw(shaped((n, 3), any_floats()))
    cov = data.draw(shaped((n, 3, 3), any_floats()))
    for call in (
        lambda: adsim.euler(q),
        lambda: adsim.euler(q, degrees=True),
        lambda: adsim.quaternion_from_euler(angles),
        lambda: adsim.euler_covariance(q, cov),
        lambda: adsim.attitude_error(q, q[::-1]),
    ):
        kind, result = outcome(call)
        if kind == "ok":
            assert isinstance(result, np.ndarray) and result.shape[0] == n


@ABUSE
@given(shape=ODD_SHAPES, bad=BAD_KINDS)
def test_euler_family_wrong_input_names_the_argument(shape: tuple[int, ...], bad: Any) -> None:
    good_q = np.array([[1.0, 0.0, 0.0, 0.0]] * 2)
    cases = [
        ("q", lambda v: adsim.euler(v), (4,)),
        ("angles", lambda v: adsim.quaternion_from_euler(v), (3,)),
        ("covariance", lambda v: adsim.euler_covariance(good_q, v), None),
        ("q_est", lambda v: adsim.attitude_error(good_q, v), (4,)),
    ]
    for name, call, single in cases:
        if single is not None and shape == single:
            continue  # a single row is a valid input
        for value in (np.ones(shape), bad):
            kind, e = outcome(lambda: call(value))
            if kind == "error":
                assert isinstance(e, (ValueError, TypeError)), (name, e)
                assert name in str(e), (name, str(e))
            else:
                # Only a shape numpy broadcasts to a valid one may pass, never a wrong kind.
                assert value is not bad, (name, "accepted", bad)


@ABUSE
@given(data=st.data(), n=st.integers(1, 6))
def test_euler_non_contiguous_equals_copy(data: st.DataObject, n: int) -> None:
    q = data.draw(unit_quaternions(n))
    np.testing.assert_array_equal(adsim.euler(q), adsim.euler(non_contiguous(q)))
    angles = adsim.euler(q)
    np.testing.assert_array_equal(
        adsim.quaternion_from_euler(angles), adsim.quaternion_from_euler(non_contiguous(angles))
    )


# --- reference models -------------------------------------------------------------------------


@ABUSE
@given(lat=any_floats(), lon=any_floats(), h=any_floats(), year=any_floats())
def test_igrf_and_gravity_any_floats(lat: float, lon: float, h: float, year: float) -> None:
    kind, b = outcome(lambda: adsim.igrf(lat, lon, h, year))
    if kind == "ok":
        assert b.shape == (3,)
        assert np.all(np.isfinite(b)), (lat, lon, h, year, b)
    kind, g = outcome(lambda: adsim.gravity(lat, h))
    if kind == "ok":
        assert np.all(np.isfinite(np.asarray(g, dtype=float)))


@ABUSE
@given(n=st.integers(0, 5), m=st.integers(0, 5), bad=BAD_KINDS)
def test_igrf_mismatched_or_wrong_arguments(n: int, m: int, bad: Any) -> None:
    lat = np.full(n, 10.0)
    lon = np.full(m, 20.0)
    kind, e = outcome(lambda: adsim.igrf(lat, lon, 0.0, 2020.5))
    if n != m and n != 1 and m != 1:
        assert kind == "error", (n, m)
    for name, args in (
        ("lat", (bad, 0.0, 0.0, 2020.5)),
        ("lon", (0.0, bad, 0.0, 2020.5)),
        ("height", (0.0, 0.0, bad, 2020.5)),
        ("time", (0.0, 0.0, 0.0, bad)),
    ):
        kind, e = outcome(lambda: adsim.igrf(*args))
        assert kind == "error", (name, bad)
        assert name in str(e), (name, str(e))


# --- calibration ------------------------------------------------------------------------------


@ABUSE
@given(n=st.integers(0, 40), data=st.data())
def test_calibrate_any_floats(n: int, data: st.DataObject) -> None:
    samples = data.draw(shaped((n, 3), any_floats()))
    reference = data.draw(st.one_of(any_floats(), shaped((n,), any_floats())))
    kind, cal = outcome(lambda: adsim.calibrate(samples, reference))
    if kind == "ok":
        assert np.all(np.isfinite(cal.bias)) and np.all(np.isfinite(cal.scale))
        kind, out = outcome(lambda: cal.apply(samples))
        if kind == "ok":
            assert out.shape == (n, 3)


@ABUSE
@given(shape=ODD_SHAPES, bad=BAD_KINDS)
def test_calibrate_wrong_input_names_the_argument(shape: tuple[int, ...], bad: Any) -> None:
    for name, call in (
        ("samples", lambda v: adsim.calibrate(v, 50000.0)),
        ("reference", lambda v: adsim.calibrate(np.ones((40, 3)), v)),
        ("sigma", lambda v: adsim.calibrate(np.ones((40, 3)), 50000.0, sigma=v)),
    ):
        kind, e = outcome(lambda: call(bad))
        assert kind == "error", (name, bad)
        assert isinstance(e, (TypeError, ValueError)) and name in str(e), (name, str(e))
    if shape != (40, 3):
        kind, e = outcome(lambda: adsim.calibrate(np.ones(shape), 50000.0))
        assert kind == "error" and "samples" in str(e), (shape, str(e))


@ABUSE
@given(model=st.text(max_size=8), sensor=st.text(max_size=8))
def test_calibrate_unknown_names(model: str, sensor: str) -> None:
    samples = np.random.default_rng(1).normal(0, 1, (60, 3)) * 50000.0
    kind, e = outcome(lambda: adsim.calibrate(samples, 50000.0, model=model, sensor=sensor))  # type: ignore[arg-type]
    valid_model = model in ("auto", "full", "scale", "bias", "planar", "horizontal")
    valid_sensor = sensor in ("mag", "accel")
    if not (valid_model and valid_sensor):
        assert kind == "error"
        assert ("model" in str(e)) or ("sensor" in str(e)), str(e)


# --- the gyro-aided filter --------------------------------------------------------------------


@ABUSE
@given(n=st.integers(0, 30), data=st.data(), mode=st.sampled_from(["filter", "smoother"]))
def test_track_any_floats(n: int, data: st.DataObject, mode: str) -> None:
    t = np.sort(data.draw(shaped((n,), finite_floats(0, 100))))
    gyro = data.draw(shaped((n, 3), any_floats()))
    accel = data.draw(shaped((n, 3), any_floats()))
    mag = data.draw(shaped((n, 3), any_floats()))
    kind, tr = outcome(lambda: adsim.track(t, gyro, accel, mag, mode=mode))  # type: ignore[arg-type]
    if kind == "ok":
        assert tr.q.shape == (n, 4)


@ABUSE
@given(shape=ODD_SHAPES, bad=BAD_KINDS)
def test_track_wrong_input_names_the_argument(shape: tuple[int, ...], bad: Any) -> None:
    n = 10
    t = np.arange(n) * 0.05
    v = np.tile([0.0, 0.0, -9.8], (n, 1))
    m = np.tile([20000.0, 0.0, 10000.0], (n, 1))
    for name, make in (
        ("t", lambda x: (x, v, v, m)),
        ("gyro", lambda x: (t, x, v, m)),
        ("accel", lambda x: (t, v, x, m)),
        ("mag", lambda x: (t, v, v, x)),
    ):
        for value in (bad, np.ones(shape)):
            kind, e = outcome(lambda: adsim.track(*make(value)))
            assert kind == "error", (name, value)
            assert name in str(e), (name, str(e))
    kind, e = outcome(lambda: adsim.track(t, v, v, m, mag_reference=bad))
    assert kind == "error" and "mag_reference" in str(e), str(e)


def test_track_non_contiguous_equals_copy() -> None:
    n = 400
    rng = np.random.default_rng(3)
    t = np.arange(n) * 0.05
    gyro = rng.normal(0, 0.01, (n, 3))
    accel = np.tile([0.0, 0.0, -9.8], (n, 1)) + rng.normal(0, 0.01, (n, 3))
    mag = np.tile([20000.0, 0.0, 10000.0], (n, 1)) + rng.normal(0, 50, (n, 3))
    a = adsim.track(t, gyro, accel, mag)
    b = adsim.track(non_contiguous(t[:, None])[:, 0], non_contiguous(gyro), non_contiguous(accel), np.asfortranarray(mag))
    np.testing.assert_array_equal(a.q, b.q)


# --- decoders and files -----------------------------------------------------------------------

DECODERS = [adsim.Hmr2300Decoder, adsim.Imu400Decoder, adsim.Z12Decoder]


@ABUSE
@given(chunks=st.lists(st.binary(max_size=600), max_size=12), which=st.integers(0, 2))
def test_decoders_any_bytes(chunks: list[bytes], which: int) -> None:
    decoder = DECODERS[which]()
    for chunk in chunks:
        kind, frames = outcome(lambda: decoder.feed(chunk))
        assert kind == "ok", frames
    kind, frames = outcome(decoder.finish)
    assert kind == "ok", frames
    assert isinstance(decoder.stats, dict)


@ABUSE
@given(bad=st.sampled_from([None, 12, 1.5, "text", ["a"], memoryview(b"ab")]))
def test_decoders_wrong_argument_kind(bad: Any) -> None:
    for cls in DECODERS:
        try:
            cls().feed(bad)
        except (TypeError, ValueError):
            continue
        except BaseException as e:  # noqa: BLE001
            pytest.fail(f"{cls.__name__}.feed({bad!r}) raised {type(e).__name__}: {e}")
        # Bytes-like objects (memoryview) may be accepted.
        assert isinstance(bad, memoryview), (cls.__name__, bad)


@ABUSE
@given(content=st.binary(max_size=4096), prefix=st.sampled_from([b"", b"\x89MCAP0\r\n", b"{"]))
def test_files_of_any_bytes(tmp_path_factory: pytest.TempPathFactory, content: bytes, prefix: bytes) -> None:
    path = tmp_path_factory.mktemp("abuse") / "x.bin"
    path.write_bytes(prefix + content)
    for call in (
        lambda: adsim.read_run(path),
        lambda: adsim.load_calibration(path),
        lambda: adsim.attitude(path),
    ):
        try:
            call()
        except (ValueError, TypeError, OSError, adsim.AdsimError) as e:
            assert str(e).strip()
        except BaseException as e:  # noqa: BLE001
            pytest.fail(f"{type(e).__name__} escaped on a {len(content)}-byte file: {e!r}")
