"""Loading and checking the triangle surfaces that error maps compare.

A surface here is a `trimesh.Trimesh` loaded without merging or reordering vertices (vertex order
carries correspondence between a simulation and its target). Anything an error map cannot measure
on -- an unreadable file, no triangles, edges shared by more than two triangles (a non-manifold scan),
NaN coordinates -- is refused with an `InputError` naming the problem and where it is.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import trimesh

from worker.engine.errors import InputError
from worker.engine.paths import error_reason


def load_surface(path: str | Path, name: str = "surface") -> trimesh.Trimesh:
    """Read a triangle surface (OBJ, PLY, STL, OFF, ...) keeping vertex order; check it is usable."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{name} {path.name}: no such file")
    try:
        loaded = trimesh.load(path, process=False, maintain_order=True, force="mesh")
    except Exception as error:  # trimesh raises many types for unreadable files
        raise InputError(
            f"{name} {path.name}: cannot read as a triangle mesh ({error_reason(error, path)})"
        ) from None
    if not isinstance(loaded, trimesh.Trimesh) or len(loaded.faces) == 0:
        raise InputError(f"{name} {path.name}: contains no triangles")
    check_surface(loaded, f"{name} {path.name}")
    return loaded


def check_surface(mesh: trimesh.Trimesh, label: str) -> None:
    """Raise InputError when the mesh is not a finite, edge-manifold triangle surface."""
    vertices = np.asarray(mesh.vertices, dtype=float)
    faces = np.asarray(mesh.faces)
    if not np.all(np.isfinite(vertices)):
        bad = int((~np.isfinite(vertices)).any(axis=1).sum())
        raise InputError(f"{label}: {bad} vertices are not finite")
    if faces.min() < 0 or faces.max() >= len(vertices):
        raise InputError(f"{label}: triangles index vertices that do not exist")
    repeated = (faces[:, 0] == faces[:, 1]) | (faces[:, 1] == faces[:, 2]) | (faces[:, 0] == faces[:, 2])
    if repeated.any():
        raise InputError(
            f"{label}: {int(repeated.sum())} triangles repeat a vertex (first: #{int(np.argmax(repeated))})"
        )
    overused = non_manifold_edges(faces)
    if len(overused):
        a, b = overused[0]
        raise InputError(
            f"{label}: non-manifold, {len(overused)} edges are shared by more than two triangles "
            f"(first between vertices {a} and {b})"
        )


def non_manifold_edges(faces: np.ndarray) -> np.ndarray:
    """Edges (k, 2) used by more than two triangles (vertex index pairs, sorted)."""
    edges = np.sort(np.asarray(faces)[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    unique, counts = np.unique(edges, axis=0, return_counts=True)
    return unique[counts > 2]


def vertex_areas_mm2(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area attributed to each vertex (one third of each adjacent triangle), (n,) mm^2."""
    vertices = np.asarray(vertices, dtype=float)
    faces = np.asarray(faces)
    corners = vertices[faces]
    cross = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    area = 0.5 * np.linalg.norm(cross, axis=1)
    result = np.zeros(len(vertices))
    np.add.at(result, faces.ravel(), np.repeat(area / 3.0, 3))
    return result


def same_topology(a: trimesh.Trimesh, b: trimesh.Trimesh) -> bool:
    """True when both meshes have the same vertex count and the same triangle list (correspondence)."""
    return len(a.vertices) == len(b.vertices) and np.array_equal(np.asarray(a.faces), np.asarray(b.faces))
