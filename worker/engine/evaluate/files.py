"""The `facecloning errors` entry point: compare two surface files and write the error map.

`error_map_files(A, B, out_dir, align)` measures, at every vertex of A, how far B is: in
correspondence when both share their triangles (simulation vs target), else by signed closest point
(simulation vs scan). With `align`, B is first moved rigidly onto A (Kabsch on corresponding vertices,
or robust ICP for a scan) and the transform is reported. It writes `errors.json` (statistics, the
transform), `errors.ply` (A coloured on the error scale, raw `error_mm` per vertex) and `errors.png`
(A, B and the map side by side, as in the paper's Fig. 9). `write_error_map` does the writing for
callers that already hold arrays (the optimizer, for each pose).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import trimesh

from worker.engine.errors import InputError
from worker.engine.paths import recorded_path
from worker.engine.progress import ProgressCallback, report

from . import tolerances
from .align import kabsch, rigid_align, rotation_angle_deg, transform_points
from .distances import DistanceField, closest_point_distances, correspondence_distances
from .output import error_colors, write_scalar_ply
from .render import Panel, render_panels
from .statistics import error_statistics
from .surfaces import load_surface, same_topology, vertex_areas_mm2


def error_map_files(
    surface_a: str | Path,
    surface_b: str | Path,
    out_dir: str | Path,
    align: bool = False,
    callback: ProgressCallback | None = None,
    regions: dict[str, list[int]] | None = None,
    vmin_mm: float = tolerances.COLOR_SCALE_MIN_MM,
    vmax_mm: float = tolerances.COLOR_SCALE_MAX_MM,
) -> dict[str, Any]:
    """Error map of B against A (at A's vertices); writes errors.json/.ply/.png; returns the summary."""
    if not vmax_mm > vmin_mm:
        raise InputError(f"colour scale: vmax_mm ({vmax_mm}) must exceed vmin_mm ({vmin_mm})")
    a = load_surface(surface_a, "surface A")
    b = load_surface(surface_b, "surface B")
    report(callback, "load", message=f"A {len(a.vertices)} vertices, B {len(b.vertices)} vertices")
    matrix = np.eye(4)
    alignment_info: dict[str, Any] = {}
    corresponding = same_topology(a, b)
    b_vertices = np.asarray(b.vertices, dtype=float)
    if align and corresponding:
        matrix = kabsch(b_vertices, np.asarray(a.vertices, dtype=float))
        alignment_info = {"method": "kabsch_correspondence"}
    elif align:
        result = rigid_align(b_vertices, a, callback=callback)
        matrix = result.matrix
        alignment_info = {
            "method": "icp_point_to_plane_robust",
            "initial_guess": result.initial,
            "iterations": result.iterations,
            "converged": result.converged,
            "rms_mm": result.rms_mm,
            "inlier_fraction": result.inlier_fraction,
        }
    b_moved = trimesh.Trimesh(transform_points(b_vertices, matrix), np.asarray(b.faces), process=False)
    if corresponding:
        field = correspondence_distances(a, b_moved.vertices)
    else:
        field = closest_point_distances(np.asarray(a.vertices), b_moved, np.asarray(a.vertex_normals))
    report(callback, "measure")
    area = vertex_areas_mm2(a.vertices, a.faces)
    overlap_fraction = float(area[field.overlap].sum() / area.sum())
    if overlap_fraction < tolerances.MIN_OVERLAP_AREA_FRACTION:
        where = "after alignment" if align else "(try --align)"
        raise InputError(
            f"no overlap {where}: B covers {100 * overlap_fraction:.0f} % of A's area "
            f"(need {100 * tolerances.MIN_OVERLAP_AREA_FRACTION:.0f} %)"
        )
    index_regions = {
        name: _region_indices(name, index, len(a.vertices)) for name, index in (regions or {}).items()
    }
    summary = write_error_map(
        out_dir,
        a,
        b_moved,
        field,
        index_regions,
        vmin_mm,
        vmax_mm,
        title_a=Path(surface_a).name,
        title_b=Path(surface_b).name,
    )
    summary.update(
        aligned=bool(align),
        transform=matrix.tolist(),
        transform_rotation_deg=rotation_angle_deg(matrix),
        alignment=alignment_info,
        surface_a=recorded_path(surface_a),  # the inputs by name: errors.json travels without them
        surface_b=recorded_path(surface_b),
    )
    _write_json(Path(out_dir) / "errors.json", summary)
    return summary


def _region_indices(name: str, index: list[int], n_vertices: int) -> np.ndarray:
    array = np.asarray(index, dtype=int)
    if array.ndim != 1 or len(array) == 0 or array.min() < 0 or array.max() >= n_vertices:
        raise InputError(f"region {name!r}: indices must be a non-empty list within 0..{n_vertices - 1}")
    return array


def write_error_map(
    out_dir: str | Path,
    a: trimesh.Trimesh,
    b: trimesh.Trimesh | None,
    field: DistanceField,
    regions: dict[str, np.ndarray] | None = None,
    vmin_mm: float = tolerances.COLOR_SCALE_MIN_MM,
    vmax_mm: float = tolerances.COLOR_SCALE_MAX_MM,
    stem: str = "errors",
    title_a: str = "A",
    title_b: str = "B",
) -> dict[str, Any]:
    """Write STEM.json, STEM.ply and STEM.png for a distance field on A; return the statistics."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    area = vertex_areas_mm2(a.vertices, a.faces)
    summary = error_statistics(field.unsigned_mm, area, regions)
    summary["mode"] = field.mode
    summary["color_scale_mm"] = [vmin_mm, vmax_mm]
    colors = error_colors(field.unsigned_mm, vmin_mm, vmax_mm)
    write_scalar_ply(out / f"{stem}.ply", a.vertices, a.faces, field.signed_mm, colors)
    panels = [Panel(a.vertices, a.faces, title_a)]
    if b is not None:
        panels.append(Panel(b.vertices, b.faces, title_b))
    mean = summary["mean_mm"]
    caption = "no overlap" if mean is None else f"mean {mean:.2f} mm, max {summary['max_mm']:.2f} mm"
    panels.append(Panel(a.vertices, a.faces, f"error ({caption})", field.unsigned_mm))
    render_panels(out / f"{stem}.png", panels, vmin_mm=vmin_mm, vmax_mm=vmax_mm)
    summary["files"] = {"ply": f"{stem}.ply", "png": f"{stem}.png"}
    _write_json(out / f"{stem}.json", summary)
    return summary


def _write_json(path: Path, data: dict[str, Any]) -> None:
    path.write_text(json.dumps(data, indent=2, allow_nan=False) + "\n")
