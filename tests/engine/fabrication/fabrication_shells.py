"""Test skins for the fabrication tests: closed skin shells built from analytic shapes and the ICT face.

`face_shell` offsets the ICT neutral face inward along smoothed normals and closes every boundary
loop with a wall (the same construction as the demo skin, written independently here so that the
mold is tested on a face-shaped skin with eye and mouth openings). `cap_shell` is a spherical cap
shell whose volume is known in closed form.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import trimesh

from worker.engine.fabrication.skin import INNER, OUTER, RIM, SkinSurface


def shared_data_dir() -> Path:
    default = Path(__file__).resolve().parents[3] / ".." / "shared" / "data"
    return Path(os.environ.get("FACECLONING_SHARED_DATA", default)).resolve()


def _boundary_loops(faces: np.ndarray) -> list[np.ndarray]:
    directed = faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
    undirected = np.sort(directed, axis=1)
    _, inverse, counts = np.unique(undirected, axis=0, return_inverse=True, return_counts=True)
    border = directed[counts[inverse.ravel()] == 1]
    following = dict(zip(border[:, 0].tolist(), border[:, 1].tolist(), strict=True))
    loops, seen = [], set()
    for start in following:
        if start in seen:
            continue
        loop, vertex = [], start
        while vertex not in seen:
            seen.add(vertex)
            loop.append(vertex)
            vertex = following[vertex]
        loops.append(np.array(loop))
    return loops


def close_offset(outer_vertices: np.ndarray, faces: np.ndarray, inner_vertices: np.ndarray) -> SkinSurface:
    """Shell from an outer surface and an inner copy with the same topology, walls along each loop."""
    n = len(outer_vertices)
    walls = []
    for loop in _boundary_loops(faces):
        a, b = loop, np.roll(loop, -1)
        # Outer boundary edge a->b is traversed by the outer surface; the wall uses it reversed.
        walls.append(np.stack([b, a, a + n], axis=1))
        walls.append(np.stack([b, a + n, b + n], axis=1))
    wall = np.concatenate(walls)
    all_faces = np.concatenate([faces, faces[:, ::-1] + n, wall])
    labels = np.concatenate([np.full(len(faces), OUTER), np.full(len(faces), INNER), np.full(len(wall), RIM)])
    return SkinSurface(
        np.vstack([outer_vertices, inner_vertices]), all_faces.astype(np.int64), labels.astype(np.int8)
    )


def face_shell(thickness_mm: float = 4.0, smoothing: int = 30) -> SkinSurface:
    """The ICT neutral face closed into a skin of uniform thickness (inward along smoothed normals)."""
    face = trimesh.load(shared_data_dir() / "ict-face" / "neutral.obj", process=False, maintain_order=True)
    vertices = np.asarray(face.vertices, dtype=float)
    faces = np.asarray(face.faces, dtype=np.int64)
    normals = np.asarray(face.vertex_normals)
    adjacency = trimesh.graph.edges_to_coo(face.edges_unique, len(vertices)).tocsr()
    adjacency = adjacency + adjacency.T
    degree = np.asarray(adjacency.sum(axis=1)).ravel()
    for _ in range(smoothing):  # smooth the normals so the offset does not fold in creases
        normals = (adjacency @ normals + normals) / (degree + 1)[:, None]
        normals /= np.linalg.norm(normals, axis=1)[:, None]
    return close_offset(vertices, faces, vertices - thickness_mm * normals)


def cap_shell(
    outer_radius_mm: float = 40.0,
    inner_radius_mm: float = 35.0,
    rings: int = 20,
    segments: int = 48,
    polar_deg: float = 60.0,
) -> SkinSurface:
    """Spherical cap shell about +z: outer and inner cap (same polar angle) joined by a rim."""
    theta = np.radians(np.linspace(0.0, polar_deg, rings + 1)[1:])
    phi = np.linspace(0.0, 2 * np.pi, segments, endpoint=False)
    t, p = np.meshgrid(theta, phi, indexing="ij")
    unit = np.stack([np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), np.cos(t)], axis=-1).reshape(-1, 3)
    unit = np.vstack([[0.0, 0.0, 1.0], unit])
    faces = [[0, 1 + j, 1 + (j + 1) % segments] for j in range(segments)]
    for i in range(rings - 1):
        for j in range(segments):
            a = 1 + i * segments + j
            b = 1 + i * segments + (j + 1) % segments
            faces += [[a, a + segments, b], [b, a + segments, b + segments]]
    faces = np.array(faces, dtype=np.int64)
    return close_offset(outer_radius_mm * unit, faces, inner_radius_mm * unit)


def shell_tets(skin: SkinSurface, n_outer: int) -> tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]:
    """Tet mesh of a shell whose inner vertices are its outer ones offset (vertex i + n_outer).

    Every prism (outer triangle, inner triangle) is split into three tets with its corners taken in
    increasing global index, which makes neighbouring prisms choose the same diagonals (conforming).
    """
    outer_faces = skin.faces[skin.labels == OUTER]
    tets = []
    for triangle in outer_faces:
        a, b, c = np.sort(triangle)
        top = n_outer
        tets += [[a, b, c, a + top], [b, c, a + top, b + top], [c, a + top, b + top, c + top]]
    tags = {"outer": np.arange(n_outer), "inner": np.arange(n_outer, 2 * n_outer)}
    return skin.vertices_mm, np.array(tets, dtype=np.int64), tags


def write_shell_vtu(path: Path, skin: SkinSurface, n_outer: int) -> Path:
    """The shell's tet mesh as VTU with point data `outer` / `inner` (the node tags)."""
    import meshio

    points, tets, tags = shell_tets(skin, n_outer)
    flags = {name: np.isin(np.arange(len(points)), index).astype(np.int8) for name, index in tags.items()}
    meshio.write(path, meshio.Mesh(points, [("tetra", tets)], point_data=flags))
    return path
