#!/usr/bin/env bash
# The Python package: build and install adsim-py into the repo's .venv (made by scripts/setup.sh),
# run its pytest suite (failing if no test ran) and check the hand-written stub against the
# extension with mypy.stubtest. Respects an existing CARGO_TARGET_DIR (default: target/), so the
# Rust build is shared with the other steps.
set -euo pipefail
cd "$(dirname "$0")/../.."

PY=.venv/bin/python
[ -x "$PY" ] || bash scripts/setup.sh
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$PWD/target}"
# maturin (the build backend) is a console script of the venv
export PATH="$PWD/.venv/bin:$PATH"

# No build isolation: the venv already has maturin (requirements-dev.txt), so nothing is fetched
# from the package index at build time; maturin builds the cdylib in CARGO_TARGET_DIR.
"$PY" -m pip install -q --no-build-isolation --force-reinstall --no-deps ./crates/adsim-py

# The tests compare with the CLI (`adsim simulate`, `export`, `attitude`): the binary the Rust tests built.
cargo build -q --profile opt-test --locked -p adsim
export ADSIM_BIN="$CARGO_TARGET_DIR/opt-test/adsim"

report=$(mktemp)
trap 'rm -f "$report"' EXIT
set +e
"$PY" -m pytest -q -p no:cacheprovider crates/adsim-py/tests | tee "$report"
status=${PIPESTATUS[0]}
set -e
if [ "$status" -eq 5 ] || ! grep -Eq '[1-9][0-9]* passed' "$report"; then
  echo "40-python: no Python test ran" >&2
  exit 1
fi
[ "$status" -eq 0 ] || exit "$status"

# The stub is the API reference: it must list exactly what the extension exports.
"$PY" -m mypy.stubtest adsim._adsim --allowlist crates/adsim-py/stubtest-allowlist.txt
