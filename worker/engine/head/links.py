"""Attachment links: which skin nodes each link holds, and the constraints they impose (paper Sec. 7/9).

Inner-surface nodes in a moving link's region follow that link's rigid motion m(p_act); nodes of a static
link stay at rest; the rest of the inner surface is free. A region is given as outer-scan vertex indices
(the nodes under those vertices: each inner node belongs to the scan vertex nearest to it), as tet-mesh
node ids, or as an attachment surface plus a distance. Selection works on any set of candidate points, so
the bundle check can run it on the inner surface before any tet mesh exists.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import trimesh
from scipy.spatial import cKDTree

from worker.engine.errors import InputError
from worker.engine.fem import Dirichlet, PathConstraint


def scan_vertex_under(points_mm: np.ndarray, outer_mm: np.ndarray, inner_mm: np.ndarray | None) -> np.ndarray:
    """For each point (k, 3) near the head side of the skin, the index of the outer-scan vertex it lies
    under: the vertex whose inner-surface counterpart (inner_mm, same order as outer_mm) or whose own
    position, whichever is nearer, is closest. Without an inner surface, the nearest scan vertex."""
    n = len(outer_mm)
    reference = outer_mm if inner_mm is None else np.concatenate([outer_mm, inner_mm])
    _, nearest = cKDTree(reference).query(points_mm)
    return nearest % n


def select_region(
    region: dict[str, Any],
    candidate_ids: np.ndarray,
    candidate_mm: np.ndarray,
    candidate_scan_vertex: np.ndarray,
) -> np.ndarray:
    """Ids (subset of candidate_ids) that a region selects. candidate_mm: (k, 3) positions of the
    candidates; candidate_scan_vertex: (k,) the scan vertex each candidate lies under."""
    if "inner_nodes" in region:
        return np.intersect1d(candidate_ids, region["inner_nodes"])
    if "scan_vertices" in region:
        return candidate_ids[np.isin(candidate_scan_vertex, region["scan_vertices"])]

    surface = region["surface"]
    mesh = trimesh.Trimesh(surface.vertices_mm, surface.faces, process=False)
    _, distance, _ = trimesh.proximity.closest_point(mesh, candidate_mm)
    return candidate_ids[distance <= region["distance_mm"]]


def select_link_nodes(
    links: Sequence[Any],
    inner_ids: np.ndarray,
    rim_ids: np.ndarray,
    points_mm: np.ndarray,
    scan_vertex: np.ndarray,
    nearest_reference_mm: np.ndarray | None = None,
) -> dict[str, np.ndarray]:
    """Node ids per link name. links: LinkSpec-like objects (name, kind, region). inner_ids / rim_ids:
    candidate node ids on the head surface and on the rim walls (rim nodes only for regions with
    include_rim). scan_vertex: (n_points,) the scan vertex each point lies under (`scan_vertex_under`).
    A node claimed by an earlier link is not given to a later one.

    nearest_reference_mm: for tet meshes coarser than a small link (no node lies under its scan
    vertices), the per-scan-vertex reference points (outer then inner, as in `scan_vertex_under`);
    the link then takes the free candidate nodes nearest to its region (within 1.5x the nearest).
    Raises InputError naming the link when it selects no node."""
    taken = np.zeros(len(points_mm), dtype=bool)
    selected: dict[str, np.ndarray] = {}
    for index, link in enumerate(links):
        candidates = np.union1d(inner_ids, rim_ids) if link.region.get("include_rim") else inner_ids
        candidates = candidates[~taken[candidates]]
        nodes = select_region(link.region, candidates, points_mm[candidates], scan_vertex[candidates])
        if (
            nodes.size == 0
            and nearest_reference_mm is not None
            and "scan_vertices" in link.region
            and candidates.size
        ):
            n = len(nearest_reference_mm) // 2
            region = np.asarray(link.region["scan_vertices"])
            anchors = nearest_reference_mm[np.concatenate([region, region + n])]
            distance, _ = cKDTree(anchors).query(points_mm[candidates])
            nodes = candidates[distance <= 1.5 * distance.min()]
        if nodes.size == 0:
            raise InputError(
                f"project.json: head.links[{index}] ({link.name}): region selects no inner-surface node"
            )
        taken[nodes] = True
        selected[link.name] = nodes
    return selected


def release_crushed_elements(
    links: Sequence[Any], nodes: dict[str, np.ndarray], tets: np.ndarray
) -> tuple[dict[str, np.ndarray], int]:
    """Free the link nodes that would crush an element: a tet whose four nodes all belong to links
    that move differently (the jaw's and a static link's, where their regions meet within one element)
    is prescribed a deformation that no free node can relieve, so its energy grows without bound as
    the links part or close, and the solve fails long before the actuators reach their range. In each
    such tet the link holding most of its nodes keeps them (ties: the earlier link) and the others'
    are released; static links count as one, since none of them moves. Returns the new node sets and
    the number of nodes released; raises InputError for a link left without nodes."""
    n = int(tets.max()) + 1 if len(tets) else 0
    group = np.full(n, -1)
    static_group = next((i for i, link in enumerate(links) if link.kind != "moving"), len(links))
    for index, link in enumerate(links):
        group[nodes[link.name]] = index if link.kind == "moving" else static_group
    tet_groups = group[tets]
    crushed = np.all(tet_groups >= 0, axis=1) & (tet_groups.min(axis=1) != tet_groups.max(axis=1))
    released = np.zeros(n, dtype=bool)
    for row, members in zip(tet_groups[crushed], tets[crushed], strict=True):
        values, counts = np.unique(row, return_counts=True)  # sorted: ties go to the earlier link
        keeper = values[np.argmax(counts)]
        released[members[row != keeper]] = True
    if not released.any():
        return nodes, 0
    kept = {}
    for index, link in enumerate(links):
        kept[link.name] = nodes[link.name][~released[nodes[link.name]]]
        if kept[link.name].size == 0:
            raise InputError(
                f"project.json: head.links[{index}] ({link.name}): every node of the region "
                "shares an element with another link's; give the link a larger region or "
                "mesh the skin finer"
            )
    return kept, int(released.sum())


def link_constraints(
    links: Sequence[Any], nodes: dict[str, np.ndarray], transforms: dict[str, np.ndarray]
) -> list[Any]:
    """FEM constraints: a rigid transform (4x4) for each moving link, rest positions for each static
    link, in link order."""
    constraints = []
    for link in links:
        matrix = transforms[link.name] if link.kind == "moving" else np.eye(4)
        constraints.append(Dirichlet.transform(nodes[link.name], matrix))
    return constraints


def link_paths(
    links: Sequence[Any],
    nodes: dict[str, np.ndarray],
    transforms_at: Callable[[float], dict[str, np.ndarray]],
) -> list[Any]:
    """Constraints that move every moving link along `transforms_at(t)` (a dict of 4x4 per moving
    link for load fraction t) and hold every static link, in link order. A jaw driven this way turns
    about its hinge, where a ramp of its final transform swings its nodes' centroid along a chord."""

    def carried(name: str):
        def positions_at(t: float, rest_mm: np.ndarray) -> np.ndarray:
            matrix = transforms_at(t)[name]
            return rest_mm @ matrix[:3, :3].T + matrix[:3, 3]

        return positions_at

    constraints: list[Any] = []
    for link in links:
        if link.kind == "moving":
            constraints.append(PathConstraint(nodes[link.name], carried(link.name)))
        else:
            constraints.append(Dirichlet.transform(nodes[link.name], np.eye(4)))
    return constraints
