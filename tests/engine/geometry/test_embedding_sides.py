"""Scan vertices embedded in the flesh they belong to: across a slit narrower than the mesher's envelope
(the lips), a vertex of one side that the other side's mesh has swallowed still goes to its own side."""

from __future__ import annotations

import numpy as np

from worker.engine.fem.structured import box_tet_mesh
from worker.engine.geometry import embed_points, embed_surface


def _two_lips() -> tuple[np.ndarray, np.ndarray]:
    """Two slabs, the lower lip z in [-5, 0] and the upper z in [0.5, 5.5]: a 0.5 mm slit between them."""
    lower = box_tet_mesh((10.0, 10.0, 5.0), (4, 4, 1), (0.0, 0.0, -5.0))
    upper = box_tet_mesh((10.0, 10.0, 5.0), (4, 4, 1), (0.0, 0.0, 0.5))
    points = np.concatenate([lower.points_mm, upper.points_mm])
    tets = np.concatenate([lower.tets, upper.tets + len(lower.points_mm)])
    return points, tets


def test_a_vertex_swallowed_by_the_other_lip_follows_its_own():
    points, tets = _two_lips()
    # The scan's lower lip surface, meshed 0.6 mm too low: its vertex lies inside the upper slab's tet.
    vertex = np.array([[4.0, 6.0, 0.6]])
    upward = np.array([[0.0, 0.0, 1.0]])
    lower_nodes = np.arange(len(points) // 2)
    by_containment = embed_points(points, tets, vertex)
    assert not np.isin(tets[by_containment.tet[0]], lower_nodes).any()  # the old rule's choice
    by_side = embed_points(points, tets, vertex, point_normals=upward)
    assert np.isin(tets[by_side.tet[0]], lower_nodes).all()
    assert by_side.rest_error_mm.max() < 1e-9
    # Opening the mouth: the upper slab lifts by 10 mm, the vertex stays with the lower lip.
    lifted = points.copy()
    lifted[len(points) // 2 :, 2] += 10.0
    assert abs(by_side.apply(lifted)[0, 2] - 0.6) < 1e-9
    assert by_containment.apply(lifted)[0, 2] > 10.0


def test_a_surface_embeds_each_vertex_by_its_own_normal():
    points, tets = _two_lips()
    # A small quad patch on the upper lip's underside (normals pointing down, into the slit) placed
    # 0.3 mm below the meshed underside, inside the slit: it belongs to the upper slab.
    patch = np.array([[3.0, 3.0, 0.2], [7.0, 3.0, 0.2], [7.0, 7.0, 0.2], [3.0, 7.0, 0.2]])
    faces = np.array([[0, 2, 1], [0, 3, 2]])  # clockwise seen from above: normals point -z
    embedding = embed_surface(points, tets, patch, faces)
    upper_nodes = np.arange(len(points) // 2, len(points))
    for row in range(len(patch)):
        assert np.isin(tets[embedding.tet[row]], upper_nodes).all()
    assert embedding.rest_error_mm.max() < 1e-9


def test_a_slit_narrower_than_twice_the_envelope_is_reported():
    from worker.engine.geometry.slits import slit_report
    from worker.engine.geometry.tetmesh import boundary_faces

    points, tets = _two_lips()
    faces = boundary_faces(tets)
    used, inverse = np.unique(faces, return_inverse=True)
    surface, surface_faces = points[used], inverse.reshape(-1, 3)
    wide = slit_report(surface, surface_faces, envelope_mm=0.2)  # 2 x 0.2 < 0.5 mm: the slit stays open
    assert wide["slit_vertices_within_twice_envelope"] == 0 and wide["narrowest_slit_mm"] is None
    close = slit_report(surface, surface_faces, envelope_mm=0.3)  # 0.6 mm reach: both sides at risk
    # The 3 x 3 inner nodes of each facing side (their edges face sideways too).
    assert close["slit_vertices_within_twice_envelope"] == 18
    assert abs(close["narrowest_slit_mm"] - 0.5) < 1e-9
