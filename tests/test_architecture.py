"""The layout the code promises (model/__init__.py, docs/physics.md), checked on its source.

* model/ is layered: core -> dynamics -> integrate -> solver -> results -> analysis, and a
  module imports only from its own layer or the ones before it; no import circle anywhere in
  model/ or conefmu/ (imports inside functions count: a lazy import is still a circle);
* model/ knows nothing of FMI or of conefmu; conefmu/fmi/ (the pythonfmu plumbing) knows
  no physics; what the FMU ships (model/, conefmu/fmi/, conefmu/slaves/) never imports what
  it does not ship (the CLI, the build; the test helpers live in tests/support/);
* every function docs/physics.md names for an equation exists.
"""

from __future__ import annotations

import ast
import importlib
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("model", "conefmu")
MODEL_LAYERS = ("model._version", "model.core", "model.dynamics", "model.integrate",
                "model.solver", "model.results", "model.analysis")
NOT_SHIPPED = ("conefmu.cli", "conefmu.build")


def _modules() -> dict:
    out = {}
    for pkg in PACKAGES:
        for f in (ROOT / pkg).rglob("*.py"):
            parts = f.relative_to(ROOT).with_suffix("").parts
            name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
            out[name] = f
    return out


def _imports(name: str, path: Path, modules: dict) -> set:
    """The project modules `name` imports, at module level or inside functions."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                here = name.split(".") if path.name == "__init__.py" else name.split(".")[:-1]
                here = here[:len(here) - (node.level - 1)]
                base = ".".join(here + ([base] if base else []))
            # `from pkg import sub` imports the module pkg.sub, `from pkg import name` pkg
            targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in modules else base
                       for a in node.names]
        else:
            continue
        for t in targets:
            while t and t not in modules:
                t = t.rpartition(".")[0]
            # a module's parent packages are imported before it anyway: not an edge
            if t and t != name and not name.startswith(t + "."):
                found.add(t)
    return found


@pytest.fixture(scope="module")
def graph() -> dict:
    modules = _modules()
    return {name: _imports(name, path, modules) for name, path in modules.items()}


def _layer(name: str) -> int | None:
    for i, prefix in enumerate(MODEL_LAYERS):
        if name == prefix or name.startswith(prefix + "."):
            return i
    return None


def test_model_imports_only_its_own_or_lower_layers(graph):
    bad = []
    for name, deps in graph.items():
        mine = _layer(name)
        if mine is None:
            continue
        for d in deps:
            theirs = _layer(d)
            if theirs is None or theirs > mine:
                bad.append(f"{name} -> {d}")
    assert not bad, bad


def test_no_import_circles(graph):
    """Tarjan's strongly connected components: none may have more than one module."""
    index, low, stack, on, circles = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph[v]:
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
                circles.append(sorted(comp))

    for v in graph:
        if v not in index:
            visit(v)
    assert circles == []


def test_model_knows_no_fmi_and_the_plumbing_no_physics(graph):
    for name, path in _modules().items():
        text = path.read_text()
        if name.startswith("model"):
            assert not re.search(r"^\s*(import|from)\s+(conefmu|pythonfmu|fmpy)\b", text, re.M), \
                name
        if name.startswith("conefmu.fmi"):
            assert not any(d.startswith("model") for d in graph[name]), name


def test_what_the_fmu_ships_imports_nothing_it_does_not_ship(graph):
    shipped = [n for n in graph if n.startswith(("model", "conefmu.fmi", "conefmu.slaves"))
               or n == "conefmu"]
    bad = [f"{n} -> {d}" for n in shipped if not n.startswith(NOT_SHIPPED)
           for d in graph[n] if d.startswith(NOT_SHIPPED)]
    assert not bad, bad


def test_every_function_named_in_physics_md_exists():
    """docs/physics.md maps equation numbers to `module.function` names in backticks."""
    text = (ROOT / "docs" / "physics.md").read_text()
    names = set(re.findall(r"`((?:model)\.[a-z_.]+\.[A-Za-z_]+)`", text))
    assert len(names) >= 25, names
    missing = []
    for full in sorted(names):
        module, _, attr = full.rpartition(".")
        obj = None
        while module:
            try:
                obj = importlib.import_module(module)
                break
            except ImportError:
                module, _, outer = module.rpartition(".")
                attr = f"{outer}.{attr}"
        for part in attr.split("."):
            obj = getattr(obj, part, None)
        if obj is None:
            missing.append(full)
    assert not missing, missing
