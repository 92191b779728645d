"""The skin shell of the real ICT face over the demo skull (surface level, no tet meshing): the simple
shell of offset + straight walls crosses itself ~1,000 times (curled eyelid and lip margins, nostril
pockets deeper than the skin); the builder's trims, arc-length walls and nose core must leave none, and
a closed, consistently oriented surface with positive volume."""

from __future__ import annotations

import numpy as np
import pytest

from worker.engine.demo import mechanism
from worker.engine.geometry import INNER, RIM, boundary_loops, build_shell, load_surface, offset_inward
from worker.engine.geometry import self_intersecting_pairs as crossing_pairs


@pytest.fixture(scope="module")
def face_shell(ict_face_dir):
    outer = load_surface(ict_face_dir / "neutral.obj")
    inner = offset_inward(outer, mechanism.skull_depth_mm(outer.vertices_mm))
    return outer, inner, build_shell(outer, inner)


def test_face_shell_does_not_cross_itself(face_shell):
    _, _, shell = face_shell
    assert shell.crossing_pairs == 0
    # Counted again from the faces, not taken from the builder's own bookkeeping.
    assert len(crossing_pairs(shell.vertices_mm, shell.faces)) == 0


def test_face_shell_is_watertight_oriented_and_encloses_volume(face_shell):
    outer, _, shell = face_shell
    directed = shell.faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
    as_set = {tuple(e) for e in directed.tolist()}
    assert len(as_set) == len(directed)  # no edge twice in one direction: consistently oriented, manifold
    assert all((b, a) in as_set for a, b in as_set)  # every edge shared by exactly two faces
    assert not np.any(
        (shell.faces[:, 0] == shell.faces[:, 1])
        | (shell.faces[:, 1] == shell.faces[:, 2])
        | (shell.faces[:, 0] == shell.faces[:, 2])
    )
    # Positive and of the right size: between the face's area times the skull's least and greatest
    # depth (4–20 mm).
    tri = outer.vertices_mm[outer.faces]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1).sum()
    assert 4.0 * area < shell.enclosed_volume_mm3() < 20.0 * area


def test_face_shell_keeps_one_inner_point_per_face_vertex(face_shell):
    outer, inner, shell = face_shell
    n = outer.n_vertices
    assert shell.n_outer == n
    assert np.array_equal(shell.inner_vertices_mm, inner)  # vertices n..2n-1, trimmed or not
    assert np.array_equal(shell.outer_vertices_mm, outer.vertices_mm)
    # The repair is local: the rim's wall stays straight (its inner copy is in the shell), most of the
    # head surface is kept, and the nostrils are closed by one core behind the nose.
    rim = boundary_loops(outer.faces)[0]
    assert shell.inner_in_shell[rim].all()
    assert 0 < shell.trimmed_inner_triangles < 0.5 * len(outer.faces)
    assert shell.cores == 1 and len(shell.vertices_mm) == 2 * n + 1
    assert set(np.unique(shell.labels)) == {0, INNER, RIM}
    nose = outer.vertices_mm[shell.over_core]
    assert np.all(np.abs(nose[:, 0]) < 25.0) and np.all(np.abs(nose[:, 1] - 3.0) < 20.0)


def test_arc_length_wall_tiles_a_planar_annulus_exactly():
    # Two loops round the same centre, sampled unevenly and with different counts (as a face loop and a
    # trimmed inner edge are): the wall must tile the band between them once, without overlaps or gaps,
    # so its triangles all turn the same way and their areas add up to the difference of the polygons'.
    from worker.engine.geometry.shell import _arc_length_wall

    rng = np.random.default_rng(3)
    outer_angles = np.sort(rng.uniform(0, 2 * np.pi, 90))
    inner_angles = np.sort(rng.uniform(0, 2 * np.pi, 37)) + 0.4
    outer = np.stack([30 * np.cos(outer_angles), 18 * np.sin(outer_angles), np.zeros(90)], axis=1)
    inner = np.stack([12 * np.cos(inner_angles), 7 * np.sin(inner_angles), np.zeros(37)], axis=1)
    vertices = np.concatenate([outer, inner])
    wall = _arc_length_wall(np.arange(90), 90 + np.arange(37), vertices)
    assert len(wall) == 90 + 37
    u, v = vertices[wall[:, 1]] - vertices[wall[:, 0]], vertices[wall[:, 2]] - vertices[wall[:, 0]]
    signed = 0.5 * (u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0])

    def polygon_area(p):
        return 0.5 * np.sum(p[:, 0] * np.roll(p[:, 1], -1) - np.roll(p[:, 0], -1) * p[:, 1])

    assert np.all(signed < 0) or np.all(signed > 0)
    assert abs(signed.sum()) == pytest.approx(polygon_area(outer) - polygon_area(inner), rel=1e-12)
    # Every edge between the two loops (a rung) is shared by two wall triangles in opposite directions.
    directed = {tuple(e) for e in wall[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2).tolist()}
    rungs = [(a, b) for a, b in directed if (a < 90) != (b < 90)]
    assert rungs and all((b, a) in directed for a, b in rungs)


@pytest.mark.slow
def test_a_thin_flat_skin_closes_every_opening(ict_face_dir):
    # A synthetic head 4 mm under the face: the nose and lip-line pockets are deeper than the skin, and
    # their trim grows round the mouth's into one hole; the mouth's wall must find that hole's edge.
    outer = load_surface(ict_face_dir / "neutral.obj")
    shell = build_shell(outer, offset_inward(outer, 4.0))
    directed = shell.faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
    as_set = {tuple(e) for e in directed.tolist()}
    assert len(as_set) == len(directed) and all((b, a) in as_set for a, b in as_set)
    assert shell.enclosed_volume_mm3() > 0
    assert shell.crossing_pairs <= 10  # a few remain at the mouth corners; fTetWild's winding number copes
