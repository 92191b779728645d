"""Surface tools against ground truths: the ICT face's documented loops and self-intersections, spheres."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh

from worker.engine.errors import InputError
from worker.engine.geometry import (
    Surface,
    boundary_loops,
    check_manifold,
    check_no_self_intersections,
    load_surface,
    offset_inward,
    self_intersecting_pairs,
    smoothed_vertex_normals,
)


def test_face_loops_match_the_documented_regions(ict_face_dir):
    face = load_surface(ict_face_dir / "neutral.obj")
    regions = json.loads((ict_face_dir / "face_regions.json").read_text())
    loops = boundary_loops(face.faces)
    assert [len(loop) for loop in loops] == [138, 74, 42, 42]
    expected = [regions[k] for k in ("outer_boundary_loop", "mouth_hole_loop")]
    for loop, documented in zip(loops[:2], expected, strict=True):
        assert set(loop.tolist()) == set(documented)
        # Same cyclic order and direction as documented (surface to the left walking along it).
        start = documented.index(int(loop[0]))
        assert list(np.roll(documented, -start)) == loop.tolist()
    eyes = {frozenset(regions["eye_hole_loop_left"]), frozenset(regions["eye_hole_loop_right"])}
    assert {frozenset(loop.tolist()) for loop in loops[2:]} == eyes


def test_face_is_manifold_and_free_of_self_intersections(ict_face_dir):
    face = load_surface(ict_face_dir / "neutral.obj")
    check_manifold(face, "neutral.obj")
    check_no_self_intersections(face, "neutral.obj")


def test_exact_source_neutral_self_intersects_at_the_mouth_corners(ict_face_dir):
    # The data README: the unmodified ICT neutral has 98 self-intersecting triangles at the mouth corners.
    data = np.load(ict_face_dir / "blendshapes_face.npz")
    source = Surface(data["neutral_source_mm"].astype(np.float64), data["triangles"].astype(np.int64))
    pairs = self_intersecting_pairs(source.vertices_mm, source.faces)
    crossing = np.unique(pairs)
    assert 20 <= len(crossing) <= 98
    centres = source.vertices_mm[source.faces[crossing]].mean(axis=1)
    assert np.all((np.abs(centres[:, 0]) > 15) & (np.abs(centres[:, 0]) < 35))
    assert np.all((centres[:, 1] > -42) & (centres[:, 1] < -28))
    with pytest.raises(InputError, match="self-intersecting"):
        check_no_self_intersections(source, "source.obj")


def test_two_crossing_triangles_are_found_and_touching_ones_are_not():
    vertices = np.array(
        [
            [0, 0, 0],
            [2, 0, 0],
            [0, 2, 0],  # triangle in z = 0
            [0.5, 0.5, -1],
            [0.5, 0.5, 1],
            [1.5, 1.5, 0.0],  # crosses it
            [5, 5, 0],
            [6, 5, 0],
            [5, 6, 0],
        ],
        dtype=float,
    )  # far away
    faces = np.array([[0, 1, 2], [3, 4, 5], [6, 7, 8]])
    assert self_intersecting_pairs(vertices, faces).tolist() == [[0, 1]]
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=30.0)
    assert len(self_intersecting_pairs(np.asarray(sphere.vertices), np.asarray(sphere.faces))) == 0


def test_non_manifold_and_inconsistent_surfaces_are_refused():
    vertices = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1]], dtype=float)
    fin = Surface(vertices, np.array([[0, 1, 2], [1, 0, 3], [0, 1, 4]]))
    with pytest.raises(InputError, match="non-manifold"):
        check_manifold(fin, "fin.obj")
    flipped = Surface(vertices, np.array([[0, 1, 2], [0, 1, 3]]))
    with pytest.raises(InputError, match="inconsistently oriented"):
        check_manifold(flipped, "flipped.obj")


def test_smoothed_normals_and_offset_of_a_sphere_are_radial():
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=50.0)
    surface = Surface(np.asarray(sphere.vertices), np.asarray(sphere.faces))
    normals = smoothed_vertex_normals(surface.vertices_mm, surface.faces, radius_mm=9.0)
    radial = surface.vertices_mm / 50.0
    assert np.max(np.linalg.norm(normals - radial, axis=1)) < 0.02
    inner = offset_inward(surface, 8.0)
    assert np.allclose(np.linalg.norm(inner, axis=1), 42.0, atol=0.05)
