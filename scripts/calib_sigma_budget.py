"""The attitude σ budget of a calibrated run: which term makes the calibrated roll, pitch and
heading σ that `adsim attitude --cal` reports.

    .venv/bin/python scripts/calib_sigma_budget.py --adsim target/opt-test/adsim RUN.mcap CAL.json

Each calibration term (bias, scale factors, non-orthogonality of each sensor) is carried into the
attitude σ through the cal.json covariance; the reference field's error (IGRF vs local,
`--reference-sigma-nt`) and the sensors' noise are added by the attitude solver. The budget runs
`adsim attitude --estimator quest` once with every term off (noise only, reference σ 0), then once
per term with only that term on, and prints each term's share as the root of its variance
increase (first order: the shares add in quadrature to the total, printed last beside the
reported mean σ). Where the run has a truth, the rms error is printed beside it.
"""

from __future__ import annotations

import argparse
import copy
import json
import math
import re
import subprocess
import sys
import tempfile
from pathlib import Path

SENSORS = ("magnetometer", "accelerometer")
GROUPS = (("bias", range(0, 3)), ("scale", range(3, 6)), ("non-orthogonality", range(6, 9)))
ANGLES = ("roll", "pitch", "heading")


def mean_sigma(adsim: str, run: Path, cal: Path, reference_sigma_nt: float) -> tuple[list[float], list[float]]:
    """The calibrated mean σ and rms error (nan without truth) of roll, pitch and heading."""
    done = subprocess.run(
        [adsim, "attitude", str(run), "--cal", str(cal), "--estimator", "quest",
         "--reference-sigma-nt", f"{reference_sigma_nt:g}"],
        capture_output=True, text=True, check=False)
    if done.returncode != 0:
        sys.exit(f"adsim attitude failed: {done.stderr.strip()[-300:]}")
    m = re.search(r"^\s*calibrated\s+([0-9.]+)\s+([0-9.]+)\s+([0-9.]+)", done.stdout, re.M)
    if m is None:
        sys.exit("no calibrated mean sigma in adsim attitude's output")
    sigma = [float(x) for x in m.groups()]
    rms = [math.nan] * 3
    table = done.stdout.split("error against truth", 1)
    if len(table) == 2:
        cal_part = table[1].split("\n  calibrated", 1)
        if len(cal_part) == 2:
            for k, angle in enumerate(ANGLES):
                r = re.search(rf"{angle}\s+([0-9.]+)", cal_part[1])
                if r:
                    rms[k] = float(r.group(1))
    return sigma, rms


def with_only(cal: dict, keep: set[tuple[str, int]]) -> dict:
    """The calibration with every covariance row/column zeroed except those in `keep`."""
    out = copy.deepcopy(cal)
    for sensor in SENSORS:
        s = out.get(sensor)
        if s is None:
            continue
        cov = s["covariance"]
        for i in range(9):
            for j in range(9):
                if (sensor, i) not in keep or (sensor, j) not in keep:
                    cov[i][j] = 0.0
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--adsim", default="target/opt-test/adsim")
    ap.add_argument("--reference-sigma-nt", type=float, default=150.0, help="as adsim attitude's")
    ap.add_argument("run", type=Path)
    ap.add_argument("cal", type=Path)
    args = ap.parse_args()
    cal = json.loads(args.cal.read_text())
    with tempfile.TemporaryDirectory(prefix="adsim-budget-") as tmp:
        def run_with(c: dict, ref: float) -> tuple[list[float], list[float]]:
            p = Path(tmp) / "cal.json"
            p.write_text(json.dumps(c))
            return mean_sigma(args.adsim, args.run, p, ref)

        floor, _ = run_with(with_only(cal, set()), 0.0)
        rows: list[tuple[str, list[float]]] = [("noise (sensors, dynamics)", floor)]
        for sensor in SENSORS:
            if sensor not in cal:
                continue
            for name, idx in GROUPS:
                s, _ = run_with(with_only(cal, {(sensor, i) for i in idx}), 0.0)
                rows.append((f"{sensor[:5]} {name}", [math.sqrt(max(a * a - b * b, 0.0)) for a, b in zip(s, floor)]))
        s, _ = run_with(with_only(cal, set()), args.reference_sigma_nt)
        rows.append((f"reference field ({args.reference_sigma_nt:g} nT)",
                     [math.sqrt(max(a * a - b * b, 0.0)) for a, b in zip(s, floor)]))
        total, rms = mean_sigma(args.adsim, args.run, args.cal, args.reference_sigma_nt)
    print(f"{'mean σ term (deg)':30} {'roll':>7} {'pitch':>7} {'heading':>7}")
    for name, v in rows:
        print(f"{name:30} " + " ".join(f"{x:7.3f}" for x in v))
    rss = [math.sqrt(sum(v[k] ** 2 for _, v in rows)) for k in range(3)]
    print(f"{'root-sum-square of the terms':30} " + " ".join(f"{x:7.3f}" for x in rss))
    print(f"{'reported mean σ':30} " + " ".join(f"{x:7.3f}" for x in total))
    if all(math.isfinite(x) for x in rms):
        print(f"{'rms error against truth':30} " + " ".join(f"{x:7.3f}" for x in rms))
    return 0


if __name__ == "__main__":
    sys.exit(main())
