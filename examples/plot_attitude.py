"""Calibrate the sample street run and plot its attitude raw and calibrated, like Figures 5 and 6
of the INPE experiment: roll, pitch and heading from uncalibrated and calibrated sensors, and
their difference (raw minus calibrated).

    .venv/bin/python examples/plot_attitude.py [RUN.mcap] [-o attitude.png]

RUN defaults to data/sample-street.mcap (`adsim simulate -o run.mcap` makes another). The
calibration is `adsim.calibrate_run`, the one `adsim calibrate RUN.mcap` does (magnetometer against
|IGRF-14| at each sample's GPS position, accelerometer against WGS-84 gravity on static intervals); the attitude is QUEST with the paper's weights
(0.625 magnetometer / 0.375 accelerometer), epoch by epoch, exactly as `adsim attitude`.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import adsim  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
AXES = ("roll", "pitch", "heading")


def calibrate(run: adsim.Run) -> adsim.CalibrationFile:
    # the same calibration as `adsim calibrate RUN.mcap`: magnetometer against |IGRF| per sample
    # (the planar model rejected when the accelerometer shows tilt), accelerometer against
    # gravity on static intervals, or on a level road its bias from the magnetometer-
    # accelerometer dot product
    calibration, notes = adsim.calibrate_run(run)
    for note in notes:
        print(f"note: {note}", file=sys.stderr)
    return calibration


def wrap_deg(a: np.ndarray) -> np.ndarray:
    return (a + 180.0) % 360.0 - 180.0


def break_wraps(angle_deg: np.ndarray) -> np.ndarray:
    """Heading with NaN where it wraps through 0/360, so the plot draws no vertical line."""
    out = angle_deg.astype(float).copy()
    out[1:][np.abs(np.diff(angle_deg)) > 180.0] = np.nan
    return out


def plot(result: adsim.RunAttitude, out: Path, title: str) -> None:
    assert result.calibrated is not None
    t_ns = result.epochs.log_time_ns
    seconds_of_day = (t_ns % 86_400_000_000_000) / 1e9
    raw, cal = result.uncalibrated.euler_deg, result.calibrated.euler_deg
    raw_std, cal_std = result.uncalibrated.euler_std_deg, result.calibrated.euler_std_deg
    fig, axes = plt.subplots(3, 2, figsize=(13, 8.5), sharex=True, constrained_layout=True)
    for i, name in enumerate(AXES):
        ax = axes[i, 0]
        show = break_wraps if name == "heading" else (lambda a: a)
        ax.plot(seconds_of_day, show(raw[:, i]), lw=0.8, color="tab:red", label="uncalibrated")
        ax.plot(seconds_of_day, show(cal[:, i]), lw=0.8, color="tab:blue", label="calibrated")
        ax.fill_between(seconds_of_day, cal[:, i] - 3 * cal_std[:, i], cal[:, i] + 3 * cal_std[:, i],
                        color="tab:blue", alpha=0.2, lw=0, label="calibrated ±3σ")
        ax.set_ylabel(f"{name} (deg)")
        ax.grid(alpha=0.3)
        diff = wrap_deg(raw[:, i] - cal[:, i]) if name == "heading" else raw[:, i] - cal[:, i]
        ax = axes[i, 1]
        ax.plot(seconds_of_day, diff, lw=0.8, color="k")
        ax.fill_between(seconds_of_day, -3 * raw_std[:, i], 3 * raw_std[:, i], color="0.6", alpha=0.3, lw=0,
                        label="±3σ of the uncalibrated solution")
        ax.set_ylabel(f"{name}: raw − calibrated (deg)")
        ax.grid(alpha=0.3)
    axes[0, 0].legend(loc="best", fontsize=8)
    axes[0, 1].legend(loc="best", fontsize=8)
    axes[0, 0].set_title("attitude (Figure 5)")
    axes[0, 1].set_title("raw minus calibrated (Figure 6)")
    for ax in axes[2]:
        ax.set_xlabel("time of day (s, UTC)")
    fig.suptitle(title, fontsize=10)
    fig.savefig(out, dpi=110)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run", nargs="?", type=Path, default=REPO / "data" / "sample-street.mcap")
    parser.add_argument("-o", "--output", type=Path, default=Path("attitude.png"))
    args = parser.parse_args()
    if not args.run.exists():
        sys.exit(f"{args.run}: no such run (give a path; `adsim simulate -o run.mcap` makes one)")
    run = adsim.read_run(args.run)
    print(run)
    calibration = calibrate(run)
    mag = calibration.magnetometer
    assert mag is not None
    print(f"magnetometer: model {mag.model}, bias {np.round(mag.bias, 1)} ± {np.round(mag.bias_std, 1)} nT")
    if calibration.accelerometer is not None:
        acc = calibration.accelerometer
        print(f"accelerometer: model {acc.model}, bias {np.round(acc.bias, 4)} ± {np.round(acc.bias_std, 4)} m/s^2")
    result = adsim.attitude(run, calibration)
    assert result.calibrated is not None
    diff = result.uncalibrated.euler_deg - result.calibrated.euler_deg
    diff[:, 2] = wrap_deg(diff[:, 2])
    for i, name in enumerate(AXES):
        print(f"raw - calibrated {name:8s}: {diff[:, i].min():6.2f} .. {diff[:, i].max():6.2f} deg")
    plot(result, args.output, f"{args.run.name}: {len(result)} epochs, magnetometer model {mag.model}")
    print(f"wrote {args.output}")


if __name__ == "__main__":
    main()
