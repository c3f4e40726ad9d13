"""The calibration sweep: simulate -> calibrate -> attitude over scenarios, durations, seeds and
cut files, each checked against the simulator's truth. Prints one row per run and exits 1 if
any row fails.

    .venv/bin/python scripts/calib_sweep.py --adsim target/release/adsim [--jobs 2] [--quick]

Criteria of every run (issue 10, "Tests"), each named in the verdict when it fails:
  rms       calibrated roll, pitch and heading rms <= 1 deg
  x4        heading rms at least 4x smaller than uncalibrated
  3sigma    |error| <= 3 sigma on >= 90 % of the epochs (each angle)
  sigma     mean sigma <= 3x the rms error (each angle). Per run this cannot always hold even
            when sigma is honest: a calibrated run's error is mostly one constant draw e of
            spread sigma, and |e| < sigma/3 happens in 26 % of draws (somewhat fewer where
            per-epoch noise adds to the rms), so with three angles a third to a half of the
            runs fail it by chance. Whether sigma is honest is the ensemble's NEES: the mean
            over seeds, printed in the summary, is 3 for three angles.
  scale     every scale factor (both sensors) within 5 % of its truth
  4sigma    every estimated parameter within 4 sigma of its truth
  split     (uncut runs) the model and the held set of each sensor are the same for the run,
            its first half and its second half (split by time); shown as
            split[sensor model-of-run/first-half/second-half, "held" if only the held sets differ]
  refused   adsim calibrate wrote no calibration (exit code and reason shown)

Informative, not a criterion: `cover` (uncut runs) is the true heading's coverage of the circle
(10° bins) of the run / its first half / its second half, in %: a vehicle's heading geometry is
in its turns, so a half without one cannot determine what the run does (a street run's halves
with one turn each cover 53 %; a half with none covers one or two bins).

The truth of a run comes from its own truth_calibration.json attachment (the uncut file's, for a
cut one). The seeds are not 0, so every run's truth is drawn from the datasheet-class spreads.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import json
import math
import re
import subprocess
import sys
import tempfile
import threading
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from mcap.reader import make_reader
from mcap.writer import Writer

SCENARIOS = ("table", "street")
DURATIONS_S = (120, 300, 380, 600, 1200, 3600)
SEEDS = (1, 2, 3)
# head -c sizes (bytes) of a 600 s run of each scenario (about 8 MB): a few seconds' worth up
# to most of it
CUT_BYTES = (1_000_000, 2_000_000, 4_000_000, 6_000_000)
CUT_OF_DURATION_S = 600
SIMULATE_LOCK = threading.Lock()
ANGLES = ("roll", "pitch", "heading")
SENSORS = ("magnetometer", "accelerometer")


@dataclass
class Row:
    scenario: str
    duration_s: float
    label: str
    models: str = "-/-"
    heading_before: float = math.nan
    heading_after: float = math.nan
    roll: float = math.nan
    pitch: float = math.nan
    nees: float = math.nan
    within_3sigma: float = math.nan
    sigma_over_rms: float = math.nan
    worst_z: float = math.nan
    worst_z_name: str = ""
    worst_scale: float = math.nan
    split: str = ""
    coverage: str = ""
    failures: list[str] = field(default_factory=list)

    def verdict(self) -> str:
        return "PASS" if not self.failures else "FAIL " + ",".join(self.failures)


def run(cmd: list[str]) -> subprocess.CompletedProcess[str]:
    return subprocess.run(cmd, capture_output=True, text=True, check=False)


def truth_of(run_file: Path) -> dict | None:
    with open(run_file, "rb") as f:
        reader = make_reader(f)
        try:
            for att in reader.iter_attachments():
                if att.name == "truth_calibration.json":
                    return json.loads(att.data)
        except Exception:  # a cut file: no summary, no attachment
            pass
    with open(run_file, "rb") as f:
        for _, channel, message in make_reader(f).iter_messages(topics=["/truth/calibration"]):
            return json.loads(message.data)
    return None


def nees_of(attitude_stdout: str) -> float:
    """The calibrated NEES mean of `adsim attitude`'s error table."""
    table = attitude_stdout.split("error against truth", 1)[-1]
    after = table.split("\n  calibrated", 1)
    if len(after) < 2:
        return math.nan
    m = re.search(r"NEES mean\s+([0-9.eE+-]+|nan|inf)", after[1])
    return float(m.group(1)) if m else math.nan


def model_and_held(cal: dict, sensor: str) -> tuple[str, tuple[bool, ...]]:
    s = cal.get(sensor)
    if s is None:
        return "-", ()
    est = s["estimated"]
    return s["model"], tuple(est["bias"]) + tuple(est["scale"]) + tuple(est["misalignment"])


def calibrate(adsim: str, run_file: Path, out: Path) -> tuple[dict | None, str]:
    done = run([adsim, "calibrate", str(run_file), "-o", str(out)])
    if done.returncode != 0 or not out.exists():
        reason = (done.stderr.strip().splitlines() or ["no output"])[-1]
        return None, f"exit {done.returncode}: {reason[:120]}"
    return json.loads(out.read_text()), ""


def heading_coverage(run_file: Path) -> float:
    """Fraction of the heading circle (10° bins) the run's true heading visits."""
    bins: set[int] = set()
    with open(run_file, "rb") as f:
        try:
            for _, _, message in make_reader(f).iter_messages(topics=["/truth/attitude"]):
                bins.add(int(json.loads(message.data)["heading_deg"] // 10.0) % 36)
        except Exception:  # a cut file: what was read so far
            pass
    return len(bins) / 36.0


def split_by_time(run_file: Path, first: Path, second: Path) -> None:
    """The run's messages before / from the middle of its time span, in two run files."""
    with open(run_file, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        mid = (summary.statistics.message_start_time + summary.statistics.message_end_time) // 2
        outs = [open(first, "wb"), open(second, "wb")]
        writers = [Writer(o) for o in outs]
        for w in writers:
            w.start(profile="", library="adsim calib_sweep")
        ids: list[dict[int, int]] = [{}, {}]
        schema_ids: list[dict[int, int]] = [{}, {}]
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            # the truth calibration belongs to both halves
            both = channel.topic == "/truth/calibration"
            for k, w in enumerate(writers):
                if not both and (message.log_time >= mid) != (k == 1):
                    continue
                if channel.id not in ids[k]:
                    sid = 0
                    if schema is not None:
                        if schema.id not in schema_ids[k]:
                            schema_ids[k][schema.id] = w.register_schema(schema.name, schema.encoding, schema.data)
                        sid = schema_ids[k][schema.id]
                    ids[k][channel.id] = w.register_channel(channel.topic, channel.message_encoding, sid, channel.metadata)
                w.add_message(ids[k][channel.id], message.log_time, message.data, message.publish_time, message.sequence)
        for w, o in zip(writers, outs):
            w.finish()
            o.close()


def evaluate(adsim: str, work: Path, scenario: str, duration_s: float, seed: int, cut: int | None) -> Row:
    label = f"seed {seed}" if cut is None else f"seed {seed} cut {cut / 1e6:g}MB"
    row = Row(scenario, duration_s, label)
    base = work / f"{scenario}-{duration_s:g}-{seed}.mcap"
    with SIMULATE_LOCK:
        done = None if base.exists() else run([adsim, "simulate", "-o", str(base), "--scenario", scenario, "--seed", str(seed), "--duration", f"{duration_s:g}"])
    if done is not None and done.returncode != 0:
        row.failures.append("simulate: " + done.stderr.strip()[-100:])
        return row
    truth = truth_of(base)
    run_file = base
    if cut is not None:
        if base.stat().st_size <= cut:
            row.failures.append("cut beyond the file")
            return row
        run_file = work / f"{scenario}-{duration_s:g}-{seed}-cut{cut}.mcap"
        run_file.write_bytes(base.read_bytes()[:cut])  # what `head -c` does
    stem = run_file.with_suffix("")
    cal_path = Path(f"{stem}.cal.json")
    cal, why = calibrate(adsim, run_file, cal_path)
    if cal is None:
        row.failures.append(f"refused ({why})")
        return row
    row.models = "/".join(cal[s]["model"] if s in cal else "-" for s in SENSORS)

    csv = Path(f"{stem}.att.csv")
    done = run([adsim, "attitude", str(run_file), "--cal", str(cal_path), "-o", str(csv)])
    if done.returncode != 0:
        row.failures.append("attitude: " + done.stderr.strip()[-100:])
        return row
    row.nees = nees_of(done.stdout)
    d = np.genfromtxt(csv, delimiter=",", names=True)
    ok = np.isfinite(d["cal_err_heading_deg"]) & np.isfinite(d["err_heading_deg"])
    d = d[ok]
    rms = {a: float(np.sqrt(np.mean(d[f"cal_err_{a}_deg"] ** 2))) for a in ANGLES}
    row.heading_before = float(np.sqrt(np.mean(d["err_heading_deg"] ** 2)))
    row.heading_after, row.roll, row.pitch = rms["heading"], rms["roll"], rms["pitch"]
    within = [float(np.mean(np.abs(d[f"cal_err_{a}_deg"]) <= 3.0 * d[f"cal_{a}_std_deg"])) for a in ANGLES]
    ratios = [float(np.mean(d[f"cal_{a}_std_deg"])) / max(rms[a], 1e-12) for a in ANGLES]
    row.within_3sigma, row.sigma_over_rms = min(within), max(ratios)
    if max(rms.values()) > 1.0:
        row.failures.append("rms")
    if row.heading_before < 4.0 * row.heading_after:
        row.failures.append("x4")
    if row.within_3sigma < 0.90:
        row.failures.append("3sigma")
    if row.sigma_over_rms > 3.0:
        row.failures.append("sigma")

    if truth is None:
        row.failures.append("no truth")
        return row
    worst_z, worst_name, worst_scale = 0.0, "", 0.0
    for sensor in SENSORS:
        t = truth[sensor]
        c = cal.get(sensor) or {
            "bias": [0.0] * 3, "bias_std": [math.inf] * 3, "scale": [1.0] * 3, "scale_std": [math.inf] * 3,
            "misalignment_rad": [0.0] * 3, "misalignment_std_rad": [math.inf] * 3,
            "estimated": {"bias": [False] * 3, "scale": [False] * 3, "misalignment": [False] * 3},
        }
        for i in range(3):
            worst_scale = max(worst_scale, abs(c["scale"][i] / t["scale"][i] - 1.0))
        for group, std, flag in (("bias", "bias_std", "bias"), ("scale", "scale_std", "scale"),
                                 ("misalignment_rad", "misalignment_std_rad", "misalignment")):
            for i, estimated in enumerate(c["estimated"][flag]):
                if not estimated:
                    continue
                z = (c[group][i] - t[group][i]) / c[std][i]
                if abs(z) > abs(worst_z):
                    worst_z, worst_name = z, f"{sensor[:3]} {flag}{'xyz'[i]}"
    row.worst_z, row.worst_z_name, row.worst_scale = worst_z, worst_name, worst_scale
    if worst_scale > 0.05:
        row.failures.append("scale")
    if abs(worst_z) > 4.0:
        row.failures.append("4sigma")

    if cut is None:
        halves = [Path(f"{stem}.first.mcap"), Path(f"{stem}.second.mcap")]
        split_by_time(run_file, *halves)
        row.coverage = "/".join(f"{100 * heading_coverage(r):.0f}" for r in (run_file, *halves))
        choices = [tuple(model_and_held(cal, s) for s in SENSORS)]
        for h in halves:
            hc, why = calibrate(adsim, h, Path(f"{h.with_suffix('')}.cal.json"))
            choices.append(tuple(model_and_held(hc, s) for s in SENSORS) if hc is not None else (("refused", ()),) * 2)
        differ = []
        for k, sensor in enumerate(SENSORS):
            these = [c[k] for c in choices]
            if not these[0] == these[1] == these[2]:
                models = "/".join(m for m, _ in these)
                same_models = these[0][0] == these[1][0] == these[2][0]
                differ.append(f"{sensor[:3]} {models}" + (" held" if same_models else ""))
        row.split = "same" if not differ else "differs"
        if differ:
            row.failures.append(f"split[{'; '.join(differ)}]")
    return row


def print_table(rows: list[Row]) -> None:
    head = (f"{'scenario':8} {'dur_s':>5} {'run':17} {'model mag/acc':15} {'heading rms deg':>16} "
            f"{'roll':>6} {'pitch':>6} {'NEES':>8} {'in3σ':>5} {'σ/rms':>6} {'worst err/σ':>18} "
            f"{'scale':>6} {'split':>6} {'cover %':>9}  verdict")
    print(head)
    print("-" * len(head))
    for r in rows:
        hd = f"{r.heading_before:6.2f} → {r.heading_after:5.2f}"
        wz = f"{r.worst_z:+7.1f} {r.worst_z_name}" if r.worst_z_name else "-"
        print(f"{r.scenario:8} {r.duration_s:5g} {r.label:17} {r.models:15} {hd:>16} {r.roll:6.2f} {r.pitch:6.2f} "
              f"{r.nees:8.2f} {r.within_3sigma:5.2f} {r.sigma_over_rms:6.2f} {wz:>18} "
              f"{100 * r.worst_scale:5.1f}% {r.split or '-':>6} {r.coverage or '-':>9}  {r.verdict()}")


def print_summary(rows: list[Row]) -> None:
    """Per scenario and duration, over the seeds (uncut runs): mean heading rms before/after, the
    NEES mean across seeds (3 when the attitude sigma is honest: one seed's NEES says little,
    the seeds' mean says whether sigma is calibrated), the worst fraction within 3 sigma, passes."""
    groups: dict[tuple[str, float], list[Row]] = {}
    for r in rows:
        if "cut" not in r.label:
            groups.setdefault((r.scenario, r.duration_s), []).append(r)
    print(f"\n{'scenario':8} {'dur_s':>5} {'seeds':>5} {'heading rms before → after':>27} {'NEES mean':>9} {'min in3σ':>8}  pass")
    for (scenario, duration), rs in groups.items():
        ok = [r for r in rs if math.isfinite(r.nees)]
        mean = lambda xs: float(np.mean(xs)) if xs else math.nan  # noqa: E731
        hb = mean([r.heading_before for r in ok])
        ha = mean([r.heading_after for r in ok])
        nees = mean([r.nees for r in ok])
        w = min((r.within_3sigma for r in ok), default=math.nan)
        passed = sum(1 for r in rs if not r.failures)
        print(f"{scenario:8} {duration:5g} {len(rs):5d} {hb:12.2f} → {ha:5.2f}{'':8} {nees:9.2f} {w:8.2f}  {passed}/{len(rs)}")
    for scenario in dict.fromkeys(r.scenario for r in rows):
        rs = [r for r in rows if r.scenario == scenario and "cut" not in r.label and math.isfinite(r.nees)]
        if rs:
            # One seed's runs share one truth, so their errors are one draw: the mean of n
            # seeds' NEES (3 angles) is 3 ± about sqrt(6/n) when sigma is honest.
            n = len({r.label for r in rs})
            print(f"{scenario:8} all durations: NEES mean {float(np.mean([r.nees for r in rs])):.2f} over "
                  f"{len(rs)} runs of {n} seeds (3 ± {math.sqrt(6.0 / n):.2f} if sigma is honest)")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--adsim", default="target/release/adsim", help="the adsim binary")
    ap.add_argument("--jobs", type=int, default=1, help="runs at once")
    ap.add_argument("--work", type=Path, help="directory for the runs (default: a temporary one)")
    ap.add_argument("--scenarios", default=",".join(SCENARIOS))
    ap.add_argument("--durations", default=",".join(map(str, DURATIONS_S)))
    ap.add_argument("--seeds", default=",".join(map(str, SEEDS)))
    ap.add_argument("--cuts", default=",".join(map(str, CUT_BYTES)), help="head -c sizes of the 600 s runs ('' for none)")
    args = ap.parse_args()
    scenarios = [s for s in args.scenarios.split(",") if s]
    durations = [float(d) for d in args.durations.split(",") if d]
    seeds = [int(s) for s in args.seeds.split(",") if s]
    cuts = [int(c) for c in args.cuts.split(",") if c]
    work = args.work or Path(tempfile.mkdtemp(prefix="adsim-sweep-"))
    work.mkdir(parents=True, exist_ok=True)
    print(f"runs in {work}", file=sys.stderr)
    # the base runs first (the cuts reuse them), then the cuts
    cases = [(s, d, seed, None) for s in scenarios for d in durations for seed in seeds]
    cut_cases = [(s, float(CUT_OF_DURATION_S), seeds[0], c) for s in scenarios for c in cuts]
    rows: list[Row] = []
    with concurrent.futures.ThreadPoolExecutor(max_workers=max(1, args.jobs)) as pool:
        for batch in (cases, cut_cases):
            futures = [pool.submit(evaluate, args.adsim, work, *c) for c in batch]
            for f, c in zip(futures, batch):
                r = f.result()
                print(f"  {c[0]} {c[1]:g} s {r.label}: {r.verdict()}", file=sys.stderr)
                rows.append(r)
    print_table(rows)
    print_summary(rows)
    failed = sum(1 for r in rows if r.failures)
    print(f"\n{len(rows) - failed} of {len(rows)} runs pass")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
