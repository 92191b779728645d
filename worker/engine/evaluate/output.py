"""Writing error maps: vertex colours on the paper's scale, PLY files with the raw scalars.

The colour scale is the paper's (blue 0 mm -> red 4 mm, configurable). The PLY keeps the mesh's
vertex order, carries the colour as uchar red/green/blue (what viewers and three.js' PLYLoader read)
and the raw value as a float `error_mm` property so the browser can recolour with its own scale;
unmeasured vertices (outside a scan's overlap) are grey with `error_mm` = NaN.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib import colormaps

from . import tolerances

UNMEASURED_RGB = (160, 160, 160)


def error_colors(
    values_mm: np.ndarray,
    vmin_mm: float = tolerances.COLOR_SCALE_MIN_MM,
    vmax_mm: float = tolerances.COLOR_SCALE_MAX_MM,
    colormap: str = tolerances.COLORMAP,
) -> np.ndarray:
    """(n, 3) uint8 sRGB colours of |values| on [vmin, vmax] (clamped); NaN -> grey."""
    if not vmax_mm > vmin_mm:
        raise ValueError("colour scale needs vmax_mm > vmin_mm")
    values = np.abs(np.asarray(values_mm, dtype=float))
    unit = np.clip((values - vmin_mm) / (vmax_mm - vmin_mm), 0.0, 1.0)
    rgb = colormaps[colormap](np.nan_to_num(unit))[:, :3]
    colors = np.round(rgb * 255).astype(np.uint8)
    colors[~np.isfinite(values)] = UNMEASURED_RGB
    return colors


def write_scalar_ply(
    path: str | Path,
    vertices_mm: np.ndarray,
    faces: np.ndarray,
    values: np.ndarray,
    colors: np.ndarray,
    scalar_name: str = "error_mm",
) -> Path:
    """Binary little-endian PLY with per-vertex colour and one float scalar, vertex order kept."""
    path = Path(path)
    vertices = np.asarray(vertices_mm, dtype=np.float32)
    faces = np.asarray(faces, dtype=np.int32)
    vertex_record = np.empty(
        len(vertices),
        dtype=[
            ("x", "<f4"),
            ("y", "<f4"),
            ("z", "<f4"),
            ("red", "u1"),
            ("green", "u1"),
            ("blue", "u1"),
            (scalar_name, "<f4"),
        ],
    )
    vertex_record["x"], vertex_record["y"], vertex_record["z"] = vertices.T
    vertex_record["red"], vertex_record["green"], vertex_record["blue"] = np.asarray(colors, dtype=np.uint8).T
    vertex_record[scalar_name] = np.asarray(values, dtype=np.float32)
    face_record = np.empty(len(faces), dtype=[("n", "u1"), ("v", "<i4", (3,))])
    face_record["n"], face_record["v"] = 3, faces
    header = (
        "ply\nformat binary_little_endian 1.0\ncomment facecloning error map (mm)\n"
        f"element vertex {len(vertices)}\nproperty float x\nproperty float y\nproperty float z\n"
        "property uchar red\nproperty uchar green\nproperty uchar blue\n"
        f"property float {scalar_name}\nelement face {len(faces)}\nproperty list uchar int vertex_indices\n"
        "end_header\n"
    )
    with open(path, "wb") as handle:
        handle.write(header.encode("ascii"))
        handle.write(vertex_record.tobytes())
        handle.write(face_record.tobytes())
    return path
