"""The face side of the cavity is the scan at the scan's resolution, not the coarser tet mesh's boundary."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh
from fabrication_shells import cap_shell, write_shell_vtu

from worker.engine.fabrication import MoldParameters, SkinSurface, make_mold

DIMPLE_MM = 0.5


def _dimpled_cap() -> tuple[SkinSurface, np.ndarray]:
    """The cap shell (outer R 40 mm, 2.1 mm rings) with dimples 0.5 mm deep, 3 mm wide, in its outer
    side at 30° from the pole; returns the shell and the dimples' deepest points."""
    shell = cap_shell()
    n = len(shell.vertices_mm) // 2
    vertices = shell.vertices_mm.copy()
    bottoms = []
    # A mirrored pair (x = ±20 mm), so the outer side's mean, the mold's origin, stays on the axis:
    # moved off it, the sector planes cut this regular cap's rim next to its vertices, and the slivers
    # there read as open edges once a slicer merges vertices.
    for side in (1.0, -1.0):
        centre = 40.0 * np.array([side * np.sin(np.radians(30.0)), 0.0, np.cos(np.radians(30.0))])
        nearest = int(np.argmin(np.linalg.norm(vertices[:n] - centre, axis=1)))
        distance = np.linalg.norm(vertices[:n] - vertices[nearest], axis=1)
        depth = DIMPLE_MM * np.clip(1 - (distance / 3.0) ** 2, 0, None) ** 2
        vertices[:n] -= depth[:, None] * vertices[:n] / 40.0  # radially inward
        bottoms.append(vertices[nearest])
    return SkinSurface(vertices, shell.faces, shell.labels), np.array(bottoms)


@pytest.mark.parametrize("face_from_scan", [True, False])
def test_a_dimple_in_the_scan_appears_in_the_cavity(tmp_path, face_from_scan):
    # The mesh folder as the mesher writes it: a coarse tet mesh (4.2 mm rings, no dimple) and
    # the shell it was meshed from, whose outer side is the scan.
    coarse = cap_shell(rings=10, segments=24)
    folder = tmp_path / "mesh"
    folder.mkdir()
    write_shell_vtu(folder / "skin.vtu", coarse, len(coarse.vertices_mm) // 2)
    shell, bottom = _dimpled_cap()
    trimesh.Trimesh(shell.vertices_mm, shell.faces, process=False).export(folder / "shell.ply")
    np.save(folder / "shell_labels.npy", shell.labels)
    out = tmp_path / "mold"
    make_mold(folder, out, parameters=MoldParameters(face_from_scan=face_from_scan))
    summary = json.loads((out / "mold.json").read_text())
    # The outer parts' surfaces against the dimples' deepest points: they carry the dimples (as bumps).
    outer = [trimesh.load(out / part["file"], process=False) for part in summary["parts"]
             if part["role"] == "outer"]
    gaps = [trimesh.proximity.closest_point(part, bottom)[1] for part in outer]
    gap_mm = np.min(gaps, axis=0)
    if face_from_scan:
        assert summary["face_side"] == "scan" and (gap_mm < 1e-3).all()
        assert summary["skin_volume_mm3"] == pytest.approx(shell.volume_mm3(), rel=1e-6)  # PLY: float32
        assert summary["cavity_check"]["ok"] and summary["outer_parts_demoldable"]
        assert summary["all_parts_watertight"]
    else:
        assert summary["face_side"] == "skin surface" and (gap_mm > 0.8 * DIMPLE_MM).all()
