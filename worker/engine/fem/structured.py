"""Structured tetrahedral meshes of boxes and curved shells, for tests, specimens and benchmarks.

Each hexahedral cell of a regular grid is split into six tetrahedra around its main diagonal
(Kuhn/Freudenthal subdivision); neighbouring cells then share conforming faces, and every tet has
positive volume. The curved shell maps a box (arc length × width × thickness) onto a cylindrical
shell, the stand-in used for skin-like geometry.
"""

from __future__ import annotations

import numpy as np

from worker.engine.errors import InputError

from .mesh import TetMesh, orient_positive

# the six tets of the unit cube's Kuhn subdivision, by cube-corner index (bit0 = x, bit1 = y, bit2 = z)
_KUHN = np.array(
    [[0, 1, 3, 7], [0, 1, 5, 7], [0, 2, 3, 7], [0, 2, 6, 7], [0, 4, 5, 7], [0, 4, 6, 7]], dtype=np.int64
)


def _grid_tets(nx: int, ny: int, nz: int) -> np.ndarray:
    i, j, k = np.meshgrid(np.arange(nx), np.arange(ny), np.arange(nz), indexing="ij")
    base = (i * (ny + 1) + j) * (nz + 1) + k
    corner_offset = np.array(
        [((c & 1) * (ny + 1) + ((c >> 1) & 1)) * (nz + 1) + ((c >> 2) & 1) for c in range(8)], dtype=np.int64
    )
    corners = base.reshape(-1, 1) + corner_offset[None, :]  # (cells, 8)
    return corners[:, _KUHN].reshape(-1, 4)


def box_tet_mesh(
    size_mm: tuple[float, float, float] = (1.0, 1.0, 1.0),
    divisions: tuple[int, int, int] = (1, 1, 1),
    origin_mm: tuple[float, float, float] = (0.0, 0.0, 0.0),
) -> TetMesh:
    """Box [origin, origin+size] split into nx·ny·nz cells of 6 tets. Node (i, j, k) has index
    (i·(ny+1) + j)·(nz+1) + k, at origin + (i·lx/nx, j·ly/ny, k·lz/nz)."""
    nx, ny, nz = (int(d) for d in divisions)
    if min(nx, ny, nz) < 1 or min(size_mm) <= 0:
        raise InputError(f"box needs positive size and divisions, got {size_mm}, {divisions}")
    axes = [np.linspace(o, o + s, d + 1) for o, s, d in zip(origin_mm, size_mm, (nx, ny, nz), strict=True)]
    X, Y, Z = np.meshgrid(*axes, indexing="ij")
    points = np.column_stack([X.ravel(), Y.ravel(), Z.ravel()])
    return orient_positive(TetMesh(points, _grid_tets(nx, ny, nz)))


def curved_shell_tet_mesh(
    radius_mm: float = 80.0,
    angle_deg: float = 90.0,
    width_mm: float = 80.0,
    thickness_mm: float = 5.0,
    divisions: tuple[int, int, int] = (20, 16, 2),
) -> TetMesh:
    """Cylindrical shell: inner radius `radius_mm`, opening `angle_deg` around the z axis, height
    `width_mm` along z, wall `thickness_mm`. divisions = (around, along z, through thickness).
    Grid axes: i around the arc, j along z, k through the thickness (same node numbering as box)."""
    if radius_mm <= 0 or thickness_mm <= 0 or width_mm <= 0 or not 0 < angle_deg <= 360:
        raise InputError("curved shell needs positive radius, width, thickness and 0 < angle <= 360")
    box = box_tet_mesh((1.0, 1.0, 1.0), divisions)
    u, v, w = box.points_mm.T
    theta = np.deg2rad(angle_deg) * (u - 0.5)
    r = radius_mm + thickness_mm * w
    points = np.column_stack([r * np.sin(theta), r * np.cos(theta), width_mm * v])
    return orient_positive(TetMesh(points, box.tets))
