#!/usr/bin/env bash
# The fault campaign (not in CI, which runs the same tests bounded): SIGKILL at 100 random
# moments of a live run, each file checked readable up to a second before its kill and made
# whole by `adsim recover`; then the other fault tests over ptys (line noise, a full disk on a
# tmpfs — needs root —, host clock steps under libfaketime, a device power-cycled mid-run, a
# device at another baud rate than the logger's port).
#
#   scripts/faults.sh [KILLS] [SEED]
set -euo pipefail
cd "$(dirname "$0")/.."
kills=${1:-100}
seed=${2:-$(date +%s)}
ADSIM_KILLS=$kills ADSIM_KILL_SEED=$seed cargo test --profile opt-test --locked --test integration \
  faults:: -- --test-threads 1 --nocapture 2>&1 | grep -E -A3 '^test |sigkill campaign|test result|panicked|SKIPPED'
