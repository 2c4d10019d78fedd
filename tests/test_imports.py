"""The package's import graph: no cycles, every module importable on its own, a light top level.

The cycle check reads every ``import`` of the package's own modules, deferred ones inside functions
included (a deferred import is how a cycle hides), and looks for strongly connected components.
"""

from __future__ import annotations

import ast
import json
import subprocess
import sys
import textwrap
from pathlib import Path

import frugal_jax

PACKAGE = Path(frugal_jax.__file__).parent

HEAVY = ("jax", "trimesh", "embreex", "manifold3d", "pymeshlab", "xatlas", "fast_simplification", "matplotlib")


def package_modules() -> dict[str, tuple[Path, bool]]:
    """Dotted module name -> (file, is a package's ``__init__``)."""
    out = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
        is_pkg = parts[-1] == "__init__"
        out[".".join(parts[:-1] if is_pkg else parts)] = (path, is_pkg)
    return out


def import_graph(modules: dict) -> dict[str, set[str]]:
    """Module -> the package's modules it imports anywhere in its file (``from x import name`` of a
    submodule counts as that submodule, of any other name as ``x``)."""
    graph = {}
    for name, (path, is_pkg) in modules.items():
        here = name.split(".") if is_pkg else name.split(".")[:-1]
        deps = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom):
                base = here[:len(here) - node.level + 1] if node.level else []
                target = ".".join(base + (node.module.split(".") if node.module else []))
                for alias in node.names:
                    sub = f"{target}.{alias.name}"
                    deps.add(sub if sub in modules else target)
            elif isinstance(node, ast.Import):
                deps.update(a.name for a in node.names)
        graph[name] = {d for d in deps if d in modules and d != name}
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan's algorithm, iterative)."""
    index, low, on_stack, stack, found = {}, {}, set(), [], []
    counter = 0
    for root in graph:
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = counter
        counter += 1
        stack.append(root)
        on_stack.add(root)
        while work:
            v, children = work[-1]
            child = next(children, None)
            if child is not None:
                if child not in index:
                    index[child] = low[child] = counter
                    counter += 1
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(graph[child]))))
                elif child in on_stack:
                    low[v] = min(low[v], index[child])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[v])
            if low[v] == index[v]:
                component = []
                while True:
                    w = stack.pop()
                    on_stack.discard(w)
                    component.append(w)
                    if w == v:
                        break
                if len(component) > 1:
                    found.append(sorted(component))
    return found


def test_cycle_finder_finds_a_planted_cycle():
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}, "e": set()}
    assert cycles(graph) == [["a", "b", "c"]]
    assert cycles({"a": {"b"}, "b": set()}) == []


def test_the_graph_reads_relative_imports():
    graph = import_graph(package_modules())
    # known edges of the package, one of each kind: "from ..x import name", "from . import module"
    assert "frugal_jax.methods.tensorf" in graph["frugal_jax.methods.frugalnerf"]
    assert "frugal_jax.cameras" in graph["frugal_jax.runs"]
    assert "frugal_jax.io" in graph["frugal_jax.runs"]


def test_no_import_cycles():
    found = cycles(import_graph(package_modules()))
    assert found == [], "import cycles: " + "; ".join(" <-> ".join(c) for c in found)


def _run(code: str) -> str:
    done = subprocess.run([sys.executable, "-c", textwrap.dedent(code)], capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    return done.stdout


def test_top_level_import_loads_no_heavy_library():
    out = _run(f"""
        import json, sys
        import frugal_jax
        print(json.dumps([m for m in {HEAVY!r} if m in sys.modules]))
    """)
    assert json.loads(out) == []


def test_every_module_imports_in_a_fresh_process():
    """Each module is imported first in a process of its own (forked from one that loaded only
    third-party packages, so no module of the package is there before it)."""
    names = sorted(package_modules())
    out = _run(f"""
        import importlib, json, os, sys, traceback
        import numpy, scipy, equinox, optax, trimesh  # third-party only: the children share their import
        failures = {{}}
        for name in {names!r}:
            r, w = os.pipe()
            pid = os.fork()
            if pid == 0:
                os.close(r)
                try:
                    importlib.import_module(name)
                    msg = ""
                except BaseException:
                    msg = traceback.format_exc(limit=4)
                os.write(w, msg.encode())
                os._exit(0)
            os.close(w)
            with os.fdopen(r) as f:
                msg = f.read()
            os.waitpid(pid, 0)
            if msg:
                failures[name] = msg
        print(json.dumps(failures))
    """)
    assert json.loads(out) == {}
