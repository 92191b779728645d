"""Pictures of face surfaces for the demo: shaded front and side views and error maps (matplotlib Agg).

Triangles are projected orthographically, sorted back to front (painter's algorithm) and drawn as a
PolyCollection, Lambert-shaded or coloured by a per-vertex field; fast enough for the 13k-triangle face
without a 3D toolkit, and the same picture on any machine.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

VIEWS = {"front": (0, 1, 2), "side": (2, 1, 0)}  # (screen x axis, screen y axis, depth axis)


def _draw(
    ax, vertices: np.ndarray, faces: np.ndarray, view: str, field: np.ndarray | None = None, vmax: float = 4.0
) -> None:
    # Here, not at the top: only renders pay for matplotlib (0.4 s to import with pyplot).
    import matplotlib.cm as cm
    from matplotlib.collections import PolyCollection

    sx, sy, depth_axis = VIEWS[view]
    sign = 1.0 if view == "front" else 1.0
    tri = vertices[faces]
    normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    normals /= np.maximum(np.linalg.norm(normals, axis=1), 1e-12)[:, None]
    light = np.zeros(3)
    light[depth_axis] = 1.0
    light[1] += 0.4
    light /= np.linalg.norm(light)
    shade = np.clip(np.abs(normals @ light), 0.15, 1.0)
    order = np.argsort(sign * tri[:, :, depth_axis].mean(axis=1))
    if field is None:
        colours = np.outer(shade, [0.93, 0.80, 0.69])
    else:
        value = np.clip(field[faces].mean(axis=1) / vmax, 0.0, 1.0)
        colours = cm.jet(value)[:, :3] * (0.55 + 0.45 * shade[:, None])
    polygons = tri[order][:, :, [sx, sy]]
    ax.add_collection(PolyCollection(polygons, facecolors=colours[order], edgecolors="none"))
    ax.set_xlim(vertices[:, sx].min() - 5, vertices[:, sx].max() + 5)
    ax.set_ylim(vertices[:, sy].min() - 5, vertices[:, sy].max() + 5)
    ax.set_aspect("equal")
    ax.axis("off")


def render_comparison(
    path: str | Path,
    faces: np.ndarray,
    target_mm: np.ndarray,
    simulated_mm: np.ndarray,
    title: str,
    error_max_mm: float = 4.0,
) -> None:
    """One PNG: target and simulated (front and side) and the error map (blue 0 mm → red error_max_mm)."""
    # Here, not at the top: pyplot needs the Agg backend chosen first, and only renders pay its 0.4 s import.
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    error = np.linalg.norm(simulated_mm - target_mm, axis=1)
    fig, axes = plt.subplots(1, 5, figsize=(17, 4.6))
    _draw(axes[0], target_mm, faces, "front")
    axes[0].set_title("target")
    _draw(axes[1], simulated_mm, faces, "front")
    axes[1].set_title("simulated")
    _draw(axes[2], target_mm, faces, "side")
    axes[2].set_title("target (side)")
    _draw(axes[3], simulated_mm, faces, "side")
    axes[3].set_title("simulated (side)")
    _draw(axes[4], simulated_mm, faces, "front", field=error, vmax=error_max_mm)
    axes[4].set_title(f"error 0–{error_max_mm:g} mm: mean {error.mean():.2f}, max {error.max():.2f}")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=70)
    plt.close(fig)


def render_sheet(
    path: str | Path, faces: np.ndarray, shapes: list[tuple[str, np.ndarray]], columns: int = 5
) -> None:
    """A contact sheet of shaded front views, one per (title, vertices)."""
    # Here, not at the top: pyplot needs the Agg backend chosen first, and only renders pay its 0.4 s import.
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = int(np.ceil(len(shapes) / columns))
    fig, axes = plt.subplots(rows, columns, figsize=(3.2 * columns, 3.8 * rows))
    for ax in np.ravel(axes):
        ax.axis("off")
    for ax, (title, vertices) in zip(np.ravel(axes), shapes, strict=False):
        _draw(ax, vertices, faces, "front")
        ax.set_title(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=60)
    plt.close(fig)
