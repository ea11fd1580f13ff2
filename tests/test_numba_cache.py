"""numba's on-disk cache and kernels compiled from more than one file (core.numba_cache): every
cached kernel of the project whose compiled code reaches @njit functions or global constants
(numba compiles a global's value in) of another module is keyed on the digest of those modules,
so editing that file recompiles it; the scan that says so finds such uses and flags a kernel
without the key; and the premise holds on the installed numba (a cached closure over the digest
of its callees' sources is reused while they are unchanged and recompiled when one changes; a
plain cached kernel keeps the callee's old code)."""

from __future__ import annotations

import ast
import functools
import importlib
import os
import pkgutil
import subprocess
import sys
import types
from pathlib import Path

import pytest
from numba.core.caching import FunctionCache
from numba.core.registry import CPUDispatcher

import core
import sim
from core.attitude import kernels as attitude_kernels
from core.gnss.ambiguity import _kernels_constrained
from core.numba_cache import sources_digest

REPO = Path(__file__).resolve().parent.parent


def _names(code: types.CodeType) -> set[str]:
    out = set(code.co_names)
    for c in code.co_consts:
        if isinstance(c, types.CodeType):
            out |= _names(c)
    return out


@functools.cache
def _imported_names(module_name: str) -> dict[str, str]:
    """``from X import name`` in a module's source: name -> X."""
    tree = ast.parse(Path(sys.modules[module_name].__file__).read_text())
    return {a.asname or a.name: node.module for node in ast.walk(tree)
            if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module for a in node.names}


def _uses(f) -> tuple[list, set[str]]:
    """What a kernel's Python source refers to: the @njit dispatchers (globals, attributes of
    imported modules, closure variables) and the project modules its other globals come from."""
    names = _names(f.__code__)
    g = f.__globals__
    imported = _imported_names(f.__module__)
    callees, modules = [], set()
    for n in names:
        o = g.get(n)
        if isinstance(o, CPUDispatcher):
            callees.append(o)
        elif isinstance(o, types.ModuleType):
            for attr in names:
                v = getattr(o, attr, None)
                if isinstance(v, CPUDispatcher):
                    callees.append(v)
                elif v is not None and not callable(v) and not isinstance(v, types.ModuleType):
                    modules.add(o.__name__)            # a constant read as module.NAME
        elif n in g and n in imported and not callable(o):
            modules.add(imported[n])                   # a constant imported by name
    for cell in f.__closure__ or ():
        try:
            o = cell.cell_contents
        except ValueError:                             # an empty cell
            continue
        if isinstance(o, CPUDispatcher):
            callees.append(o)
    return callees, {m for m in modules if m.split(".")[0] in ("core", "sim")}


def reached_modules(dispatcher) -> set[str]:
    """The modules a kernel's compiled code is made of, transitively: those of the @njit
    functions it reaches and of the global constants they read."""
    seen, mods, stack = set(), set(), [dispatcher]
    while stack:
        d = stack.pop()
        if id(d) in seen:
            continue
        seen.add(id(d))
        mods.add(d.py_func.__module__)
        callees, constants = _uses(d.py_func)
        mods |= constants
        stack += callees
    return mods


def cached_kernels(module) -> list:
    return [d for d in vars(module).values() if isinstance(d, CPUDispatcher)
            and isinstance(d._cache, FunctionCache) and d.py_func.__module__ == module.__name__]


def key_problems(module) -> list[str]:
    """Cached kernels of ``module`` that reach other modules' code without being keyed on it."""
    out = []
    for d in cached_kernels(module):
        foreign = reached_modules(d) - {module.__name__}
        if not foreign:
            continue                            # numba's own key (this file) is right
        listed = {m.__name__ for m in getattr(module, "KERNEL_MODULES", ())}
        closure = [c.cell_contents for c in d.py_func.__closure__ or ()]
        if not foreign <= listed:
            out.append(f"{module.__name__}.{d.__name__} reaches {sorted(foreign - listed)}, not in KERNEL_MODULES")
        elif sources_digest(module.KERNEL_MODULES) not in closure:
            out.append(f"{module.__name__}.{d.__name__} is not keyed on the digest of KERNEL_MODULES")
    return out


def project_modules():
    for pkg in (core, sim):
        for info in pkgutil.walk_packages(pkg.__path__, pkg.__name__ + "."):
            yield importlib.import_module(info.name)


def test_every_cached_kernel_is_keyed_on_the_files_it_is_compiled_from():
    modules = list(project_modules())
    problems = [p for m in modules for p in key_problems(m)]
    assert not problems, problems
    multi = {f"{m.__name__}.{d.__name__}": sorted(reached_modules(d) - {m.__name__})
             for m in modules for d in cached_kernels(m) if reached_modules(d) - {m.__name__}}
    print(f"\ncached kernels compiled from other modules too: {multi}")
    # the scan sees the calls it is about: the attitude entry points reach core.rotation, the
    # Extended LAMBDA the ILS kernels of _kernels
    assert {"core.rotation", "core.attitude.layout"} <= reached_modules(attitude_kernels.step_kernel)
    assert "core.gnss.ambiguity._kernels" in reached_modules(_kernels_constrained.constrained_kernel)
    assert multi.keys() >= {"core.attitude.kernels.step_kernel",
                            "core.gnss.ambiguity._kernels_constrained.constrained_kernel"}


def test_the_scan_flags_a_cached_kernel_calling_another_file_without_the_key(tmp_path, monkeypatch):
    pkg = tmp_path / "unkeyed"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "entry.py").write_text(
        "from numba import njit\n"
        "from core.constants import C_MPS\n"
        "from core.rotation import wrap_pi\n"
        "@njit(cache=True)\n"
        "def k(x):\n"
        "    return wrap_pi(x)\n"
        "@njit(cache=True)\n"
        "def local(x):\n"
        "    return k(x) + 1.0\n"
        "@njit(cache=True)\n"
        "def c(x):\n"
        "    return x / C_MPS\n"
        "@njit(cache=True)\n"
        "def alone(x):\n"
        "    return x + 1.0\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "cache"))
    mod = importlib.import_module("unkeyed.entry")
    assert key_problems(mod) == ["unkeyed.entry.k reaches ['core.rotation'], not in KERNEL_MODULES",
                                 "unkeyed.entry.local reaches ['core.rotation'], not in KERNEL_MODULES",
                                 "unkeyed.entry.c reaches ['core.constants'], not in KERNEL_MODULES"]
    mod.KERNEL_MODULES = (sys.modules["core.rotation"], sys.modules["core.constants"])
    assert key_problems(mod) == [f"unkeyed.entry.{k} is not keyed on the digest of KERNEL_MODULES"
                                 for k in ("k", "local", "c")]


@pytest.mark.parametrize("keyed", [True, False])
def test_a_changed_callee_module_recompiles_only_a_keyed_entry_point(tmp_path, keyed):
    pkg = tmp_path / "keyed"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "callee.py").write_text("from numba import njit\n\n@njit\ndef h(x):\n    return 2.0 * x\n")
    body = ("def _make(digest):\n"
            "    @njit(cache=True)\n"
            "    def k(x):\n"
            "        digest\n"
            "        return h(x)\n"
            "    return k\n"
            "k = _make(sources_digest((callee,)))\n") if keyed else \
           ("@njit(cache=True)\n"
            "def k(x):\n"
            "    return h(x)\n")
    (pkg / "entry.py").write_text("from numba import njit\nfrom core.numba_cache import sources_digest\n"
                                  "from keyed import callee\nfrom keyed.callee import h\n" + body)
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(tmp_path), str(REPO)]),
               NUMBA_CACHE_DIR=str(tmp_path / "cache"), PYTHONDONTWRITEBYTECODE="1")
    code = "from keyed.entry import k; print(k(3.0), k.stats.cache_hits[(k.signatures[0])])"

    def run():
        out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                             timeout=300)
        assert out.returncode == 0, out.stderr
        value, hits = out.stdout.split()
        return float(value), int(hits)

    assert run() == (6.0, 0)                          # compiled
    assert run() == (6.0, 1)                          # from the cache
    (pkg / "callee.py").write_text("from numba import njit\n\n@njit\ndef h(x):\n    return x + 10.0\n")
    if keyed:
        assert run() == (13.0, 0)                     # the callee changed: compiled again
        assert run() == (13.0, 1)
    else:
        assert run() == (6.0, 1)                      # numba's own key: the stale machine code
