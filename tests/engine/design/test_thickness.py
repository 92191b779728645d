"""Thickness parameterization (paper Sec. 6.2): MLS partition of unity and affine reproduction, the
unwarped shape at alpha = 1, a fixed outer surface and frozen link regions, warping along h n, the
density-driven sample placement, and the bad settings that must be refused."""

from __future__ import annotations

import numpy as np
import pytest

from worker.engine.design import shapes
from worker.engine.design.elastic import ElasticModel
from worker.engine.design.problem import DesignProblem, FixedRig, Pose, embedding_matrix
from worker.engine.design.thickness import build_thickness_field, mls_weights, place_samples
from worker.engine.errors import InputError


def test_mls_reproduces_affine_fields():
    rng = np.random.default_rng(0)
    samples = rng.uniform(0, 10, (9, 2))
    query = rng.uniform(0, 10, (50, 2))
    phi = mls_weights(query, samples, 3.0)
    assert np.allclose(phi.sum(1), 1.0)
    alpha = 0.7 + 0.02 * samples[:, 0] - 0.03 * samples[:, 1]  # an affine height field
    assert np.allclose(phi @ alpha, 0.7 + 0.02 * query[:, 0] - 0.03 * query[:, 1])
    # A non-affine field is smoothed, not interpolated: the MLS warp is a low-pass field.
    bump = np.zeros(9)
    bump[0] = 1.0
    assert (mls_weights(samples[:1], samples, 3.0) @ bump)[0] < 1.0


def test_field_geometry_on_block():
    body = shapes.block()
    field = build_thickness_field(body.points_mm, body.outer_triangles, np.r_[body.link_a, body.link_b],
                                  body.inner_nodes, 6, freeze_radius_mm=5.5)
    assert np.allclose(field.rest(np.ones(6)), body.points_mm)
    alpha = np.full(6, 0.5)
    warped = field.rest(alpha)
    moved = np.linalg.norm(warped - body.points_mm, axis=1) > 1e-12
    assert not moved[body.outer_nodes].any()
    assert not moved[body.link_a].any() and not moved[body.link_b].any()
    assert not moved[np.abs(body.points_mm[:, 0] - 5.0) < 1e-9].any()  # within the freeze radius
    # Uniform alpha = 0.5 halves the thickness of every free node along the block's normal (z).
    free = ~field.frozen
    assert np.allclose(warped[free, :2], body.points_mm[free, :2])
    assert np.allclose(10.0 - warped[free, 2], 0.5 * (10.0 - body.points_mm[free, 2]))
    assert np.allclose(field.thickness_mm(alpha)[free[body.inner_nodes]], 5.0)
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
        build_thickness_field(body.points_mm, body.outer_triangles, links, body.inner_nodes, 6,
                              freeze_radius_mm=100.0)
    field = build_thickness_field(body.points_mm, body.outer_triangles, links, body.inner_nodes, 6,
                                  freeze_radius_mm=5.5)
    model = ElasticModel(body.tets, len(body.points_mm), 0.03, 0.4)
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
