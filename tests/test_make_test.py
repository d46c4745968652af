"""`make test` (tools/run_tests.sh, tools/test_summary.py): every stage runs and reports even when
one before it failed, and the last line adds both stages up in pytest's own format."""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _summary_module():
    spec = importlib.util.spec_from_file_location("test_summary",
                                                  ROOT / "tools" / "test_summary.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_stage_lines_are_read_and_added_up():
    m = _summary_module()
    text = "noise\n\x1b[31m===== 1 failed, 829 passed, 2 skipped, 3 warnings in 212.34s " \
           "(0:03:32) =====\x1b[0m\n"
    assert m.stage_summary(text) == ({"failed": 1, "passed": 829, "skipped": 2, "warnings": 3},
                                     212.34)
    assert m.stage_summary("collected 0 items\n") is None
    line = m.combined_line({"passed": 917, "failed": 1, "warnings": 1}, 712.44)
    assert line.strip("= ") == "1 failed, 917 passed, 1 warning in 712.44s"
    assert m.SUMMARY.match(line)                      # the format CI (and this parser) read


FAKE_PYTHON = """#!/usr/bin/env bash
# A stand-in for the venv's python: pytest's stages print a summary and exit as told.
if [ "$1" = "-m" ] && [ "$2" = "pytest" ]; then
  if [[ " $* " == *" not realtime "* ]]; then
    echo "tests/test_a.py::test_x FAILED"
    echo "========== 1 failed, 3 passed in 1.50s =========="; exit 1
  fi
  echo "tests/test_b.py::test_y PASSED"
  echo "========== 2 passed, 1 skipped in 2.25s =========="; exit 0
fi
exec "$REAL_PYTHON" "$@"
"""


def test_the_realtime_stage_runs_after_a_failed_parallel_stage_and_both_are_summed(tmp_path):
    fake = tmp_path / "python"
    fake.write_text(FAKE_PYTHON)
    fake.chmod(0o755)
    env = {**os.environ, "REAL_PYTHON": sys.executable, "PALPATE_NO_CHROMIUM_INSTALL": "1"}
    run = subprocess.run(["bash", "tools/run_tests.sh", str(fake), "true"], cwd=ROOT, env=env,
                         capture_output=True, text=True, timeout=60)
    out = run.stdout
    assert run.returncode == 1, out
    assert "test_b.py::test_y PASSED" in out                   # stage 2 ran after stage 1 failed
    assert "parallel (-n 2, not realtime): FAILED (exit 1): 1 failed, 3 passed in 1.50s" in out
    assert "realtime (one at a time): passed (exit 0): 2 passed, 1 skipped in 2.25s" in out
    last = out.strip().splitlines()[-1]
    assert last.strip("= ") == "1 failed, 5 passed, 1 skipped in 3.75s"
