"""Two independent meshes of the demo skin at the test settings simulate the same expression alike.

Each mesh is an equally valid mesh of one skin (fTetWild seeded 0 and 1); the expressions differed
most next to the head's pads, where a 7.5 mm element held a different patch of skin on every mesh
(smile 0.63 mm mean, brow_raise 5.4 mm max between these two meshes). Refined at the links
(`skin.link_edge_mm`, bundle/meshing.py) the two agree to 0.30 / 0.28 mm mean and 1.8 / 2.1 mm max.
The issue's goal (mean <= 0.2, max <= 2 mm for every expression) is not met yet: the lips, welded by
the mesher at this envelope, and the linear elements; docs/benchmarks.md, "Mesh independence".
"""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

MOVING_MM = 1.0  # the vertices an expression moves by more than this are compared


def _simulated_faces(demo_bundle, mesh_dir, work, names):
    from worker.engine.bundle.format import open_bundle
    from worker.engine.head import build_pose_model

    bundle = shutil.copytree(demo_bundle, work)
    shutil.copyfile(mesh_dir / "skin.vtu", bundle / "skin.vtu")
    project = json.loads((bundle / "project.json").read_text())
    project["skin"]["mesh"] = "skin.vtu"
    (bundle / "project.json").write_text(json.dumps(project))
    with open_bundle(bundle) as opened:
        model = build_pose_model(opened)
        faces = {}
        for name in names:
            result, scan = model.solve(opened.target(name).actuation)
            assert result.converged, (name, result.message)
            faces[name] = np.asarray(scan)
        return faces, opened.outer.vertices_mm


@pytest.fixture(scope="module")
def two_meshes(demo_bundle, tmp_path_factory):
    import demo_skin

    names = ["smile", "brow_raise"]
    work = tmp_path_factory.mktemp("independence")
    first, neutral = _simulated_faces(demo_bundle, demo_skin.demo_mesh_dir_of_seed(0), work / "a", names)
    second, _ = _simulated_faces(demo_bundle, demo_skin.demo_mesh_dir_of_seed(1), work / "b", names)
    return first, second, neutral


def test_the_meshes_are_refined_at_the_pads(demo_mesh):
    summary = json.loads((demo_mesh / "summary.json").read_text())
    assert summary["mesh"]["link_edge_mm"] == 3.5
    assert summary["mesh"]["tets"] > 1.5 * summary["mesh"]["tets_before_link_refinement"]


@pytest.mark.parametrize("name, mean_mm, max_mm", [("smile", 0.4, 2.5), ("brow_raise", 0.4, 2.5)])
def test_two_meshes_of_the_skin_make_the_same_expression_near_the_pads(two_meshes, name, mean_mm, max_mm):
    first, second, neutral = two_meshes
    moving = np.linalg.norm(first[name] - neutral, axis=1) > MOVING_MM
    apart = np.linalg.norm(first[name] - second[name], axis=1)[moving]
    assert apart.mean() <= mean_mm and apart.max() <= max_mm, (apart.mean(), apart.max())


def test_neighbouring_pads_leave_free_skin_between_them(demo_bundle):
    """Frown crushed the skin between the lower cheek's and the jaw's side pads (4.0 mm apart) once the
    refined mesh held each pad's whole area; pads are now at least PAD_GAP_MM apart."""
    from scipy.spatial import cKDTree

    from worker.engine.bundle.format import open_bundle
    from worker.engine.demo.mechanism import PAD_GAP_MM

    with open_bundle(demo_bundle) as bundle:
        scan = bundle.outer.vertices_mm
        pads = [link for link in bundle.links if not link.region.get("include_rim")]
        for index, pad in enumerate(pads):
            tree = cKDTree(scan[pad.region["scan_vertices"]])
            for other in pads[index + 1 :]:
                gap, _ = tree.query(scan[other.region["scan_vertices"]])
                assert gap.min() >= PAD_GAP_MM - 1e-9, (pad.name, other.name, gap.min())
