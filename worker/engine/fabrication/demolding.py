"""Demoldability of each mold part, checked on the finished solids (not on how they were built).

A part can be pulled off along its direction d when (1) no cavity face of it opposes d by more than
the draft tolerance -- a face whose outward normal m (pointing into the silicone) has m.d > sin(tol)
would have to move through the skin -- and (2) nothing still in place lies ahead of it along d: rays
from its cavity faces and its vertices, cast along d, hit neither the skin nor any part removed after
it. Parts are removed in order (outer parts first, the core last); the skin is flexible and is peeled
off the core, so the core's figures are reported the same way but judged with the skin as obstacle.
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
        # Boolean results carry sliver triangles whose normals are noise; they have no area to stick.
        undercut = on_cavity & opposing & (area > tolerances.SLIVER_AREA_MM2)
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
        probes = np.vstack([centers[on_cavity], vertices])
        if len(probes) > tolerances.MAX_RAYS_PER_PART:
            pick = np.random.default_rng(index).choice(len(probes), tolerances.MAX_RAYS_PER_PART, replace=False)
            probes = probes[np.sort(pick)]
        # Start each ray just ahead so a point lying on an obstacle's surface does not hit it.
        hits = blocked(probes + tolerances.RAY_OFFSET_MM * d, d, obstacles_v, obstacles_f,
                       tolerances.RAY_OFFSET_MM)
        measured = on_cavity & (area > tolerances.SLIVER_AREA_MM2)
        draft = np.degrees(np.arcsin(np.clip(-(normal[measured] @ d), -1, 1)))
        check = {
            "cavity_area_mm2": float(area[on_cavity].sum()),
            "min_draft_deg": float(draft.min()) if len(draft) else None,
            "undercut_faces": int(undercut.sum()),
            "undercut_area_mm2": float(area[undercut].sum()),
            "rays_cast": int(len(probes)),
            "rays_blocked": int(hits.sum()),
            "draft_tolerance_deg": draft_tolerance_deg,
        }
        check["demoldable"] = check["undercut_faces"] == 0 and check["rays_blocked"] == 0
        part.check = check
        results.append(check)
    return results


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
