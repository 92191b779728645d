"""Mold: watertight parts that reassemble the block, the skin's volume of silicone, demoldable parts."""

from __future__ import annotations

import json

import numpy as np
import pytest
from fabrication_shells import write_shell_vtu

from worker.cli.main import main
from worker.engine.errors import InputError
from worker.engine.fabrication import MoldParameters, SkinSurface, build_mold, check_parts, mold_from_skin


def test_cap_mold_from_tet_mesh(cap_skin, tmp_path):
    vtu = write_shell_vtu(tmp_path / "skin.vtu", cap_skin, len(cap_skin.vertices_mm) // 2)
    out = tmp_path / "mold"
    assert main(["mold", str(vtu), "--parts", "6", "--out", str(out)]) == 0
    summary = json.loads((out / "mold.json").read_text())
    assert len(summary["parts"]) == 7 and summary["all_parts_watertight"]
    assert summary["reassembly_relative_error"] < 1e-3
    # Skin volume from the tets (independent of the surface and the Booleans) vs silicone in the mold.
    assert summary["silicone_vs_skin_relative_error"] < 1e-2
    exact_ml = 2 / 3 * np.pi * (40**3 - 35**3) * (1 - np.cos(np.radians(60))) / 1000
    assert abs(summary["silicone_volume_ml"] - exact_ml) / exact_ml < 0.01  # faceting of the cap
    assert (out / "mold.png").stat().st_size > 10_000
    for part in summary["parts"]:
        assert (out / part["file"]).stat().st_size > 0
        if part["role"] == "outer":
            assert part["demolding"]["demoldable"], part["name"]
        walls = part["walls"]  # every part's walls against the 2 mm minimum
        assert walls["required_mm"] == 2.0 and walls["faces_probed"] > 0
        assert walls["ok"] == (walls["thin_faces"] == 0 and walls["thin_area_mm2"] == 0.0)
        if not walls["ok"]:
            assert walls["min_wall_mm"] < 2.0 and len(walls["thinnest_at_mm"]) == 3
    assert summary["all_walls_ok"] == all(part["walls"]["ok"] for part in summary["parts"])
    # The cap's front part is a thick lid over the pole: no wall near 2 mm.
    assert summary["parts"][1]["walls"]["ok"] and summary["parts"][1]["walls"]["min_wall_mm"] > 4.0


def test_check_catches_a_part_pulled_the_wrong_way(cap_skin):
    mold = build_mold(cap_skin, MoldParameters(keys=False))
    mold.parts[2].pull_direction = -mold.parts[2].pull_direction
    checks = check_parts(mold.parts, mold.cavity, mold.cavity_tags, 1.0)
    assert not checks[2]["demoldable"] and checks[2]["undercut_area_mm2"] > 100.0


def test_face_mold_parts_reassemble_and_release(face_skin, tmp_path):
    summary = mold_from_skin(face_skin, tmp_path, render=False)
    # This test skin (a plain normal offset) crosses itself at the nostrils and lips, where the core
    # lies; the outer parts never touch those places and must come out closed.
    assert summary["reassembly_relative_error"] < 1e-3
    assert summary["silicone_vs_skin_relative_error"] < 1e-2
    outer = [p for p in summary["parts"] if p["role"] == "outer"]
    assert len(outer) == 6 and all(p["demolding"]["demoldable"] for p in outer)
    assert all(p["pieces"] == 1 and p["watertight"] for p in outer) and len(summary["keys"]) >= 1
    port, vent = np.array(summary["injection_port_mm"]), np.array(summary["vent_mm"])
    up = np.array(summary["up"])
    heights = face_skin.vertices_mm @ up
    assert abs(port @ up - heights.min()) < 1e-6 and abs(vent @ up - heights.max()) < 1e-6


def test_open_skin_is_refused(cap_skin, tmp_path):
    holed = SkinSurface(cap_skin.vertices_mm, cap_skin.faces[1:], cap_skin.labels[1:])
    with pytest.raises(InputError, match="not watertight"):
        mold_from_skin(holed, tmp_path)


def test_cli_refuses_non_manifold_tet_mesh(tmp_path, capsys):
    import meshio

    points = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 1], [-1, 1, 0]], dtype=float)
    tets = np.array([[0, 1, 2, 3], [0, 3, 4, 5]])  # touching along one edge only
    path = tmp_path / "bad.vtu"
    meshio.write(path, meshio.Mesh(points, [("tetra", tets)]))
    assert main(["mold", str(path), "--out", str(tmp_path / "m")]) == 2
    assert "skin" in capsys.readouterr().err


def test_cli_refuses_untagged_mesh_and_empty_folder(cap_skin, tmp_path, capsys):
    import meshio
    from fabrication_shells import shell_tets

    points, tets, _ = shell_tets(cap_skin, len(cap_skin.vertices_mm) // 2)
    path = tmp_path / "untagged.vtu"
    meshio.write(path, meshio.Mesh(points, [("tetra", tets)]))
    assert main(["mold", str(path), "--out", str(tmp_path / "a")]) == 2
    assert "node tags" in capsys.readouterr().err
    (tmp_path / "empty").mkdir()
    assert main(["mold", str(tmp_path / "empty"), "--out", str(tmp_path / "b")]) == 2
    assert "no tetrahedral skin mesh" in capsys.readouterr().err


def _merged_edge_counts(solid) -> np.ndarray:
    """Triangles per edge once vertices are merged by position (as a slicer reads the STL)."""
    import trimesh

    from worker.engine.fabrication.solids import to_arrays

    mesh = trimesh.Trimesh(*to_arrays(solid), process=True)
    edges = np.sort(np.asarray(mesh.faces)[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    return np.unique(edges, axis=0, return_counts=True)[1]


@pytest.mark.parametrize("roll_deg", [0.0, 7.0, 23.0, 41.0])
def test_prism_cap_parts_are_manifold_in_any_roll(roll_deg):
    # The service's small bundle skin (prisms between two icosphere caps, split into tets): its zigzag
    # rim under the swept outline made the core's flaps of no thickness before the shelf was inset.
    # Rolled about the front axis, the sectors' planes cut it elsewhere each time.
    from tests.service.small_bundle import RADIUS_MM, THICKNESS_MM, _cap, prism_skin
    from worker.engine.fabrication import skin_surface_from_tets

    outer, faces = _cap()
    mesh = prism_skin(outer, faces, outer * (RADIUS_MM - THICKNESS_MM) / RADIUS_MM)
    angle = np.radians(roll_deg)
    roll = np.array([[np.cos(angle), -np.sin(angle), 0], [np.sin(angle), np.cos(angle), 0], [0, 0, 1]])
    skin = skin_surface_from_tets(
        mesh.points_mm @ roll.T,
        mesh.tets,
        {"outer": np.flatnonzero(mesh.outer), "inner": np.flatnonzero(mesh.inner)},
    )
    mold = build_mold(skin)
    checks = check_parts(mold.parts, mold.cavity, mold.cavity_tags, 1.0)
    for part, check in zip(mold.parts, checks, strict=True):
        assert (_merged_edge_counts(part.solid) == 2).all(), part.name
        if part.role == "outer":
            assert check["demoldable"], part.name
    volumes = sum(part.solid.volume() for part in mold.parts) + mold.voids.volume()
    assert abs(volumes - mold.block.volume()) < 1e-3 * mold.block.volume()
