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
