"""adsim.calibrate on synthetic data with known truth, and cal.json round trips.

The distortion is written here from the model of docs/calibration.md §1.1 (not with adsim):
m = S T h + o with T = [[1, 0, 0], [sin rho, cos rho, 0], [sin lam, sin phi cos lam, cos phi cos lam]].
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import adsim

FIELD_NT = 23044.56  # |IGRF| at INPE, 2011
NOISE_NT = 7.0  # HMR2300 resolution class
# the paper's magnetometer bias (Table 1, mG -> nT), with scale factors and angles of a real part
TRUE_BIAS_NT = np.array([-2593.094, 261.724, -3346.204])
TRUE_SCALE = np.array([1.00047, 0.99929, 1.01])
TRUE_ANGLES_RAD = np.array([0.004, -0.006, 0.003])  # rho, phi, lambda
# estimates must lie within this many of their own standard deviations of the truth (a
# 4.5-sigma band: a false failure about once in 10^5 per parameter)
N_SIGMA = 4.5


def t_matrix(angles: np.ndarray) -> np.ndarray:
    rho, phi, lam = angles
    return np.array(
        [
            [1.0, 0.0, 0.0],
            [np.sin(rho), np.cos(rho), 0.0],
            [np.sin(lam), np.sin(phi) * np.cos(lam), np.cos(phi) * np.cos(lam)],
        ]
    )


def distort(h: np.ndarray, bias, scale, angles) -> np.ndarray:
    return h @ (np.diag(scale) @ t_matrix(angles)).T + bias


def sphere(n: int, rng: np.random.Generator) -> np.ndarray:
    u = rng.normal(size=(n, 3))
    return u / np.linalg.norm(u, axis=1, keepdims=True)


def synthetic(n: int, seed: int, noise: float = NOISE_NT):
    rng = np.random.default_rng(seed)
    h = FIELD_NT * sphere(n, rng)
    m = distort(h, TRUE_BIAS_NT, TRUE_SCALE, TRUE_ANGLES_RAD) + noise * rng.normal(size=(n, 3))
    return h, m


def test_full_calibration_recovers_the_truth_within_its_sigma() -> None:
    _, m = synthetic(3000, seed=1)
    cal = adsim.calibrate(m, FIELD_NT, sigma=NOISE_NT, model="full", sensor="mag")
    assert cal.model == "full"
    assert cal.sensor == "mag"
    assert all(np.all(v) for v in cal.estimated.values())
    for est, std, truth in [
        (cal.bias, cal.bias_std, TRUE_BIAS_NT),
        (cal.scale, cal.scale_std, TRUE_SCALE),
        (cal.misalignment, cal.misalignment_std, TRUE_ANGLES_RAD),
    ]:
        assert est.shape == (3,)
        assert np.all(std > 0)
        assert np.all(np.abs(est - truth) < N_SIGMA * std), (est, truth, std)
    # the Cramer-Rao order of magnitude for a full sphere: sd(bias) ~ sigma * sqrt(3/N)
    assert np.all(cal.bias_std < 3 * NOISE_NT * np.sqrt(3 / 3000))
    assert cal.covariance.shape == (9, 9)
    assert np.allclose(np.sqrt(np.diag(cal.covariance))[:3], cal.bias_std)
    assert cal.samples == 3000
    assert cal.residual_after["std"] < 1.5 * NOISE_NT < cal.residual_before["std"]


def test_apply_inverts_the_distortion() -> None:
    h, m = synthetic(2000, seed=2, noise=0.0)
    cal = adsim.calibrate(m, FIELD_NT, model="full")
    corrected = cal.apply(m)
    assert corrected.shape == (2000, 3)
    # noise-free data: the calibrated field is the true one (the frame of §1.1 is the sensor's)
    assert np.max(np.abs(corrected - h)) < 1e-3
    assert np.allclose(cal.apply(m[0]), corrected[0])


def test_auto_model_on_level_yaw_only_data_holds_what_it_cannot_see() -> None:
    # a car on a flat road: the sensor only turns about its z axis
    rng = np.random.default_rng(3)
    n = 3000
    yaw = rng.uniform(0, 2 * np.pi, n)
    inclination = np.radians(-36.0)  # INPE
    horizontal, vertical = FIELD_NT * np.cos(inclination), -FIELD_NT * np.sin(inclination)
    h = np.stack([horizontal * np.cos(yaw), -horizontal * np.sin(yaw), -vertical * np.ones(n)], axis=1)
    m = distort(h, TRUE_BIAS_NT, TRUE_SCALE, TRUE_ANGLES_RAD) + NOISE_NT * rng.normal(size=(n, 3))
    cal = adsim.calibrate(m, FIELD_NT, sigma=NOISE_NT, inclination_deg=-36.0)
    estimated = np.concatenate([cal.estimated[k] for k in ("bias", "scale", "misalignment")])
    assert cal.model != "full"
    assert 0 < estimated.sum() < 9
    assert cal.held_because == "not-supported"
    # the horizontal bias is still determined
    assert np.all(np.abs(cal.bias[:2] - TRUE_BIAS_NT[:2]) < N_SIGMA * cal.bias_std[:2])


def test_accelerometer_calibration_against_gravity() -> None:
    rng = np.random.default_rng(4)
    g = 9.7864
    bias = np.array([0.3503, -0.1962, -0.0322])  # the paper's Table 2, g -> m/s^2
    scale = np.array([1.002, 0.998, 1.0])
    poses = sphere(60, rng)
    f = np.repeat(g * poses, 40, axis=0)
    m = distort(f, bias, scale, np.zeros(3)) + 0.01 * rng.normal(size=f.shape)
    cal = adsim.calibrate(m, g, sigma=0.01, model="scale", sensor="accel")
    assert cal.sensor == "accel"
    assert cal.unit == "m/s2"
    assert np.all(np.abs(cal.bias - bias) < N_SIGMA * cal.bias_std)
    assert np.all(np.abs(cal.scale - scale) < N_SIGMA * cal.scale_std)
    assert not np.any(cal.estimated["misalignment"])


def test_per_sample_reference_and_sigma() -> None:
    _, m = synthetic(2000, seed=5)
    per = adsim.calibrate(m, np.full(2000, FIELD_NT), sigma=np.full(2000, NOISE_NT), model="full")
    const = adsim.calibrate(m, FIELD_NT, sigma=NOISE_NT, model="full")
    assert np.allclose(per.bias, const.bias, atol=1e-6)


def test_save_load_round_trip_is_exact(tmp_path: Path) -> None:
    _, m = synthetic(1500, seed=6)
    mag = adsim.calibrate(m, FIELD_NT, sigma=NOISE_NT, model="full")
    path = tmp_path / "cal.json"
    adsim.save_calibration(path, magnetometer=mag)
    loaded = adsim.load_calibration(path)
    assert loaded.version == 1
    assert loaded.accelerometer is None
    back = loaded.magnetometer
    assert back is not None
    for name in ["bias", "bias_std", "scale", "scale_std", "misalignment", "misalignment_std", "covariance"]:
        assert np.array_equal(getattr(back, name), getattr(mag, name)), name
    # writing what was read gives the same bytes
    again = tmp_path / "again.json"
    loaded.save(again)
    assert again.read_bytes() == path.read_bytes()
    # the file is the documented cal.json
    doc = json.loads(path.read_text())
    assert doc["version"] == 1 and doc["magnetometer"]["unit"] == "nT"
    assert len(doc["magnetometer"]["covariance"]) == 9


def test_units_of_a_file_in_milligauss(tmp_path: Path) -> None:
    _, m = synthetic(1500, seed=7)
    mag = adsim.calibrate(m, FIELD_NT, model="full")
    doc = json.loads(mag.to_json())
    k = 100.0  # 1 mG = 100 nT
    doc["unit"] = "mG"
    for key in ["bias", "bias_std"]:
        doc[key] = [v / k for v in doc[key]]
    doc["covariance"] = [[v / (k if i < 3 else 1) / (k if j < 3 else 1) for j, v in enumerate(row)]
                         for i, row in enumerate(doc["covariance"])]
    for key in ["residual_before", "residual_after"]:
        for stat in ["mean", "std", "max_abs"]:
            doc[key][stat] /= k
    doc["reference"]["magnitude"] /= k
    path = tmp_path / "mg.json"
    path.write_text(json.dumps({"version": 1, "magnetometer": doc}))
    back = adsim.load_calibration(path).magnetometer
    assert back is not None and back.unit == "mG"
    assert np.allclose(back.bias, mag.bias, rtol=1e-12)
    assert np.allclose(back.apply(m), mag.apply(m), rtol=1e-12)


def test_calibrate_errors(tmp_path: Path) -> None:
    _, m = synthetic(500, seed=8)
    with pytest.raises(ValueError, match=r"samples: expected an array of shape \(N, 3\)"):
        adsim.calibrate(m[:, :2], FIELD_NT)
    with pytest.raises(ValueError, match="reference"):
        adsim.calibrate(m, np.ones(3))
    with pytest.raises(ValueError, match="model"):
        adsim.calibrate(m, FIELD_NT, model="ellipse")
    with pytest.raises(ValueError, match="sensor"):
        adsim.calibrate(m, FIELD_NT, sensor="gyro")
    with pytest.raises(adsim.CalibrationError, match="too few"):
        adsim.calibrate(m[:10], FIELD_NT)
    bad = m.copy()
    bad[17, 1] = np.nan
    with pytest.raises(adsim.CalibrationError):
        adsim.calibrate(bad, FIELD_NT)
    with pytest.raises(TypeError):
        adsim.calibrate(m.astype(complex), FIELD_NT)
    with pytest.raises(FileNotFoundError):
        adsim.load_calibration(tmp_path / "missing.json")
    cut = tmp_path / "cut.json"
    good = tmp_path / "good.json"
    adsim.save_calibration(good, magnetometer=adsim.calibrate(m, FIELD_NT, model="bias"))
    cut.write_bytes(good.read_bytes()[:200])
    with pytest.raises(adsim.CalibrationError, match="cut.json"):
        adsim.load_calibration(cut)
    with pytest.raises(ValueError):
        adsim.save_calibration(tmp_path / "none.json")
    mag = adsim.calibrate(m, FIELD_NT, model="bias")
    with pytest.raises(ValueError, match="accelerometer"):
        adsim.save_calibration(tmp_path / "x.json", accelerometer=mag)


def test_same_calibration_as_the_cli_and_its_file_round_trips(adsim_cli: Path, tmp_path: Path) -> None:
    from conftest import run_cli

    _, m = synthetic(1500, seed=9)
    data = tmp_path / "mag.csv"
    with data.open("w") as f:
        f.write("x,y,z\n")
        for row in m:
            f.write(",".join(repr(float(v)) for v in row) + "\n")
    cli_file = tmp_path / "cli.json"
    run_cli(adsim_cli, "calibrate", data, "--reference-magnitude", repr(FIELD_NT), "--sigma", "7",
            "--model", "full", "-o", cli_file)
    loaded = adsim.load_calibration(cli_file)
    cli = loaded.magnetometer
    assert cli is not None
    py = adsim.calibrate(m, FIELD_NT, sigma=NOISE_NT, model="full")
    # the same solver on the same numbers
    for name in ["bias", "scale", "misalignment", "bias_std", "scale_std", "misalignment_std"]:
        assert np.allclose(getattr(py, name), getattr(cli, name), rtol=1e-12, atol=0), name
    # a file the CLI wrote comes back byte for byte
    again = tmp_path / "again.json"
    loaded.save(again)
    assert again.read_bytes() == cli_file.read_bytes()


def test_priors_of_held_parameters_enter_the_covariance() -> None:
    _, m = synthetic(2000, seed=10)
    loose = adsim.calibrate(m, FIELD_NT, sigma=NOISE_NT, model="bias", scale_prior_std=0.02)
    tight = adsim.calibrate(m, FIELD_NT, sigma=NOISE_NT, model="bias", scale_prior_std=0.002)
    # the held scale factors' prior is a consider term of the bias: a tighter prior, a smaller sigma
    assert np.all(tight.bias_std < loose.bias_std)
    assert np.allclose(loose.scale_std, 0.02) and np.allclose(tight.scale_std, 0.002)
    for bad in [dict(scale_prior_std=0.0), dict(bias_prior_std=-1.0), dict(support_ratio=np.nan)]:
        with pytest.raises(ValueError):
            adsim.calibrate(m, FIELD_NT, **bad)  # type: ignore[arg-type]
