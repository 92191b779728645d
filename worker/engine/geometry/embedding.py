"""The embedding matrix S of paper eq. 11: scan points as barycentric combinations of tet nodes.

Each outer-scan vertex is located in the tet that contains it, or, when the meshed boundary passes just
inside the scan (fTetWild's envelope), in the tet it is closest to being inside (largest smallest
barycentric coordinate). Its barycentric coordinates in that tet, kept even when slightly negative so the
rest position is reproduced exactly, form one row of the sparse S (q × n): `S @ x` gives the deformed scan
for node positions x (n, 3), and `kron(S, I3)` acts on the flattened 3n vector of eq. 11.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.spatial import cKDTree

from worker.engine.errors import InputError

from . import tolerances as tol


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
        return {"embedding_error_rest_max_mm": float(self.rest_error_mm.max()),
                "embedded_outside_max_mm": float(self.outside_mm.max()),
                "embedded_outside_mean_mm": float(self.outside_mm.mean())}


def barycentric(points_mm: np.ndarray, tet_points: np.ndarray) -> np.ndarray:
    """Barycentric coordinates (k, 4) of points (k, 3) in tets given by their corners (k, 4, 3)."""
    basis = np.transpose(tet_points[:, 1:] - tet_points[:, :1], (0, 2, 1))
    local = np.linalg.solve(basis, (points_mm - tet_points[:, 0])[..., None])[..., 0]
    return np.concatenate([1.0 - local.sum(axis=1, keepdims=True), local], axis=1)


def embed_points(nodes_mm: np.ndarray, tets: np.ndarray, points_mm: np.ndarray,
                 candidates: int = tol.EMBED_CANDIDATE_TETS,
                 max_outside_mm: float = tol.EMBED_MAX_OUTSIDE_MM) -> Embedding:
    """Build S for `points_mm` (q, 3) embedded in the tet mesh (nodes_mm (n, 3), tets (m, 4)).

    Raises InputError when a point lies farther than max_outside_mm outside every candidate tet.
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
    # Distance outside: project onto the tet with clamped-and-renormalized weights (an upper bound).
    clamped = np.clip(best_weights, 0.0, None)
    clamped /= clamped.sum(axis=1, keepdims=True)
    outside = np.linalg.norm(np.einsum("qk,qkd->qd", clamped, corners[best_tet]) - points_mm, axis=1)
    outside[best_score >= 0] = 0.0
    if outside.max() > max_outside_mm:
        worst = int(np.argmax(outside))
        raise InputError(f"scan vertex {worst} lies {outside[worst]:.2f} mm outside the tet mesh "
                         f"(more than {max_outside_mm} mm): the mesh does not cover the scan")
    rows = np.repeat(np.arange(len(points_mm)), 4)
    S = sp.csr_matrix((best_weights.ravel(), (rows, tets[best_tet].ravel())),
                      shape=(len(points_mm), len(nodes_mm)))
    rest_error = np.linalg.norm(S @ nodes_mm - points_mm, axis=1)
    return Embedding(S, best_tet, outside, rest_error)
