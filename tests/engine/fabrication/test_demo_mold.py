"""The mold of the demo skin (the coarse demo test mesh): the issue's four must-show checks."""

from __future__ import annotations

import json

import numpy as np
import trimesh

from worker.cli.main import main
from worker.engine.fabrication import skin_surface_from_tets
from worker.engine.fabrication.files import _read_tet_mesh
from worker.engine.fabrication.skin import tet_volumes_mm3


def _merged_edge_counts(path) -> np.ndarray:
    """How many triangles use each edge once vertices are merged by position (as a slicer reads it)."""
    mesh = trimesh.load(path, process=True)
    edges = np.sort(np.asarray(mesh.faces)[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    return np.unique(edges, axis=0, return_counts=True)[1]


def test_demo_skin_mold(demo_mesh, tmp_path):
    out = tmp_path / "mold"
    assert main(["mold", str(demo_mesh), "--parts", "6", "--out", str(out)]) == 0
    summary = json.loads((out / "mold.json").read_text())
    assert len(summary["parts"]) == 7
    # Every part closed and manifold, judged here independently on the written STL.
    for part in summary["parts"]:
        assert (_merged_edge_counts(out / part["file"]) == 2).all(), part["name"]
    # Parts + cavity + channels + key gaps against the block, from the solids' own volumes.
    parts = sum(p["volume_mm3"] for p in summary["parts"])
    voids = summary["cavity_volume_mm3"] + summary["channels_and_key_gaps_volume_mm3"]
    assert abs(parts + voids - summary["block_volume_mm3"]) / summary["block_volume_mm3"] < 1e-3
    # Outer parts pull off rigidly; the core is peeled out of the flexible skin (its figures say where).
    for part in summary["parts"]:
        if part["role"] == "outer":
            assert part["demolding"]["demoldable"], part["name"]
            assert part["demolding"]["undercut_faces"] == 0 and part["demolding"]["rays_blocked"] == 0
    # Silicone against the skin's volume summed over its tets (read here, not taken from mold.json).
    points, tets, _ = _read_tet_mesh(demo_mesh / "skin.vtu", demo_mesh)
    skin_ml = float(np.abs(tet_volumes_mm3(points, tets)).sum()) / 1000
    assert abs(summary["silicone_volume_ml"] - skin_ml) / skin_ml < 1e-2


def test_pinched_skin_is_opened_and_one_piece(demo_mesh):
    # fTetWild closes the coarse demo's mouth slit to an edge: two sheets of the boundary touch there.
    points, tets, tags = _read_tet_mesh(demo_mesh / "skin.vtu", demo_mesh)
    skin = skin_surface_from_tets(points, tets, tags)
    edges = np.sort(skin.faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    assert (np.unique(edges, axis=0, return_counts=True)[1] == 2).all()
    assert abs(skin.volume_mm3() - np.abs(tet_volumes_mm3(points, tets)).sum()) < 1.0  # 0.01 mm moves
