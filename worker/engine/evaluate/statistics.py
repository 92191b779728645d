"""Summary statistics of an error map: mean, RMS, 95th percentile, max, area fractions, per region.

Statistics are area-weighted (each vertex stands for one third of its triangles' area): the face
meshes are far denser at the mouth corners than on the forehead, and a per-vertex mean would weigh
those few square millimetres like the whole forehead. Vertices outside the overlap (NaN) are left
out; `overlap_area_fraction` says how much of the surface was measured.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from . import tolerances


def weighted_quantile(values: np.ndarray, weights: np.ndarray, q: float) -> float:
    """Quantile q in [0, 1] of values under weights (the inverse of the weighted CDF)."""
    order = np.argsort(values)
    cumulative = np.cumsum(weights[order])
    cumulative /= cumulative[-1]
    return float(values[order][min(np.searchsorted(cumulative, q), len(values) - 1)])


def error_statistics(
    distance_mm: np.ndarray,
    vertex_area_mm2: np.ndarray,
    regions: dict[str, np.ndarray] | None = None,
    thresholds_mm: tuple[float, ...] = tolerances.AREA_THRESHOLDS_MM,
) -> dict[str, Any]:
    """Statistics of |distance| over the measured vertices, overall and for each named region."""
    distance = np.abs(np.asarray(distance_mm, dtype=float))
    area = np.asarray(vertex_area_mm2, dtype=float)
    summary = _summarize(distance, area, thresholds_mm)
    if regions:
        summary["regions"] = {
            name: _summarize(distance[np.asarray(index)], area[np.asarray(index)], thresholds_mm)
            for name, index in regions.items()
        }
    return summary


def _summarize(distance: np.ndarray, area: np.ndarray, thresholds_mm: tuple[float, ...]) -> dict[str, Any]:
    measured = np.isfinite(distance)
    total_area = float(area.sum())
    values, weights = distance[measured], area[measured]
    result: dict[str, Any] = {
        "n_vertices": int(len(distance)),
        "n_measured": int(measured.sum()),
        "overlap_area_fraction": float(weights.sum() / total_area) if total_area > 0 else 0.0,
    }
    if len(values) == 0 or weights.sum() <= 0:
        result.update(mean_mm=None, rms_mm=None, p95_mm=None, max_mm=None)
        result.update({_fraction_key(t): None for t in thresholds_mm})
        return result
    w = weights / weights.sum()
    result.update(
        mean_mm=float(w @ values),
        rms_mm=float(np.sqrt(w @ values**2)),
        p95_mm=weighted_quantile(values, weights, 0.95),
        max_mm=float(values.max()),
    )
    for threshold in thresholds_mm:
        result[_fraction_key(threshold)] = float(w @ (values < threshold))
    return result


def _fraction_key(threshold_mm: float) -> str:
    return f"area_fraction_under_{threshold_mm:g}mm"
