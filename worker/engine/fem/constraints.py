"""Dirichlet constraints on node sets, ramped over the load steps of `solve_static`.

Three kinds, each giving prescribed positions at load fraction t ∈ [0, 1] (NaN = free component):
prescribed positions (linear ramp from rest), a rigid 4×4 transform of the rest positions (ramped
along the rotation: rotation vector scaled by t, about the nodes' rest centroid, so the path stays
rigid at every t and a clamped end turns in place instead of sweeping a wide arc), and per-axis
displacements where `None` leaves a component free (sliding and symmetry planes). `PathConstraint`
takes any path instead: positions_at(t, rest of its nodes), for motions no ramp from rest describes
(a head's links moving as its actuators travel; a warm start's nodes going from where they stand).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from worker.engine.errors import InputError

KINDS = ("positions", "transform", "displacement")


def _node_array(nodes: object) -> np.ndarray:
    try:
        array = np.asarray(nodes)
    except (TypeError, ValueError) as error:
        raise InputError(f"constraint nodes must be a list of node indices: {error}") from error
    if array.ndim != 1 or len(array) == 0:
        raise InputError("constraint nodes must be a non-empty list of node indices")
    if not (
        np.issubdtype(array.dtype, np.integer)
        or (array.dtype == object and all(isinstance(v, int) and not isinstance(v, bool) for v in array))
    ):
        raise InputError("constraint nodes must be integers")
    array = array.astype(np.int64)
    if len(np.unique(array)) != len(array):
        raise InputError("a constraint lists the same node twice")
    return array


def _finite(values: np.ndarray, what: str) -> np.ndarray:
    if not np.all(np.isfinite(values)):
        raise InputError(f"{what} contains NaN or infinite values")
    return values


@dataclass(frozen=True)
class Dirichlet:
    """Prescribed positions of `nodes` as a function of the load fraction t (see module docstring)."""

    nodes: np.ndarray
    kind: str
    values: np.ndarray  # positions (k,3) | 4×4 matrix | displacement (3,) with NaN = free

    @classmethod
    def positions(cls, nodes: object, positions_mm: object) -> Dirichlet:
        nodes = _node_array(nodes)
        try:
            values = np.asarray(positions_mm, dtype=np.float64)
        except (TypeError, ValueError) as error:
            raise InputError(f"positions_mm must be numbers: {error}") from error
        if values.shape != (len(nodes), 3):
            raise InputError(f"positions_mm must have shape ({len(nodes)}, 3), got {values.shape}")
        return cls(nodes, "positions", _finite(values, "positions_mm"))

    @classmethod
    def transform(cls, nodes: object, matrix_4x4: object) -> Dirichlet:
        nodes = _node_array(nodes)
        try:
            matrix = np.asarray(matrix_4x4, dtype=np.float64)
        except (TypeError, ValueError) as error:
            raise InputError(f"transform must be a 4x4 matrix of numbers: {error}") from error
        if matrix.shape != (4, 4):
            raise InputError(f"transform must be a 4x4 matrix, got shape {matrix.shape}")
        _finite(matrix, "transform")
        rotation = matrix[:3, :3]
        if (
            not np.allclose(matrix[3], [0, 0, 0, 1])
            or not np.allclose(rotation.T @ rotation, np.eye(3), atol=1e-6)
            or np.linalg.det(rotation) <= 0
        ):
            raise InputError("transform must be rigid: orthonormal rotation, det +1, last row 0 0 0 1")
        return cls(nodes, "transform", matrix)

    @classmethod
    def displacement(cls, nodes: object, displacement_mm: object) -> Dirichlet:
        nodes = _node_array(nodes)
        if not isinstance(displacement_mm, list | tuple | np.ndarray) or len(displacement_mm) != 3:
            raise InputError("displacement_mm must be three numbers or nulls [dx, dy, dz]")
        values = np.full(3, np.nan)
        for axis, value in enumerate(displacement_mm):
            if value is None:
                continue
            if isinstance(value, bool) or not isinstance(value, int | float | np.floating | np.integer):
                raise InputError(f"displacement_mm component {axis} must be a number or null")
            if not np.isfinite(value):
                raise InputError("displacement_mm contains NaN or infinite values")
            values[axis] = float(value)
        if np.all(np.isnan(values)):
            raise InputError("displacement_mm prescribes no component (all null)")
        return cls(nodes, "displacement", values)

    @property
    def constrained_axes(self) -> np.ndarray:
        """(3,) bool: which components of each node this constraint prescribes."""
        if self.kind == "displacement":
            return ~np.isnan(self.values)
        return np.ones(3, dtype=bool)

    def targets_at(self, t: float, rest_points_mm: np.ndarray) -> np.ndarray:
        """(k, 3) prescribed positions at load fraction t, NaN for free components."""
        rest = np.asarray(rest_points_mm, dtype=np.float64)[self.nodes]
        if self.kind == "positions":
            return rest + t * (self.values - rest)
        if self.kind == "displacement":
            return rest + t * self.values[None, :]
        rotation, translation = self.values[:3, :3], self.values[:3, 3]
        centroid = rest.mean(axis=0)
        partial = Rotation.from_rotvec(t * Rotation.from_matrix(rotation).as_rotvec()).as_matrix()
        moved_centroid = centroid + t * (rotation @ centroid + translation - centroid)
        return moved_centroid + (rest - centroid) @ partial.T


@dataclass(frozen=True, eq=False)
class PathConstraint:
    """`nodes` (k,) at positions_at(t, rest_mm) (k, 3) for load fraction t, rest_mm being the nodes'
    rest positions; every component prescribed. `solve_static` takes it like a Dirichlet."""

    nodes: np.ndarray
    positions_at: Callable[[float, np.ndarray], np.ndarray]

    def __post_init__(self) -> None:
        object.__setattr__(self, "nodes", _node_array(self.nodes))

    @property
    def constrained_axes(self) -> np.ndarray:
        return np.ones(3, dtype=bool)

    def targets_at(self, t: float, rest_points_mm: np.ndarray) -> np.ndarray:
        return np.asarray(self.positions_at(t, np.asarray(rest_points_mm, dtype=np.float64)[self.nodes]))
