"""The demo bundle and its coarse skin mesh, built once per test process and shared by the geometry,
head, bundle and demo tests (fTetWild is the slow step: minutes at fine edges on 2 cores).

Functions are cached at module level; conftests put this folder on sys.path and import it, so every
test directory gets the same objects.
"""

from __future__ import annotations

import atexit
import functools
import json
import shutil
import tempfile
from pathlib import Path

# Coarse enough for the suite's time budget; the ~10k and ~60k meshes are in benchmarks/.
TEST_EDGE_MM = 9.0
TEST_EPSILON_REL = 3e-3


@functools.cache
def _work() -> Path:
    work = Path(tempfile.mkdtemp(prefix="facecloning-demo-tests-"))
    atexit.register(shutil.rmtree, work, ignore_errors=True)
    return work


@functools.cache
def demo_bundle_dir() -> Path:
    from worker.engine.demo import build_demo_bundle

    build_demo_bundle(_work() / "bundle")
    return _work() / "bundle"


@functools.cache
def demo_mesh_dir() -> Path:
    from worker.engine.bundle import mesh_bundle

    mesh_bundle(demo_bundle_dir(), _work() / "mesh", target_edge_mm=TEST_EDGE_MM,
                epsilon_rel=TEST_EPSILON_REL)
    return _work() / "mesh"


@functools.cache
def meshed_bundle_dir() -> Path:
    """A copy of the demo bundle whose skin is the ready coarse mesh (skin.mesh), with the head surface
    kept so links map nodes to scan vertices exactly as when meshing."""
    target = _work() / "meshed-bundle"
    shutil.copytree(demo_bundle_dir(), target)
    shutil.copyfile(demo_mesh_dir() / "skin.vtu", target / "skin.vtu")
    project = json.loads((target / "project.json").read_text())
    project["skin"]["mesh"] = "skin.vtu"
    (target / "project.json").write_text(json.dumps(project))
    return target


def copy_bundle(destination: Path, source: Path | None = None) -> Path:
    """A private, editable copy of a bundle for one test."""
    shutil.copytree(source or demo_bundle_dir(), destination)
    return destination
