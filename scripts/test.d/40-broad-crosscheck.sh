#!/usr/bin/env bash
# BROAD: scipy recomputes, in BROAD's own ENU/IMU frames, the QUEST RMSEs that
# crates/adsim-core/tests/broad.rs measures and tests/data/broad/README.md records.
set -euo pipefail
cd "$(dirname "$0")/../.."
.venv/bin/python scripts/broad_crosscheck.py
