"""`facecloning demo build --out DIR`: the demo project bundle, built from the ICT-FaceKit face data.

Writes a complete format-1 bundle: the neutral face, the synthetic skull (head.obj, the face offset
4–20 mm inward along smoothed normals, see `mechanism.skull_depth_mm`; one point per face vertex, and
the shell builder leaves its triangles out near the eye and mouth openings and under a nose core where
they would cross the face, see `geometry.shell`), the 13-actuator head with its links
and 240 calibration samples generated from the mechanism with 0.1 mm tracking noise, the 15 expressions
as targets with hand-set actuations, the material (the paper's cured GI-245: E = 78 kPa, ν = 0.47), and
the ICT-FaceKit MIT licence text, which must travel with anything derived from the face.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from worker.engine.bundle.format import write_calibration
from worker.engine.geometry import boundary_loops, load_surface, offset_inward, save_surface

from . import mechanism
from .data import ict_face_dir

CALIBRATION_SAMPLES = 240
DEMO_TARGET_EDGE_MM = 4.2  # ~60k tets on the demo face (benchmarks/bench_skin_mesh.py)


def _region_vertices(vertices: np.ndarray, anchor: tuple[float, float, float], radius: float) -> np.ndarray:
    """Scan vertices within radius of the scan vertex nearest to the anchor."""
    tree = cKDTree(vertices)
    _, centre = tree.query(anchor)
    return np.array(sorted(tree.query_ball_point(vertices[centre], radius)), dtype=np.int64)


def build_demo_bundle(out_dir: str | Path, data_dir: str | Path | None = None) -> dict[str, Any]:
    """Write the demo bundle folder at out_dir from the ICT face data (default: the shared data setting).
    Returns a summary (files, skull depth range, links, calibration samples)."""
    source = ict_face_dir(data_dir)
    out = Path(out_dir)
    (out / "expressions").mkdir(parents=True, exist_ok=True)
    outer = load_surface(source / "neutral.obj")
    vertices = outer.vertices_mm
    depth = mechanism.skull_depth_mm(vertices)
    inner = offset_inward(outer, depth)
    shutil.copyfile(source / "neutral.obj", out / "neutral.obj")
    save_surface(out / "head.obj", inner, outer.faces)
    shutil.copyfile(source / "LICENSE.txt", out / "LICENSE.txt")

    links: list[dict[str, Any]] = []
    origins: dict[str, np.ndarray] = {}
    tree = cKDTree(vertices)
    loop = boundary_loops(outer.faces)[0]
    distance_to_rim, _ = cKDTree(vertices[loop]).query(vertices)
    band = distance_to_rim <= mechanism.RIM_BAND_MM
    for design in mechanism.MOVING_LINKS:
        region = _region_vertices(vertices, design.anchor_mm, design.radius_mm)
        include_rim = False
        if design.name == "jaw":
            under_chin = np.flatnonzero(band & (vertices[:, 1] <= mechanism.RIM_FREE_BELOW_Y_MM))
            region = np.union1d(region, under_chin)
            include_rim = True
        _, centre = tree.query(design.anchor_mm)
        origins[design.name] = inner[centre]
        links.append({"name": design.name, "kind": "moving", "origin_mm": inner[centre].round(4).tolist(),
                      "actuators": list(design.actuators),
                      "region": {"scan_vertices": region.tolist(), "include_rim": include_rim}})
    rim = np.flatnonzero(band & (vertices[:, 1] > mechanism.RIM_FREE_BELOW_Y_MM))
    links.append({"name": "rim", "kind": "static",
                  "region": {"scan_vertices": rim.tolist(), "include_rim": True}})
    for design in mechanism.STATIC_LINKS:
        region = _region_vertices(vertices, design.anchor_mm, design.radius_mm)
        links.append({"name": design.name, "kind": "static", "region": {"scan_vertices": region.tolist()}})

    actuations, poses = mechanism.calibration_samples(origins, CALIBRATION_SAMPLES)
    moving_names = [d.name for d in mechanism.MOVING_LINKS]
    write_calibration(out / "calibration.csv", mechanism.ACTUATORS, moving_names, actuations, poses)

    targets = []
    for stem, actuation in mechanism.HAND_SET.items():
        shutil.copyfile(source / f"{stem}.obj", out / "expressions" / f"{stem}.obj")
        targets.append({"name": stem.split("_", 2)[2], "mesh": f"expressions/{stem}.obj",
                        "actuation": actuation})

    project = {
        "format": 1,
        "units": "mm",
        "name": "demo: ICT-FaceKit face on a 13-actuator head",
        "licence": "LICENSE.txt (face data: ICT-FaceKit, MIT)",
        "skin": {"outer": "neutral.obj", "inner": "head.obj", "target_edge_mm": DEMO_TARGET_EDGE_MM},
        "material": {"youngs_modulus_pa": 78000.0, "poisson_ratio": 0.47, "density_kg_m3": 1070.0},
        "head": {"actuators": [{"name": a.name, "unit": a.unit, "min": a.min, "max": a.max, "rest": a.rest}
                               for a in mechanism.ACTUATORS],
                 "links": links, "calibration": "calibration.csv"},
        "targets": targets,
        "design": {"thickness_samples": 200, "min_thickness_mm": 3.0,
                   "frozen_regions": [link["name"] for link in links]},
    }
    (out / "project.json").write_text(json.dumps(project, indent=1))
    return {"bundle": str(out), "vertices": outer.n_vertices,
            "skull_depth_min_mm": float(depth.min()), "skull_depth_max_mm": float(depth.max()),
            "links": {link["name"]: len(link["region"]["scan_vertices"]) for link in links},
            "calibration_samples": int(len(actuations)), "targets": len(targets)}
