"""The layering of DESIGN.md, checked on every import of the project: at module level, inside
functions, and modules named by string (registry tables, ``importlib.import_module``).

    analysis -> sim -> service -> drivers -> core        (an arrow: "may import")

A module may import its own layer and the layers below it, never one above. ``core`` is pure
computation: it opens no port, starts no thread and knows no zenoh; ``drivers`` know their ports,
not the daemon. There is no import cycle between modules, and a function-level import is kept
only for an optional, heavy third-party package (listed below with the reason), never to hide a
dependency of the project.
"""

from __future__ import annotations

import ast
import re
import tomllib
from pathlib import Path

import pytest

from service import cli

REPO = Path(__file__).resolve().parent.parent
LAYERS = {"core": 0, "drivers": 1, "service": 2, "sim": 3, "analysis": 4}
# what core may not import (DESIGN.md: core knows no threads, ports, zenoh or simulator)
CORE_FORBIDDEN = {"threading", "serial", "can", "zenoh", "socket", "subprocess", "multiprocessing",
                  "asyncio", "os", "pty", "select", "signal"}
DRIVERS_FORBIDDEN = {"zenoh"}
# third-party packages a function may import for itself, and why
LOCAL_IMPORT_OK = {
    "matplotlib": "plots only (--plot); heavy, and the backend is chosen before pyplot loads",
    "imufusion": "peer filter for the BROAD comparison; a test-only dependency",
    "ahrs": "peer filters for the BROAD comparison; a test-only dependency",
    "h5py": "reads the BROAD trials; a test-only dependency",
    "cssrlib": "the reference LAMBDA in the benchmark; a test-only dependency",
}
MODULE_STRING = re.compile(r"^(core|drivers|service|sim|analysis)(\.[A-Za-z_]\w*)*(:[A-Za-z_]\w*)?$")


def _modules() -> dict[str, Path]:
    out = {}
    for top in LAYERS:
        for f in (REPO / top).rglob("*.py"):
            parts = f.relative_to(REPO).with_suffix("").parts
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join(parts)] = f
    return out


MODULES = _modules()


def _resolve(name: str) -> str | None:
    """The project module a dotted name refers to (a module, or the package holding a name)."""
    while name:
        if name in MODULES:
            return name
        name = name.rpartition(".")[0]
    return None


def _imports(mod: str, path: Path):
    """(line, target module, how) for every project or third-party import of ``mod``; how is
    'top', 'function' or 'string'."""
    tree = ast.parse(path.read_text(), str(path))
    is_pkg = path.name == "__init__.py"
    in_function: set[int] = set()
    for fn in ast.walk(tree):
        if isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)):
            for d in ast.walk(fn):
                in_function.add(id(d))
    for node in ast.walk(tree):
        how = "function" if id(node) in in_function else "top"
        if isinstance(node, ast.Import):
            for a in node.names:
                yield node.lineno, a.name, how
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = mod.split(".") if is_pkg else mod.split(".")[:-1]
                base = base[:len(base) - node.level + 1]
                stem = ".".join(base + ([node.module] if node.module else []))
            else:
                stem = node.module
            for a in node.names:
                sub = f"{stem}.{a.name}"
                yield node.lineno, sub if sub in MODULES else stem, how
        elif isinstance(node, ast.Constant) and isinstance(node.value, str) and MODULE_STRING.match(node.value):
            name = node.value.split(":")[0]
            if _resolve(name) is not None and "." in name:
                yield node.lineno, name, "string"


ALL = [(mod, line, target, how) for mod, path in sorted(MODULES.items())
       for line, target, how in _imports(mod, path)]


def test_the_scan_finds_every_kind_of_import():
    # GIVEN the project's own tables, the scan must see imports by string and inside functions
    hows = {how for *_, how in ALL}
    assert {"top", "string"} <= hows
    assert any(t == "core.gnss.fusion_params" and how == "string" for _, _, t, how in ALL)   # [fusion]
    assert len(MODULES) > 80


def test_no_import_runs_up_the_layers():
    bad = []
    for mod, line, target, how in ALL:
        tgt = _resolve(target)
        if tgt is None:
            continue
        if LAYERS[tgt.split(".")[0]] > LAYERS[mod.split(".")[0]]:
            bad.append(f"{MODULES[mod].relative_to(REPO)}:{line}: {mod} -> {tgt} ({how})")
    assert not bad, "imports against the layering (analysis -> sim -> service -> drivers -> core):\n" + "\n".join(bad)


@pytest.mark.parametrize("layer, forbidden", [("core", CORE_FORBIDDEN), ("drivers", DRIVERS_FORBIDDEN)])
def test_pure_layers_stay_pure(layer, forbidden):
    bad = [f"{MODULES[m].relative_to(REPO)}:{line}: {t}" for m, line, t, _ in ALL
           if m.split(".")[0] == layer and t.split(".")[0] in forbidden]
    assert not bad, f"{layer} imports what it must not know:\n" + "\n".join(bad)


def test_function_level_imports_only_for_optional_heavy_packages():
    bad = [f"{MODULES[m].relative_to(REPO)}:{line}: {t}" for m, line, t, how in ALL
           if how == "function" and t.split(".")[0] not in LOCAL_IMPORT_OK]
    assert not bad, "imports hidden inside functions (move them to the module top):\n" + "\n".join(bad)


def test_no_import_cycle():
    graph: dict[str, set[str]] = {m: set() for m in MODULES}
    for mod, _, target, how in ALL:
        tgt = _resolve(target)
        if tgt is not None and tgt != mod and how != "string":
            graph[mod].add(tgt)
    # a package's __init__ is imported before any of its submodules: an edge to it from inside
    # the package is real, so nothing is exempt. Tarjan's strongly connected components:
    index, low, stack, on, cycles, counter = {}, {}, [], set(), [], [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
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
                cycles.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    assert not cycles, f"import cycles: {cycles}"


def test_every_command_is_registered_and_loads():
    # The dispatcher (service/cli.py) names no module; pyproject.toml registers them. Every
    # command with a help line is registered, and each loads with its two functions.
    declared = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["entry-points"][cli.GROUP]
    assert set(declared) == set(cli.HELP)
    found = cli.commands()
    assert list(found) == list(cli.HELP)
    for name, ep in found.items():
        assert ep.value == declared[name]
        module = ep.load()
        assert callable(module.add_arguments) and callable(module.main), name
