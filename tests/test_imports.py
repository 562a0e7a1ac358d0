"""The package's import graph, read from the source with ``ast``: no circle, no task that
imports another task, and nothing that imports a floor above its own.

Every ``import`` and ``from ... import`` counts, at module level and inside functions alike
(a function-level import is still a dependency: it only runs later). ``from P import name``
is an edge to ``P.name`` where that is a module of the project, else to ``P``. Imports under
``if TYPE_CHECKING:`` count too: a circle of annotations is a circle to read.

The floors, lowest first (a module imports its own floor and those below it):

- ``machine``, ``progress``, ``native``, ``_numba_support``: the machine, the progress bar,
  the compiled kernels' loading and the compiled loops' shared helpers (which ``models/`` and
  ``metrics/`` use);
- ``cad/`` (no torch), ``data/``, ``models/`` (no Lightning);
- ``metrics/`` (torchmetrics classes: ``lit/``'s modules hold them);
- ``lit/`` (the LightningModules);
- ``runs/`` and ``run_status``: what the jobs share;
- ``tasks/``: one Hydra entry per job, none importing another (a job that runs another
  job's whole run calls it by its task name: :func:`deepcad_lit.runs.registry.task_entry`);
- ``__main__``: the command line.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src"
PACKAGE = "deepcad_lit"
TASKS = f"{PACKAGE}.tasks"

#: the floor of each part of the package (its first name below ``deepcad_lit``)
FLOORS = {"machine": 0, "progress": 0, "_numba_support": 0, "native": 0, "cad": 1, "data": 2, "models": 3, "metrics": 4,
          "lit": 5, "runs": 6, "run_status": 6, "tasks": 7, "__main__": 8}
#: (part, a library it must not import, at any level, and why)
FORBIDDEN = (("cad", "torch", "cad/ is the geometry and the format: no torch"),
             ("models", "lightning", "models/ are plain nn.Modules: no Lightning"))


def project_modules(src: Path = SRC) -> dict[str, tuple[Path, bool]]:
    """Every module of the package: its dotted name -> (file, is a package)."""
    found = {}
    for path in sorted((src / PACKAGE).rglob("*.py")):
        parts = list(path.relative_to(src).with_suffix("").parts)
        is_package = parts[-1] == "__init__"
        found[".".join(parts[:-1] if is_package else parts)] = (path, is_package)
    return found


def _owner(name: str, modules) -> str | None:
    """The longest dotted prefix of ``name`` that is a module of the project."""
    while name and name not in modules:
        name = name.rpartition(".")[0]
    return name or None


def imports_of(module: str, path: Path, is_package: bool, modules
               ) -> tuple[set[str], set[str]]:
    """(the project's modules ``module`` imports, the top-level names of every other
    library it imports), at any level of the file."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    package = module if is_package else module.rpartition(".")[0]
    ours, theirs = set(), set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.split(".")[0] == PACKAGE:
                    ours.add(_owner(alias.name, modules))
                else:
                    theirs.add(alias.name.split(".")[0])
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                up = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(up + ([node.module] if node.module else []))
            else:
                base = node.module or ""
            if base.split(".")[0] != PACKAGE:
                theirs.add(base.split(".")[0])
                continue
            for alias in node.names:
                name = f"{base}.{alias.name}"
                ours.add(name if name in modules else _owner(base, modules))
    ours.discard(None)
    ours.discard(module)
    return ours, theirs


def import_graph(src: Path = SRC) -> tuple[dict[str, set[str]], dict[str, set[str]]]:
    """(module -> the project's modules it imports, module -> the libraries it imports)."""
    modules = project_modules(src)
    graph, libraries = {}, {}
    for name, (path, is_package) in modules.items():
        graph[name], libraries[name] = imports_of(name, path, is_package, modules)
    return graph, libraries


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One circle of ``graph`` as the path that walks it (first == last), or None."""
    state: dict[str, int] = {}            # 1: on the current path, 2: done
    path: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        path.append(node)
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == 1:
                return path[path.index(nxt):] + [nxt]
            if nxt not in state:
                found = visit(nxt)
                if found:
                    return found
        path.pop()
        state[node] = 2
        return None

    for start in sorted(graph):
        if start not in state:
            found = visit(start)
            if found:
                return found
    return None


def part(module: str) -> str:
    """The part of the package a module is in (``deepcad_lit.lit.frozen`` -> ``lit``)."""
    return module.split(".")[1] if "." in module else module


def is_task(module: str) -> bool:
    """A module directly in ``tasks/`` (each is the entry of a job)."""
    return module.rpartition(".")[0] == TASKS


GRAPH, LIBRARIES = import_graph()


def test_the_graph_is_read():
    """The reader finds the edges it is meant to (else every check below passes on nothing):
    a relative, a function-level and a ``from package import module`` import."""
    assert f"{PACKAGE}.cad.macro" in GRAPH[f"{PACKAGE}.lit.autoencoder"]       # from ..cad import macro
    assert f"{PACKAGE}.cad.errors" in GRAPH[f"{PACKAGE}.__main__"]             # inside a function
    assert f"{PACKAGE}.lit.precision" in GRAPH[f"{TASKS}.train"]               # from deepcad_lit.lit import precision
    assert "torch" in LIBRARIES[f"{PACKAGE}.lit.checkpoints"]
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": set()}) is None
    assert set(map(part, GRAPH)) <= set(FLOORS) | {PACKAGE}


def test_no_circle_among_the_modules():
    cycle = find_cycle(GRAPH)
    assert cycle is None, "an import circle: " + " -> ".join(cycle)


def test_no_task_imports_another_task():
    found = sorted(f"{m} imports {t}" for m, targets in GRAPH.items() if is_task(m)
                   for t in targets if is_task(t))
    assert not found, ("a task imports another task (move what they share into runs/, or "
                       "call the other job by its name, runs.registry.task_entry): "
                       + "; ".join(found))


def test_nothing_below_the_tasks_imports_them():
    found = sorted(f"{m} imports {t}" for m, targets in GRAPH.items()
                   if part(m) not in ("tasks", "__main__") for t in targets if part(t) == "tasks")
    assert not found, "; ".join(found)


def test_no_module_imports_a_floor_above_its_own():
    found = sorted(f"{m} ({part(m)}, floor {FLOORS[part(m)]}) imports {t} ({part(t)}, floor "
                   f"{FLOORS[part(t)]})" for m, targets in GRAPH.items() if m != PACKAGE
                   for t in targets if t != PACKAGE and FLOORS[part(t)] > FLOORS[part(m)])
    assert not found, "an import upward: " + "; ".join(found)


@pytest.mark.parametrize("where, library, why", FORBIDDEN)
def test_a_floor_keeps_out_a_library(where, library, why):
    found = sorted(m for m, libraries in LIBRARIES.items()
                   if part(m) == where and library in libraries)
    assert not found, f"{why}: {', '.join(found)} import {library}"


def test_what_cad_imports_keeps_torch_out_at_import():
    """The modules ``cad/`` imports from outside it (the machine, the progress bar) import
    torch only inside their functions, so importing ``cad`` imports no torch."""
    outside = {t for m, targets in GRAPH.items() if part(m) == "cad"
               for t in targets if part(t) != "cad"}
    assert outside, "cad/ imports nothing from outside it: this check checks nothing"
    modules = project_modules()
    found = []
    for name in sorted(outside):
        path, _ = modules[name]
        tree = ast.parse(path.read_text(encoding="utf-8"))
        top = [n for n in tree.body if isinstance(n, (ast.Import, ast.ImportFrom))]
        names = {a.name.split(".")[0] for n in top if isinstance(n, ast.Import) for a in n.names}
        names |= {(n.module or "").split(".")[0] for n in top if isinstance(n, ast.ImportFrom)}
        if "torch" in names:
            found.append(name)
    assert not found, f"cad/ imports {found}, which import torch at module level"
