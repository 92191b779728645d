"""Demo-skin fixtures shared by the bundle, head, demo and design tests (see demo/demo_skin.py): the
demo bundle, its coarse tet mesh (cached across runs) and the bundle with that mesh in place."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent / "demo"))
sys.path.insert(0, str(Path(__file__).parent / "design"))  # shell_cases, shared by design tests
import demo_skin  # noqa: E402


@pytest.fixture(scope="session")
def demo_bundle(ict_face_dir) -> Path:
    return demo_skin.demo_bundle_dir()


@pytest.fixture(scope="session")
def demo_mesh(demo_bundle) -> Path:
    return demo_skin.demo_mesh_dir()


@pytest.fixture(scope="session")
def meshed_bundle(demo_mesh) -> Path:
    return demo_skin.meshed_bundle_dir()
