"""The embedding matrix S of paper eq. 11: scan points as barycentric combinations of tet nodes.

A point is located in the tet that contains it, or, when it lies outside the mesh, in the tet it is
closest to being inside (largest smallest barycentric coordinate). Its barycentric coordinates in that tet,
kept even when slightly negative so the rest position is reproduced exactly, form one row of the sparse
S (q × n): `S @ x` gives the deformed scan for node positions x (n, 3), and `kron(S, I3)` acts on the
flattened 3n vector of eq. 11.

Points on a surface (the outer scan) are located by their side instead (`point_normals`): each goes to
the tet under the nearest boundary face of the mesh that faces the same way as the point's surface. The
meshed boundary strays from the scan by up to fTetWild's envelope (1.35 mm at the test settings), wider
than the slit between the lips (0.98 mm): by containment or barycentric score alone, a vertex on the
underside of the upper lip was embedded in a tet of the lower lip on one mesh and of the upper on
another, and followed the jaw on one (30 mm apart in jaw_open). The side rule embeds every scan vertex
in the flesh it belongs to, whatever the mesh.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import trimesh
from scipy.spatial import cKDTree

from worker.engine.errors import InputError

from . import tolerances as tol
from .surface import face_normals, vertex_normals


@dataclass(frozen=True)
class Embedding:
    """S: (q, n) csr_matrix; tet: (q,) containing tet per point; outside_mm: (q,) distance by which each
    point lies outside its tet (0 inside); rest_error_mm: (q,) |S X - points| at rest."""

    S: sp.csr_matrix
    tet: np.ndarray
    outside_mm: np.ndarray
    rest_error_mm: np.ndarray

    def apply(self, x_mm: np.ndarray) -> np.ndarray:
        """Deformed embedded points (q, 3) for node positions x_mm (n, 3)."""
        return np.asarray(self.S @ np.asarray(x_mm).reshape(-1, 3))

    def summary(self) -> dict[str, float]:
        return {
            "embedding_error_rest_max_mm": float(self.rest_error_mm.max()),
            "embedded_outside_max_mm": float(self.outside_mm.max()),
            "embedded_outside_mean_mm": float(self.outside_mm.mean()),
        }


def barycentric(points_mm: np.ndarray, tet_points: np.ndarray) -> np.ndarray:
    """Barycentric coordinates (k, 4) of points (k, 3) in tets given by their corners (k, 4, 3)."""
    basis = np.transpose(tet_points[:, 1:] - tet_points[:, :1], (0, 2, 1))
    local = np.linalg.solve(basis, (points_mm - tet_points[:, 0])[..., None])[..., 0]
    return np.concatenate([1.0 - local.sum(axis=1, keepdims=True), local], axis=1)


def embed_surface(
    nodes_mm: np.ndarray, tets: np.ndarray, vertices_mm: np.ndarray, faces: np.ndarray, **options
) -> Embedding:
    """S for the vertices of a surface (vertices_mm (q, 3), faces (f, 3)), each embedded on its own
    side (`embed_points` with the surface's vertex normals)."""
    return embed_points(
        nodes_mm, tets, vertices_mm, point_normals=vertex_normals(vertices_mm, faces), **options
    )


def boundary_faces_with_tets(tets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Boundary faces (k, 3), oriented outward for positively oriented tets, and the tet (k,) each
    belongs to."""
    local = np.array([[1, 2, 3], [0, 3, 2], [0, 1, 3], [0, 2, 1]])
    faces = tets[:, local].reshape(-1, 3)
    owner = np.repeat(np.arange(len(tets)), 4)
    _, inverse, counts = np.unique(np.sort(faces, axis=1), axis=0, return_inverse=True, return_counts=True)
    single = counts[inverse.ravel()] == 1
    return faces[single], owner[single]


def tets_by_side(
    nodes_mm: np.ndarray,
    tets: np.ndarray,
    points_mm: np.ndarray,
    point_normals: np.ndarray,
    candidates: int = tol.EMBED_CANDIDATE_FACES,
) -> np.ndarray:
    """Per point (q, 3) with unit normal (q, 3): the tet under the nearest boundary face whose outward
    normal is within 90 degrees of the point's; -1 where no candidate face faces its way."""
    faces, owner = boundary_faces_with_tets(tets)
    normals, _ = face_normals(nodes_mm, faces)
    triangles = nodes_mm[faces]
    k = min(candidates, len(faces))
    _, nearest = cKDTree(triangles.mean(axis=1)).query(points_mm, k=k)
    nearest = nearest.reshape(len(points_mm), k)
    best_distance = np.full(len(points_mm), np.inf)
    best_face = np.full(len(points_mm), -1)
    for column in range(k):
        face_ids = nearest[:, column]
        closest = trimesh.triangles.closest_point(triangles[face_ids], points_mm)
        distance = np.linalg.norm(closest - points_mm, axis=1)
        facing = np.einsum("ij,ij->i", normals[face_ids], point_normals) > 0.0
        better = facing & (distance < best_distance)
        best_distance[better] = distance[better]
        best_face[better] = face_ids[better]
    return np.where(best_face >= 0, owner[np.maximum(best_face, 0)], -1)


def embed_points(
    nodes_mm: np.ndarray,
    tets: np.ndarray,
    points_mm: np.ndarray,
    candidates: int = tol.EMBED_CANDIDATE_TETS,
    max_outside_mm: float = tol.EMBED_MAX_OUTSIDE_MM,
    point_normals: np.ndarray | None = None,
) -> Embedding:
    """Build S for `points_mm` (q, 3) embedded in the tet mesh (nodes_mm (n, 3), tets (m, 4)).

    With `point_normals` (q, 3; unit outward normals of the surface the points lie on), each point
    goes to the tet of its side (`tets_by_side`); points with no face of their side nearby, and all
    points without normals, to the tet they are most inside.
    Raises InputError when a point lies farther than max_outside_mm outside its tet.
    """
    corners = nodes_mm[tets]
    centroids = corners.mean(axis=1)
    k = min(candidates, len(tets))
    _, nearest = cKDTree(centroids).query(points_mm, k=k)
    nearest = nearest.reshape(len(points_mm), k)
    best_tet = np.zeros(len(points_mm), dtype=np.int64)
    best_weights = np.zeros((len(points_mm), 4))
    best_score = np.full(len(points_mm), -np.inf)
    for column in range(k):
        tet_ids = nearest[:, column]
        weights = barycentric(points_mm, corners[tet_ids])
        score = weights.min(axis=1)
        better = score > best_score
        best_score[better] = score[better]
        best_tet[better] = tet_ids[better]
        best_weights[better] = weights[better]
    if point_normals is not None:
        by_side = tets_by_side(nodes_mm, tets, points_mm, np.asarray(point_normals, dtype=np.float64))
        sided = by_side >= 0
        best_tet[sided] = by_side[sided]
        best_weights[sided] = barycentric(points_mm[sided], corners[by_side[sided]])
        best_score[sided] = best_weights[sided].min(axis=1)
    # Distance outside: project onto the tet with clamped-and-renormalized weights (an upper bound).
    clamped = np.clip(best_weights, 0.0, None)
    clamped /= clamped.sum(axis=1, keepdims=True)
    outside = np.linalg.norm(np.einsum("qk,qkd->qd", clamped, corners[best_tet]) - points_mm, axis=1)
    outside[best_score >= 0] = 0.0
    if outside.max() > max_outside_mm:
        worst = int(np.argmax(outside))
        raise InputError(
            f"scan vertex {worst} lies {outside[worst]:.2f} mm outside the tet mesh "
            f"(more than {max_outside_mm} mm): the mesh does not cover the scan"
        )
    rows = np.repeat(np.arange(len(points_mm)), 4)
    S = sp.csr_matrix(
        (best_weights.ravel(), (rows, tets[best_tet].ravel())), shape=(len(points_mm), len(nodes_mm))
    )
    rest_error = np.linalg.norm(S @ nodes_mm - points_mm, axis=1)
    return Embedding(S, best_tet, outside, rest_error)
