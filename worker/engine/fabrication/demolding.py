"""Demoldability of each mold part, checked on the finished solids (not on how they were built).

A part can be pulled off along its direction d when (1) no cavity face of it opposes d by more than
the draft tolerance -- a face whose outward normal m (pointing into the silicone) has m.d > sin(tol)
would have to move through the skin -- and (2) nothing still in place lies ahead of it along d: rays
from the centroids of its cavity faces and from its vertices off the skin, cast along d, hit neither
the skin nor any part removed after it. Parts are removed in order (the core first, then the front
part, then the sectors). The core is judged the same way, but the skin is flexible and is peeled off
it, so its undercuts say where the silicone must stretch rather than whether the mold works.
Cavity faces smaller than a printer resolves are counted but not judged.
"""

from __future__ import annotations

from typing import Any

import manifold3d as m3d
import numpy as np
import trimesh

from . import tolerances
from .solids import to_arrays
from .visibility import blocked


def check_parts(
    parts: list, cavity: m3d.Manifold, cavity_tags: dict[str, Any], draft_tolerance_deg: float
) -> list[dict[str, Any]]:
    """Fill each part's `check` (and return them): draft and line-of-sight figures, `demoldable`."""
    cavity_vertices, cavity_faces = to_arrays(cavity)
    limit = np.sin(np.radians(draft_tolerance_deg))
    results = []
    for index, part in enumerate(parts):
        vertices, faces = to_arrays(part.solid)
        tri = vertices[faces]
        cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        area = 0.5 * np.linalg.norm(cross, axis=1)
        normal = cross / np.maximum(2 * area, 1e-300)[:, None]
        centers = tri.mean(axis=1)
        on_cavity = cavity_triangles(part.solid, cavity_tags)
        d = np.asarray(part.pull_direction, dtype=float)
        opposing = (normal @ d) > limit
        # Faces smaller than a printer resolves (Boolean slivers, whose normals are noise besides)
        # cannot form a feature that holds the silicone: counted, not judged.
        tiny = area <= tolerances.SLIVER_AREA_MM2
        undercut = on_cavity & opposing & ~tiny
        # The sheet test casts one ray per undercut face; the core's many (the skin peels off it)
        # would make it slow and they decide nothing, so it runs for the rigid parts only.
        sheets = (
            _zero_thickness(vertices, faces, centers, normal, undercut)
            if part.role != "core"
            else np.zeros(len(faces), dtype=bool)
        )
        undercut &= ~sheets
        # Obstacles: the skin and every part removed later.
        obstacle_vertices = [cavity_vertices]
        obstacle_faces = [cavity_faces]
        offset = len(cavity_vertices)
        for later in parts[index + 1 :]:
            v, f = to_arrays(later.solid)
            obstacle_vertices.append(v)
            obstacle_faces.append(f + offset)
            offset += len(v)
        obstacles_v, obstacles_f = np.vstack(obstacle_vertices), np.vstack(obstacle_faces)
        shared = _on_surface(
            vertices,
            obstacles_v[len(cavity_vertices) :],
            obstacles_f[len(cavity_faces) :] - len(cavity_vertices),
        )
        probes = _probes(vertices, faces, centers, on_cavity & ~tiny, on_cavity, shared, index)
        # Start each ray just ahead so a point lying on an obstacle's surface does not hit it.
        hits = blocked(
            probes + tolerances.RAY_OFFSET_MM * d, d, obstacles_v, obstacles_f, tolerances.RAY_OFFSET_MM
        )
        measured = on_cavity & ~tiny
        draft = np.degrees(np.arcsin(np.clip(-(normal[measured] @ d), -1, 1)))
        check = {
            "cavity_area_mm2": float(area[on_cavity].sum()),
            "min_draft_deg": float(draft.min()) if len(draft) else None,
            "undercut_faces": int(undercut.sum()),
            "undercut_area_mm2": float(area[undercut].sum()),
            "zero_thickness_contacts": int(sheets.sum()),
            "sub_resolution_cavity_faces": int((on_cavity & tiny).sum()),
            "sub_resolution_cavity_area_mm2": float(area[on_cavity & tiny].sum()),
            "rays_cast": int(len(probes)),
            "rays_blocked": int(hits.sum()),
            "draft_tolerance_deg": draft_tolerance_deg,
        }
        check["demoldable"] = check["undercut_faces"] == 0 and check["rays_blocked"] == 0
        part.check = check
        results.append(check)
    return results


def _probes(
    vertices: np.ndarray,
    faces: np.ndarray,
    centers: np.ndarray,
    judged: np.ndarray,
    on_cavity: np.ndarray,
    shared: np.ndarray,
    seed: int,
) -> np.ndarray:
    """(k, 3) mm: the points whose rays along the pull must run free, at most MAX_RAYS_PER_PART.

    judged: (m,) the cavity faces probed at their centroids; shared: (n,) vertices at the position of
    an obstacle's (a part removed later, cut from the same solid or touching it).
    """
    # Contact is probed at face centroids; vertices lying on the skin or on a later part are only the
    # corners of that contact (a ray from a silhouette corner grazes the other solid's face at its
    # edge), so they are left out, and the faces wholly on a later part are probed at their centroids.
    on_skin = np.zeros(len(vertices), dtype=bool)
    on_skin[faces[on_cavity].ravel()] = True
    touching = ~on_cavity & shared[faces].all(axis=1)
    probes = np.vstack([centers[judged | touching], vertices[~on_skin & ~shared]])
    if len(probes) > tolerances.MAX_RAYS_PER_PART:
        pick = np.random.default_rng(seed).choice(len(probes), tolerances.MAX_RAYS_PER_PART, replace=False)
        probes = probes[np.sort(pick)]
    return probes


def rays_blocked_by(
    part: Any,
    obstacle: m3d.Manifold,
    cavity_tags: dict[str, Any],
    already: m3d.Manifold | None = None,
    seed: int = 0,
) -> int:
    """How many of the rays `check_parts` casts for the part hit `obstacle` (and, given `already`, hit
    it before that: a ray `already` stops first is not one the obstacle stops): whether a solid left
    in place after the part would stop it."""
    vertices, faces = to_arrays(part.solid)
    tri = vertices[faces]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    obstacle_vertices, obstacle_faces = to_arrays(obstacle)
    shared = _on_surface(vertices, obstacle_vertices, obstacle_faces)
    on_cavity = cavity_triangles(part.solid, cavity_tags)
    probes = _probes(
        vertices,
        faces,
        tri.mean(axis=1),
        on_cavity & (area > tolerances.SLIVER_AREA_MM2),
        on_cavity,
        shared,
        seed,
    )
    d = np.asarray(part.pull_direction, dtype=float)
    hits = blocked(
        probes + tolerances.RAY_OFFSET_MM * d, d, obstacle_vertices, obstacle_faces, tolerances.RAY_OFFSET_MM
    )
    if already is not None and hits.any():
        # Only where `already` is met first: behind it the obstacle stops nothing that moves this way.
        starts = probes[hits] + tolerances.RAY_OFFSET_MM * d
        first_obstacle = _first_hit_mm(starts, d, obstacle_vertices, obstacle_faces)
        first_already = _first_hit_mm(starts, d, *to_arrays(already))
        hits[hits] = first_obstacle < first_already
    return int(hits.sum())


def _first_hit_mm(
    starts: np.ndarray, direction: np.ndarray, vertices: np.ndarray, faces: np.ndarray
) -> np.ndarray:
    """(k,) mm: how far along `direction` each ray first meets the surface past RAY_OFFSET_MM (inf: never)."""
    mesh = trimesh.Trimesh(vertices, faces, process=False)
    rays = np.repeat(direction[None, :], len(starts), axis=0)
    with np.errstate(divide="ignore", invalid="ignore"):  # Boolean slivers of no area among the faces
        locations, ray, _ = mesh.ray.intersects_location(starts, rays, multiple_hits=True)
    result = np.full(len(starts), np.inf)
    if len(ray):
        ahead = (np.asarray(locations).reshape(-1, 3) - starts[ray]) @ direction
        keep = ahead > tolerances.RAY_OFFSET_MM
        np.minimum.at(result, ray[keep], ahead[keep])
    return result


def _on_surface(points: np.ndarray, vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(k,) bool: each point lies on the triangle surface (a vertex of it, or on an edge or face: where
    two solids cut from one meet, one's vertex may sit on the other's edge)."""
    result = np.isin(_position_keys(points), _position_keys(vertices))
    if len(faces) == 0:
        return result
    low, high = vertices.min(axis=0) - 1e-6, vertices.max(axis=0) + 1e-6
    near = np.flatnonzero(~result & (points >= low).all(axis=1) & (points <= high).all(axis=1))
    if len(near):
        _, distance, _ = trimesh.proximity.closest_point(
            trimesh.Trimesh(vertices, faces, process=False), points[near]
        )
        result[near[distance < tolerances.ON_SURFACE_MM]] = True
    return result


def _position_keys(points: np.ndarray) -> np.ndarray:
    """(n,) one value per exact position (the three coordinates' bytes), for set look-ups."""
    return np.ascontiguousarray(points, dtype=np.float64).view(np.dtype((np.void, 24))).ravel()


def _zero_thickness(
    vertices: np.ndarray, faces: np.ndarray, centers: np.ndarray, normal: np.ndarray, rows: np.ndarray
) -> np.ndarray:
    """(m,) bool among `rows`: faces behind which the part has no thickness (a sheet, not material).

    Where a cutting surface coincides with the skin a Boolean may leave a zero-thickness sheet on
    the cavity; it cannot grip anything. Measured by a ray from the face into the part.
    """
    result = np.zeros(len(faces), dtype=bool)
    index = np.flatnonzero(rows)
    if len(index) == 0:
        return result
    mesh = trimesh.Trimesh(vertices, faces, process=False)
    origins = centers[index] - 1e-7 * normal[index]
    with np.errstate(divide="ignore", invalid="ignore"):  # Boolean slivers of no area among the faces
        locations, ray_index, triangle = mesh.ray.intersects_location(
            origins, -normal[index], multiple_hits=True
        )
    depth = np.full(len(index), np.inf)
    for ray, location, hit in zip(ray_index, locations, triangle, strict=True):
        if hit != index[ray]:
            depth[ray] = min(depth[ray], float(np.linalg.norm(location - origins[ray])))
    result[index] = depth < tolerances.SHEET_THICKNESS_MM
    return result


def cavity_triangles(solid: m3d.Manifold, cavity_tags: dict[str, Any]) -> np.ndarray:
    """(m,) bool: triangles of the solid lying on the skin (by manifold3d provenance, not geometry)."""
    mesh = solid.to_mesh64()
    run_index = np.asarray(mesh.run_index).astype(np.int64) // 3
    run_original = np.asarray(mesh.run_original_id)
    face_id = np.asarray(mesh.face_id).astype(np.int64)
    result = np.zeros(len(np.asarray(mesh.tri_verts)), dtype=bool)
    sweep_run, sweep_base = cavity_tags.get("sweep", (None, 0))
    for run, original in enumerate(run_original):
        rows = slice(run_index[run], run_index[run + 1])
        if original == cavity_tags["cavity"]:
            result[rows] = True
        elif original == sweep_run:
            result[rows] = face_id[rows] < sweep_base
    return result
