"""Tetrahedral meshes: the container, rest-shape validation, orientation and file reading.

A `TetMesh` is plain data — node positions in mm and four node indices per linear tetrahedron. The
FEM needs every rest tet to have positive volume (J = 1 at rest is the reference state), so
`validate_rest_mesh` refuses degenerate or inverted tets with an `InputError` that says how many
there are and where the first ones sit, which is what a user needs to find them in a mesh viewer.
"""

from __future__ import annotations

import contextlib
import io
from dataclasses import dataclass
from pathlib import Path

import meshio
import numpy as np

from worker.engine.errors import InputError

from .tolerances import DEGENERATE_VOLUME_FRACTION


@dataclass(frozen=True)
class TetMesh:
    """Linear tetrahedral mesh. points_mm: (n, 3) float64, mm; tets: (m, 4) int64 node indices."""

    points_mm: np.ndarray
    tets: np.ndarray

    def __post_init__(self) -> None:
        points = np.ascontiguousarray(self.points_mm, dtype=np.float64)
        tets = np.ascontiguousarray(self.tets, dtype=np.int64)
        if points.ndim != 2 or points.shape[1] != 3:
            raise InputError(f"mesh points must have shape (n, 3), got {points.shape}")
        if tets.ndim != 2 or tets.shape[1] != 4:
            raise InputError(f"mesh tetrahedra must have shape (m, 4), got {tets.shape}")
        if len(tets) == 0:
            raise InputError("mesh has no tetrahedra")
        if not np.all(np.isfinite(points)):
            raise InputError(f"mesh has {int(np.sum(~np.isfinite(points).all(axis=1)))} non-finite points")
        if tets.min() < 0 or tets.max() >= len(points):
            raise InputError(
                f"mesh tetrahedra reference node {int(tets.max())} but the mesh has {len(points)} points"
            )
        object.__setattr__(self, "points_mm", points)
        object.__setattr__(self, "tets", tets)

    @property
    def n_nodes(self) -> int:
        return len(self.points_mm)

    @property
    def n_tets(self) -> int:
        return len(self.tets)


def signed_volumes_mm3(points_mm: np.ndarray, tets: np.ndarray) -> np.ndarray:
    """(m,) signed volumes in mm³; positive when (x1−x0, x2−x0, x3−x0) is right-handed."""
    p = points_mm[tets]
    edges = p[:, 1:] - p[:, :1]
    return np.einsum("ij,ij->i", edges[:, 0], np.cross(edges[:, 1], edges[:, 2])) / 6.0


def mean_edge_length_mm(points_mm: np.ndarray, tets: np.ndarray) -> float:
    """Mean length of the six edges over all tets (each shared edge counted per tet), mm."""
    p = points_mm[tets]
    pairs = ((0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3))
    return float(np.mean([np.linalg.norm(p[:, a] - p[:, b], axis=1).mean() for a, b in pairs]))


def _where(points_mm: np.ndarray, tets: np.ndarray, bad: np.ndarray) -> str:
    index = np.flatnonzero(bad)
    shown = ", ".join(
        f"tet {i} at ({c[0]:.3g}, {c[1]:.3g}, {c[2]:.3g}) mm"
        for i, c in zip(index[:3], points_mm[tets[index[:3]]].mean(axis=1), strict=True)
    )
    return shown + (", ..." if len(index) > 3 else "")


def validate_rest_mesh(mesh: TetMesh) -> None:
    """Raise InputError if any rest tet is degenerate (near-zero volume) or inverted (negative)."""
    volumes = signed_volumes_mm3(mesh.points_mm, mesh.tets)
    edge = mean_edge_length_mm(mesh.points_mm, mesh.tets)
    threshold = DEGENERATE_VOLUME_FRACTION * edge**3 / (6.0 * np.sqrt(2.0))
    degenerate = np.abs(volumes) <= threshold
    inverted = (volumes < 0) & ~degenerate
    problems = []
    if degenerate.any():
        problems.append(
            f"{int(degenerate.sum())} degenerate (zero-volume) tetrahedra "
            f"({_where(mesh.points_mm, mesh.tets, degenerate)})"
        )
    if inverted.any():
        problems.append(
            f"{int(inverted.sum())} inverted (negative-volume) tetrahedra "
            f"({_where(mesh.points_mm, mesh.tets, inverted)})"
        )
    if problems:
        raise InputError(f"rest mesh of {mesh.n_tets} tetrahedra has " + " and ".join(problems))


def orient_positive(mesh: TetMesh) -> TetMesh:
    """The same mesh with every negatively oriented tet's last two nodes swapped (volume > 0)."""
    tets = mesh.tets.copy()
    negative = signed_volumes_mm3(mesh.points_mm, tets) < 0
    tets[negative, 2], tets[negative, 3] = mesh.tets[negative, 3], mesh.tets[negative, 2]
    return TetMesh(mesh.points_mm, tets)


def read_tet_mesh(path: str | Path, max_tets: int | None = None) -> TetMesh:
    """Read the tetrahedra of any mesh file meshio understands (VTU, MSH, MEDIT, ...). Points keep
    the file's order (constraints name nodes by index); other cell types are ignored. A mesh of more
    than `max_tets` tetrahedra (when given) is refused with InputError."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"mesh file not found: {path.name}")
    try:
        # meshio reports some failures by printing and calling sys.exit; keep the CLI to one line
        with contextlib.redirect_stderr(io.StringIO()), contextlib.redirect_stdout(io.StringIO()):
            data = meshio.read(path)
    except (Exception, SystemExit) as error:  # many types; all mean "not a mesh we can read"
        reason = str(error).splitlines()[0] if str(error).strip() else type(error).__name__
        raise InputError(f"cannot read mesh {path.name}: {reason}") from None
    blocks = [block.data for block in data.cells if block.type == "tetra"]
    if not blocks:
        raise InputError(f"mesh {path.name} has no tetrahedra (linear 'tetra' cells)")
    n_tets = sum(len(block) for block in blocks)
    if max_tets is not None and n_tets > max_tets:
        raise InputError(f"mesh {path.name} has {n_tets} tetrahedra; at most {max_tets} allowed")
    points = np.asarray(data.points, dtype=np.float64)
    if points.shape[1] == 2:
        raise InputError(f"mesh {path.name} is two-dimensional")
    return TetMesh(points[:, :3], np.concatenate(blocks).astype(np.int64))
