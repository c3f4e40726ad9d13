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
else:
    result = adsim.attitude(path)
t1, c1 = time.perf_counter(), cpu()
print(json.dumps({"wall": t1 - t0, "cpu": c1 - c0, "len": len(result.mag if call == "read_run" else result),
                  "file": adsim.__file__}))
"""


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
    p.add_argument("--calls", default="read_run,attitude", help="comma-separated calls to time")
    args = p.parse_args()
    builds = [tuple(b.split("=", 1)) for b in args.build] or [("installed", None)]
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
    print(f"{'call':<10} {'build':<12} {'wall median':>12} {'wall min':>9} {'cpu median':>11} {'cpu min':>8}")
    for (call, name), rs in results.items():
        wall = [r["wall"] for r in rs]
        cpu = [r["cpu"] for r in rs]
        print(
            f"{call:<10} {name:<12} {statistics.median(wall):>11.3f}s {min(wall):>8.3f}s "
            f"{statistics.median(cpu):>10.3f}s {min(cpu):>7.3f}s"
        )


if __name__ == "__main__":
    main()
