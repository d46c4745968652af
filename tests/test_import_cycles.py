"""No import cycles among palpate's modules, and the base imports only the base (read statically
from the source by tools/import_cycles.py: every import, at the top, inside a function or
type-only). Ruff's banned-api checks the folders' layers; these are what it cannot say."""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tools"))
from import_cycles import import_cycles, import_graph  # noqa: E402

#: The base below models/ and systems/ (docs/ARCHITECTURE.md): standard library, numpy, and each
#: other only.
BASE = {"palpate", "palpate.errors", "palpate.checks", "palpate.fileio", "palpate.outputs",
        "palpate.ports", "palpate.mesh_io", "palpate.clock", "palpate.rotations"}


def test_no_module_is_in_an_import_cycle():
    cycles = import_cycles()
    assert cycles == [], "import cycles (break each by moving what both need below them): " + \
        "; ".join(" <-> ".join(c) for c in cycles)


def test_the_base_imports_only_the_base():
    graph = import_graph()
    assert BASE <= set(graph), sorted(BASE - set(graph))
    upward = {m: sorted(graph[m] - BASE) for m in BASE if graph[m] - BASE}
    assert upward == {}


def test_models_import_neither_systems_nor_hardware():
    graph = import_graph()
    above = ("palpate.systems", "palpate.hardware", "palpate.diagrams", "palpate.app",
             "palpate.io", "palpate.commands")
    bad = {m: sorted(t for t in ts if t.startswith(above))
           for m, ts in graph.items() if m.startswith("palpate.models")}
    assert {m: t for m, t in bad.items() if t} == {}


def test_the_finder_sees_a_cycle_hidden_in_a_function(tmp_path):
    """The tool itself: a two-file cycle whose one side imports inside a function (the way the
    three cycles of issue 38 were hidden) and a type-only import are both found."""
    for folder in ("palpate", "systems", "diagrams", "hardware", "models", "data"):
        (tmp_path / folder).mkdir()
        (tmp_path / folder / "__init__.py").write_text("")
    (tmp_path / "systems" / "a.py").write_text("from palpate.systems.b import f\n")
    (tmp_path / "systems" / "b.py").write_text(
        "def f():\n    from palpate.systems import a\n    return a\n")
    (tmp_path / "models" / "c.py").write_text(
        "import typing\nif typing.TYPE_CHECKING:\n    from palpate.models.d import D\n")
    (tmp_path / "models" / "d.py").write_text("from .c import typing\nD = 1\n")
    (tmp_path / "diagrams" / "e.py").write_text("import palpate.systems.a\n")
    assert import_cycles(tmp_path) == [["palpate.models.c", "palpate.models.d"],
                                       ["palpate.systems.a", "palpate.systems.b"]]
