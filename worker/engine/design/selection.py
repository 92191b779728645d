"""Pose selection: which k of many captured poses inform the thickness optimization most.

The paper picked 8 of 100+ frames by hand. Here the choice is a greedy D-optimal design on the
thickness sensitivities: at the starting skin (alpha = 1) every candidate pose i gives the Jacobian
J_i = d r_i / d alpha of its matching residual (one equilibrium and one multi-column solve with the
factored stiffness, `evaluate_pose(..., "jacobian")`), and the information a set S of poses carries
about alpha is the Gauss-Newton matrix F_S = sum_{i in S} J_i^T J_i. Each pick adds the pose with the
largest gain log det(F_S + J_i^T J_i + delta I) - log det(F_S + delta I), i.e. the one that shrinks the
volume of the alpha confidence ellipsoid most. log det is submodular here, so greedy is within
(1 - 1/e) of the best subset; and a pose that repeats what the set already knows (a near-duplicate
frame, a small motion of an already covered mode) gains little, which is what a hand-picker does.
delta (a small fraction of the mean information) keeps the first picks well defined while fewer
poses than samples have been chosen.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from worker.engine.errors import InputError
from worker.engine.progress import ProgressCallback, report

from .adjoint import PoseEvaluator
from .problem import DesignProblem

# delta = this x mean over candidates of trace(J_i^T J_i) / n_alpha
INFORMATION_FLOOR_FRACTION = 1e-6


@dataclass(frozen=True)
class PoseSelection:
    """selected: candidate indices in pick order; gains: log det increase of each pick (nats);
    information: (n_candidates,) trace of each pose's J_i^T J_i (mm^2 per unit alpha^2);
    log_det: log det(F_S + delta I) of the final set."""

    selected: list[int]
    gains: list[float]
    information: np.ndarray
    log_det: float

    def names(self, problem: DesignProblem) -> list[str]:
        return [problem.poses[i].name for i in self.selected]


def thickness_jacobians(problem: DesignProblem, workers: int = 1) -> list[np.ndarray]:
    """J_i = d r_i / d alpha (3q x n_alpha) of every pose at alpha = 1 (and its given actuation)."""
    if not problem.n_alpha:
        raise InputError("pose selection needs a thickness field to select for")
    if problem.optimize_actuation:
        raise InputError("pose selection works on fixed actuations (fit them first)")
    evaluator = PoseEvaluator(problem, workers)
    try:
        evals = evaluator(problem.initial(), None, "jacobian")
    finally:
        evaluator.close()
    for pose, e in zip(problem.poses, evals, strict=True):
        if not e["converged"]:
            raise RuntimeError(f"the forward simulation of pose '{pose.name}' did not converge")
    return [e["jacobian"][:, : problem.n_alpha] for e in evals]


def greedy_d_optimal(jacobians: list[np.ndarray], k: int) -> PoseSelection:
    """Greedy D-optimal choice of k of the given Jacobians (each rows x n)."""
    if not jacobians:
        raise InputError("no candidate poses to select from")
    if not 1 <= k <= len(jacobians):
        raise InputError(f"cannot select {k} poses from {len(jacobians)} candidates")
    grams = [j.T @ j for j in jacobians]
    n = grams[0].shape[0]
    information = np.array([np.trace(g) for g in grams])
    delta = INFORMATION_FLOOR_FRACTION * max(float(information.mean()) / n, np.finfo(float).tiny)
    current = delta * np.eye(n)
    current_log_det = float(np.linalg.slogdet(current)[1])
    selected: list[int] = []
    gains: list[float] = []
    for _ in range(k):
        best, best_gain = -1, -np.inf
        for i, gram in enumerate(grams):
            if i in selected:
                continue
            sign, log_det = np.linalg.slogdet(current + gram)
            gain = log_det - current_log_det if sign > 0 else -np.inf
            if gain > best_gain:
                best, best_gain = i, gain
        selected.append(best)
        gains.append(float(best_gain))
        current = current + grams[best]
        current_log_det += best_gain
    return PoseSelection(selected, gains, information, current_log_det)


def select_poses(
    problem: DesignProblem, k: int, workers: int = 1, callback: ProgressCallback | None = None
) -> PoseSelection:
    """The k most informative of `problem.poses` for its thickness parameters (module docstring)."""
    if not 1 <= k <= len(problem.poses):
        raise InputError(f"cannot select {k} poses from {len(problem.poses)} candidates")
    report(callback, "select_poses", message=f"thickness sensitivities of {len(problem.poses)} poses")
    selection = greedy_d_optimal(thickness_jacobians(problem, workers), k)
    report(callback, "select_poses", message="selected " + ", ".join(selection.names(problem)))
    return selection


__all__ = ["PoseSelection", "greedy_d_optimal", "select_poses", "thickness_jacobians"]
