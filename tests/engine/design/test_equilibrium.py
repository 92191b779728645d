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


def test_the_predicted_start_reaches_the_same_equilibrium_in_fewer_newton_iterations():
    from worker.engine.design.adjoint import evaluate_pose, predicted_start
    from worker.engine.design.validation import build_recovery_problem

    problem, _, _ = build_recovery_problem("shell", 0)
    z = np.ones(problem.n_params)
    at_z = evaluate_pose(problem, 0, z, None, "jacobian")
    step = np.zeros(problem.n_params)
    step[: problem.n_alpha] = -np.linspace(0.05, 0.3, problem.n_alpha)  # thinner, unevenly
    start = predicted_start(problem, 0, at_z, step)
    assert isinstance(start, tuple)  # (the old equilibrium, the prediction)
    rest, pose = problem.rest(z + step), problem.poses[0]
    positions = pose.rig.positions(problem.actuation(z + step, 0))
    plain = solve_equilibrium(problem.model, rest, pose.rig.fixed_nodes, positions, at_z["x"])
    predicted = solve_equilibrium(
        problem.model, rest, pose.rig.fixed_nodes, positions, start[0], predicted_mm=start[1]
    )
    assert plain.converged and predicted.converged
    assert np.max(np.linalg.norm(predicted.x_mm - plain.x_mm, axis=1)) < 1e-8
    assert predicted.iterations < plain.iterations, (predicted.iterations, plain.iterations)
