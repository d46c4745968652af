"""Sweeps: many simulated surveys (surfaces x grids x seeds x methods x scenario overrides),
run in parallel on Dask, one result row per case.

The library under ``palpate sweep`` and the sweep-shaped benchmarks:

- :class:`SweepSpec` (YAML via ``yaml_load_typed``, :func:`load_spec`): which surfaces (named truth
  surfaces, the YCB presets, user meshes), grids, seeds, estimators and scenario overrides;
- :func:`expand` turns a spec into :class:`Case` rows with stable ids (a hash of the row). Cases
  that differ only in the method share one simulation (a :class:`Group`): the survey is
  simulated once and its contacts re-estimated with each method, the cheap axis;
- :func:`run_group` runs one group in a worker (preflight, one survey, the report's metrics per
  method; an exception becomes an error record, the sweep goes on);
- :func:`check_plans` checks every group's survey as ``palpate simulate`` checks its own (size,
  travel height, reach), :func:`check_workers` that every worker imports palpate of this
  version; both refuse before anything is submitted;
- :func:`run_sweep` submits the groups to a ``dask.distributed`` cluster (a ``LocalCluster`` of
  N single-threaded worker processes, or an existing scheduler's address) while holding
  ``--out``'s lock, keeps every finished case as ``cases/<id>.json`` as it finishes (a rerun
  skips them), appends its row to ``results.csv``, reports progress (:class:`SweepProgress`,
  printed by :class:`ProgressPrinter`) and the workers lost, and draws the summary plots.

A case's metrics depend only on its row (the scenario is rebuilt from it in the worker and every
random source takes the case's seed), not on the worker or the order; the wall times differ.
Frames and units of the metrics: those of ``report/metrics.json`` (palpate.app.survey).
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import hashlib
import io
import itertools
import json
import os
import socket
import tempfile
import time
import traceback
import typing
from pathlib import Path
from typing import Callable

from palpate.errors import InputError, input_error
from palpate.fileio import atomic_write_bytes, atomic_write_text, read_user_text

RESULTS_CSV = "results.csv"
CASES_DIR = "cases"

#: Record fields that measure time or place, not the survey: excluded from determinism checks.
TIMING_KEYS = ("wall_time_s", "real_time_factor", "case_wall_time_s", "simulation_wall_time_s",
               "case_cpu_time_s", "cpu_time_s", "real_time_factor_cpu", "worker", "finished_at")


# ---- the spec ------------------------------------------------------------------------------------
@dataclasses.dataclass
class SurfaceSpec:
    """One surface of a sweep: a named truth surface or a user mesh (frame W, metres)."""

    # Name of a truth surface of palpate.models.surfaces.SURFACES (e.g. convex_peak, waves), the
    # YCB presets included (ycb_cracker_box, ycb_soup_can, ycb_mustard_bottle); empty with `mesh`.
    name: str = ""
    # Path of a user surface mesh (Wavefront OBJ), relative to the spec's folder; its placement
    # (surface.mesh_scale, surface.mesh_xyz, surface.mesh_rpy_deg, ...) goes in `overrides`.
    mesh: str = ""
    # Name of the surface in the results and plots (default: `name`, or the mesh file's stem).
    label: str = ""
    # Scenario overrides for this surface only, as dotted keys of palpate/diagrams/scenario.py,
    # e.g. {survey.safe_height_m: 0.09, surface.mesh_scale: 0.001}.
    overrides: dict[str, str] = dataclasses.field(default_factory=dict)


def _default_surfaces() -> list[SurfaceSpec]:
    return [SurfaceSpec(name="convex_peak")]


@dataclasses.dataclass
class SweepSpec:
    """A sweep: every combination of surface x grid x seed x method x `vary` value is a case."""

    # Base scenario YAML (relative to the spec's folder); empty: the built-in defaults.
    scenario: str = ""
    # Surfaces probed.
    surfaces: list[SurfaceSpec] = dataclasses.field(default_factory=_default_surfaces)
    # Survey grids "LxP" (lines x points per line, at least 2x2) over the scenario's region.
    grids: list[str] = dataclasses.field(default_factory=lambda: ["3x3"])
    # Probe budgets of adaptive surveys (survey.adaptive, docs/adaptive.md): each budget is one
    # more survey plan beside the grids (seed grid and acquisition from the scenario).
    adaptive_budgets: list[int] = dataclasses.field(default_factory=list)
    # Seeds of every random source (sensor noise, biases), one simulated survey each.
    seeds: list[int] = dataclasses.field(default_factory=lambda: [0])
    # Surface estimators (palpate estimate --method), applied to the same survey's contacts.
    methods: list[str] = dataclasses.field(default_factory=lambda: ["gp"])
    # Scenario overrides for every case (dotted keys), e.g. {plant.time_step: 0.004}.
    overrides: dict[str, str] = dataclasses.field(default_factory=dict)
    # Swept scenario keys: each dotted key takes each listed value (all combinations), e.g.
    # {module.tilt_stiffness_Nm_per_rad: [0.02, 0.05]}.
    vary: dict[str, list[str]] = dataclasses.field(default_factory=dict)
    # Dask `retries` of a case's task that failed outside the case's own error handling (a
    # case whose worker process died is rescheduled by Dask's scheduler in any case, up to its
    # `distributed.scheduler.allowed-failures`, 3 by default).
    retries: int = 2


def _resolve_types(schema) -> None:
    if dataclasses.is_dataclass(schema):
        hints = typing.get_type_hints(schema)
        for f in dataclasses.fields(schema):
            f.type = hints[f.name]
            _resolve_types(f.type)
    for arg in typing.get_args(schema):
        _resolve_types(arg)


_resolve_types(SweepSpec)

_FIELDS = {f.name for f in dataclasses.fields(SweepSpec)}
_SURFACE_FIELDS = {f.name for f in dataclasses.fields(SurfaceSpec)}
_RESERVED_OVERRIDES = {"seed": "seeds", "survey.lines": "grids", "survey.points": "grids",
                       "survey.adaptive.enabled": "adaptive_budgets",
                       "survey.adaptive.budget": "adaptive_budgets",
                       "surface.name": "surfaces", "surface.mesh": "surfaces"}


def _json_values(mapping, key: str, where: str, *, lists: bool = False) -> dict[str, str]:
    """Override values (any YAML value) as JSON text, so the typed loader sees strings."""
    if mapping is None:
        return {}
    if not isinstance(mapping, dict):
        raise input_error(f"'{key}' is {mapping!r}, not a mapping", where=where,
                          fix=f"write '{key}' as 'dotted.key: value' lines, e.g. "
                              "survey.dwell_s: 0.3")
    out = {}
    for k, v in mapping.items():
        if lists:
            if not isinstance(v, list) or not v:
                raise input_error(f"'{key}.{k}' is {v!r}, not a list of values", where=where,
                                  fix=f"list the values '{k}' takes, e.g. [0.02, 0.05]")
            out[str(k)] = [json.dumps(x) for x in v]
        else:
            out[str(k)] = json.dumps(v)
    return out


def spec_from_yaml(text: str, *, where: str = "sweep spec") -> SweepSpec:
    """Parse and check a sweep spec (YAML text); errors name the key and the fix."""
    from pydrake.common.yaml import yaml_load, yaml_load_typed

    try:
        raw = yaml_load(data=text) if text.strip() else {}
    except Exception as exc:  # the parser's own error types vary
        msg = " ".join(str(exc).split())
        raise input_error(f"is not valid YAML ({msg})", where=where,
                          fix="fix the YAML syntax (indentation, 'key: value')") from None
    raw = raw or {}
    if not isinstance(raw, dict):
        raise input_error("is not a mapping", where=where,
                          fix="write the spec as 'key: value' lines (see docs/sweep.md)")
    for k in raw:
        if k not in _FIELDS:
            raise input_error(f"key '{k}' is not a field of a sweep spec", where=where,
                              fix=f"use one of: {', '.join(sorted(_FIELDS))} (docs/sweep.md)")
    raw["overrides"] = _json_values(raw.get("overrides"), "overrides", where)
    raw["vary"] = _json_values(raw.get("vary"), "vary", where, lists=True)
    surfaces = raw.get("surfaces")
    if surfaces is not None:
        if not isinstance(surfaces, list):
            raise input_error(f"'surfaces' is {surfaces!r}, not a list", where=where,
                              fix="list the surfaces, e.g. [{name: convex_peak}, {name: waves}]")
        for i, s in enumerate(surfaces):
            if isinstance(s, str):
                surfaces[i] = s = {"name": s}
            if not isinstance(s, dict):
                raise input_error(f"'surfaces[{i}]' is {s!r}", where=where,
                                  fix="give a surface as a name or {name: ...} / {mesh: ...}")
            for k in s:
                if k not in _SURFACE_FIELDS:
                    raise input_error(f"key 'surfaces[{i}].{k}' is not a field of a surface",
                                      where=where,
                                      fix=f"use one of: {', '.join(sorted(_SURFACE_FIELDS))}")
            s["overrides"] = _json_values(s.get("overrides"), f"surfaces[{i}].overrides", where)
    for k in ("grids", "seeds", "methods", "adaptive_budgets"):
        if k in raw and not isinstance(raw[k], list):
            raw[k] = [raw[k]]
    for k in ("seeds", "adaptive_budgets"):
        for i, v in enumerate(raw.get(k, [])):
            if not isinstance(v, int) or isinstance(v, bool):
                raise input_error(f"'{k}[{i}]' is {v!r}, not a whole number", where=where,
                                  fix=f"list '{k}' as whole numbers, e.g. [0, 1, 2]")
    if "retries" in raw and (not isinstance(raw["retries"], int)
                             or isinstance(raw["retries"], bool)):
        raise input_error(f"'retries' is {raw['retries']!r}, not a whole number", where=where,
                          fix="give retries as a whole number, e.g. 2")
    if "grids" in raw:
        raw["grids"] = [g if isinstance(g, str) else str(g) for g in raw["grids"]]
    try:
        spec = yaml_load_typed(schema=SweepSpec, data=json.dumps(raw), defaults=SweepSpec())
    except (RuntimeError, ValueError) as exc:
        msg = " ".join(str(exc).split())
        raise input_error(f"could not be read as a sweep spec ({msg})", where=where,
                          fix="check the named key's type against docs/sweep.md") from None
    return validate_spec(spec, where=where)


def validate_spec(spec: SweepSpec, *, where: str = "sweep spec") -> SweepSpec:
    """Check the axes (names, grids, seeds, methods); raise InputError naming the key."""
    from palpate.models.surfaces import SURFACES
    from palpate.systems.surface_estimator import METHODS
    from palpate.systems.survey_plan import parse_grid

    if not spec.surfaces:
        raise input_error("'surfaces' is empty", where=where, fix="list at least one surface")
    for i, s in enumerate(spec.surfaces):
        if bool(s.name) == bool(s.mesh):
            raise input_error(f"'surfaces[{i}]' gives {'both' if s.name else 'neither'} name "
                              "and mesh", where=where,
                              fix="give a surface either a name or a mesh file")
        if s.name and s.name not in SURFACES:
            raise input_error(f"'surfaces[{i}].name' is {s.name!r}", where=where,
                              fix="use one of: " + ", ".join(sorted(SURFACES)))
        for k in s.overrides:
            _check_override_key(k, f"surfaces[{i}].overrides", where)
    labels = [surface_label(s) for s in spec.surfaces]
    dup = sorted({x for x in labels if labels.count(x) > 1})
    if dup:
        raise input_error(f"surface label {dup[0]!r} is used twice", where=where,
                          fix="give the surfaces distinct 'label's")
    for i, b in enumerate(spec.adaptive_budgets):
        if not 4 <= b <= 10000:
            raise input_error(f"'adaptive_budgets[{i}]' is {b}", where=where,
                              fix="give budgets of 4 to 10000 probes (the 2x2 seed grid is 4)")
    if not spec.grids and not spec.adaptive_budgets:
        raise input_error("'grids' is empty", where=where, fix="list grids, e.g. [3x3, 5x5]")
    for i, g in enumerate(spec.grids):
        try:
            lines, points = parse_grid(g)
        except Exception:
            raise input_error(f"'grids[{i}]' is {g!r}", where=where,
                              fix="write a grid as LINESxPOINTS, e.g. 3x3") from None
        if lines < 2 or points < 2:
            raise input_error(f"'grids[{i}]' is {g!r}, smaller than 2x2", where=where,
                              fix="a surface needs at least 2 lines of 2 points")
    if not spec.seeds or any(s < 0 for s in spec.seeds):
        raise input_error(f"'seeds' is {spec.seeds}", where=where,
                          fix="list seeds >= 0, e.g. [0, 1, 2]")
    if not spec.methods:
        raise input_error("'methods' is empty", where=where, fix="list estimators, e.g. [gp]")
    for i, m in enumerate(spec.methods):
        if m not in METHODS:
            raise input_error(f"'methods[{i}]' is {m!r}", where=where,
                              fix="use one of: " + ", ".join(METHODS))
    for name, axis in (("grids", spec.grids), ("seeds", spec.seeds), ("methods", spec.methods)):
        if len(set(axis)) != len(axis):
            raise input_error(f"'{name}' lists a value twice ({axis})", where=where,
                              fix="list each value once")
    for k in spec.overrides:
        _check_override_key(k, "overrides", where)
    for k in spec.vary:
        _check_override_key(k, "vary", where)
    if spec.retries < 0:
        raise input_error(f"'retries' is {spec.retries}", where=where, fix="use 0 or more")
    return spec


def _check_override_key(key: str, field: str, where: str) -> None:
    if key in _RESERVED_OVERRIDES:
        raise input_error(f"'{field}.{key}' is set by the sweep's axes", where=where,
                          fix=f"use the spec's '{_RESERVED_OVERRIDES[key]}' instead")
    if not key or any(not part for part in key.split(".")):
        raise input_error(f"'{field}' key {key!r} is not a dotted scenario key", where=where,
                          fix="write keys like survey.dwell_s (palpate/diagrams/scenario.py)")


def load_spec(path: str | os.PathLike) -> tuple[SweepSpec, Path]:
    """Load a spec file; returns the spec and the folder its relative paths are taken from."""
    p = Path(path)
    text = read_user_text(p, fix="give the path of a sweep spec YAML file (docs/sweep.md)")
    return spec_from_yaml(text, where=str(p)), p.resolve().parent


def surface_label(s: SurfaceSpec) -> str:
    return s.label or s.name or Path(s.mesh).stem


# ---- cases ---------------------------------------------------------------------------------------
def _digest(obj) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, separators=(",", ":")).encode()
                          ).hexdigest()[:12]


def _file_sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()[:16]


@dataclasses.dataclass(frozen=True)
class Case:
    """One row of a sweep: a surface, grid, seed, method and overrides. ``id`` hashes the row."""

    id: str
    sim_id: str                # shared by the cases that differ only in the method
    row: dict                  # JSON-safe: what the case's result depends on


@dataclasses.dataclass(frozen=True)
class Group:
    """The cases of one simulated survey (one per method) and what a worker needs to run it:
    the whole scenario as YAML and the bytes of a user mesh (workers need not share files)."""

    sim_id: str
    cases: tuple
    scenario_yaml: str
    mesh_name: str = ""
    mesh_bytes: bytes = b""


def _nested(key: str, value) -> dict:
    out = value
    for part in reversed(key.split(".")):
        out = {part: out}
    return out


def apply_overrides(scenario, overrides: dict, *, where: str):
    """Layer dotted-key overrides (values already parsed) onto a scenario, checked by the
    scenario loader (an unknown key or a wrong type names the dotted key)."""
    from palpate.diagrams.scenario import scenario_from_yaml

    for key in sorted(overrides):
        scenario = scenario_from_yaml(json.dumps(_nested(key, overrides[key])),
                                      where=f"{where} '{key}'", defaults=scenario)
    return scenario


def expand(spec: SweepSpec, base_dir: str | os.PathLike = ".", *,
           where: str = "sweep spec", preflight: bool = True) -> list[Group]:
    """Every case of the spec, grouped by simulation, in spec order (surface, grid, seed, vary,
    method). Builds and checks each group's scenario here, before anything runs, and with
    ``preflight`` each survey as ``palpate simulate`` would (:func:`check_plans`)."""
    from palpate.diagrams.scenario import load_scenario, scenario_to_yaml
    from palpate.systems.survey_plan import parse_grid

    base_dir = Path(base_dir)
    scen_path = None
    scen_sha = ""
    if spec.scenario:
        scen_path = Path(spec.scenario).expanduser()
        if not scen_path.is_absolute():
            scen_path = base_dir / scen_path
        if not scen_path.is_file():
            raise input_error(f"'scenario' {spec.scenario!r} is not a file", where=where,
                              fix="give a scenario YAML path relative to the spec's folder")
        scen_sha = _file_sha(scen_path)
    base = load_scenario(scen_path)
    vary_keys = sorted(spec.vary)
    vary_values = [[json.loads(v) for v in spec.vary[k]] for k in vary_keys]
    groups = []
    scenarios = []
    for i, s in enumerate(spec.surfaces):
        mesh_path = None
        mesh_sha = ""
        if s.mesh:
            mesh_path = Path(s.mesh).expanduser()
            if not mesh_path.is_absolute():
                mesh_path = base_dir / mesh_path
            if not mesh_path.is_file() or mesh_path.suffix.lower() != ".obj":
                raise input_error(f"'surfaces[{i}].mesh' {s.mesh!r} is not an OBJ file",
                                  where=where,
                                  fix="give a Wavefront OBJ path relative to the spec's folder")
            mesh_sha = _file_sha(mesh_path)
        fixed = {k: json.loads(v) for k, v in spec.overrides.items()}
        fixed.update({k: json.loads(v) for k, v in s.overrides.items()})
        plans = ([(grid, *parse_grid(grid), 0) for grid in spec.grids]
                 + [(f"adaptive-{b}", 0, 0, int(b)) for b in spec.adaptive_budgets])
        for grid, lines, points, budget in plans:
            for seed in spec.seeds:
                for combo in itertools.product(*vary_values):
                    overrides = dict(fixed)
                    overrides.update(zip(vary_keys, combo))
                    sim_row = {"surface": surface_label(s), "surface_name": s.name,
                               "mesh": s.mesh, "mesh_sha256": mesh_sha,
                               "scenario": spec.scenario, "scenario_sha256": scen_sha,
                               "grid": grid, "lines": lines, "points": points,
                               **({"adaptive_budget": budget} if budget else {}),
                               "seed": int(seed), "overrides": overrides,
                               "vary": dict(zip(vary_keys, combo))}
                    scenario = _case_scenario(base, s, mesh_path, lines, points, seed,
                                              overrides, where=f"{where} surfaces[{i}]",
                                              budget=budget)
                    sim_id = _digest(sim_row)
                    cases = tuple(Case(_digest({**sim_row, "method": m}), sim_id,
                                       {**sim_row, "method": m}) for m in spec.methods)
                    scenarios.append(scenario)
                    groups.append(Group(sim_id, cases, scenario_to_yaml(scenario),
                                        mesh_path.name if mesh_path else "",
                                        mesh_path.read_bytes() if mesh_path else b""))
    ids = [g.sim_id for g in groups]
    if len(set(ids)) != len(ids):
        raise input_error("two cases have the same row", where=where,
                          fix="list each surface, grid, seed and varied value once")
    if preflight:
        check_plans(groups, spec.methods, where=where, scenarios=scenarios)
    return groups


def check_plans(groups: list[Group], methods, *, where: str = "sweep spec",
                scenarios: list | None = None) -> None:
    """Check every group's survey as ``palpate simulate`` checks its own before it runs (the
    survey's size against the GP's limit, the travel height over the surface, every target in
    reach; frame W, metres): raise InputError naming the first case that simulate would refuse,
    before anything is submitted. Groups that differ only in the seed share one check (the plan
    and the surface do not depend on it). ``scenarios``: the groups' scenarios when at hand
    (else rebuilt from each group's YAML)."""
    from palpate.diagrams.survey import make_plan
    from palpate.app.estimate import MAX_GP_CONTACTS
    from palpate.app.preflight import check_clearance, check_reach, check_survey_size
    from palpate.systems.surface_estimator import DEFAULT_METHOD, parse_method

    checked: set[str] = set()
    with tempfile.TemporaryDirectory(prefix="palpate-sweep-check-") as tmp:
        for k, g in enumerate(groups):
            row = g.cases[0].row
            key = _digest({k: v for k, v in row.items() if k not in ("seed", "method")})
            if key in checked:
                continue
            checked.add(key)
            name = (f"case {g.cases[0].id} (surface {row['surface']}, grid {row['grid']}, "
                    f"seed {row['seed']})")
            try:
                # expand's own scenario (its mesh at the user's path), else the group's YAML.
                scenario = scenarios[k] if scenarios else _group_scenario(g, Path(tmp))
                budget = row.get("adaptive_budget", 0)
                # The survey itself runs the default estimator (run_group), then each method.
                for m in dict.fromkeys([DEFAULT_METHOD, *methods]):
                    if budget and parse_method(m)[0] == "gp" and budget > MAX_GP_CONTACTS:
                        raise input_error(f"an adaptive budget of {budget} probes is above the "
                                          f"GP estimator's limit of {MAX_GP_CONTACTS} contacts",
                                          where="adaptive_budgets",
                                          fix=f"give budgets of at most {MAX_GP_CONTACTS}")
                    if not budget:
                        check_survey_size(scenario, m, where="grids")
                plan = make_plan(scenario)
                check_clearance(scenario, where="overrides")
                check_reach(scenario, plan, where="overrides / the scenario's survey.region")
            except InputError as exc:
                raise InputError(f"{where}: {name} would be refused by palpate simulate: {exc}"
                                 ) from None


def _case_scenario(base, s: SurfaceSpec, mesh_path, lines, points, seed, overrides, *, where,
                   budget: int = 0):
    import copy

    scenario = copy.deepcopy(base)
    if s.name:
        scenario.surface.name = s.name
        scenario.surface.mesh = ""
    else:
        scenario.surface.mesh = str(mesh_path)
    if budget:
        scenario.survey.adaptive.enabled, scenario.survey.adaptive.budget = True, int(budget)
    else:
        scenario.survey.lines, scenario.survey.points = int(lines), int(points)
    scenario.seed = int(seed)
    return apply_overrides(scenario, overrides, where=where)


# ---- one group, in a worker ----------------------------------------------------------------------
def _flatten(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(_flatten(v, key + "."))
        elif isinstance(v, (list, tuple)):
            out[key] = json.dumps(v)
        else:
            out[key] = v
    return out


def _group_scenario(group: Group, tmp: Path):
    from palpate.diagrams.scenario import scenario_from_yaml

    scenario = scenario_from_yaml(group.scenario_yaml, where=f"case {group.sim_id}")
    if group.mesh_bytes:          # the worker's own copy of the mesh (no shared file system)
        d = tmp / hashlib.sha256(group.mesh_bytes).hexdigest()[:16]
        d.mkdir(parents=True, exist_ok=True)
        path = d / group.mesh_name
        if not path.exists():
            atomic_write_bytes(path, group.mesh_bytes)
        scenario.surface.mesh = str(path)
    return scenario


def _estimate(result, method: str):
    """The estimate of ``method`` from a survey's contacts, as the survey's SurfaceEstimator
    would give it (None below the method's minimum or when no patch forms)."""
    from palpate.systems.bezier import BezierSurface
    from palpate.systems.surface_estimator import estimate_surface, minimum_contacts

    if len(result.contacts) < minimum_contacts(method):
        return None
    est = estimate_surface(result.contacts, method=method)
    return None if isinstance(est, BezierSurface) and len(est) == 0 else est


def run_group(group: Group) -> list[dict]:
    """Run one simulated survey and score it with every method of the group; one record per
    case. Any exception becomes an error record (message and traceback) for the cases it hit."""

    from threadpoolctl import threadpool_limits

    # One BLAS thread, as in a Dask worker (which sets OMP/OPENBLAS/MKL_NUM_THREADS=1): a
    # multithreaded BLAS sums in another order and the GP fit differs in the last bits.
    with threadpool_limits(limits=1):
        return _run_group(group)


def _run_group(group: Group) -> list[dict]:
    # The worker's copy of a user mesh lives as long as the group: the survey and the truth of
    # the metrics both read it.
    with tempfile.TemporaryDirectory(prefix="palpate-sweep-") as tmp:
        return _run_group_in(group, Path(tmp))


def _run_group_in(group: Group, tmp: Path) -> list[dict]:
    from palpate.diagrams.survey import make_plan, run_survey
    from palpate.app.preflight import check_clearance, check_reach
    from palpate.app.survey import survey_metrics
    from palpate.systems.surface_estimator import DEFAULT_METHOD

    worker = f"{socket.gethostname()}:{os.getpid()}"
    t0 = time.perf_counter()
    c0 = time.process_time()
    try:
        scenario = _group_scenario(group, tmp)
        where = f"case {group.sim_id}"
        plan = make_plan(scenario)
        check_clearance(scenario, where=where)
        check_reach(scenario, plan, where=where)
        # The survey never reads its estimate (controller -> estimator only), so one run
        # serves every method; the default method's estimate is the survey's own.
        result = run_survey(scenario, method=DEFAULT_METHOD)
    except Exception as exc:
        wall = time.perf_counter() - t0
        return [_error_record(c, exc, wall, worker) for c in group.cases]
    sim_wall = time.perf_counter() - t0
    sim_cpu = time.process_time() - c0
    records = []
    for c in group.cases:
        t1 = time.perf_counter()
        c1 = time.process_time()
        method = c.row["method"]
        try:
            res = result if method == DEFAULT_METHOD else dataclasses.replace(
                result, estimate=_estimate(result, method))
            metrics, _ = survey_metrics(res, scenario, method=method)
        except Exception as exc:
            records.append(_error_record(c, exc, sim_wall + time.perf_counter() - t1, worker))
            continue
        records.append({"id": c.id, "sim_id": c.sim_id, "row": c.row, "status": "ok",
                        "metrics": metrics,
                        "simulation_wall_time_s": sim_wall,
                        "case_wall_time_s": sim_wall + time.perf_counter() - t1,
                        "case_cpu_time_s": sim_cpu + time.process_time() - c1,
                        "worker": worker, "finished_at": time.strftime("%Y-%m-%dT%H:%M:%S"),
                        "error": "", "traceback": ""})
    return records


def _error_record(case: Case, exc: BaseException, wall: float, worker: str) -> dict:
    return {"id": case.id, "sim_id": case.sim_id, "row": case.row, "status": "error",
            "metrics": {}, "simulation_wall_time_s": wall, "case_wall_time_s": wall,
            "worker": worker, "finished_at": time.strftime("%Y-%m-%dT%H:%M:%S"),
            "error": f"{type(exc).__name__}: {exc}",
            "traceback": "".join(traceback.format_exception(type(exc), exc, exc.__traceback__))}


# ---- the table -----------------------------------------------------------------------------------
_ROW_COLUMNS = ("id", "sim_id", "status", "surface", "surface_name", "mesh", "grid", "lines",
                "points", "seed", "method", "overrides")
_TAIL_COLUMNS = ("simulation_wall_time_s", "case_wall_time_s", "case_cpu_time_s", "worker",
                 "finished_at", "error", "traceback")


def table_row(record: dict) -> dict:
    """The flat CSV row of a case record: the case row, every metric (dotted names; lists as
    JSON), the wall times and the error."""
    row = {"id": record["id"], "sim_id": record["sim_id"], "status": record["status"]}
    r = record["row"]
    for k in _ROW_COLUMNS[3:]:
        v = r.get(k, "")
        row[k] = json.dumps(v, sort_keys=True) if isinstance(v, (dict, list)) else v
    for k, v in sorted(r.get("vary", {}).items()):
        row[f"vary.{k}"] = json.dumps(v)
    row.update({f"metrics.{k}": v for k, v in _flatten(record.get("metrics", {})).items()})
    for k in _TAIL_COLUMNS:
        row[k] = record.get(k, "")
    return row


def _columns(rows: list[dict]) -> list[str]:
    cols: list[str] = []
    seen = set()
    for r in rows:
        for k in r:
            if k not in seen:
                seen.add(k)
                cols.append(k)
    head = [c for c in cols if c not in _TAIL_COLUMNS]
    return head + [c for c in _TAIL_COLUMNS if c in seen]


def _csv_text(columns: list[str], rows: list[dict], header: bool = True) -> str:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=columns, restval="", extrasaction="raise",
                       lineterminator="\n")
    if header:
        w.writeheader()
    for r in rows:
        w.writerow(r)
    return buf.getvalue()


class ResultsTable:
    """``results.csv``: rewritten (atomically) from the kept records, then one row appended per
    finished case (the header is rewritten when a case brings new columns)."""

    def __init__(self, path: Path, records: list[dict]):
        self.path = path
        self.rows = [table_row(r) for r in records]
        self.columns = _columns(self.rows)
        self.rewrite()

    def rewrite(self) -> None:
        atomic_write_text(self.path, _csv_text(self.columns, self.rows))

    def add(self, record: dict) -> None:
        row = table_row(record)
        self.rows.append(row)
        if set(row) <= set(self.columns):
            with open(self.path, "a", encoding="utf-8") as f:
                f.write(_csv_text(self.columns, [row], header=False))
                f.flush()
                os.fsync(f.fileno())
        else:
            self.columns = _columns(self.rows)
            self.rewrite()

    def finish(self, order: list[str]) -> None:
        """Rewrite in spec order (the cases of this spec first, then older ones)."""
        rank = {cid: i for i, cid in enumerate(order)}
        self.rows.sort(key=lambda r: rank.get(r["id"], len(rank)))
        self.columns = _columns(self.rows)
        self.rewrite()


def read_results(path: str | os.PathLike) -> list[dict]:
    """The rows of a results.csv (strings, as csv reads them)."""
    with open(path, newline="", encoding="utf-8") as f:
        return list(csv.DictReader(f))


# ---- the sweep -----------------------------------------------------------------------------------
@dataclasses.dataclass
class SweepSummary:
    """What a run of a sweep did."""

    out: Path
    cases: int               # cases in the spec
    skipped: int             # already finished before this run
    ran: int                 # cases run now
    failed: int              # of those, recorded as errors
    simulations: int         # surveys simulated now
    wall_time_s: float
    workers: int             # distinct workers that were part of the cluster during the run
    plots: list
    records: list            # every kept record of the spec's cases, in spec order
    workers_lost: list = dataclasses.field(default_factory=list)     # addresses that left
    workers_refused: list = dataclasses.field(default_factory=list)  # joined late, unfit
    dashboard: str = ""      # the Dask dashboard's address while the sweep ran ("": none)


@dataclasses.dataclass(frozen=True)
class SweepProgress:
    """Where a running sweep is: cases finished of those to run, surveys running on a worker
    and waiting for one, wall time since the start and the estimated time to the end."""

    to_run: int              # cases this run
    done: int                # finished (ok or error)
    failed: int
    running: int             # surveys executing on a worker now
    queued: int              # surveys not started yet
    elapsed_s: float
    eta_s: float | None      # None until a survey has finished
    workers: int             # workers in the cluster now

    def line(self) -> str:
        eta = "--" if self.eta_s is None else _clock(self.eta_s)
        return (f"{self.done}/{self.to_run} cases done ({self.failed} failed); surveys: "
                f"{self.running} running, {self.queued} queued; {self.workers} worker"
                f"{'s' if self.workers != 1 else ''}; elapsed {_clock(self.elapsed_s)}, "
                f"ETA {eta}")


def _clock(seconds: float) -> str:
    s = int(round(max(seconds, 0.0)))
    return f"{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}" if s >= 3600 else \
        f"{s // 60}:{s % 60:02d}"


class ProgressPrinter:
    """Prints a sweep's progress to ``stream``: on a terminal one live line (rewritten in
    place; the finished cases' lines scroll above it), otherwise plain lines (each finished
    case's, and the counts when they change, at most every ``every_s`` seconds)."""

    def __init__(self, stream, *, tty: bool | None = None, every_s: float = 30.0,
                 cases: bool = True):
        self.stream = stream
        self.tty = stream.isatty() if tty is None else bool(tty)
        self.every_s = every_s
        self.cases = cases
        self._shown = ""
        self._last_plain = (None, -1e9)

    def message(self, text: str) -> None:
        """A line of its own (a finished case, a note)."""
        if not self.cases and text.startswith("["):
            return
        if self.tty:
            self.stream.write("\r\x1b[2K" + text + "\n" + self._shown)
        else:
            self.stream.write(text + "\n")
        self.stream.flush()

    def status(self, p: SweepProgress) -> None:
        text = p.line()
        if self.tty:
            if text != self._shown:
                self.stream.write("\r\x1b[2K" + text)
                self.stream.flush()
                self._shown = text
            return
        counts = (p.done, p.running, p.queued, p.workers)
        last, t = self._last_plain
        first = last is None
        if first or p.done != last[0] or (counts != last and p.elapsed_s - t >= self.every_s):
            self.stream.write("progress: " + text + "\n")
            self.stream.flush()
            self._last_plain = (counts, p.elapsed_s)

    def close(self) -> None:
        if self.tty and self._shown:
            self.stream.write("\n")
            self.stream.flush()
            self._shown = ""


def _load_record(path: Path) -> dict | None:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None          # a torn or foreign file: the case runs again


def _keep(out: Path, record: dict) -> None:
    atomic_write_text(out / CASES_DIR / f"{record['id']}.json",
                      json.dumps(record, indent=1, sort_keys=True, default=_json_default) + "\n")


def _json_default(v):
    import numpy as np

    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, np.ndarray):
        return v.tolist()
    raise TypeError(f"{type(v).__name__} is not JSON serialisable")


def _clean(record: dict) -> dict:
    """The record as it reads back from its JSON file (so fresh and kept rows print alike)."""
    return json.loads(json.dumps(record, sort_keys=True, default=_json_default))


def run_sweep(spec: SweepSpec, out: str | os.PathLike, *, base_dir: str | os.PathLike = ".",
              workers: int | None = None, scheduler: str | None = None,
              runner: Callable[[Group], list[dict]] = run_group,
              progress: Callable[[str], None] | None = None,
              status: Callable[[SweepProgress], None] | None = None,
              dashboard: str | None = None, poll_s: float = 1.0,
              where: str = "sweep spec") -> SweepSummary:
    """Run every unfinished case of ``spec`` and write ``out``: ``cases/<id>.json`` per case as
    it finishes, ``results.csv`` (one row per case), ``summary_*.png``.

    ``workers``: processes of a local Dask cluster (default: the machine's cores; 0 runs the
    groups one by one in this process, no Dask). ``scheduler``: the address of an existing
    Dask scheduler (``tcp://host:8786``) instead. Finished cases (status ok) are skipped; failed
    ones run again. ``progress`` gets a line per finished case and notes; ``status`` a
    :class:`SweepProgress` about every ``poll_s`` seconds. ``dashboard``: the address of the
    local cluster's Dask dashboard (e.g. ``127.0.0.1:8787``; needs bokeh, ``palpate[dashboard]``);
    None: no dashboard.

    Before anything is written or submitted: every case's survey is checked as ``palpate
    simulate`` checks its own (:func:`check_plans`), ``out`` is checked and locked (one sweep
    per directory: a second is refused naming the first's process), and every worker is asked
    to import palpate and give its version (:func:`check_workers`).
    """
    from palpate.fileio import check_output_dir, output_lock

    out = Path(out)
    groups = expand(spec, base_dir, where=where)
    check_output_dir(out)
    with output_lock(out, tool="palpate sweep"):
        return _run_locked(spec, out, groups, workers=workers, scheduler=scheduler,
                           runner=runner, progress=progress, status=status,
                           dashboard=dashboard, poll_s=poll_s)


def _run_locked(spec, out: Path, groups, *, workers, scheduler, runner, progress, status,
                dashboard, poll_s) -> SweepSummary:
    order = [c.id for g in groups for c in g.cases]
    kept = {}
    for p in sorted((out / CASES_DIR).glob("*.json")):
        r = _load_record(p)
        if r is not None and r.get("id") == p.stem:
            kept[r["id"]] = r
    done = {cid for cid, r in kept.items() if r.get("status") == "ok"}
    todo = [g for g in groups if any(c.id not in done for c in g.cases)]
    skipped = sum(1 for cid in order if cid in done)
    # The table starts from every kept record except the cases about to run again.
    rerun = {c.id for g in todo for c in g.cases}
    t0 = time.perf_counter()
    client = cluster = None
    in_process = workers == 0 and scheduler is None
    if todo and not in_process:
        client, cluster = _connect(workers, scheduler, dashboard)  # before anything is written
    say = progress or (lambda s: None)
    tell = status or (lambda p: None)
    board = ""
    try:
        if client is not None:
            board = _dashboard_link(client, cluster, asked=dashboard is not None)
            if board:
                say(f"Dask dashboard: {board}")
            for note in check_workers(client, where="--scheduler" if cluster is None
                                      else "the local Dask cluster"):
                say(note)
        (out / CASES_DIR).mkdir(parents=True, exist_ok=True)
        table = ResultsTable(out / RESULTS_CSV, [kept[cid] for cid in sorted(
            kept, key=lambda i: order.index(i) if i in order else len(order))
            if cid not in rerun])
        say(f"{len(order)} cases ({len(groups)} surveys x {len(spec.methods)} methods): "
            f"{skipped} already finished, {len(rerun)} to run")
        state = {"ran": 0, "failed": 0, "groups_done": 0}

        def finish(records: list[dict]) -> None:
            state["groups_done"] += 1
            for r in records:
                r = _clean(r)
                _keep(out, r)
                table.add(r)
                state["ran"] += 1
                state["failed"] += r["status"] != "ok"
                tail = (f"error: {r['error'].splitlines()[0] if r['error'] else ''}"
                        if r["status"] != "ok" else
                        f"RMSE {_fmt(r['metrics']['surface']['rmse_mm'])} mm, normal error "
                        f"median {_fmt(r['metrics']['contacts']['normal_error_deg']['median'])}"
                        " deg")
                say(f"[{state['ran']}/{len(rerun)}] {r['id']} {r['row']['surface']} "
                    f"{r['row']['grid']} seed {r['row']['seed']} {r['row']['method']}: "
                    f"{r['status']}, {r['case_wall_time_s']:.1f} s; {tail}")

        def report(running: int, n_workers: int) -> None:
            elapsed = time.perf_counter() - t0
            gd = state["groups_done"]
            left = len(todo) - gd
            eta = None
            if gd:
                # Surveys run side by side: the rate so far, over the workers busy now.
                eta = elapsed / gd * left
            tell(SweepProgress(to_run=len(rerun), done=state["ran"], failed=state["failed"],
                               running=running, queued=max(left - running, 0),
                               elapsed_s=elapsed, eta_s=eta, workers=n_workers))

        seen: dict[str, float] = {}
        lost: list[str] = []
        refused: list[str] = []
        if todo and in_process:
            seen["this process"] = 0.0
            for g in todo:
                report(1, 1)
                finish(runner(g))
            report(0, 1)
        elif todo:
            _run_on_cluster(client, spec, todo, runner, finish, report, say, seen, lost,
                            refused, poll_s=poll_s, t0=t0)
    finally:
        if client is not None:
            client.close()
        if cluster is not None:
            _close_quietly(cluster)
    wall = time.perf_counter() - t0
    table.finish(order)
    records = [r for r in (_load_record(out / CASES_DIR / f"{cid}.json") for cid in order)
               if r is not None]
    plots = plot_summary(out, records)
    return SweepSummary(out=out, cases=len(order), skipped=skipped, ran=state["ran"],
                        failed=state["failed"], simulations=len(todo), wall_time_s=wall,
                        workers=len(seen), plots=plots, records=records, workers_lost=lost,
                        workers_refused=refused, dashboard=board)


def _close_quietly(cluster) -> None:
    """Stop the local cluster. Its nannies warn "Worker process still alive after 4.0 seconds,
    killing" when a worker is slow to exit on a loaded machine: at the end of a sweep that is
    the intended stop, not news, so their warnings are held back while it closes."""
    import logging

    log = logging.getLogger("distributed.nanny")
    level = log.level
    log.setLevel(logging.ERROR)
    try:
        cluster.close()
    finally:
        log.setLevel(level)


def _run_on_cluster(client, spec, todo, runner, finish, report, say, seen, lost, refused, *,
                    poll_s: float, t0: float) -> None:
    """Submit the groups, collect them as they finish; every ``poll_s``: the workers (new ones
    checked, unfit ones retired; the ones gone are lost) and the progress."""
    from distributed import as_completed

    def current() -> set[str]:
        return set(client.scheduler_info().get("workers", {}))

    now = current()
    for w in sorted(now):
        seen[w] = time.perf_counter() - t0
    if not now:
        say("the scheduler has no workers yet: the cases wait for one (dask worker)")
    futures = {client.submit(runner, g, key=f"palpate-sweep-{g.sim_id}",
                             retries=spec.retries, pure=False): g for g in todo}
    keys = {f.key for f in futures}
    pending = as_completed(futures)
    last_poll = -1e9
    while not pending.is_empty():
        batch = pending.next_batch(block=False)
        for fut in batch:
            g = futures[fut]
            try:
                records = fut.result()
            except Exception as exc:      # the worker died too often (KilledWorker), ...
                records = [_error_record(c, exc, float("nan"), "") for c in g.cases]
            finish(records)
        t = time.perf_counter()
        if batch or t - last_poll >= poll_s:
            last_poll = t
            try:
                now = current()
            except Exception:             # the scheduler is busy: look again next time
                continue
            for w in sorted(now - set(seen)):
                seen[w] = t - t0
                bad = _worker_problems(client, [w])
                if bad:
                    refused.append(w)
                    say(f"worker {w} joined but {bad[w]}: retired from this sweep's cluster")
                    _retire_soon(client, w)
            for w in sorted(set(seen) - now - set(lost) - set(refused)):
                lost.append(w)
                say(f"worker {w} left the cluster (lost) {_clock(t - t0)} into the sweep; "
                    "its survey is rescheduled on another worker")
            running = _running(client, keys)
            report(running, len(now))
        if not batch:
            time.sleep(min(0.2, poll_s))
    report(0, len(now))


def _retire_soon(client, address: str) -> None:
    """Ask the scheduler to retire and close the worker at ``address`` without waiting for it
    (a retirement waits for the worker's own tasks, which this loop must go on collecting)."""
    async def retire():
        with contextlib.suppress(Exception):
            await client.scheduler.retire_workers(workers=[address], close_workers=True)

    client.loop.add_callback(retire)


def _running(client, keys: set) -> int:
    """Surveys executing on a worker now (the workers' call stacks; 0 if they do not answer)."""
    try:
        stacks = client.call_stack()
    except Exception:
        return 0
    return sum(1 for per_worker in stacks.values() for k in per_worker if k in keys)


# The probe the workers run: built from source in a module of its own that is not importable
# anywhere, so cloudpickle sends it by value and a worker without palpate can still run it.
_PROBE_SOURCE = '''
def palpate_worker_probe():
    import sys
    try:
        import palpate
        import palpate.app.sweep.run
        import pydrake
    except BaseException as exc:
        return {"ok": False, "error": type(exc).__name__ + ": " + str(exc),
                "python": sys.executable}
    return {"ok": True, "version": getattr(palpate, "__version__", "?"),
            "code": palpate.app.sweep.run.code_fingerprint(), "python": sys.executable}
'''


def _probe_function():
    namespace = {"__name__": "palpate_worker_probe_module"}
    exec(compile(_PROBE_SOURCE, "<palpate worker probe>", "exec"), namespace)
    return namespace["palpate_worker_probe"]


def code_fingerprint() -> str:
    """SHA-256 (16 hex digits) of palpate's Python sources as installed here: two processes with
    the same fingerprint run the same code."""
    import importlib.util

    h = hashlib.sha256()
    for pkg in ("palpate", "palpate.commands", "palpate.app", "palpate.app.sweep", "palpate.io",
                "palpate.systems", "palpate.diagrams", "palpate.hardware", "palpate.models",
                "palpate.models.surfaces"):
        found = importlib.util.find_spec(pkg)
        for folder in (found.submodule_search_locations or []) if found else []:
            for f in sorted(Path(folder).glob("*.py")):
                h.update(f"{pkg}/{f.name}".encode())
                h.update(f.read_bytes())
    return h.hexdigest()[:16]


def _worker_problems(client, addresses=None, notes: list | None = None) -> dict[str, str]:
    """Ask the workers (all, or ``addresses``) to import palpate: {address: what is wrong} for
    each that cannot, or runs another version of palpate than this process. A worker of the
    same version whose sources differ from this process's (an edited checkout) is fit, with a
    sentence in ``notes``."""
    import palpate

    answers = client.run(_probe_function(), workers=addresses, on_error="return")
    mine = code_fingerprint()
    bad = {}
    for addr, a in sorted(answers.items()):
        if isinstance(a, BaseException) or not isinstance(a, dict):
            bad[addr] = f"could not run palpate's check ({type(a).__name__}: {a})"
        elif not a.get("ok"):
            bad[addr] = f"cannot import palpate ({a.get('error')}; Python {a.get('python')})"
        elif a.get("version") != palpate.__version__:
            bad[addr] = (f"runs palpate {a.get('version')}, this process {palpate.__version__} "
                         f"(Python {a.get('python')})")
        elif a.get("code") != mine and notes is not None:
            notes.append(f"worker {addr}: palpate {a.get('version')} from other sources than "
                         f"this process's (code {a.get('code')}, here {mine}): its cases may "
                         "differ in the last digits or more")
    return bad


def check_workers(client, *, where: str = "--scheduler") -> list[str]:
    """Refuse (InputError naming each worker's address) a cluster with a worker that cannot
    import palpate or runs another version, before any case is submitted. Returns notes on
    fit workers whose palpate sources differ from this process's."""
    notes: list[str] = []
    bad = _worker_problems(client, notes=notes)
    if bad:
        listed = "; ".join(f"{addr} {why}" for addr, why in bad.items())
        raise input_error(f"{len(bad)} Dask worker{'s' if len(bad) > 1 else ''} cannot run "
                          f"the cases: {listed}", where=where,
                          fix="install this palpate on those workers (pip install -e . in a "
                              "checkout of the same commit) or stop them, then run the sweep "
                              "again")
    return notes


def _dashboard_link(client, cluster, *, asked: bool = False) -> str:
    """The dashboard's address when one runs (the local cluster's when ``asked`` for; an
    existing scheduler's when it serves bokeh's), else ""."""
    if cluster is not None:
        return client.dashboard_link if asked else ""

    def has_dashboard(dask_scheduler=None):
        import sys as _sys

        return "distributed.dashboard.scheduler" in _sys.modules

    try:
        ok = client.run_on_scheduler(has_dashboard)   # a nested function: sent by value
    except Exception:
        return ""
    return client.dashboard_link if ok else ""


def _connect(workers: int | None, scheduler: str | None, dashboard: str | None = None):
    """A Dask client of the scheduler at ``scheduler``, or of a new LocalCluster of ``workers``
    single-threaded processes (default: one per core) on 127.0.0.1, with the dashboard at
    ``dashboard`` (needs bokeh) or none (its HTTP server on a free port: no port warning)."""
    from distributed import Client, LocalCluster

    if scheduler is not None:
        try:
            return Client(scheduler, timeout="30s"), None
        except Exception as exc:
            raise input_error(f"no Dask scheduler answers at {scheduler!r} ({exc})",
                              where="--scheduler",
                              fix="start one with 'dask scheduler' and give its tcp:// "
                                  "address, or drop --scheduler for a local cluster") from None
    if dashboard is not None:
        check_dashboard_available()
    n = workers if workers is not None else (os.cpu_count() or 1)
    # A survey is one Python thread: one thread per worker process. The scheduler's HTTP
    # server always starts (health routes); without a dashboard it takes a free port, so Dask
    # never warns that 8787 is taken by another cluster.
    import warnings

    with warnings.catch_warnings():
        # Asked-for port taken: Dask takes another and says so; the link printed is the real one.
        warnings.filterwarnings("ignore", message="Port .* is already in use")
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                               host="127.0.0.1",
                               dashboard_address=dashboard or "127.0.0.1:0",
                               scheduler_kwargs={"dashboard": dashboard is not None})
    return Client(cluster), cluster


def check_dashboard_available() -> None:
    """Refuse a dashboard without bokeh >= 3.1 (Dask's dashboard needs it) with the fix."""
    try:
        import bokeh
    except ImportError:
        raise input_error("the Dask dashboard needs bokeh, which is not installed",
                          where="--dashboard",
                          fix="pip install 'palpate[dashboard]' (bokeh >= 3.1), or drop "
                              "--dashboard") from None
    major, minor = (int(x) for x in bokeh.__version__.split(".")[:2])
    if (major, minor) < (3, 1):
        raise input_error(f"the Dask dashboard needs bokeh >= 3.1, found {bokeh.__version__}",
                          where="--dashboard", fix="pip install 'palpate[dashboard]'")


def _fmt(v) -> str:
    try:
        return f"{float(v):.2f}"
    except (TypeError, ValueError):
        return "n/a"


# ---- plots ---------------------------------------------------------------------------------------
def plot_summary(out: Path, records: list[dict]) -> list[str]:
    """``summary_errors.png``: per surface (columns), the surface RMSE against probe count per
    method (top) and the contact normal error against probe count (bottom); points are the
    mean over seeds, bars the range. Returns the file names written."""
    import numpy as np

    ok = [r for r in records if r.get("status") == "ok"]
    if not ok:
        return []
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    surfaces = list(dict.fromkeys(r["row"]["surface"] for r in ok))
    fig, axes = plt.subplots(2, len(surfaces), figsize=(4.2 * len(surfaces) + 0.6, 7.2),
                             squeeze=False)

    def series(rs, value, by):
        keys = list(dict.fromkeys(by(r) for r in rs))
        out = {}
        for k in keys:
            pts = {}
            for r in rs:
                if by(r) == k:
                    v = value(r)
                    if v is not None and np.isfinite(v):
                        row = r["row"]
                        n = row.get("adaptive_budget") or row["lines"] * row["points"]
                        pts.setdefault(n, []).append(v)
            if pts:
                x = sorted(pts)
                out[k] = (np.array(x), [np.array(pts[i]) for i in x])
        return out

    def vary_tag(r):
        v = r["row"].get("vary", {})
        return "".join(f", {k.split('.')[-1]}={json.dumps(x)}" for k, x in sorted(v.items()))

    for j, name in enumerate(surfaces):
        rs = [r for r in ok if r["row"]["surface"] == name]
        rmse = series(rs, lambda r: r["metrics"]["surface"]["rmse_mm"],
                      lambda r: r["row"]["method"] + vary_tag(r))
        normal = series([r for r in rs if r["row"]["method"] == rs[0]["row"]["method"]],
                        lambda r: r["metrics"]["contacts"]["normal_error_deg"]["median"],
                        vary_tag)
        for ax, data, ylabel in ((axes[0][j], rmse, "surface RMSE [mm]"),
                                 (axes[1][j], normal, "normal error, median [deg]")):
            for label, (x, vals) in data.items():
                mean = np.array([v.mean() for v in vals])
                lo = mean - np.array([v.min() for v in vals])
                hi = np.array([v.max() for v in vals]) - mean
                ax.errorbar(x, mean, yerr=[lo, hi], marker="o", capsize=3,
                            label=(label.lstrip(", ") or "all methods"))
            xs = sorted({int(v) for x, _ in data.values() for v in x})
            if xs:
                ax.set_xticks(xs)
                ax.set_xlim(xs[0] - 1, xs[-1] + 1)
            ax.set_xlabel("probes (grid lines x points, or adaptive budget)")
            ax.set_ylabel(ylabel)
            ax.grid(True, alpha=0.3)
            if data:
                ax.legend(fontsize=7)
            else:
                ax.text(0.5, 0.5, "no finite values\n(no truth for this surface?)",
                        ha="center", va="center", transform=ax.transAxes, fontsize=9)
        axes[0][j].set_title(name, fontsize=10)
        n_seeds = len({r["row"]["seed"] for r in rs})
        axes[1][j].set_title(f"{name}: normals, {n_seeds} seed{'s' if n_seeds != 1 else ''} "
                             "(mean; bars: range)", fontsize=9)
    n_failed = sum(1 for r in records if r.get("status") != "ok")
    fig.suptitle("Sweep: error against probe count per method and surface"
                 + (f" ({n_failed} failed cases not shown)" if n_failed else ""), fontsize=11)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    plt.close(fig)
    atomic_write_bytes(out / "summary_errors.png", buf.getvalue())
    return ["summary_errors.png"]


def comparable(record: dict) -> dict:
    """A record without the fields that measure time or place (for determinism checks)."""
    def strip(d):
        if isinstance(d, dict):
            return {k: strip(v) for k, v in d.items() if k not in TIMING_KEYS}
        return d
    return strip(record)


__all__ = ["Case", "Group", "SurfaceSpec", "SweepSpec", "SweepSummary", "apply_overrides",
           "ProgressPrinter", "SweepProgress", "check_plans", "check_workers",
           "code_fingerprint", "comparable", "expand", "load_spec", "plot_summary",
           "read_results", "run_group", "run_sweep", "spec_from_yaml", "table_row", "validate_spec"]
