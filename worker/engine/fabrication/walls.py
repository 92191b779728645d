"""Wall thickness of a printed part: where it is thinner than a printer and the casting can stand.

At a face's centroid the wall is the distance along the inward normal to the part's other side: the
first face the ray leaves the part through, if that face is turned against the one probed by more than
`WALL_OPPOSITE_DEG` from head-on (a plate, or a wedge sharper than 180° less that angle). A ray that
leaves through a face turned less is crossing a corner of the part, not its wall (next to a right-angled
edge it would leave through the adjacent face a hair away), and measures nothing. Walls are read up to
`WALL_REACH_FACTOR` times the minimum (rays are segments of that length: thicker walls are not
measured, which keeps the check to a few seconds on a core of 15k faces). Faces under a printer's
resolution (Boolean slivers) are not probed; a part with more faces than `MAX_WALL_PROBES` is probed at
that many, chosen at random with a fixed seed, and its thin area is scaled up from them.
"""

from __future__ import annotations

from typing import Any

import manifold3d as m3d
import numpy as np
import trimesh

from . import tolerances
from .solids import to_arrays


def wall_figures(
    solid: m3d.Manifold, min_wall_mm: float, seed: int = 0, skin: tuple[np.ndarray, np.ndarray] | None = None
) -> dict[str, Any]:
    """The part's wall figures: the thinnest wall found (mm, None when every wall is thicker than
    `measured_to_mm`) and where, the area of the faces whose wall is under `min_wall_mm` (mm², estimated
    from the probes), the faces probed, and `ok` (no such face).

    With `skin` (the cavity's vertices and faces, in the part's frame) the thin area is also split by
    cause: `thin_where_skin_gap_mm2` where the skin itself passes on both sides of the face closer
    than `min_wall_mm` (between closed lips, in an eyelid slit: no partition of the mold can make a
    wall there thicker than the skin's gap), `thin_elsewhere_mm2` the rest, and `ok_but_skin_gaps`
    (no thin face elsewhere). `ok` still counts every thin face."""
    vertices, faces = to_arrays(solid)
    tri = vertices[faces]
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area = 0.5 * np.linalg.norm(cross, axis=1)
    normal = cross / np.maximum(2 * area, 1e-300)[:, None]
    probed = np.flatnonzero(area > tolerances.SLIVER_AREA_MM2)
    if len(probed) > tolerances.MAX_WALL_PROBES:
        rng = np.random.default_rng(seed)
        probed = np.sort(rng.choice(probed, tolerances.MAX_WALL_PROBES, replace=False))
    reach = tolerances.WALL_REACH_FACTOR * min_wall_mm
    thickness = wall_thickness_mm(vertices, faces, normal, tri.mean(axis=1), probed, reach)
    thin = thickness < min_wall_mm
    scale = area[area > tolerances.SLIVER_AREA_MM2].sum() / max(area[probed].sum(), 1e-300)
    measured = np.isfinite(thickness)
    thinnest = int(np.argmin(np.where(measured, thickness, np.inf))) if measured.any() else None
    gap_figures: dict[str, Any] = {}
    if skin is not None:
        rows = probed[thin]
        gap = skin_gap_mm(skin[0], skin[1], tri[rows].mean(axis=1), normal[rows], min_wall_mm) < min_wall_mm
        gap_figures = {
            "thin_where_skin_gap_mm2": float(area[rows[gap]].sum() * scale),
            "thin_elsewhere_mm2": float(area[rows[~gap]].sum() * scale),
            "ok_but_skin_gaps": not bool((~gap).any()),
        }
    return {
        "min_wall_mm": float(thickness[thinnest]) if thinnest is not None else None,
        "thinnest_at_mm": tri[probed[thinnest]].mean(axis=0).tolist() if thinnest is not None else None,
        "thin_area_mm2": float(area[probed[thin]].sum() * scale),
        "thin_faces": int(thin.sum()),
        "faces_probed": int(len(probed)),
        "required_mm": float(min_wall_mm),
        "measured_to_mm": float(reach),
        "ok": not bool(thin.any()),
        **gap_figures,
    }


def wall_thickness_mm(
    vertices: np.ndarray,
    faces: np.ndarray,
    normal: np.ndarray,
    centers: np.ndarray,
    rows: np.ndarray,
    reach_mm: float,
) -> np.ndarray:
    """(k,) mm: the wall behind each face of `rows` (module docstring); inf where the ray crosses a
    corner or leaves the part nowhere within `reach_mm`."""
    result = np.full(len(rows), np.inf)
    if not len(rows):
        return result
    direction = -normal[rows]
    origins = centers[rows] + tolerances.RAY_OFFSET_MM * direction
    ray, hit, along = _segment_hits(vertices, faces, origins, direction, reach_mm)
    if not len(ray):
        return result
    leaving = np.einsum("ij,ij->i", normal[hit], direction[ray]) > 0
    keep = np.flatnonzero((along > 0) & leaving & (hit != rows[ray]))
    first = np.full(len(rows), np.inf)
    np.minimum.at(first, ray[keep], along[keep])
    # The exit face of each ray's first leaving: opposite enough to be the wall's other side?
    exit_of = np.full(len(rows), -1)
    at_first = keep[along[keep] == first[ray[keep]]]
    exit_of[ray[at_first]] = hit[at_first]
    found = exit_of >= 0
    facing = np.zeros(len(rows), dtype=bool)
    facing[found] = np.einsum("ij,ij->i", normal[exit_of[found]], normal[rows][found]) < -np.cos(
        np.radians(tolerances.WALL_OPPOSITE_DEG)
    )
    result[facing] = first[facing] + tolerances.RAY_OFFSET_MM
    return result


def skin_gap_mm(
    vertices: np.ndarray, faces: np.ndarray, points: np.ndarray, normals: np.ndarray, reach_mm: float
) -> np.ndarray:
    """(k,) mm: the skin's gap through each point, the distance between the first skin faces a line
    through it meets on either side: across its unit normal for a point on the skin (which counts its
    own face, at 0); for a point off it (an interface between parts, a core insert's top) the least
    of that line and two lines across it, so an insert in a slot narrower than the minimum counts
    whichever way it is measured; inf where a line meets no skin on one side within `reach_mm`."""
    if not len(points):
        return np.zeros(0)
    across = _line_gap(vertices, faces, points, normals, reach_mm)
    gap = across[0] + across[1]
    off = np.flatnonzero(np.minimum(across[0], across[1]) > tolerances.RAY_OFFSET_MM)
    if len(off):
        helper = np.where(np.abs(normals[off, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
        first = np.cross(normals[off], helper)
        first /= np.linalg.norm(first, axis=1)[:, None]
        for tangent in (first, np.cross(normals[off], first)):
            sides = _line_gap(vertices, faces, points[off], tangent, reach_mm)
            gap[off] = np.minimum(gap[off], sides[0] + sides[1])
    return gap


def _line_gap(
    vertices: np.ndarray, faces: np.ndarray, points: np.ndarray, directions: np.ndarray, reach_mm: float
) -> list[np.ndarray]:
    """Distance from each point to the first skin face along +direction and along -direction."""
    offset = tolerances.RAY_OFFSET_MM
    nearest = []
    for sign in (1.0, -1.0):
        direction = sign * directions
        ray, _, along = _segment_hits(
            vertices, faces, points - offset * direction, direction, reach_mm + offset
        )
        first = np.full(len(points), np.inf)
        np.minimum.at(first, ray, along - offset)
        nearest.append(np.maximum(first, 0.0))
    return nearest


def _segment_hits(
    vertices: np.ndarray, faces: np.ndarray, origins: np.ndarray, directions: np.ndarray, length_mm: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every (segment, triangle, distance along) where the segment from each origin along its unit
    direction, `length_mm` long, crosses a triangle (Möller–Trumbore; edges count for both triangles).
    Candidates from the triangles' bounding boxes (an R-tree) around each segment's box: a whole ray's
    box spans the part, a short segment's a few faces."""
    mesh = trimesh.Trimesh(vertices, faces, process=False)
    ends = origins + length_mm * directions
    pad = 1e-6
    ids, counts = mesh.triangles_tree.intersection_v(
        np.minimum(origins, ends) - pad, np.maximum(origins, ends) + pad
    )
    ray = np.repeat(np.arange(len(origins)), np.asarray(counts, dtype=np.int64))
    tri = np.asarray(ids, dtype=np.int64)
    if not len(tri):
        empty = np.zeros(0, dtype=np.int64)
        return empty, empty, np.zeros(0)
    a, b, c = (vertices[faces[tri, k]] for k in range(3))
    d = directions[ray]
    e1, e2 = b - a, c - a
    p = np.cross(d, e2)
    det = np.einsum("ij,ij->i", e1, p)
    usable = np.abs(det) > 1e-12 * np.linalg.norm(e1, axis=1) * np.linalg.norm(e2, axis=1)  # not parallel
    inverse = np.where(usable, 1.0 / np.where(usable, det, 1.0), 0.0)
    s = origins[ray] - a
    u = np.einsum("ij,ij->i", s, p) * inverse
    q = np.cross(s, e1)
    v = np.einsum("ij,ij->i", d, q) * inverse
    t = np.einsum("ij,ij->i", e2, q) * inverse
    eps = 1e-9
    inside = usable & (u >= -eps) & (v >= -eps) & (u + v <= 1 + eps) & (t > 0) & (t <= length_mm)
    return ray[inside], tri[inside], t[inside]
