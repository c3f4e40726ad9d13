#!/usr/bin/env bash
# Fully static `adsim` binaries for the simulator table's board: aarch64 and armv7 Linux, musl.
#
#   scripts/build-arm.sh [TARGET ...]   (default: both; binaries in target/TARGET/board/adsim)
#
# mcap's zstd compiles C, so each target needs a C compiler with *musl's* headers and libc, not
# glibc's. Debian's cross gcc packages bring glibc only (linking their objects into a musl
# binary works until a header redirects a symbol), so the C compiler and linker is zig
# (`cargo-zigbuild` and `ziglang` from PyPI, installed into .venv by scripts/setup.sh): it carries
# musl's headers and builds musl's libc for every target it knows. Rust's standard library comes
# from the rustup target when it is installed; where the toolchain server has none (armv7 musl
# here), it is compiled from the `rust-src` component (`-Zbuild-std`, through RUSTC_BOOTSTRAP on
# the stable compiler: the same sources the prebuilt one is built from).
#
# Profile `board` (Cargo.toml): release code without debug info, symbols stripped, so the
# binary is small to copy and the two builds stay within a few minutes on two cores.
set -euo pipefail
cd "$(dirname "$0")/.."

targets=("$@")
[ ${#targets[@]} -gt 0 ] || targets=(aarch64-unknown-linux-musl armv7-unknown-linux-musleabihf)

venv_bin="$PWD/.venv/bin"
[ -x "$venv_bin/cargo-zigbuild" ] || { echo "build-arm: run scripts/setup.sh first (cargo-zigbuild in .venv)" >&2; exit 1; }
export PATH="$venv_bin:$PATH"
# zig's cache (the musl libc it builds per target) outside the source tree.
export ZIG_GLOBAL_CACHE_DIR="${ZIG_GLOBAL_CACHE_DIR:-${CARGO_TARGET_DIR:-$PWD/target}/zig-cache}"

for target in "${targets[@]}"; do
  build_std=()
  link=()
  libdir=$(rustc --print target-libdir --target "$target")
  if ! ls "$libdir"/libstd-*.rlib >/dev/null 2>&1; then
    echo "build-arm: no prebuilt std for $target: building it from rust-src" >&2
    build_std=(-Zbuild-std=std,panic_abort)
    export RUSTC_BOOTSTRAP=1
    # musl's start files (crt1.o, crti.o, …) come with a prebuilt std only, in its
    # `self-contained` folder; without one, the final link takes zig's own, which it builds
    # for the target. Passed to the binary's link alone, so no dependency is rebuilt for it.
    link=(--bin adsim -- -C link-self-contained=no)
  fi
  start=$(date +%s)
  if [ ${#link[@]} -gt 0 ]; then
    cargo-zigbuild rustc --locked --profile board --target "$target" -p adsim "${build_std[@]}" "${link[@]}"
  else
    cargo zigbuild --locked --profile board --target "$target" -p adsim
  fi
  bin="${CARGO_TARGET_DIR:-target}/$target/board/adsim"
  echo "build-arm: $target in $(( $(date +%s) - start )) s: $bin, $(stat -c %s "$bin") bytes; $(file -b "$bin")"
done
