"""Rigid alignment of a scan to a reference surface: robust point-to-plane ICP.

A scan of the real actuated skin has no correspondence with the simulation and an arbitrary pose. We
align it rigidly before measuring: an initial guess from landmarks (Kabsch on matched points) or,
without landmarks, from principal axes (every proper sign choice plus the identity, each refined a
few steps, the best kept), then point-to-plane ICP. Robustness to outliers and partial overlap comes
from three things: points whose closest point is on the reference's border are left out (no overlap
there), the worst residuals are trimmed each iteration, and the rest are Huber-weighted with a scale
from their median absolute deviation. Coarse iterations pair points with the nearest reference vertex
(k-d tree, fast); the final ones use exact closest points on the triangles, which is what makes the
result accurate to hundredths of a millimetre.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import trimesh
from scipy.spatial import cKDTree

from worker.engine.errors import InputError
from worker.engine.progress import ProgressCallback, report

from . import tolerances
from .distances import border_triangles


@dataclass
class Alignment:
    """Result of a rigid alignment; `matrix` (4, 4) maps source coordinates into the target's frame."""

    matrix: np.ndarray
    rms_mm: float
    inlier_fraction: float
    iterations: int
    converged: bool
    initial: str
    history_rms_mm: list[float] = field(default_factory=list)

    def apply(self, points_mm: np.ndarray) -> np.ndarray:
        return transform_points(points_mm, self.matrix)


def transform_points(points_mm: np.ndarray, matrix: np.ndarray) -> np.ndarray:
    """Apply a 4x4 rigid transform to (n, 3) points."""
    return np.asarray(points_mm, dtype=float) @ matrix[:3, :3].T + matrix[:3, 3]


def kabsch(source: np.ndarray, target: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
    """Least-squares rigid transform (4, 4) taking source points onto target points (Kabsch/Umeyama)."""
    source = np.asarray(source, dtype=float)
    target = np.asarray(target, dtype=float)
    w = np.ones(len(source)) if weights is None else np.asarray(weights, dtype=float)
    w = w / w.sum()
    cs, ct = w @ source, w @ target
    h = (source - cs).T @ ((target - ct) * w[:, None])
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(vt.T @ u.T)) or 1.0
    rotation = vt.T @ np.diag([1.0, 1.0, d]) @ u.T
    matrix = np.eye(4)
    matrix[:3, :3] = rotation
    matrix[:3, 3] = ct - rotation @ cs
    return matrix


def rotation_angle_deg(matrix: np.ndarray) -> float:
    """Angle of the rotation part of a 4x4 transform, degrees."""
    cos = (np.trace(matrix[:3, :3]) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))


def _rodrigues(rotation_vector: np.ndarray) -> np.ndarray:
    angle = float(np.linalg.norm(rotation_vector))
    if angle < 1e-15:
        return np.eye(3)
    k = rotation_vector / angle
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(angle) * kx + (1 - np.cos(angle)) * kx @ kx


class _Target:
    """The reference surface with the two closest-point queries ICP uses."""

    def __init__(self, mesh: trimesh.Trimesh):
        self.mesh = mesh
        self.tree = cKDTree(np.asarray(mesh.vertices))
        self.vertex_normals = np.asarray(mesh.vertex_normals)
        self.border_vertex = np.zeros(len(mesh.vertices), dtype=bool)
        self.border_vertex[np.asarray(mesh.faces)[border_triangles(mesh)].ravel()] = True
        self.border_triangle = border_triangles(mesh)

    def pairs(self, points: np.ndarray, exact: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Closest points, normals there, and whether each point overlaps the target."""
        if exact:
            closest, distance, triangle = trimesh.proximity.closest_point(self.mesh, points)
            normals = np.asarray(self.mesh.face_normals)[triangle]
            on_border = self.border_triangle[triangle]
        else:
            distance, vertex = self.tree.query(points)
            closest = np.asarray(self.mesh.vertices)[vertex]
            normals = self.vertex_normals[vertex]
            on_border = self.border_vertex[vertex]
        along = np.abs(np.einsum("ij,ij->i", points - closest, normals))
        cos_limit = np.cos(np.radians(tolerances.OVERLAP_MAX_ANGLE_DEG))
        overlap = ~(on_border & (along < cos_limit * distance))
        return closest, normals, overlap


def _robust_weights(residual: np.ndarray, usable: np.ndarray) -> np.ndarray:
    """Trimmed + Huber weights of signed point-to-plane residuals (zero for unusable points)."""
    weights = np.zeros(len(residual))
    if usable.sum() < 6:
        return weights
    magnitude = np.abs(residual[usable])
    keep = magnitude <= np.quantile(magnitude, 1.0 - tolerances.ICP_TRIM_FRACTION)
    scale = 1.4826 * np.median(magnitude[keep]) * tolerances.ICP_HUBER_SCALE + 1e-12
    huber = np.where(magnitude <= scale, 1.0, scale / np.maximum(magnitude, 1e-300))
    weights[np.flatnonzero(usable)] = np.where(keep, huber, 0.0)
    return weights


def icp(
    source_points_mm: np.ndarray,
    target: trimesh.Trimesh,
    initial: np.ndarray | None = None,
    max_iterations: int = tolerances.ICP_MAX_ITERATIONS,
    exact_iterations: int = 10,
    callback: ProgressCallback | None = None,
    _target: _Target | None = None,
) -> Alignment:
    """Robust point-to-plane ICP of source points onto the target surface from `initial` (4, 4)."""
    points = np.asarray(source_points_mm, dtype=float)
    if len(points) > tolerances.ICP_MAX_SAMPLE_POINTS:
        pick = np.random.default_rng(0).choice(len(points), tolerances.ICP_MAX_SAMPLE_POINTS, replace=False)
        points = points[np.sort(pick)]
    reference = _target or _Target(target)
    matrix = np.eye(4) if initial is None else np.array(initial, dtype=float)
    history: list[float] = []
    converged = False
    exact = exact_iterations > 0 and max_iterations <= exact_iterations
    exact_done = 0
    iteration = 0
    weights = np.zeros(len(points))
    for iteration in range(1, max_iterations + 1):
        moved = transform_points(points, matrix)
        closest, normals, overlap = reference.pairs(moved, exact=exact)
        residual = np.einsum("ij,ij->i", moved - closest, normals)
        weights = _robust_weights(residual, overlap)
        if weights.sum() == 0:
            break
        history.append(float(np.sqrt(np.sum(weights * residual**2) / weights.sum())))
        jacobian = np.hstack([np.cross(moved, normals), normals])
        normal_matrix = jacobian.T @ (jacobian * weights[:, None])
        rhs = -jacobian.T @ (weights * residual)
        try:
            step = np.linalg.solve(normal_matrix + 1e-12 * np.eye(6), rhs)
        except np.linalg.LinAlgError:
            break
        update = np.eye(4)
        update[:3, :3] = _rodrigues(step[:3])
        update[:3, 3] = step[3:]
        matrix = update @ matrix
        report(callback, "align", iteration=iteration, total=max_iterations, objective=history[-1])
        rotation_step, translation_step = np.linalg.norm(step[:3]), np.linalg.norm(step[3:])
        if exact:
            exact_done += 1
            if (
                rotation_step < tolerances.ICP_STEP_ROTATION_RAD
                and translation_step < tolerances.ICP_STEP_TRANSLATION_MM
            ):
                converged = True
                break
            if exact_done >= exact_iterations:
                # Out of exact steps: still converged if the last one was within ten times the limits.
                converged = bool(
                    rotation_step < 10 * tolerances.ICP_STEP_ROTATION_RAD
                    and translation_step < 10 * tolerances.ICP_STEP_TRANSLATION_MM
                )
                break
        elif exact_iterations > 0 and (
            (
                rotation_step < 100 * tolerances.ICP_STEP_ROTATION_RAD
                and translation_step < 100 * tolerances.ICP_STEP_TRANSLATION_MM
            )
            or iteration >= max_iterations - exact_iterations
        ):
            # Vertex pairing has done what it can; exact closest points remove its bias.
            exact = True
        elif exact_iterations == 0 and (
            rotation_step < tolerances.ICP_STEP_ROTATION_RAD
            and translation_step < tolerances.ICP_STEP_TRANSLATION_MM
        ):
            converged = True
            break
    inlier_fraction = float((weights > 0).mean()) if len(weights) else 0.0
    return Alignment(
        matrix=matrix,
        rms_mm=history[-1] if history else float("inf"),
        inlier_fraction=inlier_fraction,
        iterations=iteration,
        converged=converged,
        initial="given",
        history_rms_mm=history,
    )


def _principal_frame(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    centroid = points.mean(axis=0)
    _, _, vt = np.linalg.svd(points - centroid, full_matrices=False)
    return centroid, vt  # rows: principal axes, largest spread first


def pca_initial_guesses(source: np.ndarray, target: np.ndarray) -> list[np.ndarray]:
    """Identity plus the four proper rotations aligning principal axes (axis signs are ambiguous)."""
    cs, axes_s = _principal_frame(source)
    ct, axes_t = _principal_frame(target)
    guesses = [np.eye(4)]
    for sx, sy in ((1, 1), (1, -1), (-1, 1), (-1, -1)):
        flip = np.diag([sx, sy, 1.0])
        rotation = axes_t.T @ flip @ axes_s
        if np.linalg.det(rotation) < 0:
            rotation = axes_t.T @ np.diag([sx, sy, -1.0]) @ axes_s
        matrix = np.eye(4)
        matrix[:3, :3] = rotation
        matrix[:3, 3] = ct - rotation @ cs
        guesses.append(matrix)
    return guesses


def rigid_align(
    source_points_mm: np.ndarray,
    target: trimesh.Trimesh,
    source_landmarks_mm: np.ndarray | None = None,
    target_landmarks_mm: np.ndarray | None = None,
    callback: ProgressCallback | None = None,
) -> Alignment:
    """Align source points (a scan) rigidly onto the target surface; raise InputError without overlap.

    With landmarks (k >= 3 matched points, (k, 3) each) the initial guess is their Kabsch fit;
    otherwise every principal-axes hypothesis (and the identity) is refined briefly and the one with
    the smallest robust residual is carried to convergence.
    """
    points = np.asarray(source_points_mm, dtype=float)
    reference = _Target(target)
    if source_landmarks_mm is not None and target_landmarks_mm is not None:
        source_landmarks = np.asarray(source_landmarks_mm, dtype=float)
        target_landmarks = np.asarray(target_landmarks_mm, dtype=float)
        if source_landmarks.shape != target_landmarks.shape or len(source_landmarks) < 3:
            raise InputError("landmarks: need at least 3 matched points on both surfaces")
        candidates, label = [kabsch(source_landmarks, target_landmarks)], "landmarks"
    else:
        candidates, label = pca_initial_guesses(points, np.asarray(target.vertices)), "pca"
    best: Alignment | None = None
    for guess in candidates:
        probe = icp(
            points,
            target,
            guess,
            max_iterations=tolerances.ICP_PCA_PROBE_ITERATIONS,
            exact_iterations=0,
            _target=reference,
        )
        # Prefer hypotheses that explain many points well: residual over inlier fraction.
        score = probe.rms_mm / max(probe.inlier_fraction, 1e-9)
        if best is None or score < best.rms_mm / max(best.inlier_fraction, 1e-9):
            best = probe
    assert best is not None
    result = icp(points, target, best.matrix, callback=callback, _target=reference)
    result.initial = label
    if result.inlier_fraction < tolerances.ICP_MIN_INLIER_FRACTION or not np.isfinite(result.rms_mm):
        raise InputError(
            f"no overlap after alignment: only {100 * result.inlier_fraction:.0f} % of the scan lies on the "
            f"reference surface (need {100 * tolerances.ICP_MIN_INLIER_FRACTION:.0f} %)"
        )
    return result
