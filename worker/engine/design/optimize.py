"""`optimize_design`: actuation per expression and skin thickness over many expressions for a bundle
(the `facecloning optimize` entry point).

It builds the head's pose model (links, fitted quadratic actuation map m(p_act), embedding of the
outer scan) from the head package, wraps it as design `Pose`s (the link transforms become a `Rig`
whose Jacobian is the linearized M_a of eq. 20) and runs, by `what`:
"actuation" - p_act fitted for every selected expression; "thickness" - the MLS thickness optimized
over the selected expressions with their hand-set (or rest) actuation; "both" - p_act for every
target, then thickness over the selected ones, then p_act refitted for every target on the new skin
(alternating, as the paper did). With `select_poses=k` the thickness set is the k most informative
of the selected expressions (`selection.py`: greedy D-optimal on the thickness sensitivities at the
fitted actuations) instead of all of them. Errors before/after are reported for every target,
including those left out of the thickness set, over all scan vertices.
"""

from __future__ import annotations

import hashlib
import json
import multiprocessing
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path
from typing import Any

import meshio
import numpy as np
import trimesh

from worker.engine.bundle.format import bundle_digest, open_bundle
from worker.engine.errors import InputError
from worker.engine.evaluate import (
    Panel,
    correspondence_distances,
    error_colors,
    error_statistics,
    render_panels,
    render_thickness_comparison,
    vertex_areas_mm2,
    write_scalar_ply,
)
from worker.engine.geometry import save_surface
from worker.engine.head import build_pose_model, rest_actuation
from worker.engine.progress import ProgressCallback, report

from . import tolerances as tol
from .adjoint import optimize_adjoint
from .elastic import ElasticModel
from .head_poses import (
    TAPER_RADIUS_MM,
    HeadRig,
    forward_solve_all,
    matching_matrix,
    outer_triangles,
    selected_targets,
    start_actuations,
)
from .penalty import check_penalty_size, optimize_penalty
from .problem import DesignProblem, Pose, point_errors_mm
from .record import ConvergenceRecord
from .selection import select_poses as choose_poses
from .spread import pose_evaluations, start_pool_worker
from .thickness import build_thickness_field, check_min_thickness, thin_spots

WHATS = ("actuation", "thickness", "both")
METHODS = ("adjoint", "penalty")
MATCH_POINTS_MAX = 1500  # scan vertices used in E_match (evenly subsampled); errors use all
DEFAULT_SAMPLES = 60


def _errors(pose_model, x_mm, target) -> dict[str, float]:
    e = np.linalg.norm(pose_model.embedding.apply(x_mm) - target.surface.vertices_mm, axis=1)
    return {"mean": float(e.mean()), "max": float(e.max())}


def optimize_design(
    bundle_path,
    out_dir,
    method: str = "adjoint",
    what: str = "both",
    poses: list[str] | None = None,
    workers: int = 1,
    callback: ProgressCallback | None = None,
    checkpoint_dir=None,
    max_iterations: int = tol.OPTIMIZER_MAX_ITERATIONS,
    select_poses: int | None = None,
    start_actuation: dict[str, Any] | None = None,
    start_states: dict[str, np.ndarray] | None = None,
    spread=None,
) -> dict[str, Any]:
    """Optimize actuation and/or thickness for a bundle; write result.json, the optimized rest skin
    (optimized_skin.vtu), its inner surface (inner_surface.stl), per-target deformed outer surfaces
    (poses/NAME.ply, scan topology) and convergence records (convergence_*.json/png) under out_dir.
    poses: the targets to design for; None: the bundle's design set (`design.poses`), else all.
    select_poses: optimize the thickness on this many automatically chosen poses of `poses`.
    start_actuation: target name -> actuator values (a list in head order, or a dict by actuator
    name, as an earlier result's poses[].actuation) to use instead of the bundle's, e.g. actuations
    fitted once and reused for thickness runs on several pose sets. start_states: target name -> an
    earlier run's equilibrium (n, 3) for that actuation (its states/NAME.npy), tried before a
    forward simulation from rest; states of another mesh are ignored. Each target's final
    equilibrium is written to states/NAME.npy. spread: a `spread.Spread` that takes the per-pose
    work (the adjoint thickness stage's evaluations, the expressions' forward simulations and error
    maps) beyond this process (the service's workers); how a `spread.CountingSpread` shared it goes into
    result.json as "pose_evaluations".

    Every target is reported: with what "actuation" those of `poses`, otherwise all of them, so the
    expressions left out of the thickness set show what the new skin does to them."""
    if method not in METHODS:
        raise InputError(f"unknown method {method!r} (choose from {', '.join(METHODS)})")
    if what not in WHATS:
        raise InputError(f"unknown 'what' {what!r} (choose from {', '.join(WHATS)})")
    if workers < 1:
        raise InputError("workers must be at least 1")
    if select_poses is not None and what == "actuation":
        raise InputError("pose selection chooses a thickness set: use it with what 'thickness' or 'both'")
    start = time.perf_counter()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    with open_bundle(bundle_path) as bundle:
        # Without named poses, the bundle's design set (`design.poses`; every target when absent).
        chosen = selected_targets(bundle, poses if poses is not None else (bundle.design or {}).get("poses"))
        if select_poses is not None and not 1 <= select_poses <= len(chosen):
            raise InputError(f"cannot select {select_poses} poses from {len(chosen)} candidate targets")
        # "both": p_act for every target (so left-out expressions are reported too), thickness on `poses`.
        all_targets = chosen if what == "actuation" else selected_targets(bundle, None)
        run = _DesignRun(
            bundle,
            bundle_path,
            method,
            what,
            all_targets,
            select_poses or len(chosen),
            workers,
            callback,
            checkpoint_dir,
            max_iterations,
            spread,
        )
        run.start(start_actuation, start_states)
        alpha = np.ones(run.field.n_samples) if run.field is not None else None
        if what in ("actuation", "both"):
            run.fit_actuation(alpha, "actuation")
        thickness_set, selection = chosen, None
        if what in ("thickness", "both") and select_poses is not None:
            thickness_set, selection = run.select_thickness_set(chosen, select_poses)
        if what in ("thickness", "both"):
            alpha = run.optimize_thickness(thickness_set)
            if what == "both":
                run.fit_actuation(alpha, "actuation_refit")
        return run.write(out, alpha, thickness_set if what != "actuation" else [], selection, start)


class _DesignRun:
    """One `optimize_design` run: the skin's pose model and elastic model, the matching points, the
    thickness field, each target's actuation and its equilibrium at the current rest shape, and what
    each stage recorded (convergence rows, iterations, how it ended)."""

    def __init__(
        self,
        bundle,
        bundle_path,
        method: str,
        what: str,
        all_targets: list[Any],
        thickness_poses: int,
        workers: int,
        callback: ProgressCallback | None,
        checkpoint_dir,
        max_iterations: int,
        spread,
    ) -> None:
        self.bundle, self.method, self.what, self.all_targets = bundle, method, what, all_targets
        self.workers, self.callback, self.checkpoint_dir = workers, callback, checkpoint_dir
        self.max_iterations, self.spread = max_iterations, spread
        report(callback, "setup", message="pose model")
        pm = self.pm = build_pose_model(bundle, callback=callback)
        self.model = ElasticModel(pm.mesh.tets, pm.mesh.n_nodes, bundle.material)
        self.rig = HeadRig(pm)
        if method == "penalty" and what != "actuation":
            check_penalty_size(pm.mesh.n_nodes - len(self.rig.fixed_nodes), thickness_poses)
        n_scan = pm.embedding.S.shape[0]
        self.rows = np.unique(np.linspace(0, n_scan - 1, min(MATCH_POINTS_MAX, n_scan)).astype(np.int64))
        self.s = matching_matrix(pm.embedding.S, self.rows)
        self.rest_p = rest_actuation(bundle.actuators)
        self.design = bundle.design or {}
        self.min_thickness = float(self.design.get("min_thickness_mm", 0.0))
        self.field = None
        if what != "actuation":
            n_samples = int(self.design.get("thickness_samples", DEFAULT_SAMPLES))
            self.field = build_thickness_field(
                pm.mesh.points_mm,
                outer_triangles(pm.mesh),
                self.rig.fixed_nodes,
                np.flatnonzero(pm.mesh.inner),
                n_samples,
                smoothing_iterations=10,
                taper_radius_mm=TAPER_RADIUS_MM,
                held_link_nodes=held_link_nodes(pm, self.design),
            )
            check_min_thickness(self.field, self.min_thickness)
        # The bundle and the skin's mesh by content, not by path: a resumed run may read the same
        # bundle from elsewhere (each attempt of a service step has a scratch folder of its own), and
        # its state is only of use on the very mesh it was computed on.
        self.signature = {
            "bundle": bundle_digest(bundle_path),
            "mesh": _mesh_digest(pm.mesh),
            "what": what,
            "method": method,
        }
        self.records: dict[str, Any] = {}
        self.iterations, self.converged = 0, True
        self.stages: dict[str, Any] = {}  # how each stage ended: iterations, converged, its message
        self.equilibria: dict[str, np.ndarray] = {}  # target -> equilibrium at the current rest and p_act
        self.start_states: dict[str, np.ndarray] = {}  # target -> equilibrium on the unwarped skin
        self.rest0 = pm.mesh.points_mm

    def start(
        self, start_actuation: dict[str, Any] | None, start_states: dict[str, np.ndarray] | None
    ) -> None:
        """Every target's starting actuation and its equilibrium on the unwarped skin (the "before")."""
        pm, targets = self.pm, self.all_targets
        self.actuation = {t.name: (t.actuation if t.actuation is not None else self.rest_p) for t in targets}
        self.actuation.update(start_actuations(start_actuation or {}, self.bundle, {t.name for t in targets}))
        states = {
            name: np.asarray(x, dtype=np.float64)
            for name, x in (start_states or {}).items()
            if np.shape(x) == (pm.mesh.n_nodes, 3)
        }
        starts = forward_solve_all(
            self.spread,
            self.model,
            self.rest0,
            pm,
            [(t.name, self.actuation[t.name], states.get(t.name)) for t in targets],
        )
        self.before, self.before_surfaces = {}, {}
        self.start_states = dict(starts)
        for t in targets:
            x0 = starts[t.name]
            self.equilibria[t.name] = x0
            self.before[t.name] = _errors(pm, x0, t)
            self.before_surfaces[t.name] = pm.embedding.apply(x0)

    def make_pose(self, target) -> Pose:
        # Started from the equilibrium found for this target on the current rest shape, if any.
        actuation = self.actuation[target.name]
        p0 = np.clip(
            np.asarray(actuation if actuation is not None else self.rest_p, dtype=np.float64),
            self.rig.lower,
            self.rig.upper,
        )
        return Pose(
            target.name,
            self.rig,
            p0,
            self.s,
            target.surface.vertices_mm[self.rows],
            x0_mm=self.equilibria.get(target.name),
        )

    def fit_actuation(self, field_alpha, stage: str) -> None:
        # Each expression has its own p_act and, with the thickness fixed, its own objective term:
        # fitting them one by one (in parallel processes) gives the same optimum as one coupled
        # problem, without every pose backtracking whenever one pose's step is too long.
        rest_now = self.field.rest(field_alpha) if self.field is not None else self.pm.mesh.points_mm
        # those left out of the thickness set start from a forward simulation
        missing = [t for t in self.all_targets if t.name not in self.equilibria]
        self.equilibria.update(
            forward_solve_all(
                self.spread,
                self.model,
                rest_now,
                self.pm,
                [(t.name, self.actuation[t.name], None) for t in missing],
            )
        )
        jobs = [
            (
                self.make_pose(t),
                rest_now,
                self.method,
                self.checkpoint_dir,
                self.max_iterations,
                stage,
                dict(self.signature, stage=stage, pose=t.name),
            )
            for t in self.all_targets
        ]
        histories, counts, outcomes = [], [], {}
        for i, (p_fit, history, nit, success, x_fit, message) in enumerate(
            _fit_each(self.model, jobs, self.workers, self.callback, stage)
        ):
            name = self.all_targets[i].name
            self.actuation[name], self.equilibria[name] = p_fit, x_fit
            histories.append(history)
            counts.append(nit)
            outcomes[name] = {"iterations": nit, "converged": bool(success), "message": message}
            self.converged = self.converged and success
        self.iterations += max(counts)  # the fits run side by side: the stage takes its longest
        self.records[stage] = _combined_history(histories)
        self.stages[stage] = {
            "iterations": max(counts),
            "converged": all(o["converged"] for o in outcomes.values()),
            "poses": outcomes,
        }

    def select_thickness_set(self, chosen: list[Any], k: int) -> tuple[list[Any], dict[str, Any]]:
        """The k most informative of `chosen` at their current actuations (selection.py)."""
        candidates = DesignProblem(
            model=self.model,
            poses=[self.make_pose(t) for t in chosen],
            field=self.field,
            optimize_thickness=True,
            optimize_actuation=False,
            min_thickness_mm=self.min_thickness,
        )
        picked = choose_poses(candidates, k, self.workers, self.callback)
        thickness_set = [chosen[i] for i in picked.selected]
        return thickness_set, {
            "candidates": [t.name for t in chosen],
            "selected": [t.name for t in thickness_set],
            "log_det_gain": [round(g, 4) for g in picked.gains],
            "information": {t.name: float(v) for t, v in zip(chosen, picked.information, strict=True)},
        }

    def optimize_thickness(self, thickness_set: list[Any]) -> np.ndarray:
        """The thickness over `thickness_set` at their current actuations; returns the samples' alpha."""
        plist = [self.make_pose(t) for t in thickness_set]
        prob = DesignProblem(
            model=self.model,
            poses=plist,
            field=self.field,
            optimize_thickness=True,
            optimize_actuation=False,
            min_thickness_mm=self.min_thickness,
            meta={"signature": dict(self.signature, stage="thickness")},
        )
        res = _run(
            prob,
            self.method,
            self.workers,
            self.callback,
            self.checkpoint_dir,
            self.max_iterations,
            "thickness",
            self.spread,
        )
        self.equilibria.clear()  # the rest shape changed
        self.equilibria.update({t.name: x for t, x in zip(thickness_set, res.poses_x_mm, strict=True)})
        self.records["thickness"] = res.history
        self.stages["thickness"] = {
            "iterations": res.nit,
            "converged": bool(res.success),
            "message": res.message,
        }
        self.iterations += res.nit
        self.converged = self.converged and res.success
        return prob.alpha(res.x)

    def write(self, out: Path, alpha, thickness_set: list[Any], selection, start: float) -> dict[str, Any]:
        """Every target's final equilibrium, surface, error maps and row; the skin, the thickness
        figures and map, the convergence records and result.json. Returns the summary."""
        pm, field = self.pm, self.field
        rest = field.rest(alpha) if field is not None else self.rest0
        pose_rows = self._write_poses(out, rest, {t.name for t in thickness_set})
        summary: dict[str, Any] = {
            "method": self.method,
            "what": self.what,
            "iterations": self.iterations,
            "wall_seconds": time.perf_counter() - start,
            "converged": bool(self.converged),
            "n_nodes": pm.mesh.n_nodes,
            "n_tets": pm.mesh.n_tets,
            "workers": self.workers,
            "poses": pose_rows,
            "pose_selection": selection,
            "stages": self.stages,
            "thickness": self._thickness_summary(alpha, rest) if field is not None else None,
        }
        _write_skin(out, pm.mesh, rest, field, alpha)
        if field is not None:
            summary["thickness"]["map"] = _write_thickness_map(out, pm.mesh, self.rest0, rest)
        for stage, rows_ in self.records.items():
            ConvergenceRecord(rows_).save(out, f"convergence_{stage}")
        shared = pose_evaluations(self.spread)  # every spread batch has run by now
        if shared is not None:
            summary["pose_evaluations"] = shared
        (out / "result.json").write_text(json.dumps(summary, indent=1))
        return summary

    def _write_poses(self, out: Path, rest: np.ndarray, thickness_names: set[str]) -> list[dict[str, Any]]:
        pm, targets = self.pm, self.all_targets
        (out / "poses").mkdir(exist_ok=True)
        (out / "states").mkdir(exist_ok=True)
        self.equilibria.update(
            forward_solve_all(
                self.spread,
                self.model,
                rest,
                pm,
                # the left-out targets start from their equilibrium on the unwarped skin: one Newton
                # solve where it holds on the new rest shape, instead of a ramp from rest
                [
                    (t.name, self.actuation[t.name], self.start_states.get(t.name))
                    for t in targets
                    if t.name not in self.equilibria
                ],
            )
        )
        after_surfaces = {t.name: pm.embedding.apply(self.equilibria[t.name]) for t in targets}
        all_maps = _write_error_maps_all(
            self.spread,
            out / "errors",
            pm.scan_faces,
            [
                (t.name, t.surface.vertices_mm, self.before_surfaces[t.name], after_surfaces[t.name])
                for t in targets
            ],
        )
        rows = []
        for t in targets:
            x = self.equilibria[t.name]
            save_surface(out / "poses" / f"{t.name}.ply", after_surfaces[t.name], pm.scan_faces)
            np.save(out / "states" / f"{t.name}.npy", np.asarray(x, dtype=np.float64))
            rows.append(
                {
                    "name": t.name,
                    "error_maps": all_maps[t.name],
                    "actuation": dict(
                        zip(
                            [a.name for a in self.bundle.actuators],
                            map(float, self.actuation[t.name]),
                            strict=True,
                        )
                    ),
                    "in_thickness_set": t.name in thickness_names,
                    "state": f"states/{t.name}.npy",
                    "error_mm_before": self.before[t.name],
                    "error_mm_after": _errors(pm, x, t),
                }
            )
        return rows

    def _thickness_summary(self, alpha: np.ndarray, rest: np.ndarray) -> dict[str, Any]:
        pm, field = self.pm, self.field
        # Inner nodes on the rim edge also carry the outer tag (zero gap): not skin thickness.
        skin_nodes = ~pm.mesh.outer[field.inner_nodes]
        thickness = field.thickness_mm(alpha)[skin_nodes]
        change = np.linalg.norm(rest - self.rest0, axis=1)
        # The skin's thinnest spots (beside the trimmed openings and the nose core) are where the
        # mesh put them: alpha <= 1 never thickens, so compare with the unoptimized skin's.
        unoptimized = field.thickness_mm(np.ones_like(alpha))[skin_nodes]
        warp = field.warp(alpha)
        inner = field.inner_nodes[skin_nodes]
        return {
            "alpha": [float(a) for a in alpha],
            "min_thickness_mm": float(thickness.min()),
            "min_thickness_mm_unoptimized": float(unoptimized.min()),
            "max_change_mm": float(change.max()),
            # w <= 1 at every node: never thicker than the gap to the head
            "warp_max": float(warp[inner].max()),
            "warp_min": float(warp[inner].min()),
            "below_minimum": _below_minimum(field, alpha, self.min_thickness),
            "head_thinner_than_minimum": thin_spots(field, self.min_thickness),
            "held_links": held_link_names(pm, self.design),
            "samples_uv": field.samples_uv.tolist(),
        }


def _mesh_digest(mesh) -> str:
    digest = hashlib.sha256(np.ascontiguousarray(mesh.points_mm, dtype=np.float64).tobytes())
    digest.update(np.ascontiguousarray(mesh.tets, dtype=np.int64).tobytes())
    return digest.hexdigest()


def held_link_names(pm: Any, design: dict) -> list[str]:
    """The links around which the thickness is held (`design.frozen_regions`; every link when absent).
    A name the head lacks is an InputError."""
    names = [link.name for link in pm.links]
    held = design.get("frozen_regions")
    if held is None:
        return names
    if not isinstance(held, list) or not all(isinstance(h, str) for h in held):
        raise InputError("design.frozen_regions: expected a list of link names")
    unknown = sorted(set(held) - set(names))
    if unknown:
        raise InputError(
            f"design.frozen_regions: the head has no link {', '.join(map(repr, unknown))} "
            f"(links: {', '.join(names)})"
        )
    return [n for n in names if n in held]


def held_link_nodes(pm: Any, design: dict) -> np.ndarray:
    """Node ids of the links named by held_link_names."""
    held = held_link_names(pm, design)
    groups = [np.asarray(pm.link_nodes[n], dtype=np.int64) for n in held]
    return np.unique(np.concatenate(groups)) if groups else np.zeros(0, dtype=np.int64)


def _below_minimum(field, alpha: np.ndarray, min_thickness_mm: float) -> dict:
    """Inner nodes thinner than the minimum where the head allows it (gap >= minimum): the penalty
    lets the match trade a little of it; the most a node misses by says how much."""
    gap, thickness = field.gap_mm, field.thickness_mm(alpha)
    free = ~field.frozen[field.inner_nodes] & (gap >= min_thickness_mm)
    miss = np.maximum(min_thickness_mm - thickness, 0.0)[free]
    return {
        "inner_nodes": int((miss > 1e-6).sum()),
        "max_shortfall_mm": float(miss.max()) if len(miss) else 0.0,
    }


def write_pose_error_maps(
    out_dir: Path,
    name: str,
    faces: np.ndarray,
    target_mm: np.ndarray,
    before_mm: np.ndarray,
    after_mm: np.ndarray,
) -> dict[str, Any]:
    """The paper's Fig. 9 for one expression: per-vertex error of the simulated face against its
    target before (unoptimized: rest skin, given actuation) and after the optimization, in scan
    topology. Writes NAME_before.ply / NAME_after.ply (colours on the 0-4 mm scale, signed
    `error_mm`), NAME.png (target | unoptimized error | optimized error) and NAME.json (area-weighted
    statistics of both); returns the JSON's content."""
    out_dir.mkdir(parents=True, exist_ok=True)
    area = vertex_areas_mm2(target_mm, faces)
    summary: dict[str, Any] = {"name": name, "files": {"png": f"{name}.png"}}
    panels = [Panel(target_mm, faces, f"target {name}")]
    for label, vertices in (("before", before_mm), ("after", after_mm)):
        field = correspondence_distances(trimesh.Trimesh(vertices, faces, process=False), target_mm)
        stats = error_statistics(field.unsigned_mm, area)
        write_scalar_ply(
            out_dir / f"{name}_{label}.ply", vertices, faces, field.signed_mm, error_colors(field.unsigned_mm)
        )
        summary[label] = stats
        summary["files"][f"ply_{label}"] = f"{name}_{label}.ply"
        title = "unoptimized" if label == "before" else "optimized"
        caption = f"{title}\nmean {stats['mean_mm']:.2f} mm, max {stats['max_mm']:.1f} mm"
        panels.append(Panel(vertices, faces, caption, field.unsigned_mm))
    render_panels(out_dir / f"{name}.png", panels)
    (out_dir / f"{name}.json").write_text(json.dumps(summary, indent=1))
    return summary


def _write_error_maps_all(spread, out_dir: Path, faces: np.ndarray, wanted) -> dict[str, dict[str, Any]]:
    """`write_pose_error_maps` for every (name, target, before, after) of `wanted`; through `spread`
    when given (the rendering is a quarter of a 10k-tet optimization's time), the files written here."""
    if spread is None or len(wanted) < 2:
        return {name: write_pose_error_maps(out_dir, name, faces, *surfaces) for name, *surfaces in wanted}
    out_dir.mkdir(parents=True, exist_ok=True)
    maps = {}
    for (name, *_), (summary, files) in zip(wanted, spread.map(_error_map_files, faces, wanted), strict=True):
        for file_name, content in files.items():
            (out_dir / file_name).write_bytes(content)
        maps[name] = summary
    return maps


def _error_map_files(faces, name, target_mm, before_mm, after_mm) -> tuple[dict[str, Any], dict[str, bytes]]:
    """One expression's error maps, rendered wherever `spread` runs this, returned as file contents."""
    with tempfile.TemporaryDirectory() as folder:
        summary = write_pose_error_maps(Path(folder), name, faces, target_mm, before_mm, after_mm)
        return summary, {path.name: path.read_bytes() for path in Path(folder).iterdir()}


def _write_thickness_map(out: Path, mesh, rest0: np.ndarray, rest: np.ndarray) -> dict[str, Any]:
    """The paper's Fig. 10 b-c: the inner side of the unoptimized and the optimized skin coloured by
    thickness (thickness.png); returns both thickness summaries."""
    faces = mesh.boundary_faces()
    inner, outer = faces[mesh.inner[faces].all(1)], faces[mesh.outer[faces].all(1)]

    def surface(points, triangles):
        mesh_ = trimesh.Trimesh(points, triangles, process=False)
        mesh_.remove_unreferenced_vertices()
        return mesh_

    skins = [
        (title, surface(points, inner), surface(points, outer))
        for title, points in (("unoptimized", rest0), ("optimized", rest))
    ]
    summaries = render_thickness_comparison(out / "thickness.png", skins)
    return {"png": "thickness.png", "skins": summaries}


def _fit_one(model, pose, rest_mm, method, checkpoint_dir, max_iterations, stage, signature, callback=None):
    """p_act of one expression on a fixed skin:
    (p_act, history, iterations, success, equilibrium, the optimizer's message)."""
    prob = DesignProblem(
        model=model,
        poses=[pose],
        field=None,
        optimize_thickness=False,
        optimize_actuation=True,
        meta={"rest_mm": rest_mm, "signature": signature},
    )
    res = _run(prob, method, 1, callback, checkpoint_dir, max_iterations, stage)
    return prob.actuation(res.x, 0), res.history, res.nit, res.success, res.poses_x_mm[0], res.message


_FIT_MODEL = None


def _init_fit_worker(model) -> None:
    global _FIT_MODEL
    start_pool_worker()
    _FIT_MODEL = model


def _fit_in_worker(job):
    return _fit_one(_FIT_MODEL, *job)


def _fit_each(model, jobs, workers, callback, stage):
    """Run `_fit_one` for every job, in `workers` spawned processes (the model sent once to each),
    reporting each finished expression; results in job order."""
    results = [None] * len(jobs)
    report(callback, stage, iteration=0, total=len(jobs), message=f"fitting {len(jobs)} expressions")
    if workers <= 1 or len(jobs) <= 1:
        for i, job in enumerate(jobs):
            results[i] = _fit_one(model, *job, callback=callback)  # its iterations can be cancelled
            report(callback, stage, iteration=i + 1, total=len(jobs), message=f"{job[0].name} fitted")
        return results
    with ProcessPoolExecutor(
        max_workers=min(workers, len(jobs)),
        initializer=_init_fit_worker,
        initargs=(model,),
        mp_context=multiprocessing.get_context("spawn"),
    ) as pool:
        futures = {pool.submit(_fit_in_worker, job): i for i, job in enumerate(jobs)}
        try:
            for done, future in enumerate(as_completed(futures), start=1):
                results[futures[future]] = future.result()
                report(
                    callback,
                    stage,
                    iteration=done,
                    total=len(jobs),
                    message=f"{jobs[futures[future]][0].name} fitted",
                )
        except BaseException:
            pool.shutdown(cancel_futures=True)
            raise
    return results


def _combined_history(histories: list[list[dict]]) -> list[dict]:
    """One convergence record for independent fits: at iteration k the sum of the objectives, the
    mean and max matching errors over all expressions (a finished fit keeps its last row)."""
    rows = []
    for k in range(max((len(h) for h in histories), default=0)):
        now = [h[min(k, len(h) - 1)] for h in histories if h]
        rows.append(
            {
                "iteration": k,
                "objective": sum(r["objective"] for r in now),
                "match_error_mean_mm": float(np.mean([r["match_error_mean_mm"] for r in now])),
                "match_error_max_mm": max(r["match_error_max_mm"] for r in now),
                "residual_norm_n": max(r["residual_norm_n"] for r in now),
                "step": max((h[k]["step"] for h in histories if k < len(h)), default=0.0),
                "time_s": max(r["time_s"] for r in now),
            }
        )
    return rows


def _run(problem, method, workers, callback, checkpoint_dir, max_iterations, stage, spread=None):
    if method == "adjoint":
        return optimize_adjoint(
            problem,
            workers=workers,
            callback=callback,
            checkpoint_dir=checkpoint_dir,
            max_iterations=max_iterations,
            stage=stage,
            spread=spread,
        )
    return optimize_penalty(
        problem, callback=callback, checkpoint_dir=checkpoint_dir, max_iterations=max_iterations, stage=stage
    )


def _write_skin(out: Path, mesh, rest, field, alpha) -> None:
    point_data = {
        "outer": mesh.outer.astype(np.uint8),
        "inner": mesh.inner.astype(np.uint8),
        "rim": mesh.rim.astype(np.uint8),
    }
    if field is not None:
        point_data["warp"] = field.warp(alpha)
        point_data["frozen"] = field.frozen.astype(np.uint8)
    meshio.write(
        str(out / "optimized_skin.vtu"), meshio.Mesh(rest, [("tetra", mesh.tets)], point_data=point_data)
    )
    faces = mesh.boundary_faces()
    inner = faces[mesh.inner[faces].all(1)]
    trimesh.Trimesh(rest, inner, process=False).export(str(out / "inner_surface.stl"))


__all__ = ["optimize_design", "point_errors_mm"]
