"""Air in the pour: a vent at every high point of the cavity as poured, the port at the lowest point."""

from __future__ import annotations

import manifold3d as m3d
import numpy as np
import pytest
import trimesh
from fabrication_shells import close_offset

from worker.engine.fabrication import MoldParameters, SkinSurface, build_mold, check_parts
from worker.engine.fabrication.solids import to_arrays


def _two_humped_plate(thickness_mm: float = 4.0, bend_radius_mm: float = 60.0) -> SkinSurface:
    """A skin facing +z, bent about the y axis like a face, whose top edge (up = +y) rises to two humps
    5 mm above the dip between them, at x = -15 and x = +15 mm (y = 25 mm): poured standing, each traps
    air. A grid of 2 mm columns, 20 rows from the bottom edge (y = -20 mm) to the top."""
    x = np.linspace(-25.0, 25.0, 26)
    top = 20.0 + 5.0 * np.sin(np.pi * x / 30.0) ** 2
    rows = np.linspace(0.0, 1.0, 21)
    xs, fraction = np.meshgrid(x, rows, indexing="ij")
    ys = -20.0 + fraction * (top[:, None] + 20.0)
    outer = np.stack([xs, ys, thickness_mm - xs**2 / (2 * bend_radius_mm)], axis=-1).reshape(-1, 3)
    index = np.arange(len(outer)).reshape(len(x), len(rows))
    a, b, c, d = index[:-1, :-1], index[1:, :-1], index[1:, 1:], index[:-1, 1:]
    faces = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
    # The inner side a copy shrunk towards a centre behind: the edge leans outward, as a cap's does.
    centre = np.array([0.0, 0.0, -bend_radius_mm])
    return close_offset(outer, faces, centre + (outer - centre) * (1 - thickness_mm / bend_radius_mm))


def _closed_after_merge(solid) -> bool:
    mesh = trimesh.Trimesh(*to_arrays(solid), process=True)
    edges = np.sort(np.asarray(mesh.faces)[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    return bool((np.unique(edges, axis=0, return_counts=True)[1] == 2).all())


def test_a_cavity_with_two_high_points_gets_two_vents():
    skin = _two_humped_plate()
    mold = build_mold(skin, MoldParameters(parts=6))
    # Poured with up = +y: the vents sit on the two humps, the port at the bottom edge.
    assert np.allclose(mold.up, [0.0, 1.0, 0.0])
    points = np.array([vent["point_mm"] for vent in mold.vents])
    assert len(points) == 2, points
    assert np.allclose(np.sort(points[:, 0]), [-15.0, 15.0], atol=1.0)
    assert np.allclose(points[:, 1], 25.0, atol=0.05)
    assert all(vent["prominence_mm"] >= 4.9 for vent in mold.vents)
    assert all(vent["opening_mm2"] > 1.0 for vent in mold.vents)  # a hole, not a point of contact
    # On the bottom edge, moved from the lowest vertex nearest the middle (x = ±1 mm) onto the plane
    # between the two lower sectors (x = 0): 1 mm beside it the port's wall would leave a sliver.
    assert mold.port_mm[1] == pytest.approx(skin.vertices_mm[:, 1].min(), abs=1e-9)
    assert abs(mold.port_mm[0]) < 1e-6 and mold.port_opening_mm2 > 5.0
    # The vents cut the parts without breaking them: closed, one piece, outer parts still pull free.
    checks = check_parts(mold.parts, mold.cavity, mold.cavity_tags, 1.0)
    for part, check in zip(mold.parts, checks, strict=True):
        assert _closed_after_merge(part.solid), part.name
        if part.role == "outer":
            assert check["demoldable"] and len(part.solid.decompose()) == 1, part.name
    volumes = sum(part.solid.volume() for part in mold.parts) + mold.voids.volume()
    assert abs(volumes - mold.block.volume()) < 1e-6 * mold.block.volume()
    # Each channel is open: it opens onto the cavity (the openings above) and from there its axis runs
    # free of every part out of the block.
    low, high = np.reshape(mold.block.bounding_box(), (2, 3))
    channels = [(np.asarray(vent["point_mm"]), np.asarray(vent["direction"])) for vent in mold.vents]
    channels.append((mold.port_mm, -mold.pour_up))
    for point, direction in channels:
        axis = point + np.arange(0.1, 200.0, 0.1)[:, None] * direction
        axis = axis[((axis > low) & (axis < high)).all(axis=1)]
        assert min((axis[-1] - low).min(), (high - axis[-1]).min()) < 0.2  # it reaches the block's face
        for part in mold.parts:
            assert not trimesh.Trimesh(*to_arrays(part.solid), process=False).contains(axis).any(), part.name


def test_a_vent_closed_by_a_part_is_reported():
    from worker.engine.fabrication.validate import channel_open

    skin = _two_humped_plate()
    mold = build_mold(skin, MoldParameters(parts=6))
    point, direction = np.asarray(mold.vents[0]["point_mm"]), np.asarray(mold.vents[0]["direction"])
    solids = [part.solid for part in mold.parts]
    assert channel_open(solids, mold.block, point, direction, None)["open"]
    # A plug 5 mm up the vent: the check finds it.
    plug = m3d.Manifold.sphere(2.0, 24).translate(list(map(float, point + 5.0 * direction)))
    closed = channel_open([*solids, plug], mold.block, point, direction, None)
    assert not closed["open"]
    assert np.linalg.norm(np.asarray(closed["blocked_at_mm"]) - point) == pytest.approx(5.0 - 2.0, abs=0.3)


def test_ripples_below_the_tolerance_get_no_vent():
    from worker.engine.fabrication.vents import high_points

    # A dome of 10 mm with a ripple 0.1 mm deep on its flank: one high point (the top), not two.
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=10.0)
    vertices = np.asarray(sphere.vertices).copy()
    flank = np.linalg.norm(vertices - [7.07, 7.07, 0.0], axis=1) < 2.0
    vertices[flank] *= 1.01
    peaks = high_points(vertices, np.asarray(sphere.faces), np.array([0.0, 1.0, 0.0]))
    assert len(peaks) == 1 and peaks[0].point_mm[1] == vertices[:, 1].max()
    assert len(high_points(vertices, np.asarray(sphere.faces), np.array([0.0, 1.0, 0.0]), 0.0)) > 1


def test_port_beside_a_parting_plane_moves_onto_it():
    # The plane between the two lower sectors of six parts runs straight down from the front axis
    # (normal +x in the mold's frame). A ball's lowest point 2.5 mm beside it would leave a 0.5 mm strip
    # of one part between the port's wall (radius 3 mm) and the plane: the port moves onto the plane,
    # to the ball's floor there; 6 mm away, or on the plane already, it stays.
    from worker.engine.fabrication.mold import _parting_planes
    from worker.engine.fabrication.vents import _lowest_point, _port_on_parting_plane

    planes = _parting_planes(6)
    assert any(
        np.allclose(normal, [1, 0, 0]) and np.allclose(outward, [0, -1, 0]) for normal, outward in planes
    )
    up = np.array([0.0, 1.0, 0.0])
    ball = trimesh.creation.icosphere(subdivisions=5, radius=20.0)
    for x, expected in ((2.5, 0.0), (6.0, 6.0), (0.0, 0.0)):
        vertices = np.asarray(ball.vertices) + [x, -50.0, 0.0]
        lowest = _lowest_point(vertices, up)
        port = _port_on_parting_plane(lowest, up, 3.0, 2.0, planes, vertices, np.asarray(ball.faces))
        assert port[0] == pytest.approx(expected, abs=1e-6 if expected == 0.0 else 0.5)
        # On the ball's surface: 20 mm from its centre, up to the facets.
        assert np.linalg.norm(port - [x, -50.0, 0.0]) == pytest.approx(20.0, abs=0.02)
        assert port @ up - lowest @ up < 0.2
