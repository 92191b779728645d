"""The adjoint method (beyond the paper): exact equilibrium per pose, gradients by adjoints.

For parameters z = [alpha, p_act,1..m], every pose is solved to equilibrium g_f(x, X(alpha), p) = 0
(Newton, warm-started from the previous iterate). The reduced objective
J(z) = sum_i 1/2 |S_i x_i(z) - q_i|^2 + E_reg(alpha) then has the exact gradient
dJ/dz = -lambda_i^T dg_f/dz + (S_D^T r)^T dx_D/dp with K_ff lambda_i = S_f^T r_i, one extra solve
with the stiffness already factored for the last Newton step. The Gauss-Newton variant solves with
all columns dg_f/dz at once to get the Jacobian of the residuals, and steps by a projected
Levenberg-Marquardt on the Gauss-Newton model (a trust region in all but name; the model gains a
secant estimate of the residuals' curvature, as NL2SOL's does) with the parameter bounds as true
bounds, until the projected gradient is small; `solver="lbfgsb"` uses
SciPy's L-BFGS-B on (J, dJ/dz) instead. Per-pose work is independent and runs in worker processes,
or through a `Spread` (spread.py) wherever that sends it.
"""

from __future__ import annotations

import multiprocessing
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg as sl
import scipy.optimize as so
import scipy.sparse as sp

from worker.engine.fem.mesh import signed_volumes_mm3
from worker.engine.progress import ProgressCallback, report

from . import tolerances as tol
from .equilibrium import free_dofs, solve_equilibrium
from .problem import DesignProblem, point_errors_mm
from .record import Checkpoint, ConvergenceRecord
from .spread import Spread, start_pool_worker


@dataclass
class DesignResult:
    """SciPy-style result: x (z), fun, nit, success, message; plus the per-pose equilibria x_mm,
    the convergence rows, the number of equilibrium solves and the wall time."""

    x: np.ndarray
    fun: float
    nit: int
    success: bool
    message: str
    poses_x_mm: list[np.ndarray]
    history: list[dict] = field(default_factory=list)
    wall_seconds: float = 0.0
    residual_norm_n: float = 0.0
    method: str = "adjoint"


def evaluate_pose(problem: DesignProblem, i: int, z: np.ndarray, x0: np.ndarray | None, mode: str) -> dict:
    """Equilibrium of pose i at parameters z; mode 'value', 'gradient' (adjoint) or 'jacobian'.
    x0: the warm start (n, 3) or None, or a pair (warm start, predicted equilibrium or None).

    Returns x (n, 3), r (3q,), residual_norm_n, converged, and for 'gradient' `grad` (n_alpha + n_p_i,)
    of 1/2|r|^2, for 'jacobian' `jacobian` (3q, n_alpha + n_p_i) of r and `dx_dalpha` (n_free,
    n_alpha) float32, the equilibrium's free coordinates' derivative in the thickness parameters.
    """
    model, pose = problem.model, problem.poses[i]
    rest = problem.rest(z)
    p = problem.actuation(z, i)
    fixed = pose.rig.fixed_nodes
    x0, predicted = x0 if isinstance(x0, tuple) else (x0, None)
    eq = solve_equilibrium(model, rest, fixed, pose.rig.positions(p), x0, predicted_mm=predicted)
    r = pose.residual(eq.x_mm)
    out = {
        "x": eq.x_mm,
        "r": r,
        "residual_norm_n": eq.residual_norm_n,
        "converged": eq.converged and eq.factor is not None,
    }
    if mode == "value" or not out["converged"]:
        return out
    free = free_dofs(model.n_nodes, fixed)
    fixed_dofs = (3 * fixed[:, None] + np.arange(3)).ravel()
    s_f, s_d = pose.matching[:, free], pose.matching[:, fixed_dofs]
    blocks = []
    if problem.n_alpha:
        blocks.append((model.mixed(eq.x_mm, rest) @ problem.field.jacobian)[free])
    jd = None
    if problem.optimize_actuation and pose.rig.n_params:
        jd = pose.rig.jacobian(p)
        blocks.append(sp.csr_matrix(eq.stiffness[free][:, fixed_dofs] @ jd))
    if not blocks:
        return out
    dg = sp.hstack(blocks).tocsr()  # dg_f / dz_i  (n_free, n_alpha + n_p_i)
    if mode == "gradient":
        lam = eq.factor.solve(s_f.T @ r)
        grad = -(dg.T @ lam)
        if jd is not None:
            grad[problem.n_alpha :] += jd.T @ (s_d.T @ r)
        out["grad"] = grad
    else:
        dx = -eq.factor.solve(dg.toarray())
        jac = np.asarray(s_f @ dx)
        if problem.n_alpha:
            # How the equilibrium moves with the thickness: the next trial's Newton starts from
            # x + dx/dalpha · dalpha instead of x (single precision: a start needs no more).
            out["dx_dalpha"] = dx[:, : problem.n_alpha].astype(np.float32)
        if jd is not None:
            jac[:, problem.n_alpha :] += s_d @ jd
        out["jacobian"] = jac
    return out


# Shares of the predicted move tried, in order, until one leaves every element right side out.
PREDICTOR_SHARES = (1.0, 0.5, 0.25)


def predicted_start(problem: DesignProblem, i: int, evaluation: dict, dz: np.ndarray):
    """Warm start of pose i for parameters z + dz from its evaluation at z: the pair (equilibrium at
    z, that equilibrium moved to first order in the thickness parameters). The prediction is left
    out where there is no derivative or where it would invert an element; Newton then starts at z's.
    From the old equilibrium alone, Newton spent 9-16 iterations per trial on the 60k face."""
    x, dx = evaluation["x"], evaluation.get("dx_dalpha")
    if dx is None or not problem.n_alpha:
        return x
    free = free_dofs(problem.model.n_nodes, problem.poses[i].rig.fixed_nodes)
    move = dx @ dz[: problem.n_alpha].astype(np.float32)
    # A long step's linear prediction may turn an element inside out; part of it is still nearer.
    for share in PREDICTOR_SHARES:
        predicted = x.copy().reshape(-1)
        predicted[free] += share * move
        predicted = predicted.reshape(-1, 3)
        if np.all(signed_volumes_mm3(predicted, problem.model.tets) > 0):
            return (x, predicted)
    return x


_WORKER_PROBLEM: DesignProblem | None = None


def _init_worker(problem: DesignProblem) -> None:
    global _WORKER_PROBLEM
    start_pool_worker()
    _WORKER_PROBLEM = problem


def _worker_evaluate(args):
    return evaluate_pose(_WORKER_PROBLEM, *args)


class PoseEvaluator:
    """Runs evaluate_pose for every pose: serially, in `workers` spawned processes, or through `spread`
    (which takes precedence)."""

    def __init__(self, problem: DesignProblem, workers: int = 1, spread: Spread | None = None):
        self.problem = problem
        self.pool = None
        self.spread = spread if len(problem.poses) > 1 else None
        if self.spread is None and workers > 1 and len(problem.poses) > 1:
            self.pool = ProcessPoolExecutor(
                max_workers=min(workers, len(problem.poses)),
                mp_context=multiprocessing.get_context("spawn"),
                initializer=_init_worker,
                initargs=(problem,),
            )

    def __call__(self, z, xs, mode):
        xs = xs if xs is not None else [pose.x0_mm for pose in self.problem.poses]
        jobs = [(i, z, xs[i], mode) for i in range(len(self.problem.poses))]
        if self.spread is not None:
            return self.spread.map(evaluate_pose, self.problem, jobs)
        if self.pool is None:
            return [evaluate_pose(self.problem, *job) for job in jobs]
        return list(self.pool.map(_worker_evaluate, jobs))

    def close(self):
        if self.pool is not None:
            self.pool.shutdown()
            self.pool = None


def _scatter(problem: DesignProblem, i: int, local: np.ndarray) -> np.ndarray:
    """Index map from pose i's local parameters (alpha, p_i) to the global vector z."""
    idx = list(range(problem.n_alpha))
    sl = problem.actuation_slices()[i]
    idx += list(range(sl.start, sl.stop))
    return np.asarray(idx[: len(local)], dtype=np.int64)


def assemble_objective(problem: DesignProblem, z: np.ndarray, evals: list[dict], mode: str):
    """Total objective, and with mode 'jacobian' the Gauss-Newton gradient and Hessian (z-space)."""
    reg, greg, hreg = problem.regularization(z, derivatives=mode != "value")
    value = reg + sum(0.5 * float(e["r"] @ e["r"]) for e in evals)
    if mode == "value":
        return value, None, None
    n = problem.n_params
    grad, hess = np.zeros(n), np.zeros((n, n))
    grad[: problem.n_alpha] += greg
    hess[: problem.n_alpha, : problem.n_alpha] += hreg
    for i, e in enumerate(evals):
        if mode == "gradient":
            if "grad" in e:
                idx = _scatter(problem, i, e["grad"])
                grad[idx] += e["grad"]
        elif "jacobian" in e:
            jac = e["jacobian"]
            idx = _scatter(problem, i, jac[0])
            grad[idx] += jac.T @ e["r"]
            hess[np.ix_(idx, idx)] += jac.T @ jac
    return value, grad, hess


def _errors(evals):
    return np.concatenate([point_errors_mm(e["r"]) for e in evals])


def _match(evals):
    return sum(0.5 * float(e["r"] @ e["r"]) for e in evals)


def optimize_adjoint(
    problem: DesignProblem,
    workers: int = 1,
    solver: str = "gauss-newton",
    max_iterations: int = tol.OPTIMIZER_MAX_ITERATIONS,
    callback: ProgressCallback | None = None,
    checkpoint_dir=None,
    stage: str = "optimize",
    spread: Spread | None = None,
) -> DesignResult:
    """Minimize the reduced objective over z within the problem's bounds (see module docstring)."""
    start = time.perf_counter()
    lo, hi = problem.bounds()
    z = np.clip(problem.initial(), lo, hi)
    checkpoint = Checkpoint(
        checkpoint_dir,
        {
            "method": "adjoint",
            "solver": solver,
            "n": problem.n_params,
            "z0": z.tolist(),
            "poses": [p.name for p in problem.poses],
            "meta": problem.meta.get("signature"),
        },
    )
    state = checkpoint.load()
    record = ConvergenceRecord(state["rows"] if state else None)
    xs = [pose.x0_mm for pose in problem.poses]
    iteration = 0
    if state:
        z, xs, iteration = state["z"], list(state["xs"]), int(state["iteration"])
    evaluator = PoseEvaluator(problem, workers, spread)
    try:
        if solver == "lbfgsb":
            return _lbfgsb(
                problem,
                evaluator,
                z,
                xs,
                lo,
                hi,
                max_iterations,
                callback,
                record,
                checkpoint,
                start,
                stage,
                iteration,
            )
        return _gauss_newton(
            problem,
            evaluator,
            z,
            xs,
            lo,
            hi,
            max_iterations,
            callback,
            record,
            checkpoint,
            start,
            stage,
            iteration,
            state,
        )
    finally:
        evaluator.close()


def optimality(z: np.ndarray, g: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> float:
    """First-order optimality of a box-constrained minimum: the projected gradient's infinity norm
    (the gradient, less the components at a bound that point out of the box: the KKT residual of the
    bounds). Zero exactly at a KKT point; not capped by the box's width, as |P(z - g) - z| would be,
    so its fall from the start measures progress even where the first gradient is large."""
    if not len(z):
        return 0.0
    at_lo, at_hi = at_bounds(z, lo, hi)
    pg = np.where(at_lo & (g > 0), 0.0, g)
    pg = np.where(at_hi & (pg < 0), 0.0, pg)
    return float(np.max(np.abs(pg)))


def at_bounds(z: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Which parameters sit at their lower / upper bound, to BOUND_TOL_REL of the range: a bounded
    least-squares step stops a rounding error short of a bound, and a parameter there is at it."""
    slack = tol.BOUND_TOL_REL * np.maximum(hi - lo, 1.0)
    return z <= lo + slack, z >= hi - slack


def snap_to_bounds(z: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """z with the parameters within rounding of a bound put on it (see at_bounds)."""
    at_lo, at_hi = at_bounds(z, lo, hi)
    return np.where(at_lo, lo, np.where(at_hi, hi, z))


def box_qp_step(
    g: np.ndarray,
    h: np.ndarray,
    damping: float,
    lo: np.ndarray,
    hi: np.ndarray,
    scale: np.ndarray | None = None,
) -> np.ndarray:
    """argmin_s g.s + 1/2 s (H + damping D) s subject to lo <= s <= hi, D = diag(scale) (by default
    diag(H): Marquardt's scaling, so the damping is dimensionless and a large one turns the step
    toward the scaled gradient - a trust region of shrinking radius).

    Solved in the variables u = D^1/2 s, where the model's Hessian has a unit diagonal (on the face
    the samples' diagonal entries span many decades, and unscaled the Cholesky factor lost the
    step's accuracy until the damping was large), as the bounded least-squares problem
    |L^T u + L^-1 g_u|^2 with L L^T = H_u + damping I (scipy's BVLS). The result is compared with
    the model's Cauchy point (its minimizer along the projected scaled gradient), and the better of
    the two is returned, so a step always gains at least what the gradient promises."""
    diag = np.diag(h).copy() if scale is None else np.asarray(scale, dtype=np.float64)
    scale = np.maximum(diag, 1e-12 * max(float(diag.max()), 1e-300))
    d = np.sqrt(scale)
    h_u = h / np.outer(d, d)
    g_u, lo_u, hi_u = g / d, lo * d, hi * d
    a = h_u + damping * np.eye(len(g))
    for jitter in (0.0, 1e-12, 1e-9, 1e-6):
        try:
            chol = sl.cholesky(a + jitter * np.eye(len(g)), lower=True)
            break
        except np.linalg.LinAlgError:
            continue
    else:
        raise np.linalg.LinAlgError("Gauss-Newton model not positive definite")
    rhs = -sl.solve_triangular(chol, g_u, lower=True)
    res = so.lsq_linear(
        chol.T, rhs, bounds=(lo_u, hi_u), method="bvls", tol=1e-14, max_iter=50 * len(g) + 100
    )
    u = np.clip(res.x, lo_u, hi_u)

    def damped(v):
        return float(g_u @ v + 0.5 * v @ (a @ v))

    descent = np.clip(-g_u, lo_u, hi_u)  # the projected scaled gradient's direction, clipped at 1
    curvature = float(descent @ (a @ descent))
    cauchy = descent * min(1.0, max(0.0, -float(g_u @ descent)) / curvature) if curvature > 0 else descent
    cauchy = np.clip(cauchy, lo_u, hi_u)
    return (u if damped(u) <= damped(cauchy) else cauchy) / d


class LocalModel:
    """The damped Gauss-Newton model of the objective around z, with the minimum-thickness hinge
    carried exactly: m(s) = g.s + 1/2 s H s + gamma |max(c - A (z + s), 0)|^2 - (its value at 0),
    with g and H the objective's derivatives less the hinge's. A model that only knew the hinges
    active at z would promise thinning that the next node's penalty takes back, and every such
    step would be rejected.

    folds: (A_f, b_f) linear constraints A_f s >= b_f on the step (the linearized rest volumes of tets
    that a trial folded, `_LevenbergMarquardt.fold_constraints`), carried as hinges stiff enough to
    hold them (FOLD_HINGE_STIFFNESS times H's largest diagonal per unit row); they are no part of
    the objective, and b_f <= 0 keeps them inactive at s = 0, so the decrease predicted for a step
    that keeps them is the objective's."""

    def __init__(
        self,
        problem: DesignProblem,
        z: np.ndarray,
        g: np.ndarray,
        h: np.ndarray,
        scale: np.ndarray | None = None,
        folds: tuple[np.ndarray, np.ndarray] | None = None,
    ):
        self.g, self.h = g, h
        self.scale = np.diag(h).copy() if scale is None else scale
        hinge = problem.thickness_hinge()
        self.objective_rows = 0
        if hinge is not None:
            a, c, gamma = hinge
            self.q0 = c - a @ z  # hinge argument at s = 0; active where positive
            act = self.q0 > 0
            self.g = g + 2 * gamma * a[act].T @ self.q0[act]
            self.h = h - 2 * gamma * a[act].T @ a[act]
            hinge = (a, np.full(len(a), float(gamma)))
            self.objective_rows = len(a)
        if folds is not None and len(folds[0]):
            a_f, b_f = folds
            norm = np.maximum(np.linalg.norm(a_f, axis=1), 1e-300)
            a_f, b_f = a_f / norm[:, None], b_f / norm  # hinge argument q = b_f - a_f s, violated where > 0
            stiff = np.full(len(a_f), tol.FOLD_HINGE_STIFFNESS * max(float(np.abs(np.diag(h)).max()), 1e-12))
            q0 = np.minimum(b_f, 0.0)
            if hinge is None:
                hinge, self.q0 = (a_f, stiff), q0
            else:
                hinge = (np.vstack([hinge[0], a_f]), np.r_[hinge[1], stiff])
                self.q0 = np.r_[self.q0, q0]
        self.hinge = hinge

    def decrease(self, s: np.ndarray, objective_only: bool = False) -> float:
        """m(0) - m(s): the decrease the model predicts for step s (objective_only: without the
        fold hinges, which are not part of the objective)."""
        out = -float(self.g @ s + 0.5 * s @ self.h @ s)
        if self.hinge is not None:
            a, gamma = self.hinge
            rows = slice(0, self.objective_rows if objective_only else len(a))
            q0 = np.maximum(self.q0[rows], 0)
            q = np.maximum(self.q0[rows] - a[rows] @ s, 0.0)
            out += float(gamma[rows] @ (q0 * q0)) - float(gamma[rows] @ (q * q))
        return out

    def step(self, damping: float, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        """The damped model's minimizer within lo <= s <= hi. With the hinge, an active-set
        iteration: minimize with the hinges active at the last iterate, until the set repeats."""
        if self.hinge is None:
            return box_qp_step(self.g, self.h, damping, lo, hi, self.scale)
        a, gamma = self.hinge
        act = self.q0 > 0
        best, best_value = np.zeros_like(self.g), 0.0
        for _ in range(30):
            g = self.g - 2 * a[act].T @ (gamma[act] * self.q0[act])
            h = self.h + 2 * (a[act] * gamma[act, None]).T @ a[act]
            s = box_qp_step(g, h, damping, lo, hi, self.scale)
            damped = self.decrease(s) - 0.5 * damping * float(s @ (self.scale * s))
            if damped > best_value:
                best, best_value = s, damped
            new = (self.q0 - a @ s) > 0
            if np.array_equal(new, act):
                break
            act = new
        return best


def tet_volumes_mm3(points_mm: np.ndarray, tets: np.ndarray) -> np.ndarray:
    """Signed volumes (t,) of tets (t, 4) over points (n, 3), mm^3."""
    a, b, c, d = (points_mm[tets[:, k]] for k in range(4))
    return np.einsum("ij,ij->i", np.cross(b - a, c - a), d - a) / 6.0


def _meet_fold_constraints(step: np.ndarray, a: np.ndarray, least: np.ndarray) -> np.ndarray:
    """The step scaled back onto a s >= least (least <= 0: the zero step meets it, and the box): the
    stiff hinges leave a violation of order |g| / stiffness, and left alone the iterate would creep
    past a fold's floor by that much at every step."""
    along = a @ step
    short = along < least
    if short.any():
        step = step * float(np.clip(np.min(least[short] / np.minimum(along[short], -1e-300)), 0.0, 1.0))
    return step


def rest_volume_gradients(problem: DesignProblem, z: np.ndarray, tets: np.ndarray) -> np.ndarray:
    """d(rest volume)/d(alpha) (k, n_alpha) of the tets (k, 4) at X(z), mm^3 per unit of alpha."""
    x = problem.rest(z)
    a, b, c, d = (x[tets[:, k]] for k in range(4))
    grad = np.empty((len(tets), 4, 3))  # dV/dX of each tet's four nodes
    grad[:, 3] = np.cross(b - a, c - a) / 6.0
    grad[:, 2] = np.cross(d - a, b - a) / 6.0
    grad[:, 1] = np.cross(c - a, d - a) / 6.0
    grad[:, 0] = -grad[:, 1:].sum(axis=1)
    rows = (3 * tets[:, :, None] + np.arange(3)).reshape(len(tets), -1)
    jac = problem.field.jacobian
    return np.stack([grad[e].ravel() @ jac[rows[e]] for e in range(len(tets))]).reshape(len(tets), -1)


def folding_parameters(
    problem: DesignProblem, z: np.ndarray, step: np.ndarray
) -> tuple[np.ndarray, np.ndarray] | None:
    """The parameters to hold back when the step folds the rest shape X(z + step), and the tets it
    folds; None when it folds none. A tet folds when its rest volume falls below REST_FOLD_VOLUME_REL
    of the unwarped one: no equilibrium exists there (the FEM refuses such a rest shape). Held back are
    the parameters whose share of the folding tets' volume loss, to first order at z, makes up
    REST_FOLD_SHARE of it: the few samples that thin around the fold, not the 200 that thin elsewhere."""
    if problem.field is None or not problem.n_alpha:
        return None
    tets = problem.model.tets
    unwarped = tet_volumes_mm3(problem.rest1, tets)
    folded = np.flatnonzero(
        tet_volumes_mm3(problem.rest(z + step), tets) <= tol.REST_FOLD_VOLUME_REL * np.abs(unwarped)
    )
    if not len(folded):
        return None
    loss = np.zeros(problem.n_params)  # each parameter's first-order change of the folded volumes
    loss[: problem.n_alpha] = (
        rest_volume_gradients(problem, z, tets[folded]).sum(axis=0) * step[: problem.n_alpha]
    )
    shrinking = np.flatnonzero(loss < 0)
    if not len(shrinking):
        return np.flatnonzero(step), folded
    order = shrinking[np.argsort(loss[shrinking])]
    share = np.cumsum(loss[order]) / loss[order].sum()
    return order[: int(np.searchsorted(share, tol.REST_FOLD_SHARE)) + 1], folded


def _gauss_newton(
    problem,
    evaluator,
    z,
    xs,
    lo,
    hi,
    max_iterations,
    callback,
    record,
    checkpoint,
    start,
    stage,
    iteration,
    state=None,
):
    """Projected Levenberg-Marquardt on the Gauss-Newton model: each trial minimizes the damped model
    within the bounds (box_qp_step); the damping follows the ratio of actual to predicted decrease
    (Nielsen's rule), so a step the model overrates is retried shorter and turned toward the gradient
    instead of being given up after a few halvings. Stops on the first-order optimality measure
    (relative to the start's), on the matching floor, or on max iterations; never because one step
    gained little."""
    evals = evaluator(z, xs, "jacobian")
    if not all(e["converged"] for e in evals):
        return _failed(problem, z, evals, record, start, "equilibrium failed at the initial parameters")
    lm = _LevenbergMarquardt(problem, evaluator, z, evals, lo, hi, record, iteration, state)
    message, success = "maximum iterations reached", False
    while lm.iteration < max_iterations:
        stop = lm.stop_reason(max_iterations)
        if stop is not None:
            message, success = stop
            break
        step, predicted = lm.model_step()
        # Converged: the projected gradient has fallen to OPTIMALITY_REL of the start's, and the model
        # promises no more than OPTIMIZER_DECREASE_REL of the objective (a fit that can still reach
        # a zero residual goes on: its objective falls with its gradient).
        if lm.opt <= max(tol.OPTIMALITY_REL * lm.opt0, tol.OPTIMIZER_GRADIENT_TOL) and (
            predicted <= tol.OPTIMIZER_DECREASE_REL * lm.f
        ):
            held = lm.folds_held
            message = (
                f"first-order optimal (optimality {lm.opt:.3g} <= {tol.OPTIMALITY_REL:g} of the "
                f"start's {lm.opt0:.3g}" + (f"; held by {held} rest tets at their fold)" if held else ")")
            )
            success = True
            break
        if predicted <= 0.0 or not np.any(step):
            lm.trials += 1
            lm.damp()
            continue
        if lm.try_step(step, predicted):
            lm.report_iteration(checkpoint, callback, stage, max_iterations)
    evals = lm.evals
    return DesignResult(
        lm.z,
        lm.f,
        lm.iteration,
        success,
        message,
        [e["x"] for e in evals],
        record.rows,
        time.perf_counter() - start,
        max(e["residual_norm_n"] for e in evals),
        "adjoint",
    )


class _LevenbergMarquardt:
    """The state of `_gauss_newton` between trials: the iterate z with its evaluations, objective f,
    gradient g and Gauss-Newton Hessian h; the secant estimate of the residuals' own curvature; the
    damping (and its growth), the per-parameter step radius; trial and fold counts."""

    def __init__(self, problem, evaluator, z, evals, lo, hi, record, iteration, state) -> None:
        self.problem, self.evaluator, self.lo, self.hi, self.record = problem, evaluator, lo, hi, record
        self.z, self.evals, self.iteration = z, evals, iteration
        self.f, self.g, self.h = assemble_objective(problem, z, evals, "jacobian")
        self.opt = optimality(z, self.g, lo, hi)
        self.opt0 = float(record.rows[0].get("optimality", self.opt)) if record.rows else self.opt
        if not record.rows:
            record.add(
                iteration,
                self.f,
                _errors(evals),
                max(e["residual_norm_n"] for e in evals),
                0.0,
                optimality=self.opt,
            )
        # the residuals' own curvature, sum_i r_i d2 r_i, by secant updates (kept in the checkpoint, so a
        # resumed run goes on as the interrupted one would have)
        self.secant = np.zeros_like(self.h)
        self.damping, self.growth, self.radius = tol.LM_DAMPING_START, 2.0, np.full(len(z), np.inf)
        if state is not None and np.shape(state.get("secant")) == self.h.shape:
            self.secant, self.damping = np.asarray(state["secant"]), float(state["damping"])
            if np.shape(state.get("radius")) == self.radius.shape:
                self.radius = np.asarray(state["radius"], dtype=np.float64)
        # The rest tets that some trial step folded: a fold is a constraint of the rest mesh that the
        # box does not know, and at a fold the optimum is a KKT point of the bounds and the folds.
        # Each such tet's floor (mm^3): FOLD_MARGIN_REL of its unwarped volume, or its volume when it
        # first folded where that was less; fixed, so that steps cannot creep below it.
        self.fold_tets = np.zeros(0, dtype=np.int64)
        self.fold_floor = np.zeros(0)
        if state is not None and state.get("fold_tets") is not None:
            self.fold_tets = np.asarray(state["fold_tets"], dtype=np.int64)
            self.fold_floor = np.asarray(state["fold_floor"], dtype=np.float64)
        self.folds_held = 0
        self.opt = self.optimality()
        self.trials = self.folds = self.folds_in_a_row = 0
        self.reported = (0, 0)  # trials and folds when the last iterate was reported

    def stop_reason(self, max_iterations: int) -> tuple[str, bool] | None:
        """(message, success) when the run must end before another trial, else None."""
        if _match(self.evals) <= tol.OPTIMIZER_OBJECTIVE_FLOOR_MM2 * max(1, len(_errors(self.evals))):
            return "matching energy at floor", True
        if self.folds_in_a_row >= tol.LM_MAX_FOLDS_IN_A_ROW:
            return (
                f"no step keeps the rest shape unfolded ({self.folds_in_a_row} trial steps in a row folded "
                f"it; optimality {self.opt:.3g}, {self.opt / max(self.opt0, 1e-300):.2g} of the start's)"
            ), False
        if (
            self.damping > tol.LM_DAMPING_MAX
            or self.trials >= tol.LM_MAX_TRIALS_PER_ITERATION * max_iterations
        ):
            # Even a tiny step along the scaled gradient did not decrease the objective (the
            # objective's rounding floor: its decrease is below what the equilibria resolve), or the
            # trials' budget is spent. Fold trials are not among the solved trials.
            where = (
                f"{self.trials} trial steps solved, {self.folds} more folded the rest shape"
                if self.folds
                else "at the equilibria's precision"
            )
            return (
                f"no decrease possible, {where} "
                f"(optimality {self.opt:.3g}, {self.opt / max(self.opt0, 1e-300):.2g} of the start's)"
            ), False
        return None

    def model_step(self) -> tuple[np.ndarray, float]:
        """The damped model's step within the box, and the decrease the model predicts for it."""
        # The box the step may take: the bounds, and a radius in each parameter, shrunk for the
        # parameters whose step folded the rest shape (or for all, where an equilibrium was lost).
        # Marquardt's damping barely shortens the step in a parameter of little curvature, which then
        # jumps to its bound - on the face a full thinning that inverts tets.
        z = self.z
        lo_s, hi_s = np.maximum(self.lo - z, -self.radius), np.minimum(self.hi - z, self.radius)
        folds = self.fold_constraints()
        model, step = None, None
        if self.secant is not None and tol.GN_RESIDUAL_CURVATURE:
            try:
                model = LocalModel(
                    self.problem,
                    z,
                    self.g,
                    self.h + self.secant,
                    scale=np.diag(self.h).copy(),
                    folds=folds and folds[:2],
                )
                step = model.step(self.damping, lo_s, hi_s)
            except np.linalg.LinAlgError:  # the secant term made the model indefinite: plain GN
                model = None
        if model is None:
            model = LocalModel(self.problem, z, self.g, self.h, folds=folds and folds[:2])
            step = model.step(self.damping, lo_s, hi_s)
        if folds is not None:
            step = _meet_fold_constraints(step, folds[0], folds[2])
        return step, model.decrease(step, objective_only=True)

    def add_fold_tets(self, folded: np.ndarray) -> None:
        """Constrain the tets a trial folded from here on (`fold_constraints`), with their floors."""
        new = np.setdiff1d(folded, self.fold_tets)
        if not len(new):
            return
        problem = self.problem
        tets = problem.model.tets[new]
        volume = tet_volumes_mm3(problem.rest(self.z), tets)
        floor = np.minimum(tol.FOLD_MARGIN_REL * np.abs(tet_volumes_mm3(problem.rest1, tets)), volume)
        order = np.argsort(np.r_[self.fold_tets, new])
        self.fold_tets = np.r_[self.fold_tets, new][order]
        self.fold_floor = np.r_[self.fold_floor, floor][order]

    def fold_constraints(self) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """(A, b, least): the step's linear constraints A s >= b that keep each tet a trial folded at
        its floor (`add_fold_tets`), to first order, and the least A s that a step may have (b less a
        slack: the hinges that carry the constraints are stiff, not rigid); None when no trial folded
        a tet."""
        problem = self.problem
        if not len(self.fold_tets) or problem.field is None:
            return None
        tets = problem.model.tets[self.fold_tets]
        volume = tet_volumes_mm3(problem.rest(self.z), tets)
        floor = self.fold_floor
        a = np.zeros((len(tets), problem.n_params))
        a[:, : problem.n_alpha] = rest_volume_gradients(problem, self.z, tets)
        # What the hinges may leave unmet: a share of the floor, far above their softness. A tet that
        # an accepted step took below its floor (the volume is cubic in the step, the constraint
        # linear) may lose only FOLD_CREEP_REL of that per step, and is not pushed back up.
        slack = tol.FOLD_SLACK_REL * tol.FOLD_MARGIN_REL * np.abs(tet_volumes_mm3(problem.rest1, tets))
        above = volume - floor
        least = np.where(above >= 0, -above - slack, -tol.FOLD_CREEP_REL * slack)
        return a, np.minimum(-above, 0.0), least

    def optimality(self) -> float:
        """The KKT residual of the bounds and the folds: the projected gradient (`optimality`) of
        g - A^T mu, A the rest-volume gradients of the tets a trial folded that are now within
        FOLD_ACTIVE_REL of their unwarped volume, mu >= 0 their multipliers (non-negative least
        squares, with the multipliers of the bounds at which z sits). Without such tets,
        `optimality` itself."""
        self.folds_held = 0
        problem = self.problem
        if not len(self.fold_tets) or problem.field is None:
            return optimality(self.z, self.g, self.lo, self.hi)
        tets = problem.model.tets[self.fold_tets]
        unwarped = np.abs(tet_volumes_mm3(problem.rest1, tets))
        active = tet_volumes_mm3(problem.rest(self.z), tets) <= tol.FOLD_ACTIVE_REL * unwarped
        if not active.any():
            return optimality(self.z, self.g, self.lo, self.hi)
        a = np.zeros((int(active.sum()), problem.n_params))
        a[:, : problem.n_alpha] = rest_volume_gradients(problem, self.z, tets[active])
        a /= np.maximum(np.linalg.norm(a, axis=1, keepdims=True), 1e-300)
        # g = A^T mu + nu_lo - nu_hi, every multiplier >= 0 (the bounds' only where z is at them)
        at_lo, at_hi = at_bounds(self.z, self.lo, self.hi)
        eye = np.eye(len(self.z))
        columns = np.hstack([a.T, eye[:, at_lo], -eye[:, at_hi]])
        mu = so.nnls(columns, self.g)[0][: len(a)]
        self.folds_held = int((mu > 0).sum())
        return optimality(self.z, self.g - a.T @ mu, self.lo, self.hi)

    def damp(self) -> None:
        self.damping, self.growth = self.damping * self.growth, self.growth * 2

    def try_step(self, step: np.ndarray, predicted: float) -> bool:
        """Evaluate z + step; accept it (True) when the actual decrease is a fair share of the
        predicted one, else shorten or damp the next trial (False)."""
        problem, z, lo, hi = self.problem, self.z, self.lo, self.hi
        trial = snap_to_bounds(np.clip(z + step, lo, hi), lo, hi)
        # A step that folds the rest shape has no equilibria to evaluate: hold back the parameters
        # that fold it (a quarter of their step), and only those. Held back all together, as one
        # radius did, the face's 200 samples crept on at the step one fold allowed (1e-5).
        folding = folding_parameters(problem, z, trial - z)
        if folding is not None:
            folding, folded_tets = folding
            if np.isin(folded_tets, self.fold_tets).all():
                # folded although the model kept these tets' linearized volumes: the step is too long
                # for the linearization, so it is shortened in the parameters that fold them
                self.radius[folding] = np.maximum(np.abs(trial - z)[folding] / 4, 1e-12)
            self.add_fold_tets(folded_tets)
            # Cheap (no equilibrium is solved), so not counted against the trials' budget; a run of
            # them with no accepted step between has its own limit.
            self.folds += 1
            self.folds_in_a_row += 1
            return False
        self.trials += 1
        starts = [predicted_start(problem, i, e, trial - z) for i, e in enumerate(self.evals)]
        trial_evals = self.evaluator(trial, starts, "jacobian")
        ratio = -np.inf
        if all(e["converged"] for e in trial_evals):
            f_t, g_t, h_t = assemble_objective(problem, trial, trial_evals, "jacobian")
            ratio = (self.f - f_t) / predicted
        if ratio <= tol.LM_ACCEPT_RATIO:
            if np.isfinite(ratio):  # the model overrated the step: damp it (Nielsen)
                self.damp()
            else:
                # an equilibrium lost on a valid rest shape says the step was too long, not that the
                # model's curvature is wrong: shorten it in every parameter before damping it
                self.radius = np.minimum(self.radius, max(float(np.abs(step).max()) / 4, 1e-12))
            return False
        dz = np.abs(trial - z)
        self.secant = _residual_curvature_update(
            problem, self.secant, trial - z, g_t - self.g, self.evals, trial_evals
        )
        self.z, self.evals, self.f, self.g, self.h = trial, trial_evals, f_t, g_t, h_t
        self.damping = max(self.damping * max(1.0 / 3.0, 1.0 - (2.0 * ratio - 1.0) ** 3), tol.LM_DAMPING_MIN)
        self.growth = 2.0
        # A parameter whose accepted step used half its radius or more gets twice the room; the
        # model's accuracy is the damping's business, so any accepted step counts. (Growing only
        # after a very good step at the radius, in one radius for all, kept it at the fold's size.)
        near = dz >= 0.5 * self.radius
        self.radius[near] = 2 * self.radius[near]
        self.radius[self.radius >= (hi - lo)] = np.inf
        self.step_size = float(dz.max())
        self.folds_in_a_row = 0
        self.opt = self.optimality()
        self.iteration += 1
        return True

    def report_iteration(self, checkpoint, callback, stage: str, max_iterations: int) -> None:
        """The accepted iterate into the convergence record, the checkpoint and the progress."""
        evals, opt = self.evals, self.opt
        row = self.record.add(
            self.iteration,
            self.f,
            _errors(evals),
            max(e["residual_norm_n"] for e in evals),
            self.step_size,
            optimality=opt,
            damping=self.damping,
            radius=float(self.radius.min()),
        )
        # What the iterate cost: equilibrium trials (the accepted one included) and fold trials
        # (no equilibrium solved) since the previous one.
        row["trials"], row["fold_trials"] = self.trials - self.reported[0], self.folds - self.reported[1]
        self.reported = (self.trials, self.folds)
        checkpoint.save(
            self.record.rows,
            z=self.z,
            xs=np.stack([e["x"] for e in evals]),
            iteration=self.iteration,
            secant=self.secant,
            damping=self.damping,
            radius=self.radius,
            fold_tets=self.fold_tets,
            fold_floor=self.fold_floor,
        )
        report(
            callback,
            stage,
            iteration=self.iteration,
            total=max_iterations,
            objective=self.f,
            residual_norm_n=row["residual_norm_n"],
            match_error_mean_mm=row["match_error_mean_mm"],
            match_error_max_mm=row["match_error_max_mm"],
            optimality=opt,
            extra={"optimality_rel": opt / max(self.opt0, 1e-300), "damping": self.damping},
        )


def _jacobian_times_residual(
    problem: DesignProblem, jacobians: list[dict], residuals: list[dict]
) -> np.ndarray:
    """sum_i J_i^T r_i with each pose's Jacobian from one evaluation and its residual from another."""
    out = np.zeros(problem.n_params)
    for i, (ej, er) in enumerate(zip(jacobians, residuals, strict=True)):
        if "jacobian" in ej:
            idx = _scatter(problem, i, ej["jacobian"][0])
            out[idx] += ej["jacobian"].T @ er["r"]
    return out


def _residual_curvature_update(problem, secant, s, y, old, new):
    """The secant update of the Gauss-Newton model's missing term after the step s (y: the change of
    the gradient), with y# = (J_new - J_old)^T r_new from the two evaluations' pose Jacobians."""
    y_sharp = _jacobian_times_residual(problem, new, new) - _jacobian_times_residual(problem, old, new)
    return secant_update(secant, s, y, y_sharp)


def secant_update(secant: np.ndarray, s: np.ndarray, y: np.ndarray, y_sharp: np.ndarray) -> np.ndarray:
    """NL2SOL's update of S ~ sum_i r_i d2 r_i (Dennis, Gay & Welsch 1981): symmetric, S+ s = y#, least
    change in the metric of y; S is sized down first where it overestimates the curvature along s.
    Large residuals (targets the head cannot reach) make this term matter, small ones make it vanish."""
    ys = float(y @ s)
    if ys <= 1e-300:
        return secant
    s_s = secant @ s
    curv = float(s @ s_s)
    if curv != 0.0:
        tau = min(1.0, abs(float(s @ y_sharp)) / abs(curv))
        secant, s_s = tau * secant, tau * s_s
    v = y_sharp - s_s
    return secant + (np.outer(v, y) + np.outer(y, v)) / ys - float(v @ s) * np.outer(y, y) / ys**2


def _failed(problem, z, evals, record, start, message):
    return DesignResult(
        z,
        np.inf,
        0,
        False,
        message,
        [e["x"] for e in evals],
        record.rows,
        time.perf_counter() - start,
        max(e["residual_norm_n"] for e in evals),
        "adjoint",
    )


def _lbfgsb(
    problem, evaluator, z, xs, lo, hi, max_iterations, callback, record, checkpoint, start, stage, iteration
):
    cache = {"xs": xs, "evals": None, "z": None}

    def fun(zz):
        evals = evaluator(zz, cache["xs"], "gradient")
        if not all(e["converged"] for e in evals):
            return np.inf, np.zeros_like(zz)
        cache["xs"], cache["evals"], cache["z"] = [e["x"] for e in evals], evals, zz.copy()
        f, g, _ = assemble_objective(problem, zz, evals, "gradient")
        cache["g"] = g
        return f, g

    counter = {"it": iteration, "z": z.copy()}

    def step(intermediate_result):  # SciPy passes an OptimizeResult to a parameter of this name
        intermediate = intermediate_result
        counter["it"] += 1
        evals = cache["evals"]
        zz = intermediate.x
        row = record.add(
            counter["it"],
            intermediate.fun,
            _errors(evals),
            max(e["residual_norm_n"] for e in evals),
            float(np.max(np.abs(zz - counter["z"]))),
            optimality=optimality(zz, cache["g"], lo, hi),
        )
        counter["z"] = zz.copy()
        checkpoint.save(record.rows, z=zz, xs=np.stack(cache["xs"]), iteration=counter["it"])
        report(
            callback,
            stage,
            iteration=counter["it"],
            total=max_iterations,
            objective=intermediate.fun,
            residual_norm_n=row["residual_norm_n"],
            match_error_mean_mm=row["match_error_mean_mm"],
            match_error_max_mm=row["match_error_max_mm"],
        )

    res = so.minimize(
        fun,
        z,
        jac=True,
        method="L-BFGS-B",
        bounds=list(zip(lo, hi, strict=True)),
        callback=step,
        options={"maxiter": max_iterations, "ftol": 1e-30, "gtol": 1e-16, "maxcor": 30},
    )
    evals = evaluator(res.x, cache["xs"], "value")
    return DesignResult(
        res.x,
        float(res.fun),
        counter["it"],
        bool(res.success) or _match(evals) < 1e-12,
        str(res.message),
        [e["x"] for e in evals],
        record.rows,
        time.perf_counter() - start,
        max(e["residual_norm_n"] for e in evals),
        "adjoint",
    )
