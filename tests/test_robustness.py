"""Nothing a user gives crashes palpate, nothing it recorded is lost (issue 12).

Property-based: random bytes, random CSV, random YAML and random numbers fed to every command's
input parsing through ``palpate.cli.main`` in-process. Each call must either succeed or print a
sentence naming the problem and exit non-zero; never raise (a traceback), never leave anything
half-written, never lose rows already recorded. Plus one test per case the adversarial pass of
the issue found.
"""

from __future__ import annotations

import contextlib
import io
import json
import re
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from palpate.cli import EXIT_BUG, main

SETTINGS = settings(max_examples=60, deadline=None,
                    suppress_health_check=[HealthCheck.function_scoped_fixture,
                                           HealthCheck.too_slow])


def call(argv: list[str]) -> tuple[int, str, str]:
    """Run ``palpate ARGV`` in-process: (exit status, stdout, stderr). An exception escaping
    main (a traceback) fails the test; argparse's exit is a status like any other."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            rc = main(argv)
        except SystemExit as stop:  # argparse: usage and a sentence, status 2
            rc = stop.code if isinstance(stop.code, int) else 2
    return rc, out.getvalue(), err.getvalue()


def assert_sentence_or_success(rc: int, err: str) -> None:
    # Seen in --hypothesis-show-statistics: how often each outcome and error kind came up.
    event("success" if rc == 0 else (err.strip().splitlines() or ["?"])[-1].split(":")[1:3]
          .__repr__()[:60])
    assert rc != EXIT_BUG, err
    assert "Traceback" not in err, err
    if rc != 0:
        assert rc == 2, (rc, err)
        last = err.strip().splitlines()[-1] if err.strip() else ""
        assert "error" in last and len(last) > 20, err


def fresh(tmp_path: Path) -> Path:
    """A new empty folder per example (hypothesis runs many examples in one test)."""
    import tempfile

    return Path(tempfile.mkdtemp(dir=tmp_path))


def tree(path: Path) -> dict[str, bytes]:
    return {str(p.relative_to(path)): p.read_bytes() for p in sorted(path.rglob("*"))
            if p.is_file()} if path.exists() else {}


@pytest.fixture(autouse=True)
def _show_bugs(monkeypatch):
    monkeypatch.delenv("PALPATE_TRACEBACK", raising=False)


# -- strategies ------------------------------------------------------------------------------------

NUMBER_TEXT = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.floats(-1.0, 1.0).map(lambda v: f"{v:.4f}"),
    st.integers(-10, 10).map(str),
    st.sampled_from(["", "nan", "-inf", "1e30", "0x10", "1,5", " ", "abc", "1e-320", "１"]),
)


@st.composite
def contacts_csv(draw) -> bytes:
    """A CSV that looks like contacts: a (possibly damaged) header and rows of number-ish cells."""
    columns = ["line", "index", "x", "y", "z", "nx", "ny", "nz"]
    header = draw(st.permutations(columns + draw(st.sampled_from([[], ["t"], ["crc"]]))))
    if draw(st.integers(0, 3)) == 0:
        header = header[:draw(st.integers(0, len(header)))]
    rows = []
    for line in range(draw(st.integers(0, 3))):
        for index in range(draw(st.integers(0, 4))):
            cells = {"line": str(line), "index": str(index),
                     "x": f"{0.1 + 0.02 * index:.4f}", "y": f"{0.02 * line:.4f}",
                     "z": "0.02", "nx": "0", "ny": "0", "nz": "1", "t": "1.0", "crc": "0"}
            if draw(st.integers(0, 5)) == 0:
                cells[draw(st.sampled_from(header or ["x"]))] = draw(NUMBER_TEXT)
            rows.append(",".join(cells.get(c, "0") for c in header))
    text = "\n".join([",".join(header), *rows]) + draw(st.sampled_from(["", "\n", "\r\n"]))
    data = text.encode()
    if draw(st.integers(0, 3)) == 0:  # a few damaged bytes
        pos = draw(st.integers(0, max(0, len(data) - 1)))
        data = data[:pos] + draw(st.binary(max_size=4)) + data[pos + 1:]
    return data


@st.composite
def imu_csv(draw) -> bytes:
    columns = draw(st.sampled_from([["t", "ax", "ay", "az", "gx", "gy", "gz"],
                                    ["t", "ax", "ay", "az", "gx", "gy", "gz", "mx", "my", "mz"],
                                    ["t", "ax", "gx"], []]))
    rows = []
    t = 0.0
    for _ in range(draw(st.integers(0, 30))):
        t += draw(st.sampled_from([0.01] * 40 + [0.02, 0.0, -0.01, 5.0]))
        cells = [f"{t:.4f}"] + ["0.1"] * (len(columns) - 1)
        if columns and draw(st.integers(0, 29)) == 0:
            cells[draw(st.integers(0, len(columns) - 1))] = draw(NUMBER_TEXT)
        rows.append(",".join(cells))
    return ("\n".join([",".join(columns), *rows]) + "\n").encode()


YAML_SCALAR = st.one_of(st.floats(allow_nan=True, allow_infinity=True).map(repr),
                        st.integers(-10**6, 10**6).map(str),
                        st.sampled_from(["", "[]", "[1, 2]", "{}", "true", "null", "'x'", "-.inf",
                                         ".nan", "[0, 0, 0, 0]", "[11, 11, 12, 13]"]))
SCENARIO_KEYS = [
    "seed", "plant.time_step", "servo.q0", "module.static_friction", "module.dynamic_friction",
    "survey.lines", "survey.points", "survey.region", "survey.force_limit_N",
    "survey.descent_speed_mps", "surface.name", "surface.mesh_scale", "surface.size",
    "hardware.control_period_s", "hardware.read_retries", "hardware.joint_ids",
    "hardware.stream_timeout_s", "hardware.latency_timer_ms", "hardware.on_fault",
    "barometer.rate_hz", "nonexistent.key", "survey.safe_height_m",
]


@st.composite
def scenario_yaml(draw) -> bytes:
    lines = []
    groups: dict[str, list[str]] = {}
    for key in draw(st.lists(st.sampled_from(SCENARIO_KEYS), max_size=4, unique=True)):
        group, _, name = key.rpartition(".")
        groups.setdefault(group, []).append(f"{name}: {draw(YAML_SCALAR)}")
    for group, items in groups.items():
        if group:
            lines.append(f"{group}:")
            lines += [f"  {item}" for item in items]
        else:
            lines += items
    data = "\n".join(lines).encode()
    if draw(st.integers(0, 4)) == 0:
        data = draw(st.binary(max_size=60))
    return data


# -- the properties --------------------------------------------------------------------------------

@SETTINGS
@given(data=st.one_of(st.binary(max_size=300), contacts_csv()),
       method=st.sampled_from(["thesis-highest", "gp"]),
       mesh_samples=st.sampled_from(["9"] * 8 + ["2", "1", "0", "-3", "100000", "x"]))
def test_estimate_on_any_input(tmp_path, data, method, mesh_samples):
    tmp_path = fresh(tmp_path)
    path = tmp_path / "contacts.csv"
    path.write_bytes(data)
    out = tmp_path / "out"
    before = tree(out)
    rc, _, err = call(["estimate", str(path), "--method", method, "--mesh-samples", mesh_samples,
                       "--out", str(out)])
    assert_sentence_or_success(rc, err)
    if rc == 0:
        assert sorted(tree(out)) == [".palpate-outputs", "patches.json", "summary.json",
                                     "surface.obj", "surface.ply"]  # the manifest: what wrote them
        # The thesis patches need 2 lines of 2; the GP takes 3 scattered contacts spanning an area.
        least = 4 if method.startswith("thesis") else 3
        assert json.loads((out / "summary.json").read_text())["contacts"] >= least
    else:
        assert tree(out) == before  # nothing half-written
    assert path.read_bytes() == data  # the input is never touched
    assert not (out / ".palpate.lock").exists()


@SETTINGS
@given(data=st.one_of(st.binary(max_size=300), imu_csv()),
       rate=st.sampled_from(["100"] * 12 + ["0", "-5", "nan", "inf", "1e308", "abc", "99.5"]),
       beta=st.sampled_from(["0.1"] * 8 + ["-1", "nan"]),
       to_input=st.sampled_from([False] * 8 + [True]))
def test_fuse_on_any_input(tmp_path, data, rate, beta, to_input):
    tmp_path = fresh(tmp_path)
    path = tmp_path / "imu.csv"
    path.write_bytes(data)
    out = path if to_input else tmp_path / "q.csv"
    rc, _, err = call(["fuse", str(path), "--rate", rate, "--beta", beta, "--out", str(out)])
    assert_sentence_or_success(rc, err)
    assert path.read_bytes() == data  # never replaced, not even with --out equal to it
    if rc == 0:
        lines = out.read_text().splitlines()
        assert lines[0] == "t,qw,qx,qy,qz" and len(lines) >= 2
    elif not to_input:
        assert not out.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) <= ["imu.csv", "q.csv"]  # no temporary


@SETTINGS
@given(data=scenario_yaml(), grid=st.sampled_from([None] * 6 + ["2x2", "0x3", "1x5", "axb",
                                                               "3x-1", "100x100"]),
       region=st.sampled_from([None] * 6 + ["0.1,-0.02,0.2,0.02", "nan,0,1,1", "1,2,3",
                                            "0.3,0,0.1,0"]))
def test_simulate_checks_scenario_and_options_before_running(tmp_path, data, grid, region):
    """The scenario and options are parsed and checked; the --out below a file is refused before
    any survey runs (so no example here runs a simulation)."""
    tmp_path = fresh(tmp_path)
    path = tmp_path / "scenario.yaml"
    path.write_bytes(data)
    (tmp_path / "file").write_text("x")
    argv = ["simulate", "--scenario", str(path), "--out", str(tmp_path / "file" / "out"),
            "--no-progress"]
    argv += ["--grid", grid] if grid else []
    argv += ["--region", region] if region else []
    rc, _, err = call(argv)
    assert rc != 0
    assert_sentence_or_success(rc, err)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file", "scenario.yaml"]


@SETTINGS
@given(scenario=scenario_yaml(), contacts=st.one_of(st.binary(max_size=200), contacts_csv()),
       misses=st.binary(max_size=60), torn=st.binary(max_size=40))
def test_deploy_resume_on_any_recorded_directory_loses_nothing(tmp_path, scenario, contacts,
                                                               misses, torn):
    """--resume of a directory holding random files: a sentence (the ports do not exist, so no
    survey starts); the recorded rows are never lost: a cut torn tail is kept in .torn."""
    tmp_path = fresh(tmp_path)
    from palpate.io.recorded_rows import CONTACT_HEADER
    from palpate.io.append_log import with_crc

    out = tmp_path / "run"
    out.mkdir()
    (out / "scenario.yaml").write_bytes(scenario if scenario.strip() else b"{}")
    whole = (CONTACT_HEADER + "\n" + with_crc("0,0,0.1,0,0.02,0,0,1,1.0") + "\n").encode()
    recorded = contacts if contacts[:4] != b"line" else whole + torn
    (out / "contacts.csv").write_bytes(recorded)
    (out / "misses.csv").write_bytes(misses)
    rc, _, err = call(["deploy", "--resume", str(out), "--arm-port", str(tmp_path / "no-arm"),
                       "--sensor-port", str(tmp_path / "no-sensor")])
    assert rc == 2
    assert_sentence_or_success(rc, err)
    after = (out / "contacts.csv").read_bytes()
    kept = (out / "contacts.csv.torn").read_bytes() if (out / "contacts.csv.torn").exists() \
        else b""
    assert after + kept[:-1] == recorded if kept else after == recorded
    assert not (out / ".palpate.lock").exists()


@SETTINGS
@given(scenario=scenario_yaml(),
       grid=st.sampled_from([None] * 4 + ["2x2", "0x0", "2x", "9999x9999", "-1x2"]),
       region=st.sampled_from([None] * 4 + ["0.12,-0.03,0.2,0.03", "inf,0,0,0", "a,b,c,d"]),
       rate=st.sampled_from(["1"] * 16 + ["0", "-1", "nan", "2", "1e-300"]),
       method=st.sampled_from([None] * 4 + ["gp", "nope", "thesis-highest"]))
def test_deploy_options_and_scenario_on_any_input(tmp_path, scenario, grid, region, rate,
                                                  method):
    """Random scenario and options with ports that do not exist: a sentence (at the latest the
    device preflight), nothing written into --out."""
    tmp_path = fresh(tmp_path)
    path = tmp_path / "s.yaml"
    path.write_bytes(scenario)
    argv = ["deploy", "--arm-port", str(tmp_path / "no-arm"), "--sensor-port",
            str(tmp_path / "no-sensor"), "--scenario", str(path), "--out", str(tmp_path / "out"),
            "--real-time-rate", rate]
    for option, value in (("--grid", grid), ("--region", region), ("--method", method)):
        argv += [option, value] if value is not None else []
    rc, _, err = call(argv)
    assert rc == 2
    assert_sentence_or_success(rc, err)
    assert not (tmp_path / "out").exists()


@SETTINGS
@given(contacts=st.binary(max_size=200), metrics=st.binary(max_size=80),
       speed=st.sampled_from(["10"] * 8 + ["nan", "-1", "1e9"]),
       texture=st.sampled_from(["C"] * 8 + ["all", "Z", ""]))
def test_texture_on_any_survey_directory(tmp_path, contacts, metrics, speed, texture):
    tmp_path = fresh(tmp_path)
    survey = tmp_path / "survey"
    (survey / "report").mkdir(parents=True)
    (survey / "contacts.csv").write_bytes(contacts)
    (survey / "report" / "metrics.json").write_bytes(metrics)
    rc, _, err = call(["texture", "--survey", str(survey), "--speed", speed, "--texture", texture,
                       "--out", str(tmp_path / "out")])
    assert rc != 0  # random bytes are never a survey
    assert_sentence_or_success(rc, err)
    assert not (tmp_path / "out").exists()


# -- the cases of the issue, one each --------------------------------------------------------------

def _write_scenario(tmp_path, text: str) -> str:
    path = tmp_path / "s.yaml"
    path.write_text(text)
    return str(path)


@pytest.mark.parametrize("text, message", [
    ("hardware:\n  control_period_s: 0\n", "'hardware.control_period_s' is 0"),
    ("hardware:\n  read_retries: -3\n", "'hardware.read_retries' is -3"),
    ("hardware:\n  joint_ids: [11, 11, 12, 13]\n", "give each joint its own ID"),
    ("hardware:\n  stream_timeout_s: .nan\n", "'hardware.stream_timeout_s' is nan"),
    ("hardware:\n  latency_timer_ms: -10\n", "'hardware.latency_timer_ms' is -10"),
    ("servo:\n  q0: [.nan, 0, 0, 0]\n", "'servo.q0[0]' is nan"),
    ("module:\n  static_friction: -0.5\n", "'module.static_friction' is -0.5"),
    ("plant:\n  time_step: .inf\n", "'plant.time_step' is inf"),
    ("plant:\n  time_step: 0.5\n", "the pad's force runs past survey.force_limit_N"),
])
def test_meaningless_scenario_numbers_are_a_sentence(tmp_path, text, message):
    rc, _, err = call(["simulate", "--scenario", _write_scenario(tmp_path, text),
                       "--out", str(tmp_path / "out")])
    assert rc == 2 and message in err, err
    assert not (tmp_path / "out").exists()


def test_every_accepted_time_step_keeps_the_force_within_the_limit_by_construction():
    """max_time_step: the force gained over one step plus one barometer period while
    descending stays within a quarter of the limit; the bundled scenarios are inside it."""
    from palpate.diagrams.scenario import Scenario, load_scenario
    from palpate.diagrams.scenario_check import FORCE_STEP_FRACTION, max_time_step
    from palpate.diagrams.scenario import default_scenario_path

    s = Scenario()
    dt = max_time_step(s)
    gain = s.module.compression_stiffness_N_per_m * s.survey.descent_speed_mps * (
        dt + 1.0 / s.barometer.rate_hz)
    assert gain == pytest.approx(FORCE_STEP_FRACTION * s.survey.force_limit_N)
    assert 0.01 <= dt < 0.5  # the default 10 ms accepted, the 0.5 s refused
    for path in default_scenario_path().parent.glob("*.yaml"):
        assert load_scenario(path).plant.time_step <= dt, path


@pytest.mark.parametrize("name", ["scenario", "contacts", "metrics"])
def test_a_file_that_is_not_utf8_is_a_sentence(tmp_path, name):
    bad = b"\xff\xfe\x00garbage\x81\n"
    if name == "scenario":
        path = tmp_path / "s.yaml"
        path.write_bytes(bad)
        rc, _, err = call(["simulate", "--scenario", str(path), "--out", str(tmp_path / "o")])
    elif name == "contacts":
        path = tmp_path / "c.csv"
        path.write_bytes(bad)
        rc, _, err = call(["estimate", str(path), "--out", str(tmp_path / "o")])
    else:
        survey = tmp_path / "survey"
        (survey / "report").mkdir(parents=True)
        (survey / "contacts.csv").write_text(
            "line,index,x,y,z,nx,ny,nz\n0,0,0.1,0,0.02,0,0,1\n0,1,0.2,0,0.02,0,0,1\n"
            "1,0,0.1,0.02,0.02,0,0,1\n1,1,0.2,0.02,0.02,0,0,1\n")
        (survey / "report" / "metrics.json").write_bytes(bad)
        rc, _, err = call(["texture", "--survey", str(survey), "--out", str(tmp_path / "o")])
    assert rc == 2 and ("UTF-8" in err or "cannot be read as JSON" in err), err
    assert "Traceback" not in err and not (tmp_path / "o").exists()


def _contacts_file(tmp_path, rows) -> str:
    path = tmp_path / "c.csv"
    path.write_text("line,index,x,y,z,nx,ny,nz\n" + "\n".join(rows) + "\n")
    return str(path)


def test_contacts_far_away_or_at_one_point_are_refused(tmp_path):
    far = ["0,0,1e30,0,0.02,0,0,1", "0,1,0.2,0,0.02,0,0,1", "1,0,0.1,0.02,0.02,0,0,1",
           "1,1,0.2,0.02,0.02,0,0,1"]
    rc, _, err = call(["estimate", _contacts_file(tmp_path, far), "--out", str(tmp_path / "o")])
    assert rc == 2 and "c.csv line 2: x is 1e30 m" in err, err
    one = [f"{a},{i},0.15,0.01,0.02,0,0,1" for a in (0, 1) for i in (0, 1)]
    rc, _, err = call(["estimate", _contacts_file(tmp_path, one), "--out", str(tmp_path / "o")])
    assert rc == 2 and "all 4 contacts are at one (x, y)" in err, err
    assert not (tmp_path / "o").exists()


def test_horizontal_or_inward_normals_are_warned_naming_the_rows(tmp_path):
    rows = ["0,0,0.1,0,0.02,0,0,1", "0,1,0.2,0,0.02,1,0,0", "1,0,0.1,0.02,0.02,0,0,-1",
            "1,1,0.2,0.02,0.02,0,0,1"]
    rc, _, err = call(["estimate", _contacts_file(tmp_path, rows), "--method", "thesis-highest",
                       "--out", str(tmp_path / "o")])
    assert "warning: c.csv: 2 contact normal(s) are horizontal or point down" in err, err
    assert "line(s) 3, 4" in err


def test_size_limits_are_named_up_front(tmp_path):
    from palpate.io.contacts import MAX_CONTACTS
    from palpate.app.estimate import MAX_ESTIMATE_GP_CONTACTS

    rows = [f"{a},{i},{0.1 + 1e-5 * i:.5f},{0.001 * a:.4f},0.02,0,0,1"
            for a in range(101) for i in range(100)]
    path = _contacts_file(tmp_path, rows)
    rc, _, err = call(["estimate", path, "--out", str(tmp_path / "o")])
    assert rc == 2 and ("10100 contacts, above the GP's limit of "
                        f"{MAX_ESTIMATE_GP_CONTACTS}") in err, err
    rc, _, err = call(["estimate", path, "--method", "thesis-highest", "--mesh-samples",
                       "100000", "--out", str(tmp_path / "o")])
    assert rc == 2 and "--mesh-samples: --mesh-samples 100000 makes a mesh" in err, err
    assert not (tmp_path / "o").exists()
    big = tmp_path / "big.csv"
    with open(big, "w") as f:
        f.write("line,index,x,y,z,nx,ny,nz\n")
        f.write("0,0,0.1,0,0.02,0,0,1\n" * (MAX_CONTACTS + 1))
    rc, _, err = call(["estimate", str(big), "--out", str(tmp_path / "o")])
    assert rc == 2 and f"above the limit of {MAX_CONTACTS} contacts" in err, err


def test_a_large_grid_says_how_long_it_will_take_or_is_refused(tmp_path):
    from palpate.diagrams.scenario import Scenario
    from palpate.app.preflight import check_survey_size

    s = Scenario()
    s.survey.lines, s.survey.points = 100, 100
    with pytest.raises(Exception, match="10000 probes, above the GP estimator's limit"):
        check_survey_size(s, "gp", where="--grid")
    # The thesis patches take the largest grid a survey may have (the estimate's own limit,
    # palpate.app.estimate.MAX_CONTACTS, is above it), with the time it will take said first.
    assert check_survey_size(s, "thesis-highest", where="--grid").startswith("10000 probes: up to")
    s.survey.lines, s.survey.points = 40, 40
    text = check_survey_size(s, "thesis-highest", where="--grid")
    assert text.startswith("1600 probes: up to") and " h of survey time" in text
    s.survey.lines, s.survey.points = 5, 5
    assert check_survey_size(s, "gp", where="--grid") is None


def test_simulate_refuses_a_bad_out_before_the_survey(tmp_path):
    import time

    (tmp_path / "file").write_text("x")
    t0 = time.process_time()
    rc, _, err = call(["simulate", "--grid", "2x2", "--out", str(tmp_path / "file")])
    assert rc == 2 and "is an existing file, not a directory" in err, err
    assert time.process_time() - t0 < 30  # refused before simulating (a 2x2 survey is longer)


@pytest.mark.parametrize("vertices, message", [
    (np.array([[0, 0, 0], [150.0, 0, 0], [0, 120.0, 30.0]]), "(millimetres?)"),
    (np.array([[0.1, 0, 0], [0.2, 0, 0.01], [0.3, 0, 0.02]]), "degenerate"),
    (np.array([[0.1, 0, 0], [np.nan, 0, 0], [0.3, 0.1, 0.02]]), "vertex 2 is"),
])
def test_mesh_vertices_in_mm_or_degenerate_are_a_sentence(vertices, message):
    from palpate.errors import InputError
    from palpate.app.preflight import check_surface_vertices

    with pytest.raises(InputError, match=re.escape(message)):
        check_surface_vertices(vertices, where="surface.mesh")
    ok = np.array([[0.1, -0.05, 0], [0.2, -0.05, 0], [0.1, 0.05, 0.02], [0.2, 0.05, 0.02]])
    check_surface_vertices(ok, [[0, 1, 2], [1, 3, 2]])
    with pytest.raises(InputError, match="total area"):
        check_surface_vertices(ok, [[0, 0, 1], [2, 2, 3]])


def test_texture_without_metrics_says_what_it_assumed(tmp_path):
    from argparse import Namespace

    from palpate.app.texture.slide import load_survey

    survey = tmp_path / "survey"
    survey.mkdir()
    (survey / "contacts.csv").write_text(
        "line,index,x,y,z,nx,ny,nz\n0,0,0.1,0,0.02,0,0,1\n0,1,0.2,0,0.02,0,0,1\n"
        "1,0,0.1,0.02,0.02,0,0,1\n1,1,0.2,0.02,0.02,0,0,1\n")
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        scenario, *_ = load_survey(Namespace(survey=str(survey), scenario=None, seed=None))
    assert "report/metrics.json does not exist" in err.getvalue()
    assert f"assuming the surface {scenario.surface.name!r} of the default scenario" in \
        err.getvalue()


def test_fuse_names_gaps_refuses_jumps_and_its_own_input(tmp_path):
    path = tmp_path / "imu.csv"
    t = np.r_[np.arange(0, 1, 0.01), np.arange(1.05, 2, 0.01)]
    path.write_text("t,ax,ay,az,gx,gy,gz\n" + "".join(f"{v:.4f},0,0,9.81,0,0,0\n" for v in t))
    rc, _, err = call(["fuse", str(path), "--rate", "100", "--out", str(tmp_path / "q.csv")])
    assert rc == 0 and "1 gap(s) in t, about 5 samples missing (after sample 100" in err, err
    t = np.r_[np.arange(0, 1, 0.01), np.arange(100, 101, 0.01)]
    path.write_text("t,ax,ay,az,gx,gy,gz\n" + "".join(f"{v:.4f},0,0,9.81,0,0,0\n" for v in t))
    rc, _, err = call(["fuse", str(path), "--rate", "100", "--out", str(tmp_path / "q.csv")])
    assert rc == 2 and "t jumps from 0.99 s to 100 s between samples 100 and 101" in err, err
    before = path.read_bytes()
    rc, _, err = call(["fuse", str(path), "--rate", "100", "--out", str(path)])
    assert rc == 2 and "is the input file" in err and path.read_bytes() == before


def test_numba_without_a_writable_cache_compiles_in_memory(monkeypatch):
    import numba.core.caching as caching

    from palpate.systems import madgwick

    monkeypatch.setattr(caching.CacheImpl, "_locator_classes", [])  # no folder is writable
    monkeypatch.setenv("PALPATE_NO_AOT", "1")  # numba's JIT, not the ahead-of-time module
    madgwick.kernel.cache_clear()
    try:
        k = madgwick.kernel()
        state = np.zeros(7)
        state[0] = 1.0
        samples = np.zeros((3, 9))
        samples[:, 5] = 9.81
        assert k.py_func is madgwick._run
        q = madgwick.fuse(samples[:, :3], samples[:, 3:6], None, rate_hz=100.0, beta=0.1).q_NS
        assert np.allclose(np.linalg.norm(q, axis=1), 1.0)
    finally:
        madgwick.kernel.cache_clear()


@pytest.mark.slow
def test_at_the_longest_accepted_step_the_force_limit_holds_and_outputs_replace_the_old(
        tmp_path):
    """A 2x2 simulated survey at max_time_step (17.5 ms by default; 0.5 s gave 5.2 N): the
    largest pad force stays within survey.force_limit_N. The output directory held an earlier
    run's outputs: the ones this run does not write are gone, a user's file is kept."""
    from palpate.diagrams.scenario import Scenario
    from palpate.diagrams.scenario_check import max_time_step

    s = Scenario()
    step = max_time_step(s)
    path = tmp_path / "s.yaml"
    path.write_text(f"plant:\n  time_step: {step:.6f}\n")
    out = tmp_path / "out"
    out.mkdir()
    (out / "old_only.json").write_text("{}")  # an output of an earlier, larger run
    (out / ".palpate-outputs").write_text("old_only.json\ncontacts.csv\n")
    (out / "mine.txt").write_text("kept")
    rc, _, err = call(["simulate", "--scenario", str(path), "--grid", "2x2", "--out", str(out),
                       "--no-progress"])
    assert rc == 0, err
    metrics = json.loads((out / "report" / "metrics.json").read_text())
    assert metrics["probes"]["contacts"] == 4
    assert metrics["max_contact_force_N"] <= s.survey.force_limit_N
    assert not (out / "old_only.json").exists() and (out / "mine.txt").read_text() == "kept"
    assert (out / "surface.obj").exists() and not (out / ".palpate.lock").exists()


@pytest.mark.parametrize("argv", [
    ["texture", "--survey", "{d}", "--out", "{f}"],
    ["texture", "evaluate", "{d}", "--out", "{f}"],
    ["texture", "plates", "--out", "{f}"],
    ["texture", "record", "--arm-port", "/dev/null", "--sensor-port", "/dev/null", "--survey",
     "{d}", "--label", "B", "--out", "{f}"],
])
def test_texture_outputs_that_cannot_be_written_are_refused_first(tmp_path, argv, capsys):
    """--out an existing file: a sentence naming --out before any slide, device or training."""
    f = tmp_path / "a_file"
    f.write_text("keep me")
    rc = main([a.format(d=tmp_path, f=f) for a in argv])
    err = capsys.readouterr().err
    assert rc == 2 and "--out" in err and "Traceback" not in err
    assert f.read_text() == "keep me"


@pytest.mark.parametrize("argv", [
    ["sweep", "{f}", "--out", "{o}", "--workers", "0"],
    ["estimate", "{c}", "--pad-calibration", "{f}", "--out", "{o}"],
])
def test_non_utf8_spec_and_calibration_files_get_a_sentence(tmp_path, argv, capsys):
    f = tmp_path / "bad.yaml"
    f.write_bytes(b"key: \xff\xfe value\n")
    c = tmp_path / "c.csv"
    c.write_text("line,index,x,y,z,nx,ny,nz\n" + "".join(
        f"{a},{b},{0.14 + 0.01 * b},{0.01 * a},0.03,0,0,1\n" for a in (0, 1) for b in (0, 1)))
    rc = main([a.format(f=f, o=tmp_path / "out", c=c) for a in argv])
    err = capsys.readouterr().err
    assert rc == 2 and "not UTF-8" in err and "bad.yaml" in err and "Traceback" not in err
