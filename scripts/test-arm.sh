#!/usr/bin/env bash
# The board check by hand: the same step CI runs (scripts/test.d/55-arm.sh).
exec bash "$(dirname "$0")/test.d/55-arm.sh" "$@"
