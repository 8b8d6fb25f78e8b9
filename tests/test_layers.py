"""The layer order of ``srtorch`` and no import cycles, by an AST scan of every module.

Layers (``docs/conventions.md``): a package imports only from packages of a lower or equal
rank, module-level and function-level (lazy) imports alike; modules do not import each
other in a cycle (a module's imports of its own parent packages, i.e. their re-exports,
do not count).
"""

from __future__ import annotations

import ast
import importlib
import pathlib

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1] / "srtorch"

#: rank of every sub-package / top-level module: imports go to a lower or equal rank only
RANK = {
    "core": 0,
    "data": 0,
    "metrics": 1,
    "io": 1,
    "features": 2,
    "registration": 3,
    "photometric": 4,
    "operators": 5,
    "demosaic": 5,
    "objectives": 6,
    "synth": 6,
    "testing": 6,
    "report": 6,
    "solvers": 7,
    "pipelines": 8,
    "cli": 9,
    "__main__": 10,
}

#: known exceptions, owned by other work items; remove an entry when its import goes
KNOWN_UPWARD: set[tuple[str, str]] = set()
KNOWN_CYCLES: set[frozenset[str]] = set()


def _modname(p: pathlib.Path) -> str:
    parts = list(p.relative_to(ROOT.parent).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


MODULES = {_modname(p): p for p in sorted(ROOT.rglob("*.py"))}


def _imports(mod: str) -> set[str]:
    """Every ``srtorch`` module ``mod`` imports (any depth in the file), resolved to modules."""
    out: set[str] = set()
    for node in ast.walk(ast.parse(MODULES[mod].read_text(encoding="utf-8"))):
        names: list[str] = []
        if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
        elif isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        out.update(n for n in names if n in MODULES and n.startswith("srtorch"))
    return out - {mod}


GRAPH = {m: _imports(m) for m in MODULES}


def _top(mod: str) -> str:
    parts = mod.split(".")
    return parts[1] if len(parts) > 1 else ""


def test_every_package_has_a_rank():
    assert {_top(m) for m in MODULES} - {""} <= set(RANK)


def test_layer_order():
    bad = []
    for m, targets in GRAPH.items():
        a = _top(m)
        for t in targets:
            b = _top(t)
            if a and b and a != b and RANK[b] > RANK[a] and (a, b) not in KNOWN_UPWARD:
                bad.append(f"{m} imports {t} ({a} rank {RANK[a]} < {b} rank {RANK[b]})")
    assert not bad, "imports against the layer order:\n" + "\n".join(sorted(bad))


def _cycles() -> list[frozenset[str]]:
    # drop a module's imports of its own parent packages (re-exports through __init__)
    g = {m: {t for t in ts if not m.startswith(t + ".")} for m, ts in GRAPH.items()}
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    found: list[frozenset[str]] = []

    def visit(v: str) -> None:  # Tarjan's strongly connected components
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in g[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = set()
            while True:
                w = stack.pop()
                on.discard(w)
                comp.add(w)
                if w == v:
                    break
            if len(comp) > 1:
                found.append(frozenset(comp))

    for v in g:
        if v not in index:
            visit(v)
    return found


def test_no_import_cycles():
    new = [sorted(c) for c in _cycles() if c not in KNOWN_CYCLES]
    assert not new, f"import cycles: {new}"


def test_solver_paper_modules_import_no_other_paper_module():
    """A paper module is a configuration of the objectives layer, not a home of helpers others import
    (``map_nltgv`` is ``map_tgv`` with a non-local prior: that one edge is the configuration)."""
    papers = {
        m
        for m in MODULES
        if m.startswith("srtorch.solvers.") and (any(ch.isdigit() for ch in m) or m.endswith("map_priors"))
    }
    allowed = {("srtorch.solvers.peyre2008", "srtorch.solvers.bredies2010")}
    bad = [(m, t) for m in papers for t in GRAPH[m] if t in papers and (m, t) not in allowed]
    assert not bad


#: the longest a function of a front-door module may be (lines, signature and docstring included):
#: longer ones are split into named steps (issue 18)
MAX_FRONT_DOOR_LINES = 150
#: known exceptions, owned by other work items; remove an entry when its function is split
KNOWN_LONG = {"srtorch.pipelines.choose.choose_path", "srtorch.pipelines.calibrate.calibrate_burst"}


def _front_door_modules() -> list[str]:
    return [m for m in MODULES if m.startswith("srtorch.pipelines.") or m == "srtorch.solvers.frontdoor"]


def test_front_door_functions_are_short():
    long = {}
    for m in _front_door_modules():
        for node in ast.walk(ast.parse(MODULES[m].read_text(encoding="utf-8"))):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                n = node.end_lineno - node.lineno + 1
                if n > MAX_FRONT_DOOR_LINES and f"{m}.{node.name}" not in KNOWN_LONG:
                    long[f"{m}.{node.name}"] = n
    assert not long, f"functions over {MAX_FRONT_DOOR_LINES} lines (split them into named steps): {long}"


@pytest.mark.parametrize("mod", [m for m in MODULES if not m.endswith("__main__")])
def test_every_module_imports(mod):
    assert importlib.import_module(mod) is not None
