"""What a design optimization is about: the poses to match, how actuation moves the attachment links,
the embedded matching points, and the regularization of the parameters (paper Sec. 6.1-6.3).

A `Pose` pairs a `Rig` (the prescribed nodes and their positions as a function of the actuation
parameters p_act, with the Jacobian of the linearized link transforms M_a, eq. 20) with the matching
matrix S and targets q of eq. (11). A `DesignProblem` gathers the elastic model, the optional
thickness field of Sec. 6.2 and the poses, and maps one flat parameter vector
z = [alpha (thickness samples), p_act of pose 1, ..., p_act of pose m] to its pieces. Both optimizers
(`adjoint`, `penalty`) work on this same object, so they solve the same problem.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from dataclasses import field as dataclass_field

import numpy as np
import scipy.sparse as sp
from scipy.spatial import cKDTree

from worker.engine.errors import InputError

from . import tolerances as tol
from .elastic import ElasticModel
from .thickness import ThicknessField, check_min_thickness


class Rig:
    """Prescribed nodes of one pose. fixed_nodes (k,); positions(p) -> (k, 3) mm;
    jacobian(p) -> (3k, n_params) d positions / d p; lower/upper (n_params,) actuation range."""

    fixed_nodes: np.ndarray
    lower: np.ndarray
    upper: np.ndarray

    @property
    def n_params(self) -> int:
        return len(self.lower)

    def positions(self, p: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def jacobian(self, p: np.ndarray) -> np.ndarray:
        """Linearization of the link transforms around p (central differences of `positions`;
        exact to rounding for maps quadratic in p, such as the head's calibrated actuation map)."""
        p = np.asarray(p, dtype=np.float64)
        cols = []
        for j in range(self.n_params):
            h = 1e-4 * max(1.0, abs(p[j]))
            e = np.zeros_like(p)
            e[j] = h
            cols.append(((self.positions(p + e) - self.positions(p - e)) / (2 * h)).ravel())
        if not cols:
            return np.zeros((3 * len(self.fixed_nodes), 0))
        return np.stack(cols, axis=1)


class FixedRig(Rig):
    """Nodes held at given positions; no actuation parameters."""

    def __init__(self, fixed_nodes: np.ndarray, positions_mm: np.ndarray):
        self.fixed_nodes = np.asarray(fixed_nodes, dtype=np.int64)
        self._positions = np.asarray(positions_mm, dtype=np.float64).reshape(-1, 3)
        self.lower = self.upper = np.zeros(0)

    def positions(self, p: np.ndarray) -> np.ndarray:
        return self._positions


class TransformRig(Rig):
    """Link node groups moved rigidly: transforms(p) -> list of 4x4 matrices, one per group.

    rest_mm (n, 3) rest positions of the whole mesh; groups: list of node-id arrays.
    """

    def __init__(
        self,
        rest_mm: np.ndarray,
        groups: list[np.ndarray],
        transforms: Callable[[np.ndarray], list[np.ndarray]],
        lower,
        upper,
    ):
        self.groups = [np.asarray(g, dtype=np.int64) for g in groups]
        self.fixed_nodes = np.concatenate(self.groups)
        self._rest = np.asarray(rest_mm, dtype=np.float64)[self.fixed_nodes]
        self._transforms = transforms
        self.lower = np.asarray(lower, dtype=np.float64)
        self.upper = np.asarray(upper, dtype=np.float64)

    def positions(self, p: np.ndarray) -> np.ndarray:
        out, start = np.empty_like(self._rest), 0
        for group, m in zip(self.groups, self._transforms(np.asarray(p, dtype=np.float64)), strict=True):
            pts = self._rest[start : start + len(group)]
            out[start : start + len(group)] = pts @ m[:3, :3].T + m[:3, 3]
            start += len(group)
        return out


def rotation_matrix(rotvec: np.ndarray) -> np.ndarray:
    """Rodrigues: rotation by |rotvec| radians about rotvec."""
    rotvec = np.asarray(rotvec, dtype=np.float64)
    angle = np.linalg.norm(rotvec)
    if angle < 1e-15:
        k = np.array([[0, -rotvec[2], rotvec[1]], [rotvec[2], 0, -rotvec[0]], [-rotvec[1], rotvec[0], 0]])
        return np.eye(3) + k
    a = rotvec / angle
    k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k


def rigid(rotvec: np.ndarray, translation_mm: np.ndarray, pivot_mm: np.ndarray) -> np.ndarray:
    """4x4 rotation about `pivot_mm` followed by a translation."""
    m = np.eye(4)
    r = rotation_matrix(rotvec)
    m[:3, :3] = r
    m[:3, 3] = pivot_mm - r @ pivot_mm + translation_mm
    return m


def embedding_matrix(points_mm: np.ndarray, mesh_points_mm: np.ndarray, tets: np.ndarray) -> sp.csr_matrix:
    """S (3q x 3n) with S x = positions of the query points carried by the deformation (eq. 11):
    barycentric weights in the containing tetrahedron (the nearest one, clamped, outside the mesh)."""
    q = np.asarray(points_mm, dtype=np.float64)
    p = np.asarray(mesh_points_mm, dtype=np.float64)
    tets = np.asarray(tets)
    centroids = p[tets].mean(1)
    k = min(16, len(tets))
    _, near = cKDTree(centroids).query(q, k=k)
    near = near.reshape(len(q), k)
    best_w = np.zeros((len(q), 4))
    best_t = np.zeros(len(q), dtype=np.int64)
    best_score = np.full(len(q), -np.inf)
    for c in range(k):
        t = tets[near[:, c]]
        a = p[t[:, 0]]
        m = np.stack([p[t[:, 1]] - a, p[t[:, 2]] - a, p[t[:, 3]] - a], axis=2)
        lam = np.linalg.solve(m, (q - a)[:, :, None])[:, :, 0]
        w = np.c_[1 - lam.sum(1), lam]
        score = w.min(1)
        better = score > best_score + 1e-12
        best_score[better], best_w[better], best_t[better] = score[better], w[better], near[better, c]
    best_w = np.clip(best_w, 0, None)
    best_w /= best_w.sum(1, keepdims=True)
    rows = (3 * np.arange(len(q))[:, None, None] + np.arange(3)[None, None, :]).repeat(4, 1)
    cols = 3 * tets[best_t][:, :, None] + np.arange(3)[None, None, :]
    vals = np.repeat(best_w[:, :, None], 3, axis=2)
    return sp.csr_matrix((vals.ravel(), (rows.ravel(), cols.ravel())), shape=(3 * len(q), 3 * len(p)))


@dataclass
class Pose:
    """One target: name, rig, initial actuation (n_params,), S (3q x 3n), targets_mm (q, 3).

    x0_mm (n, 3): an equilibrium at the initial actuation on the initial rest shape to start from,
    e.g. a forward simulation that moved the links along their own rigid motion. Without it the
    optimizers solve from rest by ramping the fixed nodes in straight lines, which a large jaw
    rotation may not survive."""

    name: str
    rig: Rig
    actuation: np.ndarray
    matching: sp.csr_matrix
    targets_mm: np.ndarray
    x0_mm: np.ndarray | None = None

    def residual(self, x_mm: np.ndarray) -> np.ndarray:
        return self.matching @ np.asarray(x_mm).ravel() - self.targets_mm.ravel()


def point_errors_mm(residual: np.ndarray) -> np.ndarray:
    """Per-point distances |S x - q| (q,) from a flat residual."""
    return np.linalg.norm(residual.reshape(-1, 3), axis=1)


@dataclass
class DesignProblem:
    """The elastic model, optional thickness field, poses, and which parameters are optimized."""

    model: ElasticModel
    poses: list[Pose]
    field: ThicknessField | None = None
    optimize_thickness: bool = True
    optimize_actuation: bool = False
    min_thickness_mm: float = 0.0
    gamma_undef: float = tol.GAMMA_UNDEF_MM_N
    gamma_fabrication: float = tol.GAMMA_FABRICATION
    alpha_bounds: tuple[float, float] = (tol.ALPHA_MIN, tol.ALPHA_MAX)
    meta: dict = dataclass_field(default_factory=dict)

    def __post_init__(self):
        if self.optimize_thickness and self.field is None:
            raise InputError("thickness optimization needs a thickness field")
        if not self.poses:
            raise InputError("no poses to optimize for")
        if self.field is not None:
            check_min_thickness(self.field, self.min_thickness_mm)

    # --- the flat parameter vector -------------------------------------------------------------
    @property
    def n_alpha(self) -> int:
        return self.field.n_samples if (self.optimize_thickness and self.field is not None) else 0

    def actuation_slices(self) -> list[slice]:
        out, start = [], self.n_alpha
        for pose in self.poses:
            n = pose.rig.n_params if self.optimize_actuation else 0
            out.append(slice(start, start + n))
            start += n
        return out

    @property
    def n_params(self) -> int:
        return self.n_alpha + sum(s.stop - s.start for s in self.actuation_slices())

    def initial(self) -> np.ndarray:
        z = np.ones(self.n_alpha)
        if self.optimize_actuation:
            z = np.concatenate([z] + [np.asarray(p.actuation, dtype=np.float64) for p in self.poses])
        return z

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        lo = [np.full(self.n_alpha, self.alpha_bounds[0])]
        hi = [np.full(self.n_alpha, self.alpha_bounds[1])]
        if self.optimize_actuation:
            lo += [p.rig.lower for p in self.poses]
            hi += [p.rig.upper for p in self.poses]
        return np.concatenate(lo), np.concatenate(hi)

    def alpha(self, z: np.ndarray) -> np.ndarray:
        return z[: self.n_alpha] if self.n_alpha else np.ones(self.field.n_samples if self.field else 0)

    def actuation(self, z: np.ndarray, i: int) -> np.ndarray:
        if not self.optimize_actuation:
            return np.asarray(self.poses[i].actuation, dtype=np.float64)
        return z[self.actuation_slices()[i]]

    def rest(self, z: np.ndarray) -> np.ndarray:
        if self.field is None:
            return self.meta["rest_mm"]
        return self.field.rest(self.alpha(z))

    @property
    def rest1(self) -> np.ndarray:
        return self.field.rest1_mm if self.field is not None else self.meta["rest_mm"]

    # --- regularization of the thickness (eq. 15 and the fabrication penalties) -----------------
    def thickness_hinge(self) -> tuple[np.ndarray, np.ndarray, float] | None:
        """The minimum-thickness penalty as gamma |max(c - A z, 0)|^2, a squared hinge of a function
        linear in z (rows: the free inner nodes; A (k, n_params), c (k,)), so that an optimizer can
        carry it exactly in its local model; None when there is none."""
        if not self.n_alpha or self.min_thickness_mm <= 0:
            return None
        f = self.field
        h = f.gap_mm
        free = ~f.frozen[f.inner_nodes]
        phi = f.phi[f.inner_nodes][free] * h[free, None]  # thickness = h + phi (alpha - 1)
        floor = np.minimum(self.min_thickness_mm, h[free])
        a = np.zeros((int(free.sum()), self.n_params))
        a[:, : self.n_alpha] = phi
        return a, floor - h[free] + phi.sum(1), self.gamma_fabrication

    def regularization(self, z: np.ndarray, derivatives: bool = True):
        """E_reg(alpha) and, with derivatives, its gradient and PSD Hessian with respect to alpha."""
        if not self.n_alpha:
            return 0.0, np.zeros(0), np.zeros((0, 0))
        alpha = self.alpha(z)
        f = self.field
        rest = f.rest(alpha)
        value = self.gamma_undef * self.model.energy_nmm(rest, f.rest1_mm)
        over = np.maximum(alpha - 1.0, 0.0)
        value += self.gamma_fabrication * float(over @ over)
        h = f.gap_mm
        # Where the unwarped skin is already thinner than the minimum (a property of the head, see
        # thin_spots), the most the design can do is not thin it further: the floor there is h itself,
        # met at w = 1, so no penalty pulls on a bound that cannot be met.
        short = np.maximum(np.minimum(self.min_thickness_mm, h) - f.thickness_mm(alpha), 0.0)
        short[f.frozen[f.inner_nodes]] = 0.0
        value += self.gamma_fabrication * float(short @ short)
        if not derivatives:
            return value, None, None
        d = f.jacobian
        grad = self.gamma_undef * (d.T @ self.model.gradient_n(rest, f.rest1_mm))
        h_reg = self.model.hessian(rest, f.rest1_mm, project_psd=True)
        hess = self.gamma_undef * (d.T @ (h_reg @ d)).toarray()
        grad += 2 * self.gamma_fabrication * over
        hess += 2 * self.gamma_fabrication * np.diag((alpha > 1.0).astype(float))
        phi = f.phi[f.inner_nodes] * h[:, None]
        grad -= 2 * self.gamma_fabrication * (phi.T @ short)
        act = short > 0
        hess += 2 * self.gamma_fabrication * phi[act].T @ phi[act]
        return value, grad, hess
