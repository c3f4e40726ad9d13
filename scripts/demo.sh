#!/usr/bin/env bash
# The main job on the built-in default: calibrate the sample street run in data/ and compute its
# attitude, uncalibrated and calibrated, printing the paper-style tables.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
cargo run --release --locked -q -- demo "$@"
