"""The package's shape: no import cycle among fwsens's modules, counting imports inside functions, and an
import inside a function only where it defers a heavy optional dependency (the contracts of the layers
themselves are import-linter's, in pyproject.toml)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

from tests.support import ROOT

PACKAGE = ROOT / "fwsens"
#: Mapped into the installed package from other folders (sympy and jinja2 work: heavy, build time only).
OUTSIDE = ("fwsens.codegen", "fwsens.generated")
#: The one module of fwsens that is itself heavy enough to defer (it needs sympy): the generator.
HEAVY = ("fwsens.codegen",)


def _modules() -> dict[str, Path]:
    mods = {}
    for p in PACKAGE.rglob("*"):
        if p.suffix not in (".py", ".pyx") and not p.name.endswith(".so"):
            continue
        parts = list(p.relative_to(PACKAGE.parent).parts)
        parts[-1] = parts[-1].split(".")[0]
        if parts[-1] == "__init__":
            parts.pop()
        mods.setdefault(".".join(parts), p)
    return mods


MODULES = _modules()


def _imports(name: str, path: Path) -> list[tuple[str, bool, int]]:
    """(imported fwsens module, inside a function, line) of every import statement of a module."""
    tree = ast.parse(path.read_text())
    inner = {id(n) for f in ast.walk(tree) if isinstance(f, (ast.FunctionDef, ast.AsyncFunctionDef))
             for n in ast.walk(f)}
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found = []
    for n in ast.walk(tree):
        if isinstance(n, ast.Import):
            targets = [a.name for a in n.names]
        elif isinstance(n, ast.ImportFrom):
            base = n.module or ""
            if n.level:
                base = ".".join(package.split(".")[: len(package.split(".")) - n.level + 1] + ([base] if base else []))
            subs = [f"{base}.{a.name}" for a in n.names if f"{base}.{a.name}" in MODULES]
            targets = subs if len(subs) == len(n.names) else [base, *subs]
        else:
            continue
        for t in targets:
            if t.startswith(OUTSIDE) or not (t == "fwsens" or t.startswith("fwsens.")):
                if t.startswith(OUTSIDE):
                    found.append((t, id(n) in inner, n.lineno))
                continue
            while t not in MODULES and "." in t:
                t = t.rpartition(".")[0]
            if t != name:
                found.append((t, id(n) in inner, n.lineno))
    return found


GRAPH = {m: _imports(m, p) for m, p in MODULES.items() if p.suffix == ".py"}


def _cycles() -> list[list[str]]:
    edges = {m: {t for t, _, _ in imps if t in MODULES} for m, imps in GRAPH.items()}
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    found = []

    def visit(v: str) -> None:  # Tarjan's strongly connected components
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in edges.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                found.append(sorted(comp))

    for v in edges:
        if v not in index:
            visit(v)
    return found


def test_the_walk_sees_the_package():
    assert {"fwsens.simulation.core", "fwsens.app.cli.main", "fwsens._core"} <= set(MODULES)
    assert ("fwsens.model.core", False) in {(t, inner) for t, inner, _ in GRAPH["fwsens.simulation.core"]}


def test_no_import_cycle_counting_imports_inside_functions():
    assert _cycles() == []


def test_the_cycle_finder_finds_a_cycle(monkeypatch):
    """The check above can fail: a model module importing the simulation is a cycle."""
    monkeypatch.setitem(GRAPH, "fwsens.model.core", [*GRAPH["fwsens.model.core"], ("fwsens.simulation.core", True, 1)])
    assert any("fwsens.model.core" in c and "fwsens.simulation.core" in c for c in _cycles())


@pytest.mark.parametrize("module", sorted(GRAPH))
def test_an_import_inside_a_function_defers_a_heavy_module(module):
    """fwsens's modules import each other at the top; inside a function only the generator (sympy, jinja2)."""
    inner = [(t, line) for t, is_inner, line in GRAPH[module] if is_inner and not t.startswith(HEAVY)]
    assert inner == [], f"{module} imports fwsens modules inside functions (line: module): {inner}"


def _shims() -> dict[str, str]:
    """Top-level re-export modules (``fwsens/metrics.py``): name -> the module they are."""
    found = {}
    for p in sorted(PACKAGE.glob("*.py")):
        tree = ast.parse(p.read_text())
        if any(isinstance(n, ast.Assign) and ast.unparse(n.targets[0]) == "sys.modules[__name__]" for n in tree.body):
            [imp] = [n for n in tree.body if isinstance(n, ast.ImportFrom) and n.module.startswith("fwsens")]
            found[f"fwsens.{p.stem}"] = f"{imp.module}.{imp.names[0].name}"
    return found


SHIMS = _shims()


def test_the_names_users_import_are_there():
    """Every module name of the docs and the README before the layers (the issue's list and more)."""
    assert {"fwsens.maneuvers", "fwsens.metrics", "fwsens.frequency", "fwsens.standards", "fwsens.identify",
            "fwsens.measurements", "fwsens.optimize", "fwsens.global_sensitivity", "fwsens.models",
            "fwsens.datasets", "fwsens.study", "fwsens.claims", "fwsens.plots", "fwsens.products",
            "fwsens.config", "fwsens.optimize_cli", "fwsens.cli"} <= set(SHIMS)


@pytest.mark.parametrize("name", sorted(SHIMS))
def test_a_re_export_module_is_the_moved_module(name):
    import importlib

    assert importlib.import_module(name) is importlib.import_module(SHIMS[name])
