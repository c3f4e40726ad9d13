#!/usr/bin/env bash
# Soak test of the live logger (not in CI): `adsim live` on the three emulated devices for an
# hour of wall clock at 10x (ten simulated hours), one device unplugged and plugged back in
# every few minutes (mag, imu, gps in turn). Samples the logger's RSS and open fds every minute
# and, at the end, checks the run: bytes in = bytes logged (every byte a device sent is in the
# run, apart from what was in flight when its port vanished or before the logger opened it), and
# no attitude epoch lost while the magnetometer and the IMU were both up.
#
#   scripts/soak.sh [WALL_SECONDS] [SPEED] [UNPLUG_EVERY_S] [UNPLUG_FOR_S]
#
# Defaults 3600 10 300 20. Runs under `nice -n 19` (the machine is shared). Writes everything to
# $SOAK_DIR (default target/soak): samples.tsv (elapsed s, logger RSS KiB, logger fds, emulator
# RSS KiB, emulator fds, run file bytes), run.mcap, the emulator's recordings rec/, the logger's
# stdout/stderr, and report.txt (the figures). ADSIM is the binary (default
# target/opt-test/adsim: `cargo build --profile opt-test -p adsim-cli` first).
set -euo pipefail
cd "$(dirname "$0")/.."
root=$PWD
wall_s=${1:-3600}
speed=${2:-10}
every_s=${3:-300}
for_s=${4:-20}
adsim=${ADSIM:-$root/target/opt-test/adsim}
dir=${SOAK_DIR:-$root/target/soak}
python=${PYTHON:-$root/.venv/bin/python}
niceness=${SOAK_NICE:-19}
[ -x "$adsim" ] || { echo "no adsim binary at $adsim" >&2; exit 2; }
rm -rf "$dir"
mkdir -p "$dir"
cd "$dir"

# The unplug plan: every EVERY s (from EVERY/2), the next device in turn, for FOR s.
unplugs=()
devices=(mag imu gps)
i=0
for ((at = every_s / 2; at + for_s < wall_s - 30; at += every_s)); do
  unplugs+=(--unplug "${devices[i % 3]}:$at:$for_s")
  i=$((i + 1))
done
printf '%s\n' "${unplugs[@]}" | paste - - >unplugs.txt
sim_s=$(( (wall_s + 120) * speed ))

nice -n "$niceness" "$adsim" emulate --scenario table --seed 7 --speed "$speed" --duration "$sim_s" \
  --link ports --record rec --linger 5 "${unplugs[@]}" >emulate.out 2>emulate.err &
emu=$!
for _ in $(seq 100); do
  [ -e ports/mag ] && [ -e ports/imu ] && [ -e ports/gps ] && break
  sleep 0.1
done
nice -n "$niceness" "$adsim" live --mag ports/mag --imu ports/imu --gps ports/gps \
  --site=-23.2,-45.86,610 -o run.mcap --latency-report >live.out 2>live.err &
live=$!
start=$(date +%s)

rss() { awk '/^VmRSS/ {print $2}' "/proc/$1/status" 2>/dev/null || echo -; }
fds() { ls "/proc/$1/fd" 2>/dev/null | wc -l; }
printf 'elapsed_s\tlive_rss_kib\tlive_fds\temulate_rss_kib\temulate_fds\trun_bytes\n' >samples.tsv
sample() {
  printf '%s\t%s\t%s\t%s\t%s\t%s\n' "$(( $(date +%s) - start ))" "$(rss $live)" "$(fds $live)" \
    "$(rss $emu)" "$(fds $emu)" "$(stat -c %s run.mcap 2>/dev/null || echo 0)" >>samples.tsv
}
sleep 5
sample
next=$((start + 60))
while kill -0 "$live" 2>/dev/null && [ $(( $(date +%s) - start )) -lt "$wall_s" ]; do
  now=$(date +%s)
  if [ "$now" -ge "$next" ]; then
    sample
    next=$((next + 60))
  fi
  sleep 1
done
sample
# The devices fall silent first (and linger), so the logger reads everything they sent.
kill -INT "$emu" 2>/dev/null || true
sleep 2
kill -INT "$live" 2>/dev/null || true
live_rc=0
wait "$live" || live_rc=$?
wait "$emu" || true
echo "logger exit status $live_rc" >>live.out

"$python" - "$dir" "$wall_s" "$speed" <<'EOF' | tee report.txt
import os, sys
import numpy as np
import adsim

d, wall_s, speed = sys.argv[1], float(sys.argv[2]), float(sys.argv[3])
run = adsim.read_run(os.path.join(d, "run.mcap"))
print(f"soak: {wall_s:.0f} s wall at {speed:g}x; run file {os.path.getsize(os.path.join(d, 'run.mcap'))} bytes, truncated: {run.truncated}")
unplugs = open(os.path.join(d, "unplugs.txt")).read().split()
plan = [u for u in unplugs if u != "--unplug"]
print(f"unplugs: {len(plan)} ({', '.join(plan)})")

rows = [l.split("\t") for l in open(os.path.join(d, "samples.tsv")).read().splitlines()]
print("\nRSS and open fds of the logger (and the emulator), every minute:")
print("  " + "  ".join(f"{h:>15}" for h in rows[0]))
for r in rows[1:]:
    print("  " + "  ".join(f"{x:>15}" for x in r))
live = [(int(r[0]), int(r[1]), int(r[2])) for r in rows[1:] if r[1] != "-" and r[1] != ""]
if len(live) > 2:
    rss = np.array([x[1] for x in live], float)
    fds = np.array([x[2] for x in live])
    t = np.array([x[0] for x in live], float)
    half = len(rss) // 2
    slope = np.polyfit(t[half:], rss[half:], 1)[0] * 3600.0
    print(f"logger RSS: first {rss[0]:.0f} KiB, min {rss.min():.0f}, max {rss.max():.0f}, last {rss[-1]:.0f}; "
          f"second-half trend {slope:+.0f} KiB/h")
    print(f"logger fds: min {fds.min()}, max {fds.max()}, last {fds[-1]}")

print("\nbytes in = bytes logged, per device:")
discarded = {"mag": 0, "imu": 0, "gps": 0}
names = {"HMR2300 magnetometer": "mag", "IMU400 IMU": "imu", "Z-12 GPS": "gps"}
for _, level, _, msg in run.log:
    if msg.endswith("discarded (stale)"):
        for long, short in names.items():
            if msg.startswith(long):
                discarded[short] += int(msg.split(": ")[1].split(" ")[0])
for dev in ("mag", "imu", "gps"):
    sent = open(os.path.join(d, "rec", f"{dev}.out"), "rb").read()
    _, chunks = run.raw.get(dev, (None, []))
    logged = sum(len(c) for c in chunks)
    # Every chunk read must be the next bytes the device sent, or come after a hole (bytes
    # the logger never saw: before its first open, in flight at an unplug, after its stop).
    pos, holes, hole_bytes, misplaced = 0, [], 0, 0
    for c in chunks:
        if sent[pos:pos + len(c)] == c:
            pos += len(c)
            continue
        at = sent.find(c, pos)
        if at < 0:
            misplaced += 1
            continue
        holes.append(at - pos)
        hole_bytes += at - pos
        pos = at + len(c)
    tail = len(sent) - pos
    n_unplug = sum(1 for p in plan if p.startswith(dev + ":"))
    print(f"  {dev}: sent {len(sent)}, logged {logged}, discarded as stale {discarded[dev]}; "
          f"{len(holes)} holes of {hole_bytes} bytes (largest {max(holes, default=0)}) for {n_unplug} unplugs; "
          f"{tail} bytes after the logger stopped; {misplaced} chunks not found in what was sent")

print("\nattitude epochs while the magnetometer and the IMU were up:")
imu_t = np.sort(run.imu.log_time_ns)
mag_t = np.sort(run.mag.log_time_ns)
att_t = np.sort(run.attitude_uncalibrated.log_time_ns)
t0 = min(x[0] for x in (imu_t, mag_t) if len(x)) if len(imu_t) and len(mag_t) else 0
# An IMU sample inside a magnetometer interval the aligner interpolates over (at most
# DEFAULT_MAX_MAG_GAP_NS, 100 ms): both are up, an epoch is due (within 0.5 s).
k = np.searchsorted(mag_t, imu_t, side="right")
inside = (k > 0) & (k < len(mag_t))
kb, ka = np.maximum(k - 1, 0), np.minimum(k, len(mag_t) - 1)
due = imu_t[inside & (mag_t[ka] - mag_t[kb] <= 100_000_000)]
j = np.searchsorted(att_t, due, side="left")
got = (j < len(att_t)) & (att_t[np.minimum(j, len(att_t) - 1)] - due <= 500_000_000)
lost = due[~got]
print(f"  IMU samples {len(imu_t)}, with the magnetometer up {len(due)}; attitude epochs {len(att_t)}; "
      f"lost {len(lost)}" + (f" (at {', '.join(f'{(x - t0) / 1e9:.1f}' for x in lost[:20])} s)" if len(lost) else ""))
gaps = np.diff(imu_t) / 1e9
print(f"  IMU sample gaps over 1 s: {int((gaps > 1).sum())} (the unplugs of imu and their re-set-up)")
# All three devices silent at the same moment is the host starving the emulator (or the
# logger) of CPU, not a device fault: counted apart.
silent = [t for t, level, _, msg in run.log if "silent for" in msg]
stalls = sorted({round(t / 1e9) for t in silent if sum(1 for u in silent if abs(u - t) < 1e9) >= 3})
print(f"  moments all three devices fell silent at once (the host stalled): {len(stalls)}")
print("\nlogged events (/log), warnings and errors:")
for _, level, _, msg in run.log:
    if level.lower() not in ("info", "debug"):
        print(f"  {level}: {msg}")
EOF
