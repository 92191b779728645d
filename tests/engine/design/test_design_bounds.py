"""What the thickness bounds promise the user, on shapes where the answer is known: no node ends up
thicker than its gap to the head (even where the best match would want more silicone), and where the
head already leaves less than the minimum thickness nothing is penalized that no design could meet."""

from __future__ import annotations

import numpy as np
import pytest
from shell_cases import shell_on_rich_thickness

from worker.engine.design import shapes
from worker.engine.design.adjoint import optimize_adjoint
from worker.engine.design.elastic import ElasticModel
from worker.engine.design.penalty import optimize_penalty
from worker.engine.design.problem import DesignProblem, FixedRig, Pose
from worker.engine.design.thickness import build_thickness_field, thin_spots
from worker.engine.fem import NeoHookean


def _thicker_targets(seed: int):
    """The shell's recovery problem with targets simulated on a skin that is thicker than the gap over
    part of it (a richer 20-sample warp up to 1.5) and thinner elsewhere: the unconstrained optimum
    puts silicone inside the head."""
    problem, equilibria = shell_on_rich_thickness(seed, np.where(np.arange(20) % 2 == 0, 1.5, 0.5))
    poses = []
    for pose, eq in zip(problem.poses, equilibria, strict=True):
        assert eq.converged
        poses.append(
            Pose(
                pose.name,
                pose.rig,
                pose.actuation,
                pose.matching,
                (pose.matching @ eq.x_mm.ravel()).reshape(-1, 3),
            )
        )
    return DesignProblem(problem.model, poses, problem.field, gamma_undef=1e-9)


@pytest.mark.parametrize("method", ["adjoint", "penalty"])
def test_no_node_ends_thicker_than_its_gap(method):
    problem = _thicker_targets(seed=3)
    result = (optimize_adjoint if method == "adjoint" else optimize_penalty)(problem, max_iterations=25)
    alpha = problem.alpha(result.x)
    field = problem.field
    assert np.isclose(alpha.max(), 1.0, atol=1e-9)  # the optimum presses against the bound
    warp = field.warp(alpha)
    assert warp.max() <= 1.0 + 1e-12
    assert np.all(field.thickness_mm(alpha) <= field.gap_mm + 1e-9)
    # and so no node of the optimized rest shape lies beyond the head's surface (the inner side)
    rest = problem.rest(result.x)
    # (the offset h n points from the outer surface into the skin, toward the head)
    depth = np.einsum(
        "ij,ij->i",
        rest - field.rest1_mm,
        field.offset_mm / np.maximum(np.linalg.norm(field.offset_mm, axis=1), 1e-12)[:, None],
    )
    assert depth.max() <= 1e-9


def _wedge():
    """The block with its inner side tilted: the gap to the head runs from 10 mm at x = 0 to 4 mm at
    x = 60, so a 7 mm minimum cannot be met over the thin half whatever the design."""
    body = shapes.block()
    points = body.points_mm.copy()
    points[:, 2] = 10.0 - (10.0 - points[:, 2]) * (1.0 - 0.6 * points[:, 0] / 60.0)
    return body, points


def test_a_minimum_the_head_cannot_give_is_reported_not_penalized():
    body, points = _wedge()
    links = np.r_[body.link_a, body.link_b]
    field = build_thickness_field(
        points, body.outer_triangles, links, body.inner_nodes, 6, taper_radius_mm=5.5
    )
    model = ElasticModel(body.tets, len(points), NeoHookean.from_moduli(30e3, 400e3))
    pose = Pose(
        "rest", FixedRig(links, points[links]), np.zeros(0), np.zeros((0, 3 * len(points))), np.zeros((0, 3))
    )
    problem = DesignProblem(model, [pose], field, min_thickness_mm=7.0)
    value, grad, _ = problem.regularization(np.ones(6))
    # The unwarped skin is as thick as the head allows everywhere: nothing to push against.
    assert value <= 1e-20 and np.abs(grad).max() <= 1e-12  # (the elastic term's rounding only)
    spots = thin_spots(field, 7.0)
    assert spots["inner_nodes"] > 0 and spots["gap_min_mm"] == pytest.approx(4.0)
    # Thinning still costs where the head allows the minimum, and where it does not (below its gap).
    value, grad, _ = problem.regularization(np.full(6, 0.5))
    assert value > 0 and np.all(grad <= 0)


def test_a_penalty_problem_too_large_to_finish_is_refused_before_it_starts():
    from worker.engine.design.penalty import check_penalty_size
    from worker.engine.errors import InputError

    check_penalty_size(free_nodes=2_500, n_poses=8)  # the 10k test mesh
    with pytest.raises(InputError, match="336,000 state unknowns"):
        check_penalty_size(free_nodes=14_000, n_poses=8)  # the 60k face that ran 10 min at 9 GB
