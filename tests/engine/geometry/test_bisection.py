"""Longest-edge bisection: the refined mesh is conforming, fills the same volume, keeps the input's
nodes and orientation, and meets the wanted size where it was asked for and nowhere else."""

from __future__ import annotations

from collections import Counter

import numpy as np

from worker.engine.fem.structured import box_tet_mesh
from worker.engine.geometry import boundary_faces, min_dihedral_angles_deg, tet_volumes_mm3
from worker.engine.geometry.bisection import longest_edges_mm, refine_to_size


def _faces(tets: np.ndarray) -> Counter:
    faces = np.sort(tets[:, [[1, 2, 3], [0, 2, 3], [0, 1, 3], [0, 1, 2]]].reshape(-1, 3), axis=1)
    return Counter(map(tuple, faces))


def _refined_corner():
    box = box_tet_mesh((20.0, 20.0, 10.0), (4, 4, 2))
    corner = np.array([0.0, 0.0, 0.0])

    def wanted(centroids_mm: np.ndarray) -> np.ndarray:
        return 1.5 + 0.5 * np.linalg.norm(centroids_mm - corner, axis=1)

    points, tets = refine_to_size(box.points_mm, box.tets, wanted)
    return box, points, tets, wanted


def test_the_refined_mesh_is_conforming_and_fills_the_same_box():
    box, points, tets, _ = _refined_corner()
    assert len(tets) > 2 * len(box.tets)
    # Conforming: every face is shared by two tets, or lies on the box's surface.
    counts = _faces(tets)
    assert max(counts.values()) == 2
    on_surface = np.array([face for face, n in counts.items() if n == 1])
    walls = points[on_surface]
    touches_a_wall = np.any(
        [
            np.all(np.isclose(walls[..., axis], value), axis=1)
            for axis, value in [(0, 0), (0, 20), (1, 0), (1, 20), (2, 0), (2, 10)]
        ],
        axis=0,
    )
    assert touches_a_wall.all()
    # The same volume, every tet positive; no hanging node (a face split on one side only would
    # show as two faces counted once inside the box).
    volumes = tet_volumes_mm3(points, tets)
    assert volumes.min() > 0
    assert np.isclose(volumes.sum(), 20.0 * 20.0 * 10.0, rtol=1e-12)
    assert len(boundary_faces(tets)) == len(on_surface)


def test_the_input_nodes_keep_their_places_and_the_shape_stays_sound():
    box, points, tets, _ = _refined_corner()
    np.testing.assert_array_equal(points[: len(box.points_mm)], box.points_mm)
    # Bisection across the longest edge: the worst angle does not collapse (the Kuhn cells start at
    # 35.3 degrees; each split may lower it, a bounded number of similarity classes keeps it away from 0).
    assert (
        min_dihedral_angles_deg(points, tets).min()
        > 0.5 * min_dihedral_angles_deg(box.points_mm, box.tets).min()
    )


def test_the_wanted_size_is_met_where_asked_and_the_far_side_is_left_alone():
    box, points, tets, wanted = _refined_corner()
    centroids = points[tets].mean(axis=1)
    assert np.all(longest_edges_mm(points, tets) <= wanted(centroids) + 1e-9)
    # The far corner's cells were already small enough for the wanted size there: untouched.
    far = np.all(box.points_mm[box.tets].mean(axis=1) > 15.0, axis=1) & (
        box.points_mm[box.tets].mean(axis=1)[:, 2] > 0
    )
    original = set(map(tuple, np.sort(box.tets[far], axis=1)))
    assert original <= set(map(tuple, np.sort(tets, axis=1)))
