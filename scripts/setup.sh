#!/usr/bin/env bash
# Installs everything adsim needs on a fresh machine (idempotent, quick when already done):
# rust targets and components, the apt packages of the static build, and a Python venv (.venv)
# with the build and test packages. Nothing else has to be installed by hand.
set -euo pipefail
cd "$(dirname "$0")/.."

log() { printf '[setup] %s\n' "$*" >&2; }

# Rust: the bare-metal target proves adsim-core is no_std; musl gives the static binary.
if command -v rustup >/dev/null 2>&1; then
  installed=$(rustup target list --installed)
  for t in thumbv7em-none-eabihf x86_64-unknown-linux-musl; do
    grep -qx "$t" <<<"$installed" || { log "rustup target add $t"; rustup target add "$t"; }
  done
  comps=$(rustup component list --installed)
  for c in rustfmt clippy; do
    grep -q "^$c" <<<"$comps" || { log "rustup component add $c"; rustup component add "$c"; }
  done
  # The board's static binaries (scripts/build-arm.sh): a prebuilt std where the toolchain
  # server has one, and rust-src to build std where it has none (armv7 musl, here).
  for t in aarch64-unknown-linux-musl armv7-unknown-linux-musleabihf; do
    grep -qx "$t" <<<"$installed" || { log "rustup target add $t"; rustup target add "$t" >/dev/null 2>&1 \
      || log "no prebuilt std for $t: scripts/build-arm.sh builds it from rust-src"; }
  done
  grep -q "^rust-src" <<<"$comps" || { log "rustup component add rust-src"; rustup component add rust-src; }
fi

# apt: musl-gcc for the static build (mcap's zstd compiles C); Debian's chromium opens the
# `adsim report` HTML headless in scripts/test.d/60-report.sh.
need_apt=()
command -v musl-gcc >/dev/null 2>&1 || need_apt+=(musl-tools)
command -v chromium >/dev/null 2>&1 || need_apt+=(chromium)
# qemu-user runs the board's aarch64/armv7 binaries in CI (scripts/test.d/55-arm.sh).
command -v qemu-aarch64 >/dev/null 2>&1 && command -v qemu-arm >/dev/null 2>&1 || need_apt+=(qemu-user)
command -v file >/dev/null 2>&1 || need_apt+=(file)
# script(1) gives tests/progress.rs a terminal (util-linux; essential on Debian, so rarely missing).
command -v script >/dev/null 2>&1 || need_apt+=(bsdutils)
# libfaketime steps the host clock under `adsim live` in the fault tests (tests/faults.rs).
[ -e /usr/lib/x86_64-linux-gnu/faketime/libfaketime.so.1 ] || [ "$(uname -m)" != x86_64 ] || need_apt+=(faketime)
if [ ${#need_apt[@]} -gt 0 ]; then
  SUDO=""; [ "$(id -u)" -eq 0 ] || SUDO="sudo"
  log "apt-get install ${need_apt[*]}"
  apt_install() {
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "${need_apt[@]}" >/dev/null
  }
  # The package lists are refreshed once, and only when the install cannot find a package.
  if ! apt_install 2>/dev/null; then
    log "apt-get update"
    $SUDO apt-get update -qq >/dev/null
    apt_install
  fi
fi

# Python: a project venv with the build backend and the test/peer packages.
PY=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
  log "creating .venv"
  "$PY" -m venv .venv
fi
stamp=.venv/.adsim-requirements
if ! cmp -s scripts/requirements-dev.txt "$stamp" 2>/dev/null; then
  log "pip install -r scripts/requirements-dev.txt"
  .venv/bin/python -m pip install -q --upgrade pip
  .venv/bin/python -m pip install -q -r scripts/requirements-dev.txt
  cp scripts/requirements-dev.txt "$stamp"
fi
log "ready"
