"""A refined region merged back into the whole skin, so that the mold casts the refined thickness.

`facecloning refine` optimizes the thickness of one region on a local tet mesh of its own; its outer
side is the scan patch and its inner side starts on the coarse optimized skin's inner surface (the
local shell is projected onto it) and moves where the local optimization changed the thickness. The
thickness field is frozen near the region's walls, so there the local inner side stays on the coarse
one.

The merge moves each vertex of the coarse skin's inner side that the refined inner side covers along its
normal onto it: a vertex is covered when the line along its normal meets the refined inner side within
`REFINED_MAX_OFFSET_MM`, on a face turned the same way (not the inner side of a fold across a nostril).
Vertices outside the region do not move; at its border the local skin meets the coarse one. The merged
skin keeps the coarse skin's triangles (the refined thickness is sampled at the coarse inner vertices,
not at the local mesh's finer resolution); the outer side, which the design never changes, is the
coarse one.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import trimesh

from worker.engine.errors import InputError

from . import tolerances
from .skin import INNER, SkinSurface, check_watertight, vertex_normals


def merge_refined_region(coarse: SkinSurface, refined: SkinSurface) -> tuple[SkinSurface, dict[str, Any]]:
    """The coarse skin with its inner side moved onto the refined region's (module docstring).

    Returns the merged skin and its figures: vertices moved, the largest and mean move (mm), the
    volume change (mm³). InputError when the refined region has no inner side, covers nothing of the
    coarse skin, or the merge folds a triangle over.
    """
    patch = refined.faces[refined.labels == INNER]
    if not len(patch):
        raise InputError("refined skin: no inner-side triangles (node tags missing?)")
    inner_vertices = np.unique(coarse.faces[coarse.labels == INNER])
    mesh = trimesh.Trimesh(refined.vertices_mm, patch, process=False)
    points = coarse.vertices_mm[inner_vertices]
    normals = vertex_normals(coarse.vertices_mm, coarse.faces[coarse.labels == INNER])[inner_vertices]
    closest, covered = _along_normals(mesh, points, normals)
    if not covered.any():
        raise InputError(
            "refined skin: its region covers no part of the coarse skin's inner side (is it a "
            "refine result of this optimize result?)"
        )
    vertices = coarse.vertices_mm.copy()
    vertices[inner_vertices[covered]] = closest[covered]
    merged = SkinSurface(vertices, coarse.faces, coarse.labels, coarse.opened_pinch_vertices)
    before, _ = coarse.face_normals()
    after, _ = merged.face_normals()
    folded = int((np.einsum("ij,ij->i", before, after) <= 0).sum())
    if folded:
        raise InputError(f"refined skin: merged into the coarse skin it folds {folded} triangles over")
    check_watertight(merged, "merged skin")
    moved = np.linalg.norm(closest[covered] - points[covered], axis=1)
    return merged, {
        "vertices_moved": int(covered.sum()),
        "max_offset_mm": float(moved.max()),
        "mean_offset_mm": float(moved.mean()),
        "volume_change_mm3": float(merged.volume_mm3() - coarse.volume_mm3()),
    }


def _along_normals(
    mesh: trimesh.Trimesh, points: np.ndarray, normals: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Where the line through each point along its normal meets the patch nearest to the point, within
    REFINED_MAX_OFFSET_MM on a face turned the same way: ((k, 3) positions, (k,) bool found).

    Along the normal, not to the closest point: past the patch's border the closest point is on the
    border, or, where the patch's facets sag, just inside it, and a vertex there would slide sideways.
    """
    reach = tolerances.REFINED_MAX_OFFSET_MM
    origins = points - reach * normals
    locations, ray, triangle = mesh.ray.intersects_location(origins, normals, multiple_hits=True)
    result, found = points.copy(), np.zeros(len(points), dtype=bool)
    if len(ray) == 0:
        return result, found
    locations = np.asarray(locations).reshape(-1, 3)
    offset = np.einsum("ij,ij->i", locations - points[ray], normals[ray])
    keep = (np.abs(offset) <= reach) & (np.einsum("ij,ij->i", mesh.face_normals[triangle], normals[ray]) > 0)
    best = np.full(len(points), np.inf)
    for k in np.flatnonzero(keep):
        if abs(offset[k]) < best[ray[k]]:
            best[ray[k]] = abs(offset[k])
            result[ray[k]] = locations[k]
            found[ray[k]] = True
    return result, found
