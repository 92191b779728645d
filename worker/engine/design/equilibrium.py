"""Static equilibrium of one pose with prescribed nodes, for the design optimizers.

Solves dW/dx(x, X) = 0 over the free degrees of freedom with the FEM package's `solve_static`
(Newton, incremental loading with predictors, an energy line search that never accepts an inverted
element; paper eq. 6) on the design model's `ElasticBody`, moved to each rest shape X(alpha),
to a far tighter tolerance than a forward simulation needs (the reduced gradient is only as exact as
the equilibrium). It returns, besides x, the stiffness and the factorization of its free-free block
at the solution: the adjoint method reuses that factor for its extra solve per pose and for the
Gauss-Newton Jacobian.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from worker.engine.errors import InputError
from worker.engine.fem import Dirichlet, PathConstraint, SparseSPDSolver, solve_static
from worker.engine.fem.linear_solver import NotPositiveDefinite
from worker.engine.fem.tolerances import NewtonTolerances

from . import tolerances as tol
from .elastic import ElasticModel

# From this many unknowns on, factor with the FEM package's SparseSPDSolver (MKL PARDISO Cholesky,
# ~25x faster than SuperLU at face-mesh sizes); below it SuperLU's set-up cost is lower.
PARDISO_MIN_DOFS = 3000


class Factor:
    """Factorization of a symmetric matrix with a `solve` for 1 or k right-hand sides.

    Large SPD matrices go to the FEM's SparseSPDSolver (Cholesky); small ones, and large ones that
    are not positive definite, to SuperLU in symmetric mode. Raises RuntimeError when singular.
    """

    def __init__(self, matrix: sp.spmatrix):
        self._spd = None
        if matrix.shape[0] >= PARDISO_MIN_DOFS:
            solver = SparseSPDSolver()
            try:
                solver.factor(sp.csr_matrix(matrix))
                self._spd = solver
                return
            except NotPositiveDefinite:
                pass
        self._lu = spla.splu(
            sp.csc_matrix(matrix),
            permc_spec="MMD_AT_PLUS_A",
            diag_pivot_thresh=0.0,
            options={"SymmetricMode": True},
        )

    def solve(self, rhs: np.ndarray) -> np.ndarray:
        rhs = np.asarray(rhs, dtype=np.float64)
        if self._spd is not None:
            return self._spd.solve(rhs)
        return self._lu.solve(rhs)


@dataclass
class Equilibrium:
    """x_mm: (n, 3) solution; factor: LU of K_ff at x; converged; newton iterations; residual in N."""

    x_mm: np.ndarray
    factor: Factor | None
    stiffness: sp.csr_matrix
    converged: bool
    iterations: int
    residual_norm_n: float


def free_dofs(n_nodes: int, fixed_nodes: np.ndarray) -> np.ndarray:
    """Flat indices of the degrees of freedom of every node not in `fixed_nodes`."""
    mask = np.ones(n_nodes, dtype=bool)
    mask[fixed_nodes] = False
    return (3 * np.flatnonzero(mask)[:, None] + np.arange(3)).ravel()


# load steps of a warm start whose single jump failed
WARM_START_STEPS = 4


def warm_ramp(nodes: np.ndarray, start_mm: np.ndarray, end_mm: np.ndarray):
    """The fixed nodes moved in straight lines from where a warm start has them (t = 0) to their
    targets (t = 1); a Dirichlet's ramps start at rest instead."""
    start_mm, end_mm = np.asarray(start_mm, dtype=np.float64), np.asarray(end_mm, dtype=np.float64)
    return PathConstraint(np.asarray(nodes), lambda t, _rest: start_mm + t * (end_mm - start_mm))


def solve_equilibrium(
    model: ElasticModel,
    rest_mm: np.ndarray,
    fixed_nodes: np.ndarray,
    fixed_positions_mm: np.ndarray,
    x0_mm: np.ndarray | None = None,
    load_steps: int = tol.EQUILIBRIUM_LOAD_STEPS,
    predicted_mm: np.ndarray | None = None,
) -> Equilibrium:
    """Equilibrium with nodes `fixed_nodes` (k,) at `fixed_positions_mm` (k, 3).

    With x0_mm (a warm start, e.g. the previous optimizer iterate) Newton starts there, the jump of
    the fixed nodes from where x0 has them to their targets taken by one predicted load step, then,
    if that fails, in WARM_START_STEPS steps; only then does it fall back to loading the prescribed
    displacement from the rest shape in `load_steps` increments (the FEM's `solve_static`, which
    halves a failing step). A line search's long trial step is the usual case for the split: from
    rest, a wide-open jaw costs many times the Newton iterations. A rest shape with inverted or
    degenerate elements (a warp too strong) has no equilibrium: `converged` is False.

    predicted_mm: a better warm start than x0_mm when there is one (the optimizer's first-order
    prediction of the equilibrium on this rest shape), tried first; x0_mm is the fallback.
    """
    rest = np.ascontiguousarray(rest_mm, dtype=np.float64).reshape(-1, 3)
    free = free_dofs(model.n_nodes, fixed_nodes)
    try:
        body = model.body_at(rest)
    except InputError:  # an inverted or flat element: no equilibrium, no stiffness
        n = 3 * model.n_nodes
        return Equilibrium(rest.copy(), None, sp.csr_matrix((n, n)), False, 0, float("inf"))
    constraints = [Dirichlet.positions(np.asarray(fixed_nodes), fixed_positions_mm)]
    tight = NewtonTolerances(
        relative_residual=tol.EQUILIBRIUM_RESIDUAL_REL, max_iterations_per_step=tol.EQUILIBRIUM_MAX_NEWTON
    )
    result, total = None, 0
    starts = [x for x in (predicted_mm, x0_mm) if x is not None]
    for start in starts:
        start = np.asarray(start, dtype=np.float64).reshape(-1, 3)
        ramp = [warm_ramp(fixed_nodes, start[fixed_nodes], fixed_positions_mm)]
        for steps in (1, WARM_START_STEPS):
            try:
                result = solve_static(body, ramp, load_steps=steps, x0=start, tolerances=tight)
            except InputError:  # the warm start inverts an element of this rest shape
                result = None
                break
            total += result.newton_iterations
            if result.converged:
                break
        if result is not None and result.converged:
            break
    if result is None or not result.converged:
        result = solve_static(body, constraints, load_steps=max(int(load_steps), 1), tolerances=tight)
        total += result.newton_iterations
    x = result.x_mm
    hessian = body.hessian(x)
    ok = result.converged
    try:
        factor = Factor(hessian[free][:, free])
    except RuntimeError:
        factor, ok = None, False
    return Equilibrium(x, factor, hessian, ok, total, float(result.residual_norm_n))
