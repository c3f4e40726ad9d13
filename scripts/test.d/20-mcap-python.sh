#!/usr/bin/env bash
# The Python `mcap` package opens a run written by adsim, every message validates against its
# JSON schema, and the Foxglove schema files equal the published `@foxglove/schemas` ones.
set -euo pipefail
cd "$(dirname "$0")/../.."
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT

cargo run -q --locked --profile opt-test --example write_sample_run -p adsim-io -- "$work/sample.mcap"
export ADSIM_SAMPLE_RUN="$work/sample.mcap"

# The published Foxglove JSON schemas (npm package, MIT), pinned to the version we ship.
FOXGLOVE_SCHEMAS=@foxglove/schemas@2.1.0
if command -v npm >/dev/null 2>&1 && command -v node >/dev/null 2>&1; then
  (cd "$work" && npm pack --silent "$FOXGLOVE_SCHEMAS" >/dev/null && tar xzf foxglove-schemas-*.tgz)
  mkdir -p "$work/foxglove-ref"
  node -e '
    const [pkg, out] = process.argv.slice(1);
    const s = require(pkg + "/jsonschema.js");
    for (const n of ["LocationFix", "FrameTransform", "Log"])
      require("fs").writeFileSync(`${out}/foxglove.${n}.json`, JSON.stringify(s[n], null, 2) + "\n");
  ' "$work/package" "$work/foxglove-ref"
  export ADSIM_FOXGLOVE_REFERENCE_DIR="$work/foxglove-ref" ADSIM_REQUIRE_FOXGLOVE_REFERENCE=1
else
  echo "20-mcap-python: npm/node not found: the comparison with the published Foxglove schemas is skipped" >&2
fi

rc=0
.venv/bin/python -m pytest -q -rs crates/adsim-io/tests/python || rc=$?
if [ "$rc" -eq 5 ]; then
  echo "20-mcap-python: pytest collected no tests" >&2
fi
exit "$rc"
