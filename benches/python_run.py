"""``adsim.read_run`` and ``adsim.attitude`` on a whole run, as a user calls them: once, in a
fresh process.

Each measurement starts a new interpreter that imports numpy and adsim (not timed: a user's
script has them imported before the call), then times one call with ``time.perf_counter()``
(wall) and ``resource.getrusage`` (CPU of all the process's threads: the reader decompresses on
a thread of its own, and the CPU time is steadier than the wall time on a loaded machine).
With several builds (``--build NAME=DIR``, DIR holding an installed ``adsim`` package, e.g. a
copy of ``site-packages/adsim``) the builds are alternated call by call, so they see the same
machine state. The load average is printed beside the numbers. Nothing is asserted.

Run (from the repo root, with adsim installed into .venv):

    adsim simulate -o hour.mcap --scenario table --duration 3600 --seed 1
    .venv/bin/python benches/python_run.py hour.mcap                # the installed adsim, 5 calls
    .venv/bin/python benches/python_run.py hour.mcap --repeats 7 \\
        --build before=/tmp/before --build after=.venv/lib/python3.11/site-packages

Each line: call, build, median and min of wall and CPU seconds over the repeats.

``--same RUN...`` checks instead that two builds return the same values (every array by dtype,
shape and ``numpy.array_equal``, NaN-aware; every list, dict and string), for read_run and
for attitude without a calibration and, with ``--calibration cal.json``, with the filter and
the smoother:

    .venv/bin/python benches/python_run.py hour.mcap --same data/sample-street.mcap street.mcap \\
        --calibration cal.json --build before=/tmp/before --build after=.venv/lib/python3.11/site-packages
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys

# The child: imports, then one call, timed; prints a JSON line.
CHILD = r"""
import json, resource, sys, time
import numpy
import adsim
call, path = sys.argv[1], sys.argv[2]
def cpu():
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime
c0, t0 = cpu(), time.perf_counter()
if call == "read_run":
    result = adsim.read_run(path)
elif call == "read_run_all":
    # read_run, then a look at every channel it may decode on the first look
    result = adsim.read_run(path)
    result.raw, result.tx, result.truth, result.bad_messages
else:
    result = adsim.attitude(path)
t1, c1 = time.perf_counter(), cpu()
print(json.dumps({"wall": t1 - t0, "cpu": c1 - c0, "len": len(result.mag if call.startswith("read_run") else result),
                  "file": adsim.__file__}))
"""


# The child of --same: every value read_run and attitude return, pickled.
DUMP = r"""
import pickle, sys
import numpy
import adsim
path, out = sys.argv[1], sys.argv[2]
cal = sys.argv[3] if len(sys.argv) > 3 else None
print(f"  {path}: adsim from {adsim.__file__}", file=sys.stderr)

def channel(ch):
    return None if ch is None else {"topic": ch.topic, "len": len(ch), **{k: ch[k] for k in ch.keys()}}

r = adsim.read_run(path)
dump = {"read_run": {
    name: channel(getattr(r, name))
    for name in ["mag", "imu", "gps", "attitude_uncalibrated", "attitude_calibrated",
                 "attitude_filtered"]
}}
dump["read_run"].update(
    log=r.log, truth=r.truth, raw=r.raw, tx=r.tx, raw_buffers=r.raw_buffers,
    tx_buffers=r.tx_buffers, bad_messages=r.bad_messages, truncated=r.truncated,
    metadata=r.metadata, attachments=r.attachments, repr=repr(r),
)
for name, kwargs in [("attitude", {}), ("attitude_cal", {"calibration": cal}),
                     ("attitude_smoother", {"calibration": cal, "estimator": "smoother"})]:
    if name != "attitude" and cal is None:
        continue
    a = adsim.attitude(path, **kwargs)
    dump[name] = {
        "epochs": channel(a.epochs), "uncalibrated": channel(a.uncalibrated),
        "calibrated": channel(a.calibrated), "filtered": channel(a.filtered),
        "filter_inputs": channel(a.filter_inputs), "filter_setup": a.filter_setup,
        "uncalibrated_errors": a.uncalibrated_errors, "calibrated_errors": a.calibrated_errors,
        "align_stats": a.align_stats, "truncated": a.truncated, "estimator": a.estimator,
        "len": len(a), "repr": repr(a),
    }
with open(out, "wb") as f:
    pickle.dump(dump, f)
"""


def same(a: object, b: object, where: str, diffs: list[str]) -> None:
    """Equal values: arrays by dtype, shape and numpy.array_equal (NaN equal to NaN)."""
    import numpy as np

    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        if not (isinstance(a, np.ndarray) and isinstance(b, np.ndarray)):
            diffs.append(f"{where}: array against {type(b).__name__}")
        elif a.dtype != b.dtype or a.shape != b.shape:
            diffs.append(f"{where}: {a.dtype}{a.shape} against {b.dtype}{b.shape}")
        elif not np.array_equal(a, b, equal_nan=a.dtype.kind == "f"):
            diffs.append(f"{where}: values differ")
    elif isinstance(a, dict) and isinstance(b, dict):
        if list(a) != list(b):
            diffs.append(f"{where}: keys {list(a)} against {list(b)}")
        for k in a:
            if k in b:
                same(a[k], b[k], f"{where}.{k}", diffs)
    elif isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        if type(a) is not type(b) or len(a) != len(b):
            diffs.append(f"{where}: {type(a).__name__}[{len(a)}] against {type(b).__name__}[{len(b)}]")
        else:
            for i, (x, y) in enumerate(zip(a, b)):
                same(x, y, f"{where}[{i}]", diffs)
                if len(diffs) > 20:
                    return
    elif isinstance(a, float) and isinstance(b, float) and a != a and b != b:
        pass
    elif type(a) is not type(b) or a != b:
        diffs.append(f"{where}: {a!r:.80} against {b!r:.80}")


def check_same(python: str, builds: list[tuple[str, str | None]], runs: list[str], cal: str | None) -> bool:
    import pickle
    import tempfile

    ok = True
    with tempfile.TemporaryDirectory() as tmp:
        for run in runs:
            dumps = []
            for name, directory in builds:
                env = dict(os.environ)
                if directory:
                    env["PYTHONPATH"] = directory + os.pathsep + env.get("PYTHONPATH", "")
                out = os.path.join(tmp, f"{name}.pickle")
                subprocess.run(
                    [python, "-c", DUMP, run, out] + ([cal] if cal else []), env=env, check=True
                )
                with open(out, "rb") as f:
                    dumps.append(pickle.load(f))
            for (name, _), d in zip(builds[1:], dumps[1:]):
                diffs: list[str] = []
                same(dumps[0], d, "", diffs)
                verdict = "equal" if not diffs else f"{len(diffs)} differences"
                print(f"{run}: {builds[0][0]} against {name}: {verdict} ({', '.join(dumps[0])})")
                for line in diffs[:20]:
                    print("   ", line)
                ok &= not diffs
    return ok


def one_call(python: str, build_dir: str | None, call: str, run: str) -> dict:
    env = dict(os.environ)
    if build_dir:
        env["PYTHONPATH"] = build_dir + os.pathsep + env.get("PYTHONPATH", "")
    out = subprocess.run(
        [python, "-c", CHILD, call, run], env=env, check=True, capture_output=True, text=True
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("run", help="the run file (.mcap)")
    p.add_argument("--repeats", type=int, default=5, help="fresh processes per call and build")
    p.add_argument(
        "--build",
        action="append",
        default=[],
        metavar="NAME=DIR",
        help="a directory put first on PYTHONPATH (holding an adsim package); repeat to compare",
    )
    p.add_argument("--python", default=sys.executable, help="the interpreter (default: this one)")
    p.add_argument(
        "--calls",
        default="read_run,attitude",
        help="comma-separated calls to time (read_run, attitude, or read_run_all: read_run and a "
        "look at raw, tx, truth and bad_messages)",
    )
    p.add_argument(
        "--same",
        nargs="*",
        metavar="RUN",
        help="instead of timing: check that every value read_run and attitude return is the "
        "same with each build as with the first, on the run and these runs",
    )
    p.add_argument("--calibration", help="with --same: a cal.json for attitude's filter and smoother")
    args = p.parse_args()
    builds = [tuple(b.split("=", 1)) for b in args.build] or [("installed", None)]
    if args.same is not None:
        sys.exit(0 if check_same(args.python, builds, [args.run, *args.same], args.calibration) else 1)
    calls = args.calls.split(",")
    results: dict[tuple[str, str], list[dict]] = {}
    print(f"run {args.run} ({os.path.getsize(args.run) / 1e6:.1f} MB), {args.repeats} fresh processes each")
    print(f"load average before: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    for _ in range(args.repeats):
        for call in calls:
            for name, directory in builds:
                r = one_call(args.python, directory, call, args.run)
                if directory and not os.path.realpath(r["file"]).startswith(os.path.realpath(directory)):
                    sys.exit(f"build {name}: imported {r['file']}, not from {directory}")
                results.setdefault((call, name), []).append(r)
    print(f"load average after:  {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    print(f"{'call':<12} {'build':<12} {'wall median':>12} {'wall min':>9} {'cpu median':>11} {'cpu min':>8}")
    for (call, name), rs in results.items():
        wall = [r["wall"] for r in rs]
        cpu = [r["cpu"] for r in rs]
        print(
            f"{call:<12} {name:<12} {statistics.median(wall):>11.3f}s {min(wall):>8.3f}s "
            f"{statistics.median(cpu):>10.3f}s {min(cpu):>7.3f}s"
        )


if __name__ == "__main__":
    main()
