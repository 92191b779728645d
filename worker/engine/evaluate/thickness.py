"""Skin thickness maps: how far the inner surface lies from the outer one (the paper's Fig. 10 b, c).

The thickness at a point of the inner surface is its distance to the closest point of the outer
surface. Rendered on the inner side for the unoptimized and the optimized skin next to each other,
it shows where the optimization thinned or thickened the silicone.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import trimesh

from .render import Panel, render_panels
from .statistics import weighted_quantile
from .surfaces import vertex_areas_mm2


def thickness_mm(inner: trimesh.Trimesh, outer: trimesh.Trimesh) -> np.ndarray:
    """Distance from each inner-surface vertex to the outer surface, (n_inner,) mm."""
    _, distance, _ = trimesh.proximity.closest_point(outer, np.asarray(inner.vertices, dtype=float))
    return np.asarray(distance)


def thickness_summary(inner: trimesh.Trimesh, thickness: np.ndarray) -> dict[str, Any]:
    """Area-weighted min / mean / p5 / p95 / max of a thickness field on the inner surface."""
    area = vertex_areas_mm2(inner.vertices, inner.faces)
    return {
        "min_mm": float(thickness.min()),
        "p5_mm": weighted_quantile(thickness, area, 0.05),
        "mean_mm": float(area @ thickness / area.sum()),
        "p95_mm": weighted_quantile(thickness, area, 0.95),
        "max_mm": float(thickness.max()),
    }


def render_thickness_comparison(
    path: str | Path,
    skins: list[tuple[str, trimesh.Trimesh, trimesh.Trimesh]],
    vmax_mm: float | None = None,
    view_direction: tuple[float, float, float] = (0.0, 0.0, -1.0),
) -> dict[str, Any]:
    """Render the inner side of each (title, inner, outer) skin coloured by thickness, one PNG.

    The default view looks from behind (-z), i.e. at the inner side of a front-facing skin. The
    colour scale spans 0 to the largest thickness unless given. Returns each skin's summary.
    """
    fields = [(title, inner, thickness_mm(inner, outer)) for title, inner, outer in skins]
    top = vmax_mm if vmax_mm is not None else max(float(t.max()) for _, _, t in fields)
    panels = [Panel(inner.vertices, inner.faces, title, values) for title, inner, values in fields]
    render_panels(
        path, panels, view_direction=view_direction, vmin_mm=0.0, vmax_mm=top, colorbar_label="thickness (mm)"
    )
    return {title: thickness_summary(inner, values) for title, inner, values in fields}
