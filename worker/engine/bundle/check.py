"""`facecloning bundle check DIR|ZIP`: validate a bundle completely and summarize it.

Beyond what loading checks (files, fields, vertex counts, manifold and self-intersection-free outer
surface, calibration columns and ranges, target actuations), the check builds the inner surface and runs
every link's region on it, so a link that would hold no node is reported before any meshing, and it fits
the actuator map to report its fit residual and leave-out validation.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from worker.engine.geometry import boundary_loops, read_skin_vtu
from worker.engine.head.links import scan_vertex_under, select_link_nodes
from worker.engine.head.mapping import QuadraticMap

from .format import open_bundle
from .meshing import inner_surface_vertices


def check_bundle(path: str | Path) -> dict[str, Any]:
    """Validate the bundle at `path` (folder or .zip); return its summary. Raises InputError on the
    first problem, naming file and field."""
    with open_bundle(path) as bundle:
        n = bundle.outer.n_vertices
        if bundle.skin_kind == "mesh":
            mesh = read_skin_vtu(bundle.mesh_path)
            points = mesh.points_mm
            inner_ids, rim_ids = np.flatnonzero(mesh.inner), np.flatnonzero(mesh.rim)
            thickness = None
        else:
            inner = inner_surface_vertices(bundle)
            # Candidates: the inner surface's vertices stand in for the inner nodes of the future mesh;
            # rim candidates are the inner copies of the boundary-loop vertices.
            points = inner
            inner_ids = np.arange(n)
            rim_ids = np.unique(np.concatenate(boundary_loops(bundle.outer.faces)))
            thickness = np.linalg.norm(bundle.outer.vertices_mm - inner, axis=1)
            scan_vertex = np.arange(n)
        reference = None
        if bundle.skin_kind == "mesh":
            # As build_pose_model selects them, so that the check accepts every mesh a simulation
            # accepts: nodes under scan vertices through the head surface when the bundle keeps one,
            # and the nearest nodes for a link smaller than the mesh's elements.
            has_head = bundle.inner_path is not None or bundle.thickness_mm is not None
            head = inner_surface_vertices(bundle) if has_head else None
            scan_vertex = scan_vertex_under(points, bundle.outer.vertices_mm, head)
            reference = None if head is None else np.concatenate([bundle.outer.vertices_mm, head])
        nodes = select_link_nodes(
            bundle.links, inner_ids, rim_ids, points, scan_vertex, nearest_reference_mm=reference
        )
        moving = bundle.moving_links
        head_map = QuadraticMap.fit(
            bundle.actuators,
            [link.name for link in moving],
            np.array([link.origin_mm for link in moving]),
            bundle.calibration_actuations,
            bundle.calibration_poses,
            declared={link.name: link.actuators for link in moving if link.actuators},
        )
        summary: dict[str, Any] = {
            "format": bundle.data["format"],
            "outer": {
                "file": bundle.data["skin"]["outer"],
                "vertices": n,
                "triangles": int(len(bundle.outer.faces)),
            },
            "skin": {"kind": bundle.skin_kind, "target_edge_mm": bundle.target_edge_mm},
            "material": {
                "youngs_modulus_pa": bundle.material.youngs_modulus_pa,
                "poisson_ratio": bundle.material.poisson_ratio,
                "density_kg_m3": bundle.density_kg_m3,
            },
            "actuators": [a.name for a in bundle.actuators],
            "links": {
                link.name: {"kind": link.kind, "nodes": int(nodes[link.name].size)} for link in bundle.links
            },
            "calibration": {
                "samples": int(len(bundle.calibration_actuations)),
                "fit_residual": _short(head_map.fit_report["fit_residual"]),
                "validation": _short(head_map.fit_report["validation"]),
                "link_actuators": {k: v["actuators"] for k, v in head_map.fit_report["links"].items()},
            },
            "targets": [
                {"name": t.name, "dense": t.dense, "actuation": t.actuation is not None}
                for t in bundle.targets
            ],
            "design": bundle.design,
        }
        if thickness is not None:
            summary["skin"].update(
                {
                    "thickness_min_mm": float(thickness.min()),
                    "thickness_max_mm": float(thickness.max()),
                    "thickness_mean_mm": float(thickness.mean()),
                }
            )
    return summary


def _short(report: dict[str, Any]) -> dict[str, float]:
    return {k: v for k, v in report.items() if k != "per_link"}
