"""The cast skin of a designed (optimized or refined) skin: the scan on the face side, the design inside.

The design never moves the outer surface: `facecloning optimize` changes only the rest shape's inner
side, and its tet mesh carries the scan only to the mesher's envelope (its boundary lies up to a few mm
off it and loses anything finer than its edges). The skin to cast is therefore built the way the
mesher built the shell it meshed, with the designed skin's inner surface in the place of the head:
every scan vertex is projected along its smoothed inward normal (the mesher's) onto the designed inner
side, and `geometry.build_shell` closes the gap (walls along the openings and the border, trimmed and
cored where the simple shell would cross itself). The designed inner side, unlike a head, ends at the
openings and the border (trimmed there when it was meshed), and at the nose it is the core's fan:
where the line leaves the designed skin through anything but its inner side, or lands deeper than the
head under it (the design never thickens), or its inner triangle would fold over, the vertex is not
projected; it is moved from the head by the design's move filled in from the projected vertices around
(a harmonic fill over the scan's edges), so the inner side runs on smoothly to the walls and the shell
builder trims and cores it as it did for the mesher. Without a head (a bare scan file) the thickness is
filled instead. The closest point on the designed inner side would pile such vertices onto its edge and
fold the inner side over (1968 triangles on the demo test skin). The outer side is the scan vertex for
vertex, at its own resolution; every projected inner vertex lies on the designed inner surface.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import scipy.sparse as sp
import trimesh
from scipy.sparse.csgraph import connected_components
from scipy.sparse.linalg import spsolve

from worker.engine.bundle.meshing import MAX_HEAD_DEPTH_MM
from worker.engine.errors import InputError
from worker.engine.geometry import Surface, build_shell, smoothed_vertex_normals
from worker.engine.geometry.surface import face_normals, vertex_adjacency

from . import tolerances
from .skin import INNER, SkinSurface, check_watertight


def scan_face_skin(
    scan: Surface, designed: SkinSurface, head_mm: np.ndarray | None = None
) -> tuple[SkinSurface, dict[str, Any]]:
    """The skin to cast: `scan` (the neutral face, an open surface, mm) as its outer side and the
    designed skin's inner side (`designed`: a closed labelled skin, e.g. an optimized tet mesh's
    boundary) as its inner side (module docstring). `head_mm` (n, 3): the head surface under each scan
    vertex, as the mesher took it (the bundle's `inner_surface_vertices`), where the bundle has one.

    Returns the skin and its figures: scan vertices and faces, inner vertices projected and filled, the
    projected ones' largest distance from the designed inner side (mm: 0 up to rounding), and the
    trimmed inner triangles, cores and folded triangles of the shell builder.
    """
    patch = designed.faces[designed.labels == INNER]
    if not len(patch):
        raise InputError("designed skin: no inner-side triangles (node tags missing?)")
    inner, hit = _project(scan, designed, head_mm)
    shell = build_shell(scan, inner)
    skin = SkinSurface(
        np.asarray(shell.vertices_mm, dtype=float),
        np.asarray(shell.faces, dtype=np.int64),
        np.asarray(shell.labels, dtype=np.int8),
    )
    check_watertight(skin, "cast skin (scan face, designed inner side)")
    return skin, {
        "scan_vertices": int(scan.n_vertices),
        "scan_faces": int(len(scan.faces)),
        # Projected onto the designed inner side; the others (at the openings) by the filled thickness.
        "inner_vertices_projected": int(hit.sum()),
        "inner_vertices_filled": int((~hit).sum()),
        "inner_side_max_distance_mm": _max_distance_mm(
            skin, scan.n_vertices, hit, designed.vertices_mm, patch
        ),
        "shell_trimmed_inner_triangles": int(shell.trimmed_inner_triangles),
        "shell_cores": int(shell.cores),
        "shell_folded_triangles": int(shell.folded_triangles),
        "shell_crossing_pairs": int(shell.crossing_pairs),
    }


def _project(
    scan: Surface, designed: SkinSurface, head: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Inner vertices (n, 3) mm, one per scan vertex, and (n,) bool: projected onto the designed
    skin's inner side, else at the thickness filled in from the projected ones (module docstring).

    A scan vertex is projected where the line along its smoothed inward normal leaves the designed skin
    (its first boundary face turned the same way, within MAX_HEAD_DEPTH_MM) through an inner face, and
    no inner triangle of it then faces against its scan triangle; otherwise the line left through a
    wall or the far side of a lip, or met the nose core's fan (a cone the shell builder makes again
    from the filled side), and the thickness (or, with a head, the design's move) there is filled; a
    filled vertex within SCAN_FACE_SNAP_MM of the designed inner side (past its border) goes onto it.
    """
    inward = -smoothed_vertex_normals(scan.vertices_mm, scan.faces)
    mesh = trimesh.Trimesh(designed.vertices_mm, designed.faces, process=False)
    with np.errstate(divide="ignore", invalid="ignore"):  # degenerate faces among the tet boundary's
        locations, ray, face = mesh.ray.intersects_location(scan.vertices_mm, inward, multiple_hits=True)
    depth = np.full(scan.n_vertices, np.inf)
    exit_label = np.full(scan.n_vertices, -1)
    if len(ray):
        locations = np.asarray(locations).reshape(-1, 3)
        along = np.einsum("ij,ij->i", locations - scan.vertices_mm[ray], inward[ray])
        leaving = np.einsum("ij,ij->i", mesh.face_normals[face], inward[ray]) > 0
        keep = np.flatnonzero((along > 0) & (along < MAX_HEAD_DEPTH_MM) & leaving)
        order = keep[np.lexsort((along[keep], ray[keep]))]
        first = order[np.r_[True, np.diff(ray[order]) != 0]] if len(order) else order
        depth[ray[first]] = along[first]
        exit_label[ray[first]] = designed.labels[face[first]]
    hit = exit_label == INNER
    if head is not None:
        # The design never thickens the skin: its inner side lies between the face and the head, to the
        # mesher's envelope. The filled field is the design's move from the head, small and smooth.
        head_depth = np.einsum("ij,ij->i", head - scan.vertices_mm, inward)
        hit &= depth <= head_depth + tolerances.SCAN_FACE_ENVELOPE_MM
    if not hit.any():
        raise InputError(
            "designed skin: its inner side lies under none of the scan (is the scan the "
            "bundle's this skin was designed from?)"
        )
    outer_normals, _ = face_normals(scan.vertices_mm, scan.faces)
    base = scan.vertices_mm if head is None else head
    field = depth if head is None else depth - head_depth  # along the inward normal from `base`
    patch = trimesh.Trimesh(designed.vertices_mm, designed.faces[designed.labels == INNER], process=False)
    snapped = np.zeros(scan.n_vertices, dtype=bool)
    closest = np.zeros_like(scan.vertices_mm)
    for round_ in range(tolerances.SCAN_FACE_FILL_ROUNDS):
        if not hit.all():
            field[~hit] = _harmonic_fill(field, hit, scan.faces)
        inner = base + field[:, None] * inward
        if round_ == 0 and not hit.all():
            # A filled vertex just past the designed inner side's border goes onto it.
            missed = np.flatnonzero(~hit)
            closest[missed], distance, _ = trimesh.proximity.closest_point(patch, inner[missed])
            snapped[missed] = distance <= tolerances.SCAN_FACE_SNAP_MM
        inner[snapped] = closest[snapped]
        inner_normals, _ = face_normals(inner, scan.faces)
        folded = np.einsum("ij,ij->i", outer_normals, inner_normals) <= 0
        folded_vertices = np.unique(scan.faces[folded])
        if not (hit | snapped)[folded_vertices].any():
            break
        hit[folded_vertices] = snapped[folded_vertices] = False
    return inner, hit | snapped


def _harmonic_fill(values: np.ndarray, known: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """The unknown entries of a per-vertex field, each the mean of its neighbours' (a discrete harmonic
    extension of the known ones over the surface's edges); a piece with no known vertex gets their mean."""
    adjacency = vertex_adjacency(faces, len(values))
    unknown = np.flatnonzero(~known)
    known_ids = np.flatnonzero(known)
    degree = np.asarray(adjacency.sum(axis=1)).ravel()
    # Unknown pieces cut off from every known vertex (an island of the scan) would make the system
    # singular: they take the known mean.
    sub = adjacency[unknown][:, unknown]
    pieces, label = connected_components(sub, directed=False)
    reaches = np.zeros(pieces, dtype=bool)
    touching = np.asarray(adjacency[unknown][:, known_ids].sum(axis=1)).ravel() > 0
    reaches[np.unique(label[touching])] = True
    result = np.full(len(unknown), float(values[known].mean()))
    solve = reaches[label]
    if solve.any():
        rows = unknown[solve]
        system = sp.diags(degree[rows]) - adjacency[rows][:, rows]
        rhs = adjacency[rows][:, known_ids] @ values[known_ids]
        result[solve] = spsolve(system.tocsc(), rhs)
    return result


def _max_distance_mm(
    skin: SkinSurface, n_scan: int, hit: np.ndarray, vertices_mm: np.ndarray, patch: np.ndarray
) -> float:
    """Largest distance (mm) of the cast skin's projected inner vertices (one per scan vertex whose
    line met the designed inner side; a core's apex, behind it, is not one) from that side."""
    used = np.unique(skin.faces[skin.labels == INNER])
    used = used[(used >= n_scan) & (used < 2 * n_scan)]
    used = used[hit[used - n_scan]]
    if not len(used):
        return 0.0
    mesh = trimesh.Trimesh(vertices_mm, patch, process=False)
    return float(trimesh.proximity.closest_point(mesh, skin.vertices_mm[used])[1].max())
