"""A small project bundle for the browser's end-to-end test of the simulated pose preview.

The demo face needs fTetWild (minutes of CPU) before `simulate-pose` can run; this bundle ships its skin as
a ready tet mesh (`"skin": {"mesh": "skin.vtu"}`), so a pose solves in seconds. The skin is a doubly
curved cap, like a mask facing +z (the viewer looks along -z): a structured grid of hexahedra (6 tets
each) mapped onto a patch of a sphere, 120 x 110 mm, 6 mm thick. Its outer grid layer is the neutral
surface, vertex for vertex, and its inner layer the head (`inner.ply`, same vertex order). Three actuators
drive two moving links (chin: a hinge behind the face; brow: a slide), a static link holds the middle of
the face. The calibration samples come from that mechanism exactly; the target `open` is the engine's own
equilibrium at one actuation, and its hand-set actuation is deliberately a little off, so the error map of
`simulate-pose --target open` varies over the face.

Run: `.venv/bin/python frontend/e2e/pose_bundle.py OUT_DIR [REGISTER_MAP]` (writes the bundle folder and,
when named, the register map of this head's controller, for a simulated head and gateway of its own;
prints its summary).
"""

from __future__ import annotations

import csv
import json
import sys
from pathlib import Path

import numpy as np

from hardware_gateway.register_map import DEFAULT_REGISTER_MAP_PATH, load_register_map
from worker.engine.fem.mesh import TetMesh, orient_positive
from worker.engine.fem.structured import box_tet_mesh
from worker.engine.geometry import SkinMesh, save_surface, write_skin_vtu
from worker.engine.head.mapping import POSE_COORDS
from worker.engine.head.simulate import simulate_pose

CELLS = (16, 14, 2)  # around (x), up (y), through the thickness
RADIUS_MM = 90.0  # of the outer surface
THICKNESS_MM = 6.0
HALF_ANGLES_RAD = (np.radians(34.0), np.radians(31.0))
ACTUATORS = [
    {"name": "jaw_open", "unit": "deg", "min": 0, "max": 20, "rest": 0},
    {"name": "brow_raise", "unit": "mm", "min": -2, "max": 6, "rest": 0},
    {"name": "chin_forward", "unit": "mm", "min": -3, "max": 3, "rest": 0},
]
HINGE_MM = [0.0, -15.0, -60.0]  # the chin turns about an axis along x behind the face
BROW_ORIGIN_MM = [0.0, 45.0, 0.0]
TARGET_ACTUATION = [14.0, 4.0, 1.0]
HAND_SET_ACTUATION = [10.0, 3.0, 0.0]  # a designer's first guess for the target
SAMPLES = 40
# The controller's slew limits (units/s): the demo head's, for degrees and millimetres.
MAX_RATE_PER_S = {"deg": 120.0, "mm": 60.0}


def node(i: int, j: int, k: int) -> int:
    """Index of grid node (i, j, k) in `box_tet_mesh` numbering."""
    _, ny, nz = CELLS
    return (i * (ny + 1) + j) * (nz + 1) + k


def skin() -> tuple[SkinMesh, np.ndarray]:
    """The tagged tet mesh and the outer surface's triangles (over scan vertex s = i (ny+1) + j)."""
    nx, ny, nz = CELLS
    box = box_tet_mesh((1.0, 1.0, 1.0), CELLS)
    u, v, w = box.points_mm.T
    # Gnomonic map of the unit square onto a sphere patch: directions through a plane at z = 1.
    direction = np.column_stack([np.tan(HALF_ANGLES_RAD[0] * (2 * u - 1)),
                                 np.tan(HALF_ANGLES_RAD[1] * (2 * v - 1)), np.ones_like(u)])
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    radius = RADIUS_MM - THICKNESS_MM * (1.0 - w)
    points = direction * radius[:, None] - np.array([0.0, 0.0, RADIUS_MM])  # apex of the face at z = 0
    ijk = np.rint(np.column_stack([u * nx, v * ny, w * nz])).astype(int)
    tets = orient_positive(TetMesh(points, box.tets)).tets
    outer = ijk[:, 2] == nz
    inner = ijk[:, 2] == 0
    rim = (ijk[:, 0] == 0) | (ijk[:, 0] == nx) | (ijk[:, 1] == 0) | (ijk[:, 1] == ny)
    faces = []
    for i in range(nx):
        for j in range(ny):
            a, b, c, d = (i * (ny + 1) + j, (i + 1) * (ny + 1) + j, (i + 1) * (ny + 1) + j + 1,
                          i * (ny + 1) + j + 1)
            faces += [[a, b, c], [a, c, d]]  # counter-clockwise seen from +z: normals out of the skin
    return SkinMesh(points, tets, outer, inner, rim), np.array(faces)


def link_poses(actuation: np.ndarray) -> dict[str, list[float]]:
    """The mechanism: pose (tx, ty, tz mm, rx, ry, rz rad) of each moving link about its origin."""
    jaw_deg, brow_mm, forward_mm = actuation
    return {"chin": [0.0, 0.0, forward_mm, np.radians(jaw_deg), 0.0, 0.0],
            "brow": [0.0, brow_mm, 0.15 * brow_mm, 0.0, 0.0, 0.0]}


def write_bundle(out: Path) -> dict:
    """Write the bundle folder `out`; returns its project.json."""
    nx, ny, nz = CELLS
    out.mkdir(parents=True, exist_ok=True)
    mesh, faces = skin()
    scan = np.array([node(i, j, nz) for i in range(nx + 1) for j in range(ny + 1)])
    head = np.array([node(i, j, 0) for i in range(nx + 1) for j in range(ny + 1)])
    write_skin_vtu(out / "skin.vtu", mesh)
    save_surface(out / "neutral.ply", mesh.points_mm[scan], faces)
    save_surface(out / "inner.ply", mesh.points_mm[head], faces)

    def scan_vertices(columns: range, rows: range) -> list[int]:
        return [i * (ny + 1) + j for i in columns for j in rows]

    rng = np.random.default_rng(7)
    low = np.array([a["min"] for a in ACTUATORS], dtype=float)
    high = np.array([a["max"] for a in ACTUATORS], dtype=float)
    actuations = np.vstack([np.zeros(3), low + (high - low) * rng.random((SAMPLES - 1, 3))])
    with (out / "calibration.csv").open("w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow([a["name"] for a in ACTUATORS]
                        + [f"{link}_{c}" for link in ("chin", "brow") for c in POSE_COORDS])
        for row in actuations:
            poses = link_poses(row)
            writer.writerow([f"{x:.6f}" for x in [*row, *poses["chin"], *poses["brow"]]])

    project = {
        "format": 1, "units": "mm",
        "skin": {"outer": "neutral.ply", "inner": "inner.ply", "mesh": "skin.vtu"},
        "material": {"youngs_modulus_pa": 78000, "poisson_ratio": 0.45, "density_kg_m3": 1070},
        "head": {
            "actuators": ACTUATORS,
            "links": [
                {"name": "chin", "kind": "moving", "origin_mm": HINGE_MM,
                 "actuators": ["jaw_open", "chin_forward"],
                 "region": {"scan_vertices": scan_vertices(range(3, nx - 2), range(0, 3))}},
                {"name": "brow", "kind": "moving", "origin_mm": BROW_ORIGIN_MM, "actuators": ["brow_raise"],
                 "region": {"scan_vertices": scan_vertices(range(3, nx - 2), range(ny - 2, ny + 1))}},
                {"name": "skull", "kind": "static",
                 "region": {"scan_vertices": scan_vertices(range(nx // 2 - 2, nx // 2 + 3), range(6, 9))}},
            ],
            "calibration": "calibration.csv",
        },
        "targets": [],
    }
    (out / "project.json").write_text(json.dumps(project, indent=2))
    # The target is the skin's own equilibrium at TARGET_ACTUATION (what a tracked expression would be).
    simulate_pose(out, out / "_target", actuation=TARGET_ACTUATION, load_steps=4)
    (out / "expressions").mkdir(exist_ok=True)
    (out / "_target" / "deformed_outer.ply").replace(out / "expressions" / "open.ply")
    for leftover in (out / "_target").iterdir():
        leftover.unlink()
    (out / "_target").rmdir()
    project["targets"] = [{"name": "open", "mesh": "expressions/open.ply", "actuation": HAND_SET_ACTUATION}]
    (out / "project.json").write_text(json.dumps(project, indent=2))
    return project


def write_register_map(path: Path) -> None:
    """The register map of this head's controller: the demo head's coils, heartbeat and status registers
    (everything before its first actuator), then one float32 command and actual register pair per
    actuator of ACTUATORS. Read back with the gateway's own parser, so a map it refuses fails here."""
    common = DEFAULT_REGISTER_MAP_PATH.read_text(encoding="utf-8").split("[[actuators]]")[0]
    entries = []
    for i, a in enumerate(ACTUATORS):
        entries.append("\n".join([
            "[[actuators]]", f'name = "{a["name"]}"', f'unit = "{a["unit"]}"', f"min = {float(a['min'])}",
            f"max = {float(a['max'])}", f"rest = {float(a['rest'])}",
            f"max_rate_per_s = {MAX_RATE_PER_S[a['unit']]}", f"address = {2 * i}",
            f"actual_address = {2 * i}",
        ]))
    text = f"# The small head of frontend/e2e/pose_bundle.py.\n{common}" + "\n\n".join(entries) + "\n"
    path.write_text(text, encoding="utf-8")
    load_register_map(path)


if __name__ == "__main__":
    if len(sys.argv) not in (2, 3):
        print("usage: pose_bundle.py OUT_DIR [REGISTER_MAP]", file=sys.stderr)
        sys.exit(2)
    written = write_bundle(Path(sys.argv[1]))
    if len(sys.argv) == 3:
        write_register_map(Path(sys.argv[2]))
    print(json.dumps({"actuators": [a["name"] for a in written["head"]["actuators"]],
                      "targets": [t["name"] for t in written["targets"]]}))
