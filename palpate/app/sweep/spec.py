"""A sweep's spec (palpate sweep SPEC.yaml): which surfaces (named truth surfaces, the YCB
presets, user meshes), grids, seeds, estimators and scenario overrides; read and checked."""

from __future__ import annotations

import dataclasses
import json
import os
import typing
from pathlib import Path

from pydrake.common.yaml import yaml_load, yaml_load_typed

from palpate.checks import check_unique_keys
from palpate.errors import input_error
from palpate.fileio import read_user_text
from palpate.models.surfaces import SURFACES
from palpate.systems.surface_estimator import METHODS
from palpate.systems.survey_plan import parse_grid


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
    try:
        raw = yaml_load(data=text) if text.strip() else {}
    except Exception as exc:  # the parser's own error types vary
        msg = " ".join(str(exc).split())
        raise input_error(f"is not valid YAML ({msg})", where=where,
                          fix="fix the YAML syntax (indentation, 'key: value')") from None

    check_unique_keys(text, where=where)  # the reader would keep the last value silently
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
    _check_sizes(raw, where)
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


#: Most cases of one sweep (surfaces x plans x seeds x methods x vary values) and most values
#: of one axis: checked on the parsed YAML before the typed load and before any case is made (a
#: spec of 100,000 seeds printed nothing for minutes). A larger study is several sweeps.
MAX_SWEEP_CASES = 10_000


def _check_sizes(raw: dict, where: str) -> None:
    """Each axis and the number of cases at most MAX_SWEEP_CASES, or a sentence naming the
    axis, its length, the limit and the fix."""
    n = MAX_SWEEP_CASES
    lengths = {}
    for k in ("surfaces", "grids", "seeds", "methods", "adaptive_budgets"):
        value = raw.get(k)
        if isinstance(value, list):
            lengths[k] = len(value)
            if len(value) > n:
                raise input_error(f"'{k}' lists {len(value)} values, above the limit of {n}",
                                  where=where, fix=f"list at most {n} {k} (split a larger "
                                                   "study into several sweeps)")
    vary = raw.get("vary") or {}
    for k, values in vary.items():
        if len(values) > n:
            raise input_error(f"'vary.{k}' lists {len(values)} values, above the limit of {n}",
                              where=where, fix=f"list at most {n} values")
    cases = (max(lengths.get("surfaces", 1), 1)
             * max(lengths.get("grids", 1) + lengths.get("adaptive_budgets", 0), 1)
             * max(lengths.get("seeds", 1), 1) * max(lengths.get("methods", 1), 1))
    for values in vary.values():
        cases *= max(len(values), 1)
    if cases > n:
        raise input_error(f"the spec makes {cases} cases, above the limit of {n}", where=where,
                          fix=f"list fewer surfaces, grids, seeds, methods or vary values (at "
                              f"most {n} cases; split a larger study into several sweeps)")


def validate_spec(spec: SweepSpec, *, where: str = "sweep spec") -> SweepSpec:
    """Check the axes (names, grids, seeds, methods); raise InputError naming the key."""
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
    text = read_user_text(p, fix="give the path of a sweep spec YAML file (docs/sweep.md)",
                          max_bytes=16 * 1024 * 1024)
    return spec_from_yaml(text, where=str(p)), p.resolve().parent


def surface_label(s: SurfaceSpec) -> str:
    return s.label or s.name or Path(s.mesh).stem
