"""Line-of-sight along one direction: is a point's ray along d blocked by a set of triangles?

Demolding is decided by rays: a mold part pulls free along d only if nothing lies ahead of its cavity
faces along d. All rays of one query are parallel, so the test is two-dimensional in the plane across
d: a ray from p is blocked by triangle T when p projects inside T's projection and T lies ahead of p
along d there. Triangles are binned into a uniform grid over that plane and the test runs in a numba
kernel: exact (barycentric) and fast enough to ask for every face of a skin in every pull direction.
"""

from __future__ import annotations

import numba
import numpy as np


def frame_along(direction: np.ndarray) -> np.ndarray:
    """(3, 3) rows e1, e2, d: an orthonormal frame whose third axis is the unit direction."""
    d = np.asarray(direction, dtype=float)
    d = d / np.linalg.norm(d)
    helper = np.array([1.0, 0.0, 0.0]) if abs(d[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(d, helper)
    e1 /= np.linalg.norm(e1)
    return np.array([e1, np.cross(d, e1), d])


def blocked(
    points_mm: np.ndarray,
    direction: np.ndarray,
    vertices_mm: np.ndarray,
    faces: np.ndarray,
    min_ahead_mm: float = 1e-6,
) -> np.ndarray:
    """(k,) bool: the ray from each point along `direction` hits a triangle more than min_ahead ahead."""
    points = np.asarray(points_mm, dtype=float)
    if len(points) == 0 or len(faces) == 0:
        return np.zeros(len(points), dtype=bool)
    frame = frame_along(direction)
    local_points = points @ frame.T
    local_vertices = np.asarray(vertices_mm, dtype=float) @ frame.T
    triangles = local_vertices[np.asarray(faces)]
    # Triangles parallel to the rays (walls swept along d, shared by neighbouring parts) cannot stop
    # them; dropping them keeps rays that run along such a wall from counting as blocked.
    cross = np.cross(triangles[:, 1] - triangles[:, 0], triangles[:, 2] - triangles[:, 0])
    length = np.linalg.norm(cross, axis=1)
    triangles = np.ascontiguousarray(triangles[np.abs(cross[:, 2]) > 1e-7 * np.maximum(length, 1e-300)])
    if len(triangles) == 0:
        return np.zeros(len(points), dtype=bool)
    low = np.minimum(triangles[:, :, :2].min(axis=(0, 1)), local_points[:, :2].min(axis=0)) - 1e-6
    high = np.maximum(triangles[:, :, :2].max(axis=(0, 1)), local_points[:, :2].max(axis=0)) + 1e-6
    # About four triangles per cell on average keeps both binning and lookup cheap.
    cells = max(1, int(np.sqrt(len(triangles) / 4.0)))
    size = (high - low) / cells
    starts, items = _bin(triangles, low, size, cells)
    return _query(
        np.ascontiguousarray(local_points), triangles, low, size, cells, starts, items, min_ahead_mm
    )


@numba.njit(cache=True)
def _bin(triangles, low, size, cells):
    counts = np.zeros(cells * cells + 1, dtype=np.int64)
    for t in range(triangles.shape[0]):
        i0, i1, j0, j1 = _cell_range(triangles[t], low, size, cells)
        for i in range(i0, i1 + 1):
            for j in range(j0, j1 + 1):
                counts[i * cells + j + 1] += 1
    starts = np.cumsum(counts)
    fill = starts[:-1].copy()
    items = np.empty(starts[-1], dtype=np.int64)
    for t in range(triangles.shape[0]):
        i0, i1, j0, j1 = _cell_range(triangles[t], low, size, cells)
        for i in range(i0, i1 + 1):
            for j in range(j0, j1 + 1):
                items[fill[i * cells + j]] = t
                fill[i * cells + j] += 1
    return starts, items


@numba.njit(cache=True)
def _cell_range(triangle, low, size, cells):
    x0 = min(triangle[0, 0], triangle[1, 0], triangle[2, 0])
    x1 = max(triangle[0, 0], triangle[1, 0], triangle[2, 0])
    y0 = min(triangle[0, 1], triangle[1, 1], triangle[2, 1])
    y1 = max(triangle[0, 1], triangle[1, 1], triangle[2, 1])
    i0 = min(cells - 1, max(0, int((x0 - low[0]) / size[0])))
    i1 = min(cells - 1, max(0, int((x1 - low[0]) / size[0])))
    j0 = min(cells - 1, max(0, int((y0 - low[1]) / size[1])))
    j1 = min(cells - 1, max(0, int((y1 - low[1]) / size[1])))
    return i0, i1, j0, j1


@numba.njit(cache=True)
def _query(points, triangles, low, size, cells, starts, items, min_ahead):
    result = np.zeros(points.shape[0], dtype=np.bool_)
    for k in range(points.shape[0]):
        px, py, pz = points[k, 0], points[k, 1], points[k, 2]
        i = min(cells - 1, max(0, int((px - low[0]) / size[0])))
        j = min(cells - 1, max(0, int((py - low[1]) / size[1])))
        cell = i * cells + j
        for s in range(starts[cell], starts[cell + 1]):
            t = triangles[items[s]]
            ax, ay, bx, by, cx, cy = t[0, 0], t[0, 1], t[1, 0], t[1, 1], t[2, 0], t[2, 1]
            det = (bx - ax) * (cy - ay) - (cx - ax) * (by - ay)
            if abs(det) < 1e-18:
                continue  # edge-on triangle: it cannot stop a ray parallel to it
            u = ((px - ax) * (cy - ay) - (cx - ax) * (py - ay)) / det
            v = ((bx - ax) * (py - ay) - (px - ax) * (by - ay)) / det
            # Strictly inside: a ray along a shared edge or wall of two parts touches, it is not blocked.
            if u <= 1e-9 or v <= 1e-9 or u + v >= 1.0 - 1e-9:
                continue
            depth = t[0, 2] + u * (t[1, 2] - t[0, 2]) + v * (t[2, 2] - t[0, 2])
            if depth > pz + min_ahead:
                result[k] = True
                break
    return result
