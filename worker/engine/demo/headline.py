"""The demo's headline figures: per expression, the error to its target of the neutral face, of the
hand-set actuation and after the actuation fit, from a `facecloning optimize` result.

Errors are per scan vertex, summarized area-weighted (`evaluate.error_statistics`: mean, p95, max), as
the error maps the optimizer writes (`errors/NAME.json`: "before" is the hand-set actuation, "after"
the fitted one). The neutral face's error is how far the expression moves the face: a head that
reaches an expression ends well below it.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from worker.engine.bundle import load_bundle
from worker.engine.evaluate import error_statistics
from worker.engine.evaluate.surfaces import vertex_areas_mm2

STATISTICS = ("mean_mm", "p95_mm", "max_mm")


def _summary(statistics: dict[str, Any]) -> dict[str, float]:
    return {key: round(float(statistics[key]), 3) for key in STATISTICS}


def headline_rows(bundle_path: str | Path, result_dir: str | Path) -> list[dict[str, Any]]:
    """One row per expression of the result: name, whether it is in the bundle's design set, and the
    area-weighted mean / p95 / max mm of the neutral face, the hand-set and the fitted actuation, and
    the fit's iterations and whether it converged."""
    bundle = load_bundle(bundle_path)
    result_dir = Path(result_dir)
    result = json.loads((result_dir / "result.json").read_text())
    design_set = (bundle.design or {}).get("poses") or [t.name for t in bundle.targets]
    fits = (result.get("stages", {}).get("actuation") or {}).get("poses", {})
    rows = []
    for pose in result["poses"]:
        name = pose["name"]
        target = bundle.target(name)
        # Weighted by the target's vertex areas, as the error maps are
        # (design.optimize.write_pose_error_maps).
        vertex_area = vertex_areas_mm2(target.surface.vertices_mm, bundle.outer.faces)
        neutral = error_statistics(
            np.linalg.norm(target.surface.vertices_mm - bundle.outer.vertices_mm, axis=1), vertex_area
        )
        maps = json.loads((result_dir / "errors" / f"{name}.json").read_text())
        fit = fits.get(name, {})
        rows.append(
            {
                "name": name,
                "in_design_set": name in design_set,
                "neutral": _summary(neutral),
                "hand_set": _summary(maps["before"]),
                "fitted": _summary(maps["after"]),
                "iterations": fit.get("iterations"),
                "converged": fit.get("converged"),
            }
        )
    return rows


def headline_table(rows: list[dict[str, Any]]) -> str:
    """The rows as a Markdown table (mean / p95 / max mm per column)."""

    def cell(s: dict[str, float]) -> str:
        return " / ".join(f"{s[k]:.2f}" for k in STATISTICS)

    lines = ["| expression | neutral face | hand-set | fitted | fit iterations |", "|---|---|---|---|---|"]
    for row in rows:
        name = row["name"] if row["in_design_set"] else f"{row['name']} (not in the design set)"
        iterations = (
            ""
            if row["iterations"] is None
            else (f"{row['iterations']}" + ("" if row["converged"] else " (cap)"))
        )
        lines.append(
            f"| {name} | {cell(row['neutral'])} | {cell(row['hand_set'])} | {cell(row['fitted'])} "
            f"| {iterations} |"
        )
    return "\n".join(lines)
