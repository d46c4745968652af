#!/usr/bin/env bash
# `make test`: ruff, then the two pytest stages (the parallel one, then the wall-clock `realtime`
# tests one at a time). Every stage runs and reports even when an earlier one failed; the end is
# one summary: a line per stage, then one pytest-style line adding both stages up ("N passed,
# M failed, ... in S s", the line CI reads). Exit status: 0 when every stage passed, else 1.
#   tools/run_tests.sh PYTHON RUFF
set -uo pipefail
PY=${1:-.venv/bin/python}
RUFF=${2:-.venv/bin/ruff}
logs=$(mktemp -d)
color=()
[ -t 1 ] && color=(--color=yes)   # the output goes through tee: keep pytest's colours on a terminal
trap 'rm -rf "$logs"' EXIT

"$RUFF" check .
ruff_rc=$?

bash tools/ensure_chromium.sh

"$PY" -m pytest -n 2 -m 'not realtime' --durations=15 "${color[@]}" 2>&1 | tee "$logs/parallel.log"
parallel_rc=${PIPESTATUS[0]}

# The wall-clock tests one at a time, a line per test as it finishes (several minutes).
"$PY" -m pytest -m realtime -v --durations=5 "${color[@]}" 2>&1 | tee "$logs/realtime.log"
realtime_rc=${PIPESTATUS[0]}

"$PY" tools/test_summary.py --ruff "$ruff_rc" \
  "parallel (-n 2, not realtime)" "$parallel_rc" "$logs/parallel.log" \
  "realtime (one at a time)" "$realtime_rc" "$logs/realtime.log"
