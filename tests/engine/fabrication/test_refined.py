"""The mold of a refine result: the refined region's thickness merged into the whole skin.

A spherical-cap skin (outer radius 40 mm, inner 35 mm, 60 degrees) stands in for the coarse optimized
skin; the refined region is a finer cap of the first 30 degrees whose inner radius rises smoothly to
37 mm at the pole (the skin 2 mm thinner there) and meets the coarse one at the region's border, as a
refine result's frozen walls do. The merged skin's inner side must lie on that surface, the rest must
not move, and the silicone must be the coarse skin's less the analytic volume the region gives up.
"""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
import trimesh
from fabrication_shells import cap_shell, write_shell_vtu
from scipy.integrate import quad

from worker.cli.main import main
from worker.engine.errors import InputError
from worker.engine.fabrication import make_mold
from worker.engine.fabrication.refined import merge_refined_region

REGION_DEG, INNER_MM, THINNED_MM = 30.0, 35.0, 2.0


def _inner_radius_mm(polar_rad: np.ndarray) -> np.ndarray:
    """The refined inner side: 35 mm at the region's border, 37 mm at the pole (smooth, flat at both)."""
    u = np.clip(np.asarray(polar_rad) / np.radians(REGION_DEG), 0.0, 1.0)
    return INNER_MM + THINNED_MM * (1 - u**2) ** 2


def _refined_cap():
    fine = cap_shell(40.0, INNER_MM, rings=40, segments=96, polar_deg=REGION_DEG)
    n = len(fine.vertices_mm) // 2
    inner = fine.vertices_mm[n:]
    polar = np.arccos(np.clip(inner[:, 2] / np.linalg.norm(inner, axis=1), -1, 1))
    unit = inner / np.linalg.norm(inner, axis=1)[:, None]
    vertices = fine.vertices_mm.copy()
    vertices[n:] = unit * _inner_radius_mm(polar)[:, None]
    return type(fine)(vertices, fine.faces, fine.labels), n


@pytest.fixture(scope="module")
def refine_dir(tmp_path_factory):
    """A folder laid out as `facecloning refine` writes it: refined_skin.vtu beside coarse_skin.vtu."""
    folder = tmp_path_factory.mktemp("refine")
    coarse = cap_shell()
    write_shell_vtu(folder / "coarse_skin.vtu", coarse, len(coarse.vertices_mm) // 2)
    refined, n = _refined_cap()
    write_shell_vtu(folder / "refined_skin.vtu", refined, n)
    return folder


def _removed_mm3() -> float:
    """The volume the region gives up: between radius 35 mm and the refined inner side, over 30 degrees."""
    return quad(
        lambda t: 2 * np.pi * np.sin(t) * (_inner_radius_mm(t) ** 3 - INNER_MM**3) / 3,
        0.0,
        np.radians(REGION_DEG),
    )[0]


def test_refined_region_is_merged_into_the_whole_skin():
    coarse = cap_shell()
    refined, _ = _refined_cap()
    merged, figures = merge_refined_region(coarse, refined)
    n = len(coarse.vertices_mm) // 2
    radius = np.linalg.norm(merged.vertices_mm, axis=1)
    polar = np.arccos(np.clip(coarse.vertices_mm[:, 2] / np.linalg.norm(coarse.vertices_mm, axis=1), -1, 1))
    inside = np.arange(len(radius)) >= n
    inside &= polar < np.radians(REGION_DEG) - 1e-9
    # On the refined inner side to its faceting (the fine cap's chords sag 0.02 mm below the sphere).
    assert np.abs(radius[inside] - _inner_radius_mm(polar[inside])).max() < 0.05
    # The outer side and everything outside the region stay where they were (the border ring, where
    # the two inner sides meet, to rounding).
    assert np.abs(merged.vertices_mm[~inside] - coarse.vertices_mm[~inside]).max() < 1e-9
    assert figures["vertices_moved"] >= int(inside.sum())
    assert figures["max_offset_mm"] == pytest.approx(THINNED_MM, abs=0.05)
    # The volume it gives up, to the coarse cap's faceting (3 degrees per ring).
    assert -figures["volume_change_mm3"] == pytest.approx(_removed_mm3(), rel=0.03)


def test_mold_of_a_refine_result(refine_dir, tmp_path):
    out = tmp_path / "mold"
    assert main(["mold", str(refine_dir), "--parts", "6", "--out", str(out)]) == 0
    summary = json.loads((out / "mold.json").read_text())
    region = summary["refined_region"]
    assert region["source"] == "refined_skin.vtu" and region["vertices_moved"] > 0
    assert summary["face_side"] == "skin surface, refined region merged"
    # The cast holds the coarse skin's tets less what the region gave up.
    expected_mm3 = summary["tet_mesh_volume_mm3"] - _removed_mm3()
    assert summary["silicone_volume_ml"] * 1000 == pytest.approx(expected_mm3, rel=1e-3)
    assert summary["cavity_check"]["ok"] and summary["all_parts_watertight"]
    # The same from the optimize result with the refine folder beside it.
    source = tmp_path / "optimize"
    source.mkdir()
    shutil.copyfile(refine_dir / "coarse_skin.vtu", source / "optimized_skin.vtu")
    again = make_mold(source, tmp_path / "again", refined=refine_dir)
    assert again["silicone_volume_ml"] == pytest.approx(summary["silicone_volume_ml"], rel=1e-12)


def test_mold_of_a_refine_result_with_the_scan(refine_dir, tmp_path):
    # The scan (here the coarse cap's own outer side at about twice its resolution) on the face side,
    # the merged inner side inside: the core passes through the refined pole (37 mm), the cast holds the
    # cast skin's volume, and that is the cap less what the region gave up, to the coarse inner facets.
    # 86 segments: no sector plane of the mold (at 90° + k 72° about the axis) meets a rim vertex of
    # this regular cap, whose slivers would read as open edges once a slicer merges vertices (96 does).
    dense = cap_shell(rings=40, segments=86)
    n = len(dense.vertices_mm) // 2
    scan = tmp_path / "neutral.ply"
    trimesh.Trimesh(dense.vertices_mm[:n], dense.faces[dense.labels == 0], process=False).export(scan)
    out = tmp_path / "mold"
    assert main(["mold", str(refine_dir), "--out", str(out), "--scan", str(scan)]) == 0
    summary = json.loads((out / "mold.json").read_text())
    assert summary["face_side"] == "scan, refined region merged"
    assert summary["refined_region"]["vertices_moved"] > 0 and summary["scan_face"]["scan_vertices"] == n
    core = trimesh.load(out / "core.stl", process=False)
    assert trimesh.proximity.closest_point(core, [[0.0, 0.0, INNER_MM + THINNED_MM]])[1][0] < 0.05
    assert summary["silicone_vs_skin_relative_error"] < 1e-3 and summary["cavity_check"]["ok"]
    cap_mm3 = 2 * np.pi / 3 * (1 - np.cos(np.radians(60.0))) * (40.0**3 - INNER_MM**3)
    # The coarse inner side's 7.5° segments: an inscribed 48-gon holds 0.3 % less than its circle.
    assert summary["skin_volume_mm3"] == pytest.approx(cap_mm3 - _removed_mm3(), rel=0.005)


def test_a_refined_region_elsewhere_is_refused(tmp_path):
    refined, _ = _refined_cap()
    far = type(refined)(refined.vertices_mm + [0.0, 0.0, 100.0], refined.faces, refined.labels)
    with pytest.raises(InputError, match="covers no part"):
        merge_refined_region(cap_shell(), far)
    (tmp_path / "refined_skin.vtu").write_text("")
    with pytest.raises(InputError, match="without coarse_skin.vtu"):
        make_mold(tmp_path, tmp_path / "out")
