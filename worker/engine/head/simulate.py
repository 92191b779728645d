"""Pose simulation: the skin's static equilibrium for given actuator values (paper Sec. 5/7), and the
`facecloning simulate-pose BUNDLE --actuation ... [--target NAME] --out DIR` entry point.

`build_pose_model` gathers everything a pose needs once (tet mesh, elastic body, link nodes, the fitted
m(p_act), the embedding S of the outer scan); `PoseModel.solve` then applies m(p_act) to the moving links'
nodes as rigid transforms, holds the static links' nodes, leaves the rest free and calls the FEM's
`solve_static`. The design package reuses PoseModel for its optimizations.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any

import meshio
import numpy as np
import trimesh

# No cycle: the bundle modules import head's links, mapping and actuators, never this module.
from worker.engine.bundle.format import open_bundle
from worker.engine.bundle.meshing import inner_surface_vertices, skin_mesh_for
from worker.engine.errors import InputError
from worker.engine.fem import ElasticBody, TetMesh, solve_static
from worker.engine.geometry import embed_surface, save_surface
from worker.engine.progress import ProgressCallback, report

from .actuators import check_actuation, clamp_actuation, rest_actuation
from .links import (
    link_constraints,
    link_paths,
    release_crushed_elements,
    scan_vertex_under,
    select_link_nodes,
)
from .mapping import QuadraticMap


@dataclass
class PoseModel:
    """All a pose simulation needs. mesh: geometry.SkinMesh; body: fem.ElasticBody; link_nodes: node ids
    per link name; head_map: QuadraticMap; embedding: geometry.Embedding of the outer scan;
    scan_faces: (m, 3) triangles of the outer scan."""

    bundle: Any
    mesh: Any
    body: Any
    links: list[Any]
    link_nodes: dict[str, np.ndarray]
    head_map: QuadraticMap
    embedding: Any
    scan_faces: np.ndarray
    released_link_nodes: int = 0  # link nodes freed where two links' regions meet in one element

    def constraints(self, actuation: np.ndarray) -> list[Any]:
        """FEM constraints for an actuation vector (clamped to range by the map): each moving link
        ramped along its final rigid transform."""
        return link_constraints(self.links, self.link_nodes, self.head_map.transforms(actuation))

    def path_constraints(self, actuation: np.ndarray) -> list[Any]:
        """FEM constraints that move the links as the head itself does while its actuators travel in
        a straight line from their rest values to `actuation` (clamped to range)."""
        start = rest_actuation(self.bundle.actuators)
        end = clamp_actuation(np.asarray(actuation, dtype=np.float64), self.bundle.actuators)

        @lru_cache(maxsize=16)  # every link asks for the same t; the solver's probes revisit a few
        def transforms_at(t: float) -> dict[str, np.ndarray]:
            return self.head_map.transforms(start + t * (end - start))

        return link_paths(self.links, self.link_nodes, lambda t: transforms_at(float(t)))

    def solve(
        self,
        actuation: np.ndarray,
        load_steps: int = 10,
        x0: np.ndarray | None = None,
        callback: ProgressCallback | None = None,
        body: Any = None,
    ) -> tuple[Any, np.ndarray]:
        """Equilibrium for `actuation`: (fem.StaticResult, deformed outer scan (q, 3) mm). body: an
        fem.ElasticBody on another rest shape of the same mesh (a thickness design) instead of ours.

        From rest, the links first ramp along their final rigid motion. Where that finds no
        equilibrium (a wide-open jaw: the ramp's straight chord drags the chin through a path the
        skin cannot follow) the solve starts again and follows the actuators' own path, with twice
        the load steps."""
        body = body if body is not None else self.body
        result = solve_static(
            body, self.constraints(actuation), load_steps=load_steps, x0=x0, callback=callback
        )
        if not result.converged and x0 is None:
            report(callback, "simulate", message="no equilibrium by the rigid ramp; following the actuators")
            result = solve_static(
                body, self.path_constraints(actuation), load_steps=2 * load_steps, callback=callback
            )
        return result, self.embedding.apply(result.x_mm)


def build_pose_model(bundle: Any, mesh: Any = None, callback: ProgressCallback | None = None) -> PoseModel:
    """PoseModel for a loaded bundle (bundle.format.Bundle). mesh: a geometry.SkinMesh to use instead of
    the bundle's own (`skin.mesh`, or meshed now at `skin.target_edge_mm`)."""
    if mesh is None:
        mesh = skin_mesh_for(bundle, callback=callback)
    report(callback, "setup", message="links, actuator map, embedding")
    moving = bundle.moving_links
    head_map = QuadraticMap.fit(
        bundle.actuators,
        [link.name for link in moving],
        np.array([link.origin_mm for link in moving]),
        bundle.calibration_actuations,
        bundle.calibration_poses,
        declared={link.name: link.actuators for link in moving if link.actuators},
    )

    has_head = bundle.inner_path is not None or bundle.thickness_mm is not None
    inner_surface = inner_surface_vertices(bundle) if has_head else None
    scan_vertex = scan_vertex_under(mesh.points_mm, bundle.outer.vertices_mm, inner_surface)
    reference = None if inner_surface is None else np.concatenate([bundle.outer.vertices_mm, inner_surface])
    link_nodes = select_link_nodes(
        bundle.links,
        np.flatnonzero(mesh.inner),
        np.flatnonzero(mesh.rim),
        mesh.points_mm,
        scan_vertex,
        nearest_reference_mm=reference,
    )
    link_nodes, released = release_crushed_elements(bundle.links, link_nodes, mesh.tets)
    body = ElasticBody(TetMesh(mesh.points_mm, mesh.tets), bundle.material)
    embedding = embed_surface(mesh.points_mm, mesh.tets, bundle.outer.vertices_mm, bundle.outer.faces)
    return PoseModel(
        bundle,
        mesh,
        body,
        list(bundle.links),
        link_nodes,
        head_map,
        embedding,
        bundle.outer.faces,
        released_link_nodes=released,
    )


def target_error_mm(deformed_scan_mm: np.ndarray, target: Any) -> np.ndarray:
    """Per scan vertex error (q,) mm to a target: vertex-to-vertex for a dense target, else the distance
    to the closest point of the target surface."""
    if target.dense:
        return np.linalg.norm(deformed_scan_mm - target.surface.vertices_mm, axis=1)

    mesh = trimesh.Trimesh(target.surface.vertices_mm, target.surface.faces, process=False)
    _, distance, _ = trimesh.proximity.closest_point(mesh, deformed_scan_mm)
    return distance


def write_pose_outputs(out: Path, model: PoseModel, result: Any, deformed_scan: np.ndarray) -> None:
    """deformed.vtu (tags + displacement) and deformed_outer.ply (scan topology, neutral vertex order)."""
    mesh = model.mesh
    meshio.write(
        str(out / "deformed.vtu"),
        meshio.Mesh(
            result.x_mm,
            [("tetra", mesh.tets)],
            point_data={
                "displacement_mm": result.x_mm - mesh.points_mm,
                "outer": mesh.outer.astype(np.uint8),
                "inner": mesh.inner.astype(np.uint8),
                "rim": mesh.rim.astype(np.uint8),
            },
        ),
    )
    save_surface(out / "deformed_outer.ply", deformed_scan, model.scan_faces)


def simulate_pose(
    bundle_path: str | Path,
    out_dir: str | Path,
    actuation: Any = None,
    target: str | None = None,
    callback: ProgressCallback | None = None,
    load_steps: int = 10,
) -> dict[str, Any]:
    """Simulate the skin for one actuation; write deformed.vtu, deformed_outer.ply and summary.json.

    actuation: a sequence of one value per actuator (or None to use the target's hand-set actuation).
    target: a target name; its per-vertex error (mean/max mm) goes into the summary. Raises InputError on
    a wrong-length or out-of-range actuation or an unknown target.
    """
    out = Path(out_dir)
    with open_bundle(bundle_path) as bundle:
        chosen = bundle.target(target) if target is not None else None
        if actuation is None:
            if chosen is None or chosen.actuation is None:
                raise InputError("no actuation given (and no target with a hand-set actuation)")
            values = chosen.actuation
        else:
            values = check_actuation(actuation, bundle.actuators)
        model = build_pose_model(bundle, callback=callback)
        result, deformed_scan = model.solve(values, load_steps=load_steps, callback=callback)
        out.mkdir(parents=True, exist_ok=True)
        write_pose_outputs(out, model, result, deformed_scan)
        summary: dict[str, Any] = {
            "actuation": dict(zip([a.name for a in bundle.actuators], map(float, values), strict=True)),
            "solver": {
                "converged": bool(result.converged),
                "newton_iterations": int(result.newton_iterations),
                "load_steps": int(result.load_steps),
                "residual_norm_n": float(result.residual_norm_n),
                "energy_j": float(result.energy_j),
                "linear_solver": result.linear_solver,
                "wall_seconds": float(result.wall_seconds),
                "message": result.message,
            },
            "mesh": {"tets": model.mesh.n_tets, "nodes": model.mesh.n_nodes},
            "links": {
                name: {"nodes": int(nodes.size), "reaction_force_n": result.reaction_forces_n[i].tolist()}
                for i, (name, nodes) in enumerate(model.link_nodes.items())
            },
            "files": {"skin": "deformed.vtu", "outer": "deformed_outer.ply"},
        }
        if chosen is not None:
            error = target_error_mm(deformed_scan, chosen)
            rest_error = target_error_mm(bundle.outer.vertices_mm, chosen)
            summary["target"] = {
                "name": chosen.name,
                "error_mean_mm": float(error.mean()),
                "error_max_mm": float(error.max()),
                "rest_error_mean_mm": float(rest_error.mean()),
                "rest_error_max_mm": float(rest_error.max()),
            }
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    return summary
