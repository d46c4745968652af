"""Import cycles among palpate's modules, found statically (ast over the source tree).

Every ``import`` / ``from ... import`` of a palpate module counts, at the top of a module, inside
a function or under ``if TYPE_CHECKING:`` (an import moved into a function or a type-only block
hides a cycle from the reader and from ruff, not from the design: the two files still cannot be
understood, tested or moved one without the other). The
source folders are the ones pyproject.toml maps to ``palpate.*`` (``systems/`` is
``palpate.systems``, ...). A package's ``__init__`` is a module like any other: an edge to it is
drawn only where code names the package itself (``from palpate.models import FACE_FRAME``),
not for every import of one of its submodules. Usage::

    python tools/import_cycles.py    # prints each cycle (a strongly connected set); exit 1 if any

``tests/test_import_cycles.py`` runs :func:`import_cycles` and fails on any cycle.
"""

from __future__ import annotations

import ast
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

# Source folder -> the package it installs as (pyproject.toml [tool.setuptools.package-dir]).
PACKAGE_DIRS = {
    "palpate": "palpate",
    "systems": "palpate.systems",
    "diagrams": "palpate.diagrams",
    "hardware": "palpate.hardware",
    "models": "palpate.models",
    "data": "palpate.data",
}


def palpate_modules(repo: Path = REPO) -> dict[str, Path]:
    """Dotted module name -> source file, for every .py file of the installed packages."""
    modules: dict[str, Path] = {}
    for folder, package in PACKAGE_DIRS.items():
        root = repo / folder
        for path in sorted(root.rglob("*.py")):
            parts = list(path.relative_to(root).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            if any(not p.isidentifier() for p in parts):
                continue
            modules[".".join([package, *parts])] = path
    return modules


def _imports(tree: ast.AST):
    """Every Import/ImportFrom node of a module, wherever it stands."""
    return (node for node in ast.walk(tree) if isinstance(node, ast.Import | ast.ImportFrom))


def import_graph(repo: Path = REPO) -> dict[str, set[str]]:
    """Module -> the palpate modules it imports (statically, anywhere in its source)."""
    modules = palpate_modules(repo)
    graph: dict[str, set[str]] = {name: set() for name in modules}
    for name, path in modules.items():
        is_package = path.name == "__init__.py"
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
        for node in _imports(tree):
            if isinstance(node, ast.Import):
                targets = [alias.name for alias in node.names]
            else:
                base = node.module or ""
                if node.level:
                    anchor = name.split(".")
                    anchor = anchor if is_package else anchor[:-1]
                    anchor = anchor[:len(anchor) - (node.level - 1)]
                    base = ".".join([*anchor, base] if base else anchor)
                targets = []
                for alias in node.names:
                    sub = f"{base}.{alias.name}"
                    targets.append(sub if sub in modules else base)
            for target in targets:
                # `import palpate.a.b` names palpate.a.b; fall back to the nearest known parent.
                while target and target not in modules:
                    target = target.rpartition(".")[0]
                if target and target != name:
                    graph[name].add(target)
    return graph


def import_cycles(repo: Path = REPO) -> list[list[str]]:
    """The strongly connected sets of more than one module (Tarjan), each sorted; [] if none."""
    graph = import_graph(repo)
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    on_stack: set[str] = set()
    stack: list[str] = []
    cycles: list[list[str]] = []
    counter = 0
    for root in sorted(graph):
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = counter
        counter += 1
        stack.append(root)
        on_stack.add(root)
        while work:
            node, children = work[-1]
            for child in children:
                if child not in index:
                    index[child] = low[child] = counter
                    counter += 1
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(graph[child]))))
                    break
                if child in on_stack:
                    low[node] = min(low[node], index[child])
            else:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[node])
                if low[node] == index[node]:
                    members = []
                    while True:
                        member = stack.pop()
                        on_stack.discard(member)
                        members.append(member)
                        if member == node:
                            break
                    if len(members) > 1:
                        cycles.append(sorted(members))
    return sorted(cycles)


def main() -> int:
    cycles = import_cycles()
    graph = import_graph()
    for members in cycles:
        inside = set(members)
        print(f"cycle of {len(members)} modules:")
        for m in members:
            print(f"  {m} -> {', '.join(sorted(graph[m] & inside))}")
    print(f"{len(cycles)} import cycle(s) among {len(graph)} palpate modules")
    return 1 if cycles else 0


if __name__ == "__main__":
    sys.exit(main())
