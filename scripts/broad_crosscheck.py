#!/usr/bin/env python3
"""Independent check of the BROAD numbers that crates/adsim-core/tests/broad.rs measures.

Recomputes the raw-magnetometer QUEST column and the accelerometer-only inclination of the table
in tests/data/broad/README.md with scipy instead of adsim, and entirely in BROAD's own frames
(IMU body frame, optical ENU reference, BROAD's error formulas from its broad_utils.py applied to
opt_quat as given): no ENU→NED/FRD conversion is involved, so agreement checks that conversion,
the decoding of the subset and adsim's QUEST together. For two observations the weighted Wahba
problem has one optimum, so scipy's SVD solution (Rotation.align_vectors) and QUEST must agree to
rounding; the table's 0.01° rounding sets the tolerance.

    python scripts/broad_crosscheck.py
"""

import pathlib
import re
import struct
import sys

import numpy as np
from scipy.spatial.transform import Rotation

ROOT = pathlib.Path(__file__).resolve().parent.parent
DATA = ROOT / "tests" / "data" / "broad"
TRIALS = {
    "02": "02_undisturbed_slow_rotation_B",
    "07": "07_undisturbed_fast_rotation_B",
    "15": "15_undisturbed_fast_translation_A",
}
WEIGHT_ACC, WEIGHT_MAG = 0.375, 0.625  # the paper's weights, as in the Rust test
MIN_STATIC_RUN = 100
# README values are rounded to 0.01°; allow the rounding of both sides.
TOL_DEG = 0.011


def load(name: str) -> np.ndarray:
    b = (DATA / f"{name}.f64").read_bytes()
    if b[:8] != b"BROADF64":
        raise SystemExit(f"{name}: bad magic")
    version, cols, rows, _k, _r, _fs = struct.unpack("<IIQIId", b[8:40])
    if version != 1 or cols != 15:
        raise SystemExit(f"{name}: version {version}, {cols} columns")
    return np.frombuffer(b[40:], "<f8").reshape(rows, cols)


def static_runs(movement: np.ndarray) -> list[np.ndarray]:
    idx = np.flatnonzero(~movement)
    runs = np.split(idx, np.flatnonzero(np.diff(idx) > 1) + 1)
    return [r for r in runs if len(r) >= MIN_STATIC_RUN]


def broad_errors(q_est_xyzw: np.ndarray, q_opt_xyzw: np.ndarray) -> np.ndarray:
    """BROAD's total, heading, inclination errors (rad) of e = q_est ⊗ q_opt⁻¹ (earth frame)."""
    e = (Rotation.from_quat(q_est_xyzw) * Rotation.from_quat(q_opt_xyzw).inv()).as_quat()
    w, z = np.abs(e[:, 3]), np.abs(e[:, 2])
    return np.stack(
        [
            2 * np.arccos(np.clip(w, 0, 1)),
            2 * np.arctan(z / w),
            2 * np.arccos(np.clip(np.sqrt(w**2 + z**2), 0, 1)),
        ]
    )


def trial_numbers(d: np.ndarray) -> tuple[np.ndarray, float]:
    acc, mag, q = d[:, 1:4], d[:, 4:7], d[:, 10:14]
    movement = d[:, 14] > 0.5
    truth = ~np.isnan(q[:, 0])
    q_xyzw = q[:, [1, 2, 3, 0]]
    static = np.concatenate(static_runs(movement))
    static = static[truth[static]]
    r_static = Rotation.from_quat(q_xyzw[static])
    mag_ref_enu = r_static.apply(mag[static]).mean(axis=0)
    up = np.array([0.0, 0.0, 1.0])  # specific force at rest, ENU
    sel = np.flatnonzero(movement & truth)
    q_est = np.empty((len(sel), 4))
    for j, k in enumerate(sel):
        r, _ = Rotation.align_vectors(
            [up, mag_ref_enu / np.linalg.norm(mag_ref_enu)],
            [acc[k] / np.linalg.norm(acc[k]), mag[k] / np.linalg.norm(mag[k])],
            weights=[WEIGHT_ACC, WEIGHT_MAG],
        )
        q_est[j] = r.as_quat()
    rmse = np.degrees(np.sqrt(np.mean(broad_errors(q_est, q_xyzw[sel]) ** 2, axis=1)))
    f_enu = Rotation.from_quat(q_xyzw[sel]).apply(acc[sel])
    tilt = np.arctan2(np.hypot(f_enu[:, 0], f_enu[:, 1]), f_enu[:, 2])
    return rmse, float(np.degrees(np.sqrt(np.mean(tilt**2))))


def readme_table() -> dict[str, tuple[list[float], float]]:
    out = {}
    for line in (DATA / "README.md").read_text().splitlines():
        m = re.match(r"\| (\d\d) [a-z ]+\| ([\d. /]+) \| [\d. /]+ \| ([\d.]+) \|", line)
        if m:
            out[m.group(1)] = ([float(x) for x in m.group(2).split("/")], float(m.group(3)))
    return out


def main() -> None:
    table = readme_table()
    if sorted(table) != sorted(TRIALS):
        raise SystemExit(f"README results table not found or incomplete: {sorted(table)}")
    failed = False
    for key, name in TRIALS.items():
        rmse, acc_only = trial_numbers(load(name))
        want, want_acc = table[key]
        ok = np.all(np.abs(rmse - want) <= TOL_DEG) and abs(acc_only - want_acc) <= TOL_DEG
        failed |= not ok
        print(
            f"{name}: scipy {rmse[0]:.2f} / {rmse[1]:.2f} / {rmse[2]:.2f}, acc-only {acc_only:.2f}; "
            f"README (adsim) {want[0]:.2f} / {want[1]:.2f} / {want[2]:.2f}, {want_acc:.2f}: "
            f"{'agree' if ok else 'DISAGREE'}"
        )
    sys.exit(1 if failed else 0)


if __name__ == "__main__":
    main()
