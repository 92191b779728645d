"""Local refinement of a tet mesh by longest-edge bisection (Rivara's LEPP), conforming by construction.

fTetWild (pytetwild 0.2.3) takes one target edge length for the whole skin; it has no sizing field. Where
the skin needs finer elements than elsewhere (the outline of a small attachment pad, whose attached area
a 7.5 mm element cannot resolve: each mesh would hold a different patch), the mesh is refined afterwards.

An edge is split at its midpoint together with every tet that contains it, so the mesh stays conforming
whatever is split. Before an edge is split, any tet around it whose own longest edge is longer has that
edge split first (the longest-edge propagation path): every tet is then cut across its longest edge,
which keeps the elements' shape from degrading under repeated bisection (Rivara 1984; in 3-D observed,
not proved). Existing nodes keep their indices; new nodes are appended. Midpoints lie on the straight
edge: on the boundary they lie on the chord of the meshed surface, as the mesh's own faces do.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

# The six edges of a tet as pairs of local corner indices.
_EDGES = ((0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3))


class _Mesh:
    """Growable points and tets with, per edge, the tets that contain it."""

    def __init__(self, points_mm: np.ndarray, tets: np.ndarray) -> None:
        self.points = np.array(points_mm, dtype=np.float64)
        self.n_points = len(self.points)
        self.tets: list[tuple[int, int, int, int] | None] = [tuple(int(v) for v in t) for t in tets]
        self.edge_tets: dict[tuple[int, int], set[int]] = {}
        for index, tet in enumerate(self.tets):
            self._attach(index, tet)

    @staticmethod
    def _edge(a: int, b: int) -> tuple[int, int]:
        return (a, b) if a < b else (b, a)

    def _attach(self, index: int, tet: tuple[int, int, int, int]) -> None:
        for i, j in _EDGES:
            self.edge_tets.setdefault(self._edge(tet[i], tet[j]), set()).add(index)

    def _detach(self, index: int, tet: tuple[int, int, int, int]) -> None:
        for i, j in _EDGES:
            self.edge_tets[self._edge(tet[i], tet[j])].discard(index)

    def _key(self, edge: tuple[int, int]) -> tuple[float, int, int]:
        # A strict total order of edges (length, then node ids): the propagation path cannot cycle.
        a, b = edge
        return (float(np.sum((self.points[a] - self.points[b]) ** 2)), a, b)

    def longest_edge(self, index: int) -> tuple[int, int]:
        tet = self.tets[index]
        assert tet is not None
        return max((self._edge(tet[i], tet[j]) for i, j in _EDGES), key=self._key)

    def _add_point(self, point: np.ndarray) -> int:
        if self.n_points == len(self.points):
            self.points = np.concatenate([self.points, np.empty_like(self.points)])
        self.points[self.n_points] = point
        self.n_points += 1
        return self.n_points - 1

    def _split(self, edge: tuple[int, int]) -> None:
        a, b = edge
        middle = self._add_point(0.5 * (self.points[a] + self.points[b]))
        for index in list(self.edge_tets[edge]):
            tet = self.tets[index]
            assert tet is not None
            self._detach(index, tet)
            self.tets[index] = None
            # Replacing one end by the midpoint keeps each half's orientation.
            for old in (b, a):
                half = tuple(middle if v == old else v for v in tet)
                self.tets.append(half)
                self._attach(len(self.tets) - 1, half)
        del self.edge_tets[edge]  # empty now: its halves are new edges

    def bisect(self, index: int) -> None:
        """Split tet `index` across its longest edge, splitting longer edges around it first."""
        stack = [self.longest_edge(index)]
        while stack:
            edge = stack[-1]
            around = self.edge_tets.get(edge)
            if not around:
                stack.pop()  # split already on the way
                continue
            longer = next((e for e in map(self.longest_edge, around) if e != edge), None)
            if longer is not None:
                stack.append(longer)
                continue
            self._split(edge)
            stack.pop()

    def alive(self) -> tuple[np.ndarray, np.ndarray]:
        ids = np.array([i for i, t in enumerate(self.tets) if t is not None], dtype=np.int64)
        return ids, np.array([self.tets[i] for i in ids], dtype=np.int64).reshape(-1, 4)


def longest_edges_mm(points_mm: np.ndarray, tets: np.ndarray) -> np.ndarray:
    """Each tet's longest edge length (m,) mm."""
    corners = points_mm[tets]
    return np.max([np.linalg.norm(corners[:, i] - corners[:, j], axis=1) for i, j in _EDGES], axis=0)


def refine_to_size(
    points_mm: np.ndarray,
    tets: np.ndarray,
    wanted_edge_mm: Callable[[np.ndarray], np.ndarray],
    max_rounds: int = 30,
) -> tuple[np.ndarray, np.ndarray]:
    """Bisect until no tet's longest edge exceeds `wanted_edge_mm(centroids)` ((m, 3) -> (m,) mm) at
    its centroid, or `max_rounds` passes. Returns (points (n', 3), tets (m', 4)): the first n points are
    the input's, in order; tets keep the input's orientation."""
    mesh = _Mesh(points_mm, tets)
    for _ in range(max_rounds):
        ids, current = mesh.alive()
        points = mesh.points[: mesh.n_points]
        too_long = longest_edges_mm(points, current) > wanted_edge_mm(points[current].mean(axis=1))
        if not too_long.any():
            break
        for index in ids[too_long]:
            if mesh.tets[index] is not None:  # not already cut by a neighbour's propagation path
                mesh.bisect(int(index))
    _, current = mesh.alive()
    return mesh.points[: mesh.n_points].copy(), current
