"""`build_preview`: sample actuations over the head's ranges, solve each with the FEM, fit the reduced
model (fit.py) and measure it on held-out FEM solves; the `facecloning preview build` entry point.

Training actuations: a scrambled Sobol design over the full box of actuator ranges (seeded), the rest
pose and every target's hand-set actuation. Held-out actuations: an independent Latin hypercube
(seed + 1) over the same box, used only to report the error, never to choose anything. Every
candidate map (polynomials and RBFs) is fitted; the one with the smallest leave-one-out error on the
training poses is written, and the held-out errors of all are reported beside it.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import numpy as np
from scipy.stats import qmc

from worker.engine.bundle.format import open_bundle
from worker.engine.design.spread import LocalSpread, Spread, pose_evaluations
from worker.engine.errors import InputError, NotConverged
from worker.engine.geometry import read_skin_vtu, save_surface
from worker.engine.head import build_pose_model
from worker.engine.paths import recorded_path
from worker.engine.progress import ProgressCallback, report

from .fit import ENERGY_FRACTION, CoefficientMap, fit_polynomial, fit_rbf, normalize, pca_basis
from .model import FILE_NAME, PreviewModel

LOAD_STEPS = 10  # simulate-pose's default: the preview is measured against what that job shows
REACH_BINS = 4  # held-out poses binned by reach quartile
BATCH_POSES = 8  # poses per spread call between progress reports
MIN_SAMPLES = 4


def design_actuations(low: np.ndarray, high: np.ndarray, samples: int, seed: int) -> np.ndarray:
    """(samples, n) scrambled Sobol points scaled to the box [low, high] (n,)."""
    sobol = qmc.Sobol(d=len(low), scramble=True, seed=seed)
    return qmc.scale(sobol.random(samples), low, high)


def held_out_actuations(low: np.ndarray, high: np.ndarray, count: int, seed: int) -> np.ndarray:
    """(count, n) Latin hypercube points in [low, high], independent of the training design."""
    return qmc.scale(qmc.LatinHypercube(d=len(low), seed=seed + 1).random(count), low, high)


def reach(actuations: np.ndarray, low: np.ndarray, high: np.ndarray, rest: np.ndarray) -> np.ndarray:
    """(p,) how far each pose goes toward its ranges' ends: the largest over actuators of the distance
    from rest as a fraction of the range on that side (0 at rest, 1 with some actuator at an end)."""
    side = np.where(actuations >= rest, high - rest, rest - low)
    return np.max(np.abs(actuations - rest) / np.where(side > 0, side, 1.0), axis=1)


def solve_pose(pose_model: Any, actuation: np.ndarray) -> np.ndarray | None:
    """Outer scan displacement (q, 3) float32 mm at one actuation, or None without an equilibrium.
    Module level so that a `Spread` can send it by reference."""
    try:
        result, outer = pose_model.solve(np.asarray(actuation, dtype=np.float64), load_steps=LOAD_STEPS)
    except (InputError, NotConverged):
        return None
    if not result.converged:
        return None
    return (outer - pose_model.embedding.apply(pose_model.mesh.points_mm)).astype(np.float32)


def vertex_error_stats(errors_mm: np.ndarray) -> dict[str, float]:
    """mean, p95 and max of per-vertex errors (any shape) in mm."""
    return {
        "mean_mm": float(errors_mm.mean()),
        "p95_mm": float(np.percentile(errors_mm, 95)),
        "max_mm": float(errors_mm.max()),
    }


class PreviewBuild:
    """The build's steps over one loaded bundle: sample, solve, fit, measure, write."""

    def __init__(self, bundle: Any, pose_model: Any, spread: Spread, callback: ProgressCallback | None):
        self.bundle, self.pose_model, self.spread, self.callback = bundle, pose_model, spread, callback
        actuators = bundle.actuators
        self.names = [a.name for a in actuators]
        self.low = np.array([a.min for a in actuators], dtype=np.float64)
        self.high = np.array([a.max for a in actuators], dtype=np.float64)
        self.rest = np.array([a.rest for a in actuators], dtype=np.float64)

    def training_actuations(self, samples: int, seed: int) -> np.ndarray:
        """(samples + 1 + targets, n): the design, the rest pose, the targets' hand-set actuations."""
        hand_set = [
            np.asarray(t.actuation, dtype=np.float64) for t in self.bundle.targets if t.actuation is not None
        ]
        return np.vstack([design_actuations(self.low, self.high, samples, seed), self.rest[None], *hand_set])

    def solve_all(self, actuations: np.ndarray, stage: str) -> tuple[np.ndarray, np.ndarray]:
        """(displacements (p', q, 3) float32 mm, solved (p,) bool) of the poses with an equilibrium."""
        results: list[np.ndarray | None] = []
        for start in range(0, len(actuations), BATCH_POSES):
            batch = [(a,) for a in actuations[start : start + BATCH_POSES]]
            results += self.spread.map(solve_pose, self.pose_model, batch)
            report(
                self.callback,
                stage,
                iteration=len(results),
                total=len(actuations),
                message=f"{len(results)} of {len(actuations)} FEM poses",
            )
        solved = np.array([r is not None for r in results], dtype=bool)
        return np.array([r for r in results if r is not None]), solved

    def fit(self, u: np.ndarray, displacements: np.ndarray) -> tuple[Any, list[CoefficientMap]]:
        """(mean (3q,), basis (k, 3q), kept energy) and every candidate map, best (by leave-one-out) first."""
        flat = displacements.reshape(len(displacements), -1).astype(np.float64)
        mean, basis, kept = pca_basis(flat)
        coefficients = (flat - mean) @ basis.T
        report(self.callback, "fit", message=f"{len(basis)} modes; fitting the coefficient maps")
        candidates = [fit_polynomial(u, coefficients, 2), fit_rbf(u, coefficients, 1)]
        n = u.shape[1]
        if len(u) > 2 * (n + 1) * (n + 2) // 2:  # room for a quadratic tail and for cubic terms
            candidates += [fit_polynomial(u, coefficients, 3), fit_rbf(u, coefficients, 2)]
        return (mean, basis, kept), sorted(candidates, key=lambda c: c.loo_rms)

    def model(self, pca: Any, coefficients: CoefficientMap) -> PreviewModel:
        mean, basis, _ = pca
        return PreviewModel(
            self.names,
            self.low,
            self.high,
            self.rest,
            self.pose_model.embedding.apply(self.pose_model.mesh.points_mm),
            np.asarray(self.bundle.outer.faces),
            mean,
            basis,
            coefficients,
        )

    def held_out_report(
        self, model: PreviewModel, actuations: np.ndarray, truth: np.ndarray
    ) -> dict[str, Any]:
        """The held-out vertex errors overall, by reach quartile and by dominant actuator."""
        errors = np.linalg.norm(model.displacements_mm(actuations) - truth, axis=2)  # (p, q)
        reaches = reach(actuations, self.low, self.high, self.rest)
        edges = np.quantile(reaches, np.linspace(0, 1, REACH_BINS + 1))
        bins = np.clip(np.searchsorted(edges, reaches, side="right") - 1, 0, REACH_BINS - 1)
        by_reach = [
            {
                "reach": [float(edges[b]), float(edges[b + 1])],
                "poses": int(np.sum(bins == b)),
                **vertex_error_stats(errors[bins == b]),
            }
            for b in range(REACH_BINS)
            if np.any(bins == b)
        ]
        u = np.abs(normalize(actuations, self.low, self.high) - normalize(self.rest, self.low, self.high))
        dominant = np.argmax(u, axis=1)
        by_actuator = {
            self.names[j]: {"poses": int(np.sum(dominant == j)), **vertex_error_stats(errors[dominant == j])}
            for j in range(len(self.names))
            if np.any(dominant == j)
        }
        worst = int(np.argmax(errors.max(axis=1)))
        return {
            "poses": len(actuations),
            **vertex_error_stats(errors),
            "by_reach": by_reach,
            "by_dominant_actuator": by_actuator,
            "per_pose_mean_mm": errors.mean(axis=1).tolist(),
            "worst_pose": {
                "index": worst,
                "actuation": actuations[worst].tolist(),
                "max_mm": float(errors[worst].max()),
                "mean_mm": float(errors[worst].mean()),
            },
        }


def build_preview(
    bundle_path: str | Path,
    out_dir: str | Path,
    samples: int = 256,
    held_out: int = 50,
    seed: int = 0,
    source_dir: str | Path | None = None,
    workers: int = 1,
    spread: Spread | None = None,
    callback: ProgressCallback | None = None,
) -> dict[str, Any]:
    """Build the reduced model of a bundle's skin; write out_dir/preview.npz and preview.json (the
    summary, returned) and the worst held-out pose as worst_fem.ply / worst_preview.ply.

    samples: Sobol training actuations (the rest pose and the targets' hand-set actuations are added);
    held_out: FEM poses for the error report; source_dir: an optimize result folder whose
    optimized_skin.vtu rest shape (its thickness design) replaces the bundle's skin (the summary's
    "source" names the folder); spread: where the per-pose solves run (default: here, or in `workers`
    local processes; a `CountingSpread`'s counts go into the summary as "pose_evaluations")."""
    if samples < MIN_SAMPLES or held_out < 1:
        raise InputError(
            f"preview needs at least {MIN_SAMPLES} samples and 1 held-out pose (got {samples} and {held_out})"
        )
    started = time.perf_counter()
    out = Path(out_dir)
    mesh = _optimized_mesh(source_dir)
    own_spread = spread is None
    spread = spread if spread is not None else LocalSpread(workers)
    try:
        with open_bundle(bundle_path) as bundle:
            report(callback, "setup", message="pose model")
            pose_model = build_pose_model(bundle, mesh=mesh, callback=callback)
            build = PreviewBuild(bundle, pose_model, spread, callback)
            summary = _build(build, out, samples, held_out, seed, started)
    finally:
        if own_spread:
            spread.close()
    summary["source"] = None if source_dir is None else recorded_path(source_dir)
    shared = pose_evaluations(spread)
    if shared is not None:
        summary["pose_evaluations"] = shared
    (out / "preview.json").write_text(json.dumps(summary, indent=1))
    return summary


def _optimized_mesh(source_dir: str | Path | None) -> Any:
    if source_dir is None:
        return None
    path = Path(source_dir) / "optimized_skin.vtu"
    if not path.is_file():
        raise InputError(
            "optimized_skin.vtu is missing from the optimize result (not an optimize result folder)"
        )
    return read_skin_vtu(path)


def _build(
    build: PreviewBuild, out: Path, samples: int, held_out: int, seed: int, started: float
) -> dict[str, Any]:
    train = build.training_actuations(samples, seed)
    test = held_out_actuations(build.low, build.high, held_out, seed)
    displacements, solved = build.solve_all(train, "solve")
    if solved.sum() < MIN_SAMPLES:
        raise NotConverged(f"only {int(solved.sum())} of {len(train)} training poses found an equilibrium")
    truth, test_solved = build.solve_all(test, "held-out")
    if not test_solved.any():
        raise NotConverged("no held-out pose found an equilibrium")
    solve_seconds = time.perf_counter() - started
    u = normalize(train[solved], build.low, build.high)
    pca, candidates = build.fit(u, displacements)
    test = test[test_solved]
    reports = [build.held_out_report(build.model(pca, c), test, truth) for c in candidates]
    chosen = build.model(pca, candidates[0])
    out.mkdir(parents=True, exist_ok=True)
    size = chosen.save(out / FILE_NAME)
    worst = reports[0]["worst_pose"]
    save_surface(out / "worst_fem.ply", chosen.rest_outer_mm + truth[worst["index"]], chosen.faces)
    save_surface(out / "worst_preview.ply", chosen.predict_outer_mm(test[worst["index"]]), chosen.faces)
    floor = _basis_floor(pca, truth)
    q = len(chosen.rest_outer_mm)
    return {
        "format": 1,
        "file": FILE_NAME,
        "bytes": size,
        "actuators": build.names,
        "low": build.low.tolist(),
        "high": build.high.tolist(),
        "rest": build.rest.tolist(),
        "vertices": int(chosen.rest_outer_mm.shape[0]),
        "seed": seed,
        "samples": {
            "design": samples,
            "training": len(train),
            "solved": int(solved.sum()),
            "failed": train[~solved].tolist(),
        },
        "held_out": {"requested": held_out, "solved": int(test_solved.sum())},
        "basis": {
            "modes": int(len(pca[1])),
            "energy_fraction": pca[2],
            "energy_fraction_asked": ENERGY_FRACTION,
            "held_out_floor": floor,
        },
        "model": {
            "map": candidates[0].name,
            "parameter": candidates[0].parameter,
            "loo_vertex_rms_mm": candidates[0].loo_rms / np.sqrt(q),
            "numbers": candidates[0].n_numbers,
        },
        "candidates": [
            {
                "map": c.name,
                "loo_vertex_rms_mm": c.loo_rms / np.sqrt(q),
                "parameter": c.parameter,
                "numbers": c.n_numbers,
                "held_out": {k: r[k] for k in ("mean_mm", "p95_mm", "max_mm")},
            }
            for c, r in zip(candidates, reports, strict=True)
        ],
        "held_out_error": reports[0],
        "wall_seconds": {"solves": solve_seconds, "total": time.perf_counter() - started},
        "files": {"model": FILE_NAME, "worst_fem": "worst_fem.ply", "worst_preview": "worst_preview.ply"},
    }


def _basis_floor(pca: Any, truth: np.ndarray) -> dict[str, float]:
    """The held-out vertex error of the basis alone (best coefficients): what no map can go below."""
    mean, basis, _ = pca
    flat = truth.reshape(len(truth), -1).astype(np.float64) - mean
    residual = flat - (flat @ basis.T) @ basis
    return vertex_error_stats(np.linalg.norm(residual.reshape(len(truth), -1, 3), axis=2))
