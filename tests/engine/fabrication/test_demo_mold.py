"""The mold of the demo skin (the coarse demo test mesh): the issue's four must-show checks."""

from __future__ import annotations

import json

import manifold3d as m3d
import numpy as np
import pytest
import trimesh

from worker.cli.main import main
from worker.engine.fabrication import skin_surface_from_tets
from worker.engine.fabrication.files import _read_tet_mesh
from worker.engine.fabrication.mold import (
    MoldParameters,
    _outer_parts_in_one_piece,
    _relieve_pinches,
    build_mold,
    pinched_edges,
)
from worker.engine.fabrication.skin import tet_volumes_mm3
from worker.engine.fabrication.tolerances import PINCH_OPEN_MM


def _merged_edge_counts(path) -> np.ndarray:
    """How many triangles use each edge once vertices are merged by position (as a slicer reads it)."""
    mesh = trimesh.load(path, process=True)
    edges = np.sort(np.asarray(mesh.faces)[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    return np.unique(edges, axis=0, return_counts=True)[1]


@pytest.fixture(scope="module", params=[0, 1, 2], ids=lambda seed: f"seed{seed}")
def demo_mesh_of_seed(request, demo_mesh):
    """The test mesh (seed 0) and two other valid meshes of the same skin: the mold must hold on each.
    Seed 0 once gave the front part a stray piece in a nostril and a pinched edge under the lip."""
    import demo_skin

    return demo_skin.demo_mesh_dir_of_seed(request.param)


def test_demo_skin_mold(demo_mesh_of_seed, tmp_path):
    demo_mesh = demo_mesh_of_seed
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
            assert part["pieces"] == 1, part["name"]  # one printable solid, not loose bits
        # Walls against 2 mm, every part (the figures say where they are thinner: docs/fabrication.md).
        assert part["walls"]["required_mm"] == 2.0 and part["walls"]["faces_probed"] > 0
        assert part["walls"]["ok"] == (part["walls"]["thin_faces"] == 0)
    assert summary["all_walls_ok"] == all(part["walls"]["ok"] for part in summary["parts"])
    # Silicone against the skin's volume summed over its tets (read here, not taken from mold.json).
    points, tets, _ = _read_tet_mesh(demo_mesh / "skin.vtu", demo_mesh)
    skin_ml = float(np.abs(tet_volumes_mm3(points, tets)).sum()) / 1000
    assert abs(summary["silicone_volume_ml"] - skin_ml) / skin_ml < 1e-2


def _voxel_tets(cells: list[tuple[int, int]], size_mm: float = 10.0) -> tuple[np.ndarray, np.ndarray]:
    """One layer of cubes over the given (i, j) cells, each split into six tets around its main diagonal
    (the same split in every cube, so shared faces match)."""
    corners = np.array([[a, b, c] for c in (0, 1) for b in (0, 1) for a in (0, 1)])
    paths = [(1, 3), (1, 5), (2, 3), (2, 6), (4, 5), (4, 6)]  # corners 0 -> p -> q -> 7, p, q by bit
    index: dict[tuple[int, int, int], int] = {}
    tets = []
    for i, j in cells:
        ids = [index.setdefault((i + a, j + b, c), len(index)) for a, b, c in corners]
        tets += [[ids[0], ids[p], ids[q], ids[7]] for p, q in paths]
    points = np.array(sorted(index, key=index.get), dtype=float) * size_mm
    return points, np.array(tets)


def test_pinched_skin_is_opened_and_one_piece():
    # A slit the mesher closed to an edge (fTetWild does this to the coarse demo's mouth): a ring of
    # cubes around the empty cell (0, 1), whose cells (0, 0) and (1, 1) touch only along the edge
    # x = y = 10 mm, so the boundary's two sheets meet there: not a 2-manifold as it stands.
    points, tets = _voxel_tets([(0, 0), (-1, 0), (-1, 1), (-1, 2), (0, 2), (1, 2), (1, 1)])
    tags = {"outer": np.flatnonzero(points[:, 2] > 0), "inner": np.flatnonzero(points[:, 2] == 0)}
    skin = skin_surface_from_tets(points, tets, tags)
    # Both nodes of the pinched edge get a copy per sheet.
    assert skin.opened_pinch_vertices == 4
    edges = np.sort(skin.faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    assert (np.unique(edges, axis=0, return_counts=True)[1] == 2).all()
    # Each copy moved PINCH_OPEN_MM: the volume changes by at most that times a third of the area
    # around the moved nodes, and stays the tets' volume to that bound.
    moved = np.arange(len(points) - 2, len(skin.vertices_mm))
    _, areas = skin.face_normals()
    bound = PINCH_OPEN_MM * areas[np.isin(skin.faces, moved).any(axis=1)].sum() / 3
    assert abs(skin.volume_mm3() - np.abs(tet_volumes_mm3(points, tets)).sum()) <= bound
    # The cavity is a manifold and the mold is built around it.
    mold = build_mold(skin, MoldParameters(parts=2, keys=False))
    assert mold.cavity.status().name == "NoError"
    assert abs(mold.cavity.volume() - skin.volume_mm3()) < 1e-6 * skin.volume_mm3()


def test_demo_skin_opened_is_closed(demo_mesh):
    # The demo skin whatever its pinches: closed and manifold after opening, volume to 1e-4.
    points, tets, tags = _read_tet_mesh(demo_mesh / "skin.vtu", demo_mesh)
    skin = skin_surface_from_tets(points, tets, tags)
    edges = np.sort(skin.faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    assert (np.unique(edges, axis=0, return_counts=True)[1] == 2).all()
    tets_mm3 = np.abs(tet_volumes_mm3(points, tets)).sum()
    assert abs(skin.volume_mm3() - tets_mm3) < 1e-4 * tets_mm3


def test_a_part_touching_itself_along_an_edge_is_opened():
    # Two cubes meeting along one edge make one solid that manifold3d keeps 2-manifold by symbolic
    # perturbation, but whose STL has an edge of four triangles. The relief opens it and costs only a
    # thin void along the edge.
    solid = m3d.Manifold.cube([10.0, 10.0, 10.0]) + m3d.Manifold.cube([10.0, 10.0, 10.0]).translate(
        [10.0, 10.0, 0.0]
    )
    assert len(pinched_edges(solid)) > 0
    repairs = {"pinch_reliefs": 0}
    (opened,), reliefs = _relieve_pinches([solid], repairs)
    assert len(pinched_edges(opened)) == 0 and repairs["pinch_reliefs"] > 0
    assert opened.volume() + (reliefs ^ solid).volume() == pytest.approx(solid.volume(), rel=1e-12)
    assert solid.volume() - opened.volume() < 0.1  # mm³: a hair-thin relief along a 10 mm edge


def test_stray_pieces_of_an_outer_part_join_the_core():
    core = m3d.Manifold.cube([10.0, 10.0, 10.0])
    outer = m3d.Manifold.compose(
        [
            m3d.Manifold.cube([30.0, 30.0, 5.0]).translate([0.0, 0.0, 20.0]),
            m3d.Manifold.cube([2.0, 2.0, 2.0]).translate([50.0, 0.0, 0.0]),
        ]
    )
    repairs = {"stray_pieces_to_core": 0}
    new_core, new_outer = _outer_parts_in_one_piece([core, outer], repairs)
    assert len(new_outer.decompose()) == 1 and new_outer.volume() == pytest.approx(4500.0)
    assert new_core.volume() == pytest.approx(1008.0) and repairs["stray_pieces_to_core"] == 1
