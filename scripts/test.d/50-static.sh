#!/usr/bin/env bash
# The static binary for the simulator table's board: build it for musl, prove it is static
# (`file`, `ldd`), then run a short live session with it on emulated devices and read the run
# file back with it. Fails if the binary is dynamic or the run file lacks a channel.
set -euo pipefail
cd "$(dirname "$0")/../.."

target=x86_64-unknown-linux-musl
cargo build --release --target "$target" -p adsim --locked
bin="${CARGO_TARGET_DIR:-target}/$target/release/adsim"
[ -x "$bin" ] || { echo "50-static: $bin not built" >&2; exit 1; }

desc=$(file -b "$bin")
echo "file: $desc"
case "$desc" in
  *"statically linked"* | *"static-pie linked"*) ;;
  *) echo "50-static: $bin is not static: $desc" >&2; exit 1 ;;
esac
# ldd exits non-zero on a static binary ("not a dynamic executable"); a listed library is a failure.
if ldd_out=$(ldd "$bin" 2>&1) && ! grep -qiE "not a dynamic executable|statically linked" <<<"$ldd_out"; then
  echo "50-static: ldd lists shared libraries:" >&2
  echo "$ldd_out" >&2
  exit 1
fi
echo "ldd: ${ldd_out}"

work=$(mktemp -d)
emu_pid=""
cleanup() {
  if [ -n "$emu_pid" ]; then kill "$emu_pid" 2>/dev/null || true; wait "$emu_pid" 2>/dev/null || true; fi
  rm -rf "$work"
}
trap cleanup EXIT

# Emulated devices for 40 simulated seconds at 4x; they linger (silent, ports open) after.
"$bin" emulate --scenario table --seed 2 --duration 40 --speed 4 --linger 20 --link "$work/ports" \
  >"$work/emulate.out" 2>"$work/emulate.err" &
emu_pid=$!
for _ in $(seq 1 50); do
  [ -e "$work/ports/mag" ] && [ -e "$work/ports/imu" ] && [ -e "$work/ports/gps" ] && break
  sleep 0.1
done
[ -e "$work/ports/gps" ] || { echo "50-static: the emulator made no ports" >&2; cat "$work/emulate.err" >&2; exit 1; }

# Auto-detection on the three ports, then logging; SIGINT after a few seconds.
"$bin" live "$work/ports/gps" "$work/ports/mag" "$work/ports/imu" -o "$work/run.mcap" \
  >"$work/live.out" 2>"$work/live.err" &
live_pid=$!
sleep 12
kill -INT "$live_pid"
status=0
wait "$live_pid" || status=$?
if [ "$status" -ne 0 ]; then
  echo "50-static: adsim live exited with $status" >&2
  cat "$work/live.err" >&2
  exit 1
fi
grep '^detect:' "$work/live.err"
cat "$work/live.out"

"$bin" info "$work/run.mcap" | tee "$work/info.txt"
for topic in /mag/raw /imu/raw /gps/raw /mag/tx /imu/tx /gps/tx /mag /imu /gps/fix /attitude/uncalibrated /log; do
  line=$(grep -E "^${topic}[[:space:]]" "$work/info.txt" | head -1 || true)
  count=$(awk '{print $3}' <<<"$line")
  if [ -z "$line" ] || ! [[ "$count" =~ ^[0-9]+$ ]] || [ "$count" -eq 0 ]; then
    echo "50-static: channel $topic missing or empty in the run file" >&2
    exit 1
  fi
done
echo "50-static: static binary logged a live session: ok"
