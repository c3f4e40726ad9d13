"""adsim.track (gyro-aided filter and smoother) on synthetic motion whose truth scipy makes.

The truth is integrated by scipy (Rotation.from_rotvec), not by adsim; the gyro reports the rate
of the interval that its sample closes, the accelerometer the specific force (0, 0, -g) in NED
seen in the body, the magnetometer a dipped field at 50 Hz (NaN rows between) with noise.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import adsim

G = 9.80665
FIELD_NED = np.array([18_000.0, 1_500.0, -14_000.0])  # nT, southern hemisphere-like dip
RATE_HZ = 100.0
# Attitude error bounds (deg) for the noise below: a few times the filter's own sigma.
FILTER_RMS_DEG = 1.5
# The smoother uses the whole run: at least as good as the filter, with margin for noise.
SMOOTHER_NOT_WORSE = 1.05


def to_scipy(q_wxyz: np.ndarray) -> Rotation:
    return Rotation.from_quat(np.asarray(q_wxyz)[..., [1, 2, 3, 0]])


def synthetic(seed: int = 1, duration_s: float = 60.0, bias=(0.01, -0.02, 0.015)):
    rng = np.random.default_rng(seed)
    n = int(duration_s * RATE_HZ)
    t = np.arange(n) / RATE_HZ
    dt = 1.0 / RATE_HZ
    # Smooth motion: slews about every axis up to ~40 deg/s, heading through +-180 deg.
    omega = np.stack(
        [
            0.5 * np.sin(2 * np.pi * t / 7.0),
            0.4 * np.sin(2 * np.pi * t / 11.0 + 1.0),
            0.7 * np.sin(2 * np.pi * t / 13.0 + 0.5),
        ],
        axis=1,
    )
    omega[: int(3 * RATE_HZ)] = 0.0  # at rest at the start
    rot = [Rotation.from_euler("ZYX", [30.0, 5.0, -3.0], degrees=True)]
    for k in range(1, n):
        rot.append(rot[-1] * Rotation.from_rotvec(omega[k - 1] * dt))
    truth = Rotation.concatenate(rot)
    gyro = np.vstack([omega[:1], omega[:-1]]) + np.asarray(bias)
    gyro += 0.002 * rng.normal(size=gyro.shape)
    accel = truth.inv().apply(np.array([0.0, 0.0, -G])) + 0.05 * rng.normal(size=(n, 3))
    mag = truth.inv().apply(FIELD_NED) + 150.0 * rng.normal(size=(n, 3))
    mag[np.arange(n) % 2 == 1] = np.nan  # 50 Hz
    q_true = truth.as_quat()[:, [3, 0, 1, 2]]
    return t, gyro, accel, mag, q_true


def error_deg(q_est: np.ndarray, q_true: np.ndarray) -> np.ndarray:
    return np.degrees((to_scipy(q_est).inv() * to_scipy(q_true)).magnitude())


@pytest.mark.parametrize("reference", [None, FIELD_NED])
def test_filter_and_smoother_follow_the_truth(reference):
    t, gyro, accel, mag, q_true = synthetic()
    f = adsim.track(t, gyro, accel, mag, mag_reference=reference)
    s = adsim.track(t, gyro, accel, mag, mag_reference=reference, mode="smoother")
    assert f.q.shape == (len(t), 4) and f.covariance.shape == (len(t), 3, 3)
    assert f.gyro_bias.shape == (len(t), 3) and f.rejected_mag.dtype == np.bool_
    ok = ~np.isnan(f.q[:, 0])
    assert ok[2:].all(), "initialises on the first accelerometer + magnetometer pair"
    # Without a reference the heading is magnetic north: compare after removing the offset.
    e_true = to_scipy(q_true[ok])
    rms = []
    for tr in (f, s):
        est = to_scipy(tr.q[ok])
        if reference is None:
            d = (est * e_true.inv()).as_rotvec()
            offset = Rotation.from_rotvec(np.outer(np.full(ok.sum(), 1.0), [0, 0, np.median(d[:, 2])]))
            est = offset.inv() * est
        err = np.degrees((est.inv() * e_true).magnitude())
        rms.append(float(np.sqrt(np.mean(err[int(10 * RATE_HZ) :] ** 2))))
    assert rms[0] < FILTER_RMS_DEG, rms
    assert rms[1] <= SMOOTHER_NOT_WORSE * rms[0], rms
    # The bias is learnt (the rest and the motion make it observable).
    assert np.allclose(f.gyro_bias[-1], [0.01, -0.02, 0.015], atol=0.003)
    # Covariances are symmetric and positive.
    c = f.covariance[ok]
    assert np.allclose(c, np.swapaxes(c, 1, 2))
    assert (np.linalg.eigvalsh(c) > 0).all()


def test_magnetic_disturbance_is_rejected_and_spares_tilt():
    t, gyro, accel, mag, q_true = synthetic(seed=2)
    disturbed = mag.copy()
    span = (t > 30) & (t < 40)
    disturbed[span] += np.array([40_000.0, -30_000.0, 20_000.0])  # a magnet near the sensor
    clean = adsim.track(t, gyro, accel, mag)
    dist = adsim.track(t, gyro, accel, disturbed)
    has_mag = span & ~np.isnan(mag[:, 0])
    assert dist.rejected_mag[has_mag].mean() > 0.95
    assert not clean.rejected_mag[has_mag].any()

    def tilt(q):
        z = to_scipy(q).apply([0.0, 0.0, 1.0], inverse=True)  # down in the body
        return z

    diff = np.degrees(np.arccos(np.clip(np.sum(tilt(clean.q[span]) * tilt(dist.q[span]), axis=1), -1, 1)))
    assert diff.max() < 0.05


def test_nan_rows_and_gap_are_skipped_not_errors():
    t, gyro, accel, mag, _ = synthetic(seed=3, duration_s=30.0)
    gyro[500:510] = np.nan
    accel[700] = np.nan
    gap = (t > 15) & (t < 20)  # the IMU is unplugged for 5 s; the magnetometer goes on
    gyro[gap] = np.nan
    accel[gap] = np.nan
    tr = adsim.track(t, gyro, accel, mag)
    after = np.flatnonzero(t > 20.5)
    assert not np.isnan(tr.q[after]).any(), "re-initialised after the gap"


def test_bad_arguments_raise_value_error():
    t, gyro, accel, mag, _ = synthetic(duration_s=5.0)
    with pytest.raises(ValueError, match="mode"):
        adsim.track(t, gyro, accel, mag, mode="kalman")
    with pytest.raises(ValueError, match="t"):
        adsim.track(t[::-1].copy(), gyro, accel, mag)
    with pytest.raises(ValueError, match="gyro"):
        adsim.track(t, gyro[:-1], accel, mag)
    with pytest.raises(ValueError, match="mag_reference"):
        adsim.track(t, gyro, accel, mag, mag_reference=[0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="accel_sigma"):
        adsim.track(t, gyro, accel, mag, accel_sigma=-1.0)
    with pytest.raises(ValueError, match="mag_constant_cov"):
        adsim.track(t, gyro, accel, mag, mag_constant_cov=np.eye(3))
    with pytest.raises(ValueError, match="constant_errors.accel"):
        adsim.track(t, gyro, accel, mag, accel_constant_cov=-np.eye(12))


def test_constant_errors_raise_the_sigma_not_the_error():
    """A constant error of the field's direction carried as consider states: the sigma no longer
    shrinks below it as the filter averages, as it does with the white noise alone."""
    t, gyro, accel, mag, q_true = synthetic(seed=5, duration_s=60.0)
    plain = adsim.track(t, gyro, accel, mag, mag_reference=FIELD_NED, mag_sigma=0.005)
    cov = np.zeros((12, 12))
    cov[:3, :3] = np.eye(3) * np.radians(1.0) ** 2  # a 1 deg constant offset of the unit vector
    carried = adsim.track(
        t, gyro, accel, mag, mag_reference=FIELD_NED, mag_sigma=0.005, mag_constant_cov=cov
    )
    late = t > 30
    sd = lambda tr: np.degrees(np.sqrt(np.trace(tr.covariance[late], axis1=1, axis2=2))).mean()
    assert sd(carried) > 1.5 * sd(plain), (sd(carried), sd(plain))
    assert sd(carried) > 0.5
    # the estimate itself stays as good: the data have no such offset
    assert np.sqrt(np.mean(error_deg(carried.q[late], q_true[late]) ** 2)) < 1.0
