#!/usr/bin/env bash
# The one-way doors between adsim-io's rooms (issue 12; the table is in scripts/check-rooms.py
# and ARCHITECTURE.md): fails with the offending file and line.
set -euo pipefail
cd "$(dirname "$0")/../.."

python3 scripts/check-rooms.py crates/adsim-io/src

# The checker itself must catch a crossing: a protocol that reaches into the run file, a
# grouped `use` into the simulator from the engine, and a `super::` chain out of a room.
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
mkdir -p "$tmp/src/protocol/z12" "$tmp/src/engine" "$tmp/src/run"
printf '%s\n' '// crate::run in a comment is not an import' 'const S: &str = "crate::sim";' \
  'use crate::protocol::decode::Decoder;' 'use crate::run::RunWriter;' >"$tmp/src/protocol/z12/mod.rs"
printf '%s\n' 'use crate::{' '    run::RunReader,' '    sim::Truth,' '};' >"$tmp/src/engine/offline.rs"
printf '%s\n' 'mod inner {' '    use super::super::super::engine::align::Aligner;' '}' >"$tmp/src/run/reader.rs"
if out=$(python3 scripts/check-rooms.py "$tmp/src" 2>&1); then
  echo "check-rooms.py passed a tree with three crossings:" >&2
  echo "$out" >&2
  exit 1
fi
for want in "protocol/z12/mod.rs:4: room \`protocol\` must not use \`run\`" \
  "engine/offline.rs:3: room \`engine\` must not use \`sim\`" \
  "run/reader.rs:2: room \`run\` must not use \`engine\`"; do
  if ! grep -qF "$want" <<<"$out"; then
    echo "check-rooms.py did not report: $want" >&2
    echo "$out" >&2
    exit 1
  fi
done
if [ "$(grep -c ': room ' <<<"$out")" -ne 3 ]; then
  echo "check-rooms.py reported other than the three crossings:" >&2
  echo "$out" >&2
  exit 1
fi
echo "check-rooms self-test: the three planted crossings reported, nothing else"
