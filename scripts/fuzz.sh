#!/usr/bin/env bash
# Fuzz campaign over every cargo-fuzz target (fuzz/, nightly; not part of CI).
#
#   scripts/fuzz.sh [SECONDS_PER_DECODER] [SECONDS_PER_OTHER] [TARGET...]
#
# Each target runs until it has done its executions (FUZZ_RUNS_DECODER, default 10^8, for the
# byte decoders; FUZZ_RUNS_OTHER, default 10^7, for the rest) or its time is up, whichever comes
# first, one job at a time (the machine is shared: -jobs=1) under `nice -n 19`. It starts from the
# committed corpus (fuzz/corpus/T, kept small and replayed on stable by
# `cargo test -p adsim-io --test fuzz_corpus`) into a work corpus (fuzz/work/T, not committed:
# libFuzzer adds new inputs to the first directory only, so fuzz/corpus stays as committed).
# Prints executions, coverage and findings per target. A finding lands in fuzz/artifacts/T/: fix
# it, then keep the input as a named regression input fuzz/corpus/T/regress-<what> so CI replays it.
#
# Environment:
#   FUZZ_SANITIZER  address|none (default none). adsim-io and adsim-core forbid `unsafe`, so the
#                   memory errors AddressSanitizer looks for cannot happen in our code; what the
#                   campaign looks for is panics (overflow checks and debug assertions stay on),
#                   hangs and unbounded memory (libFuzzer's own -timeout and -rss_limit_mb). ASan
#                   costs 2-3x the time per execution (measured on hmr2300, see the closing note),
#                   so `none` is the default; `address` for a run that also checks the
#                   dependencies' unsafe code (mcap, serde_json, toml).
#   FUZZ_TRACE_COMPARES  others|all|none (default others): which targets are built
#                   with libFuzzer's comparison tracing. Default: all but the byte decoders, gyro_accel and mcap_writer. On the
#                   decoders it costs 3x the time per execution for no coverage (hmr2300, 10^5
#                   executions from the committed corpus: cov 208 ft 919 with it, 208 ft 913
#                   without; 46 vs 15 us of CPU each): their constants are single bytes (CR, ',',
#                   0xFF, a one-byte checksum) that plain mutation finds and the corpus holds. The
#                   text targets (NMEA names, JSON and TOML keys) keep it. So does every other
#                   target but two, measured from their 3 committed seeds, 3*10^4 executions,
#                   -seed=7, CPU user+system: gyro_accel (float thresholds and loop bounds): cov
#                   272 ft 1412 in 225 s with it, 278 ft 1404 in 137 s without; mcap_writer
#                   (its input is a sequence of calls, not a file to parse): cov 2705 ft 11208
#                   in 76 s with it, 2700 ft 11462 in 56 s without.
#   FUZZ_RUNS_DECODER / FUZZ_RUNS_OTHER  executions per target (see above).
#   FUZZ_NICE       niceness of the fuzzer (default 19).
set -euo pipefail
cd "$(dirname "$0")/.."
decoder_s=${1:-3600}
other_s=${2:-900}
shift $(( $# > 2 ? 2 : $# ))
decoders=(hmr2300 xbow z12 z12_line)
# Targets built without comparison tracing under the default FUZZ_TRACE_COMPARES=others.
untraced=("${decoders[@]}" gyro_accel mcap_writer)
others=(fix_tracker align run_reader mcap_writer calfile calibrate_csv live_config calib gyro_accel quest filter)
targets=("$@")
[ ${#targets[@]} -gt 0 ] || targets=("${decoders[@]}" "${others[@]}")
sanitizer=${FUZZ_SANITIZER:-none}
runs_decoder=${FUZZ_RUNS_DECODER:-100000000}
runs_other=${FUZZ_RUNS_OTHER:-10000000}
niceness=${FUZZ_NICE:-19}
trace_compares=${FUZZ_TRACE_COMPARES:-others}

if ! cargo +nightly fuzz --version >/dev/null 2>&1; then
  echo "installing cargo-fuzz on the nightly toolchain" >&2
  cargo +nightly install cargo-fuzz --locked
fi

cd fuzz
# The run_reader target writes each input to a file in the temp directory (the reader opens a
# path) and removes it again: on a tmpfs that is no disk I/O.
if [ -z "${TMPDIR:-}" ] && [ -d /dev/shm ] && [ -w /dev/shm ]; then
  export TMPDIR=/dev/shm
fi
# glibc hands allocations above 128 KiB straight to mmap and back to munmap on free, so a
# target that creates a zstd context per chunk (mcap_writer: the mcap crate's writer, the peer
# it is compared with) page-faults its tables in on every execution: half its time in the
# kernel. Keeping them in the heap cuts mcap_writer's CPU time per execution by ~40 % (its work
# corpus, 1466 inputs: user+system 4.6 -> 2.8 s, system 1.8 -> 0.4 s); nothing the targets test changes.
export MALLOC_MMAP_THRESHOLD_=${MALLOC_MMAP_THRESHOLD_:-67108864}
export MALLOC_TRIM_THRESHOLD_=${MALLOC_TRIM_THRESHOLD_:-268435456}
mkdir -p work logs
printf '%-14s %8s %14s %8s %8s %8s  %s\n' target seconds executions exec/s cov ft findings
for t in "${targets[@]}"; do
  budget=$other_s
  runs=$runs_other
  for d in "${decoders[@]}"; do
    if [ "$d" = "$t" ]; then budget=$decoder_s; runs=$runs_decoder; fi
  done
  features=std
  case $t in hmr2300|xbow) features="" ;; esac
  build=(--sanitizer "$sanitizer")
  is_untraced=0
  for u in "${untraced[@]}"; do if [ "$u" = "$t" ]; then is_untraced=1; fi; done
  if [ "$trace_compares" = none ] || { [ "$trace_compares" = others ] && [ $is_untraced = 1 ]; }; then
    # Other RUSTFLAGS: a target directory of their own, so switching does not rebuild all.
    build+=(--no-trace-compares --target-dir "$PWD/target/notc")
  fi
  # The byte decoders hold at most two frames (HMR2300: 56 bytes, IMU400: 60) plus a few flags,
  # so 1 KiB of stream (36 ASCII lines, 146 binary frames, 34 packets) reaches every sequence of
  # their states that 4 KiB does; libFuzzer grows its inputs up to the limit, and every byte
  # costs time in every later execution. The run reader needs
  # room for a small run file; the filter for its rows (75 bytes each).
  max_len=1024
  case $t in run_reader) max_len=65536 ;; gyro_accel) max_len=8192 ;; filter|calib|quest|align|fix_tracker|mcap_writer) max_len=4096 ;; esac
  mkdir -p "work/$t" "corpus/$t"
  log="logs/$t.log"
  # Build first (its time is not the fuzzer's).
  # shellcheck disable=SC2086
  CARGO_BUILD_JOBS=${CARGO_BUILD_JOBS:-2} nice -n "$niceness" cargo +nightly fuzz build \
    "${build[@]}" ${features:+--features $features} "$t" >"$log" 2>&1 || {
    printf '%-14s build failed, see fuzz/%s\n' "$t" "$log"; continue; }
  start=$(date +%s)
  stamp="logs/$t.start"
  : >"$stamp"
  # shellcheck disable=SC2086
  nice -n "$niceness" cargo +nightly fuzz run "${build[@]}" \
    ${features:+--features $features} "$t" "work/$t" "corpus/$t" -- \
    -runs="$runs" -max_total_time="$budget" -max_len="$max_len" -rss_limit_mb=1536 -timeout=20 \
    -print_final_stats=1 >>"$log" 2>&1 || true
  secs=$(( $(date +%s) - start ))
  execs=$(grep -o 'stat::number_of_executed_units: *[0-9]*' "$log" | grep -o '[0-9]*$' | tail -1)
  rate=$(grep -o 'stat::average_exec_per_sec: *[0-9]*' "$log" | grep -o '[0-9]*$' | tail -1)
  cov=$(grep -o ' cov: [0-9]*' "$log" | tail -1 | grep -o '[0-9]*')
  ft=$(grep -o ' ft: [0-9]*' "$log" | tail -1 | grep -o '[0-9]*')
  # This run's findings (artifacts of earlier runs stay until deleted).
  findings=$(find "artifacts/$t" -maxdepth 1 -type f -newer "$stamp" 2>/dev/null | grep -c -E '/(crash|leak|timeout|oom|slow-unit)-' || true)
  printf '%-14s %8s %14s %8s %8s %8s  %s\n' "$t" "$secs" "${execs:-?}" "${rate:-?}" "${cov:-?}" "${ft:-?}" "${findings:-0}"
done
