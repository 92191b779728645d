"""Conversions between triangle arrays and manifold3d solids, and the swept solids the mold is cut by.

manifold3d does the Booleans: its results are always closed oriented 2-manifolds, which is what a
printer needs. A sweep of a surface patch along a direction d is the region the patch passes through
when translated along d: the patch (reversed), its translated copy, and a wall along each boundary
edge. For a patch seen without occlusion along d (every triangle faces d) this is a valid solid.
"""

from __future__ import annotations

import manifold3d as m3d
import numpy as np

from worker.engine.errors import InputError


def to_manifold(vertices_mm: np.ndarray, faces: np.ndarray, what: str = "solid") -> m3d.Manifold:
    """A manifold3d solid from a closed outward triangle mesh; InputError if it is not one.

    Each triangle's face id is its index, so products of Booleans tell which input triangle each of
    their triangles came from (`run_id` names the input).
    """
    mesh = m3d.Mesh64(
        vert_properties=np.ascontiguousarray(vertices_mm, dtype=np.float64),
        tri_verts=np.ascontiguousarray(faces, dtype=np.uint64),
        face_id=np.arange(len(faces), dtype=np.uint64),
    )
    solid = m3d.Manifold(mesh)
    if solid.status() != m3d.Error.NoError or solid.is_empty():
        raise InputError(f"{what}: not a closed oriented 2-manifold ({solid.status().name})")
    return solid


def run_id(solid: m3d.Manifold) -> int:
    """The id manifold3d gave an input solid; its triangles carry it through every Boolean."""
    return int(np.asarray(solid.to_mesh64().run_original_id)[0])


def to_arrays(solid: m3d.Manifold) -> tuple[np.ndarray, np.ndarray]:
    """(vertices (n, 3) mm, faces (m, 3)) of a manifold3d solid."""
    mesh = solid.to_mesh64()
    return np.asarray(mesh.vert_properties)[:, :3].copy(), np.asarray(mesh.tri_verts).astype(np.int64)


def box(low: np.ndarray, high: np.ndarray) -> m3d.Manifold:
    """Axis-aligned box between two corners."""
    return m3d.Manifold.cube(list(map(float, np.asarray(high) - np.asarray(low)))).translate(
        list(map(float, low))
    )


def sweep(
    vertices_mm: np.ndarray, faces: np.ndarray, direction: np.ndarray, length_mm: float
) -> m3d.Manifold:
    """Solid swept by the patch `faces` (outward normals roughly along `direction`) over `length_mm`."""
    faces = np.asarray(faces, dtype=np.int64)
    used, local = np.unique(faces, return_inverse=True)
    local = local.reshape(-1, 3)
    base = np.asarray(vertices_mm, dtype=float)[used]
    top = base + length_mm * np.asarray(direction, dtype=float)
    n = len(base)
    # Boundary edges of the patch, in the patch's own winding.
    directed = local[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
    undirected = np.sort(directed, axis=1)
    _, inverse, counts = np.unique(undirected, axis=0, return_inverse=True, return_counts=True)
    border = directed[counts[inverse.ravel()] == 1]
    a, b = border[:, 0], border[:, 1]
    walls = np.concatenate([np.stack([a, b, b + n], axis=1), np.stack([a, b + n, a + n], axis=1)])
    triangles = np.concatenate([local[:, ::-1], local + n, walls])
    return to_manifold(np.vstack([base, top]), triangles, "sweep")


def prism_union(
    vertices_mm: np.ndarray, faces: np.ndarray, direction: np.ndarray, length_mm: float
) -> m3d.Manifold:
    """The same sweep as a union of one prism per triangle (robust where the patch self-occludes)."""
    vertices = np.asarray(vertices_mm, dtype=float)
    offset = length_mm * np.asarray(direction, dtype=float)
    prisms = []
    for triangle in np.asarray(faces):
        corners = vertices[triangle]
        prisms.append(m3d.Manifold.hull_points(np.vstack([corners, corners + offset]).tolist()))
    return m3d.Manifold.batch_boolean(prisms, m3d.OpType.Add)


def cylinder_between(
    start: np.ndarray, end: np.ndarray, radius_mm: float, segments: int = 24
) -> m3d.Manifold:
    """Solid cylinder from `start` to `end` (mm)."""
    start, end = np.asarray(start, dtype=float), np.asarray(end, dtype=float)
    axis = end - start
    length = float(np.linalg.norm(axis))
    return _along(m3d.Manifold.cylinder(length, radius_mm, radius_mm, segments), start, axis / length)


def frustum(
    center: np.ndarray,
    axis: np.ndarray,
    length_mm: float,
    base_radius_mm: float,
    top_radius_mm: float,
    segments: int = 24,
) -> m3d.Manifold:
    """Truncated cone centred at `center`, along unit `axis`, narrowing towards +axis."""
    axis = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    cone = m3d.Manifold.cylinder(length_mm, base_radius_mm, top_radius_mm, segments).translate(
        [0.0, 0.0, -length_mm / 2]
    )
    return _along(cone, np.asarray(center, dtype=float), axis)


def _along(solid: m3d.Manifold, origin: np.ndarray, axis: np.ndarray) -> m3d.Manifold:
    """Rotate a solid built along +z so that +z maps to `axis`, then move it to `origin`."""
    z = np.array([0.0, 0.0, 1.0])
    v = np.cross(z, axis)
    s, c = np.linalg.norm(v), float(z @ axis)
    if s < 1e-12:
        rotation = np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
    else:
        k = v / s
        kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
        rotation = np.eye(3) + s * kx + (1 - c) * kx @ kx
    matrix = np.hstack([rotation, origin[:, None]])
    return solid.transform(matrix.tolist())
