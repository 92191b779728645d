"""Thickness- and actuation-recovery validation (paper Sec. 9, "Validation Optimization", Fig. 7/8).

A ground truth is made by warping a uniform block (or a curved shell, or the 95 mm bar of Fig. 8)
with a random MLS thickness field; forward simulations of several actuations of its end links give
target surfaces (embedded points on the outer surface); the optimizer then starts from the unwarped
shape and must recover the random heights alpha and reproduce the targets. The actuation variant
hides known p_act of a synthetic two-link "head" (a quadratic map from three parameters to the link
transform) and recovers them from the targets alone.
"""

from __future__ import annotations

import json
import time
from functools import partial
from pathlib import Path

import numpy as np

from worker.engine.errors import InputError
from worker.engine.fem import NeoHookean
from worker.engine.progress import ProgressCallback

from . import shapes
from .adjoint import optimize_adjoint
from .elastic import ElasticModel
from .equilibrium import solve_equilibrium
from .penalty import optimize_penalty
from .problem import DesignProblem, FixedRig, Pose, TransformRig, embedding_matrix, point_errors_mm, rigid
from .record import ConvergenceRecord
from .thickness import build_thickness_field

# Silicone of the paper's fabricated skin: E = 78 kPa, nu = 0.47.
YOUNGS_MODULUS_PA = 78e3
POISSON_RATIO = 0.47
SHAPES = ("block", "shell", "bar")
# What the validation must reach to count the optimizer as recovering its ground truth.
ALPHA_ERROR_REL = 1e-3
MATCH_ERROR_MM = 0.01
ACTUATION_ERROR = 1e-3  # in the parameters' own units (deg, mm)
METHODS = ("adjoint", "penalty")
WHATS = ("thickness", "actuation", "both")


# Actuations of the end link b (rotation vector rad, translation mm) for the targets.
_ACTUATIONS = {
    "bend_up": ((0.0, -0.3, 0.0), (0.0, 0.0, 4.0)),
    "bend_down": ((0.0, 0.3, 0.0), (0.0, 0.0, -4.0)),
    "twist": ((0.4, 0.0, 0.0), (0.0, 0.0, 0.0)),
    "shear": ((0.0, 0.0, 0.15), (0.0, 4.0, 0.0)),
}


def _body(shape: str) -> shapes.TestBody:
    if shape == "block":
        return shapes.block()
    if shape == "shell":
        return shapes.shell()
    if shape == "bar":
        return shapes.bar()
    raise InputError(f"unknown shape {shape!r} (choose from {', '.join(SHAPES)})")


def _surface_points(body: shapes.TestBody, count: int, rng: np.random.Generator) -> np.ndarray:
    """Random points on the outer surface triangles (scan points embedded in the skin)."""
    tri = body.outer_triangles[rng.integers(0, len(body.outer_triangles), count)]
    w = rng.dirichlet(np.ones(3), count)
    return np.einsum("qk,qkd->qd", w, body.points_mm[tri])


def _end_transform(pivot, link_rotvec, link_translation):
    return rigid(np.asarray(link_rotvec), np.asarray(link_translation), pivot)


def _synthetic_head(pivot: np.ndarray, p: np.ndarray) -> list[np.ndarray]:
    """Two links: a fixed one and one driven by p = (bend deg, lift mm, twist deg) through a quadratic
    map with cross terms (the form of the paper's calibrated actuation map, Sec. 7)."""
    bend, lift, twist = np.radians(p[0]), p[1], np.radians(p[2])
    rotvec = np.array([twist + 0.1 * twist * bend, -bend - 0.05 * bend**2, 0.0])
    translation = np.array([0.0, 0.02 * lift * p[0], lift + 0.01 * lift**2])
    return [np.eye(4), rigid(rotvec, translation, pivot)]


def build_recovery_problem(
    shape: str = "block",
    seed: int = 0,
    n_samples: int | None = None,
    n_points: int = 60,
    what: str = "thickness",
):
    """The validation problem and its hidden ground truth (alpha_true, p_true per pose).

    what: "thickness" (targets from four fixed end-link motions), "actuation" (the synthetic head's
    p_act hidden, thickness known and uniform) or "both" (random thickness and hidden p_act)."""
    if what not in WHATS:
        raise InputError(f"unknown 'what' {what!r} (choose from {', '.join(WHATS)})")
    actuation = what != "thickness"
    body = _body(shape)
    rng = np.random.default_rng(seed)
    model = ElasticModel(body.tets, len(body.points_mm), NeoHookean(YOUNGS_MODULUS_PA, POISSON_RATIO))
    if n_samples is None:
        n_samples = {"block": 6, "shell": 6, "bar": 5}[shape]
    field = build_thickness_field(
        body.points_mm,
        body.outer_triangles,
        np.r_[body.link_a, body.link_b],
        body.inner_nodes,
        n_samples,
        seed=seed,
        taper_radius_mm=5.5,
    )
    alpha_true = rng.uniform(0.6, 0.95, n_samples) if what != "actuation" else np.ones(n_samples)
    rest_true = field.rest(alpha_true)
    points = _surface_points(body, n_points, rng)
    s = embedding_matrix(points, body.points_mm, body.tets)
    groups = [body.link_a, body.link_b]
    poses, truths = [], []
    if actuation:
        lower, upper = np.array([-20.0, -6.0, -25.0]), np.array([20.0, 6.0, 25.0])
        rig = TransformRig(body.points_mm, groups, partial(_synthetic_head, body.link_pivot_mm), lower, upper)
        for k in range(3):
            p_true = rng.uniform(0.6 * lower, 0.6 * upper)
            eq = solve_equilibrium(model, rest_true, rig.fixed_nodes, rig.positions(p_true))
            if not eq.converged:
                raise RuntimeError("ground-truth forward simulation did not converge")
            poses.append(Pose(f"pose_{k}", rig, np.zeros(3), s, (s @ eq.x_mm.ravel()).reshape(-1, 3)))
            truths.append(p_true)
    else:
        for name, (rotvec, translation) in _ACTUATIONS.items():
            m = _end_transform(body.link_pivot_mm, rotvec, translation)
            fixed = np.r_[body.link_a, body.link_b]
            pos = np.r_[body.points_mm[body.link_a], body.points_mm[body.link_b] @ m[:3, :3].T + m[:3, 3]]
            eq = solve_equilibrium(model, rest_true, fixed, pos)
            if not eq.converged:
                raise RuntimeError("ground-truth forward simulation did not converge")
            targets = (s @ eq.x_mm.ravel()).reshape(-1, 3)
            poses.append(Pose(name, FixedRig(fixed, pos), np.zeros(0), s, targets))
    problem = DesignProblem(
        model,
        poses,
        field,
        optimize_thickness=what != "actuation",
        optimize_actuation=actuation,
        gamma_undef=1e-9,
        meta={"signature": {"shape": shape, "seed": seed, "what": what}},
    )
    return problem, alpha_true, truths


def run_recovery(problem: DesignProblem, method: str, workers: int = 1, callback=None, checkpoint_dir=None):
    """Run one of the two optimizers on a design problem."""
    if method == "adjoint":
        return optimize_adjoint(problem, workers=workers, callback=callback, checkpoint_dir=checkpoint_dir)
    if method == "penalty":
        return optimize_penalty(problem, callback=callback, checkpoint_dir=checkpoint_dir)
    raise InputError(f"unknown method {method!r} (choose from {', '.join(METHODS)})")


def validate_thickness_recovery(
    out_dir,
    shape: str = "block",
    seed: int = 0,
    method: str = "adjoint",
    callback: ProgressCallback | None = None,
    what: str = "thickness",
    workers: int = 1,
) -> dict:
    """Recover a random MLS thickness (what="thickness"), hidden p_act ("actuation") or both from
    simulated targets.

    Writes result.json (alpha_error_max_rel, match_error_mm_max, converged, ...) and the convergence
    record under out_dir; returns the summary.
    """
    if shape not in SHAPES:
        raise InputError(f"unknown shape {shape!r} (choose from {', '.join(SHAPES)})")
    if method not in METHODS:
        raise InputError(f"unknown method {method!r} (choose from {', '.join(METHODS)})")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    problem, alpha_true, p_true = build_recovery_problem(shape, seed, what=what)
    actuation = what != "thickness"
    errors_before = np.concatenate(
        [
            point_errors_mm(
                p.residual(
                    solve_equilibrium(
                        problem.model, problem.rest1, p.rig.fixed_nodes, p.rig.positions(p.actuation)
                    ).x_mm
                )
            )
            for p in problem.poses
        ]
    )
    result = run_recovery(problem, method, workers=workers, callback=callback)
    alpha = problem.alpha(result.x)
    errors = np.concatenate(
        [point_errors_mm(p.residual(x)) for p, x in zip(problem.poses, result.poses_x_mm, strict=True)]
    )
    summary = {
        "shape": shape,
        "seed": seed,
        "method": method,
        "what": what,
        "n_samples": int(problem.field.n_samples),
        "n_poses": len(problem.poses),
        "n_nodes": problem.model.n_nodes,
        "n_tets": int(len(problem.model.tets)),
        "alpha_true": alpha_true.tolist(),
        "alpha": alpha.tolist(),
        "alpha_error_max_rel": float(np.max(np.abs(alpha - alpha_true) / alpha_true)),
        "match_error_mm_before": {"mean": float(errors_before.mean()), "max": float(errors_before.max())},
        "match_error_mm_max": float(errors.max()),
        "match_error_mm_mean": float(errors.mean()),
        "residual_norm_n": float(result.residual_norm_n),
        "iterations": int(result.nit),
        "message": result.message,
        "wall_seconds": time.perf_counter() - t0,
    }
    if actuation:
        got = [problem.actuation(result.x, i) for i in range(len(problem.poses))]
        summary["actuation_true"] = [p.tolist() for p in p_true]
        summary["actuation"] = [p.tolist() for p in got]
        summary["actuation_error_max"] = float(
            max(np.max(np.abs(a - b)) for a, b in zip(got, p_true, strict=True))
        )
    ok = (
        result.success
        and summary["alpha_error_max_rel"] <= ALPHA_ERROR_REL
        and (summary["match_error_mm_max"] <= MATCH_ERROR_MM)
    )
    if actuation:
        ok = ok and summary["actuation_error_max"] <= ACTUATION_ERROR
    summary["converged"] = bool(ok)
    ConvergenceRecord(result.history).save(out)
    (out / "result.json").write_text(json.dumps(summary, indent=1))
    return summary
