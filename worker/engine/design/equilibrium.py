"""Static equilibrium of one pose with prescribed nodes, for the design optimizers.

Solves dW/dx(x, X) = 0 over the free degrees of freedom by Newton's method with incremental loading
of the prescribed positions and a backtracking line search on the energy that never accepts an
inverted element (paper eq. 6). Unlike the general FEM solver it returns the factorization of the
free-free stiffness at the solution: the adjoint method reuses it for its extra solve per pose and
the Gauss-Newton Jacobian, which is why the design package keeps its own small solver.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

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
            from worker.engine.fem import SparseSPDSolver
            from worker.engine.fem.linear_solver import NotPositiveDefinite

            solver = SparseSPDSolver()
            try:
                solver.factor(sp.csr_matrix(matrix))
                self._spd = solver
                return
            except NotPositiveDefinite:
                pass
        self._lu = spla.splu(
            sp.csc_matrix(matrix), permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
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


def _newton(model, rest, x, free, max_iter):
    g = model.gradient_n(x, rest)[free]
    g0 = np.linalg.norm(g)
    target = max(tol.EQUILIBRIUM_RESIDUAL_REL * g0, tol.EQUILIBRIUM_RESIDUAL_ABS_N)
    energy = model.energy_nmm(x, rest)
    if not np.isfinite(energy):
        return x, False, 0
    it = 0
    while np.linalg.norm(g) > target and it < max_iter:
        it += 1
        k = model.hessian(x, rest)[free][:, free]
        try:
            d = -Factor(k).solve(g)
        except RuntimeError:
            d = None
        if d is None or not np.all(np.isfinite(d)) or d @ g >= 0:
            # Far from equilibrium the true stiffness may be indefinite: take the PSD-projected one.
            k = model.hessian(x, rest, project_psd=True)[free][:, free]
            k = k + sp.identity(k.shape[0]) * (1e-8 * abs(k.diagonal()).mean())
            d = -Factor(k).solve(g)
        step = 1.0
        for _ in range(tol.LINE_SEARCH_MAX):
            trial = x.copy()
            trial.ravel()[free] += step * d
            e_trial = model.energy_nmm(trial, rest)
            if np.isfinite(e_trial) and e_trial <= energy + tol.ARMIJO_C * step * (d @ g):
                break
            # Near the solution energy changes drown in rounding (|g.d| << eps |E|); there the
            # residual itself is the merit function.
            if np.isfinite(e_trial) and abs(e_trial - energy) <= 1e-10 * abs(energy) and (
                    np.linalg.norm(model.gradient_n(trial, rest)[free]) < np.linalg.norm(g)):
                break
            step *= tol.LINE_SEARCH_SHRINK
        else:
            # No decrease representable in the energy: converged if at the rounding floor.
            return x, bool(np.linalg.norm(g) <= 10 * target), it
        x, energy = trial, e_trial
        g = model.gradient_n(x, rest)[free]
        if step * np.max(np.abs(d)) <= tol.EQUILIBRIUM_STEP_MM and np.linalg.norm(g) <= 10 * target:
            # Rounding floor: Newton no longer moves the nodes; the residual is as small as it gets.
            return x, True, it
    return x, bool(np.linalg.norm(g) <= target), it


def _predict(model, rest, x, free, fixed_dofs, fixed_values):
    """Move the prescribed nodes to their next load-step values and the free nodes by the linear
    response -K_ff^-1 K_fD dx_D: far fewer Newton iterations, and no element inverted by a jump of
    the boundary alone. Falls back to moving only the prescribed nodes if the prediction inverts."""
    k = model.hessian(x, rest, project_psd=True)
    jump = fixed_values - x.ravel()[fixed_dofs]
    plain = x.copy()
    plain.ravel()[fixed_dofs] = fixed_values
    try:
        kff = k[free][:, free]
        dxf = -Factor(kff + sp.identity(kff.shape[0]) * (1e-10 * abs(kff.diagonal()).mean())).solve(
            k[free][:, fixed_dofs] @ jump)
    except RuntimeError:
        return plain
    predicted = plain.copy()
    predicted.ravel()[free] += dxf
    return predicted if np.isfinite(model.energy_nmm(predicted, rest)) else plain


def solve_equilibrium(
    model: ElasticModel,
    rest_mm: np.ndarray,
    fixed_nodes: np.ndarray,
    fixed_positions_mm: np.ndarray,
    x0_mm: np.ndarray | None = None,
    load_steps: int = tol.EQUILIBRIUM_LOAD_STEPS,
) -> Equilibrium:
    """Equilibrium with nodes `fixed_nodes` (k,) at `fixed_positions_mm` (k, 3).

    With x0_mm (a warm start, e.g. the previous optimizer iterate) Newton starts there with the fixed
    nodes moved to their targets; if that state is inverted or Newton fails it falls back to loading
    the prescribed displacement from the rest shape in `load_steps` increments.
    """
    rest = np.asarray(rest_mm, dtype=np.float64).reshape(-1, 3)
    free = free_dofs(model.n_nodes, fixed_nodes)
    x, ok, total = None, False, 0
    if x0_mm is not None:
        x = np.array(x0_mm, dtype=np.float64).reshape(-1, 3)
        x[fixed_nodes] = fixed_positions_mm
        if np.isfinite(model.energy_nmm(x, rest)):
            x, ok, total = _newton(model, rest, x, free, tol.EQUILIBRIUM_MAX_NEWTON)
    steps = max(int(load_steps), 1)
    while not ok and steps <= tol.EQUILIBRIUM_MAX_LOAD_STEPS:
        x = rest.copy()
        start = rest[fixed_nodes]
        fixed_dofs = (3 * np.asarray(fixed_nodes)[:, None] + np.arange(3)).ravel()
        for s in range(1, steps + 1):
            x = _predict(model, rest, x, free, fixed_dofs,
                         (start + (s / steps) * (fixed_positions_mm - start)).ravel())
            x, ok, it = _newton(model, rest, x, free, tol.EQUILIBRIUM_MAX_NEWTON)
            total += it
            if not np.isfinite(model.energy_nmm(x, rest)):
                break
        steps *= 2  # a failed load path is retried with smaller increments
    hessian = model.hessian(x, rest)
    kff = hessian[free][:, free]
    try:
        factor = Factor(kff)
    except RuntimeError:
        factor, ok = None, False
    residual = float(np.linalg.norm(model.gradient_n(x, rest)[free]))
    return Equilibrium(x, factor, hessian, ok, total, residual)
