"""The cast skin of a designed (optimized or refined) skin: the scan on the face side, the design inside.

The design never moves the outer surface: `facecloning optimize` changes only the rest shape's inner
side, and its tet mesh carries the scan only to the mesher's envelope (its boundary lies up to a few mm
off it and loses anything finer than its edges). The skin to cast is therefore built the way the
mesher built the shell it meshed, with the designed skin's inner surface in the place of the head:
every scan vertex is projected along its smoothed inward normal onto the designed inner side
(`bundle.meshing.project_onto_head`, the closest point where that line misses it, as near the
openings), and `geometry.build_shell` closes the gap (walls along the openings and the border, trimmed
and cored where the simple shell would cross itself). The outer side is the scan vertex for vertex,
at its own resolution; every inner vertex lies on the designed inner surface.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import trimesh

from worker.engine.bundle.meshing import project_onto_head
from worker.engine.errors import InputError
from worker.engine.geometry import Surface, build_shell

from .skin import INNER, SkinSurface, check_watertight


def scan_face_skin(scan: Surface, designed: SkinSurface) -> tuple[SkinSurface, dict[str, Any]]:
    """The skin to cast: `scan` (the neutral face, an open surface, mm) as its outer side and the
    designed skin's inner side (`designed`: a closed labelled skin, e.g. an optimized tet mesh's
    boundary) as its inner side (module docstring).

    Returns the skin and its figures: scan vertices and faces, inner vertices projected along their
    normal and by closest point, the inner side's largest distance from the designed one (mm, from
    the vertices: 0 up to rounding), and the trimmed inner triangles, cores and folded triangles of
    the shell builder.
    """
    patch = designed.faces[designed.labels == INNER]
    if not len(patch):
        raise InputError("designed skin: no inner-side triangles (node tags missing?)")
    inner = project_onto_head(scan, designed.vertices_mm, patch)
    shell = build_shell(scan, inner)
    skin = SkinSurface(np.asarray(shell.vertices_mm, dtype=float), np.asarray(shell.faces, dtype=np.int64),
                       np.asarray(shell.labels, dtype=np.int8))
    check_watertight(skin, "cast skin (scan face, designed inner side)")
    return skin, {
        "scan_vertices": int(scan.n_vertices),
        "scan_faces": int(len(scan.faces)),
        "inner_side_max_distance_mm": _max_distance_mm(skin, scan.n_vertices, designed.vertices_mm, patch),
        "shell_trimmed_inner_triangles": int(shell.trimmed_inner_triangles),
        "shell_cores": int(shell.cores),
        "shell_folded_triangles": int(shell.folded_triangles),
        "shell_crossing_pairs": int(shell.crossing_pairs),
    }


def _max_distance_mm(skin: SkinSurface, n_scan: int, vertices_mm: np.ndarray, patch: np.ndarray) -> float:
    """Largest distance (mm) of the cast skin's inner vertices (one per scan vertex; a core's apex,
    behind the inner side, is not one) from the designed inner surface."""
    used = np.unique(skin.faces[skin.labels == INNER])
    used = used[(used >= n_scan) & (used < 2 * n_scan)]
    if not len(used):
        return 0.0
    mesh = trimesh.Trimesh(vertices_mm, patch, process=False)
    return float(trimesh.proximity.closest_point(mesh, skin.vertices_mm[used])[1].max())
