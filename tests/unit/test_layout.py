"""The layout's promises, checked on the source: no import cycle in ``companion/``, the
simulated autopilot off the product path, no function-local imports but of optional
extras, and a first docstring line on every module saying what it is."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import ROOT

COMPANION = ROOT / "companion"
# optional extras: imported where they are needed, so that the rest works without them
OPTIONAL = {"mavsdk", "can", "dronecan", "dask", "matplotlib", "pyulog", "numba"}
# our own modules that cannot be imported without an optional extra
NEEDS_EXTRA = {"companion.io.can_reference", "companion.io.mavsdk_transport"}
PRODUCT = ("companion.apps.run", "companion.apps.replay", "companion.api")


def _modules() -> dict[str, Path]:
    out = {}
    for p in sorted(COMPANION.rglob("*.py")):
        parts = p.relative_to(ROOT).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        out[name] = p
    return out


MODULES = _modules()


def _resolve(name: str) -> str | None:
    """The companion module an import names (a package for ``from pkg import name``)."""
    while name and name not in MODULES:
        name = name.rpartition(".")[0]
    return name or None


def _is_type_checking(node: ast.If) -> bool:
    return isinstance(node.test, ast.Name) and node.test.id == "TYPE_CHECKING"


def _imports(tree: ast.Module) -> tuple[set[str], list[tuple[int, str]]]:
    """(companion modules imported at module level, (line, module) of every import inside
    a function)."""
    top: set[str] = set()
    local: list[tuple[int, str]] = []

    def names(node: ast.Import | ast.ImportFrom) -> list[str]:
        if isinstance(node, ast.Import):
            return [a.name for a in node.names]
        base = node.module or ""
        return [f"{base}.{a.name}" for a in node.names] or [base]

    def visit(node: ast.AST, in_function: bool) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.If) and _is_type_checking(child):
                continue
            if isinstance(child, ast.Import | ast.ImportFrom):
                for n in names(child):
                    if in_function:
                        local.append((child.lineno, n))
                    elif n.startswith("companion"):
                        mod = _resolve(n)
                        if mod is not None:
                            top.add(mod)
            visit(child, in_function or isinstance(
                child, ast.FunctionDef | ast.AsyncFunctionDef | ast.Lambda))

    visit(tree, False)
    return top, local


TREES = {name: ast.parse(p.read_text(encoding="utf-8")) for name, p in MODULES.items()}
IMPORTS = {name: _imports(tree) for name, tree in TREES.items()}


def test_no_import_cycle() -> None:
    graph = {name: {m for m in IMPORTS[name][0] if m != name} for name in MODULES}
    state: dict[str, int] = {}  # 1: on the path, 2: done
    path: list[str] = []

    def visit(n: str) -> None:
        state[n] = 1
        path.append(n)
        for m in sorted(graph[n]):
            if state.get(m) == 1:
                cycle = [*path[path.index(m):], m]
                pytest.fail("import cycle: " + " -> ".join(cycle))
            if m not in state:
                visit(m)
        path.pop()
        state[n] = 2

    for name in sorted(graph):
        if name not in state:
            visit(name)


def test_function_local_imports_only_of_optional_extras() -> None:
    bad = []
    for name, (_, local) in IMPORTS.items():
        for line, mod in local:
            if mod.split(".")[0] in OPTIONAL or _resolve(mod) in NEEDS_EXTRA:
                continue
            bad.append(f"{MODULES[name].relative_to(ROOT)}:{line} imports {mod}")
    assert not bad, "\n".join(bad)


def test_every_module_says_what_it_is() -> None:
    missing = [str(MODULES[name].relative_to(ROOT)) for name, tree in TREES.items()
               if not (ast.get_docstring(tree) or "").strip().splitlines()[:1]]
    assert not missing, f"modules without a docstring: {missing}"


def test_the_product_path_does_not_import_the_simulator() -> None:
    code = ("import sys, " + ", ".join(PRODUCT) + "; "
            "print(','.join(m for m in sys.modules if m.startswith('companion.simulated')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         cwd=ROOT, timeout=60, check=True)
    assert out.stdout.strip() == ""
