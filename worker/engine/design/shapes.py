"""Structured tetrahedral test bodies for the thickness-recovery validation (paper Sec. 9, Fig. 7/8).

A uniform block, a curved shell (a cylindrical segment) and a long bar, each as a structured grid of
hexahedra split into six tetrahedra (Kuhn split, conforming across cells), with the node sets the
validation needs: the outer surface (which the optimization must never move) and the two end
"links" (where actuation is applied and thickness is frozen).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from worker.engine.fem.mesh import TetMesh, orient_positive

# The six tetrahedra of a unit cube sharing the diagonal 0-7 (corner index = i + 2 j + 4 k).
_KUHN = np.array([[0, 1, 3, 7], [0, 3, 2, 7], [0, 2, 6, 7], [0, 6, 4, 7], [0, 4, 5, 7], [0, 5, 1, 7]])


@dataclass
class TestBody:
    """points_mm (n, 3), tets (m, 4), outer_triangles (t, 3) over the outer-surface nodes,
    outer_nodes, inner_nodes (the opposite surface), link_a / link_b (node ids of the two attachment
    ends), link_pivot_mm (3,) the centre of end b."""

    points_mm: np.ndarray
    tets: np.ndarray
    outer_triangles: np.ndarray
    outer_nodes: np.ndarray
    inner_nodes: np.ndarray
    link_a: np.ndarray
    link_b: np.ndarray
    link_pivot_mm: np.ndarray


def _grid(nx: int, ny: int, nz: int):
    idx = np.arange((nx + 1) * (ny + 1) * (nz + 1)).reshape(nx + 1, ny + 1, nz + 1)
    tets = []
    for i in range(nx):
        for j in range(ny):
            for k in range(nz):
                corners = np.array([idx[i + a, j + b, k + c] for c in (0, 1) for b in (0, 1) for a in (0, 1)])
                tets.append(corners[_KUHN])
    ijk = np.stack(np.meshgrid(np.arange(nx + 1), np.arange(ny + 1), np.arange(nz + 1), indexing="ij"), -1)
    return idx, np.concatenate(tets), ijk.reshape(-1, 3)


def _top_triangles(idx: np.ndarray) -> np.ndarray:
    top = idx[:, :, -1]
    tris = []
    for i in range(top.shape[0] - 1):
        for j in range(top.shape[1] - 1):
            a, b, c, d = top[i, j], top[i + 1, j], top[i + 1, j + 1], top[i, j + 1]
            tris += [[a, b, c], [a, c, d]]
    return np.array(tris)


def _body(points, idx, tets, ijk, pivot):
    nx = idx.shape[0] - 1
    tets = orient_positive(TetMesh(points, tets)).tets
    return TestBody(
        points_mm=points,
        tets=tets,
        outer_triangles=_top_triangles(idx),
        outer_nodes=np.unique(idx[:, :, -1]),
        inner_nodes=np.unique(idx[:, :, 0]),
        link_a=np.flatnonzero(ijk[:, 0] == 0),
        link_b=np.flatnonzero(ijk[:, 0] == nx),
        link_pivot_mm=pivot,
    )


def block(length_mm=60.0, width_mm=20.0, height_mm=10.0, cells=(12, 4, 2)) -> TestBody:
    """Block [0, L] x [0, W] x [0, H]; outer surface z = H; links at x = 0 and x = L."""
    idx, tets, ijk = _grid(*cells)
    points = ijk / np.array(cells, dtype=float) * np.array([length_mm, width_mm, height_mm])
    return _body(points, idx, tets, ijk, np.array([length_mm, width_mm / 2, height_mm / 2]))


def bar(length_mm=95.0, width_mm=10.0, height_mm=8.0, cells=(19, 2, 2)) -> TestBody:
    """The 95 mm bar of the paper's Fig. 8 (a block with a 1-D thickness profile along its length)."""
    return block(length_mm, width_mm, height_mm, cells)


def shell(radius_mm=40.0, thickness_mm=8.0, angle_deg=100.0, length_mm=40.0, cells=(12, 4, 2)) -> TestBody:
    """Cylindrical shell segment around the y axis, outer radius `radius_mm`, outer surface convex;
    grid index i runs along the arc (links at both arc ends), j along y, k from inner to outer."""
    idx, tets, ijk = _grid(*cells)
    s = ijk / np.array(cells, dtype=float)
    theta = np.radians(angle_deg) * (s[:, 0] - 0.5)
    rho = radius_mm - thickness_mm * (1.0 - s[:, 2])
    points = np.stack([rho * np.sin(theta), s[:, 1] * length_mm, rho * np.cos(theta)], -1)
    end = np.radians(angle_deg) / 2
    rmid = radius_mm - thickness_mm / 2
    return _body(points, idx, tets, ijk, np.array([rmid * np.sin(end), length_mm / 2, rmid * np.cos(end)]))
