"""Choosing a head layout from candidate pads: anchors driven along their principal directions, chosen
greedily by the share of the expressions' motion they reach, then coupled into N actuators.

A drive (pad p, direction d) moves its pad rigidly by its twist and drags the skin around it with the
influence weight of `tolerances.INFLUENCE_MM`, so it is a displacement field b over the whole face. A
set of drives reaches, for each expression, the least-squares combination of their fields; its reach is
1 - (area-weighted squared residual) / (area-weighted squared displacement). Selection is simultaneous
orthogonal matching pursuit over all expressions at once: each step adds the drive that raises the mean
reach over the expressions most, computed from the Gram matrix of all drives (no drive field is kept
dense). A drive on a pad already chosen adds a direction to that anchor; a new anchor keeps
`MIN_ANCHOR_SPACING_MM` from the others. Up to `DRIVES_PER_ACTUATOR` x N drives are chosen; then
drives are coupled (agglomeratively, the merge that keeps the mean reach highest first) until N
actuators remain, each moving its anchors in a fixed ratio: one motor, several pads, as a jaw carries
the chin and the lower lip.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from worker.engine.errors import InputError

from . import tolerances as tol
from .pads import FaceMotion, Pad, twist_jacobian


@dataclass
class Drives:
    """All candidate drives. pad_of / direction_of: (D,) pad index and direction index per drive;
    gram: (D, D) weighted inner products of their fields; correlation: (D, K) with the expressions;
    expression_mm2: (K,) area-weighted squared displacement of each expression."""

    pad_of: np.ndarray
    direction_of: np.ndarray
    gram: np.ndarray
    correlation: np.ndarray
    expression_mm2: np.ndarray


def influence_weights(distances_mm: np.ndarray, pad_radius_mm: float, influence_mm: float) -> np.ndarray:
    """(c, n) weights in [0, 1]: 1 on each pad, Gaussian in the geodesic distance beyond its edge, 0 past
    three influence lengths (or where distances_mm is inf)."""
    beyond = np.maximum(distances_mm - pad_radius_mm, 0.0)
    weight = np.exp(-0.5 * (beyond / influence_mm) ** 2)
    return np.where(beyond <= 3.0 * influence_mm, weight, 0.0)


def build_drives(motion: FaceMotion, pads: list[Pad], weights: np.ndarray) -> Drives:
    """Drive fields of every pad's principal directions (weights: (c, n) from `influence_weights`), as
    their Gram matrix and correlations with the expressions in the area-weighted metric."""
    area_root = np.sqrt(motion.vertex_area_mm2)
    n = len(motion.neutral_mm)
    rows, columns, values, pad_of, direction_of = [], [], [], [], []
    for index, pad in enumerate(pads):
        touched = np.flatnonzero(weights[index] > 0.0)
        jacobian = twist_jacobian(motion.neutral_mm[touched], pad.centroid_mm)
        scale = (weights[index, touched] * area_root[touched])[:, None]
        for d, direction in enumerate(pad.directions):
            field = (jacobian @ direction) * scale  # (t, 3)
            rows.append((3 * touched[:, None] + np.arange(3)).ravel())
            columns.append(np.full(field.size, len(pad_of)))
            values.append(field.ravel())
            pad_of.append(index)
            direction_of.append(d)
    fields = sp.csc_matrix(
        (np.concatenate(values), (np.concatenate(rows), np.concatenate(columns))), shape=(3 * n, len(pad_of))
    )
    targets = (motion.displacements_mm * area_root[None, :, None]).reshape(len(motion.names), -1).T
    gram = (fields.T @ fields).toarray()
    return Drives(
        np.array(pad_of),
        np.array(direction_of),
        gram,
        np.asarray(fields.T @ targets),
        np.sum(targets**2, axis=0),
    )


@dataclass
class Selection:
    """Chosen drives (M,) indices into Drives; values: (M, K) each drive's value per expression (mm RMS
    of its pad); reach: (K,) share of each expression's motion reached; gains: (M,) mean reach each
    drive added when it joined."""

    drives: list[int]
    values: np.ndarray
    reach: np.ndarray
    gains: list[float]


def _fit(drives: Drives, chosen: list[int]) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares actuator values (N, K) of the chosen drives and the residual (K,) per expression."""
    gram = drives.gram[np.ix_(chosen, chosen)]
    values = np.linalg.solve(gram, drives.correlation[chosen])
    residual = drives.expression_mm2 - np.sum(drives.correlation[chosen] * values, axis=0)
    return values, residual


def select_drives(
    drives: Drives,
    pads: list[Pad],
    count: int,
    min_spacing_mm: float = tol.MIN_ANCHOR_SPACING_MM,
    min_gain: float = tol.MIN_DRIVE_GAIN,
) -> Selection:
    """Greedy (simultaneous OMP) choice of up to `count` drives, each step the one that raises the mean
    reach over the expressions most; it stops early when no admissible drive adds min_gain."""
    if count < 1:
        raise InputError(f"--actuators: need at least 1, got {count}")
    centroids = np.array([pad.centroid_mm for pad in pads])
    diagonal = np.diag(drives.gram)
    weight = 1.0 / np.maximum(drives.expression_mm2, 1e-300)
    total = float(len(weight))
    chosen: list[int] = []
    gains: list[float] = []
    for _ in range(count):
        if chosen:
            values, _ = _fit(drives, chosen)
            cross = drives.gram[:, chosen]
            remaining = drives.correlation - cross @ values
            inverse = np.linalg.inv(drives.gram[np.ix_(chosen, chosen)])
            independent = diagonal - np.einsum("ds,st,dt->d", cross, inverse, cross)
        else:
            remaining, independent = drives.correlation, diagonal.copy()
        # Each expression counts by its share reached (mean reach), so small motions (a blink) weigh as
        # much as the jaw's.
        gain = (remaining**2 @ weight) / np.maximum(independent, 1e-300)
        gain[~_admissible(drives, pads, chosen, centroids, min_spacing_mm)] = -np.inf
        gain[independent < 1e-6 * diagonal] = -np.inf  # a drive the layout already has
        best = int(np.argmax(gain))
        if not np.isfinite(gain[best]) or gain[best] < min_gain * total:
            break
        chosen.append(best)
        gains.append(float(gain[best]) / total)
    if not chosen:
        raise InputError(f"no anchor reaches {min_gain:.1%} of the expressions' motion: nothing to drive")
    values, residual = _fit(drives, chosen)
    reach = 1.0 - residual / np.maximum(drives.expression_mm2, 1e-300)
    return Selection(chosen, values, reach, gains)


def _admissible(
    drives: Drives, pads: list[Pad], chosen: list[int], centroids: np.ndarray, min_spacing_mm: float
) -> np.ndarray:
    """(D,) bool: drives on a chosen pad, or on a pad at least min_spacing_mm from every chosen pad."""
    ok = np.ones(len(drives.pad_of), dtype=bool)
    for drive in chosen:
        pad = drives.pad_of[drive]
        near = np.linalg.norm(centroids - centroids[pad], axis=1) < min_spacing_mm
        near[pad] = False
        ok &= ~near[drives.pad_of]
    return ok


@dataclass
class Grouping:
    """Drives coupled into actuators: groups (G lists of positions in Selection.drives); ratio: (M,) each
    drive's travel per unit of its actuator; values: (G, K) actuator values per expression; reach: (K,)."""

    groups: list[list[int]]
    ratio: np.ndarray
    values: np.ndarray
    reach: np.ndarray


def _coupling(values: np.ndarray) -> np.ndarray:
    """Ratios (m,) of drives whose values (m, K) one actuator sets: the first singular vector, scaled to
    a largest entry of +1."""
    u, _, _ = np.linalg.svd(values, full_matrices=False)
    ratio = u[:, 0]
    return ratio / ratio[np.argmax(np.abs(ratio))]


def _grouped_fit(
    gram: np.ndarray, correlation: np.ndarray, energy: np.ndarray, groups: list[list[int]], ratio: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Actuator values (G, K) and reach (K,) of a grouping (gram (M, M), correlation (M, K) of the drives)."""
    coupling = np.zeros((len(ratio), len(groups)))
    for column, group in enumerate(groups):
        coupling[group, column] = ratio[group]
    values = np.linalg.lstsq(coupling.T @ gram @ coupling, coupling.T @ correlation, rcond=None)[0]
    residual = energy - np.sum((coupling.T @ correlation) * values, axis=0)
    return values, 1.0 - residual / np.maximum(energy, 1e-300)


def group_drives(drives: Drives, selection: Selection, count: int) -> Grouping:
    """Couple the selected drives into `count` actuators: starting from one actuator per drive, merge the
    two groups whose merging keeps the mean reach highest (a merged group's drives move in the fixed
    ratio of their values' first singular vector: one motor, several anchors), until `count` remain."""
    chosen = selection.drives
    gram = drives.gram[np.ix_(chosen, chosen)]
    correlation, energy = drives.correlation[chosen], drives.expression_mm2
    groups = [[i] for i in range(len(chosen))]
    ratio = np.ones(len(chosen))
    while len(groups) > count:
        best = (-np.inf, 0, 0, ratio)
        for i in range(len(groups)):
            for j in range(i + 1, len(groups)):
                merged = groups[i] + groups[j]
                trial = ratio.copy()
                trial[merged] = _coupling(selection.values[merged])
                candidate = [g for k, g in enumerate(groups) if k not in (i, j)] + [merged]
                mean_reach = float(np.mean(_grouped_fit(gram, correlation, energy, candidate, trial)[1]))
                if mean_reach > best[0]:
                    best = (mean_reach, i, j, trial)
        _, i, j, ratio = best
        groups = [g for k, g in enumerate(groups) if k not in (i, j)] + [sorted(groups[i] + groups[j])]
    groups.sort(key=min)
    values, reach = _grouped_fit(gram, correlation, energy, groups, ratio)
    return Grouping(groups, ratio, values, reach)
