"""Peeling the skin off the core: per undercut region, how far the skin must stretch, against its silicone.

The outer parts come off rigidly; the core is left inside the cast skin and the flexible skin is peeled
off it (paper Sec. 8), so the core's undercuts decide not whether the mold opens but whether the skin
survives it. An undercut region is a connected set of the skin's faces on the core whose outward normal
opposes the core's pull d by more than the draft tolerance: there the core moves into the silicone and
the skin must stretch out of its way.

Each region is measured in its projection onto the plane across d, the plane the skin must be pushed
aside in. With A the projected region's area and P the length of all its outlines:

* `depth_mm` = 2 A / P, the mean width of the band the core's undercut sweeps through the skin: the
  distance the skin's lip must move sideways to clear it (exact for an annulus, b - a, and for a long
  strip).
* `strain`: where the projection has a hole (the lip is a closed loop of skin around the core, as round
  a knob on a neck, a nostril, the mouth), the loop must widen from the hole's outline to the outer
  one: strain = P_outer / P_hole - 1 (b / a - 1 for a knob of radius b on a neck of radius a). Where
  the lip is open (an eyelid fold, a lip's edge), a length l of it bulges out by the depth h at its
  middle, held at its ends: strain = sqrt(1 + (2 h / l)^2) - 1, with l = P / 2 - h.

A region peels when its strain is at most the silicone's elongation at break divided by
`PEEL_SAFETY_FACTOR`. These are estimates from the geometry (no FEM): they rank the regions and flag the
ones to look at; where one does not peel the core is split there (core_split.py) and `mold.json` says so.
"""

from __future__ import annotations

from typing import Any

import manifold3d as m3d
import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from . import tolerances
from .visibility import frame_along


def core_skin_faces(
    core: m3d.Manifold, cavity_run_id: int, n_skin_faces: int, skin_areas_mm2: np.ndarray | None = None
) -> np.ndarray:
    """(m,) bool over the skin's faces: those that lie on the core, by provenance; with the skin's face
    areas, only those of which more than half lies on it (a cut across a face leaves a strip of it on
    the other side, which holds nothing)."""
    mesh = core.to_mesh64()
    run_index = np.asarray(mesh.run_index).astype(np.int64) // 3
    face_id = np.asarray(mesh.face_id).astype(np.int64)
    on_core = np.zeros(n_skin_faces)
    tri = np.asarray(mesh.vert_properties)[:, :3][np.asarray(mesh.tri_verts).astype(np.int64)]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    for run, original in enumerate(np.asarray(mesh.run_original_id)):
        if original == cavity_run_id:
            rows = slice(run_index[run], run_index[run + 1])
            np.add.at(on_core, face_id[rows], area[rows] if skin_areas_mm2 is not None else 1.0)
    if skin_areas_mm2 is None:
        return on_core > 0
    return on_core > 0.5 * np.asarray(skin_areas_mm2)


def peel_table(
    vertices_mm: np.ndarray,
    faces: np.ndarray,
    on_core: np.ndarray,
    pull: np.ndarray,
    elongation_at_break: float,
    draft_tolerance_deg: float = tolerances.DRAFT_TOLERANCE_DEG,
) -> dict[str, Any]:
    """The core's undercut regions and whether the skin peels over each (see the module docstring).

    vertices_mm: (n, 3) mm; faces: (m, 3) outward skin triangles; on_core: (m,) bool; pull: (3,) the
    core's pull direction. Returns the table (`regions`, largest strain first) and its summary.
    """
    pull = np.asarray(pull, dtype=float) / np.linalg.norm(pull)
    judged, small, undercut_area = judged_regions(
        vertices_mm, faces, on_core, pull, elongation_at_break, draft_tolerance_deg
    )
    regions = [region for region, _ in judged]
    allowed = elongation_at_break / tolerances.PEEL_SAFETY_FACTOR
    return {
        "pull_direction": pull.tolist(),
        "elongation_at_break": float(elongation_at_break),
        "safety_factor": tolerances.PEEL_SAFETY_FACTOR,
        "allowed_strain": float(allowed),
        "regions": regions,
        "small_regions_not_judged": small,
        "undercut_area_mm2": undercut_area,
        "max_strain": max((region["strain"] for region in regions), default=0.0),
        "skin_peels_off": all(region["peels"] for region in regions),
        "core_split": False,
        "splits": [],
        "note": "strain estimated from the geometry of each undercut region (no FEM); where a region does "
        "not peel the core is split there (core_split.py, `splits`) into pieces that come out "
        "rigidly; a region no straight pull frees stays, and needs a silicone that stretches further",
    }


def judged_regions(
    vertices_mm: np.ndarray,
    faces: np.ndarray,
    on_core: np.ndarray,
    pull: np.ndarray,
    elongation_at_break: float,
    draft_tolerance_deg: float = tolerances.DRAFT_TOLERANCE_DEG,
) -> tuple[list[tuple[dict[str, Any], np.ndarray]], int, float]:
    """The core's undercut regions, largest strain first, each as (figures, rows of `faces`); the count
    of regions too small to judge; the undercut area (mm²)."""
    vertices = np.asarray(vertices_mm, dtype=float)
    faces = np.asarray(faces, dtype=np.int64)
    tri = vertices[faces]
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area = 0.5 * np.linalg.norm(cross, axis=1)
    normal = cross / np.maximum(2 * area, 1e-300)[:, None]
    pull = np.asarray(pull, dtype=float) / np.linalg.norm(pull)
    # The core's face there is the skin's reversed: it opposes the pull where the skin's normal does.
    undercut = _without_pinholes(faces, on_core & (normal @ pull < -np.sin(np.radians(draft_tolerance_deg))))
    allowed = elongation_at_break / tolerances.PEEL_SAFETY_FACTOR
    regions, small = [], 0
    for rows in _regions(faces, undercut):
        if area[rows].sum() < tolerances.PEEL_MIN_AREA_MM2:
            small += 1
            continue
        region = _measure(vertices, faces[rows], pull)
        centroid = tri[rows].mean(axis=1).T @ area[rows] / area[rows].sum()
        region.update(area_mm2=float(area[rows].sum()), faces=int(len(rows)), centroid_mm=centroid.tolist())
        region["peels"] = bool(region["strain"] <= allowed)
        regions.append((region, rows))
    regions.sort(key=lambda pair: -pair[0]["strain"])
    return regions, small, float(area[undercut].sum())


def _face_pairs(faces: np.ndarray) -> np.ndarray:
    """(k, 2): the faces on either side of each edge of a closed 2-manifold surface."""
    edges = np.sort(faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    order = np.lexsort((edges[:, 1], edges[:, 0]))
    owner = order // 3
    return owner.reshape(-1, 2)


def _without_pinholes(faces: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """`mask` with every island of at most PEEL_PINHOLE_FACES other faces inside it filled.

    A face that opposes the pull a hair less than its neighbours leaves a hole in the region; in
    projection a hole reads as a closed lip round a neck of the core, and a one-face hole gave a
    strain of 4 on the demo skin where the region is an open fold.
    """
    pairs = _face_pairs(faces)
    other = ~mask
    inside = other[pairs[:, 0]] & other[pairs[:, 1]]
    graph = sp.coo_matrix(
        (np.ones(int(inside.sum())), (pairs[inside, 0], pairs[inside, 1])), shape=(len(faces), len(faces))
    )
    _, label = connected_components(graph, directed=False)
    # A component of the other faces is bounded by the mask all round (else it would reach further).
    sizes = np.bincount(label[other], minlength=label.max() + 1)
    return mask | (other & (sizes[label] <= tolerances.PEEL_PINHOLE_FACES))


def _regions(faces: np.ndarray, mask: np.ndarray) -> list[np.ndarray]:
    """Rows of `mask` grouped into edge-connected regions."""
    rows = np.flatnonzero(mask)
    if len(rows) == 0:
        return []
    edges = np.sort(faces[rows][:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    owner = np.repeat(np.arange(len(rows)), 3)
    _, edge_id = np.unique(edges, axis=0, return_inverse=True)
    # Faces sharing an edge: each edge joins its owners through an edge node of a bipartite graph.
    graph = sp.coo_matrix(
        (np.ones(len(owner)), (owner, len(rows) + edge_id.ravel())),
        shape=(len(rows) + edge_id.max() + 1,) * 2,
    )
    _, label = connected_components(graph, directed=False)
    label = label[: len(rows)]
    return [rows[label == k] for k in np.unique(label)]


def _measure(vertices: np.ndarray, faces: np.ndarray, pull: np.ndarray) -> dict[str, Any]:
    """Depth and strain of one region from its projection across the pull."""
    frame = frame_along(pull)
    flat = (vertices @ frame[:2].T)[faces]  # (k, 3, 2)
    signed = 0.5 * (
        (flat[:, 1, 0] - flat[:, 0, 0]) * (flat[:, 2, 1] - flat[:, 0, 1])
        - (flat[:, 2, 0] - flat[:, 0, 0]) * (flat[:, 1, 1] - flat[:, 0, 1])
    )
    flat[signed < 0] = flat[signed < 0][:, ::-1]  # every triangle counter-clockwise for the union
    keep = np.abs(signed) > 1e-12
    shadow = m3d.CrossSection.batch_boolean(
        [m3d.CrossSection([t.tolist()]) for t in flat[keep]], m3d.OpType.Add
    )
    contours = [np.asarray(c) for c in shadow.to_polygons() if len(c) >= 3]
    projected_area = float(shadow.area())
    perimeters = [float(np.linalg.norm(c - np.roll(c, 1, axis=0), axis=1).sum()) for c in contours]
    areas = [_signed_area(c) for c in contours]
    total = sum(perimeters)
    depth = 2 * projected_area / total if total > 0 else 0.0
    holes = [p for p, a in zip(perimeters, areas, strict=True) if a < 0]
    outers = [p for p, a in zip(perimeters, areas, strict=True) if a > 0]
    if holes:
        strain = max(outers) / max(holes) - 1.0
    else:
        length = max(total / 2 - depth, depth)
        strain = float(np.sqrt(1.0 + (2 * depth / length) ** 2) - 1.0)
    return {
        "depth_mm": float(depth),
        "strain": float(max(strain, 0.0)),
        "closed_lip": bool(holes),
        "projected_area_mm2": projected_area,
    }


def _signed_area(contour: np.ndarray) -> float:
    x, y = contour[:, 0], contour[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y))
