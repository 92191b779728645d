"""Candidate anchor pads for a head layout: where the skin moves, how rigidly, and along which directions.

A face and its expressions (dense correspondence) give a displacement per vertex per expression. Pads —
small geodesic patches of scan vertices, seeded over the skin that moves — are the places a head could
glue an anchor. For each pad and expression, the area-weighted rigid motion that best explains the
pad's displacement (Kabsch) is its pose about the pad's centroid; written as a twist (screw) it is
linear in a lever's angle. The pad's principal directions are the right singular vectors of its stacked
twists in the metric of the displacement they cause on the pad, so the first direction is the single
rigid drive that moves the pad as the expressions do with the least error.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import dijkstra
from scipy.spatial.transform import Rotation

from worker.engine.geometry.surface import face_normals

from . import tolerances as tol
from .mapping import pose_to_twist


@dataclass(frozen=True)
class FaceMotion:
    """A neutral face and its expressions. neutral_mm: (n, 3) mm; faces: (m, 3); displacements_mm:
    (K, n, 3) mm, expression minus neutral; names: K expression names."""

    neutral_mm: np.ndarray
    faces: np.ndarray
    displacements_mm: np.ndarray
    names: list[str]

    @property
    def vertex_area_mm2(self) -> np.ndarray:
        """(n,) mm²: a third of the area of each triangle at the vertex."""
        _, area = face_normals(self.neutral_mm, self.faces)
        return np.bincount(self.faces.ravel(), np.repeat(area / 3.0, 3), minlength=len(self.neutral_mm))

    @property
    def rms_motion_mm(self) -> np.ndarray:
        """(n,) mm: RMS over the expressions of each vertex's displacement."""
        return np.sqrt(np.mean(np.sum(self.displacements_mm**2, axis=2), axis=0))

    def edge_graph(self) -> sp.csr_matrix:
        """(n, n) sparse edge lengths mm of the neutral surface (for geodesic distances)."""
        edges = np.unique(np.sort(self.faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1), axis=0)
        length = np.linalg.norm(self.neutral_mm[edges[:, 0]] - self.neutral_mm[edges[:, 1]], axis=1)
        n = len(self.neutral_mm)
        graph = sp.coo_matrix((length, (edges[:, 0], edges[:, 1])), shape=(n, n))
        return (graph + graph.T).tocsr()


@dataclass
class Pad:
    """One candidate pad. vertices: (p,) scan vertex ids; area_mm2: their area; centroid_mm: (3,)
    area-weighted centroid (the twists' origin); twists: (K, 6) per expression (v mm, ω rad, see
    `weighted_kabsch`); motion_mm2: area-weighted squared displacement over the pad and the
    expressions; rigid_share: share of it the rigid fits explain; directions: (d, 6) principal twists,
    each scaled so that one unit moves the pad by 1 mm RMS; direction_shares: (d,) share of the pad's
    rigid motion along each."""

    seed: int
    vertices: np.ndarray
    area_mm2: float
    centroid_mm: np.ndarray
    twists: np.ndarray
    motion_mm2: float
    rigid_share: float
    directions: np.ndarray
    direction_shares: np.ndarray


def weighted_kabsch(
    points_mm: np.ndarray, moved_mm: np.ndarray, weights: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rigid motions best mapping points (p, 3) to each moved set (K, p, 3), weighted (p,).

    Returns centroid (3,) mm of the points (the origin), twists (K, 6) about it (`mapping.pose_to_twist`:
    v mm, ω rad; a rotation about a hinge is ω with v the centroid's velocity, so one lever's motions at
    any angle are multiples of one twist) and the weighted squared residuals (K,) mm²·weight."""
    w = weights / weights.sum()
    centroid = w @ points_mm
    moved_centroid = np.einsum("p,kpi->ki", w, moved_mm)
    a = points_mm - centroid
    b = moved_mm - moved_centroid[:, None, :]
    covariance = np.einsum("p,pi,kpj->kij", w, a, b)
    u, _, vt = np.linalg.svd(covariance)
    sign = np.sign(np.linalg.det(np.transpose(vt, (0, 2, 1)) @ np.transpose(u, (0, 2, 1))))
    d = np.ones((len(moved_mm), 3))
    d[:, 2] = sign
    rotation = np.transpose(vt, (0, 2, 1)) @ (d[:, :, None] * np.transpose(u, (0, 2, 1)))
    fitted = np.einsum("kij,pj->kpi", rotation, a) + moved_centroid[:, None, :]
    residual = np.einsum("p,kp->k", weights, np.sum((fitted - moved_mm) ** 2, axis=2))
    poses = np.concatenate([moved_centroid - centroid, Rotation.from_matrix(rotation).as_rotvec()], axis=1)
    return centroid, pose_to_twist(poses), residual


def twist_jacobian(points_mm: np.ndarray, origin_mm: np.ndarray) -> np.ndarray:
    """(p, 3, 6): displacement of each point per unit twist (t, ω) about origin, linearized: t + ω × r."""
    r = points_mm - origin_mm
    jacobian = np.zeros((len(points_mm), 3, 6))
    jacobian[:, :, :3] = np.eye(3)
    # ω × r = -[r]x ω
    jacobian[:, 0, 4], jacobian[:, 0, 5] = r[:, 2], -r[:, 1]
    jacobian[:, 1, 3], jacobian[:, 1, 5] = -r[:, 2], r[:, 0]
    jacobian[:, 2, 3], jacobian[:, 2, 4] = r[:, 1], -r[:, 0]
    return jacobian


def principal_directions(
    twists: np.ndarray, jacobian: np.ndarray, weights: np.ndarray, count: int
) -> tuple[np.ndarray, np.ndarray]:
    """The `count` principal twists (count, 6) of twists (K, 6) in the metric of the pad displacement
    they cause (jacobian (p, 3, 6), weights (p,)), each scaled to 1 mm RMS over the pad and signed so
    that the expressions' largest projection is positive; and their shares (count,) of the motion."""
    metric = np.einsum("p,pia,pib->ab", weights, jacobian, jacobian) / weights.sum()
    # A pad of a few mm barely constrains its rotation; the floor keeps the metric invertible.
    metric += np.eye(6) * 1e-9 * np.trace(metric)
    root = np.linalg.cholesky(metric)  # metric = root root^T
    _, singular, vt = np.linalg.svd(twists @ root, full_matrices=False)
    directions = np.linalg.solve(root.T, vt[:count].T).T
    projections = twists @ metric @ directions.T
    signs = np.sign(projections[np.argmax(np.abs(projections), axis=0), np.arange(len(directions))])
    shares = singular[:count] ** 2 / max(float(np.sum(singular**2)), 1e-300)
    return directions * np.where(signs == 0, 1.0, signs)[:, None], shares


def candidate_seeds(motion: FaceMotion, spacing_mm: float, moving_rms_mm: float) -> np.ndarray:
    """Vertex ids (c,) spread at least spacing_mm apart (farthest-point order) over the moving skin."""
    moving = np.flatnonzero(motion.rms_motion_mm >= moving_rms_mm)
    if moving.size == 0:
        return moving
    points = motion.neutral_mm[moving]
    distance = np.full(len(moving), np.inf)
    current = int(np.argmax(motion.rms_motion_mm[moving]))
    chosen = []
    while distance[current] >= spacing_mm:
        chosen.append(current)
        distance = np.minimum(distance, np.linalg.norm(points - points[current], axis=1))
        current = int(np.argmax(distance))
    return moving[np.array(chosen, dtype=np.int64)]


def candidate_pads(
    motion: FaceMotion,
    distances_mm: np.ndarray,
    seeds: np.ndarray,
    pad_radius_mm: float = tol.PAD_RADIUS_MM,
    directions: int = tol.DIRECTIONS_PER_PAD,
) -> list[Pad]:
    """One Pad per seed: the vertices within pad_radius_mm geodesically (distances_mm: (c, n) from each
    seed; at least the MIN_PAD_VERTICES nearest), their rigid fits to every expression and principal
    directions."""
    area = motion.vertex_area_mm2
    expressions = motion.neutral_mm[None] + motion.displacements_mm
    pads = []
    for row, seed in enumerate(seeds):
        vertices = np.flatnonzero(distances_mm[row] <= pad_radius_mm)
        if vertices.size < tol.MIN_PAD_VERTICES:
            vertices = np.argsort(distances_mm[row])[: tol.MIN_PAD_VERTICES]
        weights = area[vertices]
        points = motion.neutral_mm[vertices]
        centroid, twists, residual = weighted_kabsch(points, expressions[:, vertices], weights)
        motion_mm2 = float(np.einsum("p,kpi->", weights, motion.displacements_mm[:, vertices] ** 2))
        jacobian = twist_jacobian(points, centroid)
        principal, shares = principal_directions(twists, jacobian, weights, min(directions, len(twists)))
        rigid_share = 1.0 - float(residual.sum()) / max(motion_mm2, 1e-300)
        pads.append(
            Pad(
                int(seed),
                vertices,
                float(weights.sum()),
                centroid,
                twists,
                motion_mm2,
                rigid_share,
                principal,
                shares,
            )
        )
    return pads


def geodesic_distances(motion: FaceMotion, seeds: np.ndarray, limit_mm: float) -> np.ndarray:
    """(c, n) mm along the surface's edges from each seed (inf beyond limit_mm)."""
    return dijkstra(motion.edge_graph(), directed=False, indices=seeds, limit=limit_mm)
