"""Pose selection: the greedy D-optimal choice against cases whose answer is known, its guarantee
against brute force, and on the block with a known thickness: the selected poses leave out the
uninformative frames, and the thickness optimized on them alone recovers the truth and matches the
poses left out."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from worker.engine.design import select_poses
from worker.engine.design.adjoint import optimize_adjoint
from worker.engine.design.equilibrium import solve_equilibrium
from worker.engine.design.problem import DesignProblem, FixedRig, Pose, point_errors_mm
from worker.engine.design.selection import greedy_d_optimal
from worker.engine.design.validation import ALPHA_ERROR_REL, MATCH_ERROR_MM, build_recovery_problem
from worker.engine.errors import InputError


def _log_det_gain(jacobians, subset, delta):
    n = jacobians[0].shape[1]
    gram = delta * np.eye(n) + sum(jacobians[i].T @ jacobians[i] for i in subset)
    return np.linalg.slogdet(gram)[1] - n * np.log(delta)


def test_greedy_picks_the_independent_directions_not_the_copies_or_the_faint_ones():
    rng = np.random.default_rng(0)
    basis = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    strong = [np.outer(rng.normal(size=20), basis[:, d]) for d in range(3)]
    candidates = [0.01 * strong[0], strong[0], strong[0].copy(), 0.02 * strong[1], strong[1], strong[2]]
    selection = greedy_d_optimal(candidates, 3)
    assert sorted(selection.selected) in ([1, 4, 5], [2, 4, 5])
    assert all(g > 0 for g in selection.gains)
    assert selection.information[0] < 1e-3 * selection.information[1]


def test_greedy_is_within_its_submodular_guarantee_of_the_best_subset():
    rng = np.random.default_rng(1)
    for _ in range(20):
        jacobians = [rng.normal(size=(6, 4)) * rng.uniform(0.1, 3.0) for _ in range(8)]
        selection = greedy_d_optimal(jacobians, 3)
        n = 4
        delta = 1e-6 * np.mean([np.trace(j.T @ j) for j in jacobians]) / n
        best = max(_log_det_gain(jacobians, s, delta) for s in itertools.combinations(range(8), 3))
        got = _log_det_gain(jacobians, selection.selected, delta)
        assert got >= (1 - 1 / np.e) * best - 1e-9
        assert np.isclose(selection.log_det - n * np.log(delta), got)


def test_bad_selection_sizes_are_refused():
    with pytest.raises(InputError, match="cannot select 3 poses from 2"):
        greedy_d_optimal([np.eye(2), np.eye(2)], 3)
    with pytest.raises(InputError, match="no candidate"):
        greedy_d_optimal([], 1)


@pytest.fixture(scope="module")
def sequence():
    """The block with a random MLS thickness (ground truth), its four informative end-link motions,
    an exact repeat of one of them and two faint frames (3 % of a motion), as a captured sequence
    would hold."""
    problem, alpha_true, _ = build_recovery_problem("block", seed=2, what="thickness")
    rest_true = problem.field.rest(alpha_true)
    poses = list(problem.poses)
    by_name = {p.name: p for p in poses}
    s = poses[0].matching
    for name, source, scale in (("faint_bend", "bend_up", 0.03), ("faint_shear", "shear", 0.03)):
        rig = by_name[source].rig
        rest_links = problem.rest1[rig.fixed_nodes]
        positions = rest_links + scale * (rig.positions(np.zeros(0)) - rest_links)
        eq = solve_equilibrium(problem.model, rest_true, rig.fixed_nodes, positions)
        assert eq.converged
        target = (s @ eq.x_mm.ravel()).reshape(-1, 3)
        poses.append(Pose(name, FixedRig(rig.fixed_nodes, positions), np.zeros(0), s, target))
    twin = by_name["twist"]
    poses.append(Pose("twist_again", twin.rig, twin.actuation, twin.matching, twin.targets_mm.copy()))
    order = [5, 0, 6, 1, 4, 2, 3]  # faint and repeated frames interleaved with the informative ones
    candidates = DesignProblem(
        problem.model, [poses[i] for i in order], problem.field, gamma_undef=problem.gamma_undef
    )
    return candidates, alpha_true


def test_selection_on_a_known_thickness_leaves_out_the_faint_frames_and_recovers_it(sequence):
    candidates, alpha_true = sequence
    selection = select_poses(candidates, 3)
    names = selection.names(candidates)
    assert not {"faint_bend", "faint_shear"} & set(names)
    assert not {"twist", "twist_again"} <= set(names)
    chosen = DesignProblem(
        candidates.model,
        [candidates.poses[i] for i in selection.selected],
        candidates.field,
        gamma_undef=candidates.gamma_undef,
    )
    result = optimize_adjoint(chosen)
    alpha = chosen.alpha(result.x)
    assert result.success
    assert np.abs(alpha - alpha_true).max() / alpha_true.min() <= ALPHA_ERROR_REL
    rest = chosen.field.rest(alpha)
    left_out = [p for i, p in enumerate(candidates.poses) if i not in selection.selected]
    assert len(left_out) == 4
    for pose in left_out:
        positions = pose.rig.positions(pose.actuation)
        eq = solve_equilibrium(candidates.model, rest, pose.rig.fixed_nodes, positions)
        assert point_errors_mm(pose.residual(eq.x_mm)).max() <= MATCH_ERROR_MM, pose.name
