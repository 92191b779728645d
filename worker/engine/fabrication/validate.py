"""The assembled mold leaves exactly the skin's cavity: a Boolean check on the finished solids.

Volumes alone (parts + voids = block) can balance while a part overlaps another or the cavity and a gap
opens elsewhere. The check here is geometric: the parts' union, taken from the block with the channels,
key gaps and reliefs, must be the cavity itself, and the parts must not overlap. Both are measured as
volumes of Boolean differences, which are zero, up to the Booleans' rounding, when the mold is right.
The port and each vent are checked the same way, on the finished parts: nothing of any part lies on
the channel's axis between the cavity and the outside.
"""

from __future__ import annotations

from typing import Any

import manifold3d as m3d
import numpy as np
import trimesh

from . import tolerances
from .solids import to_arrays


def cavity_check(
    parts: list[m3d.Manifold],
    block: m3d.Manifold,
    voids: m3d.Manifold,
    cavity: m3d.Manifold,
    skin_volume_mm3: float,
) -> dict[str, Any]:
    """block - union(parts) - (voids - cavity) against the cavity, the parts' overlap, and the cast volume.

    Returns `symmetric_difference_mm3` (of what the parts leave and the cavity), `parts_overlap_mm3`
    (sum of the parts' volumes less their union's), `cast_volume_mm3` (what the parts leave: the
    silicone the mold takes), its relative difference to the skin's volume and `ok`.
    """
    union = m3d.Manifold.batch_boolean(parts, m3d.OpType.Add)
    overlap = sum(part.volume() for part in parts) - union.volume()
    left = block - union - (voids - cavity)
    # Slivers of a Boolean's rounding can come out with a volume of either sign: judged by size.
    difference = abs((left - cavity).volume()) + abs((cavity - left).volume())
    cavity_volume = cavity.volume()
    cast = left.volume()
    cast_error = abs(cast - skin_volume_mm3) / skin_volume_mm3
    limit = tolerances.CAVITY_RELATIVE_TOLERANCE * cavity_volume
    return {
        "symmetric_difference_mm3": float(difference),
        "parts_overlap_mm3": float(overlap),
        "relative_to_cavity": float(max(difference, abs(overlap)) / cavity_volume),
        "cast_volume_mm3": float(cast),
        "cast_vs_skin_relative_error": float(cast_error),
        "ok": bool(
            difference <= limit
            and abs(overlap) <= limit
            and cast_error <= tolerances.SILICONE_RELATIVE_TOLERANCE
        ),
    }


def channel_open(
    parts: list[m3d.Manifold],
    block: m3d.Manifold,
    start_mm: np.ndarray,
    direction: np.ndarray,
    length_mm: float | None,
) -> dict[str, Any]:
    """Whether a port's or vent's channel is open on the finished parts: its axis, from the cavity point
    to where it leaves the block (or, `length_mm` given, to where it ends in the cavity above), passes
    through no part. Sampled every CHANNEL_SAMPLE_MM; returns `open`, `ends` ("outside" / "cavity") and
    the first blocked point (or None)."""
    start = np.asarray(start_mm, dtype=float)
    direction = np.asarray(direction, dtype=float) / np.linalg.norm(direction)
    end = channel_length_mm(block, start, direction, length_mm)
    steps = np.arange(tolerances.CHANNEL_SAMPLE_MM, end, tolerances.CHANNEL_SAMPLE_MM)
    samples = start + steps[:, None] * direction
    blocked_at = None
    for part in parts:
        vertices, faces = to_arrays(part)
        with np.errstate(divide="ignore", invalid="ignore"):  # Boolean slivers of no area among the faces
            inside = trimesh.Trimesh(vertices, faces, process=False).contains(samples)
        if inside.any():
            blocked_at = samples[int(np.argmax(inside))].tolist()
            break
    return {
        "open": blocked_at is None,
        "ends": "outside" if length_mm is None else "cavity",
        "blocked_at_mm": blocked_at,
    }


def channel_length_mm(
    block: m3d.Manifold, start_mm: np.ndarray, direction: np.ndarray, length_mm: float | None
) -> float:
    """How far a channel's axis runs from its cavity point: `length_mm` when it ends in the cavity above,
    else to where it leaves the block (a box: the nearest exit over its three slabs)."""
    if length_mm is not None:
        return float(length_mm)
    start = np.asarray(start_mm, dtype=float)
    direction = np.asarray(direction, dtype=float) / np.linalg.norm(direction)
    low, high = (np.asarray(corner) for corner in np.reshape(block.bounding_box(), (2, 3)))
    with np.errstate(divide="ignore", invalid="ignore"):
        exits = np.maximum((low - start) / direction, (high - start) / direction)
    return float(np.min(exits[np.isfinite(exits)]))
