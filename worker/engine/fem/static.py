"""Static equilibrium (paper eq. 6): Newton with incremental loading, line search and a predictor.

The constraints (and gravity) are ramped over the load steps t_i = i/k. Each step starts from a
predictor, the best (smallest residual) of:
- the tangent (Euler) step from the previous equilibrium, K_ff Δx_f = −g_f − K_fc Δx_c with the
  constrained increment Δx_c and the load increment: it removes the first-order part of the step's
  out-of-balance force, which both cuts Newton iterations and keeps the first tangent of the step
  positive definite (starting Newton with the constrained nodes jumped ahead and the rest left behind
  strains a boundary layer of elements into compression whose tangent is indefinite, the trap where a
  Cholesky-only Newton fails);
- on the first step, a second-order Taylor step x + Δt v + Δt²/2 a along the equilibrium path, with
  the path's curvature a from K a = −D²g[v, v] (a central second difference of the forces): on the
  60k-tet slab stretch it leaves a residual 20× smaller than the tangent step and saves the two
  extra Newton factorizations the first step needed;
- from the second step on, the cubic Hermite extrapolation through the last two equilibria and
  their path tangents dx/dt (O(h⁴) instead of O(h²) error).
Predictor solves reuse the factorization at hand (the last Newton tangent of the previous step;
its right-hand sides go through the factor together). Near the solution (residual below 1e-4 of
the step's first) Newton takes chord steps with the last factorization while they contract the
residual ≥10× each, so a typical step costs one assembly + factorization and one chord step.

Newton iterations solve K_ff d = −g_f by sparse Cholesky (symbolic analysis reused); if the
factorization meets a non-positive pivot the definiteness fix applies (default: per-element PSD
projection of the element stiffnesses; alternative: the paper's identity shift K + σI, σ grown
×10 until the factorization succeeds). The backtracking line search is on the total energy, which is
infinite for any inverted element, so no accepted step inverts an element. A step converges when the
free-dof force residual is below 1e-8 of the step's first residual (the linearized out-of-balance
force that the predictor removes) or below an absolute round-off floor. A step that fails is halved,
down to an increment of 1e-9 of the load.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.sparse as sp

from worker.engine.errors import InputError
from worker.engine.progress import ProgressCallback, report

from .body import ElasticBody
from .constraints import Dirichlet
from .linear_solver import NotPositiveDefinite, SparseSPDSolver
from .mesh import mean_edge_length_mm
from .tolerances import DEFAULT_NEWTON, NewtonTolerances

log = logging.getLogger(__name__)
MJ_PER_NMM = 1.0  # N·mm = mJ
J_PER_NMM = 1e-3
DEFINITENESS_FIXES = ("project", "shift")
# step of the central difference that gives the constrained path's velocity d(targets)/dt
TANGENT_DT = 1e-6
# the second-order predictor's probes: x ± h·v with h·max|v| this fraction of the mean edge length
# (central second difference of the forces: truncation ~1e-6, round-off ~1e-10 relative), and the
# step of the constrained path's second difference d²(targets)/dt²
CURVATURE_PROBE_EDGE_FRACTION = 1e-3
CURVATURE_DT = 1e-3
# a load increment this small is a failed solve, not a step to halve again (halving further ends in
# an increment that rounds to zero and a predictor through two equilibria at the same t)
MIN_LOAD_INCREMENT = 1e-9
# refinement sweeps of the predictor's solves (they reuse a factorization of a nearby stiffness)
PREDICTOR_REFINEMENT_SWEEPS = 1  # measured: 2 sweeps saved no iteration on slab or shell


@dataclass
class StaticResult:
    """Outcome of `solve_static`. x_mm: (n, 3) final positions; reaction_forces_n: (c, 3), the
    force each constraint exerts on the body; history: one record per Newton iterate."""

    x_mm: np.ndarray
    converged: bool
    newton_iterations: int
    load_steps: int
    residual_norm_n: float
    energy_j: float
    reaction_forces_n: np.ndarray
    linear_solver: str
    history: list[dict[str, Any]] = field(default_factory=list)
    wall_seconds: float = 0.0
    message: str = ""
    factorizations: int = 0
    definiteness_fixes: int = 0
    step_cuts: int = 0


class _ReducedSystem:
    """Maps the full CSR stiffness onto the upper triangle of its free-free block, by a fixed
    index array (built once), so every iteration hands the solver the same pattern."""

    def __init__(self, body: ElasticBody, free: np.ndarray) -> None:
        indptr, indices = body.hessian_pattern()
        rows = np.repeat(np.arange(body.n_dofs), np.diff(indptr))
        keep = free[rows] & free[indices] & (indices >= rows)
        self.take = np.flatnonzero(keep)
        renumber = np.cumsum(free) - 1
        self.n = int(free.sum())
        counts = np.bincount(renumber[rows[keep]], minlength=self.n)
        self.indptr = np.zeros(self.n + 1, dtype=np.int32)
        np.cumsum(counts, out=self.indptr[1:])
        self.indices = renumber[indices[keep]].astype(np.int32)
        self.diagonal = np.flatnonzero(self.indices == np.repeat(np.arange(self.n), counts))

    def upper(self, K: sp.csr_matrix, shift: float = 0.0) -> sp.csr_matrix:
        data = K.data[self.take]
        if shift:
            data[self.diagonal] += shift
        return sp.csr_matrix((data, self.indices, self.indptr), shape=(self.n, self.n))


def _constraint_layout(body: ElasticBody, constraints: list[Dirichlet]) -> np.ndarray:
    """(3n,) bool of prescribed dofs; refuses out-of-range nodes and nodes in two constraints."""
    n = body.mesh.n_nodes
    owner = np.full(n, -1)
    fixed = np.zeros((n, 3), dtype=bool)
    for index, constraint in enumerate(constraints):
        nodes = constraint.nodes
        if nodes.min() < 0 or nodes.max() >= n:
            bad = int(nodes[(nodes < 0) | (nodes >= n)][0])
            raise InputError(f"constraint {index} names node {bad}, but the mesh has nodes 0..{n - 1}")
        clash = nodes[owner[nodes] >= 0]
        if len(clash):
            raise InputError(
                f"node {int(clash[0])} is in constraint {int(owner[clash[0]])} and constraint {index}"
            )
        owner[nodes] = index
        fixed[nodes] |= constraint.constrained_axes[None, :]
    # nodes no tet references carry no stiffness: they stay where they are
    fixed[~body.referenced_nodes] = True
    return fixed.ravel()


def _hermite(
    t: float, t0: float, x0: np.ndarray, v0: np.ndarray, t1: float, x1: np.ndarray, v1: np.ndarray
) -> np.ndarray:
    """Cubic Hermite through (t0, x0, v0) and (t1, x1, v1), evaluated at t (here t > t1)."""
    span = t1 - t0
    s = (t - t0) / span
    return (
        (2 * s**3 - 3 * s**2 + 1) * x0
        + (s**3 - 2 * s**2 + s) * span * v0
        + (-2 * s**3 + 3 * s**2) * x1
        + (s**3 - s**2) * span * v1
    )


def _predict(
    body: ElasticBody,
    free: np.ndarray,
    t: float,
    x_prev: np.ndarray,
    t_prev: float,
    velocity: np.ndarray,
    earlier: tuple[np.ndarray, float, np.ndarray] | None,
    increment: np.ndarray,
    correction: np.ndarray,
    max_halvings: int,
    quadratic: np.ndarray | None = None,
) -> np.ndarray | None:
    """Starting state of the step to t: the linearized (tangent) step, or — once an earlier
    equilibrium and its path tangent are known — the cubic Hermite extrapolation through both
    equilibria and their tangents dx/dt, whichever has the smaller residual (error O(h⁴) instead of
    O(h²); it typically saves one or two Newton iterations per step). Backtracks the linear
    correction if it inverts elements; None if nothing valid is found (the step is then halved)."""
    linear = x_prev + increment
    linear[free] += correction
    candidates = [linear]
    names = ["linear"]
    if quadratic is not None:
        candidates.append(quadratic)
        names.append("quadratic")
    if earlier is not None:
        x_earlier, t_earlier, v_earlier = earlier
        cubic = linear.copy()
        cubic[free] = _hermite(t, t_earlier, x_earlier, v_earlier, t_prev, x_prev, velocity)[free]
        candidates.append(cubic)
        names.append("cubic")
    best, best_residual = None, np.inf
    for index, candidate in enumerate(candidates):
        if np.isfinite(body.energy_nmm(candidate.reshape(-1, 3), load_factor=t)):
            residual = float(np.linalg.norm(body.gradient_n(candidate, load_factor=t)[free]))
            log.debug("predictor %s: residual %.3e N", names[index], residual)
            if residual < best_residual:
                best, best_residual = candidate, residual
    if best is not None:
        return best
    alpha = 0.5
    for _ in range(max_halvings):
        x = x_prev + increment
        x[free] += alpha * correction
        if np.isfinite(body.energy_nmm(x.reshape(-1, 3), load_factor=t)):
            return x
        alpha *= 0.5
    return None


def _second_order_start(
    body: ElasticBody,
    free: np.ndarray,
    fixed: np.ndarray,
    x_prev: np.ndarray,
    t_prev: float,
    t: float,
    g: np.ndarray,
    K: sp.csr_matrix,
    velocity: np.ndarray,
    targets,
    refined_solve,
    edge_mm: float,
) -> np.ndarray | None:
    """x(t) ≈ x_prev + Δt v + Δt²/2 a along the equilibrium path, a = d²x/dt² from differentiating
    g(x(t), t) = 0 twice: K_ff a_f = −D²g[v, v]_f − K_fc a_c (gravity is linear in x and t and drops
    out). None when the probe states are not valid."""
    speed = float(np.abs(velocity[free]).max(initial=0.0))
    if speed == 0.0:
        return None
    h = CURVATURE_PROBE_EDGE_FRACTION * edge_mm / speed
    plus, minus = x_prev + h * velocity, x_prev - h * velocity
    if not all(np.isfinite(body.energy_nmm(probe.reshape(-1, 3))) for probe in (plus, minus)):
        return None
    curvature = (body.gradient_n(plus, t_prev) + body.gradient_n(minus, t_prev) - 2.0 * g) / h**2
    acceleration = np.zeros_like(x_prev)
    acceleration[fixed] = (
        targets(t_prev + CURVATURE_DT) - 2.0 * targets(t_prev) + targets(t_prev - CURVATURE_DT)
    ) / CURVATURE_DT**2
    acceleration[free] = refined_solve(K, -curvature[free] - (K @ acceleration)[free])
    dt = t - t_prev
    start = x_prev + dt * velocity + 0.5 * dt**2 * acceleration
    start[fixed] = targets(t)
    return start


def solve_static(
    body: ElasticBody,
    constraints: list[Dirichlet],
    load_steps: int = 10,
    x0: np.ndarray | None = None,
    callback: ProgressCallback | None = None,
    tolerances: NewtonTolerances | None = None,
    solver: SparseSPDSolver | None = None,
    definiteness_fix: str = "project",
) -> StaticResult:
    """Minimize elastic + gravity energy subject to `constraints`, ramped over `load_steps` steps.

    x0: (n, 3) mm starting positions (default: rest); constrained components are overwritten by
    their targets. solver: reuse a `SparseSPDSolver` (and its symbolic analysis) across calls with
    the same body and constraint layout. definiteness_fix: "project" or "shift" (module docstring).
    """
    if isinstance(load_steps, bool) or not isinstance(load_steps, int | np.integer) or load_steps < 1:
        raise InputError(f"load_steps must be a positive integer, got {load_steps!r}")
    if definiteness_fix not in DEFINITENESS_FIXES:
        raise ValueError(f"definiteness_fix must be one of {DEFINITENESS_FIXES}")
    return _LoadPath(
        body,
        constraints,
        x0,
        callback,
        tolerances or DEFAULT_NEWTON,
        solver or SparseSPDSolver(),
        definiteness_fix,
    ).run(load_steps)


class _Stiffness:
    """The factorization of the free-free block of the stiffness at hand, with the definiteness fix
    when Cholesky fails, and the solves with it."""

    def __init__(
        self, body: ElasticBody, free: np.ndarray, solver: SparseSPDSolver, definiteness_fix: str
    ) -> None:
        self.body, self.free, self.solver, self.definiteness_fix = body, free, solver, definiteness_fix
        self.reduced = _ReducedSystem(body, free)
        self.factorizations = self.fixes = 0
        self.last_fixed = False
        self.factored: sp.csr_matrix | None = None

    def solve(self, b: np.ndarray) -> np.ndarray:
        return self.solver.solve(b) if self.reduced.n else np.zeros_like(b)

    def refined_solve(self, K: sp.csr_matrix, rhs: np.ndarray) -> np.ndarray:
        """Solve K_ff y = rhs, rhs (n_free,) or (n_free, k), with the factorization at hand (possibly
        of an earlier iterate's stiffness) plus a few refinement sweeps against K itself: each sweep
        costs one solve and one product and shrinks the error by about ‖K_old⁻¹(K − K_old)‖ (≈1e-2
        here). Several right-hand sides go through the factor together: a triangular solve is bound
        by reading the factor, so two columns cost little more than one."""
        y = self.solve(rhs)
        if self.last_fixed or K is self.factored:
            # a projected/shifted factor is no preconditioner for an indefinite K; and a factor of K
            # itself needs no refinement
            return y
        full = np.zeros((K.shape[0],) + rhs.shape[1:])
        for _ in range(PREDICTOR_REFINEMENT_SWEEPS):
            full[self.free] = y
            y = y + self.solve(rhs - (K @ full)[self.free])
        return y

    def factor(self, K: sp.csr_matrix, x: np.ndarray) -> None:
        """Factor the free block of K, applying the definiteness fix if Cholesky fails."""
        reduced, solver = self.reduced, self.solver
        if reduced.n == 0:
            return
        self.factorizations += 1
        self.last_fixed = False
        self.factored = K
        try:
            solver.factor(reduced.upper(K), upper=True)
            return
        except NotPositiveDefinite:
            self.fixes += 1
            self.last_fixed = True
        if self.definiteness_fix == "project":
            K = self.body.hessian(x.reshape(-1, 3), project_psd=True)
            self.factorizations += 1
            try:
                solver.factor(reduced.upper(K), upper=True)
                return
            except NotPositiveDefinite:
                pass  # projected but singular (e.g. a floppy set of projected elements): shift it
        scale = float(np.mean(np.abs(K.data[reduced.take][reduced.diagonal])))
        shift = 1e-6 * scale
        while True:
            self.factorizations += 1
            try:
                solver.factor(reduced.upper(K, shift), upper=True)
                return
            except NotPositiveDefinite:
                shift *= 10.0
                if shift > 1e6 * scale:
                    raise


class _LoadPath:
    """Incremental loading from the start to load fraction 1: at each step a predictor from the last
    equilibrium, then Newton with line search; a failed step is halved from the last equilibrium.

    Between steps it keeps the last equilibrium (`x_prev` at `t_prev`), the gradient `g` there and the
    last factored tangent `K`, which the next predictor works with."""

    def __init__(
        self,
        body: ElasticBody,
        constraints: list[Dirichlet],
        x0: np.ndarray | None,
        callback: ProgressCallback | None,
        tol: NewtonTolerances,
        solver: SparseSPDSolver,
        definiteness_fix: str,
    ) -> None:
        self.started = time.perf_counter()
        self.body, self.constraints, self.callback, self.tol = body, constraints, callback, tol
        self.rest = body.rest_points_mm
        self.fixed = _constraint_layout(body, constraints)
        self.free = ~self.fixed
        self.x_prev = (
            (self.rest if x0 is None else np.asarray(x0, dtype=np.float64).reshape(self.rest.shape))
            .ravel()
            .copy()
        )
        if not np.all(np.isfinite(self.x_prev)):
            raise InputError("x0 contains NaN or infinite values")
        self.stiffness = _Stiffness(body, self.free, solver, definiteness_fix)
        moduli = body.material.shear_modulus_mpa + body.material.bulk_modulus_mpa
        self.edge_mm = mean_edge_length_mm(self.rest, body.mesh.tets)
        # the residual below which an equilibrium is reached whatever the step's first residual
        self.floor = (
            tol.absolute_residual_factor
            * moduli
            * self.edge_mm**2
            * np.sqrt(max(self.stiffness.reduced.n, 1))
        )
        # The energy's round-off is set by its terms, not its total: an element's μ/2 (J^(-2/3) I₁ − 3)
        # is a difference of O(μ V) quantities, so under a small motion the sum is tiny while its
        # rounding stays ~1e-16 μ V. Judged against the total alone, an exact Newton step whose
        # gain is below that rounding was refused and the step cut again and again.
        self.energy_scale_nmm = body.material.shear_modulus_mpa * float(body.rest_volumes_mm3.sum())
        self.t_prev = 0.0
        self.earlier: tuple[np.ndarray, float, np.ndarray] | None = None  # equilibrium before x_prev, dx/dt
        self.history: list[dict[str, Any]] = []
        self.total_iterations = 0

    def targets(self, t: float) -> np.ndarray:
        """The prescribed values of the fixed dofs at load fraction t."""
        full = self.x_prev.copy()  # only the fixed entries are used
        for constraint in self.constraints:
            axes = constraint.constrained_axes
            values = constraint.targets_at(t, self.rest)
            block = full.reshape(-1, 3)[constraint.nodes]
            block[:, axes] = values[:, axes]
            full.reshape(-1, 3)[constraint.nodes] = block
        return full[self.fixed]

    def run(self, load_steps: int) -> StaticResult:
        body, tol, free, fixed = self.body, self.tol, self.free, self.fixed
        # the tangent at the starting state, for the first predictor
        energy, self.g, self.K = body.energy_gradient_hessian(self.x_prev.reshape(-1, 3), load_factor=0.0)
        if not np.isfinite(energy):
            raise InputError("the starting positions invert at least one element")
        self.stiffness.factor(self.K, self.x_prev)
        pending = [i / load_steps for i in range(1, load_steps + 1)]
        cuts, steps_done = 0, 0
        converged, message = True, "converged"
        x = self.x_prev
        while pending:
            t = pending[0]
            x, step_ok, first_residual, residual, iterations_here = self._step(t, len(pending) > 1)
            if step_ok:
                pending.pop(0)
                steps_done += 1
                continue
            # ---- the step failed: go back to the last equilibrium and halve the increment
            halfway = 0.5 * (self.t_prev + t)
            if cuts >= tol.max_step_cuts * load_steps or halfway - self.t_prev <= MIN_LOAD_INCREMENT:
                converged, message = False, f"load step to t={t:.4g} failed after {cuts} step cuts"
                if x is None or not np.isfinite(body.energy_nmm(x.reshape(-1, 3), load_factor=t)):
                    x = self.x_prev
                break
            cuts += 1
            log.info(
                "load step to t=%.6g failed (first residual %.3g N, last %.3g N after %d iterations, "
                "reactions %.3g N); halving the increment",
                t,
                first_residual,
                residual,
                iterations_here,
                float(np.linalg.norm(self.g[fixed])),
            )
            pending.insert(0, halfway)
            _, self.g, self.K = body.energy_gradient_hessian(
                self.x_prev.reshape(-1, 3), load_factor=self.t_prev
            )
            self.stiffness.factor(self.K, self.x_prev)

        final_t = 1.0 if converged else self.t_prev
        x_final = (self.x_prev if converged else x).reshape(-1, 3).copy()
        g_final = body.gradient_n(x_final, load_factor=final_t)
        reactions = np.zeros((len(self.constraints), 3))
        g_nodes = g_final.reshape(-1, 3)
        for index, constraint in enumerate(self.constraints):
            reactions[index] = np.where(
                constraint.constrained_axes, g_nodes[constraint.nodes].sum(axis=0), 0.0
            )
        return StaticResult(
            x_mm=x_final,
            converged=converged,
            newton_iterations=self.total_iterations,
            load_steps=steps_done,
            residual_norm_n=float(np.linalg.norm(g_final[free])),
            energy_j=body.energy_nmm(x_final, load_factor=final_t) * J_PER_NMM,
            reaction_forces_n=reactions,
            linear_solver=self.stiffness.solver.name,
            history=self.history,
            wall_seconds=time.perf_counter() - self.started,
            message=message,
            factorizations=self.stiffness.factorizations,
            definiteness_fixes=self.stiffness.fixes,
            step_cuts=cuts,
        )

    def _step(self, t: float, more_to_come: bool):
        """One load step from the last equilibrium to t: (x, reached, first residual, last residual,
        Newton iterations). When reached, the equilibrium becomes the last one."""
        free, fixed, K, x_prev, t_prev = self.free, self.fixed, self.K, self.x_prev, self.t_prev
        load_ext = self.body.gravity_load_n
        # ---- predictor: linearized step from the previous equilibrium (K, g at x_prev)
        increment = np.zeros_like(x_prev)
        increment[fixed] = self.targets(t) - x_prev[fixed]
        rhs = -(self.g + K @ increment)[free] + (t - t_prev) * load_ext[free]
        first_residual = float(np.linalg.norm(rhs))
        # path tangent dx/dt at x_prev: K_ff v_f = f_ext_f − K_fc v_c, v_c = d(targets)/dt
        velocity = np.zeros_like(x_prev)
        refined_solve = self.stiffness.refined_solve
        if self.earlier is not None or more_to_come:
            velocity[fixed] = (self.targets(t_prev + TANGENT_DT) - self.targets(t_prev - TANGENT_DT)) / (
                2 * TANGENT_DT
            )
            both = refined_solve(K, np.column_stack([rhs, load_ext[free] - (K @ velocity)[free]]))
            correction, velocity[free] = both[:, 0], both[:, 1]
        else:
            correction = refined_solve(K, rhs)
        quadratic = None
        if self.earlier is None and more_to_come:
            # no earlier equilibrium for the cubic predictor (the first step): a second-order Taylor
            # step along the path instead, x_prev + Δt v + Δt²/2 a, from d²g/dt² = K a + D²g[v, v]
            # = 0 with D²g[v, v] by a central second difference of the forces (two gradient
            # evaluations and one solve with the factor at hand, against an extra Newton iteration)
            quadratic = _second_order_start(
                self.body,
                free,
                fixed,
                x_prev,
                t_prev,
                t,
                self.g,
                K,
                velocity,
                self.targets,
                refined_solve,
                self.edge_mm,
            )
        x = _predict(
            self.body,
            free,
            t,
            x_prev,
            t_prev,
            velocity,
            self.earlier,
            increment,
            correction,
            self.tol.max_halvings,
            quadratic,
        )
        if x is None:
            return x, False, first_residual, float(np.linalg.norm(self.g[free])), 0
        x, reached, residual, iterations = self._newton(x, t, first_residual)
        if reached:
            self.earlier = (x_prev, t_prev, velocity)
            self.x_prev, self.t_prev = x, t
        return x, reached, first_residual, residual, iterations

    def _newton(self, x: np.ndarray, t: float, first_residual: float):
        """Newton with line search at load fraction t from the predictor x: (x, reached, residual,
        iterations). Keeps `g` (at the returned x) and the last factored `K`."""
        body, tol, free = self.body, self.tol, self.free
        chord_ok, previous_residual = False, np.inf
        iterations_here = 0
        residual = np.inf
        for _ in range(tol.max_iterations_per_step + 1):
            energy, self.g = body.energy_gradient(x.reshape(-1, 3), load_factor=t)
            g = self.g
            residual = float(np.linalg.norm(g[free]))
            if chord_ok and residual > previous_residual / tol.chord_min_reduction:
                chord_ok = False  # the old factorization no longer contracts fast enough
            self.history.append(
                {
                    "load_fraction": t,
                    "iteration": iterations_here,
                    "residual_norm_n": residual,
                    "step_first_residual_n": first_residual,
                    "energy_j": energy * J_PER_NMM,
                }
            )
            report(
                self.callback,
                "simulate",
                iteration=self.total_iterations,
                objective=energy * J_PER_NMM,
                residual_norm_n=residual,
                message=f"load fraction {t:.4g}",
            )
            if residual <= max(tol.relative_residual * first_residual, self.floor):
                # the next predictor works with the last factored tangent (taken one or two
                # iterations before this equilibrium, within ~1e-4 of the step's residual):
                # its solves are then exact, where the tangent at the equilibrium itself would
                # cost an assembly and a refinement sweep per step for no fewer iterations
                return x, True, residual, iterations_here
            if iterations_here == tol.max_iterations_per_step:
                break
            window = tol.stagnation_window
            if iterations_here >= window and self.history[-1 - window]["residual_norm_n"] < (
                tol.stagnation_factor * residual
            ):
                break
            # near the solution a chord step with the factorization at hand is nearly as good
            # as a Newton step and costs no assembly of K nor factorization
            chord = chord_ok and residual <= tol.chord_below * first_residual
            if not chord:
                self.K = body.hessian(x.reshape(-1, 3))
                self.stiffness.factor(self.K, x)
                chord_ok = tol.chord_below > 0
            previous_residual = residual
            d = self.stiffness.solve(-g[free])
            slope = float(g[free] @ d)
            if slope >= 0:  # not a descent direction (cannot happen for an SPD solve)
                d, slope = -g[free], -(residual**2)
            alpha, trial = self._line_search(x, d, energy, slope, residual, t)
            self.history[-1]["step_length"] = alpha
            self.history[-1]["chord"] = chord
            iterations_here += 1
            self.total_iterations += 1
            if trial is None:
                break
            x = trial
        return x, False, residual, iterations_here

    def _line_search(
        self, x: np.ndarray, d: np.ndarray, energy: float, slope: float, residual: float, t: float
    ) -> tuple[float, np.ndarray | None]:
        """Backtracking on the energy (Armijo) along d: (step length, trial), (0, None) if none found."""
        body, tol, free = self.body, self.tol, self.free
        alpha = 1.0
        for _ in range(tol.max_halvings):
            trial = x.copy()
            trial[free] += alpha * d
            trial_energy = body.energy_nmm(trial.reshape(-1, 3), load_factor=t)
            if np.isfinite(trial_energy):
                if trial_energy <= energy + tol.armijo * alpha * slope:
                    return alpha, trial
                scale = max(abs(energy), abs(trial_energy), self.energy_scale_nmm)
                flat = tol.energy_roundoff_relative * scale
                if abs(trial_energy - energy) <= flat:
                    # energy is flat to round-off here: judge the step by the residual
                    if np.linalg.norm(body.gradient_n(trial, load_factor=t)[free]) < residual:
                        return alpha, trial
            alpha *= 0.5
        return 0.0, None
