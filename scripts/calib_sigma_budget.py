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

With `--realized` (simulated runs: the run's `truth_calibration.json` attachment), each term's
*realized* share is printed beside its σ: the rms over the epochs of the change in the
calibrated attitude error when that term's parameters are replaced by their truth (the other
estimates left as fitted), and the error left with the whole calibration true (the reference
field's anomaly, noise and dynamics). Over many seeds, the mean of (realized / σ)² of a term
is 1 when its σ is honest; one run's ratio is one draw.

`--realized` also prints the whole calibration's share, realized against σ: the rms over the
epochs of (error as calibrated − error with every parameter true) beside the σ the calibration
adds to the floor (the reported mean σ against the σ with the calibration's covariance zeroed,
the reference field kept), and the correlation of that share with the error left with every
parameter true (anomaly, noise, dynamics), uncentred (about zero, not about their means: a
calibrated run's error is mostly one constant). The attitude σ adds the two as independent; a
negative correlation over many seeds means the calibration absorbs part of what the floor
counts (the magnitude and the m·f steps are fitted against the same IGRF field whose error the
reference σ carries), and the sum of the two σ is then larger than the error they make together.
"""

from __future__ import annotations

import argparse
import copy
import csv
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


def mean_sigma(adsim: str, run: Path, cal: Path, reference_args: list[str]) -> tuple[list[float], list[float]]:
    """The calibrated mean σ and rms error (nan without truth) of roll, pitch and heading, with
    `reference_args` (the reference σ's options of `adsim attitude`; [] for its default)."""
    done = subprocess.run(
        [adsim, "attitude", str(run), "--cal", str(cal), "--estimator", "quest", *reference_args],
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


def realized_errors(adsim: str, run: Path, cal: Path, out: Path) -> dict[str, list[float]]:
    """The calibrated roll, pitch and heading errors (deg) of each epoch, from the CSV."""
    done = subprocess.run(
        [adsim, "attitude", str(run), "--cal", str(cal), "--estimator", "quest", "-o", str(out)],
        capture_output=True, text=True, check=False)
    if done.returncode != 0:
        sys.exit(f"adsim attitude failed: {done.stderr.strip()[-300:]}")
    with open(out) as f:
        rows = list(csv.DictReader(f))
    return {a: [float(r[f"cal_err_{a}_deg"]) for r in rows] for a in ANGLES}


def truth_of(run: Path) -> dict:
    """The run's true calibration: its `truth_calibration.json` attachment, or for a file cut
    with `head -c` (no summary, no attachment) its `/truth/calibration` message."""
    from mcap.reader import make_reader

    with open(run, "rb") as f:
        try:
            for att in make_reader(f).iter_attachments():
                if att.name == "truth_calibration.json":
                    return json.loads(att.data)
        except Exception:  # a cut file: no summary to find attachments by
            pass
    from mcap.records import Channel, Message
    from mcap.stream_reader import StreamReader

    channel_id = None
    with open(run, "rb") as f:
        try:
            for record in StreamReader(f, skip_magic=False).records:
                if isinstance(record, Channel) and record.topic == "/truth/calibration":
                    channel_id = record.id
                elif isinstance(record, Message) and record.channel_id == channel_id:
                    return json.loads(record.data)
        except Exception:  # the cut's last, partial record
            pass
    sys.exit(f"{run}: no true calibration (not a simulated run, or cut before /truth/calibration)")


def with_truth(cal: dict, truth: dict, replace: set[tuple[str, int]]) -> dict:
    """The calibration with the parameters in `replace` set to their truth."""
    out = copy.deepcopy(cal)
    for sensor, i in replace:
        s, t = out.get(sensor), truth[sensor]
        if s is None:
            continue
        group, k = [("bias", "bias"), ("scale", "scale"), ("misalignment_rad", "misalignment_rad")][i // 3], i % 3
        s[group[0]][k] = t[group[1]][k]
    return out


def rms_diff(a: list[float], b: list[float]) -> float:
    d = [x - y for x, y in zip(a, b) if math.isfinite(x) and math.isfinite(y)]
    return math.sqrt(sum(x * x for x in d) / len(d)) if d else math.nan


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
    # not given: adsim's default (adsim_core::geomag::IGRF_GROUND_RESIDUAL_68_NT per N/E/D axis,
    # IGRF against the ground; 92.9 nT on every axis before the per-axis σ)
    ap.add_argument("--reference-sigma-nt", type=float, help="as adsim attitude's (one σ on every axis)")
    ap.add_argument("--reference-sigma-ned-nt", help="as adsim attitude's (N,E,D)")
    ap.add_argument("--realized", action="store_true",
                    help="also each term's realized error share against the run's truth")
    ap.add_argument("run", type=Path)
    ap.add_argument("cal", type=Path)
    args = ap.parse_args()
    cal = json.loads(args.cal.read_text())
    reference: list[str] = []
    label = "adsim's default"
    if args.reference_sigma_nt is not None:
        reference, label = ["--reference-sigma-nt", f"{args.reference_sigma_nt:g}"], f"{args.reference_sigma_nt:g} nT"
    elif args.reference_sigma_ned_nt is not None:
        reference, label = ["--reference-sigma-ned-nt", args.reference_sigma_ned_nt], f"{args.reference_sigma_ned_nt} nT N,E,D"
    exact = ["--reference-sigma-nt", "0"]
    with tempfile.TemporaryDirectory(prefix="adsim-budget-") as tmp:
        def run_with(c: dict, ref: list[str]) -> tuple[list[float], list[float]]:
            p = Path(tmp) / "cal.json"
            p.write_text(json.dumps(c))
            return mean_sigma(args.adsim, args.run, p, ref)

        floor, _ = run_with(with_only(cal, set()), exact)
        rows: list[tuple[str, list[float]]] = [("noise (sensors, dynamics)", floor)]
        for sensor in SENSORS:
            if sensor not in cal:
                continue
            for name, idx in GROUPS:
                s, _ = run_with(with_only(cal, {(sensor, i) for i in idx}), exact)
                rows.append((f"{sensor[:5]} {name}", [math.sqrt(max(a * a - b * b, 0.0)) for a, b in zip(s, floor)]))
        s, _ = run_with(with_only(cal, set()), reference)
        floor_with_reference = s
        rows.append((f"reference field ({label})",
                     [math.sqrt(max(a * a - b * b, 0.0)) for a, b in zip(s, floor)]))
        total, rms = mean_sigma(args.adsim, args.run, args.cal, reference)
        realized: dict[str, list[float]] = {}
        if args.realized:
            truth = truth_of(args.run)
            csv_path = Path(tmp) / "att.csv"
            base = realized_errors(args.adsim, args.run, args.cal, csv_path)

            def realized_with(replace: set[tuple[str, int]]) -> dict[str, list[float]]:
                p = Path(tmp) / "cal-truth.json"
                p.write_text(json.dumps(with_truth(cal, truth, replace)))
                return realized_errors(args.adsim, args.run, p, csv_path)

            every = {(s, i) for s in SENSORS if s in cal for i in range(9)}
            true_all = realized_with(every)
            whole = whole_calibration_share(base, true_all)
            realized[rows[0][0]] = [math.sqrt(sum(x * x for x in true_all[a]) / len(true_all[a])) for a in ANGLES]
            for sensor in SENSORS:
                if sensor not in cal:
                    continue
                for name, idx in GROUPS:
                    e = realized_with({(sensor, i) for i in idx})
                    realized[f"{sensor[:5]} {name}"] = [rms_diff(base[a], e[a]) for a in ANGLES]
    head = f"{'mean σ term (deg)':30} {'roll':>7} {'pitch':>7} {'heading':>7}"
    if realized:
        head += f"   {'realized (deg)':>23}"
    print(head)
    for name, v in rows:
        line = f"{name:30} " + " ".join(f"{x:7.3f}" for x in v)
        if name in realized:
            line += "   " + " ".join(f"{x:7.3f}" for x in realized[name])
        elif realized and name.startswith("reference"):
            line += "   (in the first row's realized: with every parameter true)"
        print(line)
    rss = [math.sqrt(sum(v[k] ** 2 for _, v in rows)) for k in range(3)]
    print(f"{'root-sum-square of the terms':30} " + " ".join(f"{x:7.3f}" for x in rss))
    print(f"{'reported mean σ':30} " + " ".join(f"{x:7.3f}" for x in total))
    if all(math.isfinite(x) for x in rms):
        print(f"{'rms error against truth':30} " + " ".join(f"{x:7.3f}" for x in rms))
    if realized:
        share_sigma = [math.sqrt(max(t * t - f * f, 0.0)) for t, f in zip(total, floor_with_reference)]
        print(f"{'calibration share: σ':30} " + " ".join(f"{x:7.3f}" for x in share_sigma))
        print(f"{'calibration share: realized':30} " + " ".join(f"{x:7.3f}" for x, _ in whole))
        print(f"{'  its correlation with the rest':30} " + " ".join(f"{c:+7.2f}" for _, c in whole))
    return 0


def whole_calibration_share(base: dict[str, list[float]],
                            true_all: dict[str, list[float]]) -> list[tuple[float, float]]:
    """Per angle: the rms of (calibrated error − error with every parameter true), and the
    correlation over the epochs of that difference with the error with every parameter true."""
    out = []
    for a in ANGLES:
        pairs = [(x - y, y) for x, y in zip(base[a], true_all[a]) if math.isfinite(x) and math.isfinite(y)]
        if not pairs:
            out.append((math.nan, math.nan))
            continue
        n = len(pairs)
        dd = sum(d * d for d, _ in pairs) / n
        ee = sum(e * e for _, e in pairs) / n
        de = sum(d * e for d, e in pairs) / n
        out.append((math.sqrt(dd), de / math.sqrt(dd * ee) if dd > 0 and ee > 0 else math.nan))
    return out


if __name__ == "__main__":
    sys.exit(main())
