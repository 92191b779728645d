"""Multi-pose simulation problems for the service tests and benchmark: a tetrahedral bar clamped at
one end whose other end is pulled or bent by a different amount in each pose (one PROBLEM.json per pose,
all sharing one mesh), zipped as the `problem` file kind expects."""

from __future__ import annotations

import io
import json
import tempfile
import zipfile
from pathlib import Path

import meshio
import numpy as np

from worker.engine.fem.structured import box_tet_mesh


def bar_poses_zip(
    poses: int, divisions: tuple[int, int, int] = (8, 2, 2), load_steps: int = 4, stretch_mm: float = 6.0
) -> bytes:
    """Zip of `bar.vtu` and `pose_<i>.json` (i = 0..poses-1): pose i stretches the bar by
    stretch_mm·(i+1)/poses along x and lifts its free end by i mm."""
    length = 40.0
    mesh = box_tet_mesh((length, 10.0, 10.0), divisions)
    points = np.asarray(mesh.points_mm)
    clamped = np.flatnonzero(np.isclose(points[:, 0], 0.0)).tolist()
    pulled = np.flatnonzero(np.isclose(points[:, 0], length)).tolist()
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "bar.vtu"
        meshio.write(str(path), meshio.Mesh(points, [("tetra", np.asarray(mesh.tets))]))
        mesh_bytes = path.read_bytes()
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w") as archive:
        archive.writestr("bar.vtu", mesh_bytes)
        for i in range(poses):
            problem = {
                "mesh": "bar.vtu",
                "material": {"youngs_modulus_pa": 78000, "poisson_ratio": 0.45},
                "constraints": [
                    {"nodes": clamped, "displacement_mm": [0.0, 0.0, 0.0]},
                    {"nodes": pulled, "displacement_mm": [stretch_mm * (i + 1) / poses, float(i), 0.0]},
                ],
                "load_steps": load_steps,
            }
            archive.writestr(f"pose_{i}.json", json.dumps(problem))
    return buffer.getvalue()


# A pose no test waits for: measured 77 of its load steps in 20 s on the 2-core machine, so about
# 40 minutes in all. The tests that kill, time out or cancel it rely on its never finishing first.
ENDLESS_POSE = {"divisions": (40, 10, 10), "load_steps": 10_000}
