"""Face-scale thickness recovery (`facecloning validate face-recovery`): the thickness optimization
proved on the face, where the answer is known.

A reference skin A is a bundle as given (the demo bundle). A perturbed skin B is the same face on a
head pushed deeper, away from the face, by a random smooth seeded field that is zero near every
attachment link and every opening of the face: B is up to `max_excess` (0.8) thicker than A, relative
to A, somewhere, and equal to A where it is fixed to the head. The warp alpha in [0.2, 1] only thins,
so A's skin is within reach of B's optimizer. A and B are meshed independently (the mesher's seed);
A's expressions, simulated at the bundle's hand-set actuations on A's mesh, are B's targets. What no
optimizer can remove is the remeshing floor: the same expressions simulated on A meshed with another
seed, compared with A's. `optimize_design` (what "thickness") then runs on B, and result.json says how
much of the gap between the start (B unoptimized) and that floor it closed, over the vertices each
expression moves by more than 1 mm, and how close the recovered thickness came to A's.
"""

from __future__ import annotations

import json
import shutil
import time
from pathlib import Path
from typing import Any

import meshio
import numpy as np
import trimesh
from scipy.spatial import cKDTree

from worker.engine.bundle import mesh_bundle
from worker.engine.bundle.format import open_bundle
from worker.engine.demo import build_demo_bundle
from worker.engine.errors import InputError, NotConverged
from worker.engine.geometry import boundary_loops, load_surface, save_surface
from worker.engine.geometry.tetmesh import boundary_faces, check_mesher_settings
from worker.engine.head import build_pose_model
from worker.engine.progress import ProgressCallback, report

from . import tolerances as tol
from .optimize import METHODS, optimize_design

DEFAULT_EXPRESSIONS = ("jaw_open", "smile", "brow_raise", "cheek_puff")
MOVING_MM = 1.0  # a vertex "moves" in an expression when A's simulation moves it further than this
MAX_EXCESS = 0.8  # B is at most 1.8 x as thick as A: within the warp's reach (alpha >= 0.2 thins 5 x)
# The field is zero within TAPER_START_MM of a link's or an opening's scan vertices and full beyond
# TAPER_END_MM: past the optimizer's 5 mm link taper, so the thickness to recover lies where the
# warp may move, and the trimmed inner surface at the eyes is A's. On the demo face 2,521 of the
# 6,706 scan vertices lie where the taper is above one half (1,910 with 8 -> 20 mm, which left the
# perturbation below the remeshing noise of jaw_open: start 0.86 mm, floor 0.98 mm).
TAPER_START_MM = 6.0
TAPER_END_MM = 14.0
BUMPS = 12  # Gaussian bumps of the random field: enough to cover the free cheeks, forehead and chin
BUMP_WIDTH_MM = 25.0  # their width: smooth at the scale of the MLS samples (about 15 mm apart at 200)
PERTURBED_EXCESS_MM = 1.0  # scan vertices where B is this much thicker than A count as "perturbed"
LOAD_STEPS = 8  # as optimize_design's own forward simulations


def perturbation_field(
    outer_mm: np.ndarray, held_vertices: np.ndarray, seed: int, max_excess: float = MAX_EXCESS
) -> np.ndarray:
    """The relative excess depth g (q,) >= 0 per scan vertex, max(g) = max_excess: a seeded sum of
    Gaussian bumps times a smoothstep taper from zero at the held vertices (links, openings).

    outer_mm (q, 3) the scan; held_vertices: the scan vertex ids the field must leave alone."""
    rng = np.random.default_rng(seed)
    distance_mm, _ = cKDTree(outer_mm[held_vertices]).query(outer_mm)
    ramp = np.clip((distance_mm - TAPER_START_MM) / (TAPER_END_MM - TAPER_START_MM), 0.0, 1.0)
    taper = ramp * ramp * (3.0 - 2.0 * ramp)
    free = np.flatnonzero(taper > 0.5)
    if len(free) < BUMPS:
        raise InputError(
            "the head has no room for a perturbation: every scan vertex lies within "
            f"{TAPER_END_MM:g} mm of a link or an opening"
        )
    centres = outer_mm[rng.choice(free, BUMPS, replace=False)]
    heights = rng.uniform(0.3, 1.0, BUMPS)
    d2 = ((outer_mm[:, None, :] - centres[None, :, :]) ** 2).sum(-1)
    field = (heights[None, :] * np.exp(-d2 / BUMP_WIDTH_MM**2)).sum(1) * taper
    return max_excess * field / field.max()


def _inner_faces(points_mm: np.ndarray, tets: np.ndarray, inner: np.ndarray) -> trimesh.Trimesh:
    faces = boundary_faces(tets)
    return trimesh.Trimesh(points_mm, faces[inner[faces].all(1)], process=False)


def skin_thickness_mm(vtu_path: Path, scan_mm: np.ndarray) -> np.ndarray:
    """Distance (q,) mm from each scan vertex to the inner surface of a skin mesh (a .vtu with point
    data `inner`): the thickness under the face, on any mesh of it."""
    mesh = meshio.read(str(vtu_path))
    inner = np.asarray(mesh.point_data["inner"], dtype=bool)
    _, distance, _ = trimesh.proximity.closest_point(
        _inner_faces(mesh.points, mesh.cells_dict["tetra"], inner), scan_mm
    )
    return distance


def _stats(errors_mm: np.ndarray) -> dict[str, float]:
    return {
        "mean": float(errors_mm.mean()),
        "p95": float(np.percentile(errors_mm, 95)),
        "max": float(errors_mm.max()),
    }


def _closed(start: float, optimized: float, floor: float) -> float | None:
    """Share of the closable gap closed, (start - optimized) / (start - floor); None without a gap."""
    return None if start <= floor else float((start - optimized) / (start - floor))


def _surface_vertices(path: Path) -> np.ndarray:
    return np.asarray(load_surface(path).vertices_mm, dtype=np.float64)


class FaceRecovery:
    """One run: the steps in the order `run` takes them, each writing under out_dir."""

    def __init__(
        self,
        out_dir,
        bundle_path=None,
        seed: int = 0,
        target_edge_mm: float = 7.5,
        epsilon_rel: float = 5e-3,
        num_opt_iter: int | None = 10,
        expressions: list[str] | None = None,
        select_poses: int | None = None,
        max_iterations: int = tol.OPTIMIZER_MAX_ITERATIONS,
        method: str = "adjoint",
        workers: int = 1,
        callback: ProgressCallback | None = None,
        spread=None,
    ):
        if seed < 0:
            raise InputError(f"seed must not be negative, got {seed}")
        check_mesher_settings(target_edge_mm, epsilon_rel, num_opt_iter, 3 * seed + 2)
        if workers < 1:
            raise InputError("workers must be at least 1")
        if max_iterations < 1:
            raise InputError("max_iterations must be at least 1")
        self.out = Path(out_dir)
        self.bundle_path = bundle_path
        self.seed = seed
        self.mesher = {
            "target_edge_mm": target_edge_mm,
            "epsilon_rel": epsilon_rel,
            "num_opt_iter": num_opt_iter,
        }
        self.expressions = list(expressions or DEFAULT_EXPRESSIONS)
        if not self.expressions or len(set(self.expressions)) != len(self.expressions):
            raise InputError("expressions: give distinct target names")
        if select_poses is not None and not 1 <= select_poses <= len(self.expressions):
            raise InputError(f"cannot select {select_poses} poses from {len(self.expressions)} expressions")
        if method not in METHODS:
            raise InputError(f"unknown method {method!r} (choose from {', '.join(METHODS)})")
        self.select_poses = select_poses
        self.max_iterations = max_iterations
        self.method = method
        self.workers = workers
        self.callback = callback
        self.spread = spread

    def run(self) -> dict[str, Any]:
        started = time.perf_counter()
        self.out.mkdir(parents=True, exist_ok=True)
        reference = self._reference_bundle()
        excess = self._perturbed_bundle(reference)
        # Three meshes from three seeds: A, A again (the floor), B.
        mesh_a = self._mesh(reference, "reference_mesh", 3 * self.seed)
        mesh_a2 = self._mesh(reference, "reference_remesh", 3 * self.seed + 1)
        mesh_b = self._mesh(self.out / "perturbed", "perturbed_mesh", 3 * self.seed + 2)
        targets = self._simulate(mesh_a, "targets")
        remeshed = self._simulate(mesh_a2, "remeshed")
        self._write_targets(targets)
        report(self.callback, "optimize", message=f"thickness of B over {len(self.expressions)} expressions")
        optimized = optimize_design(
            mesh_b,
            self.out / "optimize",
            method=self.method,
            what="thickness",
            poses=self.expressions,
            workers=self.workers,
            callback=self.callback,
            max_iterations=self.max_iterations,
            select_poses=self.select_poses,
            spread=self.spread,
        )
        summary = self._summary(reference, targets, remeshed, optimized, excess, (mesh_a, mesh_a2, mesh_b))
        summary["wall_seconds"] = time.perf_counter() - started
        (self.out / "result.json").write_text(json.dumps(summary, indent=1))
        return summary

    def _reference_bundle(self) -> Path:
        """A: a copy of the given bundle (or the demo bundle, built now), checked for what B needs."""
        target = self.out / "reference"
        shutil.rmtree(target, ignore_errors=True)
        if self.bundle_path is None:
            report(self.callback, "setup", message="demo bundle")
            build_demo_bundle(target)
        else:
            with open_bundle(self.bundle_path) as bundle:
                shutil.copytree(bundle.root, target)
            # A ready mesh is one mesh of A; the floor needs A meshed here, at two seeds, from its head.
            project = json.loads((target / "project.json").read_text())
            if "mesh" in project["skin"] and "inner" in project["skin"]:
                del project["skin"]["mesh"]
                (target / "project.json").write_text(json.dumps(project, indent=1))
        with open_bundle(target) as bundle:
            if bundle.skin_kind != "inner":
                raise InputError(
                    "face-recovery needs a bundle whose skin is given by skin.inner (the head "
                    f"surface), not by skin.{bundle.skin_kind}"
                )
            head = load_surface(bundle.inner_path)
            if len(head.vertices_mm) != len(bundle.outer.vertices_mm):
                raise InputError(
                    "face-recovery needs skin.inner with one point per outer vertex "
                    f"({len(head.vertices_mm)} given, the outer has "
                    f"{len(bundle.outer.vertices_mm)})"
                )
            names = {t.name: t for t in bundle.targets}
            for name in self.expressions:
                if name not in names:
                    raise InputError(
                        f"expressions: no target named {name!r} in the bundle (has: {', '.join(names)})"
                    )
                if names[name].actuation is None:
                    raise InputError(f"expressions: target {name!r} has no hand-set actuation")
        return target

    def _perturbed_bundle(self, reference: Path) -> np.ndarray:
        """B: A's bundle with the head pushed deeper along A's own inner offsets; returns g (q,)."""
        target = self.out / "perturbed"
        shutil.rmtree(target, ignore_errors=True)
        shutil.copytree(reference, target)
        with open_bundle(reference) as bundle:
            outer = bundle.outer.vertices_mm
            head = load_surface(bundle.inner_path)
            held = [
                np.asarray(link.region["scan_vertices"], dtype=np.int64)
                for link in bundle.links
                if "scan_vertices" in link.region
            ]
            held += [np.asarray(loop, dtype=np.int64) for loop in boundary_loops(bundle.outer.faces)]
            excess = perturbation_field(outer, np.unique(np.concatenate(held)), self.seed)
            deeper = outer + (head.vertices_mm - outer) * (1.0 + excess)[:, None]
            save_surface(target / Path(bundle.inner_path).relative_to(bundle.root), deeper, head.faces)
        np.save(self.out / "perturbation.npy", excess)
        return excess

    def _mesh(self, bundle_dir: Path, name: str, seed: int) -> Path:
        """A copy of the bundle with its skin meshed at `seed` (skin.mesh), the head surface kept so
        links map nodes to scan vertices as when meshing."""
        report(self.callback, "mesh", message=f"{name} (seed {seed})")
        target = self.out / name
        shutil.rmtree(target, ignore_errors=True)
        shutil.copytree(bundle_dir, target)
        mesh_bundle(
            bundle_dir,
            target / "mesh",
            target_edge_mm=self.mesher["target_edge_mm"],
            epsilon_rel=self.mesher["epsilon_rel"],
            num_opt_iter=self.mesher["num_opt_iter"],
            seed=seed,
        )
        project = json.loads((target / "project.json").read_text())
        project["skin"]["mesh"] = "mesh/skin.vtu"
        (target / "project.json").write_text(json.dumps(project, indent=1))
        return target

    def _simulate(self, bundle_dir: Path, label: str) -> dict[str, np.ndarray]:
        """The expressions at their hand-set actuations on a meshed bundle: name -> outer scan (q, 3)."""
        surfaces = {}
        with open_bundle(bundle_dir) as bundle:
            pose_model = build_pose_model(bundle)
            for i, name in enumerate(self.expressions):
                report(
                    self.callback,
                    "simulate",
                    iteration=i,
                    total=len(self.expressions),
                    message=f"{label}: {name}",
                )
                actuation = np.asarray(bundle.target(name).actuation)
                result, surface = pose_model.solve(actuation, load_steps=LOAD_STEPS)
                if not result.converged:
                    raise NotConverged(
                        f"{label}: the simulation of {name} found no equilibrium ({result.message})"
                    )
                surfaces[name] = surface
        return surfaces

    def _write_targets(self, targets: dict[str, np.ndarray]) -> None:
        """B's targets are A's simulated expressions (scan topology), and only those optimized."""
        bundle_dir = self.out / "perturbed_mesh"
        project = json.loads((bundle_dir / "project.json").read_text())
        faces = load_surface(bundle_dir / project["skin"]["outer"]).faces
        given = {t["name"]: t for t in project["targets"]}
        (bundle_dir / "simulated_targets").mkdir(exist_ok=True)
        project["targets"] = []
        for name, surface in targets.items():
            save_surface(bundle_dir / "simulated_targets" / f"{name}.ply", surface, faces)
            project["targets"].append(dict(given[name], mesh=f"simulated_targets/{name}.ply"))
        # B's design set is these targets: the reference's may name expressions B no longer has.
        project.setdefault("design", {})["poses"] = list(targets)
        (bundle_dir / "project.json").write_text(json.dumps(project, indent=1))

    def _summary(self, reference, targets, remeshed, optimized, excess, meshes) -> dict[str, Any]:
        with open_bundle(reference) as bundle:
            neutral = bundle.outer.vertices_mm
        opt_dir = self.out / "optimize"
        rows, all_start, all_opt, all_floor = [], [], [], []
        for name, target in targets.items():
            moving = np.linalg.norm(target - neutral, axis=1) > MOVING_MM
            # optimize_design's own surfaces: the unoptimized one of its error maps, the optimized one
            start = np.linalg.norm(
                _surface_vertices(opt_dir / "errors" / f"{name}_before.ply") - target, axis=1
            )
            after = np.linalg.norm(_surface_vertices(opt_dir / "poses" / f"{name}.ply") - target, axis=1)
            floor = np.linalg.norm(remeshed[name] - target, axis=1)
            s, o, f = _stats(start[moving]), _stats(after[moving]), _stats(floor[moving])
            rows.append(
                {
                    "name": name,
                    "moving_vertices": int(moving.sum()),
                    "start_mm": s,
                    "optimized_mm": o,
                    "floor_mm": f,
                    "gap_closed": _closed(s["mean"], o["mean"], f["mean"]),
                }
            )
            all_start.append(start[moving])
            all_opt.append(after[moving])
            all_floor.append(floor[moving])
        s, o, f = (_stats(np.concatenate(e)) for e in (all_start, all_opt, all_floor))
        stage = optimized["stages"]["thickness"]
        return {
            "seed": self.seed,
            "mesher_seeds": {
                "reference": 3 * self.seed,
                "remesh": 3 * self.seed + 1,
                "perturbed": 3 * self.seed + 2,
            },
            "mesher": self.mesher,
            "method": self.method,
            "max_iterations": self.max_iterations,
            "workers": self.workers,
            "moving_threshold_mm": MOVING_MM,
            "n_tets": {
                label: int(json.loads((m / "mesh" / "summary.json").read_text())["mesh"]["tets"])
                for label, m in zip(("reference", "remesh", "perturbed"), meshes, strict=True)
            },
            "expressions": rows,
            "thickness_set": [p["name"] for p in optimized["poses"] if p["in_thickness_set"]],
            "overall": {
                "start_mm": s,
                "optimized_mm": o,
                "floor_mm": f,
                "gap_closed": _closed(s["mean"], o["mean"], f["mean"]),
            },
            "optimizer": {
                "iterations": int(stage["iterations"]),
                "converged": bool(stage["converged"]),
                "message": stage["message"],
                "wall_seconds": optimized["wall_seconds"],
            },
            "thickness": self._thickness(neutral, excess, meshes),
        }

    def _thickness(self, neutral, excess, meshes) -> dict[str, Any]:
        """Recovered thickness under the face: optimized B against A and unoptimized B, at the scan
        vertices where B was made thicker; and the warp at B's inner nodes (above 1: inside the head)."""
        mesh_a, _, mesh_b = meshes
        reference = skin_thickness_mm(mesh_a / "mesh" / "skin.vtu", neutral)
        start = skin_thickness_mm(mesh_b / "mesh" / "skin.vtu", neutral)
        optimized_vtu = self.out / "optimize" / "optimized_skin.vtu"
        result = skin_thickness_mm(optimized_vtu, neutral)
        perturbed = start - reference > PERTURBED_EXCESS_MM
        skin = meshio.read(str(optimized_vtu))
        inner_free = np.asarray(skin.point_data["inner"], dtype=bool) & ~np.asarray(
            skin.point_data["outer"], dtype=bool
        )
        warp = np.asarray(skin.point_data["warp"])[inner_free]
        if not perturbed.any():
            raise RuntimeError(
                f"the perturbed head is nowhere thicker than the reference by {PERTURBED_EXCESS_MM:g} mm"
            )
        return {
            "perturbed_vertices": int(perturbed.sum()),
            "excess_relative_max": float(excess.max()),
            "reference_mm_mean": float(reference[perturbed].mean()),
            "start_mm_mean": float(start[perturbed].mean()),
            "optimized_mm_mean": float(result[perturbed].mean()),
            "start_abs_difference_mm": float(np.abs(start - reference)[perturbed].mean()),
            "optimized_abs_difference_mm": float(np.abs(result - reference)[perturbed].mean()),
            # of the thickness B has beyond A's, the share the optimization took away
            "excess_removed": float((start - result)[perturbed].sum() / (start - reference)[perturbed].sum()),
            "warp_max_inner": float(warp.max()),
            "inner_nodes_inside_head": int((warp > 1.0 + 1e-9).sum()),
        }


def validate_face_recovery(
    out_dir,
    bundle_path=None,
    seed: int = 0,
    target_edge_mm: float = 7.5,
    epsilon_rel: float = 5e-3,
    num_opt_iter: int | None = 10,
    expressions: list[str] | None = None,
    select_poses: int | None = None,
    max_iterations: int = tol.OPTIMIZER_MAX_ITERATIONS,
    method: str = "adjoint",
    workers: int = 1,
    callback: ProgressCallback | None = None,
    spread=None,
) -> dict[str, Any]:
    """Recover a perturbed head's skin thickness on the face (see the module docstring); writes
    result.json and every intermediate bundle, mesh and optimization under out_dir; returns result.json's
    content. bundle_path: the reference bundle (None: the demo bundle, built from the shared data)."""
    return FaceRecovery(
        out_dir,
        bundle_path,
        seed,
        target_edge_mm,
        epsilon_rel,
        num_opt_iter,
        expressions,
        select_poses,
        max_iterations,
        method,
        workers,
        callback,
        spread,
    ).run()
