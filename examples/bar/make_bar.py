"""Generates the bundled example: a 60 × 10 × 10 mm silicone bar (bar.vtu) and problem.json.

The bar is clamped at x = 0 and its far end is turned 30° about the z axis through the end face's
centre (a rigid 4×4 transform), under gravity; `make demo` simulates it. Run from the repository
root: `.venv/bin/python examples/bar/make_bar.py`.
"""

from __future__ import annotations

import json
from pathlib import Path

import meshio
import numpy as np

from worker.engine.fem.structured import box_tet_mesh

LENGTH_MM, SIDE_MM = 60.0, 10.0
HERE = Path(__file__).resolve().parent


def main() -> None:
    mesh = box_tet_mesh((LENGTH_MM, SIDE_MM, SIDE_MM), (24, 4, 4))
    x = mesh.points_mm[:, 0]
    clamped = np.flatnonzero(np.isclose(x, 0.0)).tolist()
    turned = np.flatnonzero(np.isclose(x, LENGTH_MM))
    angle = np.deg2rad(30.0)
    rotation = np.array([[np.cos(angle), -np.sin(angle), 0], [np.sin(angle), np.cos(angle), 0], [0, 0, 1]])
    centre = mesh.points_mm[turned].mean(axis=0)
    transform = np.eye(4)
    transform[:3, :3] = rotation
    transform[:3, 3] = centre - rotation @ centre
    meshio.write(HERE / "bar.vtu", meshio.Mesh(mesh.points_mm, [("tetra", mesh.tets)]))
    problem = {
        "mesh": "bar.vtu",
        "material": {"youngs_modulus_pa": 78000, "poisson_ratio": 0.47},
        "density_kg_m3": 1070,
        "gravity_m_s2": [0, -9.81, 0],
        "constraints": [
            {"nodes": clamped, "displacement_mm": [0.0, 0.0, 0.0]},
            {"nodes": turned.tolist(), "transform": np.round(transform, 12).tolist()},
        ],
        "load_steps": 5,
    }
    (HERE / "problem.json").write_text(json.dumps(problem) + "\n")


if __name__ == "__main__":
    main()
