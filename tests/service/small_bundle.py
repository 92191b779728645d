"""A small bundle for the service tests, built from engine code in seconds: a spherical-cap "face"
(50 mm radius, 50° cap) over a head 8 mm beneath it, one moving link (the lower rim, lifted along +z by
one actuator) and one static link (the crown), calibration samples from that exact mechanism, and one
dense target made by simulating the skin at a known actuation. Its skin is a ready tet mesh
(`skin.mesh`) of prisms between the cap and the head, split into tets by vertex order, so jobs on it
skip meshing (seconds of fTetWild saved per job) and their outputs repeat.
"""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path

import numpy as np
import trimesh

from worker.engine.geometry import SkinMesh

RADIUS_MM, THICKNESS_MM, CAP_DEG = 50.0, 8.0, 50.0
EDGE_MM = 7.0  # fTetWild's target edge, for the mesh job; about the cap's own edge length
LAYERS = 2  # prism layers through the thickness of the ready mesh
LIFT_RANGE_MM = (0.0, 4.0)
TARGET_LIFT_MM = 3.0  # the actuation that made the target; its hand-set actuation is below it
HAND_SET_LIFT_MM = 1.0
TARGET = "lift"


def _cap() -> tuple[np.ndarray, np.ndarray]:
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=RADIUS_MM)
    vertices, faces = np.asarray(sphere.vertices), np.asarray(sphere.faces)
    keep = vertices[faces].mean(axis=1)[:, 2] > RADIUS_MM * np.cos(np.radians(CAP_DEG))
    used = np.unique(faces[keep])
    remap = np.full(len(vertices), -1)
    remap[used] = np.arange(len(used))
    return vertices[used], remap[faces[keep]]


def _project(vertices: np.ndarray, target: dict | None) -> dict:
    z = vertices[:, 2]
    polar_deg = np.degrees(np.arccos(np.clip(z / RADIUS_MM, -1, 1)))
    lower = np.flatnonzero((polar_deg > 0.6 * CAP_DEG) & (vertices[:, 1] < -10.0))
    crown = np.flatnonzero(polar_deg < 0.3 * CAP_DEG)
    return {
        "format": 1,
        "units": "mm",
        "skin": {"outer": "outer.obj", "inner": "inner.obj", "target_edge_mm": EDGE_MM},
        "material": {"youngs_modulus_pa": 78000, "poisson_ratio": 0.45},
        "head": {
            "actuators": [
                {"name": "lift", "unit": "mm", "min": LIFT_RANGE_MM[0], "max": LIFT_RANGE_MM[1], "rest": 0}
            ],
            "links": [
                {
                    "name": "chin",
                    "kind": "moving",
                    "origin_mm": [0.0, -30.0, 30.0],
                    "actuators": ["lift"],
                    "region": {"scan_vertices": lower.tolist()},
                },
                {"name": "crown", "kind": "static", "region": {"scan_vertices": crown.tolist()}},
            ],
            "calibration": "calibration.csv",
        },
        "targets": [] if target is None else [target],
        "design": {"thickness_samples": 6, "min_thickness_mm": 2.0, "frozen_regions": ["chin", "crown"]},
    }


def _calibration() -> str:
    """The chin translates by (0, 0, lift) exactly: the quadratic map reproduces it."""
    text = io.StringIO()
    writer = csv.writer(text)
    writer.writerow(["lift", *(f"chin_{c}" for c in ("tx", "ty", "tz", "rx", "ry", "rz"))])
    for lift in np.linspace(*LIFT_RANGE_MM, 9):
        writer.writerow([f"{lift:.6f}", 0, 0, f"{lift:.6f}", 0, 0, 0])
    return text.getvalue()


def _write_obj(path: Path, vertices: np.ndarray, faces: np.ndarray) -> None:
    lines = [f"v {x:.9g} {y:.9g} {z:.9g}" for x, y, z in vertices]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in faces]
    path.write_text("\n".join(lines) + "\n")


def prism_skin(outer: np.ndarray, faces: np.ndarray, inner: np.ndarray, layers: int = LAYERS) -> SkinMesh:
    """The skin mesh of `layers` prism layers from the outer surface to the inner one (same
    topology). Each prism is split into three tets with its corners in increasing node id, so that
    neighbouring prisms split their shared quad the same way (a conforming mesh)."""
    from worker.engine.geometry import tet_volumes_mm3

    n = len(outer)
    points = np.concatenate([outer + (inner - outer) * k / layers for k in range(layers + 1)])
    tets = []
    for a, b, c in np.sort(faces, axis=1):
        for k in range(layers):
            top, bottom = k * n, (k + 1) * n
            tets += [
                [a + top, b + top, c + top, a + bottom],
                [b + top, c + top, a + bottom, b + bottom],
                [c + top, a + bottom, b + bottom, c + bottom],
            ]
    tets = np.array(tets, dtype=np.int64)
    flipped = tet_volumes_mm3(points, tets) < 0
    tets[flipped] = tets[flipped][:, [1, 0, 2, 3]]
    edges = np.sort(faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    unique, counts = np.unique(edges, axis=0, return_counts=True)
    border = np.isin(np.arange(n), unique[counts == 1])
    layer = np.repeat(np.arange(layers + 1), n)
    return SkinMesh(points, tets, layer == 0, layer == layers, np.tile(border, layers + 1))


def build_small_bundle(folder: Path) -> Path:
    """Write the bundle into `folder` (its skin mesh and its target simulated on the way); returns it."""
    from worker.engine.geometry import write_skin_vtu
    from worker.engine.head import simulate_pose

    folder.mkdir(parents=True, exist_ok=True)
    outer, faces = _cap()
    inner = outer * (RADIUS_MM - THICKNESS_MM) / RADIUS_MM
    _write_obj(folder / "outer.obj", outer, faces)
    _write_obj(folder / "inner.obj", inner, faces)
    (folder / "calibration.csv").write_text(_calibration())
    write_skin_vtu(folder / "skin.vtu", prism_skin(outer, faces, inner))
    work = folder.parent / f"{folder.name}-work"
    project = _project(outer, None)
    project["skin"]["mesh"] = "skin.vtu"
    (folder / "project.json").write_text(json.dumps(project, indent=1))
    simulate_pose(folder, work / "target", actuation=[TARGET_LIFT_MM])
    (folder / "targets").mkdir(exist_ok=True)
    (folder / "targets" / f"{TARGET}.ply").write_bytes((work / "target" / "deformed_outer.ply").read_bytes())
    project["targets"] = [{"name": TARGET, "mesh": f"targets/{TARGET}.ply", "actuation": [HAND_SET_LIFT_MM]}]
    (folder / "project.json").write_text(json.dumps(project, indent=1))
    return folder


def outer_vertices(folder: Path) -> np.ndarray:
    """The bundle's neutral scan vertices (n, 3) mm, in file order."""
    from worker.engine.geometry import load_surface

    return load_surface(folder / "outer.obj").vertices_mm
