"""Triangle-surface tools for the skin pipeline: loading, boundary loops, checks and the inward offset.

The neutral face scan is an open, oriented, manifold triangle surface whose vertex order carries the
dense correspondence with every expression, so it is loaded without merging or reordering. This module
finds its boundary loops (outer rim, eye and mouth openings), rejects surfaces the mesher cannot use
(non-manifold edges, inconsistent winding, degenerate or self-intersecting triangles), and builds a
synthetic head surface by offsetting the face inward along smoothed vertex normals (paper Sec. 3/9: the
gap between the neutral surface and the head defines the skin).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import rtree
import scipy.sparse as sp
import trimesh
from scipy.spatial import cKDTree

from worker.engine.errors import InputError
from worker.engine.paths import error_reason

from . import tolerances as tol


@dataclass(frozen=True)
class Surface:
    """A triangle surface. vertices_mm: (n, 3) float64 mm; faces: (m, 3) int64, counter-clockwise seen
    from outside (normals point out of the skin)."""

    vertices_mm: np.ndarray
    faces: np.ndarray

    @property
    def n_vertices(self) -> int:
        return int(self.vertices_mm.shape[0])


def load_surface(path: str | Path) -> Surface:
    """Read a triangle surface (OBJ, PLY, STL, OFF) keeping its vertex order exactly.

    Raises InputError naming the file when it cannot be read or holds no triangles.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path.name}: file not found")
    fast = _read_simple_obj(path) if path.suffix.lower() == ".obj" else None
    if fast is not None:
        return fast
    try:
        mesh = trimesh.load(path, process=False, maintain_order=True, force="mesh")
    except Exception as error:  # trimesh raises many types for unreadable files
        raise InputError(f"{path.name}: cannot read surface ({error_reason(error, path)})") from error
    vertices = np.asarray(mesh.vertices, dtype=np.float64)
    faces = np.asarray(mesh.faces, dtype=np.int64)
    if faces.ndim != 2 or faces.shape[0] == 0 or faces.shape[1] != 3:
        raise InputError(f"{path.name}: no triangles found")
    if not np.all(np.isfinite(vertices)):
        raise InputError(f"{path.name}: vertex coordinates are not finite")
    return Surface(vertices, faces)


def _read_simple_obj(path: Path) -> Surface | None:
    """Fast path for OBJ files holding only `v x y z` and triangle `f i j k` lines (the scan format;
    trimesh takes ~20x longer). Returns None for anything else, which then goes through trimesh."""
    try:
        lines = path.read_text().splitlines()
    except (OSError, UnicodeDecodeError):
        return None
    vertex_lines = [line[2:] for line in lines if line.startswith("v ")]
    face_lines = [line[2:] for line in lines if line.startswith("f ")]
    if not face_lines or any("/" in line for line in face_lines[:1]):
        return None
    try:
        vertices = np.array(" ".join(vertex_lines).split(), dtype=np.float64)
        faces = np.array(" ".join(face_lines).split(), dtype=np.int64)
    except ValueError:
        return None
    if vertices.size != 3 * len(vertex_lines) or faces.size != 3 * len(face_lines):
        return None  # polygons, vertex colours or texture indices: let trimesh handle it
    vertices, faces = vertices.reshape(-1, 3), faces.reshape(-1, 3) - 1
    if faces.min() < 0 or faces.max() >= len(vertices):
        raise InputError(f"{path.name}: face indices out of range")
    if not np.all(np.isfinite(vertices)):
        raise InputError(f"{path.name}: vertex coordinates are not finite")
    return Surface(vertices, faces)


def save_surface(path: str | Path, vertices_mm: np.ndarray, faces: np.ndarray) -> None:
    """Write a surface as OBJ or PLY (by suffix), keeping vertex order."""
    mesh = trimesh.Trimesh(np.asarray(vertices_mm), np.asarray(faces), process=False)
    mesh.export(str(path))


def vertex_adjacency(faces: np.ndarray, n_vertices: int) -> sp.csr_matrix:
    """Symmetric 0/1 vertex adjacency (n, n) of a triangle list."""
    i = faces[:, [0, 1, 2, 1, 2, 0]].ravel()
    j = faces[:, [1, 2, 0, 0, 1, 2]].ravel()
    adjacency = sp.coo_matrix((np.ones(i.size), (i, j)), shape=(n_vertices, n_vertices)).tocsr()
    adjacency.data[:] = 1.0
    return adjacency


def smooth_vertex_field(values: np.ndarray, faces: np.ndarray, iterations: int) -> np.ndarray:
    """Uniform-Laplacian smoothing of a per-vertex field (n,) or (n, k): each pass replaces a value by
    the mean of itself and its neighbours."""
    adjacency = vertex_adjacency(faces, values.shape[0])
    degree = np.asarray(adjacency.sum(axis=1)).ravel() + 1.0
    field = np.array(values, dtype=np.float64)
    for _ in range(iterations):
        field = (field + adjacency @ field) / (degree if field.ndim == 1 else degree[:, None])
    return field


def face_normals(vertices_mm: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit face normals (m, 3) and face areas (m,) in mm²."""
    cross = np.cross(
        vertices_mm[faces[:, 1]] - vertices_mm[faces[:, 0]],
        vertices_mm[faces[:, 2]] - vertices_mm[faces[:, 0]],
    )
    double_area = np.linalg.norm(cross, axis=1)
    return cross / np.maximum(double_area, 1e-300)[:, None], 0.5 * double_area


def vertex_normals(vertices_mm: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Unit vertex normals (n, 3): the area-weighted normals of each vertex's own faces (not smoothed,
    so the two sides of a slit keep opposite normals)."""
    normals, areas = face_normals(vertices_mm, faces)
    summed = np.zeros_like(vertices_mm, dtype=np.float64)
    for corner in range(3):
        np.add.at(summed, faces[:, corner], normals * areas[:, None])
    return summed / np.maximum(np.linalg.norm(summed, axis=1), 1e-300)[:, None]


def smoothed_vertex_normals(
    vertices_mm: np.ndarray, faces: np.ndarray, radius_mm: float = tol.NORMAL_SMOOTHING_RADIUS_MM
) -> np.ndarray:
    """Vertex normals (n, 3) averaged over a Gaussian neighbourhood of `radius_mm` (σ) in space.

    Each vertex gets the area-weighted sum of face normals within 3σ, weighted by exp(-d²/2σ²), then
    normalized. The kernel works in millimetres, not mesh rings, so the result does not depend on the
    mesh resolution (the face is 20x denser at the mouth corners), and the field varies slowly enough
    that offsetting along it behaves like a local translation: small folds (eyelid margins, lip line)
    move as a whole instead of folding onto themselves.
    """
    cross = np.cross(
        vertices_mm[faces[:, 1]] - vertices_mm[faces[:, 0]],
        vertices_mm[faces[:, 2]] - vertices_mm[faces[:, 0]],
    )
    centroids = vertices_mm[faces].mean(axis=1)
    distances = cKDTree(vertices_mm).sparse_distance_matrix(
        cKDTree(centroids), 3.0 * radius_mm, output_type="coo_matrix"
    )
    weights = sp.csr_matrix(
        (np.exp(-(distances.data**2) / (2.0 * radius_mm**2)), (distances.row, distances.col)),
        shape=(len(vertices_mm), len(faces)),
    )
    normals = weights @ cross
    # A vertex farther than 3σ from every face centroid (never on a real surface) keeps its own normal.
    lonely = np.linalg.norm(normals, axis=1) == 0
    if np.any(lonely):
        own = np.zeros_like(vertices_mm)
        for k in range(3):
            np.add.at(own, faces[:, k], cross)
        normals[lonely] = own[lonely]
    return normals / np.maximum(np.linalg.norm(normals, axis=1), 1e-300)[:, None]


def offset_inward(
    surface: Surface, thickness_mm: np.ndarray | float, radius_mm: float = tol.NORMAL_SMOOTHING_RADIUS_MM
) -> np.ndarray:
    """Inner surface vertices (n, 3) mm: each vertex moved by thickness_mm (scalar or (n,)) against the
    smoothed outward normal. The inner surface shares the outer's faces (same topology)."""
    thickness = np.broadcast_to(np.asarray(thickness_mm, dtype=np.float64), (surface.n_vertices,))
    normals = smoothed_vertex_normals(surface.vertices_mm, surface.faces, radius_mm)
    return surface.vertices_mm - thickness[:, None] * normals


def boundary_loops(faces: np.ndarray) -> list[np.ndarray]:
    """Closed boundary loops of an oriented manifold surface, each an ordered vertex array following the
    faces' edge direction (the surface lies to the left walking along it, seen from outside).

    Raises InputError when a boundary vertex is shared by two boundary edges in the same direction
    (a non-manifold "bow-tie" vertex), where loops are ambiguous.
    """
    directed = faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
    key = np.minimum(directed[:, 0], directed[:, 1]) * (faces.max() + 1) + np.maximum(
        directed[:, 0], directed[:, 1]
    )
    _, inverse, counts = np.unique(key, return_inverse=True, return_counts=True)
    boundary = directed[counts[inverse] == 1]
    successor: dict[int, int] = {}
    for a, b in boundary:
        if int(a) in successor:
            raise InputError(f"surface has a non-manifold boundary vertex {int(a)}")
        successor[int(a)] = int(b)
    loops: list[np.ndarray] = []
    visited: set[int] = set()
    for start in successor:
        if start in visited:
            continue
        loop = [start]
        visited.add(start)
        current = successor[start]
        while current != start:
            if current in visited or current not in successor:
                raise InputError(f"surface boundary does not close into loops near vertex {current}")
            loop.append(current)
            visited.add(current)
            current = successor[current]
        loops.append(np.array(loop, dtype=np.int64))
    loops.sort(key=len, reverse=True)
    return loops


def check_manifold(surface: Surface, name: str) -> None:
    """Raise InputError (naming `name`) unless every edge has one or two faces, the two faces of an
    interior edge traverse it in opposite directions, and no face is degenerate."""
    faces = surface.faces
    if faces.min() < 0 or faces.max() >= surface.n_vertices:
        raise InputError(f"{name}: face indices out of range")
    if np.any((faces[:, 0] == faces[:, 1]) | (faces[:, 1] == faces[:, 2]) | (faces[:, 0] == faces[:, 2])):
        raise InputError(f"{name}: faces with repeated vertices")
    directed = faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
    n = surface.n_vertices
    undirected = np.minimum(directed[:, 0], directed[:, 1]) * n + np.maximum(directed[:, 0], directed[:, 1])
    _, counts = np.unique(undirected, return_counts=True)
    if counts.max() > 2:
        raise InputError(
            f"{name}: non-manifold surface ({int(np.sum(counts > 2))} edges shared by "
            "more than two triangles)"
        )
    _, directed_counts = np.unique(directed[:, 0] * n + directed[:, 1], return_counts=True)
    if directed_counts.max() > 1:
        raise InputError(
            f"{name}: inconsistently oriented triangles ({int(np.sum(directed_counts > 1))} "
            "edges traversed twice in the same direction)"
        )
    _, areas = face_normals(surface.vertices_mm, faces)
    if np.any(areas <= tol.DEGENERATE_AREA_FRACTION * np.median(areas)):
        raise InputError(
            f"{name}: {int(np.sum(areas <= tol.DEGENERATE_AREA_FRACTION * np.median(areas)))} "
            "degenerate (zero-area) triangles"
        )


def self_intersecting_pairs(vertices_mm: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Pairs (k, 2) of triangles that cross each other, over triangle pairs sharing no vertex.

    Broad phase: an R-tree of triangle bounding boxes. Narrow phase: each edge of one triangle against
    the other triangle (Möller–Trumbore), so crossing triangles are found in general position. Pairs that
    share a vertex are adjacent in the mesh and are skipped (folds there show up as flipped normals).
    """
    triangles = vertices_mm[faces]
    mins, maxs = triangles.min(axis=1), triangles.max(axis=1)
    pad = 1e-9 * float(np.ptp(vertices_mm, axis=0).max())
    properties = rtree.index.Property()
    properties.dimension = 3
    tree = rtree.index.Index((np.arange(len(faces)), mins - pad, maxs + pad), properties=properties)
    ids, counts = tree.intersection_v(mins - pad, maxs + pad)
    first = np.repeat(np.arange(len(faces)), counts.astype(np.int64))
    second = ids.astype(np.int64)
    keep = first < second
    first, second = first[keep], second[keep]
    shares = (faces[first][:, :, None] == faces[second][:, None, :]).any(axis=(1, 2))
    first, second = first[~shares], second[~shares]
    if first.size == 0:
        return np.zeros((0, 2), dtype=np.int64)
    hit = np.zeros(first.size, dtype=bool)
    for a, b in ((first, second), (second, first)):
        for k in range(3):
            p = triangles[a, k]
            q = triangles[a, (k + 1) % 3]
            hit |= _segment_hits_triangle(p, q, triangles[b])
    return np.stack([first[hit], second[hit]], axis=1)


def _segment_hits_triangle(p: np.ndarray, q: np.ndarray, tri: np.ndarray) -> np.ndarray:
    """Vectorized strict segment-triangle crossing test: p, q (k, 3); tri (k, 3, 3)."""
    eps = tol.INTERSECTION_EPS
    d = q - p
    e1 = tri[:, 1] - tri[:, 0]
    e2 = tri[:, 2] - tri[:, 0]
    h = np.cross(d, e2)
    det = np.einsum("ij,ij->i", e1, h)
    scale = np.linalg.norm(d, axis=1) * np.linalg.norm(e1, axis=1) * np.linalg.norm(e2, axis=1)
    valid = np.abs(det) > 1e-12 * scale
    inv = np.where(valid, 1.0 / np.where(valid, det, 1.0), 0.0)
    s = p - tri[:, 0]
    u = inv * np.einsum("ij,ij->i", s, h)
    qv = np.cross(s, e1)
    v = inv * np.einsum("ij,ij->i", d, qv)
    t = inv * np.einsum("ij,ij->i", e2, qv)
    return valid & (u > eps) & (v > eps) & (u + v < 1 - eps) & (t > eps) & (t < 1 - eps)


def check_no_self_intersections(surface: Surface, name: str) -> None:
    """Raise InputError (naming `name`) when triangles of the surface cross each other."""
    pairs = self_intersecting_pairs(surface.vertices_mm, surface.faces)
    if len(pairs):
        where = surface.vertices_mm[surface.faces[pairs[0, 0]]].mean(axis=0)
        raise InputError(
            f"{name}: self-intersecting surface ({len(np.unique(pairs))} triangles cross, "
            f"e.g. near ({where[0]:.1f}, {where[1]:.1f}, {where[2]:.1f}) mm)"
        )
