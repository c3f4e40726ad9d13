"""``adsim.live`` against emulated devices: ``adsim emulate`` plays the HMR2300, IMU400 and Z-12
on pseudo-terminals (paced at their baud rates, answering set-up and polls); the session gives
epochs while it records, stops cleanly, and the run file holds what the epochs said."""

from __future__ import annotations

import subprocess
import threading
import time
from pathlib import Path

import numpy as np
import pytest

import adsim

pytestmark = pytest.mark.skipif(
    not Path("/dev/ptmx").exists(), reason="needs pseudo-terminals (/dev/ptmx)"
)

SITE = (-23.2, -45.86, 610.0)


def start_emulator(cli: Path, ports: Path) -> tuple[subprocess.Popen[str], threading.Thread]:
    """``adsim emulate`` with links in ``ports``; returns once the three ports exist. At 1x: the
    logger stamps with host time, so only then are the gyro rates those of the host's clock."""
    proc = subprocess.Popen(
        [str(cli), "emulate", "--scenario", "table", "--seed", "3", "--speed", "1", "--link", str(ports)],
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
    )
    assert proc.stdout is not None
    seen = 0
    deadline = time.monotonic() + 30
    while seen < 3 and time.monotonic() < deadline:
        line = proc.stdout.readline()
        if not line:
            break
        if len(line.split()) >= 2:
            seen += 1
    assert seen == 3, "the emulator did not announce its three ports"
    out = proc.stdout
    drain = threading.Thread(target=lambda: [None for _ in out], daemon=True)
    drain.start()
    return proc, drain


@pytest.fixture()
def emulated(adsim_cli: Path, tmp_path: Path):
    ports = tmp_path / "ports"
    proc, drain = start_emulator(adsim_cli, ports)
    yield ports
    proc.terminate()
    proc.wait(timeout=10)
    drain.join(timeout=10)
    assert proc.stdout is not None
    proc.stdout.close()


def wrap180(a: np.ndarray) -> np.ndarray:
    return (a + 180.0) % 360.0 - 180.0


def test_live_gives_epochs_while_it_records_and_the_run_holds_them(
    emulated: Path, table_run: Path, tmp_path: Path
) -> None:
    # A calibration of the emulated world (seed 3), so the filter and the calibrated QUEST agree.
    cal, _notes = adsim.calibrate_run(table_run)
    out = tmp_path / "live.mcap"
    ticks = 0
    done = threading.Event()

    def ticker() -> None:
        nonlocal ticks
        while not done.is_set():
            ticks += 1
            time.sleep(0.001)

    t = threading.Thread(target=ticker)
    t.start()
    epochs = []
    try:
        with adsim.live(
            mag=emulated / "mag",
            imu=emulated / "imu",
            gps=emulated / "gps",
            output=out,
            calibration=cal,
            site=SITE,
        ) as session:
            assert session.output == out
            ticks_before = ticks
            for e in session:
                epochs.append(e)
                if len(epochs) >= 100:
                    break
            # The loop waited without the GIL: the other thread ran meanwhile.
            assert ticks - ticks_before > 100
            summary = session.stop()
            assert session.stop() == summary, "stop is idempotent"
    finally:
        done.set()
        t.join()

    # Epochs at the IMU poll rate (20 Hz), in order (two packets of one read share its time).
    t_ns = np.array([e.t_ns for e in epochs])
    dt = np.diff(t_ns) / 1e9
    assert (dt >= 0).all()
    assert abs(np.median(dt) - 0.05) < 0.01, np.median(dt)
    assert epochs[0].t == pytest.approx(t_ns[0] * 1e-9)

    for e in epochs:
        for a in (e.uncalibrated, e.calibrated):
            assert a is not None
            assert np.linalg.norm(a.q) == pytest.approx(1.0, abs=1e-12) and a.q[0] >= 0
            np.testing.assert_allclose(
                adsim.euler(a.q, degrees=True), [a.roll_deg, a.pitch_deg, a.heading_deg], atol=1e-9
            )
            assert (a.std_deg > 0).all() and a.covariance.shape == (3, 3)
    filtered = [e for e in epochs if e.filtered is not None]
    assert len(filtered) >= 90, f"{len(filtered)} filtered epochs of {len(epochs)}"
    assert all(e.best is e.filtered or e.best == e.filtered for e in filtered)

    # After a second of convergence the filter agrees with the calibrated QUEST within their σ.
    late = filtered[20:]
    f = np.array([[e.filtered.roll_deg, e.filtered.pitch_deg, e.filtered.heading_deg] for e in late])
    c = np.array([[e.calibrated.roll_deg, e.calibrated.pitch_deg, e.calibrated.heading_deg] for e in late])
    sf = np.array([e.filtered.std_deg for e in late])
    sc = np.array([e.calibrated.std_deg for e in late])
    z = np.abs(wrap180(f - c)) / np.hypot(sf, sc)
    assert np.mean(z < 3.0) > 0.95, (np.abs(wrap180(f - c)).max(axis=0), np.median(sf, axis=0))

    # The run: complete, with every epoch's attitude as handed out.
    run = adsim.read_run(out)
    assert run.truncated is None
    assert len(run.mag) > 0 and len(run.imu) > 0
    unc = run.attitude_uncalibrated
    # two epochs can share a log time (two IMU packets in one read): each is one of the file's there
    by_t: dict[int, list[np.ndarray]] = {}
    for t_ns, euler in zip(unc.log_time_ns.tolist(), unc.euler_deg):
        by_t.setdefault(t_ns, []).append(euler)
    for e in epochs:
        assert e.t_ns in by_t
        handed = [e.uncalibrated.roll_deg, e.uncalibrated.pitch_deg, e.uncalibrated.heading_deg]
        assert any(np.allclose(stored, handed, rtol=1e-7, atol=0) for stored in by_t[e.t_ns]), (
            e.t_ns,
            handed,
            by_t[e.t_ns],
        )
    assert summary["attitudes"]["filtered"] >= len(filtered)
    assert summary["attitudes"]["calibrated"] == len(run.attitude_calibrated)
    assert summary["reason"] == "stopped from Python"
    assert summary["decode_errors"] == {"mag": 0, "imu": 0, "gps": 0}
    messages = [message for _t, _level, _name, message in run.log]
    assert any(m.endswith(": opened") for m in messages), messages
    assert messages[-1] == "run ended: stopped from Python", messages[-3:]


def test_a_port_that_never_opens_raises_and_writes_no_run(tmp_path: Path) -> None:
    missing = tmp_path / "no-such-dir" / "ttyUSB9"
    out = tmp_path / "never.mcap"
    started = time.monotonic()
    with pytest.raises(adsim.AdsimError, match="not opened within the open timeout of 0.5 s") as e:
        adsim.live(mag=missing, output=out, open_timeout=0.5)
    assert str(missing) in str(e.value)
    assert time.monotonic() - started < 10
    assert not out.exists()


def test_bad_arguments_are_value_errors(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="no ports"):
        adsim.live(output=tmp_path / "x.mcap")
    with pytest.raises(ValueError, match="given twice"):
        adsim.live(mag="/dev/null", imu="/dev/null", output=tmp_path / "x.mcap")
    with pytest.raises(ValueError, match="open_timeout"):
        adsim.live(mag="/dev/null", output=tmp_path / "x.mcap", open_timeout=0)


def test_ports_given_without_a_role_are_detected(emulated: Path, tmp_path: Path) -> None:
    out = tmp_path / "detected.mcap"
    # The magnetometer and the IMU by probing (as ``adsim live PORT PORT``), the GPS by role.
    with adsim.live(
        gps=emulated / "gps",
        detect=[emulated / "imu", emulated / "mag"],
        output=out,
        site=SITE,
    ) as session:
        epochs = []
        for e in session:
            epochs.append(e)
            if len(epochs) >= 20:
                break
        summary = session.stop()
    assert len(epochs) == 20
    messages = [message for _t, _level, _name, message in adsim.read_run(out).log]
    found = [m for m in messages if "HMR2300" in m or "IMU400" in m]
    assert any(str(emulated / "mag") in m for m in found), messages
    assert any(str(emulated / "imu") in m for m in found), messages
    assert summary["decode_errors"] == {"mag": 0, "imu": 0, "gps": 0}
