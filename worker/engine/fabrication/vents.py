"""Air in the pour: where the cavity traps it, and the vents that let it out.

The mold is filled from below through the injection port with the block standing `up` (the mold's up
direction, +y unless set); the silicone rises and pushes the air ahead of it. Air is trapped under
every local high point of the cavity's ceiling: a place where the cavity's surface, with silicone
below it, is higher than everything around it (a nose tip or chin poured face-up, the lower rim of an
eye opening, a bump of the forehead). Each of those gets its own vent: a thin channel from the high
point upward out of the block.

High points are found on the cavity's surface by their prominence, the depth of the pocket of air
each holds: vertices are taken from the highest down and joined into regions along the surface's
edges (0-dimensional persistence, a watershed turned upside down); a region is born at its peak and
dies where it meets a region with a higher peak, and the height it descended is the peak's
prominence, the depth of air that collects there before it spills to the higher one. A radius test
("higher than every vertex within r") would call a 0.05 mm ripple of the mesh a peak and merge two
real ones closer than r; prominence sees neither. Peaks shallower than `VENT_MIN_PROMINENCE_MM` are
left out (a bubble that thin is below what the skin shows), and so are peaks whose silicone lies above
them (the surface's outward normal points down there: the tip of a core insert is a floor, air leaves
it).
"""

from __future__ import annotations

from dataclasses import dataclass

import manifold3d as m3d
import numpy as np
import scipy.sparse as sp
import trimesh

from . import tolerances
from .skin import LABEL_NAMES, vertex_normals
from .solids import cylinder_between, to_arrays
from .visibility import blocked


@dataclass
class HighPoint:
    """A local high point of the cavity: vertex index, position (3,) mm, prominence (mm; the highest
    point's is its height above the cavity's lowest point)."""

    vertex: int
    point_mm: np.ndarray
    prominence_mm: float


def high_points(
    vertices_mm: np.ndarray,
    faces: np.ndarray,
    up: np.ndarray,
    min_prominence_mm: float = tolerances.VENT_MIN_PROMINENCE_MM,
) -> list[HighPoint]:
    """The ceiling's local high points of a closed outward surface, highest first.

    vertices_mm: (n, 3) float, mm; faces: (m, 3) int, outward; up: (3,) unit vector (against gravity).
    """
    vertices = np.asarray(vertices_mm, dtype=float)
    height = vertices @ np.asarray(up, dtype=float)
    prominence = _prominence(height, _neighbours(np.asarray(faces), len(vertices)))
    ceiling = vertex_normals(vertices, np.asarray(faces)) @ np.asarray(up, dtype=float) > 0
    peaks = np.flatnonzero(ceiling & (prominence >= min_prominence_mm))
    peaks = peaks[np.argsort(-height[peaks], kind="stable")]
    return [HighPoint(int(v), vertices[v].copy(), float(prominence[v])) for v in peaks]


def _neighbours(faces: np.ndarray, n: int) -> sp.csr_matrix:
    edges = faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
    graph = sp.coo_matrix((np.ones(len(edges)), (edges[:, 0], edges[:, 1])), shape=(n, n)).tocsr()
    return (graph + graph.T).tocsr()


def _prominence(height: np.ndarray, graph: sp.csr_matrix) -> np.ndarray:
    """(n,) mm: each vertex's prominence as a peak of `height` on the graph (0 for non-peaks; the
    highest vertex gets its height above the lowest). Union-find from the top down, elder rule."""
    order = np.argsort(-height, kind="stable")
    parent = np.full(len(height), -1, dtype=np.int64)  # -1: not reached yet; a root is its region's peak
    prominence = np.zeros(len(height))

    def root(v: int) -> int:
        while parent[v] != v:
            parent[v] = parent[parent[v]]
            v = int(parent[v])
        return v

    indptr, indices = graph.indptr, graph.indices
    for v in order.tolist():
        roots = {root(int(u)) for u in indices[indptr[v] : indptr[v + 1]] if parent[u] >= 0}
        if not roots:
            parent[v] = v
            continue
        eldest = max(roots, key=lambda r: (height[r], -r))
        for r in roots - {eldest}:
            prominence[r] = height[r] - height[v]
            parent[r] = eldest
        parent[v] = eldest
    top = int(order[0])
    prominence[top] = float(height[top] - height.min())
    return prominence


def vent_path(
    point_mm: np.ndarray, up: np.ndarray, radius_mm: float, vertices_mm: np.ndarray, faces: np.ndarray
) -> tuple[np.ndarray, float | None]:
    """Direction of the vent from a high point, and its length (mm) when it must end in the cavity.

    Straight up when the channel's centre line and four lines on its wall miss the skin, else the least
    tilted rising direction that does (rings of `VENT_TILTS_DEG`); the length is then None: out of the
    block. Where every direction meets the skin (the lower lip under a closed mouth, under the nose)
    the vent goes straight up into the cavity above, whose own vents let the air out, and ends just
    inside it: a short sprue on the cast, to trim.
    """
    up = np.asarray(up, dtype=float)
    side, other = _across(up)
    candidates = [up]
    for tilt in np.radians(tolerances.VENT_TILTS_DEG):
        for azimuth in np.linspace(0.0, 2 * np.pi, 12, endpoint=False):
            candidates.append(
                np.cos(tilt) * up + np.sin(tilt) * (np.cos(azimuth) * side + np.sin(azimuth) * other)
            )
    for direction in candidates:
        if _channel_clear(point_mm, direction, radius_mm, vertices_mm, faces):
            return direction, None
    return up, _first_hit_mm(point_mm, up, vertices_mm, faces) + tolerances.CHANNEL_SINK_MM


def _across(direction: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors perpendicular to `direction` and to each other."""
    helper = np.array([1.0, 0.0, 0.0]) if abs(direction[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    a = np.cross(direction, helper)
    a /= np.linalg.norm(a)
    return a, np.cross(direction, a)


def _first_hit_mm(
    point_mm: np.ndarray, direction: np.ndarray, vertices_mm: np.ndarray, faces: np.ndarray
) -> float:
    """Distance from the point along `direction` to the next skin triangle beyond its own surface."""
    mesh = trimesh.Trimesh(vertices_mm, faces, process=False)
    locations, _, _ = mesh.ray.intersects_location([point_mm], [direction], multiple_hits=True)
    ahead = (locations - point_mm) @ direction
    ahead = ahead[ahead > tolerances.RAY_OFFSET_MM]
    return float(ahead.min()) if len(ahead) else 0.0


def _channel_clear(
    point_mm: np.ndarray, direction: np.ndarray, radius_mm: float, vertices_mm: np.ndarray, faces: np.ndarray
) -> bool:
    """True when lines along `direction` from the point and from four points on the channel's wall,
    started clear of the high point's own neighbourhood, hit no skin triangle."""
    a, b = _across(direction)
    # Start one channel diameter along the channel: the skin around the high point is below that.
    start = point_mm + 2 * radius_mm * direction
    starts = np.array(
        [start]
        + [
            start + radius_mm * (np.cos(t) * a + np.sin(t) * b)
            for t in np.linspace(0, 2 * np.pi, 4, endpoint=False)
        ]
    )
    return not blocked(starts, direction, vertices_mm, faces, tolerances.RAY_OFFSET_MM).any()


def channel(
    point_mm: np.ndarray, direction: np.ndarray, radius_mm: float, length_mm: float, block: m3d.Manifold
) -> m3d.Manifold:
    """The channel from a cavity point along `direction` out of the block.

    It starts `CHANNEL_SINK_MM` inside the cavity: a cylinder starting at the point itself would meet
    the cavity at that one point only (the surface around a high point lies below it), and air could
    not pass. The parts are cut by the whole cylinder, not by the cylinder less the cavity: that one's
    floor would lie on the parts' cavity faces, and Booleans over coincident faces leave shards.
    """
    start = np.asarray(point_mm, dtype=float) - tolerances.CHANNEL_SINK_MM * np.asarray(direction)
    end = start + (length_mm + tolerances.CHANNEL_SINK_MM) * np.asarray(direction)
    return cylinder_between(start, end, radius_mm) ^ block


def opening_area_mm2(channel_solid: m3d.Manifold, cavity: m3d.Manifold, cavity_run_id: int) -> float:
    """Area (mm²) of the cavity's surface inside the channel: the hole through which air leaves."""
    outside = channel_solid - cavity
    mesh = outside.to_mesh64()
    run_index = np.asarray(mesh.run_index).astype(np.int64) // 3
    vertices, faces = to_arrays(outside)
    tri = vertices[faces]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    total = 0.0
    for run, original in enumerate(np.asarray(mesh.run_original_id)):
        if original == cavity_run_id:
            total += float(area[run_index[run] : run_index[run + 1]].sum())
    return total


@dataclass
class AirChannels:
    """The port and the vents of a cavity in the pour orientation, and their channels as one solid
    (cylinders clipped to the block; they reach into the cavity, which the parts do not hold anyway).

    port_mm: (3,) the cavity's lowest point; vents: one dict per high point (highest first) with
    `point_mm`, `direction`, `prominence_mm`, `surface` (outer / inner / rim), `opening_mm2` and
    `into_cavity_after_mm` (None: out of the block; else where it ends in the cavity above).
    """

    port_mm: np.ndarray
    port_opening_mm2: float
    vents: list[dict]
    solid: m3d.Manifold


def _lowest_point(vertices: np.ndarray, up: np.ndarray) -> np.ndarray:
    """The cavity's lowest vertex; on a flat bottom (vertices within CHANNEL_SINK_MM of the lowest) the
    one nearest their middle, so that the port opens onto the bottom rather than at a corner of it."""
    height = vertices @ up
    low = np.flatnonzero(height <= height.min() + tolerances.CHANNEL_SINK_MM)
    middle = vertices[low].mean(axis=0)
    lowest = low[height[low] <= height.min() + 1e-9]
    return vertices[lowest[np.argmin(np.linalg.norm(vertices[lowest] - middle, axis=1))]].copy()


def _port_on_parting_plane(
    point: np.ndarray,
    up: np.ndarray,
    radius_mm: float,
    min_wall_mm: float,
    planes: list[tuple[np.ndarray, np.ndarray]],
    vertices: np.ndarray,
    faces: np.ndarray,
) -> np.ndarray:
    """The port's point moved onto a parting plane its channel would run beside.

    A channel along a plane between two parts, its wall less than `min_wall_mm` from the plane, leaves
    a strip of one part that thin between them (0.5 mm under a demo skin's chin, where the port sat
    3.4 mm beside the plane below the face); with its axis on the plane each part holds half of it.
    `planes`: (unit normal, unit direction in the plane away from the front axis) of each half-plane
    through the axis. The point moves across the plane onto the cavity's floor there: the first skin
    point met going up from below. Within `CHANNEL_ON_PLANE_MM` of the plane it stays, and it stays
    where the floor on the plane is more than `PORT_MAX_RISE_MM` higher (a rolled prism cap's zigzag
    rim: 7.8 mm higher there, and the sector beside it no longer pulled free).
    """
    for normal, outward in planes:
        offset = float(normal @ point)
        beside = tolerances.CHANNEL_ON_PLANE_MM < abs(offset) < radius_mm + min_wall_mm
        if abs(normal @ up) > 1e-6 or outward @ point <= 0 or not beside:
            continue  # a channel across the plane, the other half of its line, or on it or clear of it
        moved = point - offset * normal
        mesh = trimesh.Trimesh(vertices, faces, process=False)
        below = moved - (float(np.ptp(vertices @ up)) + 1.0) * up  # under the whole cavity
        locations, _, _ = mesh.ray.intersects_location([below], [up], multiple_hits=True)
        if len(locations):
            floor = np.asarray(locations)[np.argmin((np.asarray(locations) - below) @ up)]
            if (floor - point) @ up <= tolerances.PORT_MAX_RISE_MM:
                return floor.copy()
    return point


def air_channels(
    vertices_mm: np.ndarray,
    faces: np.ndarray,
    labels: np.ndarray,
    up: np.ndarray,
    block: m3d.Manifold,
    cavity: m3d.Manifold,
    cavity_run_id: int,
    reach_mm: float,
    port_radius_mm: float,
    vent_radius_mm: float,
    min_prominence_mm: float = tolerances.VENT_MIN_PROMINENCE_MM,
    parting_planes: list[tuple[np.ndarray, np.ndarray]] | None = None,
    min_wall_mm: float = tolerances.MIN_WALL_MM,
) -> AirChannels:
    """Port (from the lowest point straight down; onto a parting plane within `min_wall_mm` of its
    wall, see `_port_on_parting_plane`) and one vent per high point (see `high_points`)."""
    vertices = np.asarray(vertices_mm, dtype=float)
    up = np.asarray(up, dtype=float)
    port_point = _port_on_parting_plane(
        _lowest_point(vertices, up),
        up,
        port_radius_mm,
        min_wall_mm,
        parting_planes or [],
        vertices,
        np.asarray(faces),
    )
    port = channel(port_point, -up, port_radius_mm, reach_mm, block)
    solids = [port]
    vents = []
    for high in high_points(vertices, faces, up, min_prominence_mm):
        direction, length = vent_path(high.point_mm, up, vent_radius_mm, vertices, faces)
        vent = channel(
            high.point_mm, direction, vent_radius_mm, reach_mm if length is None else length, block
        )
        solids.append(vent)
        around = labels[(np.asarray(faces) == high.vertex).any(axis=1)]
        vents.append(
            {
                "point_mm": high.point_mm,
                "direction": direction,
                "prominence_mm": high.prominence_mm,
                "surface": LABEL_NAMES[int(np.bincount(around).argmax())],
                "opening_mm2": opening_area_mm2(vent, cavity, cavity_run_id),
                "into_cavity_after_mm": length,
            }
        )
    return AirChannels(
        port_point,
        opening_area_mm2(port, cavity, cavity_run_id),
        vents,
        m3d.Manifold.batch_boolean(solids, m3d.OpType.Add),
    )
