"""The demo bundle and its coarse skin mesh, built once per test process and shared by the geometry,
head, bundle and demo tests (fTetWild is the slow step: minutes at fine edges on 2 cores).

Functions are cached at module level; conftests put this folder on sys.path and import it, so every
test directory gets the same objects.
"""

from __future__ import annotations

import atexit
import functools
import hashlib
import json
import os
import shutil
import tempfile
from pathlib import Path

# About 10k tets for tests (10,402 at seed 0: fTetWild is seeded, so every machine meshes the same); the
# ~60k mesh is in benchmarks/.
TEST_EDGE_MM = 7.5
TEST_EPSILON_REL = 5e-3
TEST_OPT_ITERATIONS = 10
REPO = Path(__file__).resolve().parents[3]
# The mesher's inputs: the bundle's files and the code that turns them into a mesh. A mesh made from
# the same inputs is reused from the user cache (fTetWild takes minutes on a loaded 2-core machine);
# any change to an input makes a new one. Every test still checks the mesh it gets.
MESH_CODE = ["worker/engine/geometry", "worker/engine/bundle/meshing.py", "worker/engine/demo"]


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


def _mesh_key() -> str:
    digest = hashlib.sha256(f"{TEST_EDGE_MM} {TEST_EPSILON_REL} {TEST_OPT_ITERATIONS}".encode())
    files = sorted(demo_bundle_dir().rglob("*"))
    for entry in MESH_CODE:
        path = REPO / entry
        files += sorted([*path.rglob("*.py"), *path.rglob("*.c")]) if path.is_dir() else [path]
    for file in files:
        if file.is_file():
            digest.update(file.name.encode())
            digest.update(file.read_bytes())
    return digest.hexdigest()[:20]


@functools.cache
def demo_mesh_dir() -> Path:
    from worker.engine.bundle import mesh_bundle

    cache = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "facecloning-tests"
    cached = cache / f"demo-mesh-{_mesh_key()}"
    if not (cached / "summary.json").is_file():
        mesh_bundle(
            demo_bundle_dir(),
            _work() / "mesh",
            target_edge_mm=TEST_EDGE_MM,
            epsilon_rel=TEST_EPSILON_REL,
            num_opt_iter=TEST_OPT_ITERATIONS,
        )
        cache.mkdir(parents=True, exist_ok=True)
        shutil.copytree(_work() / "mesh", cached, dirs_exist_ok=True)
        return _work() / "mesh"
    return cached


@functools.cache
def demo_mesh_dir_of_seed(seed: int) -> Path:
    """Another valid mesh of the demo skin at the test settings (the mesher's `seed`), not cached
    across runs: what must hold on every mesh is tested on a few of them."""
    if seed == 0:
        return demo_mesh_dir()
    from worker.engine.bundle import mesh_bundle

    out = _work() / f"mesh-seed{seed}"
    mesh_bundle(
        demo_bundle_dir(),
        out,
        target_edge_mm=TEST_EDGE_MM,
        epsilon_rel=TEST_EPSILON_REL,
        num_opt_iter=TEST_OPT_ITERATIONS,
        seed=seed,
    )
    return out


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
