"""Checks of user-given values: a number finite, within a range, a configuration's fields
positive or non-negative.

The base layer (it imports only :mod:`palpate.errors`): systems/, hardware/, models/, diagrams/
and the library all check their configurations' values here, so a bad value reads the same
everywhere: an :class:`palpate.errors.InputError` naming the field, the value and the fix.
NaN fails every check (it is no physical quantity); infinity only where a check says it may
mean "no limit".
"""

from __future__ import annotations

import dataclasses
import math
from typing import Iterable

import yaml

from palpate.errors import input_error


def _shown(value) -> str:
    """A value as the user gave it: text as typed, a number as Python writes it (2.0, 1e+308)."""
    if isinstance(value, str):
        return value.strip() or repr(value)
    return repr(value)


def require_finite(value, *, field: str, where: str, unit: str = "", fix: str = "") -> float:
    """``value`` as a float, or an :class:`InputError` naming ``field``, the value and the fix
    when it is not a number or not finite (NaN, inf: no physical quantity)."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        v = None
    if v is None or v != v or v in (float("inf"), float("-inf")):
        raise input_error(f"{field} is {_shown(value)}, not a finite number", where=where,
                          fix=fix or f"give {field} as a finite number"
                                     + (f" in {unit}" if unit else ""))
    return v


def require_in_range(value, lo: float | None, hi: float | None, *, field: str, where: str,
                     unit: str = "", why: str = "", fix: str = "") -> float:
    """``value`` as a finite float within [lo, hi] (None: unbounded on that side), or an
    :class:`InputError` naming ``field``, the value, the bounds and ``why`` they are the bounds
    (a sentence such as "the arm reaches 0.38 m"), and the fix."""
    u = f" {unit}" if unit else ""
    if lo is not None and hi is not None:
        span = f"from {lo:g} to {hi:g}{u}"
    elif lo is not None:
        span = f"of at least {lo:g}{u}"
    elif hi is not None:
        span = f"of at most {hi:g}{u}"
    else:
        span = f"(any finite number{u})"
    v = require_finite(value, field=field, where=where, unit=unit,
                       fix=fix or f"give {field} a finite value {span}")
    side = (f"below {lo:g}{u}" if lo is not None and v < lo else
            f"above {hi:g}{u}" if hi is not None and v > hi else "")
    if side:
        raise input_error(f"{field} is {_shown(value)}{u}, {side}" + (f" ({why})" if why else ""),
                          where=where, fix=fix or f"give {field} a value {span}")
    return v


def check_unique_keys(text: str, *, where: str) -> None:
    """Refuse YAML ``text`` in which a mapping names a key twice (``survey: {lines: 2}`` twice,
    or ``lines`` twice in one block): YAML readers keep the last silently, so the first value
    the user wrote would be ignored. The sentence names the key, both lines and the fix. Text
    that is not valid YAML is left to the caller's own reader (its message names the syntax)."""
    class Loader(yaml.SafeLoader):
        pass

    def mapping(loader, node, deep=False):
        seen: dict = {}
        for key_node, _ in node.value:
            try:
                key = loader.construct_object(key_node, deep=True)
                hash(key)
            except (TypeError, yaml.YAMLError):
                continue
            line = key_node.start_mark.line + 1
            if key in seen and key != "<<":
                raise input_error(f"key {key!r} is given twice (lines {seen[key]} and {line}); "
                                  "YAML would keep only the last", where=f"{where} line {line}",
                                  fix=f"write {key!r} once in that block")
            seen[key] = line
        return yaml.SafeLoader.construct_mapping(loader, node, deep=deep)

    Loader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, mapping)
    try:
        yaml.load(text, Loader=Loader)  # noqa: S506 (a SafeLoader subclass)
    except yaml.YAMLError:
        return


def _names(config, names: Iterable[str] | None) -> Iterable[str]:
    return [f.name for f in dataclasses.fields(config)] if names is None else names


def check_positive(config, names: Iterable[str] | None = None, *, where: str,
                   allow_inf: bool = False) -> None:
    """Each field ``names`` of ``config`` (default: every field of the dataclass) is a number
    > 0, finite unless ``allow_inf`` (then inf means "no limit"); else an :class:`InputError`
    naming the first bad field, its value and the fix."""
    for name in _names(config, names):
        v = getattr(config, name)
        if not (v > 0 and (math.isfinite(v) or (allow_inf and not math.isnan(v)))):
            raise input_error(f"{name} is {v!r}, not a positive number", where=where,
                              fix=f"set {name} > 0" + (" (inf: no limit)" if allow_inf else ""))


def check_nonnegative(config, names: Iterable[str] | None = None, *, where: str) -> None:
    """Each field ``names`` of ``config`` (default: every field of the dataclass) is a finite
    number >= 0; else an :class:`InputError` naming the first bad field, its value and the fix."""
    for name in _names(config, names):
        v = getattr(config, name)
        if not (math.isfinite(v) and v >= 0):
            raise input_error(f"{name} is {v!r}, not a number >= 0", where=where,
                              fix=f"set {name} >= 0")


__all__ = ["check_nonnegative", "check_positive", "check_unique_keys", "require_finite",
           "require_in_range"]
