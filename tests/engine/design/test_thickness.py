"""Thickness parameterization (paper Sec. 6.2): the MLS warp is a non-negative partition of unity (so
sample bounds bound every node), the unwarped shape at alpha = 1, a fixed outer surface, links held
with a smooth taper, warping along h n, the density-driven sample placement, and the bad settings
that must be refused."""

from __future__ import annotations

import numpy as np
import pytest

from worker.engine.design import shapes
from worker.engine.design.elastic import ElasticModel
from worker.engine.design.problem import DesignProblem, FixedRig, Pose, embedding_matrix
from worker.engine.design.thickness import build_thickness_field, mls_weights, place_samples
from worker.engine.errors import InputError
from worker.engine.fem import NeoHookean


def test_mls_warp_stays_between_its_samples():
    rng = np.random.default_rng(0)
    samples = rng.uniform(0, 10, (9, 2))
    query = np.r_[rng.uniform(0, 10, (50, 2)), [[1e4, -1e4]]]  # one point far from every sample
    phi = mls_weights(query, samples, 3.0)
    assert np.all(phi >= 0) and np.allclose(phi.sum(1), 1.0)
    # A convex combination: whatever the heights, w never leaves [min alpha, max alpha], so the box
    # bounds on the samples bound the warp at every node (the affine fit overshoots by ~6 %).
    for _ in range(20):
        alpha = rng.uniform(0.2, 1.0, 9)
        w = phi @ alpha
        assert w.min() >= alpha.min() - 1e-12 and w.max() <= alpha.max() + 1e-12
    assert np.allclose(phi @ np.full(9, 0.7), 0.7)
    # A non-constant field is smoothed, not interpolated: the MLS warp is a low-pass field.
    bump = np.zeros(9)
    bump[0] = 1.0
    assert (mls_weights(samples[:1], samples, 3.0) @ bump)[0] < 1.0


def test_warp_tapers_smoothly_into_a_link():
    # A block fine along x (1.25 mm), links at both ends, the whole free region thinned to 20 %:
    # a mask would step w from 1 to 0.2 across one element at the freeze radius (0.64 / mm here);
    # the taper bounds the slope by that of the smoothstep, 1.5 (1 - 0.2) / radius.
    body = shapes.block(cells=(48, 4, 2))
    radius_mm = 6.0
    links = np.r_[body.link_a, body.link_b]
    field = build_thickness_field(
        body.points_mm, body.outer_triangles, links, body.inner_nodes, 6, taper_radius_mm=radius_mm
    )
    w = field.warp(np.full(6, 0.2))
    assert np.allclose(w[links], 1.0) and np.allclose(w[body.outer_nodes], 1.0)
    x = body.points_mm[:, 0]
    assert np.allclose(w[(x > radius_mm + 1e-9) & (x < 60 - radius_mm - 1e-9) & ~field.frozen], 0.2)
    pairs = [[0, 1], [0, 2], [0, 3], [1, 2], [1, 3], [2, 3]]
    edges = np.unique(np.sort(body.tets[:, pairs].reshape(-1, 2), 1), axis=0)
    inner = ~np.isin(edges, body.outer_nodes).any(1)  # the outer surface itself is held at w = 1
    e = edges[inner]
    lengths = np.linalg.norm(body.points_mm[e[:, 0]] - body.points_mm[e[:, 1]], axis=1)
    slope = np.abs(w[e[:, 0]] - w[e[:, 1]]) / lengths
    assert slope.max() <= 1.5 * 0.8 / radius_mm + 1e-9
    # Around a link that is not held (design.frozen_regions leaves it out) the warp still reaches 1 on
    # it, but over one node spacing (1.25 mm) instead of the taper radius.
    field = build_thickness_field(
        body.points_mm,
        body.outer_triangles,
        links,
        body.inner_nodes,
        6,
        taper_radius_mm=radius_mm,
        held_link_nodes=body.link_a,
    )
    w = field.warp(np.full(6, 0.2))
    assert np.allclose(w[body.link_b], 1.0)
    near_b = (x > 60 - radius_mm) & (x < 60 - 1.2) & ~field.frozen
    assert near_b.any() and np.allclose(w[near_b], 0.2)
    near_a = (x < radius_mm) & ~field.frozen
    assert near_a.any() and np.all(w[near_a] > 0.2 + 1e-6)


def test_field_geometry_on_block():
    body = shapes.block()
    field = build_thickness_field(
        body.points_mm,
        body.outer_triangles,
        np.r_[body.link_a, body.link_b],
        body.inner_nodes,
        6,
        taper_radius_mm=5.5,
    )
    assert np.allclose(field.rest(np.ones(6)), body.points_mm)
    alpha = np.full(6, 0.5)
    warped = field.rest(alpha)
    moved = np.linalg.norm(warped - body.points_mm, axis=1) > 1e-12
    assert not moved[body.outer_nodes].any()
    assert not moved[body.link_a].any() and not moved[body.link_b].any()
    # Within the taper radius the thinning is partial (a smoothstep of the distance to the link).
    tapered = (np.abs(body.points_mm[:, 0] - 5.0) < 1e-9) & ~np.isin(np.arange(len(moved)), body.outer_nodes)
    assert np.all((field.taper[tapered] > 0) & (field.taper[tapered] < 1))
    # Uniform alpha = 0.5 halves the thickness of every fully free node along the block's normal (z).
    free = field.taper >= 1.0
    free[body.outer_nodes] = False
    assert np.allclose(warped[free, :2], body.points_mm[free, :2])
    assert np.allclose(10.0 - warped[free, 2], 0.5 * (10.0 - body.points_mm[free, 2]))
    assert np.allclose(field.thickness_mm(alpha)[free[body.inner_nodes]], 5.0)
    assert np.all(field.thickness_mm(alpha) <= field.gap_mm + 1e-12)
    # dX/dalpha is the constant matrix the optimizers precompute.
    a2 = np.random.default_rng(1).uniform(0.5, 1, 6)
    assert np.allclose(field.rest(a2).ravel() - body.points_mm.ravel(), field.jacobian @ (a2 - 1))


def test_samples_follow_density():
    grid = np.stack(np.meshgrid(np.linspace(0, 1, 40), np.linspace(0, 1, 40)), -1).reshape(-1, 2)
    dens = np.where(grid[:, 0] < 0.5, 16.0, 1.0)
    picked = place_samples(grid, dens, 30, seed=0)
    assert len(np.unique(picked, axis=0)) == 30
    assert (picked[:, 0] < 0.5).sum() > 2 * (picked[:, 0] >= 0.5).sum()


def test_bad_settings_are_refused():
    body = shapes.block()
    links = np.r_[body.link_a, body.link_b]
    with pytest.raises(InputError, match="more MLS samples"):
        build_thickness_field(body.points_mm, body.outer_triangles, links, body.inner_nodes, 10_000)
    with pytest.raises(InputError, match="no free region"):
        build_thickness_field(
            body.points_mm, body.outer_triangles, links, body.inner_nodes, 6, taper_radius_mm=100.0
        )
    field = build_thickness_field(
        body.points_mm, body.outer_triangles, links, body.inner_nodes, 6, taper_radius_mm=5.5
    )
    model = ElasticModel(body.tets, len(body.points_mm), NeoHookean.from_moduli(30e3, 400e3))
    s = embedding_matrix(body.points_mm[body.outer_nodes], body.points_mm, body.tets)
    pose = Pose("p", FixedRig(links, body.points_mm[links]), np.zeros(0), s, body.points_mm[body.outer_nodes])
    with pytest.raises(InputError, match="above the available gap"):
        DesignProblem(model, [pose], field, min_thickness_mm=12.0)


def test_embedding_reproduces_points():
    body = shapes.shell()
    rng = np.random.default_rng(2)
    tets = body.tets[rng.integers(0, len(body.tets), 40)]
    w = rng.dirichlet(np.ones(4), 40)
    pts = np.einsum("qk,qkd->qd", w, body.points_mm[tets])
    s = embedding_matrix(pts, body.points_mm, body.tets)
    assert np.allclose((s @ body.points_mm.ravel()).reshape(-1, 3), pts, atol=1e-10)


def test_thinning_leaves_each_node_its_share_of_the_thickness_to_the_face():
    # A "nose": a block whose outer side rises in a bump twice the block's height, the free region
    # thinned to a share s of its thickness (10 smoothing iterations, as the optimizer builds its
    # field). The gap is the distance to the face side itself, and thinning to s leaves every inner
    # node s times that from it. Offsets to the smoothed outer surface, which lies well inside the
    # bump, moved the nodes above it inward and those below it outward, onto it: the gap read up to
    # 9 mm off the thickness, and the nose collapsed (on the demo's test mesh a uniform s = 0.2 folded
    # 370 rest tets, 43 now; s = 0.5 folded 39, 9 now; what is left folds beside the links).
    import trimesh

    from worker.engine.design.adjoint import tet_volumes_mm3

    body = shapes.block(length_mm=60.0, width_mm=40.0, cells=(24, 12, 4))
    x, y, z = body.points_mm.T
    points = np.c_[x, y, z * (1.0 + 1.0 * np.exp(-((x - 30.0) ** 2 + (y - 20.0) ** 2) / 10.0**2))]
    links = np.r_[body.link_a, body.link_b]
    field = build_thickness_field(
        points,
        body.outer_triangles,
        links,
        body.inner_nodes,
        12,
        smoothing_iterations=10,
        taper_radius_mm=5.0,
    )
    outer = trimesh.Trimesh(points, body.outer_triangles, process=False)
    inner = body.inner_nodes
    assert np.allclose(field.gap_mm, trimesh.proximity.closest_point(outer, points[inner])[1], atol=1e-9)
    free = field.taper[inner] >= 1.0
    for share in (0.5, 0.3):
        warped = field.rest(np.full(12, share))
        distance = trimesh.proximity.closest_point(outer, warped[inner])[1]
        assert np.allclose(distance[free], share * field.gap_mm[free], atol=1e-6)
    halved = tet_volumes_mm3(field.rest(np.full(12, 0.5)), body.tets)
    assert np.all(halved > 0.05 * tet_volumes_mm3(points, body.tets))
