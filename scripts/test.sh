#!/usr/bin/env bash
# The whole test suite, as CI runs it: set-up, format, lints, Rust tests (optimised, with debug
# assertions), the no_std and static builds, the Python package and its tests.
# One shared target directory; every build step reuses it.
set -euo pipefail
cd "$(dirname "$0")/.."
# Tests that need the machine (root for a tmpfs, libfaketime, the CLI) fail rather than skip.
export CI="${CI:-1}"
start=$(date +%s)
step() { printf '\n=== %s (%ss)\n' "$*" "$(( $(date +%s) - start ))" >&2; }

step "setup"
bash scripts/setup.sh

step "cargo fmt --check"
cargo fmt --all -- --check

step "cargo clippy"
cargo clippy --workspace --all-targets --locked -- -D warnings

step "cargo test (profile opt-test)"
cargo test --profile opt-test --locked

step "adsim-core for thumbv7em-none-eabihf (no_std, no allocator)"
cargo build -p adsim-core --no-default-features --features libm --target thumbv7em-none-eabihf --locked

step "adsim-io decoders for thumbv7em-none-eabihf (no_std)"
cargo build -p adsim-io --no-default-features --features adsim-core/libm --target thumbv7em-none-eabihf --locked

step "benches compile"
cargo bench --no-run --profile opt-test --locked >/dev/null

for extra in scripts/test.d/*.sh; do
  [ -e "$extra" ] || continue
  step "$extra"
  bash "$extra"
done

step "done in $(( $(date +%s) - start ))s"
