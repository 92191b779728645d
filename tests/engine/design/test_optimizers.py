"""Both optimizers: the adjoint gradient and Gauss-Newton Jacobian against finite differences of the
reduced objective, the penalty method's gradient against finite differences and its Hessian
approximation symmetric and PSD, thickness and actuation recovery on the block (ground truth known),
checkpoint resume and cancellation through the progress callback."""

from __future__ import annotations

import numpy as np
import pytest
from shell_cases import shell_on_rich_thickness

from worker.engine.design.adjoint import assemble_objective, evaluate_pose, optimize_adjoint
from worker.engine.design.penalty import PenaltyObjective, optimize_penalty
from worker.engine.design.validation import build_recovery_problem
from worker.engine.errors import Cancelled


def _reduced(problem, z, xs):
    evals = [evaluate_pose(problem, i, z, xs[i], "value") for i in range(len(problem.poses))]
    return assemble_objective(problem, z, evals, "value")[0]


@pytest.fixture(scope="module")
def both():
    return build_recovery_problem("block", seed=4, what="both")


def test_adjoint_gradient_matches_finite_differences(both):
    problem, _, _ = both
    rng = np.random.default_rng(0)
    z = problem.initial()
    z[: problem.n_alpha] = rng.uniform(0.75, 0.95, problem.n_alpha)
    z[problem.n_alpha :] += rng.uniform(-2, 2, problem.n_params - problem.n_alpha)
    evals = [evaluate_pose(problem, i, z, None, "gradient") for i in range(len(problem.poses))]
    _, grad, _ = assemble_objective(problem, z, evals, "gradient")
    xs = [e["x"] for e in evals]  # warm starts: the perturbed equilibria are nearby
    h = 1e-5
    picked = [0, 3, 5] + rng.choice(np.arange(problem.n_alpha, len(z)), 4, replace=False).tolist()
    fd = np.array(
        [
            (_reduced(problem, z + h * e, xs) - _reduced(problem, z - h * e, xs)) / (2 * h)
            for e in np.eye(len(z))[picked]
        ]
    )
    assert np.abs(grad).max() > 1e-4
    assert np.allclose(grad[picked], fd, rtol=1e-6, atol=1e-7 * np.abs(fd).max())
    # The Gauss-Newton Jacobian of pose 0's residual, column by column.
    jac = evaluate_pose(problem, 0, z, None, "jacobian")["jacobian"]
    idx = list(range(problem.n_alpha)) + list(range(*problem.actuation_slices()[0].indices(len(z))))
    for col, k in list(enumerate(idx))[::3]:
        e = np.zeros_like(z)
        e[k] = h
        rp = evaluate_pose(problem, 0, z + e, xs[0], "value")["r"]
        rm = evaluate_pose(problem, 0, z - e, xs[0], "value")["r"]
        assert np.allclose(jac[:, col], (rp - rm) / (2 * h), atol=1e-6 * max(1.0, np.abs(jac).max()))


def test_penalty_gradient_and_hessian_approximation(both):
    problem, _, _ = both
    obj = PenaltyObjective(problem)
    rng = np.random.default_rng(1)
    z = problem.initial()
    z[: problem.n_alpha] = rng.uniform(0.8, 0.95, problem.n_alpha)
    xs = [problem.rest1 + 0.05 * rng.normal(size=problem.rest1.shape) for _ in problem.poses]
    y = obj.pack(xs, z)
    grad, hess = obj.derivatives(y)
    h = 1e-6
    for k in rng.choice(len(y), 25, replace=False).tolist() + list(range(len(y) - len(z), len(y))):
        e = np.zeros_like(y)
        e[k] = h
        fd = (obj.value(y + e)[0] - obj.value(y - e)[0]) / (2 * h)
        assert fd == pytest.approx(grad[k], rel=1e-4, abs=1e-7 * np.abs(grad).max())
    dense = hess.toarray()
    assert np.allclose(dense, dense.T, atol=1e-12 * np.abs(dense).max())
    eig = np.linalg.eigvalsh(dense)
    assert eig.min() >= -1e-9 * eig.max()


@pytest.mark.slow
@pytest.mark.parametrize("method", ["adjoint", "penalty"])
def test_thickness_recovery_on_block(method):
    problem, alpha_true, _ = build_recovery_problem("block", seed=1, what="thickness")
    result = (optimize_adjoint if method == "adjoint" else optimize_penalty)(problem)
    assert result.success
    assert np.max(np.abs(problem.alpha(result.x) - alpha_true) / alpha_true) <= 1e-3
    errors = [
        np.linalg.norm(p.residual(x).reshape(-1, 3), axis=1).max()
        for p, x in zip(problem.poses, result.poses_x_mm, strict=True)
    ]
    assert max(errors) <= 0.01
    # The fit was not trivial: the unwarped start was off by more than the tolerances.
    assert np.max(np.abs(1 - alpha_true) / alpha_true) > 0.05


@pytest.mark.parametrize("method", ["adjoint", "adjoint-lbfgsb", "penalty"])
def test_actuation_recovery_on_block(method):
    problem, _, p_true = build_recovery_problem("block", seed=2, what="actuation")
    if method == "penalty":
        result = optimize_penalty(problem)
    else:
        solver = "lbfgsb" if method.endswith("lbfgsb") else "gauss-newton"
        result = optimize_adjoint(problem, solver=solver, max_iterations=200)
    assert result.success
    for i, p in enumerate(p_true):
        assert np.allclose(problem.actuation(result.x, i), p, atol=1e-4)


def test_checkpoint_resume_and_cancel(tmp_path):
    problem, alpha_true, _ = build_recovery_problem("block", seed=2, what="actuation")
    calls = []

    def stop_after_two(progress):
        calls.append(progress.iteration)
        return progress.iteration >= 2

    with pytest.raises(Cancelled):
        optimize_adjoint(problem, callback=stop_after_two, checkpoint_dir=tmp_path)
    assert calls == [1, 2]
    seen = []
    result = optimize_adjoint(problem, checkpoint_dir=tmp_path, callback=lambda p: seen.append(p.iteration))
    assert result.success
    assert seen and seen[0] == 3  # resumed after the second iteration, not from scratch
    assert [r["iteration"] for r in result.history][:3] == [0, 1, 2]
    # and it went on as the uninterrupted run does (the model's damping and secant term resumed too)
    whole = optimize_adjoint(problem)
    assert result.nit == whole.nit and np.allclose(result.x, whole.x, rtol=1e-8, atol=1e-10)


def test_worker_processes_give_the_serial_result():
    problem, _, _ = build_recovery_problem("block", seed=3, what="actuation")
    serial = optimize_adjoint(problem, workers=1)
    parallel = optimize_adjoint(problem, workers=2)
    assert parallel.success and parallel.nit == serial.nit
    assert np.allclose(parallel.x, serial.x, atol=1e-10)


def _unreachable_shell_problem(seed=2, noise_mm=4.0):
    """A small face-like case: the shell's poses with targets the head cannot reach, as on the face (a
    richer thickness than the 6-sample field can represent, plus a smooth 4 mm displacement no skin
    makes) and a 2 mm minimum thickness: a local minimum with a large residual."""
    from worker.engine.design.problem import DesignProblem, Pose

    rng = np.random.default_rng(seed)
    problem, equilibria = shell_on_rich_thickness(seed, rng.uniform(0.3, 1.0, 20))
    poses = []
    for pose, eq in zip(problem.poses, equilibria, strict=True):
        targets = (pose.matching @ eq.x_mm.ravel()).reshape(-1, 3)
        targets = targets + noise_mm * np.sin(targets / 7.0 + rng.uniform(0, 6, 3))
        poses.append(Pose(pose.name, pose.rig, pose.actuation, pose.matching, targets))
    return DesignProblem(problem.model, poses, problem.field, gamma_undef=1e-9, min_thickness_mm=2.0)


def _optimality_at(problem, z, xs):
    from worker.engine.design.adjoint import optimality

    evals = [evaluate_pose(problem, i, z, xs[i], "jacobian") for i in range(len(problem.poses))]
    _, g, _ = assemble_objective(problem, z, evals, "jacobian")
    return optimality(z, g, *problem.bounds())


def test_gauss_newton_reaches_first_order_optimality_with_a_large_residual():
    # The line-search Gauss-Newton this replaced stopped here after 19 iterations on "objective
    # stalled", its projected gradient still at 1.7e-4 of the start's.
    from worker.engine.design import tolerances as tol

    problem = _unreachable_shell_problem()
    result = optimize_adjoint(problem, max_iterations=60)
    start = _optimality_at(problem, problem.initial(), [None] * len(problem.poses))
    final = _optimality_at(problem, result.x, result.poses_x_mm)
    assert result.success and result.message.startswith("first-order optimal")
    assert final <= tol.OPTIMALITY_REL * start
    # the record reports the measure (to the equilibria's precision: its re-solve differs by ~1e-6)
    assert [row["optimality"] for row in result.history][-1] == pytest.approx(final, rel=1e-4)
    objective = [row["objective"] for row in result.history]
    assert all(b <= a for a, b in zip(objective, objective[1:], strict=False))
    assert objective[-1] < 0.98 * objective[0]  # and the fit did something (3 %: most of it is unreachable)


def test_local_model_step_minimizes_the_model_with_its_hinges_exactly():
    # A quadratic plus a squared hinge (the minimum thickness), in a box: the model step at vanishing
    # damping is the minimizer, which L-BFGS-B finds on the same (C1, convex) function.
    import scipy.optimize as so

    from worker.engine.design.adjoint import LocalModel

    rng = np.random.default_rng(3)
    n, k, gamma = 6, 10, 1e3
    m = rng.normal(size=(n, n))
    h_rest, g_rest = m @ m.T + 0.1 * np.eye(n), rng.normal(size=n) * 5
    a, c = rng.normal(size=(k, n)) * 0.1, rng.normal(size=k) * 0.1
    lo, hi = np.full(n, -2.0), np.full(n, 1.5)

    def exact(s):
        q = np.maximum(c - a @ s, 0)
        return g_rest @ s + 0.5 * s @ h_rest @ s + gamma * q @ q

    class Hinged:
        def thickness_hinge(self):
            return a, c, gamma

    act = c > 0  # at z = 0: the objective's own derivatives include the hinges active there
    g = g_rest - 2 * gamma * a[act].T @ c[act]
    h = h_rest + 2 * gamma * a[act].T @ a[act]
    model = LocalModel(Hinged(), np.zeros(n), g, h)
    step = model.step(1e-14, lo, hi)
    best = so.minimize(
        exact,
        np.zeros(n),
        method="L-BFGS-B",
        bounds=list(zip(lo, hi, strict=True)),
        options={"ftol": 1e-15, "gtol": 1e-12, "maxiter": 10_000},
    )
    assert exact(step) <= best.fun + 1e-9 * abs(best.fun)
    assert model.decrease(step) == pytest.approx(exact(np.zeros(n)) - exact(step), rel=1e-12)
    # A model that knows only the hinges active at z steps into penalties it did not see.
    from worker.engine.design.adjoint import box_qp_step

    assert exact(box_qp_step(g, h, 1e-14, lo, hi)) > exact(step) + 1e-3 * abs(exact(step))


def test_secant_update_of_the_residual_curvature():
    from worker.engine.design.adjoint import secant_update

    rng = np.random.default_rng(5)
    n = 7
    secant = np.zeros((n, n))
    for _ in range(5):
        s, y, y_sharp = rng.normal(size=n), rng.normal(size=n), rng.normal(size=n)
        y = y if y @ s > 0 else -y
        new = secant_update(secant, s, y, y_sharp)
        assert np.allclose(new, new.T)
        # the secant condition holds after the sizing (S is scaled by tau <= 1 first)
        assert np.allclose(new @ s, y_sharp)
        secant = new
    # A quadratic residual's curvature is recovered along the steps: r(z) = r0 + J z + 1/2 z A z (one
    # residual), so (J_new - J_old)^T r_new = r_new A s exactly.
    a = rng.normal(size=(n, n))
    a = a + a.T
    s = rng.normal(size=n)
    out = secant_update(np.zeros((n, n)), s, a @ s + 10 * s, 2.0 * (a @ s))
    assert np.allclose(out @ s, 2.0 * (a @ s))


def test_a_parameter_a_rounding_error_short_of_its_bound_is_at_it():
    # BVLS stops a step ~1e-16 short of a bound; counted as free, its gradient (pointing out of the
    # box) kept the demo face's recovery from ever reaching the criterion ("no decrease possible" at
    # 0.27 of the start's optimality, where the optimum had been reached).
    from worker.engine.design.adjoint import optimality, snap_to_bounds

    lo, hi = np.array([0.2, 0.2, 0.2]), np.array([1.0, 1.0, 1.0])
    z = np.array([1.0 - 1e-15, 0.2 + 1e-15, 0.6])
    g = np.array([-37.5, 12.0, 1e-3])
    assert optimality(z, g, lo, hi) == pytest.approx(1e-3)
    assert np.array_equal(snap_to_bounds(z, lo, hi), [1.0, 0.2, 0.6])
    assert optimality(np.array([0.6, 0.6, 0.6]), g, lo, hi) == pytest.approx(37.5)


class _FoldingProblem:
    """Six thickness parameters with a linear residual r = z - z* (an exact Gauss-Newton model) and one
    rest tet that parameter 0 folds at z_0 = 0.9 (its apex moves 10 mm per unit of z_0 on a 1 mm tall
    tet): the optimum z* = 0.25 lies beyond the fold for z_0 and is free for the other five. The shape
    of the face's stall: a fold under a few samples, the rest of the field free to go on."""

    def __init__(self):
        import scipy.sparse as sp

        self.n_params = self.n_alpha = 6
        self.target = np.full(6, 0.25)
        self.tets = np.array([[0, 1, 2, 3]])
        self.rest1 = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]])
        jac = np.zeros((12, 6))
        jac[11, 0] = 10.0  # node 3, z: X = X(1) + D (alpha - 1)
        self.field = type("Field", (), {"jacobian": sp.csr_matrix(jac)})()
        self.model = type("Model", (), {"tets": self.tets})()

    def rest(self, z):
        return self.rest1 + (self.field.jacobian @ (z - 1.0)).reshape(-1, 3)

    def regularization(self, z, derivatives=True):
        return 0.0, np.zeros(6), np.zeros((6, 6))

    def actuation_slices(self):
        return [slice(6, 6)]

    def thickness_hinge(self):
        return None

    def evaluate(self, z, xs, mode):
        from worker.engine.design.adjoint import tet_volumes_mm3

        x = np.zeros((4, 3))
        if tet_volumes_mm3(self.rest(z), self.tets)[0] <= 1e-3 / 6:  # the FEM refuses such a rest
            return [{"x": x, "r": np.zeros(6), "residual_norm_n": np.inf, "converged": False}]
        return [
            {"x": x, "r": z - self.target, "jacobian": np.eye(6), "residual_norm_n": 0.0, "converged": True}
        ]


def test_a_fold_under_one_parameter_does_not_hold_back_the_others():
    # One radius for every parameter, shrunk to a quarter of each step that folded the rest shape and
    # grown after a very good step that reached it, let all six creep at the step the fold allowed:
    # after 30 iterations the free five had gone no further than the fold (0.9001, 0.65 from their
    # optimum). Held back is only the parameter that folds the tet, which ends at the fold.
    from worker.engine.design.adjoint import _gauss_newton
    from worker.engine.design.record import Checkpoint, ConvergenceRecord

    problem = _FoldingProblem()
    lo, hi = np.full(6, 0.2), np.ones(6)
    result = _gauss_newton(
        problem,
        problem.evaluate,
        np.ones(6),
        [None],
        lo,
        hi,
        30,
        None,
        ConvergenceRecord(),
        Checkpoint(None, {}),
        0.0,
        "thickness",
        0,
    )
    # the free five at their optimum to the criterion (|g| <= 1e-4 of the start's 0.75)
    assert np.abs(result.x[1:] - 0.25).max() < 1e-4
    # parameter 0 at the fold's margin, not through it: the model keeps a folding tet at
    # FOLD_MARGIN_REL of its volume, to first order (exact here, where the volume is linear in z_0),
    # less a slack of FOLD_SLACK_REL of that
    from worker.engine.design import tolerances as tol

    margin = 0.1 * tol.FOLD_MARGIN_REL  # z_0 - 0.9 at that volume
    assert 0.9 + margin * (1 - tol.FOLD_SLACK_REL) - 1e-12 <= result.x[0] <= 0.9 + margin + 1e-12
    # ... and the run ends there on the criterion, the fold counted as a constraint. Before, the cheap
    # fold trials used up the budget meant for equilibrium trials (213 of 240 trials folded) and the
    # run ended "no decrease possible" at 0.87 of the start's optimality, as the 60k demo run did
    # (439 of 480) after 34 iterations.
    assert result.success, result.message
    assert "held by 1 rest tets at their fold" in result.message
    objective = [row["objective"] for row in result.history]
    assert all(b <= a for a, b in zip(objective, objective[1:], strict=False))
