"""Fixtures for the fabrication tests: the skins of `fabrication_shells` (cap and ICT face shells)."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

# The helper module sits beside this file; tests/ has no packages, so put this folder on the path.
sys.path.insert(0, str(Path(__file__).parent))
from fabrication_shells import cap_shell, face_shell  # noqa: E402

from worker.engine.fabrication.skin import SkinSurface


@pytest.fixture(scope="session")
def cap_skin() -> SkinSurface:
    return cap_shell()


@pytest.fixture(scope="session")
def face_skin() -> SkinSurface:
    return face_shell()
