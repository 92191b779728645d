"""The paper's penalty method (Sec. 6.1, eqs. 10 and 16-18), selectable as `--method penalty`.

Unknowns are the free deformed positions of every pose x^_1..x^_m together with the parameters z:
E(x^, z) = sum_i gamma/2 |g_i|^2 + 1/2 |S_i x_i - q_i|^2 + E_reg(z), with g_i = dW/dx^ the residual
force of pose i. Newton's method on E uses the paper's approximation of the second derivatives of the
first term without third derivatives of W: with C_i = d g_i / d(x^_i, z) = [K_ff | dg/dalpha | K_fD J_D]
the Hessian is gamma C_i^T C_i + R_i^T R_i + H_reg (R_i the Jacobian of the matching residual), which is
symmetric and positive semidefinite by construction. Each step solves that sparse system directly,
backtracks until E decreases, and adds a growing multiple of the identity when the step fails
(Nocedal & Wright). Poses start from forward simulations with incremental loading, and z from 1.
"""

from __future__ import annotations

import time

import numpy as np
import scipy.sparse as sp

from worker.engine.errors import InputError
from worker.engine.progress import ProgressCallback, report

from . import tolerances as tol
from .adjoint import DesignResult, _scatter
from .equilibrium import Factor, free_dofs, solve_equilibrium
from .problem import DesignProblem, point_errors_mm
from .record import Checkpoint, ConvergenceRecord


def check_penalty_size(free_nodes: int, n_poses: int) -> None:
    """Refuse, before any work, a penalty problem too large to finish: it couples every pose's state in
    one Newton system whose gamma K^T K block fills in far beyond K's pattern. Measured on this
    project's machines: 8 poses of the 60k-tet face (336k state unknowns) ran past 10 minutes at up
    to 9.1 GB (docs/benchmarks.md); the limit leaves room below that."""
    unknowns = 3 * free_nodes * n_poses
    if unknowns > tol.PENALTY_MAX_STATE_UNKNOWNS:
        raise InputError(
            f"the penalty method would couple {n_poses} poses' {unknowns:,} state unknowns in one Newton "
            f"system (at most {tol.PENALTY_MAX_STATE_UNKNOWNS:,}: above that it needs over 8 GB and 10 "
            f"minutes); use the adjoint method or fewer poses"
        )


class PenaltyObjective:
    """E(y) of eq. (16)-(18) over y = [x^_1, ..., x^_m, z], with gradient and GN Hessian."""

    def __init__(self, problem: DesignProblem, gamma: float | None = None):
        self.problem = problem
        n = problem.model.n_nodes
        self.free = [free_dofs(n, p.rig.fixed_nodes) for p in problem.poses]
        self.fixed_dofs = [(3 * p.rig.fixed_nodes[:, None] + np.arange(3)).ravel() for p in problem.poses]
        sizes = [len(f) for f in self.free]
        self.offsets = np.r_[0, np.cumsum(sizes)]
        self.n_z = problem.n_params
        self.n = int(self.offsets[-1]) + self.n_z
        if gamma is None:
            rest = problem.rest1
            k = np.median(np.abs(problem.model.hessian(rest, rest).diagonal()))
            gamma = tol.PENALTY_WEIGHT / k**2
        self.gamma = float(gamma)

    def split(self, y: np.ndarray):
        z = y[self.offsets[-1] :]
        return [y[self.offsets[i] : self.offsets[i + 1]] for i in range(len(self.free))], z

    def positions(self, y: np.ndarray) -> list[np.ndarray]:
        """Full deformed positions (n, 3) of every pose."""
        xh, z = self.split(y)
        out = []
        for i, pose in enumerate(self.problem.poses):
            x = np.empty(3 * self.problem.model.n_nodes)
            x[self.free[i]] = xh[i]
            x[self.fixed_dofs[i]] = pose.rig.positions(self.problem.actuation(z, i)).ravel()
            out.append(x.reshape(-1, 3))
        return out

    def pack(self, xs: list[np.ndarray], z: np.ndarray) -> np.ndarray:
        return np.concatenate([x.ravel()[f] for x, f in zip(xs, self.free, strict=True)] + [z])

    def project_thickness(self, y: np.ndarray) -> np.ndarray:
        """y with its thickness samples clipped to the problem's bounds: the warp is a convex
        combination of the samples, so this keeps every node within [the thinnest warp, its gap]
        exactly (the paper penalized w > 1, which only makes it small)."""
        if not self.problem.n_alpha:
            return y
        lo, hi = self.problem.bounds()
        a = self.problem.n_alpha
        y = y.copy()
        start = int(self.offsets[-1])
        y[start : start + a] = np.clip(y[start : start + a], lo[:a], hi[:a])
        return y

    def _actuation_range(self, z):
        if not self.problem.optimize_actuation:
            return 0.0, np.zeros_like(z), np.zeros_like(z)
        lo, hi = self.problem.bounds()
        a = self.problem.n_alpha
        lo, hi = lo[a:], hi[a:]
        zp = z[a:]
        over, under = np.maximum(zp - hi, 0), np.maximum(lo - zp, 0)
        w = tol.GAMMA_ACTUATION_RANGE
        g = np.zeros_like(z)
        d = np.zeros_like(z)
        g[a:] = 2 * w * (over - under)
        d[a:] = 2 * w * ((over > 0) | (under > 0))
        return w * float(over @ over + under @ under), g, d

    def value(self, y: np.ndarray) -> tuple[float, list[np.ndarray], float]:
        """(E, residuals r_i, max residual force norm); E = inf for an inverted rest or pose."""
        problem = self.problem
        xs = self.positions(y)
        z = self.split(y)[1]
        rest = problem.rest(z)
        reg, _, _ = problem.regularization(z, derivatives=False)
        act, _, _ = self._actuation_range(z)
        total, rs, force = reg + act, [], 0.0
        if not np.isfinite(reg):
            return np.inf, [], np.inf
        for i, pose in enumerate(problem.poses):
            if not np.isfinite(problem.model.energy_nmm(xs[i], rest)):
                return np.inf, [], np.inf
            g = problem.model.gradient_n(xs[i], rest)[self.free[i]]
            r = pose.residual(xs[i])
            total += 0.5 * self.gamma * float(g @ g) + 0.5 * float(r @ r)
            rs.append(r)
            force = max(force, float(np.linalg.norm(g)))
        return total, rs, force

    def derivatives(self, y: np.ndarray):
        """(gradient (n,), Hessian approximation (n x n) sparse symmetric PSD)."""
        problem, model = self.problem, self.problem.model
        xs = self.positions(y)
        z = self.split(y)[1]
        rest = problem.rest(z)
        _, greg, hreg = problem.regularization(z)
        _, gact, dact = self._actuation_range(z)
        grad = np.zeros(self.n)
        n_x = int(self.offsets[-1])
        grad[n_x : n_x + problem.n_alpha] += greg
        grad[n_x:] += gact
        hzz = np.zeros((self.n_z, self.n_z))
        hzz[: problem.n_alpha, : problem.n_alpha] += hreg
        hzz += np.diag(dact)
        diag_blocks, coupling = [], []
        mixed_d = None
        for i, pose in enumerate(problem.poses):
            free, fixed = self.free[i], self.fixed_dofs[i]
            k_full = model.hessian(xs[i], rest)
            kff = k_full[free][:, free]
            g = model.gradient_n(xs[i], rest)[free]
            r = pose.residual(xs[i])
            s_f, s_d = pose.matching[:, free], pose.matching[:, fixed]
            nz_local = problem.n_alpha + (pose.rig.n_params if problem.optimize_actuation else 0)
            gz = np.zeros((len(free), nz_local))  # dg_i / dz_i
            rz = np.zeros((s_f.shape[0], nz_local))  # dr_i / dz_i
            if problem.n_alpha:
                mixed_d = (model.mixed(xs[i], rest) @ problem.field.jacobian)[free]
                gz[:, : problem.n_alpha] = mixed_d.toarray()
            if nz_local > problem.n_alpha:
                jd = pose.rig.jacobian(problem.actuation(z, i))
                gz[:, problem.n_alpha :] = k_full[free][:, fixed] @ jd
                rz[:, problem.n_alpha :] = s_d @ jd
            idx = _scatter(problem, i, np.zeros(nz_local))
            gam = self.gamma
            grad[self.offsets[i] : self.offsets[i + 1]] = gam * (kff.T @ g) + s_f.T @ r
            grad[n_x + idx] += gam * (gz.T @ g) + rz.T @ r
            diag_blocks.append((gam * (kff.T @ kff) + s_f.T @ s_f).tocsr())
            cz = np.zeros((len(free), self.n_z))
            cz[:, idx] = gam * (kff.T @ gz) + s_f.T @ rz
            coupling.append(sp.csr_matrix(cz))
            hzz[np.ix_(idx, idx)] += gam * gz.T @ gz + rz.T @ rz
        m = len(problem.poses)
        rows = []
        for i in range(m):
            row = [None] * (m + 1)
            row[i] = diag_blocks[i]
            row[m] = coupling[i]
            rows.append(row)
        rows.append([c.T for c in coupling] + [sp.csr_matrix(hzz)])
        hess = sp.bmat(rows, format="csr")
        return grad, hess


def optimize_penalty(
    problem: DesignProblem,
    max_iterations: int = tol.OPTIMIZER_MAX_ITERATIONS,
    callback: ProgressCallback | None = None,
    checkpoint_dir=None,
    gamma: float | None = None,
    stage: str = "optimize",
) -> DesignResult:
    """Minimize eq. (16)-(18) by the paper's Newton iteration; returns a DesignResult whose poses_x_mm
    are exact equilibria re-solved at the final parameters (the penalty states are only near them)."""
    start = time.perf_counter()
    obj = PenaltyObjective(problem, gamma)
    z = problem.initial()
    checkpoint = Checkpoint(
        checkpoint_dir,
        {
            "method": "penalty",
            "n": obj.n,
            "z0": z.tolist(),
            "poses": [p.name for p in problem.poses],
            "meta": problem.meta.get("signature"),
        },
    )
    state = checkpoint.load()
    record = ConvergenceRecord(state["rows"] if state else None)
    iteration = 0
    if state:
        y, iteration = state["y"], int(state["iteration"])
    else:
        rest = problem.rest(z)
        xs = []
        for i, pose in enumerate(problem.poses):
            eq = solve_equilibrium(
                problem.model,
                rest,
                pose.rig.fixed_nodes,
                pose.rig.positions(problem.actuation(z, i)),
                x0_mm=pose.x0_mm,
            )
            xs.append(eq.x_mm)
        y = obj.pack(xs, z)
    f, rs, force = obj.value(y)
    if not record.rows:
        record.add(iteration, f, np.concatenate([point_errors_mm(r) for r in rs]), force, 0.0)
    shift = 0.0
    message, success = "maximum iterations reached", False
    while iteration < max_iterations:
        match = sum(0.5 * float(r @ r) for r in rs)
        if match <= tol.OPTIMIZER_OBJECTIVE_FLOOR_MM2 * len(rs) and force <= 1e-9:
            message, success = "objective at floor", True
            break
        grad, hess = obj.derivatives(y)
        diag = np.maximum(np.abs(hess.diagonal()), 1e-300)
        accepted = False
        for _ in range(12):
            mat = hess + sp.diags(shift * diag + 1e-14 * diag)
            try:
                step = -Factor(mat).solve(grad)
            except RuntimeError:
                step = None
            if step is None or not np.all(np.isfinite(step)) or step @ grad >= 0:
                shift = max(10 * shift, tol.PENALTY_DAMPING_START)
                continue
            t = 1.0
            for _ls in range(tol.LINE_SEARCH_MAX):
                trial = obj.project_thickness(y + t * step)
                f_t, rs_t, force_t = obj.value(trial)
                if f_t <= f + tol.ARMIJO_C * float((trial - y) @ grad):
                    accepted = True
                    break
                t *= tol.LINE_SEARCH_SHRINK
            if accepted:
                break
            shift = max(10 * shift, tol.PENALTY_DAMPING_START)
        if not accepted:
            message, success = "no descent step found", f <= 1e-12
            break
        dz = float(np.max(np.abs((trial - y)[obj.offsets[-1] :]))) if obj.n_z else 0.0
        dy = float(np.max(np.abs(trial - y)))
        y, f, rs, force = trial, f_t, rs_t, force_t
        shift = shift / 10 if shift > tol.PENALTY_DAMPING_START else 0.0
        iteration += 1
        errs = np.concatenate([point_errors_mm(r) for r in rs])
        row = record.add(iteration, f, errs, force, dz)
        checkpoint.save(record.rows, y=y, iteration=iteration)
        report(
            callback,
            stage,
            iteration=iteration,
            total=max_iterations,
            objective=f,
            residual_norm_n=force,
            match_error_mean_mm=row["match_error_mean_mm"],
            match_error_max_mm=row["match_error_max_mm"],
        )
        if dy <= tol.OPTIMIZER_STEP_TOL * (1 + np.max(np.abs(y))):
            message, success = "step below tolerance", True
            break
    z = obj.split(y)[1]
    rest = problem.rest(z)
    finals, residual = [], 0.0
    for i, (pose, x) in enumerate(zip(problem.poses, obj.positions(y), strict=True)):
        eq = solve_equilibrium(
            problem.model, rest, pose.rig.fixed_nodes, pose.rig.positions(problem.actuation(z, i)), x0_mm=x
        )
        finals.append(eq.x_mm)
        residual = max(residual, eq.residual_norm_n)
        success = success and eq.converged
    return DesignResult(
        z,
        f,
        iteration,
        success,
        message,
        finals,
        record.rows,
        time.perf_counter() - start,
        residual,
        "penalty",
    )
