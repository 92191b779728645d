"""Warm-started equilibria: the jump of the fixed nodes starts where the warm start has them (not at
rest), and a long jump ends in the same equilibrium as the solve from rest."""

from __future__ import annotations

import numpy as np

from worker.engine.design import shapes
from worker.engine.design.elastic import ElasticModel
from worker.engine.design.equilibrium import solve_equilibrium, warm_ramp
from worker.engine.design.problem import rotation_matrix
from worker.engine.fem import NeoHookean

MATERIAL = NeoHookean(78_000.0, 0.47)


def _twisted(body, degrees: float) -> np.ndarray:
    """Link b's nodes turned about the block's long axis through its pivot."""
    turn = rotation_matrix(np.radians(degrees) * np.array([1.0, 0.0, 0.0]))
    points = body.points_mm[body.link_b]
    return (points - body.link_pivot_mm) @ turn.T + body.link_pivot_mm


def test_the_warm_ramp_starts_at_the_warm_start():
    start, end = np.zeros((2, 3)), np.ones((2, 3))
    ramp = warm_ramp(np.array([3, 5]), start, end)
    rest = np.full((6, 3), 7.0)  # a Dirichlet ramp would start here
    assert np.allclose(ramp.targets_at(0.0, rest), start)
    assert np.allclose(ramp.targets_at(0.25, rest), 0.25)
    assert np.allclose(ramp.targets_at(1.0, rest), end)


def test_a_long_warm_jump_reaches_the_equilibrium_from_rest():
    body = shapes.block(60.0, 20.0, 10.0, cells=(12, 4, 2))
    model = ElasticModel(body.tets, len(body.points_mm), MATERIAL)
    fixed = np.concatenate([body.link_a, body.link_b])

    def positions(degrees):
        return np.concatenate([body.points_mm[body.link_a], _twisted(body, degrees)])

    near = solve_equilibrium(model, body.points_mm, fixed, positions(10.0))
    warm = solve_equilibrium(model, body.points_mm, fixed, positions(150.0), x0_mm=near.x_mm)
    cold = solve_equilibrium(model, body.points_mm, fixed, positions(150.0), load_steps=12)
    assert near.converged and warm.converged and cold.converged
    assert np.max(np.linalg.norm(warm.x_mm - cold.x_mm, axis=1)) < 1e-6
