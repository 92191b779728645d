"""Regional refinement (beyond the paper's whole-face optimization): the thickness of one region of the
face, optimized again on a finer local mesh, with the rest of the skin held at the coarse solution.

The paper refined its forehead by hand on a finer mesh. Here, from a coarse `optimize` result:

1. The region is a set of outer-scan vertices (`{"scan_vertices": [...]}`, or `{"box_mm": [[x0, y0,
   z0], [x1, y1, z1]]}` for the vertices inside an axis-aligned box). Its triangles form the local
   outer surface; the local inner surface is the coarse optimized skin's inner side under each of
   its vertices (so the local skin starts from the coarse thickness); a wall closes the cut.
2. fTetWild meshes that shell at the fine edge (`target_edge_mm`).
3. Each expression is first simulated on the coarse optimized skin at its actuation. On the local
   mesh, the wall nodes (the cut and any stretch of the face's own rim) are held where the coarse
   equilibrium has them, interpolated by the coarse mesh's barycentric embedding; the inner nodes
   under a link's scan vertices follow that link (its m(p_act) transform, or rest for a static link);
   every other node is free. Those interpolated coarse states are also each pose's starting state.
4. The thickness of the local skin is optimized over the expressions by the adjoint method (a
   thickness field of its own, frozen near links and walls so the region joins the coarse skin), and
   each expression's error over the region is reported three ways: on the coarse skin, on the local
   mesh before its optimization (the discretization's share) and after.
"""

from __future__ import annotations

import json
import shutil
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import meshio
import numpy as np

from worker.engine.bundle.format import open_bundle
from worker.engine.bundle.meshing import project_onto_head
from worker.engine.errors import InputError
from worker.engine.geometry import Surface, build_shell, embed_points, read_skin_vtu, tetrahedralize_shell
from worker.engine.geometry.surface import vertex_normals
from worker.engine.head import build_pose_model
from worker.engine.head.links import scan_vertex_under
from worker.engine.progress import ProgressCallback, report

from . import tolerances as tol
from .adjoint import optimize_adjoint
from .elastic import ElasticModel
from .equilibrium import solve_equilibrium
from .head_poses import (
    TAPER_RADIUS_MM,
    forward_solve,
    matching_matrix,
    outer_triangles,
    selected_targets,
    start_actuations,
)
from .problem import DesignProblem, FixedRig, Pose
from .record import ConvergenceRecord
from .results import read_result_actuation
from .thickness import build_thickness_field

REFINE_SAMPLES = 60  # thickness samples of the local field
MATCH_POINTS_MAX = 1500  # region scan vertices in E_match (evenly subsampled; errors use all)


def region_vertices(region: dict[str, Any], scan_vertices_mm: np.ndarray) -> np.ndarray:
    """Sorted outer-scan vertex ids of a region spec; InputError naming what is wrong."""
    if not isinstance(region, dict) or len(region) != 1 or not set(region) <= {"scan_vertices", "box_mm"}:
        raise InputError(
            'refine region: give exactly one of {"scan_vertices": [...]} or {"box_mm": '
            "[[x0, y0, z0], [x1, y1, z1]]}"
        )
    if "scan_vertices" in region:
        try:
            ids = np.unique(np.asarray(region["scan_vertices"], dtype=np.int64))
        except (TypeError, ValueError):
            raise InputError("refine region: scan_vertices must be vertex indices") from None
        if ids.size and (ids[0] < 0 or ids[-1] >= len(scan_vertices_mm)):
            raise InputError(f"refine region: scan vertex ids must lie in 0..{len(scan_vertices_mm) - 1}")
    else:
        try:
            box = np.asarray(region["box_mm"], dtype=np.float64)
        except (TypeError, ValueError):
            raise InputError("refine region: box_mm must be two corners of three numbers") from None
        if box.shape != (2, 3) or not np.all(box[0] < box[1]):
            raise InputError("refine region: box_mm must be [[x0, y0, z0], [x1, y1, z1]] with x0 < x1 etc.")
        ids = np.flatnonzero(np.all((scan_vertices_mm >= box[0]) & (scan_vertices_mm <= box[1]), axis=1))
    if ids.size < 3:
        raise InputError(f"refine region selects {ids.size} scan vertices; it needs a patch of triangles")
    return ids


def refine_region(
    bundle_path,
    coarse_dir,
    out_dir,
    region: dict[str, Any],
    target_edge_mm: float,
    poses: list[str] | None = None,
    workers: int = 1,
    max_iterations: int = tol.OPTIMIZER_MAX_ITERATIONS,
    samples: int = REFINE_SAMPLES,
    callback: ProgressCallback | None = None,
) -> dict[str, Any]:
    """Refine the thickness of `region` on a local mesh at `target_edge_mm` (module docstring) with
    `samples` thickness samples; writes DIR/result.json, refined_skin.vtu (the optimized local rest
    skin), coarse_skin.vtu (the coarse optimized skin, copied) and the convergence record."""
    start = time.perf_counter()
    if not target_edge_mm > 0:
        raise InputError(f"target edge must be positive, got {target_edge_mm}")
    coarse_dir, out = Path(coarse_dir), Path(out_dir)
    fitted = _coarse_actuation(coarse_dir)
    out.mkdir(parents=True, exist_ok=True)
    with open_bundle(bundle_path) as bundle:
        targets = selected_targets(bundle, poses)
        missing = [t.name for t in targets if t.name not in fitted]
        if missing:
            raise InputError(f"result.json in the optimize result has no actuation for {', '.join(missing)}")
        actuation = start_actuations(fitted, bundle, {t.name for t in targets})

        report(callback, "setup", message="coarse skin and its equilibria")
        coarse_mesh = read_skin_vtu(coarse_dir / "optimized_skin.vtu")
        coarse = build_pose_model(bundle, mesh=coarse_mesh)
        coarse_model = ElasticModel(coarse_mesh.tets, coarse_mesh.n_nodes, bundle.material)
        coarse_x = {
            t.name: forward_solve(coarse_model, coarse_mesh.points_mm, coarse, actuation[t.name])
            for t in targets
        }

        report(callback, "mesh", message="local shell and mesh")
        local = _LocalSkin.build(bundle.outer, region, coarse_mesh, target_edge_mm, callback)
        fine_mesh, used = local.mesh, local.used
        fine_model = ElasticModel(fine_mesh.tets, fine_mesh.n_nodes, bundle.material)
        walls, link_groups = _held_nodes(bundle, local)
        held = np.concatenate([walls] + [m for _, m in link_groups])

        # Where the fine nodes sit in the coarse skin: their starting states and the walls' targets.
        to_coarse = embed_points(coarse_mesh.points_mm, coarse_mesh.tets, fine_mesh.points_mm).S
        matching_ids = used[
            np.unique(np.linspace(0, len(used) - 1, min(MATCH_POINTS_MAX, len(used))).astype(np.int64))
        ]
        scan = bundle.outer
        scan_normals = vertex_normals(scan.vertices_mm, scan.faces)[used]
        fine_embedding = embed_points(
            fine_mesh.points_mm, fine_mesh.tets, scan.vertices_mm[used], point_normals=scan_normals
        )
        s = matching_matrix(fine_embedding.S, local.local_of[matching_ids])
        pose_list = [
            _held_pose(
                t,
                np.asarray(to_coarse @ coarse_x[t.name]),
                coarse.head_map.transforms(actuation[t.name]),
                fine_mesh.points_mm,
                walls,
                link_groups,
                s,
                matching_ids,
            )
            for t in targets
        ]

        problem = _thickness_problem(fine_mesh, fine_model, pose_list, held, samples, bundle.design or {})
        field = problem.field
        report(callback, "refine", message=f"{fine_mesh.n_tets} local tets, {len(targets)} expressions")
        result = optimize_adjoint(
            problem, workers=workers, callback=callback, max_iterations=max_iterations, stage="refine"
        )

        rows_out = _pose_rows(
            targets,
            coarse,
            coarse_x,
            fine_model,
            fine_mesh.points_mm,
            fine_embedding,
            pose_list,
            result,
            used,
        )
        alpha = problem.alpha(result.x)
        _write_local_skin(out / "refined_skin.vtu", fine_mesh, field.rest(alpha))
        # The whole skin the region belongs to, beside it: a refine result then molds on its own (the
        # region merged back into it, worker/engine/fabrication/refined.py).
        shutil.copyfile(coarse_dir / "optimized_skin.vtu", out / "coarse_skin.vtu")
        ConvergenceRecord(result.history).save(out, "convergence_refine")
        summary = {
            "method": "adjoint",
            "region_scan_vertices": int(len(used)),
            "target_edge_mm": float(target_edge_mm),
            "n_tets": int(fine_mesh.n_tets),
            "n_nodes": int(fine_mesh.n_nodes),
            "coarse_tets": int(coarse_mesh.n_tets),
            "held_nodes": int(len(held)),
            "iterations": int(result.nit),
            "converged": bool(result.success),
            "message": result.message,
            "wall_seconds": time.perf_counter() - start,
            "thickness": _thickness_figures(field, alpha, fine_mesh.points_mm),
            "poses": rows_out,
        }
        (out / "result.json").write_text(json.dumps(summary, indent=1))
        return summary


def _thickness_problem(
    mesh, model, poses: list[Pose], held: np.ndarray, samples: int, design: dict[str, Any]
) -> DesignProblem:
    """The local skin's thickness problem: `samples` MLS samples over its inner side, held at the
    walls and links, the bundle's minimum thickness."""
    field = build_thickness_field(
        mesh.points_mm,
        outer_triangles(mesh),
        held,
        np.flatnonzero(mesh.inner),
        samples,
        smoothing_iterations=10,
        taper_radius_mm=TAPER_RADIUS_MM,
    )
    return DesignProblem(
        model=model,
        poses=poses,
        field=field,
        optimize_thickness=True,
        optimize_actuation=False,
        min_thickness_mm=float(design.get("min_thickness_mm", 0.0)),
    )


def _coarse_actuation(coarse_dir: Path) -> dict[str, Any]:
    """The fitted actuation of an optimize result folder, which must hold its optimized skin."""
    if not (coarse_dir / "result.json").is_file():
        raise InputError("the optimize result has no result.json (not an optimize result folder)")
    fitted = read_result_actuation(str(coarse_dir / "result.json"), where="--from")
    if not (coarse_dir / "optimized_skin.vtu").is_file():
        raise InputError(
            "optimized_skin.vtu is missing from the optimize result (not an optimize result folder)"
        )
    return fitted


def _pose_rows(
    targets, coarse, coarse_x, fine_model, rest_mm, fine_embedding, pose_list, result, used
) -> list[dict[str, Any]]:
    """Per expression, the region's error on the coarse skin, on the local one before and after."""
    rows = []
    for i, t in enumerate(targets):
        before = _equilibrium_or_start(fine_model, rest_mm, pose_list[i])
        rows.append(
            {
                "name": t.name,
                "error_mm_coarse": _region_error(coarse.embedding.apply(coarse_x[t.name])[used], t, used),
                "error_mm_before": _region_error(fine_embedding.apply(before), t, used),
                "error_mm_after": _region_error(fine_embedding.apply(result.poses_x_mm[i]), t, used),
            }
        )
    return rows


@dataclass
class _LocalSkin:
    """The region's own skin: its scan patch (`used` scan vertex ids, `local_of` scan id -> patch id or
    -1), the patch projected onto the coarse skin's head side (`inner`), and its tet mesh."""

    used: np.ndarray
    local_of: np.ndarray
    patch: Surface
    inner: np.ndarray
    mesh: Any

    @classmethod
    def build(
        cls,
        scan: Surface,
        region: dict[str, Any],
        coarse_mesh,
        target_edge_mm: float,
        callback: ProgressCallback | None,
    ) -> _LocalSkin:
        ids = region_vertices(region, scan.vertices_mm)
        inside = np.zeros(scan.n_vertices, dtype=bool)
        inside[ids] = True
        faces = scan.faces[inside[scan.faces].all(axis=1)]
        if not len(faces):
            raise InputError("refine region holds no whole triangle of the scan")
        used = np.unique(faces)
        local_of = np.full(scan.n_vertices, -1)
        local_of[used] = np.arange(len(used))
        patch = Surface(scan.vertices_mm[used], local_of[faces])
        coarse_faces = coarse_mesh.boundary_faces()
        head_faces = coarse_faces[coarse_mesh.inner[coarse_faces].all(axis=1)]
        inner = project_onto_head(patch, coarse_mesh.points_mm, head_faces)
        mesh = tetrahedralize_shell(build_shell(patch, inner), target_edge_mm, callback=callback)
        return cls(used, local_of, patch, inner, mesh)


def _held_nodes(bundle, local: _LocalSkin) -> tuple[np.ndarray, list[tuple[Any, np.ndarray]]]:
    """The local mesh's wall nodes (which keep the coarse state) and, per link, the inner nodes it
    holds: a node goes to the first link whose scan vertices it lies under, as in the bundle's own
    selection."""
    mesh = local.mesh
    walls = np.flatnonzero(mesh.rim)
    inner_nodes = np.flatnonzero(mesh.inner & ~mesh.rim)
    under = local.used[scan_vertex_under(mesh.points_mm[inner_nodes], local.patch.vertices_mm, local.inner)]
    link_groups, taken = [], np.zeros(mesh.n_nodes, dtype=bool)
    taken[walls] = True
    for link in bundle.links:
        region_ids = link.region.get("scan_vertices")
        if region_ids is None:
            continue
        members = inner_nodes[np.isin(under, np.asarray(region_ids)) & ~taken[inner_nodes]]
        if members.size:
            taken[members] = True
            link_groups.append((link, members))
    return walls, link_groups


def _held_pose(
    target,
    x_start: np.ndarray,
    transforms: dict[str, np.ndarray],
    points_mm: np.ndarray,
    walls: np.ndarray,
    link_groups,
    s,
    matching_ids: np.ndarray,
) -> Pose:
    """The local skin's pose of one expression: the walls at the coarse state, each link's nodes moved
    by its transform, every other node starting where the coarse skin has it."""
    positions = [x_start[walls]]
    for link, members in link_groups:
        m = transforms[link.name] if link.kind == "moving" else np.eye(4)
        positions.append(points_mm[members] @ m[:3, :3].T + m[:3, 3])
    held = np.concatenate([walls] + [m for _, m in link_groups])
    rig = FixedRig(held, np.concatenate(positions))
    x_start[held] = rig.positions(np.zeros(0))
    return Pose(target.name, rig, np.zeros(0), s, target.surface.vertices_mm[matching_ids], x0_mm=x_start)


def _thickness_figures(field, alpha: np.ndarray, rest0_mm: np.ndarray) -> dict[str, Any]:
    rest = field.rest(alpha)
    return {
        "alpha": [float(a) for a in alpha],
        "min_thickness_mm": float(field.thickness_mm(alpha).min()),
        "max_change_mm": float(np.linalg.norm(rest - rest0_mm, axis=1).max()),
    }


def _region_error(points_mm: np.ndarray, target, used: np.ndarray) -> dict[str, float]:
    e = np.linalg.norm(points_mm - target.surface.vertices_mm[used], axis=1)
    return {"mean": float(e.mean()), "max": float(e.max())}


def _equilibrium_or_start(model, rest_mm, pose) -> np.ndarray:
    """The local skin's equilibrium at its starting thickness (warm from the coarse state)."""
    eq = solve_equilibrium(
        model, rest_mm, pose.rig.fixed_nodes, pose.rig.positions(np.zeros(0)), x0_mm=pose.x0_mm
    )
    return eq.x_mm


def _write_local_skin(path: Path, mesh, rest_mm: np.ndarray) -> None:
    meshio.write(
        path,
        meshio.Mesh(
            rest_mm,
            [("tetra", mesh.tets)],
            point_data={
                "outer": mesh.outer.astype(np.uint8),
                "inner": mesh.inner.astype(np.uint8),
                "rim": mesh.rim.astype(np.uint8),
            },
        ),
    )


__all__ = ["refine_region", "region_vertices"]
