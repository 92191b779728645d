"""A bundle's head and targets as the design optimizers see them.

The link nodes driven by the fitted actuation map (`HeadRig`, whose Jacobian is eq. 20's linearized
M_a), the targets a run designs for and their start actuations, the matching matrix of the scan
vertices, and the forward simulation of an expression for the reports, shared by `optimize` (the
whole face) and `refine` (one region on a finer mesh).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import scipy.sparse as sp

from worker.engine.errors import InputError, NotConverged
from worker.engine.head import check_actuation, pose_to_matrix

from .problem import Rig

TAPER_RADIUS_MM = 5.0  # the thickness blends into a held link's over this distance


class HeadRig(Rig):
    """Link nodes of the head: moving links follow m(p_act) (unclamped inside the optimizer, which
    keeps p_act within range itself), static links stay at rest."""

    def __init__(self, pose_model: Any):
        self.head_map = pose_model.head_map
        self.links = pose_model.links
        self.groups = [np.asarray(pose_model.link_nodes[link.name], dtype=np.int64) for link in self.links]
        self.fixed_nodes = np.concatenate(self.groups)
        self._rest = pose_model.mesh.points_mm[self.fixed_nodes]
        self.lower = np.array([a.min for a in self.head_map.actuators], dtype=np.float64)
        self.upper = np.array([a.max for a in self.head_map.actuators], dtype=np.float64)

    def positions(self, p: np.ndarray) -> np.ndarray:
        poses = self.head_map.poses_batch(np.asarray(p, dtype=np.float64)[None, :])[0]
        matrices = {
            fit.name: pose_to_matrix(pose, fit.origin_mm)
            for fit, pose in zip(self.head_map.links, poses, strict=True)
        }
        out, start = self._rest.copy(), 0
        for link, group in zip(self.links, self.groups, strict=True):
            if link.kind == "moving":
                m = matrices[link.name]
                out[start : start + len(group)] = (
                    self._rest[start : start + len(group)] @ m[:3, :3].T + m[:3, 3]
                )
            start += len(group)
        return out


def matching_matrix(embedding_s: sp.csr_matrix, rows: np.ndarray) -> sp.csr_matrix:
    """Per-coordinate matching matrix (3k x 3n) of the selected scan vertices from S (q x n)."""
    return sp.kron(embedding_s[rows], sp.identity(3), format="csr")


def outer_triangles(mesh: Any) -> np.ndarray:
    faces = mesh.boundary_faces()
    return faces[mesh.outer[faces].all(1)]


def selected_targets(bundle: Any, poses: list[str] | None) -> list[Any]:
    """The targets named by poses (None: all of them)."""
    if not bundle.targets:
        raise InputError("the bundle has no targets to optimize for")
    names = [t.name for t in bundle.targets] if poses is None else list(poses)
    chosen = [bundle.target(name) for name in names]
    for target in chosen:
        if not target.dense:
            raise InputError(
                f"target '{target.name}' has no vertex correspondence with the outer scan "
                "and no matching rule is configured"
            )
    return chosen


def start_actuations(given: dict[str, Any], bundle, wanted: set[str]) -> dict[str, np.ndarray]:
    """Validated start values for the targets in `wanted` (others are ignored: a result may cover
    more targets than this run); a name the bundle lacks is an InputError."""
    names = [a.name for a in bundle.actuators]
    known = {t.name for t in bundle.targets}
    out = {}
    for target, values in given.items():
        if target not in known:
            raise InputError(f"start actuation: the bundle has no target {target!r}")
        if isinstance(values, dict):
            missing = [n for n in names if n not in values]
            unknown = sorted(set(values) - set(names))
            if missing or unknown:
                raise InputError(
                    f"start actuation of {target}: missing {', '.join(missing) or 'none'}; "
                    f"unknown {', '.join(unknown) or 'none'}"
                )
            values = [values[n] for n in names]
        if target in wanted:
            out[target] = check_actuation(values, bundle.actuators, where=f"start actuation of {target}")
    return out


def forward_solve_all(spread, model, rest, pose_model, wanted) -> dict[str, np.ndarray]:
    """`forward_solve` for every (name, actuation, start state) of `wanted`, through `spread` when given."""
    if spread is None or len(wanted) < 2:
        return {name: forward_solve(model, rest, pose_model, p, x0) for name, p, x0 in wanted}
    states = spread.map(_forward_solve_shared, (model, rest, pose_model), [(p, x0) for _, p, x0 in wanted])
    return {name: x for (name, _, _), x in zip(wanted, states, strict=True)}


def _forward_solve_shared(shared, p, x0_mm):
    model, rest, pose_model = shared
    return forward_solve(model, rest, pose_model, p, x0_mm)


def forward_solve(model, rest, pose_model, p, x0_mm=None):
    """Forward simulation for the report, as `simulate-pose` does it (`PoseModel.solve`: the moving
    links ramped along their rigid motion, else along the actuators' path; a straight-line ramp of
    the link nodes would squeeze the skin between a turning jaw and the static links half-way), at
    the FEM's default tolerance (1e-8 relative, far below what a distance in mm shows; the
    optimizers' own equilibria are solved much tighter). x0_mm: a state to try first (an earlier
    run's equilibrium for this actuation): one Newton solve from it instead of a ramp from rest."""
    p = np.asarray(p, dtype=np.float64)
    body = model.body_at(rest)
    result = None
    if x0_mm is not None:
        try:
            result, _ = pose_model.solve(p, load_steps=1, x0=x0_mm, body=body)
        except InputError:  # the state inverts an element of this rest shape
            result = None
    if result is None or not result.converged:
        result, _ = pose_model.solve(p, load_steps=8, body=body)
    if not result.converged:
        values = np.round(np.asarray(p, dtype=np.float64), 3).tolist()
        raise NotConverged(
            f"the forward simulation of actuation {values} found no equilibrium from rest ({result.message})"
        )
    return result.x_mm
