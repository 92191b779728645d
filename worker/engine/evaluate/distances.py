"""Per-vertex distance fields between two surfaces.

Two ways to measure, as the validation needs both:

* in correspondence -- the meshes share vertices (a simulated pose against its target, unoptimized
  against optimized): the distance is |a_i - b_i|, signed by the side of A's normal b_i lies on;
* by closest point -- no correspondence (a scan of the real skin): for each vertex of A the closest
  point on B, signed along B's normal there (positive: A lies outside B). A vertex whose closest point
  sits on B's border with an offset far from B's normal is outside the overlap (the scan does not
  cover it) and gets NaN, so partial scans do not pollute the statistics.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh

from . import tolerances


@dataclass
class DistanceField:
    """Signed distances at A's vertices, (n,) mm; NaN where B does not overlap A."""

    signed_mm: np.ndarray
    closest_points_mm: np.ndarray
    mode: str  # "correspondence" or "closest_point"

    @property
    def overlap(self) -> np.ndarray:
        return np.isfinite(self.signed_mm)

    @property
    def unsigned_mm(self) -> np.ndarray:
        return np.abs(self.signed_mm)


def correspondence_distances(a: trimesh.Trimesh, b_vertices_mm: np.ndarray) -> DistanceField:
    """Distance between corresponding vertices, signed by A's vertex normal."""
    a_vertices = np.asarray(a.vertices, dtype=float)
    b_vertices = np.asarray(b_vertices_mm, dtype=float)
    offset = a_vertices - b_vertices
    length = np.linalg.norm(offset, axis=1)
    # Sign says which side A is on: positive where A lies outside B (along A's outward normal).
    side = np.sign(np.einsum("ij,ij->i", offset, np.asarray(a.vertex_normals)))
    side[side == 0] = 1.0
    return DistanceField(signed_mm=length * side, closest_points_mm=b_vertices, mode="correspondence")


def closest_point_distances(
    points_mm: np.ndarray, b: trimesh.Trimesh, normals: np.ndarray | None = None
) -> DistanceField:
    """Signed distance from each point to surface B along B's normal at the closest point.

    With the points' own normals (n, 3), a closest point whose surface faces another way (more than
    `OVERLAP_MAX_NORMAL_ANGLE_DEG`) is a different part of the surface, not the same one: unmeasured.
    """
    points = np.asarray(points_mm, dtype=float)
    closest, distance, triangle = trimesh.proximity.closest_point(b, points)
    offset = points - closest
    normal = np.asarray(b.face_normals)[triangle]
    along = np.einsum("ij,ij->i", offset, normal)
    signed = np.where(along >= 0, distance, -distance)
    # On B's interior the offset is parallel to the normal; a large angle means the closest point
    # is on B's border, i.e. B (the scan) does not cover this part of A.
    cos_limit = np.cos(np.radians(tolerances.OVERLAP_MAX_ANGLE_DEG))
    tiny = 1e-9 + 1e-6 * float(np.linalg.norm(b.extents))
    outside = (np.abs(along) < cos_limit * distance) & (distance > tiny) & border_triangles(b)[triangle]
    # A closest point farther than a tenth of B's size is another part of the world, not an overlap.
    outside |= distance > tolerances.OVERLAP_MAX_DISTANCE_FRACTION * float(np.linalg.norm(b.extents))
    if normals is not None:
        agree = np.einsum("ij,ij->i", np.asarray(normals, dtype=float), normal)
        outside |= agree < np.cos(np.radians(tolerances.OVERLAP_MAX_NORMAL_ANGLE_DEG))
    signed = np.where(outside, np.nan, signed)
    return DistanceField(signed_mm=signed, closest_points_mm=closest, mode="closest_point")


def border_triangles(mesh: trimesh.Trimesh) -> np.ndarray:
    """(m,) bool: triangles touching a boundary vertex of the (open) surface."""
    edges = np.sort(np.asarray(mesh.faces)[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    unique, counts = np.unique(edges, axis=0, return_counts=True)
    on_border = np.zeros(len(mesh.vertices), dtype=bool)
    on_border[unique[counts == 1].ravel()] = True
    return on_border[np.asarray(mesh.faces)].any(axis=1)
