"""The run jobs from Python: adsim.attitude's gyro-aided estimator against `adsim attitude` and
against adsim.track on the same inputs, /attitude/filtered through adsim.read_run, and
adsim.info against `adsim info --format json`."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

import adsim
from conftest import run_cli

# `adsim attitude -o x.csv` prints the filtered quaternion with 9 decimals
CSV_Q = 0.5e-9 + 1e-12


@pytest.fixture(scope="module")
def slew(adsim_cli: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """60 s of the slewing, spinning table, and its calibration."""
    d = tmp_path_factory.mktemp("slew")
    run, cal = d / "slew.mcap", d / "cal.json"
    run_cli(adsim_cli, "simulate", "--scenario", "table-slew", "--seed", "2", "--duration", "60", "-o", run)
    run_cli(adsim_cli, "calibrate", run, "-o", cal)
    return run, cal


def test_attitude_cli_and_track_give_the_same_filtered_attitude(
    adsim_cli: Path, slew: tuple[Path, Path], tmp_path: Path
) -> None:
    run, cal = slew
    result = adsim.attitude(run, cal)
    assert result.estimator == "filter"
    f, inputs, setup = result.filtered, result.filter_inputs, result.filter_setup
    assert f is not None and inputs is not None and setup is not None
    assert len(f) == len(result) > 1000 and np.all(f.valid)
    # The CLI's CSV: the same epochs, the same quaternions (to its 9 decimals).
    out = tmp_path / "att.csv"
    run_cli(adsim_cli, "attitude", run, "--cal", cal, "-o", out)
    with out.open() as fh:
        rows = list(csv.DictReader(fh))
    assert np.array_equal(f.log_time_ns, [int(r["t_ns"]) for r in rows])
    cli_q = np.array([[float(r[f"filt_q{c}"]) for c in "wxyz"] for r in rows])
    assert np.max(np.abs(cli_q - f.q)) <= CSV_Q
    # adsim.track on what the filter was given, with its set-up: the same attitude.
    track = adsim.track(
        inputs.t_s, inputs.gyro_rps, inputs.accel_mps2, inputs.mag_nt, mode="filter", **setup
    )
    assert np.max(np.abs(track.q - f.q)) < 1e-12
    assert np.max(np.abs(track.covariance - f.covariance)) < 1e-15
    assert np.array_equal(track.rejected_mag, f.rejected_mag)
    # The set-up carries the magnetometer's delay behind the gyro and its jitter: on the
    # slewing table the filter without them is another filter.
    assert setup["mag_delay_sigma"] > 0 and setup["mag_timing_jitter"] > 0
    undelayed = adsim.track(
        inputs.t_s, inputs.gyro_rps, inputs.accel_mps2, inputs.mag_nt, mode="filter",
        **{**setup, "mag_delay_sigma": 0.0, "mag_timing_jitter": 0.0},
    )
    assert np.max(np.abs(undelayed.covariance - f.covariance)) > 1e-9
    smoothed = adsim.attitude(run, cal, estimator="smoother")
    assert smoothed.filtered is not None
    back = adsim.track(
        inputs.t_s, inputs.gyro_rps, inputs.accel_mps2, inputs.mag_nt, mode="smoother", **setup
    )
    assert np.max(np.abs(back.q - smoothed.filtered.q)) < 1e-12
    # QUEST is unchanged by the estimator, and "quest" has no filtered attitude.
    quest = adsim.attitude(run, cal, estimator="quest")
    assert quest.filtered is None and quest.filter_setup is None
    assert quest.calibrated is not None and result.calibrated is not None
    assert np.array_equal(quest.calibrated.q, result.calibrated.q)


def test_track_on_the_filter_inputs_of_a_braking_car_needs_the_reference_sigma(
    adsim_cli: Path, tmp_path: Path
) -> None:
    """A car that brakes and corners: the filter is given the specific force with the
    acceleration from the GPS velocity removed, and that acceleration's sigma; track on the
    inputs gives the filtered attitude only with the sigma column."""
    run, cal = tmp_path / "car.mcap", tmp_path / "cal.json"
    run_cli(adsim_cli, "simulate", "--scenario", "street-dynamic", "--seed", "3", "--duration", "60", "-o", run)
    run_cli(adsim_cli, "calibrate", run, "-o", cal, "--force")
    result = adsim.attitude(run, cal, estimator="filter")
    f, inputs, setup = result.filtered, result.filter_inputs, result.filter_setup
    assert f is not None and inputs is not None and setup is not None
    sigma = inputs.accel_reference_sigma_mps2
    assert sigma.shape == (len(f),) and np.all(sigma >= 0) and np.count_nonzero(sigma) > 100
    args = (inputs.t_s, inputs.gyro_rps, inputs.accel_mps2, inputs.mag_nt)
    track = adsim.track(*args, mode="filter", accel_reference_sigma=sigma, **setup)
    assert np.max(np.abs(track.q - f.q)) < 1e-12
    assert np.max(np.abs(track.covariance - f.covariance)) < 1e-15
    without = adsim.track(*args, mode="filter", **setup)
    assert np.max(np.abs(without.covariance - f.covariance)) > 1e-9
    with pytest.raises(ValueError, match="accel_reference_sigma"):
        adsim.track(*args, accel_reference_sigma=-sigma - 1.0, **setup)
    with pytest.raises(ValueError, match="accel_reference_sigma"):
        adsim.track(*args, accel_reference_sigma=sigma[:-1], **setup)


def test_estimator_errors(slew: tuple[Path, Path]) -> None:
    run, _ = slew
    assert adsim.attitude(run).estimator == "quest"
    with pytest.raises(ValueError, match="needs a calibration"):
        adsim.attitude(run, estimator="filter")
    with pytest.raises(ValueError, match="estimator"):
        adsim.attitude(run, estimator="kalman")  # type: ignore[arg-type]


def test_filtered_channel_reads_back_and_info_matches_the_cli(
    adsim_cli: Path, slew: tuple[Path, Path], tmp_path: Path
) -> None:
    run, cal = slew
    copy = tmp_path / "with-attitude.mcap"
    run_cli(adsim_cli, "attitude", run, "--cal", cal, "-o", copy)
    r = adsim.read_run(copy)
    result = adsim.attitude(run, cal)
    assert result.filtered is not None
    ch = r.attitude_filtered
    assert len(ch) == len(result.filtered)
    assert np.array_equal(ch.log_time_ns, result.filtered.log_time_ns)
    assert np.allclose(ch.q, result.filtered.q, atol=1e-15, rtol=0)
    assert np.all(np.isnan(ch.loss))
    assert np.array_equal(ch.mag_rejected, result.filtered.rejected_mag)
    assert not np.any(r.attitude_calibrated.accel_rejected)
    info = adsim.info(copy)
    cli = json.loads(run_cli(adsim_cli, "info", copy, "--format", "json"))
    assert info.pop("read_errors") == []
    assert info == cli
    by_topic = {c["topic"]: c for c in info["channels"]}
    assert by_topic["/attitude/filtered"]["messages"] == len(ch)
    assert by_topic["/attitude/filtered"]["schema"] == "adsim.Attitude"
    assert adsim.info(adsim.read_run(copy), max_gaps=0)["channels"][0]["largest_gaps"] == []
    with pytest.raises(ValueError, match="receive_jitter"):
        adsim.info(copy, receive_jitter=-1.0)
    with pytest.raises(FileNotFoundError):
        adsim.info(tmp_path / "missing.mcap")


def test_the_reference_sigma_is_per_axis_unless_one_sigma_is_given(slew: tuple[Path, Path]) -> None:
    run, cal = slew
    per_axis = adsim.attitude(run, cal, estimator="quest").calibrated
    iso = adsim.attitude(run, cal, estimator="quest", reference_sigma_nt=92.9).calibrated
    same = adsim.attitude(
        run, cal, estimator="quest", reference_sigma_ned_nt=(92.9, 92.9, 92.9)
    ).calibrated
    explicit = adsim.attitude(
        run, cal, estimator="quest", reference_sigma_ned_nt=(87.0, 73.0, 114.0)
    ).calibrated
    assert per_axis is not None and iso is not None and same is not None and explicit is not None
    # one sigma on every axis, given either way, is the same covariance
    assert np.max(np.abs(iso.covariance - same.covariance)) < 1e-18
    # the default is 87 / 73 / 114 nT N/E/D, and differs from the isotropic 92.9 nT
    assert np.array_equal(per_axis.covariance, explicit.covariance)
    assert np.max(np.abs(per_axis.euler_std_deg - iso.euler_std_deg)) > 1e-3
    assert np.array_equal(per_axis.q, iso.q)
    with pytest.raises(ValueError, match="not both"):
        adsim.attitude(run, cal, reference_sigma_nt=92.9, reference_sigma_ned_nt=(1.0, 2.0, 3.0))
    with pytest.raises(ValueError, match="reference_sigma_ned_nt"):
        adsim.attitude(run, cal, reference_sigma_ned_nt=(87.0, -1.0, 114.0))
    cal_default, _ = adsim.calibrate_run(run)
    cal_iso, _ = adsim.calibrate_run(run, reference_sigma_nt=92.9)
    assert cal_iso.magnetometer is not None and cal_default.magnetometer is not None
    sigma_iso = json.loads(cal_iso.magnetometer.to_json())["reference"]["sigma"]
    sigma_default = json.loads(cal_default.magnetometer.to_json())["reference"]["sigma"]
    assert sigma_iso == pytest.approx(92.9)
    # the magnitude's sigma is the per-axis sigma projected on the field (96 nT at INPE)
    assert 93.0 < sigma_default < 100.0
