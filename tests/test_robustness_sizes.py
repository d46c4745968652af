"""Every size bounded where it enters, before any allocation (issue 35, item 2).

A scenario's survey lines/points (``lines: 99999999999999999999999`` was exit 70, ``points:
3000000000`` grew to 22.7 GB), a sweep spec's seeds or cases (100,000 seeds printed nothing for
minutes), a file a user names (a named pipe waited forever): each is refused with a sentence
holding the limit and the fix, at once.
"""

from __future__ import annotations

import os
import time

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from diagrams.scenario_check import (MAX_MESH_CELLS, MAX_PROBE_TIME_S, MAX_SENSOR_RATE_HZ,
                                     MAX_SURVEY_PROBES, MIN_PROBE_SPACING_M)
from palpate.app.sweep.spec import MAX_SWEEP_CASES, spec_from_yaml
from palpate.diagrams.scenario import scenario_from_yaml
from palpate.errors import InputError
from palpate.fileio import read_user_text
from tests.test_robustness import call

FAST = settings(max_examples=40, deadline=None)
HUGE = st.one_of(st.integers(MAX_SURVEY_PROBES + 1, 10**30),
                 st.sampled_from([10**23, 3_000_000_000, 1_000_000, 99999999999999999999999]))


def _refused(text: str, *needles: str) -> str:
    t0 = time.process_time()
    with pytest.raises(InputError) as caught:
        scenario_from_yaml(text, where="t.yaml")
    assert time.process_time() - t0 < 5.0  # refused before anything is allocated
    message = str(caught.value)
    for n in needles:
        assert n in message, message
    return message


@FAST
@given(key=st.sampled_from(["lines", "points"]), value=HUGE)
def test_a_huge_survey_in_a_scenario_is_refused_with_the_limit(key, value):
    _refused(f"survey: {{{key}: {value}}}", f"survey.{key}", str(MAX_SURVEY_PROBES))


@FAST
@given(lines=st.integers(2, MAX_SURVEY_PROBES), points=st.integers(2, MAX_SURVEY_PROBES))
def test_the_product_of_lines_and_points_is_bounded(lines, points):
    text = f"survey: {{lines: {lines}, points: {points}, region: [0.0, -5.0, 10.0, 5.0]}}"
    if lines * points <= MAX_SURVEY_PROBES:
        scenario_from_yaml(text, where="t.yaml")  # accepted (reach is preflight's)
    else:
        _refused(text, "probes", str(MAX_SURVEY_PROBES))


@FAST
@given(key=st.sampled_from(["budget", "seed_grid"]), value=HUGE)
def test_adaptive_sizes_are_bounded(key, value):
    v = f"[{value}, 2]" if key == "seed_grid" else value
    _refused(f"survey: {{adaptive: {{{key}: {v}}}}}", f"survey.adaptive.{key}")


@FAST
@given(key=st.sampled_from(["dwell_s", "move_s"]),
       value=st.floats(MAX_PROBE_TIME_S * 1.0001, 1e308))
def test_probe_times_are_bounded(key, value):
    _refused(f"survey: {{{key}: {value!r}}}", f"survey.{key}", f"{MAX_PROBE_TIME_S:g} s")


@FAST
@given(group=st.sampled_from(["accelerometer", "gyroscope", "magnetometer", "barometer"]),
       value=st.floats(MAX_SENSOR_RATE_HZ * 1.0001, 1e308))
def test_sensor_rates_are_bounded(group, value):
    _refused(f"{group}: {{rate_hz: {value!r}}}", f"{group}.rate_hz")


def test_mesh_cells_are_bounded():
    _refused(f"surface: {{mesh_cells: {MAX_MESH_CELLS + 1}}}", "surface.mesh_cells")


@FAST
@given(width=st.floats(0.0, MIN_PROBE_SPACING_M * 3.9), points=st.integers(5, 9))
def test_probes_closer_than_the_spacing_limit_are_refused(width, points):
    text = (f"survey: {{points: {points}, region: [0.14, -0.02, {0.14 + width!r}, 0.02]}}")
    if width / (points - 1) < MIN_PROBE_SPACING_M:
        _refused(text, "survey.region", "mm apart", "widen the region")
    else:
        scenario_from_yaml(text, where="t.yaml")


def test_a_region_ten_nanometres_wide_is_refused_on_the_command_line(tmp_path):
    rc, _, err = call(["simulate", "--region", "0.14,0,0.14000001,0.00000001", "--dry-run",
                       "--out", str(tmp_path / "o")])
    assert rc == 2 and "mm apart" in err, err


@FAST
@given(axis=st.sampled_from(["seeds", "grids", "methods"]),
       n=st.integers(MAX_SWEEP_CASES + 1, MAX_SWEEP_CASES * 3))
def test_a_sweep_axis_over_the_limit_is_refused_before_it_is_read(axis, n):
    values = {"seeds": lambda k: str(k), "grids": lambda k: f"2x{k + 2}",
              "methods": lambda k: "gp"}[axis]
    with pytest.raises(InputError, match=f"'{axis}' lists {n} values.*{MAX_SWEEP_CASES}"):
        spec_from_yaml(f"{axis}: [" + ",".join(values(k) for k in range(n)) + "]")


@FAST
@given(seeds=st.integers(1, 200), grids=st.integers(1, 60), methods=st.integers(1, 2))
def test_the_number_of_sweep_cases_is_bounded(seeds, grids, methods):
    text = ("seeds: [" + ",".join(map(str, range(seeds))) + "]\ngrids: ["
            + ",".join(f"2x{k + 2}" for k in range(grids)) + "]\nmethods: ["
            + ",".join(["gp", "thesis-highest"][:methods]) + "]\n")
    if seeds * grids * methods > MAX_SWEEP_CASES:
        with pytest.raises(InputError, match=f"makes {seeds * grids * methods} cases"):
            spec_from_yaml(text)
    else:
        spec_from_yaml(text)


def test_a_named_pipe_or_an_oversized_file_is_refused_without_reading(tmp_path):
    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    with pytest.raises(InputError, match="named pipe"):
        read_user_text(fifo, fix="give a file")  # would block forever if it were opened
    big = tmp_path / "big.yaml"
    big.write_bytes(b"#" * 2000)
    with pytest.raises(InputError, match="2000 bytes, above the limit of 1000"):
        read_user_text(big, fix="give a file", max_bytes=1000)
    rc, _, err = call(["estimate", str(fifo), "--out", str(tmp_path / "e")])
    assert rc == 2 and "named pipe" in err, err
    assert not (tmp_path / "e").exists()


@pytest.mark.parametrize("text", ["survey: {lines: 99999999999999999999999}",
                                  "survey: {lines: 2, points: 3000000000}",
                                  "survey: {lines: 1000000}", "survey: {dwell_s: 1e308}"])
@pytest.mark.parametrize("command", ["simulate", "deploy"])
def test_the_issues_sizes_are_a_sentence_on_both_dry_runs(tmp_path, text, command):
    scenario = tmp_path / "s.yaml"
    scenario.write_text(text + "\n")
    extra = ["--arm-port", "/dev/null", "--sensor-port", "/dev/null"] if command == "deploy" \
        else []
    rc, _, err = call([command, "--scenario", str(scenario), "--dry-run", *extra,
                       "--out", str(tmp_path / "o")])
    assert rc == 2 and "Traceback" not in err and "use at most" in err, err
