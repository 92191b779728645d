"""Fixtures of the design tests: the shared coarse demo bundle (see tests/engine/demo/demo_skin.py)."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parents[1] / "demo"))
import demo_skin  # noqa: E402


@pytest.fixture(scope="session")
def meshed_bundle(ict_face_dir) -> Path:
    return demo_skin.meshed_bundle_dir()
