"""palpate sweep (palpate/app/sweep/): the spec, the cases, and a small sweep on a local Dask
cluster of 2 workers checked against the same cases run one by one in this process."""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import os
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from palpate.errors import InputError
from palpate.app.sweep.cases import expand
from palpate.app.sweep.run import run_sweep
from palpate.app.sweep.spec import spec_from_yaml
from palpate.app.sweep.table import comparable, read_results
from palpate.app.sweep.worker import run_group

# The cheapest surveys: 2x2, a lower travel height and shorter dwell and moves (about 17 s
# simulated each). Two surveys that run and one that the slow test's runner makes fail in its
# worker (the case is recorded as an error and the sweep goes on).
SPEC = """
overrides: {survey.safe_height_m: 0.05, survey.dwell_s: 0.3, survey.move_s: 0.5}
surfaces:
  - name: convex_peak
  - name: tilted_plane
  - name: flat
    label: fails
    overrides: {survey.region: [0.16, -0.01, 0.18, 0.01]}  # on the flat surface (issue 34)
grids: [2x2]
seeds: [0]
methods: [gp, thesis-m2]
"""


# ---- the spec and the cases (fast) ---------------------------------------------------------------
def test_spec_errors_name_the_key_and_the_fix():
    cases = {
        "grids: [1x3]": "'grids[0]'",
        "grid: [3x3]": "key 'grid' is not a field",
        "surfaces: [{name: nope}]": "'surfaces[0].name' is 'nope'",
        "surfaces: [{nam: convex_peak}]": "'surfaces[0].nam'",
        "methods: [gpp]": "'methods[0]' is 'gpp'",
        "seeds: [a]": "'seeds[0]' is 'a'",
        "seeds: [0, 0]": "'seeds' lists a value twice",
        "overrides: {seed: 3}": "use the spec's 'seeds'",
        "overrides: {survey.lines: 3}": "use the spec's 'grids'",
        "vary: {survey.dwell_s: 0.3}": "'vary.survey.dwell_s' is 0.3, not a list",
        "adaptive_budgets: [2]": "'adaptive_budgets[0]' is 2",
    }
    for text, expected in cases.items():
        with pytest.raises(InputError) as e:
            spec_from_yaml(text, where="spec.yaml")
        assert "spec.yaml" in str(e.value) and expected in str(e.value), (text, str(e.value))
    # Scenario keys are checked by the scenario loader when the cases are built (before any run).
    for text, expected in {"overrides: {survey.dwel_s: 1}": "key 'survey.dwel_s'",
                           "overrides: {survey.dwell_s: abc}": "not a number",
                           "surfaces: [{mesh: nothere.obj}]": "'surfaces[0].mesh'"}.items():
        with pytest.raises(InputError) as e:
            expand(spec_from_yaml(text, where="spec.yaml"), ".", where="spec.yaml")
        assert expected in str(e.value), (text, str(e.value))


def test_cases_have_stable_ids_and_methods_share_a_survey():
    groups = expand(spec_from_yaml(SPEC), ".")
    again = expand(spec_from_yaml(SPEC), ".")
    assert [c.id for g in groups for c in g.cases] == [c.id for g in again for c in g.cases]
    assert len(groups) == 3 and all(len(g.cases) == 2 for g in groups)
    ids = [c.id for g in groups for c in g.cases]
    assert len(set(ids)) == 6
    assert all(len({c.sim_id for c in g.cases}) == 1 for g in groups)
    # The row is what the id hashes: another seed or an override is another case; the order of
    # the spec's lists is not part of a case.
    other = expand(spec_from_yaml(SPEC.replace("seeds: [0]", "seeds: [1]")), ".")
    assert not set(ids) & {c.id for g in other for c in g.cases}
    swapped = expand(spec_from_yaml(SPEC.replace("[gp, thesis-m2]", "[thesis-m2, gp]")), ".")
    assert set(ids) == {c.id for g in swapped for c in g.cases}
    g = groups[2]
    assert g.cases[0].row["overrides"]["survey.region"] == [0.16, -0.01, 0.18, 0.01]
    assert g.cases[0].row["overrides"]["survey.dwell_s"] == 0.3


def test_vary_sweeps_scenario_keys_and_sets_them_in_the_scenario():
    from palpate.diagrams.scenario import scenario_from_yaml

    text = SPEC + "vary: {module.tilt_stiffness_Nm_per_rad: [0.02, 0.05], survey.dwell_s: [0.4]}\n"
    groups = expand(spec_from_yaml(text), ".")
    assert len(groups) == 6
    seen = set()
    for g in groups:
        row = g.cases[0].row
        scenario = scenario_from_yaml(g.scenario_yaml)
        k = row["vary"]["module.tilt_stiffness_Nm_per_rad"]
        assert scenario.module.tilt_stiffness_Nm_per_rad == k
        assert scenario.survey.dwell_s == 0.4          # vary wins over the spec's overrides
        assert (scenario.survey.lines, scenario.survey.points, scenario.seed) == (2, 2, 0)
        seen.add((row["surface"], k))
    assert len(seen) == 6


def test_a_user_mesh_travels_with_its_case(tmp_path):
    from palpate.models.surfaces import ycb_dir
    from palpate.app.sweep.cases import group_scenario

    mesh = tmp_path / "can.obj"
    mesh.write_bytes((ycb_dir() / "005_tomato_soup_can.obj").read_bytes())
    # Laid on its side under the region (the plan check refuses a can no probe lands on).
    spec = spec_from_yaml("surfaces: [{mesh: can.obj, overrides: {survey.safe_height_m: 0.09, "
                          "surface.mesh_rpy_deg: [90, 0, -90], surface.centre: [0.127, 0], "
                          "survey.region: [0.1, -0.008, 0.15, 0.008]}}]")
    (g,) = expand(spec, tmp_path)
    assert g.mesh_name == "can.obj" and g.mesh_bytes == mesh.read_bytes()
    assert g.cases[0].row["surface"] == "can" and len(g.cases[0].row["mesh_sha256"]) == 16
    # A worker on another machine gets its own copy of the mesh, not the driver's path.
    mesh.unlink()
    scenario = group_scenario(g, tmp_path / "worker")
    copy = Path(scenario.surface.mesh)
    assert copy.name == "can.obj" and copy.is_relative_to(tmp_path / "worker")
    assert copy.read_bytes() == g.mesh_bytes
    assert scenario.survey.safe_height_m == 0.09


def test_the_mesh_copy_outlives_the_scoring(tmp_path, monkeypatch):
    """The truth metrics of a mesh case read the worker's copy of the mesh after the survey:
    the real scoring (survey_metrics) of contacts carrying the mesh's own normals finds the
    truth surface there (per-probe normal errors of 0); with the copy gone it would score
    against no truth (no per-probe errors). Only the simulation is replaced, by contacts
    placed on the copy's surface."""
    import palpate.diagrams.survey as survey
    from palpate.diagrams.station import station_surface
    from palpate.models.surfaces import ycb_dir
    from palpate.systems.contact import Contact
    from palpate.systems.probe_state import ProbeState
    from palpate.systems.surface_estimator import contacts_to_arrays, estimate_from_arrays

    (tmp_path / "can.obj").write_bytes((ycb_dir() / "005_tomato_soup_can.obj").read_bytes())
    spec = spec_from_yaml("surfaces: [{mesh: can.obj, overrides: {survey.safe_height_m: 0.09, "
                          "surface.mesh_rpy_deg: [90, 0, 0], surface.centre: [0.13, 0], "
                          "survey.region: [0.124, -0.03, 0.136, 0.03]}}]\ngrids: [2x2]")
    (g,) = expand(spec, tmp_path)
    (tmp_path / "can.obj").unlink()           # the worker has only its own copy
    copies, copies_contacts = [], []

    def contacts_on_the_copy(scenario, method, plan=None):
        copies.append(Path(scenario.surface.mesh))
        truth = station_surface(scenario)
        cx, cy = truth.object_centre                # the top of the can lying on its side
        xy = [(x, y) for x in np.linspace(cx - 0.01, cx + 0.01, 5)
              for y in np.linspace(cy - 0.01, cy + 0.01, 5)]
        z = [float(np.ravel(truth.height(x, y))[0]) for x, y in xy]
        on_top = [(x, y, zi) for (x, y), zi in zip(xy, z) if math.isfinite(zi)]
        plan = plan if plan is not None else survey.make_plan(scenario)   # 2x2: one per probe
        assert len(on_top) >= len(plan) == 4
        contacts = tuple(Contact(target.line, target.index, p, np.ravel(truth.normal(*p[:2])),
                                 t=float(i)) for i, (target, p) in enumerate(zip(plan, on_top)))
        copies_contacts.append(contacts)
        estimate = estimate_from_arrays(*contacts_to_arrays(contacts), method=method)
        return survey.SurveyResult(contacts=contacts, misses=(), status=ProbeState(),
                                   estimate=estimate, logs={}, sim_time_s=1.0,
                                   wall_time_s=1.0, plan=plan)

    monkeypatch.setattr(survey, "run_survey", contacts_on_the_copy)
    (rec,) = run_group(g)
    assert rec["status"] == "ok", rec["traceback"]
    (copy,) = copies
    assert copy.name == "can.obj" and not copy.is_relative_to(tmp_path)
    assert not copy.exists()                  # the worker's copy is gone after the group ...
    raw = rec["metrics"]["per_probe"]["raw_normal_error_deg"]   # ... but was there for it
    assert len(raw["per_probe"]) == len(copies_contacts[0]) and raw["max"] < 1e-6, raw


# ---- a small sweep on 2 workers (slow) -----------------------------------------------------------
def _dies_once(group, *, marker: str):
    """A runner whose worker process dies the first time it gets the group labelled "fails",
    and whose survey then raises there (a failure only a worker sees)."""
    if group.cases[0].row["surface"] == "fails":
        if not os.path.exists(marker):
            Path(marker).touch()
            os._exit(1)
        group = dataclasses.replace(group, scenario_yaml="survey: {lines: 'many'}\n")
    return run_group(group)


@pytest.mark.slow
def test_sweep_on_two_workers_matches_cases_run_one_by_one(tmp_path):
    import cloudpickle

    cloudpickle.register_pickle_by_value(sys.modules[__name__])
    spec = spec_from_yaml(SPEC)
    marker = tmp_path / "died"
    lines = []
    s = run_sweep(spec, tmp_path / "cluster", workers=2, progress=lines.append,
                  runner=functools.partial(_dies_once, marker=str(marker)))
    assert marker.exists()                  # a worker died with a case, and it was retried
    # The worker that died is reported lost; its nanny started a new one (a third address).
    assert (s.cases, s.skipped, s.ran, s.failed, s.simulations) == (6, 0, 6, 2, 3)
    assert len(s.workers_lost) == 1 and s.workers == 3, (s.workers_lost, s.workers)
    assert any(f"worker {s.workers_lost[0]} left the cluster (lost)" in x for x in lines)
    rows = read_results(tmp_path / "cluster" / "results.csv")
    assert len(rows) == 6
    by_id = {r["id"]: r for r in rows}
    ok = [r for r in rows if r["status"] == "ok"]
    assert {(r["surface"], r["method"]) for r in ok} == {
        (a, b) for a in ("convex_peak", "tilted_plane") for b in ("gp", "thesis-m2")}
    for r in ok:
        assert r["metrics.final_phase"] == "DONE" and r["metrics.probes.contacts"] == "4"
        assert float(r["case_wall_time_s"]) > 0 and float(r["metrics.sim_time_s"]) > 10
        assert r["metrics.method"] == r["method"]
    # The methods re-estimate one survey: same contacts, different surfaces.
    for surf in ("convex_peak", "tilted_plane"):
        a, b = (next(r for r in ok if r["surface"] == surf and r["method"] == m)
                for m in ("gp", "thesis-m2"))
        assert a["sim_id"] == b["sim_id"]
        assert a["metrics.contacts.normal_error_deg.per_contact"] == \
            b["metrics.contacts.normal_error_deg.per_contact"]
        assert a["metrics.surface.rmse_mm"] != b["metrics.surface.rmse_mm"]
    # The failing case: recorded with its error and traceback; the others went on.
    bad = [r for r in rows if r["status"] == "error"]
    assert {r["surface"] for r in bad} == {"fails"}
    for r in bad:
        assert "survey.lines" in r["error"] and "Traceback" in r["traceback"]
        assert "group_scenario" in r["traceback"]
    png = tmp_path / "cluster" / "summary_errors.png"
    assert s.plots == ["summary_errors.png"] and png.stat().st_size > 10_000

    # The same cases one by one in this process: identical metrics, except the timings.
    groups = expand(spec, ".")
    for g in groups:
        for rec in _dies_once(g, marker=str(marker)):
            kept = json.loads((tmp_path / "cluster" / "cases" / f"{rec['id']}.json").read_text())
            fresh = json.loads(json.dumps(rec))
            if rec["status"] == "ok":
                assert comparable(fresh) == comparable(kept), rec["row"]["surface"]
                assert kept["worker"] != fresh["worker"]      # another process, same numbers
            else:
                assert fresh["error"] == kept["error"]
    assert set(by_id) == {c.id for g in groups for c in g.cases}

    # A rerun skips the finished cases (no survey is simulated) and runs the failed ones again.
    stamps = {p.name: p.stat().st_mtime_ns for p in (tmp_path / "cluster" / "cases").glob("*")}
    s2 = run_sweep(spec, tmp_path / "cluster", workers=0,
                   runner=functools.partial(_dies_once, marker=str(marker)))
    assert (s2.skipped, s2.ran, s2.failed, s2.simulations) == (4, 2, 2, 1)
    for r in ok:
        assert (tmp_path / "cluster" / "cases" / f"{r['id']}.json").stat().st_mtime_ns == \
            stamps[f"{r['id']}.json"]
    rows2 = read_results(tmp_path / "cluster" / "results.csv")
    assert [r["id"] for r in rows2] == [c.id for g in groups for c in g.cases]   # spec order
    assert {r["id"]: r["metrics.surface.rmse_mm"] for r in rows2} == \
        {r["id"]: r["metrics.surface.rmse_mm"] for r in rows}


def test_command_refuses_a_plan_simulate_refuses_and_a_bad_spec(tmp_path, capsys):
    """A case that palpate simulate would refuse (out of reach, a grid above the GP's limit)
    refuses the whole sweep before anything is written or submitted, naming the case."""
    from palpate.cli import main as cli_main

    spec = tmp_path / "spec.yaml"
    out = tmp_path / "out"
    for text, expected in (
            ("surfaces: [{name: flat, overrides: {survey.region: [0.4, 0, 0.42, 0.01]}}]\n"
             "grids: [2x2]\n", "out of the arm's reach"),
            ("surfaces: [convex_peak]\ngrids: [3x3, 100x100]\n",
             "a 100x100 grid is 10000 probes, above the GP estimator's limit of 500"),
            ("surfaces: [convex_peak]\ngrids: []\nadaptive_budgets: [600]\n",
             "an adaptive budget of 600 probes is above the GP estimator's limit")):
        spec.write_text(text)
        assert cli_main(["sweep", str(spec), "--out", str(out), "--workers", "0"]) == 2
        err = capsys.readouterr().err
        assert expected in err and "would be refused by palpate simulate" in err, err
        assert "Traceback" not in err and str(spec) in err
        assert not out.exists()
    # The refusal names the case: its id, surface, grid and seed.
    spec.write_text("surfaces: [convex_peak]\ngrids: [3x3, 100x100]\nseeds: [4]\n")
    with pytest.raises(InputError, match=r"case [0-9a-f]{12} \(surface convex_peak, grid "
                                         r"100x100, seed 4\)"):
        expand(spec_from_yaml(spec.read_text()), ".")
    bad = tmp_path / "bad.yaml"
    bad.write_text("grids: [3x3]\nmethod: [gp]\n")
    assert cli_main(["sweep", str(bad), "--out", str(tmp_path / "none")]) == 2
    err = capsys.readouterr().err
    assert "bad.yaml" in err and "key 'method' is not a field" in err and "Traceback" not in err
    assert not (tmp_path / "none").exists()


def test_adaptive_budgets_are_surveys_of_their_own(tmp_path):
    """An adaptive budget is one more survey plan beside the grids: its case runs the planner to
    the budget inside the simulated survey, and its row names the budget."""
    spec = spec_from_yaml("overrides: {survey.safe_height_m: 0.05, survey.dwell_s: 0.3}\n"
                          "surfaces: [{name: convex_peak}]\ngrids: []\nadaptive_budgets: [5]\n"
                          "seeds: [0]\nmethods: [gp]\n")
    (group,) = expand(spec, ".")
    (case,) = group.cases
    assert case.row["grid"] == "adaptive-5" and case.row["adaptive_budget"] == 5
    (rec,) = run_group(group)
    assert rec["status"] == "ok", rec.get("error")
    m = rec["metrics"]
    assert m["probes"]["contacts"] == 5 and m["adaptive"]["stop"] == "budget"
    with pytest.raises(InputError, match="'grids' is empty"):
        spec_from_yaml("grids: []\n")


# ---- one writer per --out, the workers, the progress and the dashboard ---------------------------
def _error_runner(group):
    """A runner that simulates nothing: every case an error record (the bookkeeping only)."""
    from palpate.app.sweep.worker import error_record

    return [error_record(c, RuntimeError("not simulated"), 0.01, "test") for c in group.cases]


def test_progress_counts_cases_surveys_and_the_time_left(tmp_path):
    from palpate.app.sweep.progress import SweepProgress

    spec = spec_from_yaml(SPEC)
    seen: list[SweepProgress] = []
    s = run_sweep(spec, tmp_path / "o", workers=0, runner=_error_runner, status=seen.append)
    assert (s.ran, s.failed, s.workers, s.workers_lost) == (6, 6, 1, [])
    first, last = seen[0], seen[-1]
    assert (first.done, first.running, first.queued, first.eta_s) == (0, 1, 2, None)
    assert (last.done, last.failed, last.running, last.queued) == (6, 6, 0, 0)
    assert last.eta_s == 0.0 and last.elapsed_s >= first.elapsed_s
    mid = seen[1]                  # one survey of three done: the ETA is twice the time so far
    assert mid.done == 2 and mid.eta_s == pytest.approx(2 * mid.elapsed_s, rel=1e-9)
    assert "6/6 cases done (6 failed); surveys: 0 running, 0 queued" in last.line()


def test_progress_printer_rewrites_one_line_on_a_terminal_and_prints_lines_otherwise():
    import io

    from palpate.app.sweep.progress import ProgressPrinter, SweepProgress

    def p(done, running, queued, t):
        return SweepProgress(to_run=4, done=done, failed=0, running=running, queued=queued,
                             elapsed_s=t, eta_s=None if not done else t, workers=2)

    tty = io.StringIO()
    pr = ProgressPrinter(tty, tty=True)
    pr.status(p(0, 2, 2, 1.0))
    pr.message("[1/4] case one")
    pr.status(p(1, 2, 1, 65.0))
    pr.close()
    text = tty.getvalue()
    # tqdm's bar: the finished case's line written above it (the bar cleared, then redrawn),
    # the last status with the sweep's own elapsed time and ETA, one newline when closed.
    assert text.count("\n") == 2 and "\r[1/4] case one\n" in text
    assert text.index("0/4 cases |") < text.index("[1/4] case one") < text.index("1/4 cases |")
    assert text.endswith("| 0 failed; surveys: 2 running, 1 queued; 2 workers; "
                         "elapsed 1:05, ETA 1:05\n")
    assert "it/s" not in text                  # not tqdm's rate: the sweep's figures
    plain = io.StringIO()
    pr = ProgressPrinter(plain, tty=False, every_s=30.0)
    for args in ((0, 2, 2, 1.0), (0, 2, 2, 2.0), (0, 1, 3, 10.0), (1, 2, 1, 12.0),
                 (1, 1, 2, 50.0)):
        pr.status(p(*args))
    lines = plain.getvalue().splitlines()
    assert "\r" not in plain.getvalue()
    # The first status, each case done, and a change of counts after 30 s: three lines.
    assert [x.split(";")[0] for x in lines] == ["progress: 0/4 cases done (0 failed)",
                                                "progress: 1/4 cases done (0 failed)",
                                                "progress: 1/4 cases done (0 failed)"]


def test_a_second_sweep_on_the_same_out_is_refused(tmp_path, capsys):
    import subprocess
    import time

    from palpate.cli import main as cli_main

    spec = tmp_path / "spec.yaml"
    spec.write_text("overrides: {survey.safe_height_m: 0.05, survey.dwell_s: 0.3}\n"
                    "surfaces: [convex_peak]\ngrids: [2x2]\n")
    out = tmp_path / "out"
    first = subprocess.Popen([sys.executable, "-m", "palpate", "sweep", str(spec), "--out",
                              str(out), "--workers", "0", "--quiet"],
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 120
        while not (out / ".palpate.lock").exists():
            assert first.poll() is None and time.monotonic() < deadline
            time.sleep(0.1)
        assert cli_main(["sweep", str(spec), "--out", str(out), "--workers", "0"]) == 2
        err = capsys.readouterr().err
        assert f"is being written by process {first.pid} (palpate sweep)" in err, err
        assert "choose another --out" in err
    finally:
        first.terminate()
        first.wait(timeout=60)


@pytest.mark.slow
def test_workers_without_palpate_or_of_another_version_are_refused_by_address(tmp_path):
    """A worker on which palpate cannot be imported (a preload hides it), and one that reports
    another version, beside a good one: refused before any case is submitted, each named by
    its address; the good worker is not named and nothing is written."""
    import subprocess

    from distributed import Client, LocalCluster

    hide = tmp_path / "hide_palpate.py"
    hide.write_text("import sys\nsys.modules['palpate'] = None   # import palpate: ImportError\n")
    other = tmp_path / "other_version.py"
    other.write_text("import palpate\npalpate.__version__ = '0.0.1'\n")
    with LocalCluster(n_workers=1, threads_per_worker=1, host="127.0.0.1",
                      dashboard_address="127.0.0.1:0",
                      scheduler_kwargs={"dashboard": False}) as cluster:
        procs = [subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_worker",
                                   cluster.scheduler_address, "--nthreads", "1",
                                   "--no-dashboard", "--host", "127.0.0.1", "--preload",
                                   str(script)],
                                  stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
                 for script in (hide, other)]
        try:
            with Client(cluster.scheduler_address) as c:
                good = set(c.scheduler_info()["workers"])
                c.wait_for_workers(3, timeout=120)
                bad = set(c.scheduler_info()["workers"]) - good
            out = tmp_path / "out"
            with pytest.raises(InputError) as e:
                run_sweep(spec_from_yaml(SPEC), out, scheduler=cluster.scheduler_address)
            msg = str(e.value)
            assert "2 Dask workers cannot run the cases" in msg
            assert all(addr in msg for addr in bad) and not any(addr in msg for addr in good)
            assert "cannot import palpate (ModuleNotFoundError" in msg
            assert "runs palpate 0.0.1, this process 0.1.0" in msg
            assert not out.exists()
        finally:
            for p in procs:
                p.terminate()
                p.wait(timeout=60)


@pytest.mark.slow
def test_no_port_warning_without_a_dashboard_and_a_sentence_without_bokeh(tmp_path):
    import socket
    import warnings

    from palpate.app.sweep.cluster import check_dashboard_available, connect, dashboard_link

    holder = socket.socket()
    try:
        holder.bind(("127.0.0.1", 8787))       # what another cluster's dashboard would hold
        holder.listen(1)
    except OSError:
        pass                                   # taken already: the same condition
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            client, cluster = connect(1, None)
            try:
                assert dashboard_link(client, cluster) == ""
            finally:
                client.close()
                cluster.close()
        assert not [w for w in caught if "already in use" in str(w.message)]
    finally:
        holder.close()
    try:
        import bokeh  # noqa: F401
    except ImportError:
        with pytest.raises(InputError, match=r"--dashboard: the Dask dashboard needs bokeh.*"
                                             r"-m pip install 'bokeh>=3.1'"):
            check_dashboard_available()


def _waiting_error_runner(group, *, marker: str):
    """_error_runner once ``marker`` exists (the test makes it when the late worker was seen)."""
    import time

    deadline = time.monotonic() + 15      # a worker that joins does so within seconds
    while not os.path.exists(marker) and time.monotonic() < deadline:
        time.sleep(0.2)
    return _error_runner(group)


@pytest.mark.slow
def test_a_worker_without_palpate_that_joins_mid_sweep_is_retired_and_reported(tmp_path):
    """Workers that join after the start are checked when they join: one that cannot import
    palpate is retired from the cluster and named at the end; the cases still all finish."""
    import subprocess

    import cloudpickle
    from distributed import LocalCluster

    cloudpickle.register_pickle_by_value(sys.modules[__name__])
    hide = tmp_path / "hide_palpate.py"
    hide.write_text("import sys\nsys.modules['palpate'] = None\n")
    procs = []
    lines = []
    with LocalCluster(n_workers=1, threads_per_worker=1, host="127.0.0.1",
                      dashboard_address="127.0.0.1:0",
                      scheduler_kwargs={"dashboard": False}) as cluster:
        def say(line):
            lines.append(line)
            if "cases (" in line and not procs:      # after the start's worker check
                procs.append(subprocess.Popen(
                    [sys.executable, "-m", "distributed.cli.dask_worker",
                     cluster.scheduler_address, "--nthreads", "1", "--no-dashboard", "--host",
                     "127.0.0.1", "--preload", str(hide)],
                    stdout=subprocess.DEVNULL, stderr=open(tmp_path / "worker.log", "wb")))
        marker = tmp_path / "seen"

        def status(p):
            if p.workers >= 2:                     # the late worker was seen (and checked)
                marker.touch()
        try:
            s = run_sweep(spec_from_yaml(SPEC), tmp_path / "out",
                          scheduler=cluster.scheduler_address, progress=say, status=status,
                          runner=functools.partial(_waiting_error_runner, marker=str(marker)),
                          poll_s=0.5)
        finally:
            for p in procs:
                p.terminate()
                p.wait(timeout=60)
    if not marker.exists():       # seen twice on the loaded machine: the worker never joined
        log = (tmp_path / "worker.log").read_text(errors="replace")[-600:]
        pytest.skip(f"the late dask worker did not join while the cases waited: {log}")
    assert s.ran == 6 and len(s.workers_refused) == 1, (s.workers_refused, lines)
    (bad,) = s.workers_refused
    assert any(f"worker {bad} joined but cannot import palpate" in x and "retired" in x
               for x in lines), lines
    assert s.workers == 2 and bad not in s.workers_lost
    assert s.dashboard == ""            # this scheduler serves no bokeh dashboard


def test_dashboard_options_are_refused_with_the_fix_when_they_cannot_run(tmp_path, capsys):
    from palpate.cli import main as cli_main

    spec = tmp_path / "spec.yaml"
    spec.write_text("surfaces: [convex_peak]\ngrids: [2x2]\n")
    out = tmp_path / "out"
    assert cli_main(["sweep", str(spec), "--out", str(out), "--workers", "0",
                     "--dashboard"]) == 2
    assert "served by the sweep's own local cluster only" in capsys.readouterr().err
    try:
        import bokeh  # noqa: F401
    except ImportError:
        assert cli_main(["sweep", str(spec), "--out", str(out), "--dashboard-address",
                         "127.0.0.1:0"]) == 2
        err = capsys.readouterr().err
        # The hint names this environment's own pip: it works from a checkout and a wheel.
        assert f"{sys.executable} -m pip install 'bokeh>=3.1'" in err
    assert not out.exists()


@settings(max_examples=25, deadline=None)
@given(lines=st.integers(-1, 40), points=st.integers(-1, 40))
def test_any_grid_is_a_survey_simulate_accepts_or_a_sentence_naming_the_case(lines, points):
    """Whatever the grid: the spec is refused by its key, a case is refused as palpate simulate
    would refuse it (named), or every survey is within the GP's limit."""
    from palpate.app.estimate import MAX_GP_CONTACTS

    text = ("overrides: {survey.safe_height_m: 0.05}\nsurfaces: [convex_peak]\n"
            f"grids: [{lines}x{points}]\n")
    try:
        groups = expand(spec_from_yaml(text), ".")
    except InputError as e:
        msg = str(e)
        assert "grids[0]" in msg or ("would be refused by palpate simulate" in msg
                                     and f"grid {lines}x{points}" in msg), msg
        assert lines * points > MAX_GP_CONTACTS or min(lines, points) < 2 or "reach" in msg
        return
    (g,) = groups
    assert 2 <= lines and 2 <= points and lines * points <= MAX_GP_CONTACTS
    assert g.cases[0].row["grid"] == f"{lines}x{points}"


# ---- a stop signal mid-sweep: what finished, what is kept, the command that resumes -----------
def _ok_then_stop_runner(stop):
    """A runner whose first survey finishes (fabricated ok records: the bookkeeping only) and
    whose second is stopped by ``stop`` (a signal arriving mid-survey)."""
    calls = []

    def runner(group):
        from palpate.app.sweep.worker import error_record

        calls.append(group.sim_id)
        if len(calls) > 1:
            raise stop
        out = []
        for k, c in enumerate(group.cases):
            r = error_record(c, RuntimeError("-"), 0.01, "test")
            r.update(status="ok", error="", metrics={
                "surface": {"rmse_mm": 0.3 + 0.1 * k},
                "contacts": {"normal_error_deg": {"median": 1.0 + k}}})
            out.append(r)
        return out

    return runner


@pytest.mark.parametrize("signum", [None, 15])
def test_a_stop_signal_keeps_what_finished_writes_the_summary_and_names_the_resume(
        tmp_path, capsys, signum):
    from palpate.errors import StopSignal

    spec = spec_from_yaml(SPEC)
    out = tmp_path / "o"
    stop = KeyboardInterrupt() if signum is None else StopSignal(signum)
    with pytest.raises(KeyboardInterrupt) as raised:
        run_sweep(spec, out, workers=0, runner=_ok_then_stop_runner(stop), where="spec.yaml",
                  resume="palpate sweep spec.yaml --out o --workers 0")
    sentence = (capsys.readouterr().err if signum is None else raised.value.done)
    assert ("2 of 6 cases to run finished; 2 of 6 cases are kept in " in sentence
            and f"{out}/cases/ (results.csv, summary_errors.png written for them)" in sentence)
    assert sentence.rstrip().endswith(
        "the same command resumes (finished cases are skipped): palpate sweep spec.yaml "
        "--out o --workers 0")
    if signum is None:
        assert sentence.startswith("palpate sweep: interrupted (SIGINT); ")
    assert len(read_results(out / "results.csv")) == 2
    assert (out / "summary_errors.png").stat().st_size > 1000
    # The same command resumes: the two finished cases are skipped, the other four run.
    s = run_sweep(spec, out, workers=0, runner=_error_runner)
    assert (s.skipped, s.ran) == (2, 4)
