#!/usr/bin/env python3
"""Mean z² per angle of the calibrated QUEST and filtered attitude against the truth, over seeds.

For each seed: simulate the run (once; kept in --work, so two binaries can be judged on the
same runs), `adsim calibrate` it, `adsim attitude --cal -o CSV`, and from the CSV's error and σ
columns the mean over epochs of (error / σ)² per angle (roll, pitch, heading). A calibrated
run's error is mostly one constant draw, so the mean over seeds is what says whether the σ is
honest: 1 per angle (3 for the sum) if it is.

    scripts/attitude_z2.py --adsim target/release/adsim --work DIR --label mine \\
        --scenario street --duration 380 --seeds 105-116 [--sim-adsim BIN]

The runs are simulated with --sim-adsim (default: --adsim); the calibrations and CSVs go to
DIR/LABEL/. Prints one row per seed and the means over seeds of z² and of the fraction of
epochs with |error| ≤ 3σ.
"""

from __future__ import annotations

import argparse
import csv
import math
import subprocess
import sys
from pathlib import Path

ANGLES = ("roll", "pitch", "heading")
# CSV columns (error, σ) per estimator and angle: `adsim attitude -o` (names are stable)
COLUMNS = {
    "quest": lambda a: (f"cal_err_{a}_deg", f"cal_{a}_std_deg"),
    "filter": lambda a: (f"filt_err_{a}_deg", f"filt_{a}_std_deg"),
}


def seeds_of(text: str) -> list[int]:
    out: list[int] = []
    for part in text.split(","):
        if "-" in part:
            lo, hi = part.split("-")
            out.extend(range(int(lo), int(hi) + 1))
        elif part:
            out.append(int(part))
    return out


def run(cmd: list[str]) -> None:
    done = subprocess.run(cmd, capture_output=True, text=True)
    if done.returncode != 0:
        sys.exit(f"{' '.join(cmd)}: exit {done.returncode}: {done.stderr.strip()[-300:]}")


def z2_of(csv_path: Path) -> tuple[dict[str, list[float]], dict[str, list[float]]]:
    """Per estimator and angle, the mean over epochs of z² and the fraction of epochs with
    |z| ≤ 3 (NaN where the CSV has none)."""
    sums = {e: [0.0, 0.0, 0.0] for e in COLUMNS}
    within = {e: [0, 0, 0] for e in COLUMNS}
    counts = {e: [0, 0, 0] for e in COLUMNS}
    with csv_path.open() as f:
        for row in csv.DictReader(f):
            for e, cols in COLUMNS.items():
                for k, a in enumerate(ANGLES):
                    err_col, std_col = cols(a)
                    try:
                        err, std = float(row[err_col]), float(row[std_col])
                    except (KeyError, ValueError, TypeError):
                        continue
                    if a == "heading":
                        err = (err + 180.0) % 360.0 - 180.0
                    if math.isfinite(err) and math.isfinite(std) and std > 0.0:
                        sums[e][k] += (err / std) ** 2
                        within[e][k] += abs(err) <= 3.0 * std
                        counts[e][k] += 1

    def per_epoch(x: dict[str, list]) -> dict[str, list[float]]:
        return {e: [s / c if c else math.nan for s, c in zip(x[e], counts[e])] for e in COLUMNS}

    return per_epoch(sums), per_epoch(within)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--adsim", required=True, help="the binary that calibrates and solves")
    ap.add_argument("--sim-adsim", help="the binary that simulates (default: --adsim)")
    ap.add_argument("--work", type=Path, required=True)
    ap.add_argument("--label", default="out", help="subdirectory of --work for this binary's outputs")
    ap.add_argument("--scenario", default="street")
    ap.add_argument("--duration", type=float, default=380.0)
    ap.add_argument("--seeds", default="105-116", help="e.g. 105-116 or 105,106")
    ap.add_argument("--attitude-args", default="", help="extra `adsim attitude` arguments")
    ap.add_argument("--calibrate-args", default="", help="extra `adsim calibrate` arguments")
    args = ap.parse_args()
    sim = args.sim_adsim or args.adsim
    out_dir = args.work / args.label
    out_dir.mkdir(parents=True, exist_ok=True)
    rows = []
    for seed in seeds_of(args.seeds):
        stem = f"{args.scenario}-{args.duration:g}-{seed}"
        mcap = args.work / f"{stem}.mcap"
        if not mcap.exists():
            run([sim, "simulate", "-o", str(mcap), "--scenario", args.scenario, "--seed", str(seed),
                 "--duration", f"{args.duration:g}"])
        cal, att = out_dir / f"{stem}.cal.json", out_dir / f"{stem}.att.csv"
        run([args.adsim, "calibrate", str(mcap), "-o", str(cal), *args.calibrate_args.split()])
        run([args.adsim, "attitude", str(mcap), "--cal", str(cal), "-o", str(att), *args.attitude_args.split()])
        z, w = z2_of(att)
        rows.append((seed, z, w))
        q, f = z["quest"], z["filter"]
        print(f"seed {seed}: quest z² {q[0]:.2f} {q[1]:.2f} {q[2]:.2f}   filter z² {f[0]:.2f} {f[1]:.2f} {f[2]:.2f}",
              flush=True)
    print(f"\n{args.scenario} {args.duration:g} s, {len(rows)} seeds ({args.seeds}), {args.adsim}")
    print("mean over seeds           z² (1 if σ is honest)          within 3σ (0.997 if Gaussian)")
    print("                          roll  pitch heading   sum      roll  pitch heading")
    for e in COLUMNS:
        z = [sum(r[1][e][k] for r in rows) / len(rows) for k in range(3)]
        w = [sum(r[2][e][k] for r in rows) / len(rows) for k in range(3)]
        print(f"  {e:<22} {z[0]:6.2f} {z[1]:6.2f} {z[2]:6.2f} {sum(z):6.2f}    "
              f"{w[0]:6.3f} {w[1]:6.3f} {w[2]:6.3f}")


if __name__ == "__main__":
    main()
