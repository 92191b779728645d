"""Slits in the skin narrower than the mesher's envelope: where a tet mesh may weld two sides together.

fTetWild keeps its output boundary within an envelope ε of the input, so two sides of the skin closer
than 2ε may be joined by tets that span the gap between them. The demo face's lips are 1.5–2 mm apart
at the middle of the mouth and close to 0.1 mm at its corners; at the test settings ε is 1.35 mm, and
the whole slit lies within reach of the envelope: whether a mesh welds the lips there depends on the
mesher's seed. `slit_report` says how much of the skin is at risk, so a mesh summary shows it; a finer
ε (1e-3 of the diagonal, the default) keeps all but the mouth corners open.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from .surface import vertex_normals

# Two sides of a slit face each other: their normals are at least this far from parallel (cosine).
FACING_COSINE = -0.5


def slit_gaps_mm(vertices_mm: np.ndarray, faces: np.ndarray, reach_mm: float) -> np.ndarray:
    """Per vertex (n,): the distance along its outward normal to the nearest vertex of the surface
    that faces back at it (the other side of a slit), inf where none lies within reach_mm. On a
    closed, outward-oriented surface the normal leaves the material, so such a gap is air between
    two sides of the skin."""
    normals = vertex_normals(vertices_mm, faces)
    tree = cKDTree(vertices_mm)
    pairs = tree.query_pairs(reach_mm, output_type="ndarray")
    gaps = np.full(len(vertices_mm), np.inf)
    if len(pairs) == 0:
        return gaps
    a, b = pairs[:, 0], pairs[:, 1]
    facing = np.einsum("ij,ij->i", normals[a], normals[b]) < FACING_COSINE
    a, b = a[facing], b[facing]
    offset = vertices_mm[b] - vertices_mm[a]
    # Each must lie in front of the other (across the air, not behind through the flesh).
    ahead_of_a = np.einsum("ij,ij->i", offset, normals[a])
    ahead_of_b = -np.einsum("ij,ij->i", offset, normals[b])
    across = (ahead_of_a > 0) & (ahead_of_b > 0)
    distance = np.linalg.norm(offset, axis=1)
    for side in (a, b):
        np.minimum.at(gaps, side[across], distance[across])
    return gaps


def slit_report(
    vertices_mm: np.ndarray, faces: np.ndarray, envelope_mm: float
) -> dict[str, float | int | None]:
    """How much of the surface lies across a slit narrower than twice the envelope (mm): the vertices
    a mesh may weld to the other side, and the narrowest slit found (None when none is that narrow)."""
    gaps = slit_gaps_mm(vertices_mm, faces, reach_mm=2.0 * envelope_mm)
    at_risk = np.isfinite(gaps)
    return {
        "envelope_mm": float(envelope_mm),
        "slit_vertices_within_twice_envelope": int(np.count_nonzero(at_risk)),
        "narrowest_slit_mm": float(gaps[at_risk].min()) if at_risk.any() else None,
    }
