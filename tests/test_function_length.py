"""No Python function over 120 lines (generated database migrations aside): a longer one hides steps
that deserve names of their own. Counted from `def` to the last line of the body, docstring and
comments included, on every module of the project's own packages, its tests and its benchmarks."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("worker", "backend", "hardware_gateway", "tests", "benchmarks", "scripts")
MAX_FUNCTION_LINES = 120


def _python_files() -> list[Path]:
    files = []
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            relative = path.relative_to(ROOT)
            if relative.parts[:2] == ("backend", "migrations") or "node_modules" in relative.parts:
                continue
            files.append(path)
    return files


def long_functions(path: Path, limit: int = MAX_FUNCTION_LINES) -> list[tuple[str, int]]:
    tree = ast.parse(path.read_text(), filename=str(path))
    return [
        (node.name, node.end_lineno - node.lineno + 1)
        for node in ast.walk(tree)
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef)
        and node.end_lineno - node.lineno + 1 > limit
    ]


def test_the_check_finds_a_long_function(tmp_path):
    body = "\n".join(f"    x{i} = {i}" for i in range(MAX_FUNCTION_LINES))
    (tmp_path / "long.py").write_text(f"def too_long():\n{body}\n\n\ndef short():\n    return 1\n")
    assert long_functions(tmp_path / "long.py") == [("too_long", MAX_FUNCTION_LINES + 1)]


def test_no_function_is_longer_than_the_limit():
    files = _python_files()
    assert len(files) > 100  # the walk found the project
    offenders = [
        f"{path.relative_to(ROOT)}:{name} ({lines} lines)"
        for path in files
        for name, lines in long_functions(path)
    ]
    assert not offenders, offenders
