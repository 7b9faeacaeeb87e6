"""Layers import only downwards, and the project's modules import each other in no circle.

From the bottom: the stream library ``memix_stream`` and the model ``latentmem`` (neither knows
memix), the core ``memix`` (with ``memix.envs`` and ``memix.stream_plugin`` on top of the stream
library), ``memix.evaluation``, then the backbone plugins ``memix_cut3r`` and
``memix_latentmem``. CUT3R's model package ``memix_cut3r.model`` is model code: memix-free.

Each layer is imported, module by module, in a fresh interpreter whose import system refuses
the packages above it, so an upward import at module level fails here. Imports inside
functions run later; the circle check reads every import statement (module and function level)
from the sources.
"""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SOURCES = {
    "memix": ROOT / "memix",
    "memix_stream": ROOT / "memix_stream",
    "memix_cut3r": ROOT / "plugins/memix-plugin-cut3r/src/memix_cut3r",
    "memix_latentmem": ROOT / "plugins/memix-plugin-latentmem/src/memix_latentmem",
    "latentmem": ROOT / "plugins/latentmem/src/latentmem",
}
PLUGINS = ["memix_cut3r", "memix_latentmem"]

# (layer: packages whose modules are imported, excluded sub-packages, blocked packages)
LAYERS = {
    "memix_stream": (["memix_stream"], [], ["memix", "latentmem", *PLUGINS]),
    "latentmem": (["latentmem"], [], ["memix", "memix_stream", *PLUGINS]),
    "memix_cut3r.model": (["memix_cut3r.model"], [], ["memix", "memix_stream", "latentmem"]),
    "memix core": (["memix"], ["memix.evaluation"], ["memix.evaluation", "latentmem", *PLUGINS]),
    "memix.evaluation": (["memix.evaluation"], [], ["latentmem", *PLUGINS]),
}

_CHILD = r"""
import importlib, importlib.abc, json, pkgutil, sys

packages, excluded, blocked = json.loads(sys.argv[1])

class Blocker(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        for b in blocked:
            if name == b or name.startswith(b + "."):
                raise ImportError(f"upward import of {name!r} (layer blocks {b!r})")
        return None

sys.meta_path.insert(0, Blocker())
names = []
for pkg in packages:
    mod = importlib.import_module(pkg)
    names.append(pkg)
    for info in pkgutil.walk_packages(mod.__path__, pkg + "."):
        skip = info.name.endswith(".__main__")  # running it would start the CLI
        if not skip and not any(info.name == e or info.name.startswith(e + ".") for e in excluded):
            names.append(info.name)
failures = []
for name in names:
    try:
        importlib.import_module(name)
    except ImportError as exc:
        failures.append(f"{name}: {exc}")
print("\n".join(failures))
print(f"imported {len(names) - len(failures)} modules")
sys.exit(1 if failures else 0)
"""


@pytest.mark.parametrize("layer", list(LAYERS))
def test_a_layer_imports_with_the_layers_above_it_blocked(layer):
    packages, excluded, blocked = LAYERS[layer]
    proc = subprocess.run(
        [sys.executable, "-c", _CHILD, json.dumps([packages, excluded, blocked])],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, f"{layer} imports upwards:\n{proc.stdout}{proc.stderr[-3000:]}"
    assert "imported" in proc.stdout


def test_the_blocker_catches_an_upward_import(tmp_path):
    """The check itself can fail: a stream-library module importing memix is caught."""
    pkg = tmp_path / "lowlayer"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "bad.py").write_text("import memix.policy\n")
    proc = subprocess.run(
        [sys.executable, "-c", _CHILD, json.dumps([["lowlayer"], [], ["memix"]])],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        env={"PYTHONPATH": str(tmp_path)},
        timeout=120,
    )
    assert proc.returncode == 1 and "lowlayer.bad: upward import of 'memix'" in proc.stdout


def _modules() -> dict[str, Path]:
    mods = {}
    for pkg, folder in SOURCES.items():
        for f in folder.rglob("*.py"):
            parts = [pkg, *f.relative_to(folder).with_suffix("").parts]
            mods[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = f
    return mods


def import_graph() -> dict[str, set[str]]:
    """{module: project modules it imports anywhere in its source}. Importing a module's own
    parent packages is not an edge (Python does that for every module)."""
    mods = _modules()

    def owner(name: str) -> str | None:
        while name and name not in mods:
            name = name.rpartition(".")[0]
        return name or None

    graph: dict[str, set[str]] = {m: set() for m in mods}
    for mod, path in mods.items():
        is_pkg = path.name == "__init__.py"
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    here = mod.split(".") if is_pkg else mod.split(".")[:-1]
                    here = here[: len(here) - (node.level - 1)]
                    base = ".".join([*here, *([node.module] if node.module else [])])
                targets = [base, *(f"{base}.{a.name}" for a in node.names)]
            else:
                continue
            for target in targets:
                dep = owner(target)
                if dep and dep != mod and not mod.startswith(dep + "."):
                    graph[mod].add(dep)
    return graph


def import_cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    cycles: list[list[str]] = []
    for root in graph:
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = len(index)
        stack.append(root)
        on_stack.add(root)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is not None:
                if child not in index:
                    index[child] = low[child] = len(index)
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(graph[child]))))
                elif child in on_stack:
                    low[node] = min(low[node], index[child])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[node])
            if low[node] == index[node]:
                comp = []
                while True:
                    member = stack.pop()
                    on_stack.discard(member)
                    comp.append(member)
                    if member == node:
                        break
                if len(comp) > 1:
                    cycles.append(sorted(comp))
    return cycles


def test_no_import_circles():
    cycles = import_cycles(import_graph())
    assert not cycles, "import circles: " + "; ".join(" <-> ".join(c) for c in cycles)


def test_the_circle_check_finds_a_circle():
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}
    assert import_cycles(graph) == [["a", "b", "c"]]


@pytest.mark.parametrize("layer", ["memix_stream", "latentmem", "memix_cut3r.model"])
def test_no_import_statement_reaches_upwards(layer):
    """Function-level imports run only when a command does, so the fresh-interpreter check
    above misses them; the sources must not name a layer above either."""
    packages, _, blocked = LAYERS[layer]
    graph = import_graph()
    upward = sorted(
        f"{mod} -> {dep}"
        for mod, deps in graph.items()
        if any(mod == p or mod.startswith(p + ".") for p in packages)
        for dep in deps
        if any(dep == b or dep.startswith(b + ".") for b in blocked)
    )
    assert not upward, f"{layer} imports upwards: " + "; ".join(upward)
