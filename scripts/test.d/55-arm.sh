#!/usr/bin/env bash
# The board's static binaries in CI: build aarch64 and armv7 musl `adsim` with
# scripts/build-arm.sh, prove them static, and run them under Debian's qemu-user: `adsim demo`,
# and simulate + calibrate + attitude on a short table run, whose cal.json and attitude CSV must
# equal the x86-64 build's to 1e-9 (numerically, field by field). Prints the binaries' sizes and
# the step's time.
#
# Time: building both binaries from a clean target directory is most of it (the armv7 std is
# compiled from rust-src); every emulated command runs under `timeout`, so a hang fails the
# step instead of eating CI's budget.
set -euo pipefail
cd "$(dirname "$0")/../.."
step_start=$(date +%s)
# One emulated command's limit, s (the slowest, `adsim demo` under qemu-arm, takes a few).
limit=${ADSIM_ARM_TIMEOUT:-300}

scripts/build-arm.sh aarch64-unknown-linux-musl armv7-unknown-linux-musleabihf
target_dir="${CARGO_TARGET_DIR:-target}"

# The x86-64 reference: the opt-test binary the Rust tests built (build it if it is missing).
host="$target_dir/opt-test/adsim"
[ -x "$host" ] || cargo build --profile opt-test -p adsim --locked
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT

"$host" simulate --scenario table --seed 3 --duration 60 -o "$work/run.mcap" >/dev/null 2>&1
"$host" calibrate "$work/run.mcap" -o "$work/cal-x86_64.json" >/dev/null 2>&1
"$host" attitude "$work/run.mcap" --cal "$work/cal-x86_64.json" -o "$work/att-x86_64.csv" >/dev/null 2>&1

compare() { # compare A B: every number equal to 1e-9 (relative above 1; printed numbers up to one
  # unit in their last printed decimal as well), every string equal
  python3 - "$1" "$2" <<'PY'
import csv, json, math, sys
a, b = sys.argv[1], sys.argv[2]
def last_place(text):
    # One unit in the last printed decimal of a fixed-point number (0 for other forms): two
    # values closer than 1e-9 can still print one unit apart when they straddle a rounding.
    if "e" in text.lower() or "." not in text:
        return 0.0
    return 10.0 ** -len(text.split(".", 1)[1])
def same(x, y, where):
    quantum = 0.0
    if isinstance(x, str) and isinstance(y, str):
        try:
            quantum = max(last_place(x), last_place(y))
            x, y = float(x), float(y)
        except ValueError:
            if x != y:
                sys.exit(f"{where}: {x!r} != {y!r}")
            return 1
    if isinstance(x, (int, float)) and isinstance(y, (int, float)):
        tolerance = 1e-9 * max(1.0, abs(x), abs(y)) + quantum * (1 + 1e-6)
        if not (x == y or abs(x - y) <= tolerance):
            sys.exit(f"{where}: {x!r} != {y!r}")
        return 1
    if isinstance(x, dict) and isinstance(y, dict) and x.keys() == y.keys():
        return sum(same(x[k], y[k], f"{where}.{k}") for k in x)
    if isinstance(x, list) and isinstance(y, list) and len(x) == len(y):
        return sum(same(u, v, f"{where}[{i}]") for i, (u, v) in enumerate(zip(x, y)))
    if x != y:
        sys.exit(f"{where}: {x!r} != {y!r}")
    return 1
if a.endswith(".json"):
    n = same(json.load(open(a)), json.load(open(b)), "cal")
else:
    n = same(list(csv.reader(open(a))), list(csv.reader(open(b))), "csv")
print(f"{b}: {n} values equal to {a}'s to 1e-9")
PY
}

for target in aarch64-unknown-linux-musl armv7-unknown-linux-musleabihf; do
  bin="$target_dir/$target/board/adsim"
  case "$target" in
    aarch64*) qemu=qemu-aarch64 ;;
    armv7*) qemu=qemu-arm ;;
  esac
  desc=$(file -b "$bin")
  case "$desc" in
    *"statically linked"* | *"static-pie linked"*) ;;
    *) echo "55-arm: $bin is not static: $desc" >&2; exit 1 ;;
  esac
  echo "55-arm: $target: $(stat -c %s "$bin") bytes, $desc"
  t0=$(date +%s)
  timeout "$limit" "$qemu" "$bin" demo >"$work/demo-$target.txt" 2>&1 || {
    echo "55-arm: adsim demo failed under $qemu" >&2; cat "$work/demo-$target.txt" >&2; exit 1; }
  grep -q "heading rms: calibrated is" "$work/demo-$target.txt" || {
    echo "55-arm: adsim demo under $qemu printed no result" >&2; cat "$work/demo-$target.txt" >&2; exit 1; }
  timeout "$limit" "$qemu" "$bin" simulate --scenario table --seed 3 --duration 60 -o "$work/run-$target.mcap" >/dev/null 2>&1
  cmp "$work/run.mcap" "$work/run-$target.mcap" >/dev/null \
    && echo "55-arm: $target simulated run is byte-identical" \
    || echo "55-arm: $target simulated run differs in bytes (compared through its results below)"
  timeout "$limit" "$qemu" "$bin" calibrate "$work/run-$target.mcap" -o "$work/cal-$target.json" >/dev/null 2>&1
  timeout "$limit" "$qemu" "$bin" attitude "$work/run-$target.mcap" --cal "$work/cal-$target.json" -o "$work/att-$target.csv" >/dev/null 2>&1
  compare "$work/cal-x86_64.json" "$work/cal-$target.json"
  compare "$work/att-x86_64.csv" "$work/att-$target.csv"
  echo "55-arm: $target under $qemu: demo, simulate, calibrate, attitude ok in $(( $(date +%s) - t0 )) s"
done
echo "55-arm: ok in $(( $(date +%s) - step_start )) s"
