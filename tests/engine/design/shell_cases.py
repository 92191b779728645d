"""The validation's shell with targets its own 6-sample thickness field cannot represent exactly: the
expressions simulated on a rest shape from a richer 20-sample field. Shared by the bounds and the
optimizer tests, which differ in the richer field's values and in what they add to the targets."""

from __future__ import annotations

import numpy as np

from worker.engine.design import shapes
from worker.engine.design.equilibrium import Equilibrium, solve_equilibrium
from worker.engine.design.problem import DesignProblem
from worker.engine.design.thickness import build_thickness_field
from worker.engine.design.validation import build_recovery_problem

RICH_SAMPLES = 20


def shell_on_rich_thickness(seed: int, alpha: np.ndarray) -> tuple[DesignProblem, list[Equilibrium]]:
    """The shell's recovery problem and, per pose, its equilibrium on the rest shape of a 20-sample
    field (mesh seed + 7) at `alpha` (20,)."""
    problem, _, _ = build_recovery_problem("shell", seed)
    body = shapes.shell()
    rich = build_thickness_field(
        body.points_mm,
        body.outer_triangles,
        np.r_[body.link_a, body.link_b],
        body.inner_nodes,
        RICH_SAMPLES,
        seed=seed + 7,
        taper_radius_mm=5.5,
    )
    rest = rich.rest(np.asarray(alpha, dtype=np.float64))
    equilibria = [
        solve_equilibrium(problem.model, rest, pose.rig.fixed_nodes, pose.rig.positions(np.zeros(0)))
        for pose in problem.poses
    ]
    return problem, equilibria
