"""The service's layers import one way (docs/architecture.md): the backend owns the job model and its
lifecycle and never imports the Celery glue (`worker.tasks`, `worker.celery_app`); the glue imports
the backend; the gateway imports nothing of `worker`; no service module imports itself back through
another. Checked on the source's import statements (function-local ones too, so a deferred import
cannot hide an upward edge), and once by importing the API in a fresh interpreter."""

from __future__ import annotations

import ast
import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
SERVICE_PACKAGES = ("backend", "worker/tasks", "worker/celery_app.py", "hardware_gateway")
GLUE = ("worker.tasks", "worker.celery_app")


def module_name(path: Path) -> str:
    parts = list(path.relative_to(REPO).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def service_modules() -> dict[str, Path]:
    found: dict[str, Path] = {}
    for entry in SERVICE_PACKAGES:
        root = REPO / entry
        for path in [root] if root.is_file() else sorted(root.rglob("*.py")):
            if "migrations" not in path.parts:
                found[module_name(path)] = path
    return found


def imports_of(path: Path, known: set[str]) -> set[str]:
    """Every module `path` imports, anywhere in it; `from a import b` names `a.b` when that is a
    module of `known`, else `a`."""
    tree = ast.parse(path.read_text(), filename=str(path))
    package = module_name(path) if path.name == "__init__.py" else module_name(path).rpartition(".")[0]
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                base = ".".join([*anchor, base] if base else anchor)
            for alias in node.names:
                names.add(f"{base}.{alias.name}" if f"{base}.{alias.name}" in known else base)
    return names


def graph() -> dict[str, set[str]]:
    modules = service_modules()
    known = set(modules)
    return {name: imports_of(path, known) for name, path in modules.items()}


def is_under(name: str, prefixes: tuple[str, ...]) -> bool:
    return any(name == prefix or name.startswith(prefix + ".") for prefix in prefixes)


def test_the_backend_never_imports_the_celery_glue() -> None:
    upward = {
        (module, target)
        for module, targets in graph().items()
        if is_under(module, ("backend",))
        for target in targets
        if is_under(target, GLUE)
    }
    assert not upward, f"backend modules importing the Celery glue: {sorted(upward)}"


def test_the_gateway_imports_nothing_of_the_worker() -> None:
    upward = {
        (module, target)
        for module, targets in graph().items()
        if is_under(module, ("hardware_gateway",))
        for target in targets
        if is_under(target, ("worker",))
    }
    assert not upward, f"hardware_gateway modules importing worker: {sorted(upward)}"


def test_no_service_module_imports_itself_back() -> None:
    imports = graph()
    edges = {module: targets & set(imports) for module, targets in imports.items()}
    cycles = [cycle for cycle in strongly_connected(edges) if len(cycle) > 1]
    assert not cycles, f"import cycles: {cycles}"


def strongly_connected(edges: dict[str, set[str]]) -> list[list[str]]:
    """Tarjan's strongly connected components of the directed graph `edges`."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    components: list[list[str]] = []

    def visit(node: str) -> None:
        index[node] = low[node] = len(index)
        stack.append(node)
        on_stack.add(node)
        for target in sorted(edges.get(node, ())):
            if target not in index:
                visit(target)
                low[node] = min(low[node], low[target])
            elif target in on_stack:
                low[node] = min(low[node], index[target])
        if low[node] == index[node]:
            component = []
            while True:
                member = stack.pop()
                on_stack.discard(member)
                component.append(member)
                if member == node:
                    break
            components.append(sorted(component))

    for node in sorted(edges):
        if node not in index:
            visit(node)
    return components


def test_strongly_connected_finds_a_cycle() -> None:
    """The cycle check's own oracle: a three-module cycle and a tail."""
    components = strongly_connected({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}})
    assert sorted(map(tuple, components)) == [("a", "b", "c"), ("d",)]


def test_importing_the_api_loads_no_celery_glue() -> None:
    probe = (
        "import sys, backend.main; "
        "print(' '.join(m for m in sys.modules if m.startswith(('worker.tasks', 'worker.celery_app'))))"
    )
    result = subprocess.run(
        [sys.executable, "-c", probe],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
        env={**os.environ, "PYTHONPATH": str(REPO)},
    )
    assert result.stdout.strip() == "", result.stdout
