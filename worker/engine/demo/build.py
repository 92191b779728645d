"""`facecloning demo build --out DIR`: the demo project bundle, built from the ICT-FaceKit face data.

Writes a complete format-1 bundle: the neutral face, the synthetic skull (head.obj, the face offset
4–20 mm inward along smoothed normals, see `mechanism.skull_depth_mm`; one point per face vertex, and
the shell builder leaves its triangles out near the eye and mouth openings and under a nose core where
they would cross the face, see `geometry.shell`), the 18-actuator head of `mechanism` (22 moving anchor
pads, a static nose pad and the still rim) and 240 calibration samples generated from the mechanism with
0.1 mm tracking noise, the 15 expressions as targets with the head's actuation for each (the pads' rigid
fits to the expression, `DemoHead.expression_actuation`: set without the FEM, as a designer would by
hand), the design set (`design.poses`: the expressions such a head can make), the material (the
paper's cured GI-245: E = 78 kPa, ν = 0.47), and the ICT-FaceKit MIT licence text, which must travel
with anything derived from the face.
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
from worker.engine.head.pads import FaceMotion, geodesic_distances
from worker.engine.head.tolerances import MIN_PAD_VERTICES
from worker.engine.paths import recorded_path

from . import mechanism
from .data import RECIPES, ict_face_dir

CALIBRATION_SAMPLES = 240
DEMO_TARGET_EDGE_MM = 4.2  # ~60k tets on the demo face (benchmarks/bench_skin_mesh.py)
# The skin refined to this edge at the pads (bundle/meshing.py): on the test mesh (7.5 mm) it takes
# 10.4k tets to ~19k; the ~60k mesh is already nearly that fine there (+0.5 %).
DEMO_LINK_EDGE_MM = 3.5


def face_motion(source: Path, outer: Any) -> FaceMotion:
    """The face's motion: the 15 expressions (HAND-SET order of data.RECIPES) minus the neutral."""
    displacements = np.array(
        [load_surface(source / f"{stem}.obj").vertices_mm - outer.vertices_mm for stem in RECIPES]
    )
    return FaceMotion(outer.vertices_mm, outer.faces, displacements, [expression_name(s) for s in RECIPES])


def expression_name(stem: str) -> str:
    """`expr_01_smile` -> `smile`."""
    return stem.split("_", 2)[2]


def pad_vertices(motion: FaceMotion) -> dict[str, np.ndarray]:
    """Scan vertices (p,) of each anchor pad: within PAD_RADIUS_MM along the skin of the vertex nearest
    its anchor (at least MIN_PAD_VERTICES where the scan is coarse), less those within PAD_GAP_MM of
    an earlier pad's."""
    designs = mechanism.PADS + mechanism.STATIC_PADS
    seeds = np.array(
        [
            int(np.argmin(np.linalg.norm(motion.neutral_mm - np.asarray(design.anchor_mm), axis=1)))
            for design in designs
        ]
    )
    distances = geodesic_distances(motion, seeds, mechanism.PAD_RADIUS_MM)
    pads: dict[str, np.ndarray] = {}
    for design, row in zip(designs, distances, strict=True):
        vertices = np.flatnonzero(row <= mechanism.PAD_RADIUS_MM)
        if vertices.size < MIN_PAD_VERTICES:
            vertices = np.argsort(row)[:MIN_PAD_VERTICES]
        # Free skin between neighbouring pads: two pads that move apart or together across less than
        # a scan edge crush (or tear) the skin between them, once the mesh is fine enough to hold
        # each pad's whole area (bundle/meshing.py refines the skin at the links).
        if pads:
            taken = np.concatenate(list(pads.values()))
            gap, _ = cKDTree(motion.neutral_mm[taken]).query(motion.neutral_mm[vertices])
            if np.count_nonzero(gap >= mechanism.PAD_GAP_MM) >= MIN_PAD_VERTICES:
                vertices = vertices[gap >= mechanism.PAD_GAP_MM]
        pads[design.name] = vertices
    return pads


def still_rim(motion: FaceMotion) -> np.ndarray:
    """The rim band's vertices that no expression moves by RIM_STILL_MM (the rest of the band is free)."""
    vertices = motion.neutral_mm
    loop = boundary_loops(motion.faces)[0]
    distance_to_rim, _ = cKDTree(vertices[loop]).query(vertices)
    still = np.max(np.linalg.norm(motion.displacements_mm, axis=2), axis=0) < mechanism.RIM_STILL_MM
    return np.flatnonzero((distance_to_rim <= mechanism.RIM_BAND_MM) & still)


def build_demo_head(source: Path, outer: Any) -> tuple[mechanism.DemoHead, dict[str, np.ndarray]]:
    """The demo head fitted to the face in `source` and the scan vertices of every link (moving first,
    then the static rim)."""
    motion = face_motion(source, outer)
    regions = pad_vertices(motion)
    head = mechanism.DemoHead(motion, regions)
    regions["rim"] = still_rim(motion)
    return head, regions


def build_demo_bundle(out_dir: str | Path, data_dir: str | Path | None = None) -> dict[str, Any]:
    """Write the demo bundle folder at out_dir from the ICT face data (default: the shared data setting).
    Returns a summary (files, skull depth range, links, calibration samples)."""
    source = ict_face_dir(data_dir)
    out = Path(out_dir)
    (out / "expressions").mkdir(parents=True, exist_ok=True)
    outer = load_surface(source / "neutral.obj")
    depth = mechanism.skull_depth_mm(outer.vertices_mm)
    inner = offset_inward(outer, depth)
    shutil.copyfile(source / "neutral.obj", out / "neutral.obj")
    save_surface(out / "head.obj", inner, outer.faces)
    shutil.copyfile(source / "LICENSE.txt", out / "LICENSE.txt")

    head, regions = build_demo_head(source, outer)
    moving = [design.name for design in mechanism.PADS]
    links: list[dict[str, Any]] = []
    for name in moving:
        actuators = list(head.twists.get(name, {}))
        if name in head.jaw_links:
            actuators.append(mechanism.JAW_ACTUATOR)
        links.append(
            {
                "name": name,
                "kind": "moving",
                "origin_mm": head.origins[name].round(4).tolist(),
                "actuators": actuators,
                "region": {"scan_vertices": regions[name].tolist()},
            }
        )
    for design in mechanism.STATIC_PADS:
        links.append(
            {
                "name": design.name,
                "kind": "static",
                "region": {"scan_vertices": regions[design.name].tolist()},
            }
        )
    links.append(
        {
            "name": "rim",
            "kind": "static",
            "region": {"scan_vertices": regions["rim"].tolist(), "include_rim": True},
        }
    )

    actuations, poses = head.calibration_samples(moving, CALIBRATION_SAMPLES)
    write_calibration(out / "calibration.csv", mechanism.ACTUATORS, moving, actuations, poses)

    proposed = head.expression_actuation()
    targets = []
    for stem, actuation in zip(RECIPES, proposed, strict=True):
        shutil.copyfile(source / f"{stem}.obj", out / "expressions" / f"{stem}.obj")
        targets.append(
            {
                "name": expression_name(stem),
                "mesh": f"expressions/{stem}.obj",
                "actuation": [round(float(v), 3) for v in actuation],
            }
        )

    project = {
        "format": 1,
        "units": "mm",
        "name": f"demo: ICT-FaceKit face on a {len(mechanism.ACTUATORS)}-actuator head",
        "licence": "LICENSE.txt (face data: ICT-FaceKit, MIT)",
        "skin": {
            "outer": "neutral.obj",
            "inner": "head.obj",
            "target_edge_mm": DEMO_TARGET_EDGE_MM,
            "link_edge_mm": DEMO_LINK_EDGE_MM,
        },
        "material": {"youngs_modulus_pa": 78000.0, "poisson_ratio": 0.47, "density_kg_m3": 1070.0},
        "head": {
            "actuators": [
                {"name": a.name, "unit": a.unit, "min": a.min, "max": a.max, "rest": a.rest}
                for a in mechanism.ACTUATORS
            ],
            "links": links,
            "calibration": "calibration.csv",
        },
        "targets": targets,
        "design": {
            "thickness_samples": 200,
            "min_thickness_mm": 3.0,
            "frozen_regions": [link["name"] for link in links],
            "poses": [t["name"] for t in targets if t["name"] not in mechanism.LEFT_OUT_OF_DESIGN_SET],
        },
    }
    (out / "project.json").write_text(json.dumps(project, indent=1))
    return {
        "bundle": recorded_path(out),  # its name: the caller knows where it put it
        "vertices": outer.n_vertices,
        "skull_depth_min_mm": float(depth.min()),
        "skull_depth_max_mm": float(depth.max()),
        "links": {link["name"]: len(link["region"]["scan_vertices"]) for link in links},
        "calibration_samples": int(len(actuations)),
        "targets": len(targets),
    }
