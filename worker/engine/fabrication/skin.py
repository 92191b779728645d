"""The skin as a closed surface: from a tetrahedral skin mesh to a watertight, labelled STL.

The boundary of a tet mesh is every triangle used by exactly one tet, oriented away from the tet's
fourth vertex (outward). Each triangle is labelled outer (all three nodes tagged outer: the face),
inner (all three tagged inner: the side against the head) or rim (the closing surfaces along the
border and the eye and mouth openings). A skin that is not a closed, consistently oriented 2-manifold
with positive volume cannot be cast and is refused with an `InputError` saying what is wrong.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from worker.engine.errors import InputError

OUTER, INNER, RIM = 0, 1, 2
LABEL_NAMES = {OUTER: "outer", INNER: "inner", RIM: "rim"}


@dataclass(frozen=True)
class SkinSurface:
    """Closed skin surface: vertices (n, 3) mm, faces (m, 3) outward, labels (m,) OUTER/INNER/RIM."""

    vertices_mm: np.ndarray
    faces: np.ndarray
    labels: np.ndarray

    def volume_mm3(self) -> float:
        """Enclosed volume by the divergence theorem (positive for outward orientation)."""
        tri = self.vertices_mm[self.faces]
        return float(np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum() / 6.0)

    def face_normals(self) -> tuple[np.ndarray, np.ndarray]:
        """Unit outward normals (m, 3) and areas (m,) mm^2."""
        tri = self.vertices_mm[self.faces]
        cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        length = np.linalg.norm(cross, axis=1)
        return cross / np.maximum(length, 1e-300)[:, None], 0.5 * length


def tet_volumes_mm3(points_mm: np.ndarray, tets: np.ndarray) -> np.ndarray:
    """Signed volume of each tet, (m,) mm^3."""
    p = np.asarray(points_mm, dtype=float)[np.asarray(tets)]
    return np.einsum("ij,ij->i", p[:, 1] - p[:, 0], np.cross(p[:, 2] - p[:, 0], p[:, 3] - p[:, 0])) / 6.0


def skin_surface_from_tets(
    points_mm: np.ndarray,
    tets: np.ndarray,
    node_tags: dict[str, np.ndarray] | None = None,
) -> SkinSurface:
    """Boundary surface of a tet mesh, outward, labelled by node tags ("outer", "inner" node ids)."""
    points = np.asarray(points_mm, dtype=float)
    tets = np.asarray(tets, dtype=np.int64)
    if tets.ndim != 2 or tets.shape[1] != 4 or len(tets) == 0:
        raise InputError("skin mesh: expected (m, 4) tetrahedra")
    # Each tet's four faces, each listed with the vertex opposite to it.
    local = np.array([[1, 2, 3, 0], [0, 3, 2, 1], [0, 1, 3, 2], [0, 2, 1, 3]])
    faces = tets[:, local[:, :3]].reshape(-1, 3)
    opposite = tets[:, local[:, 3]].reshape(-1)
    key = np.sort(faces, axis=1)
    _, inverse, counts = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    if counts.max() > 2:
        raise InputError(f"skin mesh: {int((counts > 2).sum())} triangles are shared by more than two tets")
    boundary = counts[inverse.ravel()] == 1
    faces, opposite = faces[boundary], opposite[boundary]
    # Orient away from the opposite vertex (outward), whatever the tets' own orientation.
    tri = points[faces]
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    inward = np.einsum("ij,ij->i", normal, points[opposite] - tri[:, 0]) > 0
    faces[inward] = faces[inward][:, [0, 2, 1]]
    used, compact = np.unique(faces, return_inverse=True)
    compact = compact.reshape(-1, 3)
    labels = np.full(len(faces), RIM, dtype=np.int8)
    if node_tags:
        for name, label in (("outer", OUTER), ("inner", INNER)):
            if name in node_tags:
                tagged = np.zeros(len(points), dtype=bool)
                tagged[np.asarray(node_tags[name], dtype=np.int64)] = True
                labels[tagged[faces].all(axis=1)] = label
    skin = SkinSurface(points[used], compact, labels)
    check_watertight(skin)
    return skin


def check_watertight(skin: SkinSurface, name: str = "skin") -> None:
    """Raise InputError unless the surface is closed, manifold, consistently outward, positive volume."""
    faces = np.asarray(skin.faces)
    directed = faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
    undirected = np.sort(directed, axis=1)
    _, inverse, counts = np.unique(undirected, axis=0, return_inverse=True, return_counts=True)
    if (counts == 1).any():
        raise InputError(f"{name} is not watertight: {int((counts == 1).sum())} edges border a hole")
    if (counts > 2).any():
        raise InputError(f"{name} is not manifold: {int((counts > 2).sum())} edges are shared by "
                         "3+ triangles")
    _, directed_counts = np.unique(directed, axis=0, return_counts=True)
    if (directed_counts > 1).any():
        raise InputError(f"{name} is not consistently oriented: {int((directed_counts > 1).sum())} edges "
                         "are traversed twice in the same direction")
    if not skin.volume_mm3() > 0:
        raise InputError(f"{name} encloses no positive volume (inside out?)")


def write_stl(path: str | Path, vertices_mm: np.ndarray, faces: np.ndarray) -> Path:
    """Binary STL (mm) of a triangle surface."""
    import trimesh

    path = Path(path)
    trimesh.Trimesh(np.asarray(vertices_mm, float), np.asarray(faces), process=False).export(path)
    return path
