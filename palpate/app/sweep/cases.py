"""A spec's cases: :func:`expand` turns a spec into :class:`Case` rows with stable ids (a hash of
the row); cases that differ only in the method share one simulation (a :class:`Group`).
:func:`check_plans` checks every group's survey as ``palpate simulate`` checks its own."""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import itertools
import json
import os
import tempfile
from pathlib import Path

from palpate.app.estimate import MAX_GP_CONTACTS
from palpate.app.preflight import check_clearance, check_reach, check_survey_plan, check_survey_size
from palpate.app.sweep.spec import SurfaceSpec, SweepSpec, surface_label
from palpate.diagrams.scenario import load_scenario, scenario_from_yaml, scenario_to_yaml
from palpate.diagrams.survey import make_plan
from palpate.errors import InputError, input_error
from palpate.fileio import atomic_write_bytes
from palpate.systems.surface_estimator import DEFAULT_METHOD, parse_method
from palpate.systems.survey_plan import parse_grid


# ---- cases ---------------------------------------------------------------------------------------
def _digest(obj) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, separators=(",", ":")).encode()
                          ).hexdigest()[:12]


def _file_sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()[:16]


def _spec_file(name: str, field: str, base_dir: Path, *, kind: str, suffix: str = "",
               where: str, fix: str) -> tuple[Path, str]:
    """The spec's file ``name`` (relative to ``base_dir`` unless absolute) and its hash, or an
    InputError naming ``field`` when it is not a file (with ``suffix``: of that suffix)."""
    path = Path(name).expanduser()
    if not path.is_absolute():
        path = base_dir / path
    if not path.is_file() or (suffix and path.suffix.lower() != suffix):
        raise input_error(f"'{field}' {name!r} is not {kind}", where=where, fix=fix)
    return path, _file_sha(path)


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
    for key in sorted(overrides):
        scenario = scenario_from_yaml(json.dumps(_nested(key, overrides[key])),
                                      where=f"{where} '{key}'", defaults=scenario)
    return scenario


def expand(spec: SweepSpec, base_dir: str | os.PathLike = ".", *,
           where: str = "sweep spec", preflight: bool = True) -> list[Group]:
    """Every case of the spec, grouped by simulation, in spec order (surface, grid, seed, vary,
    method). Builds and checks each group's scenario here, before anything runs, and with
    ``preflight`` each survey as ``palpate simulate`` would (:func:`check_plans`)."""
    base_dir = Path(base_dir)
    scen_path, scen_sha = None, ""
    if spec.scenario:
        scen_path, scen_sha = _spec_file(
            spec.scenario, "scenario", base_dir, kind="a file", where=where,
            fix="give a scenario YAML path relative to the spec's folder")
    base = load_scenario(scen_path)
    vary_keys = sorted(spec.vary)
    vary_values = [[json.loads(v) for v in spec.vary[k]] for k in vary_keys]
    groups = []
    scenarios = []
    for i, s in enumerate(spec.surfaces):
        mesh_path, mesh_sha = None, ""
        if s.mesh:
            mesh_path, mesh_sha = _spec_file(
                s.mesh, f"surfaces[{i}].mesh", base_dir, kind="an OBJ file", suffix=".obj",
                where=where, fix="give a Wavefront OBJ path relative to the spec's folder")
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
                scenario = scenarios[k] if scenarios else group_scenario(g, Path(tmp))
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
                check_survey_plan(scenario, plan)
            except InputError as exc:
                raise InputError(f"{where}: {name} would be refused by palpate simulate: {exc}"
                                 ) from None


def _case_scenario(base, s: SurfaceSpec, mesh_path, lines, points, seed, overrides, *, where,
                   budget: int = 0):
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


def group_scenario(group: Group, tmp: Path):
    scenario = scenario_from_yaml(group.scenario_yaml, where=f"case {group.sim_id}")
    if group.mesh_bytes:          # the worker's own copy of the mesh (no shared file system)
        d = tmp / hashlib.sha256(group.mesh_bytes).hexdigest()[:16]
        d.mkdir(parents=True, exist_ok=True)
        path = d / group.mesh_name
        if not path.exists():
            atomic_write_bytes(path, group.mesh_bytes)
        scenario.surface.mesh = str(path)
    return scenario
