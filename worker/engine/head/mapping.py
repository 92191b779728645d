"""m(p_act): the quadratic map from actuator values to the rigid pose of every moving link (paper Sec. 7).

A tracked calibration sample pairs actuator values with each moving link's measured pose, given as a
translation t (mm) of the link's origin o and a rotation vector r (rad) about it, so a rest point x moves
to  o + R(r)(x - o) + t.  Each of the 6 pose coordinates of each link is fitted by least squares as a full
quadratic polynomial (constant, linear, squares and cross terms) in only the actuators that affect that
link — declared in the bundle, or found from the samples by a linear+square screening fit — which keeps
the number of unknowns small and the map free of spurious couplings. Actuator values are scaled to
[-1, 1] over their ranges for conditioning and clamped to range before evaluation. The fit residual and a
k-fold leave-out validation are reported in mm and rad.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from worker.engine.errors import InputError

from . import tolerances as tol
from .actuators import Actuator, clamp_actuation

POSE_COORDS = ("tx", "ty", "tz", "rx", "ry", "rz")


def pose_to_matrix(pose: np.ndarray, origin_mm: np.ndarray) -> np.ndarray:
    """4x4 rigid transform of pose (6,) = (tx, ty, tz mm, rx, ry, rz rotation vector rad) about origin_mm:
    x -> o + R (x - o) + t."""
    rotation = Rotation.from_rotvec(np.asarray(pose[3:6], dtype=np.float64)).as_matrix()
    matrix = np.eye(4)
    matrix[:3, :3] = rotation
    matrix[:3, 3] = np.asarray(origin_mm) + np.asarray(pose[:3]) - rotation @ np.asarray(origin_mm)
    return matrix


def matrix_to_pose(matrix: np.ndarray, origin_mm: np.ndarray) -> np.ndarray:
    """Inverse of `pose_to_matrix`: (6,) pose about origin_mm of a 4x4 rigid transform."""
    rotation = matrix[:3, :3]
    rotvec = Rotation.from_matrix(rotation).as_rotvec()
    translation = matrix[:3, 3] - np.asarray(origin_mm) + rotation @ np.asarray(origin_mm)
    return np.concatenate([translation, rotvec])


def _screw_matrix(rotvecs: np.ndarray) -> np.ndarray:
    """(N, 3, 3) V(ω) = I + (1 - cos θ)/θ² W + (θ - sin θ)/θ³ W² (W = [ω]x, θ = |ω|): the map from a
    twist's linear part to the translation of its screw motion (series near θ = 0)."""
    theta = np.linalg.norm(rotvecs, axis=1)
    small = theta < 1e-6
    safe = np.where(small, 1.0, theta)
    a = np.where(small, 0.5 - theta**2 / 24.0, (1.0 - np.cos(safe)) / safe**2)
    b = np.where(small, 1.0 / 6.0 - theta**2 / 120.0, (safe - np.sin(safe)) / safe**3)
    w = np.zeros((len(rotvecs), 3, 3))
    w[:, 0, 1], w[:, 0, 2], w[:, 1, 2] = -rotvecs[:, 2], rotvecs[:, 1], -rotvecs[:, 0]
    w -= np.transpose(w, (0, 2, 1))
    return np.eye(3) + a[:, None, None] * w + b[:, None, None] * (w @ w)


def twist_to_pose(twists: np.ndarray) -> np.ndarray:
    """Poses (N, 6) of the screw motions exp(twist) for twists (N, 6) = (v mm, ω rad) about the same
    origin: a rotation by |ω| about a fixed axis plus a slide along it, the motion of a lever or a slide
    driven by one actuator. (v, 0) is a straight slide by v; pose rotation = ω."""
    twists = np.atleast_2d(twists)
    translation = np.einsum("nij,nj->ni", _screw_matrix(twists[:, 3:]), twists[:, :3])
    return np.concatenate([translation, twists[:, 3:]], axis=1)


def pose_to_twist(poses: np.ndarray) -> np.ndarray:
    """Inverse of `twist_to_pose` (rotations below pi): twists (N, 6) of poses (N, 6)."""
    poses = np.atleast_2d(poses)
    linear = np.linalg.solve(_screw_matrix(poses[:, 3:]), poses[:, :3, None])[:, :, 0]
    return np.concatenate([linear, poses[:, 3:]], axis=1)


def quadratic_features(scaled: np.ndarray) -> np.ndarray:
    """Features (N, 1 + k + k(k+1)/2) of scaled actuator values (N, k): 1, u_i, u_i u_j (i <= j)."""
    n, k = scaled.shape
    columns = [np.ones(n)] + [scaled[:, i] for i in range(k)]
    columns += [scaled[:, i] * scaled[:, j] for i in range(k) for j in range(i, k)]
    return np.stack(columns, axis=1)


@dataclass
class LinkFit:
    """Quadratic model of one link: `actuators` are indices into the head's actuator list;
    coefficients (n_features, 6) over `quadratic_features` of those actuators."""

    name: str
    origin_mm: np.ndarray
    actuators: list[int]
    coefficients: np.ndarray


@dataclass
class QuadraticMap:
    """m(p_act) for every moving link. Build with `QuadraticMap.fit`."""

    actuators: list[Actuator]
    links: list[LinkFit]
    fit_report: dict[str, Any] = field(default_factory=dict)

    def _scale(self, values: np.ndarray) -> np.ndarray:
        low = np.array([a.min for a in self.actuators])
        high = np.array([a.max for a in self.actuators])
        return (2.0 * (values - low) / np.where(high > low, high - low, 1.0)) - 1.0

    def poses(self, actuation: np.ndarray) -> np.ndarray:
        """Poses (L, 6) of all moving links for one actuation vector (a,), clamped to range first."""
        values = clamp_actuation(np.asarray(actuation, dtype=np.float64), self.actuators)
        return self.poses_batch(values[None, :])[0]

    def poses_batch(self, actuations: np.ndarray) -> np.ndarray:
        """Poses (N, L, 6) for actuation rows (N, a); rows are used as given (not clamped)."""
        scaled = self._scale(np.atleast_2d(actuations))
        out = np.zeros((scaled.shape[0], len(self.links), 6))
        for index, link in enumerate(self.links):
            out[:, index] = quadratic_features(scaled[:, link.actuators]) @ link.coefficients
        return out

    def transforms(self, actuation: np.ndarray) -> dict[str, np.ndarray]:
        """4x4 rigid transform per moving link name for one actuation vector (clamped to range)."""
        poses = self.poses(actuation)
        return {
            link.name: pose_to_matrix(pose, link.origin_mm)
            for link, pose in zip(self.links, poses, strict=True)
        }

    @classmethod
    def fit(
        cls,
        actuators: Sequence[Actuator],
        link_names: Sequence[str],
        origins_mm: np.ndarray,
        actuations: np.ndarray,
        poses: np.ndarray,
        declared: dict[str, list[str]] | None = None,
        folds: int = tol.VALIDATION_FOLDS,
    ) -> QuadraticMap:
        """Fit the map from samples: actuations (N, a), poses (N, L, 6) in link order.

        `declared` maps a link name to the actuator names that drive it; links not in it have their
        actuators found by screening. Raises InputError when there are too few samples for a link's
        quadratic. The fit residual and a `folds`-fold leave-out validation go into `fit_report`.
        """
        actuators = list(actuators)
        actuations = np.asarray(actuations, dtype=np.float64)
        poses = np.asarray(poses, dtype=np.float64)
        names = [a.name for a in actuators]
        declared = declared or {}
        shell = cls(actuators, [])
        scaled = shell._scale(actuations)
        links: list[LinkFit] = []
        for index, name in enumerate(link_names):
            if name in declared:
                unknown = [a for a in declared[name] if a not in names]
                if unknown:
                    raise InputError(f"head.links ({name}): unknown actuator(s) {', '.join(unknown)}")
                chosen = sorted(names.index(a) for a in declared[name])
            else:
                chosen = screen_actuators(scaled, poses[:, index])
            features = quadratic_features(scaled[:, chosen])
            if features.shape[0] < 2 * features.shape[1]:
                raise InputError(
                    f"calibration: link {name} depends on {len(chosen)} actuators and needs at "
                    f"least {2 * features.shape[1]} samples, the file has {features.shape[0]}"
                )
            coefficients, *_ = np.linalg.lstsq(features, poses[:, index], rcond=None)
            links.append(LinkFit(name, np.asarray(origins_mm[index], dtype=np.float64), chosen, coefficients))
        fitted = cls(actuators, links)
        fitted.fit_report = {
            "samples": int(len(actuations)),
            "links": {link.name: {"actuators": [names[i] for i in link.actuators]} for link in links},
            "fit_residual": _residual_summary(fitted.poses_batch(actuations) - poses, link_names),
            "validation": fitted._validate(
                actuations, poses, folds, declared_sets={link.name: link.actuators for link in links}
            ),
        }
        return fitted

    def _validate(
        self, actuations: np.ndarray, poses: np.ndarray, folds: int, declared_sets: dict[str, list[int]]
    ) -> dict[str, Any]:
        """k-fold leave-out: refit each link on the other folds (same actuator sets) and predict the held
        out samples."""
        n = len(actuations)
        order = np.random.default_rng(0).permutation(n)
        scaled = self._scale(actuations)
        predicted = np.zeros_like(poses)
        for fold in range(folds):
            test = order[fold::folds]
            train = np.setdiff1d(order, test)
            for index, link in enumerate(self.links):
                chosen = declared_sets[link.name]
                coefficients, *_ = np.linalg.lstsq(
                    quadratic_features(scaled[train][:, chosen]), poses[train, index], rcond=None
                )
                predicted[test, index] = quadratic_features(scaled[test][:, chosen]) @ coefficients
        summary = _residual_summary(predicted - poses, [link.name for link in self.links])
        summary["folds"] = folds
        return summary


def screen_actuators(scaled: np.ndarray, pose: np.ndarray) -> list[int]:
    """Indices of the actuators that move a link (scaled values in [-1, 1]; pose (N, 6)).

    First a linear+square fit in all actuators keeps those whose contribution moves any coordinate by
    more than the named thresholds over their range. That fit has no cross terms, so a real coupling
    (lower lip on the jaw) leaks into unrelated actuators; each kept actuator is therefore re-tested
    against the full quadratic of the others and dropped when leaving it out changes no fitted
    coordinate by more than the thresholds.
    """
    n, a = scaled.shape
    features = np.concatenate([np.ones((n, 1)), scaled, scaled**2], axis=1)
    if n < 2 * features.shape[1]:
        raise InputError(
            f"calibration: {n} samples are too few to find which of {a} actuators move each "
            f"link (need {2 * features.shape[1]}, or declare the link's actuators)"
        )
    coefficients, *_ = np.linalg.lstsq(features, pose, rcond=None)
    grid = np.linspace(-1.0, 1.0, 21)
    thresholds = np.array([tol.AFFECT_TRANSLATION_MM] * 3 + [tol.AFFECT_ROTATION_RAD] * 3)
    chosen = []
    effect = {}
    for k in range(a):
        contribution = np.outer(grid, coefficients[1 + k]) + np.outer(grid**2, coefficients[1 + a + k])
        effect[k] = float(np.max(np.ptp(contribution, axis=0) / thresholds))
        if effect[k] > 1.0:
            chosen.append(k)

    def fitted(subset: list[int]) -> np.ndarray:
        design = quadratic_features(scaled[:, subset])
        return design @ np.linalg.lstsq(design, pose, rcond=None)[0]

    for k in sorted(chosen, key=effect.__getitem__):
        if len(chosen) > 1 and n >= 2 * quadratic_features(scaled[:1, chosen]).shape[1]:
            others = [j for j in chosen if j != k]
            change = np.max(np.abs(fitted(chosen) - fitted(others)), axis=0)
            if np.all(change < thresholds):
                chosen = others
    return chosen


def _residual_summary(residual: np.ndarray, link_names: Sequence[str]) -> dict[str, Any]:
    """RMS / max of per-sample translation error norms (mm) and rotation error norms (rad)."""
    translation = np.linalg.norm(residual[:, :, :3], axis=2)
    rotation = np.linalg.norm(residual[:, :, 3:], axis=2)
    per_link = {
        name: {
            "translation_rms_mm": float(np.sqrt(np.mean(translation[:, i] ** 2))),
            "translation_max_mm": float(translation[:, i].max()),
            "rotation_rms_rad": float(np.sqrt(np.mean(rotation[:, i] ** 2))),
            "rotation_max_rad": float(rotation[:, i].max()),
        }
        for i, name in enumerate(link_names)
    }
    return {
        "translation_rms_mm": float(np.sqrt(np.mean(translation**2))),
        "translation_max_mm": float(translation.max()),
        "translation_component_rms_mm": float(np.sqrt(np.mean(residual[:, :, :3] ** 2))),
        "rotation_rms_rad": float(np.sqrt(np.mean(rotation**2))),
        "rotation_max_rad": float(rotation.max()),
        "per_link": per_link,
    }
