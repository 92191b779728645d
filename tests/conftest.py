"""Fixtures shared by the whole suite.

The face and material data are read from ../shared/data beside the repository (CI lays it there),
or from FACECLONING_SHARED_DATA. Tests that need it fail loudly when it is missing: a suite that
silently skips its real-data tests would report a pass it did not earn.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]


def _shared_data_dir() -> Path:
    configured = os.environ.get("FACECLONING_SHARED_DATA")
    return Path(configured) if configured else REPO_ROOT.parent / "shared" / "data"


@pytest.fixture(scope="session")
def repo_root() -> Path:
    return REPO_ROOT


@pytest.fixture(scope="session")
def shared_data_dir() -> Path:
    path = _shared_data_dir()
    if not (path / "ict-face" / "neutral.obj").is_file():
        pytest.fail(f"shared data not found at {path} (set FACECLONING_SHARED_DATA)")
    return path


@pytest.fixture(scope="session")
def ict_face_dir(shared_data_dir: Path) -> Path:
    return shared_data_dir / "ict-face"


@pytest.fixture(scope="session")
def materials_data_dir(shared_data_dir: Path) -> Path:
    return shared_data_dir / "materials"
