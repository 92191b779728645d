"""The assembled mold leaves exactly the skin's cavity: a Boolean check on the finished solids.

Volumes alone (parts + voids = block) can balance while a part overlaps another or the cavity and a gap
opens elsewhere. The check here is geometric: the parts' union, taken from the block with the channels,
key gaps and reliefs, must be the cavity itself, and the parts must not overlap. Both are measured as
volumes of Boolean differences, which are zero, up to the Booleans' rounding, when the mold is right.
"""

from __future__ import annotations

from typing import Any

import manifold3d as m3d

from . import tolerances


def cavity_check(parts: list[m3d.Manifold], block: m3d.Manifold, voids: m3d.Manifold,
                 cavity: m3d.Manifold, skin_volume_mm3: float) -> dict[str, Any]:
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
        "ok": bool(difference <= limit and abs(overlap) <= limit
                   and cast_error <= tolerances.SILICONE_RELATIVE_TOLERANCE),
    }
