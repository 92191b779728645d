"""Fixtures for the evaluation tests: the ICT neutral face and expression (read from the shared data)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
import trimesh


def ict_dir() -> Path:
    default = Path(__file__).resolve().parents[3] / ".." / "shared" / "data"
    return Path(os.environ.get("FACECLONING_SHARED_DATA", default)).resolve() / "ict-face"


@pytest.fixture(scope="session")
def neutral_path() -> Path:
    return ict_dir() / "neutral.obj"


@pytest.fixture(scope="session")
def smile_path() -> Path:
    return ict_dir() / "expr_01_smile.obj"


@pytest.fixture(scope="session")
def neutral(neutral_path: Path) -> trimesh.Trimesh:
    return trimesh.load(neutral_path, process=False, maintain_order=True)
