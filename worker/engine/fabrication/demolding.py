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

from . import tolerances
from .solids import to_arrays
from .visibility import blocked


def check_parts(parts: list, cavity: m3d.Manifold, cavity_tags: dict[str, Any],
                draft_tolerance_deg: float) -> list[dict[str, Any]]:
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
        # would make it slow and they decide nothing, so it runs for the rigid outer parts only.
        sheets = (_zero_thickness(vertices, faces, centers, normal, undercut) if part.role == "outer"
                  else np.zeros(len(faces), dtype=bool))
        undercut &= ~sheets
        # Obstacles: the skin and every part removed later.
        obstacle_vertices = [cavity_vertices]
        obstacle_faces = [cavity_faces]
        offset = len(cavity_vertices)
        for later in parts[index + 1:]:
            v, f = to_arrays(later.solid)
            obstacle_vertices.append(v)
            obstacle_faces.append(f + offset)
            offset += len(v)
        obstacles_v, obstacles_f = np.vstack(obstacle_vertices), np.vstack(obstacle_faces)
        # Cavity contact is probed at face centroids; vertices lying on the skin are only the corners
        # of that contact (a ray from a silhouette corner grazes the skin), so they are left out.
        on_skin = np.zeros(len(vertices), dtype=bool)
        on_skin[faces[on_cavity].ravel()] = True
        probes = np.vstack([centers[on_cavity & ~tiny], vertices[~on_skin]])
        if len(probes) > tolerances.MAX_RAYS_PER_PART:
            pick = np.random.default_rng(index).choice(len(probes), tolerances.MAX_RAYS_PER_PART,
                                                       replace=False)
            probes = probes[np.sort(pick)]
        # Start each ray just ahead so a point lying on an obstacle's surface does not hit it.
        hits = blocked(probes + tolerances.RAY_OFFSET_MM * d, d, obstacles_v, obstacles_f,
                       tolerances.RAY_OFFSET_MM)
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


def _zero_thickness(vertices: np.ndarray, faces: np.ndarray, centers: np.ndarray, normal: np.ndarray,
                    rows: np.ndarray) -> np.ndarray:
    """(m,) bool among `rows`: faces behind which the part has no thickness (a sheet, not material).

    Where a cutting surface coincides with the skin a Boolean may leave a zero-thickness sheet on
    the cavity; it cannot grip anything. Measured by a ray from the face into the part.
    """
    import trimesh

    result = np.zeros(len(faces), dtype=bool)
    index = np.flatnonzero(rows)
    if len(index) == 0:
        return result
    mesh = trimesh.Trimesh(vertices, faces, process=False)
    origins = centers[index] - 1e-7 * normal[index]
    with np.errstate(divide="ignore", invalid="ignore"):  # Boolean slivers of no area among the faces
        locations, ray_index, triangle = mesh.ray.intersects_location(origins, -normal[index],
                                                                      multiple_hits=True)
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
