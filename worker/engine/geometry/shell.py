"""The closed skin shell: outer face surface + inner (head) surface + walls along every boundary loop.

The skin volume of paper Sec. 3/9 is the gap between the neutral face (outer) and the head (inner). Both
surfaces share one topology here (the inner is an offset or a projection of the outer, one inner point per
outer vertex), so the shell is the outer triangles, the inner triangles reversed (their normals point into
the head, i.e. out of the skin), and one wall per boundary loop joining the outer loop to the inner
surface: the rim and the edges of the eye and mouth openings. Where that simple shell crosses itself, the
builder repairs it locally, because fTetWild meshes through crossings (it classifies by winding number)
and loses volume there:

- Openings. A face scan's eyelid and lip margins curl inward, so a straight quad wall from the margin to
  its offset copy passes through the inner surface behind the curl. For each loop whose wall crosses, the
  inner triangles within a geodesic radius of the loop are left out of the shell (the radius grows where
  crossings remain), the trimmed edge is smoothed by a morphological opening, and the wall is rebuilt from
  the face loop to the trimmed inner edge, the two loops paired by arc length (pairing by shortest edge
  made walls cross each other).
- Pockets. An offset of the nose passes through the nostril pockets (they are deeper than the skin is
  thick). Inner triangles that cross the outer surface seed a region that is left out, with everything
  it surrounds seen from behind, and the hole is closed by a fan to a point behind it: a nose core, as
  real animatronic heads have; the nose over it is solid silicone. The region grows until nothing
  crosses and the silicone between core and face is at least `SHELL_CORE_CLEARANCE_MM` thick.

The inner vertices keep the outer's order (vertices n..2n-1 of the shell, one per outer vertex) whether or
not their triangles are in the shell, so links and thickness maps index them as before; cores add apex
vertices after them. Whatever crossings the repair cannot remove are counted in `crossing_pairs`.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import scipy.sparse as sp
import trimesh
from scipy.sparse.csgraph import connected_components, dijkstra
from scipy.spatial import Delaunay, QhullError, cKDTree

from worker.engine.errors import InputError

from . import tolerances as tol
from .surface import Surface, boundary_loops, face_normals, self_intersecting_pairs

OUTER, INNER, RIM = 0, 1, 2
LABEL_NAMES = {OUTER: "outer", INNER: "inner", RIM: "rim"}


@dataclass(frozen=True)
class Shell:
    """Closed, outward-oriented triangle shell of the skin.

    vertices_mm: (2n + c, 3) — outer vertices 0..n-1, inner vertices n..2n-1 (same order as the outer,
    all of them, including those whose triangles were trimmed), then c core apex points;
    faces: (m, 3) int64; labels: (m,) int8 in {OUTER, INNER, RIM}; n_outer: n;
    loops: the outer boundary loops (vertex indices into the outer surface);
    inner_in_shell: (n,) bool, inner vertices used by the shell's faces (False where trimmed);
    trimmed_inner_triangles: inner triangles left out; cores: core apex points (one per closed pocket);
    over_core: (n,) bool, face vertices whose inner triangles were left out for a core (solid skin there).
    """

    vertices_mm: np.ndarray
    faces: np.ndarray
    labels: np.ndarray
    n_outer: int
    loops: tuple[np.ndarray, ...]
    crossing_pairs: int = 0
    folded_triangles: int = 0
    inner_in_shell: np.ndarray | None = None
    trimmed_inner_triangles: int = 0
    cores: int = 0
    over_core: np.ndarray | None = None

    @property
    def outer_vertices_mm(self) -> np.ndarray:
        return self.vertices_mm[: self.n_outer]

    @property
    def inner_vertices_mm(self) -> np.ndarray:
        return self.vertices_mm[self.n_outer : 2 * self.n_outer]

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
    than `max_folded_fraction` of its triangles face opposite to their outer triangles. Crossings of the
    simple shell are repaired (see the module docstring); crossing pairs left and folded triangles are
    counted on the returned shell.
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
        raise InputError(
            f"inner surface folds over: {int(flipped.sum())} triangles face backwards, "
            "e.g. "
            f"near ({where[0]:.1f}, {where[1]:.1f}, {where[2]:.1f}) mm; reduce the "
            "thickness there"
        )

    shell = replace(_ShellBuilder(outer, inner_vertices_mm).repaired(), folded_triangles=int(flipped.sum()))
    if shell.enclosed_volume_mm3() <= 0.0:
        raise InputError("skin shell encloses no volume: the outer surface's triangles must face outward")
    return shell


class _ShellBuilder:
    """Assembles the shell for a given trim (per-vertex trim radii per opening loop and for pockets) and
    grows the trim where the assembled shell still crosses itself."""

    def __init__(self, outer: Surface, inner_mm: np.ndarray) -> None:
        self.outer, self.inner_mm = outer, inner_mm
        self.n = n = outer.n_vertices
        self.faces = outer.faces
        self.loops = boundary_loops(outer.faces)
        self.gap_mm = np.linalg.norm(outer.vertices_mm - inner_mm, axis=1)
        i = outer.faces[:, [0, 1, 2]].ravel()
        j = outer.faces[:, [1, 2, 0]].ravel()
        length = np.linalg.norm(outer.vertices_mm[i] - outer.vertices_mm[j], axis=1)
        # Geodesic distances run along the face's edges; one extra node (index n) is the source whose
        # edge weights (max radius - seed radius) turn per-seed radii into one Dijkstra run.
        self.edges = (np.concatenate([i, j]), np.concatenate([j, i]), np.concatenate([length, length]))
        # Per owner (one per loop, then the pocket owner): trim radius per vertex (0 = not a seed).
        self.radius_mm = np.zeros((len(self.loops) + 1, n))

    @property
    def pocket(self) -> int:
        return len(self.loops)

    def _within(self, radius: np.ndarray) -> np.ndarray:
        """Vertices closer (along the face) than their radius to some seed."""
        top = float(radius.max())
        if top <= 0.0:
            return np.zeros(self.n, dtype=bool)
        seeds = np.flatnonzero(radius > 0)
        i, j, w = self.edges
        rows = np.concatenate([i, np.full(len(seeds), self.n)])
        cols = np.concatenate([j, seeds])
        weights = np.concatenate([w, top - radius[seeds] + 1e-12])
        graph = sp.csr_matrix((weights, (rows, cols)), shape=(self.n + 1, self.n + 1))
        distance = dijkstra(graph, indices=self.n, limit=top)
        return distance[: self.n] < top

    def _distance_to(self, sources: np.ndarray, limit: float) -> np.ndarray:
        i, j, w = self.edges
        graph = sp.csr_matrix((w, (i, j)), shape=(self.n, self.n))
        return dijkstra(graph, indices=np.flatnonzero(sources), min_only=True, limit=limit)

    def _trimmed_faces(self) -> np.ndarray:
        """Owner per outer face of the inner triangle left out (-1: kept)."""
        owner = np.full(len(self.faces), -1)
        for o in range(len(self.radius_mm)):
            inside = self._within(self.radius_mm[o])
            if not inside.any():
                continue
            # Morphological opening of the kept region: peninsulas narrower than twice `opening` between
            # trimmed stretches would leave a jagged edge that the wall cannot follow without crossing.
            opening = tol.SHELL_TRIM_OPENING_MM
            if o == self.pocket:
                inside = self._fill_pocket(inside, float(self.radius_mm[o].max()))
            eroded = ~inside & (self._distance_to(inside, opening) >= opening)
            if eroded.any():
                inside = ~(~inside & (self._distance_to(eroded, opening) <= opening))
            removed = np.any(inside[self.faces], axis=1) & (owner < 0)
            owner[removed] = o
        return self._clean(owner) if np.any(owner >= 0) else owner

    def _fill_pocket(self, inside: np.ndarray, radius_mm: float) -> np.ndarray:
        """The pocket's trimmed region grown to everything it surrounds seen from behind: the inner
        vertices (within the trim radius of a trimmed one) whose projection along the core direction
        falls in the convex hull of the trimmed ones. Without it the core's hole reaches round a kept
        strip of inner surface (the nose dorsum down to the tip) and its fan passes through the nose."""
        direction = (self.outer.vertices_mm[inside] - self.inner_mm[inside]).sum(axis=0)
        direction /= np.linalg.norm(direction)
        first = np.cross(direction, [1.0, 0.0, 0.0] if abs(direction[0]) < 0.9 else [0.0, 1.0, 0.0])
        first /= np.linalg.norm(first)
        plane = np.stack([first, np.cross(direction, first)], axis=1)
        projected = self.inner_mm @ plane
        try:
            hull = Delaunay(projected[inside])
        except QhullError:  # fewer than three trimmed vertices, or all in a line: nothing to fill
            return inside
        gap, _ = cKDTree(self.inner_mm[inside]).query(self.inner_mm, distance_upper_bound=radius_mm)
        near = gap < radius_mm
        return inside | (near & (hull.find_simplex(projected) >= 0))

    def _clean(self, owner: np.ndarray) -> np.ndarray:
        """Leave out more inner triangles until the kept ones have a manifold boundary without ears
        (a triangle with two trimmed edges) or bow-tie vertices."""
        faces, n = self.faces, self.n
        directed = faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 3, 2)
        key = np.minimum(directed[..., 0], directed[..., 1]) * n + np.maximum(
            directed[..., 0], directed[..., 1]
        )
        order = np.argsort(key.ravel())
        sorted_key = key.ravel()[order]
        # The face across each edge (-1 on the face's own boundary).
        across = np.full(key.size, -1)
        same = sorted_key[1:] == sorted_key[:-1]
        first, second = order[:-1][same], order[1:][same]
        across[first], across[second] = second // 3, first // 3
        across = across.reshape(-1, 3)
        for _ in range(100):
            kept = owner < 0
            trimmed_edge = (across >= 0) & ~kept[np.maximum(across, 0)]
            ears = kept & (trimmed_edge.sum(axis=1) >= 2)
            boundary = kept[:, None] & ((across < 0) | trimmed_edge)
            starts = directed[..., 0][boundary]
            counts = np.bincount(starts, minlength=n)
            bowtie = np.any(counts[faces] > 1, axis=1) & kept & trimmed_edge.any(axis=1)
            bad = np.flatnonzero(ears | bowtie | self._islands(kept, across, trimmed_edge))
            if not len(bad):
                return owner
            for f in bad:
                neighbours = across[f][across[f] >= 0]
                trimmed = neighbours[owner[neighbours] >= 0]
                owner[f] = owner[trimmed[0]] if len(trimmed) else self.pocket
        return owner

    @staticmethod
    def _islands(kept: np.ndarray, across: np.ndarray, trimmed_edge: np.ndarray) -> np.ndarray:
        """Kept triangles in pieces bounded by trimmed edges only (no edge of the face's own boundary):
        islands inside a trimmed region (a ring of crossing triangles round a nostril) go with it, so
        each trimmed region is one hole."""
        f = np.repeat(np.arange(len(across)), 3)
        g = across.ravel()
        link = (g >= 0) & kept[f] & kept[np.maximum(g, 0)]
        graph = sp.csr_matrix((np.ones(int(link.sum())), (f[link], g[link])), shape=(len(kept), len(kept)))
        _, component = connected_components(graph, directed=False)
        pieces = component.max() + 1
        own_edge = np.bincount(component[kept & (across < 0).any(axis=1)], minlength=pieces) > 0
        cut = np.bincount(component[kept & trimmed_edge.any(axis=1)], minlength=pieces) > 0
        return kept & (cut & ~own_edge)[component]

    def assemble(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(vertices, faces, labels, part, owner): part per face is -1 outer, -2 inner, L for loop L's
        wall, len(loops) + k for core k."""
        n, faces, loops = self.n, self.faces, self.loops
        owner = self._trimmed_faces()
        kept = owner < 0
        vertices = [self.outer.vertices_mm, self.inner_mm]
        parts = [faces, faces[kept][:, ::-1] + n]
        part = [np.full(len(faces), -1), np.full(int(kept.sum()), -2)]
        labels = [np.full(len(faces), OUTER), np.full(int(kept.sum()), INNER)]
        inner_loops = boundary_loops(faces[kept]) if kept.any() else []
        used = [False] * len(inner_loops)
        keys = [frozenset(q.tolist()) for q in inner_loops]
        for index, loop in enumerate(loops):
            key = frozenset(loop.tolist())
            if key in keys:
                used[keys.index(key)] = True
                a, b = loop, np.roll(loop, -1)
                # Outer faces hold the edge a->b, so the wall holds b->a; inner faces (reversed) hold
                # b'->a', so the wall holds a'->b'. Two triangles per quad (b, a, a') and (b, a', b').
                wall = np.concatenate([np.stack([b, a, a + n], axis=1), np.stack([b, a + n, b + n], axis=1)])
            else:
                k = self._inner_loop_of(inner_loops, used, owner, index)
                used[k] = True
                wall = _arc_length_wall(loop, inner_loops[k] + n, np.concatenate(vertices))
            parts.append(wall)
            part.append(np.full(len(wall), index))
            labels.append(np.full(len(wall), RIM))
        apex_index = 2 * n
        for k in [k for k in range(len(inner_loops)) if not used[k]]:
            hole = inner_loops[k]
            # Behind: along the offset direction (outer to inner) averaged over the trimmed vertices,
            # which is smooth where the face's own normals (nostril walls) point every way.
            removed = np.unique(faces[owner == self.pocket])
            normal = (self.outer.vertices_mm[removed] - self.inner_mm[removed]).sum(axis=0)
            normal /= np.linalg.norm(normal)
            points = self.inner_mm[hole]
            centre = points.mean(axis=0)
            # As deep as the hole is wide: a blunt cone, behind the pocket it replaces.
            depth = np.linalg.norm(points - centre, axis=1).mean()
            vertices.append((centre - depth * normal)[None])
            q = hole + n
            # The shell's inner faces hold q[i+1]->q[i]; the core fan holds q[i]->q[i+1].
            fan = np.stack([q, np.roll(q, -1), np.full(len(q), apex_index)], axis=1)
            apex_index += 1
            parts.append(fan)
            part.append(np.full(len(fan), len(loops) + k))
            labels.append(np.full(len(fan), INNER))
        return (
            np.concatenate(vertices),
            np.concatenate(parts).astype(np.int64),
            np.concatenate(labels).astype(np.int8),
            np.concatenate(part),
            owner,
        )

    def _inner_loop_of(self, inner_loops, used, owner, index) -> int:
        """The trimmed inner edge that replaces outer loop `index`: the unused inner loop that borders
        most of the hole this loop opens, i.e. of the trimmed triangles connected (through trimmed
        triangles) to those touching the loop. Counting only the loop's own trim would miss the edge
        where a pocket's trim (a thin skin over the lip line) has grown round it and become one hole."""
        trimmed = owner >= 0
        on_loop = np.zeros(self.n, dtype=bool)
        on_loop[self.loops[index]] = True
        seeds = trimmed & on_loop[self.faces].any(axis=1)
        hole = np.zeros(self.n, dtype=bool)
        if seeds.any():
            component = self._trimmed_components(trimmed)
            region = np.isin(component, np.unique(component[seeds])) & trimmed
            hole[self.faces[region].ravel()] = True
        scores = [(-1 if used[k] else int(hole[q].sum())) for k, q in enumerate(inner_loops)]
        k = int(np.argmax(scores))
        if scores[k] <= 0:
            where = self.outer.vertices_mm[self.loops[index]].mean(axis=0)
            shared = any(used[j] and hole[q].any() for j, q in enumerate(inner_loops))
            reason = (
                "its trimmed region has joined another opening's; the skin is too thin to close them apart"
                if shared
                else "no trimmed inner edge found"
            )
            raise InputError(
                f"skin shell: opening near ({where[0]:.0f}, {where[1]:.0f}, {where[2]:.0f}) mm: "
                f"{reason}; make the skin thicker there"
            )
        return k

    def _trimmed_components(self, trimmed: np.ndarray) -> np.ndarray:
        """Connected-component label per face of the trimmed faces (edge-adjacent through trimmed
        faces); kept faces get labels too but are never asked about."""
        faces = self.faces
        edges = np.sort(faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
        face_of = np.repeat(np.arange(len(faces)), 3)
        order = np.lexsort((edges[:, 1], edges[:, 0]))
        e, f = edges[order], face_of[order]
        same = np.all(e[1:] == e[:-1], axis=1)
        a, b = f[:-1][same], f[1:][same]
        link = trimmed[a] & trimmed[b]
        graph = sp.csr_matrix((np.ones(int(link.sum())), (a[link], b[link])), shape=(len(faces), len(faces)))
        return connected_components(graph, directed=False)[1]

    def repaired(self) -> Shell:
        """Assemble, find crossings, grow the trim where they are, until none are left or the trim limit
        is reached; returns the shell with the fewest crossings."""
        best = None
        for _ in range(tol.SHELL_REPAIR_ITERATIONS):
            vertices, faces, labels, part, owner = self.assemble()
            pairs = self_intersecting_pairs(vertices, faces)
            used = np.zeros(self.n, dtype=bool)
            used[faces[part == -2].ravel() - self.n] = True
            shell = Shell(
                vertices,
                faces,
                labels,
                self.n,
                tuple(self.loops),
                crossing_pairs=len(pairs),
                inner_in_shell=used,
                trimmed_inner_triangles=int(np.sum(owner >= 0)),
                over_core=np.isin(np.arange(self.n), self.faces[owner == self.pocket]) & ~used,
                cores=len(vertices) - 2 * self.n,
            )
            thin = self._thin_over_core(vertices, faces, part, owner)
            if best is None or (shell.crossing_pairs, thin) < best[1:]:
                best = (shell, shell.crossing_pairs, thin)
            if not len(pairs) and not thin:
                break
            if not self._grow(vertices, faces, part, pairs, thin):
                break
        return best[0]

    def _thin_over_core(self, vertices, faces, part, owner) -> int:
        """Face vertices over a core (their inner triangles trimmed for a pocket) closer to it than the
        clearance: the silicone between a nostril pocket and the core would be too thin to cast."""
        cores = faces[part >= len(self.loops)]
        if not len(cores):
            return 0

        over = np.unique(self.faces[owner == self.pocket])
        _, distance, _ = trimesh.proximity.closest_point(
            trimesh.Trimesh(vertices, cores, process=False), self.outer.vertices_mm[over]
        )
        return int(np.sum(distance < tol.SHELL_CORE_CLEARANCE_MM))

    def _grow(self, vertices, faces, part, pairs, thin: int = 0) -> bool:
        """Grow the trim radii near each crossing; False when nothing can grow any more."""
        step, reach = tol.SHELL_TRIM_STEP_MM, tol.SHELL_TRIM_REACH_MM
        limit = tol.SHELL_TRIM_MAX_MM
        outer_mm = self.outer.vertices_mm
        n, n_loops = self.n, len(self.loops)
        grown = False
        centres = vertices[faces[pairs]].mean(axis=(1, 2))
        pocket_seeds: set[int] = set()
        pocket_grows = False
        walls: dict[int, list[np.ndarray]] = {}
        for (f, g), centre in zip(pairs, centres, strict=True):
            sides = (int(part[f]), int(part[g]))
            for side in sides:
                if 0 <= side < n_loops:
                    walls.setdefault(side, []).append(centre)
            if set(sides) == {-1, -2}:
                # The inner surface passes through the face: a pocket deeper than the skin is thick.
                inner_face = f if part[f] == -2 else g
                pocket_seeds.update((faces[inner_face] - n).tolist())
            elif any(s >= n_loops for s in sides):
                pocket_grows = True
        for side, where in walls.items():
            # A crossing wall: the whole loop first gets its largest skin thickness as trim radius (a
            # wall into a curl must clear it); then the loop near each crossing grows by a step.
            loop, radius = self.loops[side], self.radius_mm[side]
            if not radius[loop].any():
                radius[loop] = self.gap_mm[loop].max()
                grown = True
                continue
            distance = np.min(np.linalg.norm(outer_mm[loop][:, None] - np.array(where)[None], axis=2), axis=1)
            near = loop[(distance < reach) & (radius[loop] + step <= limit)]
            radius[near] += step
            grown |= len(near) > 0
        radius = self.radius_mm[self.pocket]
        seeds = np.array(sorted(pocket_seeds), dtype=np.int64)
        if len(seeds):
            new = seeds[radius[seeds] == 0]
            radius[new] = step
            old = seeds[(radius[seeds] > 0) & (radius[seeds] + step <= limit)]
            radius[np.setdiff1d(old, new)] += step
            grown |= len(seeds) > 0
        if (pocket_grows or thin) and radius.any():
            # A core crossing the face or a wall, or too close to it: its hole still reaches into the
            # pocket's walls.
            grow = (radius > 0) & (radius + step <= limit)
            radius[grow] += step
            grown |= bool(grow.any())
        return grown


def _arc_length_wall(outer_loop: np.ndarray, inner_loop: np.ndarray, vertices_mm: np.ndarray) -> np.ndarray:
    """Wall triangles joining an outer loop to an inner loop running the same way round (shell vertex
    ids), pairing points by their arc-length fraction from starts chosen to fit best."""
    a, b = outer_loop, inner_loop
    pa, pb = vertices_mm[a], vertices_mm[b]

    def fraction(points: np.ndarray) -> np.ndarray:
        segment = np.linalg.norm(np.roll(points, -1, axis=0) - points, axis=1)
        t = np.concatenate([[0.0], np.cumsum(segment)])
        return t / t[-1]

    # The start of the inner loop: the rotation whose arc-length pairing has the shortest total rungs.
    ta = fraction(pa)[:-1]
    best, best_cost = 0, np.inf
    for shift in range(len(b)):
        rolled = np.roll(pb, -shift, axis=0)
        tb = fraction(rolled)
        closed = np.concatenate([rolled, rolled[:1]])
        matched = np.stack([np.interp(ta, tb, closed[:, k]) for k in range(3)], axis=1)
        cost = np.linalg.norm(matched - pa, axis=1).sum()
        if cost < best_cost:
            best, best_cost = shift, cost
    b = np.roll(b, -best)
    ta, tb = fraction(vertices_mm[a]), fraction(vertices_mm[b])
    i = j = 0
    wall = []
    na, nb = len(a), len(b)
    while i < na or j < nb:
        ai, an = a[i % na], a[(i + 1) % na]
        bj, bn = b[j % nb], b[(j + 1) % nb]
        if j >= nb or (i < na and ta[i + 1] <= tb[j + 1]):
            wall.append([an, ai, bj])
            i += 1
        else:
            wall.append([ai, bj, bn])
            j += 1
    return np.array(wall, dtype=np.int64)
