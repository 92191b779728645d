"""Test specimens of the material measurements and their eighth-symmetry tetrahedral meshes.

The paper (Sec. 9) pulls a 55 x 5 x 2 mm bar and compresses a 50 mm diameter x 12 mm cylinder. Both
specimens and both kinds of boundary condition are symmetric about three planes, so only one eighth is
meshed: the bar's x >= 0, y >= 0, z >= 0 part (length along x) and the cylinder's quarter disk x, y >= 0
of the upper half (axis z). Symmetry planes get zero normal displacement; the loaded face moves by half
the grip displacement; the specimen's force is 4 x the loaded face's force (a quarter of the cross
section is meshed).

Boundary conditions on the loaded face:
- bar "clamped" (default): the grip holds the end face, all three components prescribed;
- bar "sliding": only the axial component prescribed, the face may contract freely (homogeneous state);
- cylinder "frictionless" (default): only the axial component prescribed (lubricated platens);
- cylinder "bonded": all components prescribed (glued or high-friction platens, the face cannot expand).

Specimens are written `bar:LxWxT[:clamped|sliding]` or `cylinder:DxH[:frictionless|bonded]` in mm.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from worker.engine.errors import InputError

from . import tolerances

BAR_CONDITIONS = ("clamped", "sliding")
CYLINDER_CONDITIONS = ("frictionless", "bonded")


@dataclass(frozen=True)
class Specimen:
    """One test specimen. kind "bar": dimensions (length, width, thickness) in mm, pulled along its length;
    kind "cylinder": dimensions (diameter, height) in mm, compressed along its axis."""

    kind: str
    dimensions_mm: tuple[float, ...]
    condition: str

    @property
    def test(self) -> str:
        return "tension" if self.kind == "bar" else "compression"

    @property
    def gauge_length_mm(self) -> float:
        """Grip (platen) separation at rest: strain = grip displacement / gauge length."""
        return self.dimensions_mm[0] if self.kind == "bar" else self.dimensions_mm[1]

    @property
    def cross_section_mm2(self) -> float:
        """Undeformed cross section: nominal stress = force / cross section."""
        if self.kind == "bar":
            return self.dimensions_mm[1] * self.dimensions_mm[2]
        return math.pi * self.dimensions_mm[0] ** 2 / 4.0

    @property
    def axis(self) -> int:
        return 0 if self.kind == "bar" else 2

    def describe(self) -> str:
        return f"{self.kind}:{'x'.join(f'{d:g}' for d in self.dimensions_mm)}:{self.condition}"


DEFAULT_TENSION_SPECIMEN = Specimen("bar", (55.0, 5.0, 2.0), "clamped")
DEFAULT_COMPRESSION_SPECIMEN = Specimen("cylinder", (50.0, 12.0), "frictionless")

_SPEC = re.compile(r"^\s*(bar|cylinder)\s*:\s*([0-9.eE+\-x]+)\s*(?::\s*([a-z]+))?\s*$")


def parse_specimen(text: str) -> Specimen:
    """`bar:55x5x2`, `bar:55x5x2:sliding`, `cylinder:50x12`, `cylinder:50x12:bonded` -> Specimen."""
    match = _SPEC.match(text)
    if not match:
        raise InputError(
            f"specimen {text!r} is not bar:LxWxT[:clamped|sliding] or cylinder:DxH[:frictionless|bonded]"
        )
    kind, dims_text, condition = match.group(1), match.group(2), match.group(3)
    try:
        dims = tuple(float(d) for d in dims_text.split("x"))
    except ValueError:
        raise InputError(f"specimen {text!r}: dimensions must be numbers in mm separated by 'x'") from None
    expected = 3 if kind == "bar" else 2
    if len(dims) != expected or not all(math.isfinite(d) and d > 0 for d in dims):
        raise InputError(f"specimen {text!r}: a {kind} needs {expected} positive dimensions in mm")
    allowed = BAR_CONDITIONS if kind == "bar" else CYLINDER_CONDITIONS
    condition = condition or allowed[0]
    if condition not in allowed:
        raise InputError(f"specimen {text!r}: a {kind}'s boundary condition is one of {', '.join(allowed)}")
    return Specimen(kind, dims, condition)


@dataclass
class SpecimenMesh:
    """Eighth-symmetry tetrahedral mesh of a specimen with its boundary node sets.

    points_mm: (n, 3) float, mm, in full-specimen coordinates (origin at the centre), all >= 0.
    tets: (m, 4) int64, positively oriented. symmetry_nodes[a]: nodes on the plane coordinate a = 0.
    loaded_nodes: nodes on the grip / platen face. force_multiplier: specimen force / face force.
    """

    specimen: Specimen
    points_mm: np.ndarray
    tets: np.ndarray
    symmetry_nodes: tuple[np.ndarray, np.ndarray, np.ndarray]
    loaded_nodes: np.ndarray
    force_multiplier: float
    element_size_mm: float

    @property
    def n_nodes(self) -> int:
        return len(self.points_mm)


def _grid_tets(shape: tuple[int, int, int]) -> np.ndarray:
    """Kuhn split of every cell of a structured (nx, ny, nz)-cell grid into 6 tetrahedra.

    All cells use the same split, so face diagonals match between neighbours (a conforming mesh).
    Node index of grid vertex (i, j, k) is (i * (ny + 1) + j) * (nz + 1) + k.
    """
    nx, ny, nz = shape
    i, j, k = np.meshgrid(np.arange(nx), np.arange(ny), np.arange(nz), indexing="ij")
    base = np.stack([i.ravel(), j.ravel(), k.ravel()], axis=1)

    def index(offset: np.ndarray) -> np.ndarray:
        v = base + offset
        return (v[:, 0] * (ny + 1) + v[:, 1]) * (nz + 1) + v[:, 2]

    unit = np.eye(3, dtype=int)
    tets = []
    for order in ((0, 1, 2), (0, 2, 1), (1, 0, 2), (1, 2, 0), (2, 0, 1), (2, 1, 0)):
        a = unit[order[0]]
        b = a + unit[order[1]]
        tets.append(np.stack([index(np.zeros(3, int)), index(a), index(b), index(np.ones(3, int))], axis=1))
    return np.concatenate(tets).astype(np.int64)


def _orient(points: np.ndarray, tets: np.ndarray) -> np.ndarray:
    """Swap two vertices of every negatively oriented tetrahedron; refuse degenerate ones."""
    p = points[tets]
    volume6 = np.einsum("ij,ij->i", np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), p[:, 3] - p[:, 0])
    if np.any(np.abs(volume6) < 1e-12 * np.max(np.abs(volume6))):
        raise InputError(
            "specimen mesh has degenerate tetrahedra (dimensions too small for the element size)"
        )
    tets = tets.copy()
    flip = volume6 < 0
    tets[flip, 1], tets[flip, 2] = tets[flip, 2].copy(), tets[flip, 1].copy()
    return tets


def _cells(length_mm: float, size_mm: float, minimum: int) -> int:
    return max(minimum, int(math.ceil(length_mm / size_mm - 1e-9)))


def graded_axis(length_mm: float, fine_mm: float, growth: float, coarse_mm: float) -> np.ndarray:
    """Node coordinates on [0, length] with spacing `fine_mm` at `length` growing by `growth` per cell
    towards 0, capped at `coarse_mm` (the stress concentrates at the grip / platen edge, not inside)."""
    widths, total = [], 0.0
    width = fine_mm
    while total < length_mm - 1e-9:
        widths.append(width)
        total += width
        width = min(width * growth, coarse_mm)
    widths = np.array(widths) * (length_mm / total)  # stretch the cells slightly to fit exactly
    if len(widths) < 2:
        widths = np.full(2, length_mm / 2)
    edges = length_mm - np.concatenate([[0.0], np.cumsum(widths)])
    edges[-1] = 0.0
    return edges[::-1].copy()


def default_element_size_mm(specimen: Specimen) -> float:
    """Edge length at the grip/platen that keeps the force's discretization error below 0.5 %."""
    return {
        "clamped": tolerances.BAR_CLAMPED_ELEMENT_SIZE_MM,
        "sliding": tolerances.HOMOGENEOUS_ELEMENT_SIZE_MM,
        "frictionless": tolerances.HOMOGENEOUS_ELEMENT_SIZE_MM,
        "bonded": tolerances.CYLINDER_BONDED_ELEMENT_SIZE_MM,
    }[specimen.condition]


def mesh_specimen(specimen: Specimen, element_size_mm: float | None = None) -> SpecimenMesh:
    """Structured eighth-symmetry tetrahedral mesh, element edge about element_size_mm at the loaded face.

    Away from the loaded face the cells grow by tolerances.MESH_GROWTH up to
    tolerances.MESH_COARSE_FACTOR x the fine size. Sliding grips and frictionless platens deform the
    specimen homogeneously, which linear tetrahedra represent exactly, so their default mesh is coarse.
    """
    size = float(element_size_mm or default_element_size_mm(specimen))
    if not size > 0:
        raise InputError(f"element size must be positive, got {size}")
    growth, coarse = tolerances.MESH_GROWTH, tolerances.MESH_COARSE_FACTOR * size
    if specimen.kind == "bar":
        half = np.array(specimen.dimensions_mm) / 2.0
        # graded towards the grip (x) and the outer faces (y, z): the clamped grip's edges carry the
        # stress concentration that limits the force's accuracy
        axes = [graded_axis(h, size, growth, coarse) for h in half]
        shape = tuple(len(a) - 1 for a in axes)
        points = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
        loaded = np.flatnonzero(points[:, 0] == half[0])
    else:
        radius, half_height = specimen.dimensions_mm[0] / 2.0, specimen.dimensions_mm[1] / 2.0
        # The unit square mapped onto the quarter disk, graded towards the rim r = 1 and the platen.
        ring = graded_axis(radius, size, growth, coarse) / radius
        heights = graded_axis(half_height, size, growth, coarse)
        n = len(ring) - 1
        i, j, z = (a.ravel() for a in np.meshgrid(np.arange(n + 1), np.arange(n + 1), heights, indexing="ij"))
        # Concentric (Shirley-Chiu) map by grid index: node (i, j) sits on ring max(i, j) (graded radius)
        # at an angle evenly spaced along its ring, so the rim is a regular polygon of 2n chords.
        k = np.maximum(i, j)
        r = ring[k]
        phi = np.where(
            i >= j, (np.pi / 4) * j / np.maximum(i, 1), np.pi / 2 - (np.pi / 4) * i / np.maximum(j, 1)
        )
        # Scale radially so the polygonal cross section has the disk's exact area (theta = chord angle):
        # otherwise every force would be low by ~theta^2/6.
        theta = (np.pi / 2) / (2 * n)
        r = r * radius * math.sqrt(theta / math.sin(theta))
        points = np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)
        points[phi == np.pi / 2, 0] = 0.0
        points[phi == 0.0, 1] = 0.0
        shape = (n, n, len(heights) - 1)
        loaded = np.flatnonzero(points[:, 2] == half_height)
    tets = _orient(points, _grid_tets(shape))
    symmetry = tuple(np.flatnonzero(points[:, a] == 0.0) for a in range(3))
    return SpecimenMesh(specimen, points, tets, symmetry, loaded, 4.0, size)


def locate_points(mesh: SpecimenMesh, points_mm: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Tetrahedron and barycentric weights of each point, after folding it into the meshed eighth.

    points_mm: (k, 3) rest positions in full-specimen coordinates. Returns (tet index (k,), barycentric
    weights (k, 4), sign (k, 3)): the displacement at the original point is sign * interpolated
    displacement (mirror symmetry flips the components normal to each plane crossed).
    Raises InputError for points outside the specimen.
    """
    query = np.asarray(points_mm, dtype=float)
    sign = np.where(query < 0.0, -1.0, 1.0)
    folded = np.abs(query)
    corners = mesh.points_mm[mesh.tets]
    centroids = corners.mean(axis=1)
    tree = cKDTree(centroids)
    k = min(32, len(centroids))
    _, candidates = tree.query(folded, k=k)
    d = corners[:, 1:] - corners[:, :1]  # (m, 3, 3) edge vectors as rows
    inv = np.linalg.inv(np.transpose(d, (0, 2, 1)))
    best_tet = np.empty(len(query), dtype=np.int64)
    best_w = np.empty((len(query), 4))
    scale = np.max(mesh.points_mm) * 1e-6
    everything = np.arange(len(corners))

    def weights_in(tets: np.ndarray, point: np.ndarray) -> tuple[int, np.ndarray, float]:
        lam = np.einsum("tij,tj->ti", inv[tets], point - corners[tets, 0])
        w = np.concatenate([1.0 - lam.sum(axis=1, keepdims=True), lam], axis=1)
        worst = w.min(axis=1)
        pick = int(np.argmax(worst))
        return pick, w[pick], float(worst[pick])

    for row, tets in enumerate(candidates):
        pick, w, worst = weights_in(tets, folded[row])
        if worst < -1e-9:
            # elongated cells: the nearest centroids may miss the containing tet; search all of them
            tets = everything
            pick, w, worst = weights_in(tets, folded[row])
        if worst < -1e-6 - scale:
            raise InputError(
                f"displacement-field point {row + 1} at {query[row].round(3).tolist()} mm lies outside the "
                f"{mesh.specimen.describe()} specimen"
            )
        best_tet[row], best_w[row] = tets[pick], w
    return best_tet, best_w, sign
