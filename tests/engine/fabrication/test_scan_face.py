"""The face side of the cavity is the scan at the scan's resolution, not the coarser tet mesh's boundary:
beside an unoptimized tet mesh (the mesher's shell) and for an optimized skin (the scan given, the
optimized inner side inside)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh
from fabrication_shells import cap_shell, write_shell_vtu
from scipy.integrate import quad

from worker.engine.fabrication import MoldParameters, SkinSurface, make_mold
from worker.engine.fabrication.scan_face import scan_face_skin
from worker.engine.fabrication.tolerances import SCAN_FACE_SNAP_MM
from worker.engine.geometry import Surface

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
    outer = [
        trimesh.load(out / part["file"], process=False)
        for part in summary["parts"]
        if part["role"] == "outer"
    ]
    gaps = [trimesh.proximity.closest_point(part, bottom)[1] for part in outer]
    gap_mm = np.min(gaps, axis=0)
    if face_from_scan:
        assert summary["face_side"] == "scan" and (gap_mm < 1e-3).all()
        assert summary["skin_volume_mm3"] == pytest.approx(shell.volume_mm3(), rel=1e-6)  # PLY: float32
        assert summary["cavity_check"]["ok"] and summary["outer_parts_demoldable"]
        assert summary["all_parts_watertight"]
    else:
        assert summary["face_side"] == "skin surface" and (gap_mm > 0.8 * DIMPLE_MM).all()


def _thinned_inner_mm(polar_rad: np.ndarray) -> np.ndarray:
    """The optimized skin's inner radius: 35 mm outside 30° of the pole, rising smoothly to 37 mm."""
    u = np.clip(np.asarray(polar_rad) / np.radians(30.0), 0.0, 1.0)
    return 35.0 + 2.0 * (1 - u**2) ** 2


def _optimized_coarse_cap() -> tuple[SkinSurface, int]:
    """A coarse cap skin (4.2 mm rings, 15° segments, no dimple) whose inner side was thinned 2 mm at
    the pole, as `facecloning optimize` moves only the inner side."""
    coarse = cap_shell(rings=10, segments=24)
    n = len(coarse.vertices_mm) // 2
    vertices = coarse.vertices_mm.copy()
    unit = vertices[n:] / np.linalg.norm(vertices[n:], axis=1)[:, None]
    vertices[n:] = unit * _thinned_inner_mm(np.arccos(np.clip(unit[:, 2], -1, 1)))[:, None]
    return SkinSurface(vertices, coarse.faces, coarse.labels), n


def test_the_scan_is_cast_on_an_optimized_skin(tmp_path):
    # An optimize result (optimized_skin.vtu: coarse, thinned inside) and the scan it was designed from,
    # denser than its tets and with two 0.5 mm dimples they cannot carry.
    skin, n = _optimized_coarse_cap()
    result = tmp_path / "optimize"
    result.mkdir()
    write_shell_vtu(result / "optimized_skin.vtu", skin, n)
    dimpled, bottom = _dimpled_cap()
    m = len(dimpled.vertices_mm) // 2
    scan = tmp_path / "neutral.ply"
    trimesh.Trimesh(dimpled.vertices_mm[:m], dimpled.faces[dimpled.labels == 0], process=False).export(scan)
    out = tmp_path / "mold"
    summary = make_mold(result, out, scan=scan)
    assert summary["face_side"] == "scan, optimized inner side"
    assert summary["scan_face"]["scan_vertices"] == m
    parts = {part["role"]: [] for part in summary["parts"]}
    for part in summary["parts"]:
        parts[part["role"]].append(trimesh.load(out / part["file"], process=False))
    # The face side is the scan: the dimples are on the outer parts' surfaces.
    gap_mm = np.min([trimesh.proximity.closest_point(part, bottom)[1] for part in parts["outer"]], axis=0)
    assert (gap_mm < 1e-3).all()
    # The inner side is the optimized one: the core's surface passes through the thinned pole (37 mm,
    # where the unoptimized skin's inner side was at 35 mm) and through the unchanged flank.
    [core] = parts["core"]
    flank = 35.0 * np.array([np.sin(np.radians(45.0)), 0.0, np.cos(np.radians(45.0))])
    probes = np.array([[0.0, 0.0, 37.0], flank])
    assert (trimesh.proximity.closest_point(core, probes)[1] < 0.05).all()  # the coarse facets' sag
    assert summary["scan_face"]["inner_side_max_distance_mm"] < 1e-9
    # The silicone is what that cavity holds, and every check on it holds.
    assert summary["silicone_vs_skin_relative_error"] < 1e-3 and summary["cavity_check"]["ok"]
    assert summary["all_parts_watertight"] and summary["outer_parts_demoldable"]
    removed_mm3 = quad(
        lambda t: 2 * np.pi * np.sin(t) * (_thinned_inner_mm(t) ** 3 - 35.0**3) / 3, 0.0, np.radians(30.0)
    )[0]
    cap_mm3 = 2 * np.pi / 3 * (1 - np.cos(np.radians(60.0))) * (40.0**3 - 35.0**3)
    # The cap less the thinning, to the facets of the coarse inner side (an inscribed 24-gon holds 1.1 %
    # less area than its circle: the faceted inner side lies inside the sphere, the skin is thicker).
    assert summary["skin_volume_mm3"] == pytest.approx(cap_mm3 - removed_mm3, rel=0.015)


def test_where_the_designed_inner_side_ends_the_skin_keeps_its_thickness():
    # The designed skin covers the first 50° of the cap, the scan 60° (as a tet mesh's inner side ends
    # at the openings, trimmed, where the scan goes on to the lid's edge). The scan vertices past its
    # border keep the thickness of those around them (5 mm) instead of piling onto the border (the
    # closest point there folds the inner side over: refused by the shell builder); only those within
    # SCAN_FACE_SNAP_MM of it go onto it.
    designed = cap_shell(rings=10, segments=24, polar_deg=50.0)
    dense = cap_shell(rings=20, segments=48, polar_deg=60.0)
    n = len(dense.vertices_mm) // 2
    scan = Surface(dense.vertices_mm[:n], dense.faces[dense.labels == 0])
    skin, figures = scan_face_skin(scan, designed)
    assert figures["inner_vertices_filled"] > 0 and figures["shell_folded_triangles"] == 0
    assert figures["inner_side_max_distance_mm"] < 1e-9
    thickness = np.linalg.norm(skin.vertices_mm[:n] - skin.vertices_mm[n : 2 * n], axis=1)
    polar = np.degrees(np.arccos(np.clip(scan.vertices_mm[:, 2] / 40.0, -1, 1)))
    # 5 mm to the coarse inner side's sag between its 15° segments, 35 (1 - cos 7.5°) = 0.30 mm.
    past = polar > 50.0 + np.degrees(SCAN_FACE_SNAP_MM / 35.0) + 1.0
    assert past.sum() >= 48 and np.abs(thickness[past] - 5.0).max() < 0.3
