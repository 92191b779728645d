"""The closed skin shell: outer face surface + inner (head) surface + walls along every boundary loop.

The skin volume of paper Sec. 3/9 is the gap between the neutral face (outer) and the head (inner). Both
surfaces share one topology here (the inner is an offset or a projection of the outer), so the shell is the
outer triangles, the inner triangles reversed (their normals point into the head, i.e. out of the skin),
and one quad strip per boundary loop joining the outer loop to its inner copy: the rim and the edges of
the eye and mouth openings. The result is watertight by construction; it is checked for self-intersection
because a too-thick offset in a tight crease folds onto itself. A face scan has pockets (nostrils) and
curled margins (eyelids, lip line) that no offset of the same topology clears; such crossings are counted
in `crossing_pairs` rather than refused, because fTetWild classifies inside/outside by winding number and
meshes through them; the quality report's Hausdorff distance then shows what the mesh lost there.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from worker.engine.errors import InputError

from .surface import Surface, boundary_loops, face_normals, self_intersecting_pairs

OUTER, INNER, RIM = 0, 1, 2
LABEL_NAMES = {OUTER: "outer", INNER: "inner", RIM: "rim"}


@dataclass(frozen=True)
class Shell:
    """Closed, outward-oriented triangle shell of the skin.

    vertices_mm: (2n, 3) — outer vertices 0..n-1 then inner vertices n..2n-1 (same order);
    faces: (m, 3) int64; labels: (m,) int8 in {OUTER, INNER, RIM}; n_outer: n;
    loops: the outer boundary loops (vertex indices into the outer surface).
    """

    vertices_mm: np.ndarray
    faces: np.ndarray
    labels: np.ndarray
    n_outer: int
    loops: tuple[np.ndarray, ...]
    crossing_pairs: int = 0
    folded_triangles: int = 0

    @property
    def outer_vertices_mm(self) -> np.ndarray:
        return self.vertices_mm[: self.n_outer]

    @property
    def inner_vertices_mm(self) -> np.ndarray:
        return self.vertices_mm[self.n_outer:]

    def thickness_mm(self) -> np.ndarray:
        """Per outer vertex distance to its inner counterpart (n,) mm."""
        return np.linalg.norm(self.outer_vertices_mm - self.inner_vertices_mm, axis=1)

    def enclosed_volume_mm3(self) -> float:
        """Signed volume enclosed by the shell (divergence theorem); positive when outward-oriented."""
        tri = self.vertices_mm[self.faces]
        return float(np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum() / 6.0)


def build_shell(outer: Surface, inner_vertices_mm: np.ndarray, max_folded_fraction: float = 0.02) -> Shell:
    """Close the gap between `outer` and an inner surface with the outer's topology into a shell.

    Raises InputError when the inner surface has the wrong vertex count, zero thickness somewhere, or more
    than `max_folded_fraction` of its triangles face opposite to their outer triangles. Crossing triangle
    pairs and folded triangles below that fraction are counted on the returned shell.
    """
    n = outer.n_vertices
    inner_vertices_mm = np.asarray(inner_vertices_mm, dtype=np.float64)
    if inner_vertices_mm.shape != (n, 3):
        raise InputError(f"inner surface has {inner_vertices_mm.shape[0]} vertices, the outer has {n}")
    gap = np.linalg.norm(outer.vertices_mm - inner_vertices_mm, axis=1)
    if np.any(gap <= 0.0):
        raise InputError(f"skin thickness is zero at {int(np.sum(gap <= 0))} vertices")
    outer_normals, _ = face_normals(outer.vertices_mm, outer.faces)
    inner_normals, _ = face_normals(inner_vertices_mm, outer.faces)
    flipped = np.einsum("ij,ij->i", outer_normals, inner_normals) <= 0.0
    if flipped.mean() > max_folded_fraction:
        where = inner_vertices_mm[outer.faces[np.flatnonzero(flipped)[0]]].mean(axis=0)
        raise InputError(f"inner surface folds over: {int(flipped.sum())} triangles face backwards, "
                         "e.g. "
                         f"near ({where[0]:.1f}, {where[1]:.1f}, {where[2]:.1f}) mm; reduce the "
                         "thickness there")

    loops = boundary_loops(outer.faces)
    walls = []
    for loop in loops:
        a = loop
        b = np.roll(loop, -1)
        # Outer faces hold the edge a->b, so the wall holds b->a; inner faces (reversed) hold b'->a',
        # so the wall holds a'->b'. Two triangles per quad (b, a, a') and (b, a', b').
        walls.append(np.stack([b, a, a + n], axis=1))
        walls.append(np.stack([b, a + n, b + n], axis=1))
    wall_faces = np.concatenate(walls) if walls else np.zeros((0, 3), dtype=np.int64)
    faces = np.concatenate([outer.faces, outer.faces[:, ::-1] + n, wall_faces]).astype(np.int64)
    labels = np.concatenate([np.full(len(outer.faces), OUTER), np.full(len(outer.faces), INNER),
                             np.full(len(wall_faces), RIM)]).astype(np.int8)
    vertices = np.concatenate([outer.vertices_mm, inner_vertices_mm])
    pairs = self_intersecting_pairs(vertices, faces)
    shell = Shell(vertices, faces, labels, n, tuple(loops), crossing_pairs=len(pairs),
                  folded_triangles=int(flipped.sum()))
    if shell.enclosed_volume_mm3() <= 0.0:
        raise InputError("skin shell encloses no volume: the outer surface's triangles must face outward")
    return shell
