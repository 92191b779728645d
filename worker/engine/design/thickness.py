"""The thickness parameterization of paper Sec. 6.2: a uv-parameterized outer surface, (u, v, h) per
node, a moving-least-squares warping field w(u, v) from height samples alpha_i (eq. 14), and the
linear map alpha -> rest positions X'(alpha) = r + w h n, whose Jacobian dX/dalpha is constant and
precomputed.

The MLS fit is of degree zero (Shepard weights: eq. 14 with a constant instead of an affine a(u, v)),
not the paper's affine one. Affine MLS shape functions go negative (about -0.06 between samples), so
sample bounds alpha in [0.2, 1] allowed w > 1 at nodes - a skin thicker than the gap to the head,
silicone inside the skull - and the paper's answer, a penalty on w > 1, only makes that rare. Shepard
weights are non-negative and sum to one: w at every node is a convex combination of the alphas, so
the box bounds on the samples are exact bounds on every node's thickness (w h <= h, the gap).

The outer surface is low-pass filtered (umbrella smoothing) and flattened to uv by projection on its
best-fitting plane (the paper used "standard uv-mapping software"; a roughly area-preserving map is
enough, and a face mask or a shell projects without folds). Every node gets the uv of its closest
point on the filtered surface (a smooth parameterization for the warp), and the foot point r_a of its
closest point on the skin's own outer surface, the offset d_a = X_a - r_a (= h_a n_a): h is the
distance to the face side, the skin's thickness at an inner node, and X'(1) reproduces the input mesh
exactly. (Offsets to the filtered surface, which lies inside every convex feature, collapsed the nose
onto it as the skin thinned; see `outer_foot_points`.) Outer-surface nodes and the attachment links' nodes are
frozen (their rows of dX/dalpha are zero): the outer surface never moves and the skin keeps its
thickness where it is fixed to the head. Around the links the warp is tapered, not masked: w =
1 + t (w_MLS - 1) with t a smoothstep of the distance to the link, 0 on it and 1 beyond the taper
radius, so the thickness blends into the link over that distance instead of stepping from w to 1
across one element (a ledge in the mold core at every attachment).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import trimesh
from scipy.spatial import cKDTree

from worker.engine.errors import InputError

from . import tolerances as tol


def smooth_surface(
    points: np.ndarray, triangles: np.ndarray, iterations: int, weight: float = 0.5
) -> np.ndarray:
    """Umbrella (Laplacian) low-pass filter of a triangle surface's vertices; boundary vertices kept."""
    p = np.array(points, dtype=np.float64)
    if iterations <= 0:
        return p
    mesh = trimesh.Trimesh(p, triangles, process=False)
    edges = mesh.edges_unique
    n = len(p)
    ij = (np.r_[edges[:, 0], edges[:, 1]], np.r_[edges[:, 1], edges[:, 0]])
    adj = sp.coo_matrix((np.ones(2 * len(edges)), ij), shape=(n, n)).tocsr()
    deg = np.asarray(adj.sum(1)).ravel()
    boundary = np.zeros(n, dtype=bool)
    boundary[np.unique(mesh.edges[trimesh.grouping.group_rows(mesh.edges_sorted, require_count=1)])] = True
    for _ in range(iterations):
        avg = adj @ p / np.maximum(deg, 1)[:, None]
        p[~boundary] += weight * (avg[~boundary] - p[~boundary])
    return p


def planar_uv(points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """uv of points projected on their best-fit plane: (uv (n, 2), origin (3,), axes (2, 3))."""
    origin = points.mean(0)
    _, _, vt = np.linalg.svd(points - origin, full_matrices=False)
    axes = vt[:2]
    return (points - origin) @ axes.T, origin, axes


def mls_weights(query_uv: np.ndarray, samples_uv: np.ndarray, kernel_width: float) -> np.ndarray:
    """Degree-zero MLS (Shepard) shape functions phi (q, s): w(u) = sum_i phi_i(u) alpha_i minimizes
    eq. (14) with a constant a(u), sum_i theta(|u - u_i|) (a(u) - alpha_i)^2, Gaussian theta. Rows are
    non-negative and sum to one, so w lies between the smallest and the largest alpha everywhere and
    alpha = 1 leaves the shape unchanged (see the module docstring for why not the affine fit)."""
    d2 = ((query_uv[:, None, :] - samples_uv[None, :, :]) ** 2).sum(-1) / kernel_width**2
    # Shifted by each row's nearest sample: far from every sample the Gaussians would underflow to 0/0.
    theta = np.exp(-(d2 - d2.min(1, keepdims=True)))
    return theta / theta.sum(1, keepdims=True)


def outer_foot_points(points_mm: np.ndarray, outer_nodes: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Each point's closest point (n, 3) on the skin's own outer surface (triangles index outer_nodes);
    an outer node is its own foot. The warp scales the offset to it: measured from a smoothed copy of
    the surface instead, which lies inside every convex feature, a node between the two moved outward
    and one outside it inward, and thinning collapsed the nose onto the smoothed surface (on the demo's
    test mesh a uniform w = 0.5 folded 39 rest tets, 0.2 folded 370, nearly all in the nose)."""
    surface = trimesh.Trimesh(points_mm[outer_nodes], triangles, process=False)
    foot = trimesh.proximity.closest_point(surface, points_mm)[0]
    foot[outer_nodes] = points_mm[outer_nodes]
    return foot


def link_taper(points_mm: np.ndarray, link_nodes: np.ndarray, radius_mm: float) -> np.ndarray:
    """t (n,) in [0, 1]: 0 at the link nodes, rising as a C1 smoothstep of the distance to the
    nearest of them to 1 at radius_mm (1 everywhere without links; 0 only on them for radius 0)."""
    t = np.ones(len(points_mm))
    if not len(link_nodes):
        return t
    if radius_mm <= 0:
        t[link_nodes] = 0.0
        return t
    d = cKDTree(points_mm[link_nodes]).query(points_mm, distance_upper_bound=radius_mm)[0]
    x = np.clip(d / radius_mm, 0.0, 1.0)  # inf (beyond the radius) clips to 1
    t = x * x * (3.0 - 2.0 * x)
    t[link_nodes] = 0.0
    return t


def place_samples(candidates_uv: np.ndarray, density: np.ndarray, count: int, seed: int = 0) -> np.ndarray:
    """Pick `count` sample positions among candidate uv points, spaced by a user density map.

    Greedy farthest-point selection in the metric scaled by density^(1/2) (denser where the map is
    high), a deterministic stand-in for the paper's density-driven placement [Clarberg et al. 2005].
    """
    if count < 3:
        raise InputError(f"the MLS warp needs at least 3 samples, got {count}")
    if count > len(candidates_uv):
        raise InputError(f"more MLS samples ({count}) than candidate positions ({len(candidates_uv)})")
    density = np.asarray(density, dtype=np.float64)
    if np.any(density < 0) or not np.any(density > 0):
        raise InputError("the sample density map must be non-negative and not all zero")
    scale = np.sqrt(density)
    rng = np.random.default_rng(seed)
    chosen = [int(np.argmax(density + 1e-9 * rng.random(len(density))))]
    dist = np.full(len(candidates_uv), np.inf)
    for _ in range(count - 1):
        d = np.linalg.norm(candidates_uv - candidates_uv[chosen[-1]], axis=1) * scale
        dist = np.minimum(dist, d)
        dist[chosen] = -1
        chosen.append(int(np.argmax(dist)))
    return candidates_uv[chosen]


@dataclass
class ThicknessField:
    """X'(alpha) = rest1 + jacobian @ (alpha - 1), flattened; see module docstring.

    rest1_mm (n, 3) the unwarped rest shape; jacobian (3n, s) sparse dX/dalpha; phi (n, s) the warp's
    shape functions at every node, the link taper included (zero rows for frozen nodes), so that
    w = 1 + phi (alpha - 1); offset_mm (n, 3) = h n; frozen (n,) bool (outer surface and link nodes);
    taper (n,) the link taper t; samples_uv (s, 2); inner_nodes (k,) nodes on the inner surface, whose
    thickness is h_a w_a.
    """

    rest1_mm: np.ndarray
    jacobian: sp.csr_matrix
    phi: np.ndarray
    offset_mm: np.ndarray
    frozen: np.ndarray
    samples_uv: np.ndarray
    node_uv: np.ndarray
    kernel_width: float
    inner_nodes: np.ndarray
    taper: np.ndarray | None = None

    @property
    def n_samples(self) -> int:
        return self.samples_uv.shape[0]

    def rest(self, alpha: np.ndarray) -> np.ndarray:
        """Warped rest positions (n, 3) mm for sample heights alpha (s,)."""
        return self.rest1_mm + (self.jacobian @ (np.asarray(alpha) - 1.0)).reshape(-1, 3)

    def warp(self, alpha: np.ndarray) -> np.ndarray:
        """w at every node (n,), 1 at frozen nodes."""
        return 1.0 + self.phi @ (np.asarray(alpha) - 1.0)

    @property
    def gap_mm(self) -> np.ndarray:
        """The unwarped thickness h at the inner-surface nodes (k,) mm: the gap to the head, the most
        skin any warp w <= 1 can leave there."""
        return np.linalg.norm(self.offset_mm[self.inner_nodes], axis=1)

    def thickness_mm(self, alpha: np.ndarray) -> np.ndarray:
        """Skin thickness |w h| at the inner-surface nodes (k,) mm."""
        return self.warp(alpha)[self.inner_nodes] * self.gap_mm


def build_thickness_field(
    points_mm: np.ndarray,
    outer_triangles: np.ndarray,
    link_nodes: np.ndarray,
    inner_nodes: np.ndarray,
    n_samples: int,
    density=None,
    smoothing_iterations: int = 0,
    seed: int = 0,
    taper_radius_mm: float = 0.0,
    held_link_nodes: np.ndarray | None = None,
) -> ThicknessField:
    """Parameterize a skin mesh for thickness optimization.

    points_mm (n, 3); outer_triangles (t, 3) node ids of the outer surface; link_nodes: every
    attachment link's nodes (prescribed in every pose, so their thickness never changes);
    held_link_nodes: the nodes of the links whose surroundings keep their thickness, tapered over
    taper_radius_mm (default: every link); around the other links the taper spans one node spacing,
    just enough to avoid a step. inner_nodes: the inner surface (for the minimum thickness); density:
    None (uniform) or a callable uv (q, 2) -> (q,) weights for the sample placement.
    """
    points = np.asarray(points_mm, dtype=np.float64)
    n = len(points)
    outer_nodes = np.unique(outer_triangles)
    link_nodes = np.asarray(link_nodes, dtype=np.int64)
    held = link_nodes if held_link_nodes is None else np.asarray(held_link_nodes, dtype=np.int64)
    if n_samples > n:
        raise InputError(f"more MLS samples ({n_samples}) than mesh nodes ({n})")
    outer_pts = smooth_surface(
        points[outer_nodes], np.searchsorted(outer_nodes, outer_triangles), smoothing_iterations
    )
    tris = np.searchsorted(outer_nodes, outer_triangles)
    surface = trimesh.Trimesh(outer_pts, tris, process=False)
    uv_outer, _, _ = planar_uv(outer_pts)
    smooth_foot, _, tri_id = trimesh.proximity.closest_point(surface, points)
    bary = trimesh.triangles.points_to_barycentric(surface.triangles[tri_id], smooth_foot)
    node_uv = np.einsum("qk,qkd->qd", bary, uv_outer[tris[tri_id]])
    offset = points - outer_foot_points(points, outer_nodes, tris)

    spacing_mm = float(np.median(cKDTree(points).query(points, k=2)[0][:, 1])) if n > 1 else 0.0
    taper = np.minimum(link_taper(points, held, taper_radius_mm), link_taper(points, link_nodes, spacing_mm))
    frozen = taper <= 0.0
    frozen[outer_nodes] = True
    # Samples live where the warp acts in full: a sample whose kernel covers tapered or frozen nodes
    # alone could hardly be identified from any deformation.
    free = (taper >= 1.0) & ~frozen
    if not np.any(free):
        raise InputError("no free region: every node is on the outer surface or near an attachment link")
    if n_samples > free.sum():
        raise InputError(f"more MLS samples ({n_samples}) than free nodes ({int(free.sum())})")

    cand = node_uv[free]
    dens = np.ones(len(cand)) if density is None else np.asarray(density(cand), dtype=np.float64)
    samples = place_samples(cand, dens, n_samples, seed=seed)
    area = np.ptp(cand[:, 0]) * np.ptp(cand[:, 1])
    spacing = np.sqrt(max(area, 1e-12) / n_samples)
    if area <= 1e-12:  # a 1-D free region (a bar): spacing along its length
        spacing = max(np.ptp(cand[:, 0]), np.ptp(cand[:, 1])) / n_samples
    width = tol.MLS_KERNEL_SPACING_FACTOR * spacing
    phi = mls_weights(node_uv, samples, width) * taper[:, None]
    phi[frozen] = 0.0
    phi[np.abs(phi) < 1e-14] = 0.0
    jac = (phi[:, None, :] * offset[:, :, None]).reshape(3 * n, n_samples)
    jac[np.abs(jac) < 1e-14] = 0.0
    return ThicknessField(
        points.copy(),
        sp.csr_matrix(jac),
        phi,
        offset,
        frozen,
        samples,
        node_uv,
        width,
        np.asarray(inner_nodes, dtype=np.int64),
        taper,
    )


def check_min_thickness(field: ThicknessField, min_thickness_mm: float) -> None:
    """Refuse a minimum thickness that no free inner node can have (above the available gap)."""
    if min_thickness_mm < 0:
        raise InputError(f"minimum thickness must not be negative, got {min_thickness_mm:g} mm")
    if min_thickness_mm == 0:
        return
    gap = np.linalg.norm(field.offset_mm[field.inner_nodes], axis=1)
    free_inner = ~field.frozen[field.inner_nodes]
    if free_inner.any() and min_thickness_mm > gap[free_inner].max():
        raise InputError(
            f"minimum thickness {min_thickness_mm:g} mm is above the available gap "
            f"(at most {gap[free_inner].max():.3g} mm)"
        )


def thin_spots(field: ThicknessField, min_thickness_mm: float) -> dict:
    """Where the head leaves less than the minimum thickness before any design (the warp only thins,
    so no design can meet the minimum there): count of inner nodes, their share and the thinnest gap."""
    gap = field.gap_mm
    thin = gap < min_thickness_mm
    return {
        "inner_nodes": int(thin.sum()),
        "share": float(thin.mean()) if len(gap) else 0.0,
        "gap_min_mm": float(gap.min()) if len(gap) else 0.0,
        "min_thickness_mm": float(min_thickness_mm),
    }
