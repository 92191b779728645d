"""The engine's dependency graph is in its modules' top-level imports (docs/architecture.md).

An import inside a function hides an edge of that graph, so each one must be on a short list with its
reason: a heavy import only a few callers need (matplotlib, which pyplot also needs the Agg backend
chosen for first) or a dependency that is optional. The design and FEM packages' remaining ones are
listed apart, as work to do. And because top-level imports are where a cycle would bite, every engine
module must import on its own, first, in a fresh process.
"""

from __future__ import annotations

import ast
import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
ENGINE = REPO / "worker" / "engine"

PYPLOT = "pyplot needs the Agg backend chosen first, and only renders pay its 0.4 s import"
DRAWING = "only renders pay for matplotlib's Figure and artists (0.3 s to import)"

# (module, imported module or package): why the import stays inside a function.
ALLOWED = {
    ("worker.engine.demo.render", "matplotlib"): PYPLOT,
    ("worker.engine.design.record", "matplotlib"): PYPLOT,
    ("worker.engine.materials.plot", "matplotlib"): PYPLOT,
    ("worker.engine.evaluate.render", "matplotlib"): DRAWING,
    ("worker.engine.head.propose_io", "matplotlib"): DRAWING,
    ("worker.engine.fem.linear_solver", "sksparse"): "optional, no requirement: CHOLMOD only where installed",
    ("worker.engine.fem.linear_solver", "pypardiso"): "the last resort for finding MKL (0.5 s to import)",
}


def module_name(path: Path) -> str:
    parts = list(path.relative_to(REPO).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def engine_modules() -> dict[str, Path]:
    return {module_name(path): path for path in sorted(ENGINE.rglob("*.py"))}


def function_local_imports(path: Path) -> list[tuple[int, str]]:
    name = module_name(path)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    return imports_in_functions(path.read_text(), package)


def imports_in_functions(source: str, package: str) -> list[tuple[int, str]]:
    """(line, absolute module name) of each import in `source` (a module of `package`) whose nearest
    enclosing scope is a function; `from a import b` names `a`."""
    found: list[tuple[int, str]] = []

    def visit(node: ast.AST, in_function: bool) -> None:
        for child in ast.iter_child_nodes(node):
            if in_function and isinstance(child, ast.Import):
                found.extend((child.lineno, alias.name) for alias in child.names)
            elif in_function and isinstance(child, ast.ImportFrom):
                base = child.module or ""
                if child.level:
                    anchor = package.split(".")[: len(package.split(".")) - (child.level - 1)]
                    base = ".".join([*anchor, base] if base else anchor)
                found.append((child.lineno, base))
            visit(child, in_function or isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef)))

    visit(ast.parse(source), False)
    return found


def allowance(module: str, imported: str) -> tuple[str, str] | None:
    """The allow-list key that covers `imported` in `module` (a listed package covers its modules)."""
    for key in ALLOWED:
        if key[0] == module and (imported == key[1] or imported.startswith(key[1] + ".")):
            return key
    return None


def test_function_local_imports_are_only_the_listed_ones() -> None:
    unlisted, used = [], set()
    for module, path in engine_modules().items():
        for line, imported in function_local_imports(path):
            key = allowance(module, imported)
            if key is None:
                unlisted.append(f"{path.relative_to(REPO)}:{line}: {imported}")
            else:
                used.add(key)
    assert not unlisted, (
        "function-local imports in the engine (move them to the module's top, or list them with the "
        f"reason in {Path(__file__).name}): {unlisted}"
    )
    stale = sorted(set(ALLOWED) - used)
    assert not stale, f"allow-list entries that match no function-local import any more: {stale}"


def test_the_scan_finds_function_local_imports() -> None:
    """The check's own oracle: a module-level import, a nested function's and a relative one."""
    source = (
        "import os\n"
        "def outer():\n"
        "    import json\n"
        "    def inner():\n"
        "        from .sibling import name\n"
        "class Holder:\n"
        "    def method(self):\n"
        "        from os import path\n"
    )
    found = imports_in_functions(source, "worker.engine.geometry")
    assert found == [(3, "json"), (5, "worker.engine.geometry.sibling"), (8, "os")]


@pytest.mark.slow
def test_every_engine_module_imports_on_its_own() -> None:
    """Import each engine module first, with no other engine module loaded (third-party ones stay
    loaded: a cycle can only run through the engine), so no import order hides a cycle."""
    probe = (
        "import importlib, sys\n"
        "failed = []\n"
        "for name in sys.argv[1:]:\n"
        "    for loaded in [m for m in sys.modules if m.split('.')[:2] == ['worker', 'engine']]:\n"
        "        del sys.modules[loaded]\n"
        "    try:\n"
        "        importlib.import_module(name)\n"
        "    except Exception as error:\n"
        "        failed.append(f'{name}: {type(error).__name__}: {error}')\n"
        "print('\\n'.join(failed))\n"
    )
    result = subprocess.run(
        [sys.executable, "-c", probe, *engine_modules()],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=600,
        env={**os.environ, "PYTHONPATH": str(REPO)},
    )
    assert result.returncode == 0, result.stderr[-2000:]
    assert result.stdout.strip() == "", f"engine modules that do not import on their own:\n{result.stdout}"
