"""The skin as a closed surface: from a tetrahedral skin mesh to a watertight, labelled STL.

The boundary of a tet mesh is every triangle used by exactly one tet, oriented away from the tet's
fourth vertex (outward). Each triangle is labelled outer (all three nodes tagged outer: the face),
inner (all three tagged inner: the side against the head) or rim (the closing surfaces along the
border and the eye and mouth openings). A skin that is not a closed, consistently oriented 2-manifold
with positive volume cannot be cast and is refused with an `InputError` saying what is wrong.

A coarse mesher may close a narrow slit (the lips) so that two sheets of the boundary touch along an
edge or at a vertex: the tets there meet only at that edge, and the boundary is not a 2-manifold.
Such pinches are opened: each sheet gets its own copy of the shared nodes, moved into its own side
by `PINCH_OPEN_MM`, so the cavity is a manifold and the mold reaches into the slit (the cast skin's
lips must come apart anyway). A skin that then falls apart into pieces is refused.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import scipy.sparse as sp
import trimesh
from scipy.sparse.csgraph import connected_components

from worker.engine.errors import InputError

from .tolerances import PINCH_OPEN_MM

OUTER, INNER, RIM = 0, 1, 2
LABEL_NAMES = {OUTER: "outer", INNER: "inner", RIM: "rim"}


@dataclass(frozen=True)
class SkinSurface:
    """Closed skin surface: vertices (n, 3) mm, faces (m, 3) outward, labels (m,) OUTER/INNER/RIM."""

    vertices_mm: np.ndarray
    faces: np.ndarray
    labels: np.ndarray
    opened_pinch_vertices: int = 0  # node copies made where the tet mesh's boundary touched itself

    def volume_mm3(self) -> float:
        """Enclosed volume by the divergence theorem (positive for outward orientation)."""
        tri = self.vertices_mm[self.faces]
        return float(np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum() / 6.0)

    def face_normals(self) -> tuple[np.ndarray, np.ndarray]:
        """Unit outward normals (m, 3) and areas (m,) mm^2."""
        tri = self.vertices_mm[self.faces]
        cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        length = np.linalg.norm(cross, axis=1)
        return cross / np.maximum(length, 1e-300)[:, None], 0.5 * length


def vertex_normals(vertices_mm: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(n, 3) unit area-weighted outward normals of a surface's vertices (zero for a vertex of no face)."""
    vertices = np.asarray(vertices_mm, dtype=float)
    faces = np.asarray(faces)
    tri = vertices[faces]
    weighted = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    normals = np.zeros_like(vertices)
    for k in range(3):
        np.add.at(normals, faces[:, k], weighted)
    return normals / np.maximum(np.linalg.norm(normals, axis=1), 1e-300)[:, None]


def tet_volumes_mm3(points_mm: np.ndarray, tets: np.ndarray) -> np.ndarray:
    """Signed volume of each tet, (m,) mm^3."""
    p = np.asarray(points_mm, dtype=float)[np.asarray(tets)]
    return np.einsum("ij,ij->i", p[:, 1] - p[:, 0], np.cross(p[:, 2] - p[:, 0], p[:, 3] - p[:, 0])) / 6.0


def skin_surface_from_tets(
    points_mm: np.ndarray,
    tets: np.ndarray,
    node_tags: dict[str, np.ndarray] | None = None,
) -> SkinSurface:
    """Boundary surface of a tet mesh, outward, labelled by node tags ("outer", "inner" node ids)."""
    points = np.asarray(points_mm, dtype=float)
    tets = np.asarray(tets, dtype=np.int64)
    if tets.ndim != 2 or tets.shape[1] != 4 or len(tets) == 0:
        raise InputError("skin mesh: expected (m, 4) tetrahedra")
    # Each tet's four faces, each listed with the vertex opposite to it.
    local = np.array([[1, 2, 3, 0], [0, 3, 2, 1], [0, 1, 3, 2], [0, 2, 1, 3]])
    faces = tets[:, local[:, :3]].reshape(-1, 3)
    opposite = tets[:, local[:, 3]].reshape(-1)
    key = np.sort(faces, axis=1)
    _, inverse, counts = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    if counts.max() > 2:
        raise InputError(f"skin mesh: {int((counts > 2).sum())} triangles are shared by more than two tets")
    boundary = counts[inverse.ravel()] == 1
    faces, opposite = faces[boundary], opposite[boundary]
    owner = np.flatnonzero(boundary) // 4  # the tet each boundary triangle belongs to
    # Orient away from the opposite vertex (outward), whatever the tets' own orientation.
    tri = points[faces]
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    inward = np.einsum("ij,ij->i", normal, points[opposite] - tri[:, 0]) > 0
    faces[inward] = faces[inward][:, [0, 2, 1]]
    labels = np.full(len(faces), RIM, dtype=np.int8)
    if node_tags:
        for name, label in (("outer", OUTER), ("inner", INNER)):
            if name in node_tags:
                tagged = np.zeros(len(points), dtype=bool)
                tagged[np.asarray(node_tags[name], dtype=np.int64)] = True
                labels[tagged[faces].all(axis=1)] = label
    points, faces, opened = _open_pinches(points, tets, faces, owner)
    used, compact = np.unique(faces, return_inverse=True)
    compact = compact.reshape(-1, 3)
    skin = SkinSurface(points[used], compact, labels, opened)
    check_watertight(skin)
    pieces = _count_pieces(compact, len(used))
    if pieces > 1:
        raise InputError(
            f"skin mesh is in {pieces} pieces (its tets meet only along edges or at points); "
            "a skin must be one piece"
        )
    return skin


def _open_pinches(
    points: np.ndarray, tets: np.ndarray, faces: np.ndarray, owner: np.ndarray
) -> tuple[np.ndarray, np.ndarray, int]:
    """Split the boundary where it touches itself; returns (points, faces, node copies made).

    Corners (triangle, vertex) of the boundary are joined across every edge the two triangles share
    within one fan of tets; a node whose corners fall into several groups is a pinch, and each group
    gets its own copy of it, moved by PINCH_OPEN_MM against the group's mean outward normal.
    """
    m = len(faces)
    parent = np.arange(3 * m)

    def find(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    def join(f1: int, f2: int, v: int, w: int) -> None:
        for node in (v, w):
            a = find(3 * f1 + int(np.flatnonzero(faces[f1] == node)[0]))
            b = find(3 * f2 + int(np.flatnonzero(faces[f2] == node)[0]))
            parent[a] = b

    edges = np.sort(faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 3, 2), axis=2).reshape(-1, 2)
    order = np.lexsort((edges[:, 1], edges[:, 0]))
    sorted_edges = edges[order]
    starts = np.flatnonzero(np.r_[True, (np.diff(sorted_edges, axis=0) != 0).any(axis=1)])
    ends = np.r_[starts[1:], len(order)]
    for start, end in zip(starts, ends, strict=True):
        rows = order[start:end] // 3
        v, w = (int(x) for x in sorted_edges[start])
        if end - start == 2:
            join(int(rows[0]), int(rows[1]), v, w)
        elif end - start > 2:
            for pair in _pairs_by_tet_fan(tets, v, w, rows, owner):
                join(pair[0], pair[1], v, w)
    roots = np.array([find(i) for i in range(3 * m)])
    corner_node = faces.reshape(-1)
    groups = np.unique(np.stack([corner_node, roots], axis=1), axis=0)
    node_ids, groups_per_node = np.unique(groups[:, 0], return_counts=True)
    pinched = set(node_ids[groups_per_node > 1].tolist())
    if not pinched:
        return points, faces, 0
    faces = faces.copy()
    new_points = [points]
    tri = points[faces]
    weighted_normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])  # area-weighted
    next_id = len(points)
    for node, root in groups:
        if node not in pinched:
            continue
        corners = np.flatnonzero((corner_node == node) & (roots == root))
        direction = weighted_normal[corners // 3].sum(axis=0)
        direction /= max(np.linalg.norm(direction), 1e-300)
        new_points.append((points[node] - PINCH_OPEN_MM * direction)[None, :])
        faces.reshape(-1)[corners] = next_id
        next_id += 1
    return np.vstack(new_points), faces, next_id - len(points)


def _pairs_by_tet_fan(
    tets: np.ndarray, v: int, w: int, rows: np.ndarray, owner: np.ndarray
) -> list[tuple[int, int]]:
    """Pair the boundary triangles on edge (v, w) that bound the same fan of face-adjacent tets."""
    around = np.flatnonzero((tets == v).any(axis=1) & (tets == w).any(axis=1))
    fan = {int(t): int(t) for t in around}

    def root(t: int) -> int:
        while fan[t] != t:
            t = fan[t]
        return t

    # Tets around the edge that share a third node share a face through the edge: same fan.
    third: dict[int, int] = {}
    for t in around:
        for node in tets[t]:
            if node in (v, w):
                continue
            if int(node) in third:
                fan[root(int(t))] = root(third[int(node)])
            else:
                third[int(node)] = int(t)
    by_fan: dict[int, list[int]] = {}
    for row in rows:
        by_fan.setdefault(root(int(owner[row])), []).append(int(row))
    if any(len(members) != 2 for members in by_fan.values()):
        raise InputError(f"skin mesh: the boundary around nodes {v}-{w} cannot be split into sheets")
    return [(members[0], members[1]) for members in by_fan.values()]


def _count_pieces(faces: np.ndarray, n_vertices: int) -> int:
    """Connected pieces of a triangle surface (vertices joined by edges)."""
    edges = faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
    graph = sp.coo_matrix((np.ones(len(edges)), (edges[:, 0], edges[:, 1])), shape=(n_vertices, n_vertices))
    return int(connected_components(graph, directed=False)[0])


def check_watertight(skin: SkinSurface, name: str = "skin") -> None:
    """Raise InputError unless the surface is closed, manifold, consistently outward, positive volume."""
    faces = np.asarray(skin.faces)
    directed = faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
    undirected = np.sort(directed, axis=1)
    _, inverse, counts = np.unique(undirected, axis=0, return_inverse=True, return_counts=True)
    if (counts == 1).any():
        raise InputError(f"{name} is not watertight: {int((counts == 1).sum())} edges border a hole")
    if (counts > 2).any():
        raise InputError(
            f"{name} is not manifold: {int((counts > 2).sum())} edges are shared by 3+ triangles"
        )
    _, directed_counts = np.unique(directed, axis=0, return_counts=True)
    if (directed_counts > 1).any():
        raise InputError(
            f"{name} is not consistently oriented: {int((directed_counts > 1).sum())} edges "
            "are traversed twice in the same direction"
        )
    if not skin.volume_mm3() > 0:
        raise InputError(f"{name} encloses no positive volume (inside out?)")


def write_stl(path: str | Path, vertices_mm: np.ndarray, faces: np.ndarray) -> Path:
    """Binary STL (mm) of a triangle surface."""
    path = Path(path)
    trimesh.Trimesh(np.asarray(vertices_mm, float), np.asarray(faces), process=False).export(path)
    return path
