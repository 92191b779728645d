"""Error maps: distances against analytic cases and the data set's own figures; files; bad input."""

from __future__ import annotations

import json

import numpy as np
import trimesh

from worker.cli.main import main
from worker.engine.evaluate import (
    closest_point_distances,
    correspondence_distances,
    error_colors,
    error_statistics,
    render_thickness_comparison,
    thickness_mm,
    vertex_areas_mm2,
)


def test_uniform_offset_gives_exact_statistics(neutral):
    moved = np.asarray(neutral.vertices) + [0.0, 0.0, 2.0]
    field = correspondence_distances(neutral, moved)
    stats = error_statistics(field.unsigned_mm, vertex_areas_mm2(neutral.vertices, neutral.faces))
    for key in ("mean_mm", "rms_mm", "p95_mm", "max_mm"):
        assert abs(stats[key] - 2.0) < 1e-9
    assert stats["area_fraction_under_1mm"] == 0.0 and abs(stats["area_fraction_under_4mm"] - 1.0) < 1e-12


def test_signed_closest_point_between_concentric_spheres():
    inner = trimesh.creation.icosphere(subdivisions=3, radius=10.0)
    outer = trimesh.creation.icosphere(subdivisions=5, radius=12.0)
    field = closest_point_distances(inner.vertices, outer)
    # A inside B: negative, 2 mm up to the outer sphere's faceting (chord sag < 0.02 mm here).
    assert np.all(field.signed_mm < 0)
    assert np.allclose(field.unsigned_mm, 2.0, atol=0.02)


def test_partial_target_leaves_uncovered_vertices_unmeasured(neutral):
    vertices = np.asarray(neutral.vertices)
    keep = np.flatnonzero(vertices[:, 0] > 0)
    half = neutral.submesh([np.flatnonzero(np.isin(neutral.faces, keep).all(axis=1))], append=True)
    field = closest_point_distances(vertices, half, np.asarray(neutral.vertex_normals))
    far_left = vertices[:, 0] < -10
    # Most of the uncovered side is flagged; what is left finds a same-facing fold of the other half.
    assert np.isnan(field.signed_mm[far_left]).mean() > 0.9
    assert np.nanmax(field.unsigned_mm[vertices[:, 0] > 10]) < 1e-6


def test_colour_scale_runs_blue_to_red():
    colors = error_colors(np.array([0.0, 4.0, 9.0, np.nan]))
    assert colors[0, 2] > 100 and colors[0, 0] < 50  # blue at 0 mm
    assert colors[1, 0] > 100 and colors[1, 2] < 50  # red at 4 mm, and clamped beyond
    assert (colors[2] == colors[1]).all() and (colors[3] == 160).all()


def test_cli_errors_on_smile_matches_the_data_set(neutral_path, smile_path, tmp_path):
    out = tmp_path / "errors"
    assert main(["errors", str(neutral_path), str(smile_path), "--out", str(out)]) == 0
    summary = json.loads((out / "errors.json").read_text())
    # The data set's README gives 15.76 mm as the smile's largest displacement.
    assert abs(summary["max_mm"] - 15.76) < 0.01
    assert summary["aligned"] is False and summary["mode"] == "correspondence"
    ply = trimesh.load(out / "errors.ply", process=False)
    assert len(ply.vertices) == 6706
    assert (out / "errors.png").stat().st_size > 10_000


def test_cli_align_recovers_the_moved_copy(neutral, neutral_path, tmp_path):
    matrix = trimesh.transformations.rotation_matrix(0.3, [0, 1, 0], point=[0, 0, 80])
    matrix[:3, 3] += [10.0, -4.0, 6.0]
    moved = neutral.copy()
    moved.apply_transform(matrix)
    moved_path = tmp_path / "moved.ply"
    moved.export(moved_path)
    out = tmp_path / "aligned"
    assert main(["errors", str(neutral_path), str(moved_path), "--align", "--out", str(out)]) == 0
    summary = json.loads((out / "errors.json").read_text())
    assert summary["aligned"] and summary["max_mm"] < 1e-4  # the PLY stores float32 coordinates
    assert np.allclose(np.array(summary["transform"]) @ matrix, np.eye(4), atol=1e-6)


def test_cli_refuses_a_non_manifold_scan(neutral_path, tmp_path, capsys):
    vertices = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1]], dtype=float)
    faces = np.array([[0, 1, 2], [0, 1, 3], [0, 1, 4]])  # one edge shared by three triangles
    path = tmp_path / "fin.ply"
    trimesh.Trimesh(vertices, faces, process=False).export(path)
    assert main(["errors", str(neutral_path), str(path), "--out", str(tmp_path / "x")]) == 2
    error = capsys.readouterr().err.strip()
    assert "non-manifold" in error and "\n" not in error


def test_cli_refuses_disjoint_surfaces_without_alignment(neutral, neutral_path, tmp_path, capsys):
    far = neutral.copy()
    far.apply_translation([500.0, 0.0, 0.0])
    path = tmp_path / "far.ply"
    far.export(path)
    # Different vertex order so the comparison is by closest point (no correspondence).
    far = trimesh.Trimesh(far.vertices[::-1], (len(far.vertices) - 1 - far.faces)[:, ::-1], process=False)
    far.export(path)
    assert main(["errors", str(neutral_path), str(path), "--out", str(tmp_path / "y")]) == 2
    assert "no overlap" in capsys.readouterr().err


def test_thickness_of_a_spherical_shell_is_the_radius_difference():
    outer = trimesh.creation.icosphere(subdivisions=5, radius=40.0)
    inner = trimesh.creation.icosphere(subdivisions=3, radius=35.0)
    assert np.allclose(thickness_mm(inner, outer), 5.0, atol=0.02)


def test_thickness_comparison_picture_and_figures(tmp_path):
    outer = trimesh.creation.icosphere(subdivisions=4, radius=40.0)
    thin = trimesh.creation.icosphere(subdivisions=3, radius=36.0)
    thick = trimesh.creation.icosphere(subdivisions=3, radius=33.0)
    summary = render_thickness_comparison(
        tmp_path / "thickness.png", [("unoptimized", thin, outer), ("optimized", thick, outer)]
    )
    assert abs(summary["unoptimized"]["mean_mm"] - 4.0) < 0.05
    assert abs(summary["optimized"]["mean_mm"] - 7.0) < 0.05
    assert (tmp_path / "thickness.png").stat().st_size > 10_000
