"""A full disk leaves nothing behind; what is printed is what was written; silent nonsense is
refused (issue 35, item 7).

A full disk left ``.palpate.lock`` and an empty folder (simulate), a 0-byte lock (estimate),
an empty label folder (texture generate); a deploy with 0 contacts listed outputs it never
wrote; duplicate YAML keys, ``module check --baud 0``, ``deploy --resume D --out OTHER``,
``texture record --survey <a simulate>`` and a texture model with rates 1e308 were accepted;
100,000 contacts with ``--method thesis-highest`` ran out of memory.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from palpate.cli import EXIT_BUG
from palpate.errors import InputError
from tests.test_output_safety import tmpfs
from tests.test_robustness import call

CONTACTS = "line,index,x,y,z,nx,ny,nz\n" + "".join(
    f"{a},{b},{0.14 + 0.01 * b},{0.01 * a},0.03,0,0,1\n" for a in (0, 1) for b in (0, 1))


def _fill(fs: Path, leave: int) -> None:
    """Fill the tmpfs ``fs`` but ``leave`` bytes (a few KB: a lock fits, the outputs do not)."""
    import os

    st_ = os.statvfs(fs)
    free = st_.f_bavail * st_.f_frsize
    (fs / "filler").write_bytes(b"\0" * max(0, free - leave))


def _left(fs: Path) -> list[str]:
    return sorted(str(p.relative_to(fs)) for p in fs.rglob("*") if p.name != "filler")


@pytest.mark.parametrize("argv", [
    ["estimate", "{c}", "--out", "{fs}/e"],
    ["estimate", "{c}", "--method", "thesis-highest", "--out", "{fs}/a/b/e"],
    ["texture", "generate", "--trials", "2", "--out", "{fs}/g"],
    ["texture", "generate", "--trials", "1", "--out", "{fs}/set/g"],
], ids=["estimate", "estimate-nested", "texture-generate", "texture-generate-nested"])
@pytest.mark.parametrize("leave", [0, 6000])
def test_a_full_disk_leaves_nothing_behind(tmp_path, argv, leave):
    (tmp_path / "c.csv").write_text(CONTACTS)
    with tmpfs(tmp_path / "fs", size="64k") as fs:
        _fill(fs, leave)
        rc, _, err = call([a.format(fs=fs, c=tmp_path / "c.csv") for a in argv])
        assert rc == 2 and rc != EXIT_BUG and ("disk is full" in err or "No space" in err), err
        assert _left(fs) == [], _left(fs)  # no lock, no empty folder, no half a set


@pytest.mark.slow
def test_a_full_disk_under_a_simulate_leaves_nothing(tmp_path):
    with tmpfs(tmp_path / "fs", size="64k") as fs:
        _fill(fs, 6000)
        rc, _, err = call(["simulate", "--grid", "2x2", "--out", str(fs / "s")])
        assert rc == 2 and "disk is full" in err, err
        assert _left(fs) == []


def test_a_deploy_lists_only_the_outputs_that_exist(tmp_path):
    from palpate.app.deploy import DEPLOY_OUTPUTS, _written

    (tmp_path / "contacts.csv").write_text("line,index\n")
    (tmp_path / "deploy.json").write_text("{}")
    (tmp_path / "streams").mkdir()
    assert _written(tmp_path) == "; streams/, deploy.json"
    for name in DEPLOY_OUTPUTS:
        target = tmp_path / name.rstrip("/")
        target.parent.mkdir(parents=True, exist_ok=True)
        if not target.exists():
            target.write_text("x")
    assert _written(tmp_path) == "; " + ", ".join(DEPLOY_OUTPUTS)


KEYS = st.sampled_from(["lines", "points", "dwell_s", "move_s", "safe_height_m"])


@settings(max_examples=25, deadline=None)
@given(key=KEYS, a=st.integers(2, 6), b=st.integers(2, 6), flow=st.booleans(),
       top=st.booleans())
def test_a_key_given_twice_is_refused_naming_both_lines(key, a, b, flow, top):
    from palpate.diagrams.scenario import scenario_from_yaml

    if top:
        text = f"survey: {{{key}: {a}}}\nseed: 1\nsurvey: {{{key}: {b}}}\n"
        dup, lines = "survey", (1, 3)
    elif flow:
        text = f"survey: {{{key}: {a}, {key}: {b}}}\n"
        dup, lines = key, (1, 1)
    else:
        text = f"survey:\n  {key}: {a}\n  region: [0.12, -0.02, 0.18, 0.02]\n  {key}: {b}\n"
        dup, lines = key, (2, 4)
    with pytest.raises(InputError, match=rf"key '{dup}' is given twice \(lines {lines[0]} "
                                         rf"and {lines[1]}\)"):
        scenario_from_yaml(text, where="s.yaml")


def test_a_sweep_spec_key_given_twice_is_refused():
    from palpate.app.sweep.spec import spec_from_yaml

    with pytest.raises(InputError, match="key 'seeds' is given twice"):
        spec_from_yaml("seeds: [0]\nmethods: [gp]\nseeds: [1]\n")


@settings(max_examples=25, deadline=None)
@given(baud=st.one_of(st.integers(-10**12, 1199), st.integers(10_500_001, 10**15)))
def test_module_check_refuses_a_baud_rate_no_link_has(baud):
    from palpate.app.module_check import check_module

    with pytest.raises(InputError, match=f"--baud is {baud}"):
        check_module("/dev/null", baudrate=baud)


def test_resume_with_another_out_is_refused(tmp_path):
    d = tmp_path / "D"
    d.mkdir()
    (d / "scenario.yaml").write_text("{}\n")
    rc, _, err = call(["deploy", "--resume", str(d), "--out", str(tmp_path / "OTHER"),
                       "--arm-port", "/dev/null", "--sensor-port", "/dev/null"])
    assert rc == 2 and "differs from --resume" in err, err
    assert not (tmp_path / "OTHER").exists()


def test_texture_record_over_a_simulated_survey_is_refused(tmp_path):
    from palpate.fileio import atomic_output_dir

    with atomic_output_dir(tmp_path / "sim", command="palpate simulate") as tmp:
        (tmp / "contacts.csv").write_text(CONTACTS)
    rc, _, err = call(["texture", "record", "--survey", str(tmp_path / "sim"), "--label", "A",
                       "--arm-port", "/dev/null", "--sensor-port", "/dev/null", "--out",
                       str(tmp_path / "rec")])
    assert rc == 2 and "holds the outputs of `palpate simulate`" in err, err
    assert not (tmp_path / "rec").exists()


@settings(max_examples=25, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(key=st.sampled_from(["rates_hz", "speed_m_s"]), end=st.sampled_from(["min", "max"]),
       value=st.one_of(st.floats(1e6, 1e308), st.floats(-1e308, 0.0), st.just(True),
                       st.just("fast")))
def test_a_model_with_unphysical_rates_or_speeds_is_refused(tmp_path, key, end, value):
    from palpate.app.texture.model import check_model_ranges

    model = {"rates_hz": {"min": 2200.0, "max": 2200.0},
             "speed_m_s": {"min": 0.02, "max": 0.03}}
    model[key][end] = value
    with pytest.raises(InputError, match=rf"{key}\.{end} is"):
        check_model_ranges(model, where="m.json")
    model[key][end] = 2200.0 if key == "rates_hz" else 0.025
    check_model_ranges(model, where="m.json")


def test_more_contacts_than_the_limit_are_refused_before_the_quality_check(tmp_path,
                                                                          monkeypatch):
    import palpate.app.estimate as est
    from palpate.systems import contact_quality

    n_lines = 150
    n_points = est.MAX_CONTACTS // n_lines + 1  # one line more than MAX_CONTACTS
    assert n_lines * n_points > est.MAX_CONTACTS
    rows = "".join(f"{a},{b},{0.10 + 0.001 * b},{-0.03 + 0.002 * a},0.03,0,0,1\n"
                   for a in range(n_lines) for b in range(n_points))
    (tmp_path / "c.csv").write_text("line,index,x,y,z,nx,ny,nz\n" + rows)

    def never(*a, **k):
        raise AssertionError("the N^2 quality check ran")

    monkeypatch.setattr(contact_quality, "classify_contacts", never)
    monkeypatch.setattr(est, "classify_contacts", never, raising=False)
    rc, _, err = call(["estimate", str(tmp_path / "c.csv"), "--method", "thesis-highest",
                       "--out", str(tmp_path / "e")])
    assert rc == 2 and f"above the limit of {est.MAX_CONTACTS}" in err, err
    assert not (tmp_path / "e").exists()


def test_the_manifest_of_a_refused_run_is_untouched(tmp_path):
    from palpate.fileio import atomic_output_dir, read_manifest

    with atomic_output_dir(tmp_path / "e", command="palpate estimate") as tmp:
        (tmp / "summary.json").write_text(json.dumps({"method": "gp"}))
    before = read_manifest(tmp_path / "e")
    rc, _, _ = call(["estimate", str(tmp_path / "nothing.csv"), "--out", str(tmp_path / "e")])
    assert rc == 2 and read_manifest(tmp_path / "e") == before
