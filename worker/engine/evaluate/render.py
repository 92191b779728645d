"""Offscreen PNG renders of surfaces and error maps side by side (the layout of the paper's Fig. 9).

Rendering is a plain orthographic projection drawn with matplotlib's Agg backend: triangles sorted
back to front (painter's algorithm), Lambert-shaded grey for geometry, flat-coloured by the mean of
their vertices' values on the error scale for maps, one shared colour bar. No display, no OpenGL:
it runs on a headless worker.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from matplotlib import colormaps
from matplotlib.cm import ScalarMappable
from matplotlib.colors import Normalize

from . import tolerances
from .output import error_colors


@dataclass
class Marker:
    """Points (k, 3) mm drawn over a panel's surface (never hidden by it), with a legend entry."""

    points_mm: np.ndarray
    label: str
    color: str = "red"
    symbol: str = "o"
    # (k, 2, 3) mm: a line from each point (a channel's axis), drawn under the marker in its colour
    segments_mm: np.ndarray | None = None


@dataclass
class Panel:
    """One picture: a surface (vertices (n, 3) mm, faces (m, 3)), optionally coloured by values (n,),
    with markers, seen along `view_direction` with `up` on screen when given (else those of
    `render_panels`)."""

    vertices_mm: np.ndarray
    faces: np.ndarray
    title: str
    values_mm: np.ndarray | None = None
    markers: list[Marker] = field(default_factory=list)
    view_direction: tuple[float, float, float] | None = None
    up: tuple[float, float, float] | None = None


def view_basis(view_direction: np.ndarray, up: np.ndarray) -> np.ndarray:
    """(3, 3) rows: screen right, screen up, towards the viewer."""
    toward = np.asarray(view_direction, dtype=float)
    toward /= np.linalg.norm(toward)
    up = np.asarray(up, dtype=float) - toward * (toward @ up)
    if np.linalg.norm(up) < 1e-9:
        up = np.cross(toward, [1.0, 0.0, 0.0])
    up /= np.linalg.norm(up)
    return np.array([np.cross(up, toward), up, toward])


def draw_panel(axis, panel: Panel, basis: np.ndarray, vmin: float, vmax: float, colormap: str) -> None:
    """Draw one panel into a matplotlib axis, seen along basis (from `view_basis`); values on the
    colour scale [vmin, vmax] of `colormap`."""
    # Here, not at the top: only renders pay for matplotlib's drawing modules (0.3 s to import).
    from matplotlib.collections import PolyCollection

    vertices = np.asarray(panel.vertices_mm, dtype=float)
    faces = np.asarray(panel.faces)
    screen = vertices @ basis.T
    corners = screen[faces]
    normal = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    length = np.linalg.norm(normal, axis=1)
    facing = normal[:, 2] / np.maximum(length, 1e-30)
    # Light from the viewer, both sides lit (open surfaces show their back in the eye holes).
    shade = 0.35 + 0.65 * np.abs(facing)
    if panel.values_mm is None:
        rgb = np.full((len(faces), 3), 0.82)
    else:
        values = np.asarray(panel.values_mm, dtype=float)[faces]
        # Mean over the measured corners; a triangle with none stays NaN (drawn grey).
        measured = np.isfinite(values)
        count = measured.sum(axis=1)
        total = np.where(measured, values, 0.0).sum(axis=1)
        mean = np.where(count > 0, total / np.maximum(count, 1), np.nan)
        rgb = error_colors(mean, vmin, vmax, colormap) / 255.0
    rgb = np.clip(rgb * shade[:, None], 0.0, 1.0)
    order = np.argsort(corners[:, :, 2].mean(axis=1))
    collection = PolyCollection(
        corners[order, :, :2], facecolors=rgb[order], edgecolors="none", antialiased=False
    )
    axis.add_collection(collection)
    for marker in panel.markers:
        points = np.asarray(marker.points_mm, dtype=float).reshape(-1, 3) @ basis.T
        if marker.segments_mm is not None:
            for segment in np.asarray(marker.segments_mm, dtype=float).reshape(-1, 2, 3) @ basis.T:
                axis.plot(segment[:, 0], segment[:, 1], color=marker.color, linewidth=1.5, zorder=2)
        axis.scatter(
            points[:, 0],
            points[:, 1],
            s=36,
            c=marker.color,
            marker=marker.symbol,
            edgecolors="black",
            linewidths=0.6,
            zorder=3,
            label=marker.label,
        )
    if panel.markers:
        # Below the picture: inside it, a corner of the legend hid the port at the chin.
        axis.legend(loc="upper center", bbox_to_anchor=(0.5, 0.0), fontsize=7, framealpha=0.8, ncol=2)
    low, high = screen[:, :2].min(axis=0), screen[:, :2].max(axis=0)
    pad = 0.03 * float((high - low).max())
    axis.set_xlim(low[0] - pad, high[0] + pad)
    axis.set_ylim(low[1] - pad, high[1] + pad)
    axis.set_aspect("equal")
    axis.set_axis_off()
    axis.set_title(panel.title, fontsize=10)


def render_panels(
    path: str | Path,
    panels: list[Panel],
    view_direction: tuple[float, float, float] = (0.0, 0.0, 1.0),
    up: tuple[float, float, float] = (0.0, 1.0, 0.0),
    vmin_mm: float = tolerances.COLOR_SCALE_MIN_MM,
    vmax_mm: float = tolerances.COLOR_SCALE_MAX_MM,
    colormap: str = tolerances.COLORMAP,
    colorbar_label: str = "distance (mm)",
    panel_size_in: float = 3.2,
    dpi: int = 110,
) -> Path:
    """Render panels left to right into one PNG, with a colour bar when any panel carries values."""
    # A bare Figure renders through Agg without pyplot: no global backend state, no display. Imported
    # here, not at the top: only renders pay for matplotlib's drawing modules (0.3 s to import).
    from matplotlib.figure import Figure

    figure = Figure(figsize=(panel_size_in * len(panels) + 0.9, panel_size_in * 1.2), dpi=dpi)
    axes = figure.subplots(1, len(panels), squeeze=False)[0]
    for axis, panel in zip(axes, panels, strict=True):
        basis = view_basis(np.asarray(panel.view_direction or view_direction), np.asarray(panel.up or up))
        draw_panel(axis, panel, basis, vmin_mm, vmax_mm, colormap)
    if any(panel.values_mm is not None for panel in panels):
        mappable = ScalarMappable(Normalize(vmin_mm, vmax_mm), colormaps[colormap])
        figure.colorbar(mappable, ax=list(axes), fraction=0.03, pad=0.02, label=colorbar_label)
    path = Path(path)
    figure.savefig(path)
    return path
