"""`facecloning demo run --out DIR`: the demo end to end — build the bundle, mesh the skin, simulate every
expression from its hand-set actuation, print the error to each target and render the deformed faces.

Everything lands under DIR: bundle/ (the demo bundle), mesh/ (skin.vtu, quality), poses/<name>/
(deformed_outer.ply), renders/ (one PNG per expression and a contact sheet) and summary.json.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from worker.engine.bundle import load_bundle, mesh_bundle
from worker.engine.geometry import read_skin_vtu, save_surface
from worker.engine.head.simulate import build_pose_model, target_error_mm
from worker.engine.progress import ProgressCallback, report

from .build import build_demo_bundle
from .render import render_comparison, render_sheet


def run_demo(
    out_dir: str | Path,
    data_dir: str | Path | None = None,
    target_edge_mm: float | None = None,
    callback: ProgressCallback | None = None,
    render: bool = True,
    echo: Any = None,
    epsilon_rel: float | None = None,
) -> dict[str, Any]:
    """Run the demo; `echo` (e.g. print) receives one line per step. Returns the summary it writes."""
    say = echo or (lambda line: None)
    started = time.perf_counter()
    out = Path(out_dir)
    build = build_demo_bundle(out / "bundle", data_dir)
    say(
        f"demo: bundle written to {out / 'bundle'} (skull {build['skull_depth_min_mm']:.1f}–"
        f"{build['skull_depth_max_mm']:.1f} mm under the skin, {build['calibration_samples']} calibration "
        "samples)"
    )
    meshed = mesh_bundle(
        out / "bundle",
        out / "mesh",
        callback=callback,
        target_edge_mm=target_edge_mm,
        epsilon_rel=epsilon_rel,
    )
    q = meshed["mesh"]
    say(
        f"demo: mesh {q['tets']} tets, {q['nodes']} nodes, min dihedral {q['min_dihedral_deg']:.2f} deg, "
        f"{q['inverted_tets']} inverted; Hausdorff to scan {q['hausdorff_mm']:.2f} mm "
        f"(mean {q['mean_scan_to_mesh_mm']:.3f} mm)"
    )
    bundle = load_bundle(out / "bundle")
    model = build_pose_model(bundle, mesh=read_skin_vtu(out / "mesh" / "skin.vtu"), callback=callback)
    fit = model.head_map.fit_report
    say(
        f"demo: actuator map leave-out error {fit['validation']['translation_component_rms_mm']:.3f} mm "
        f"per axis (tracking noise 0.1 mm)"
    )
    rows, sheet = [], []
    (out / "renders").mkdir(parents=True, exist_ok=True)
    for index, target in enumerate(bundle.targets):
        report(callback, "simulate", iteration=index, total=len(bundle.targets), message=target.name)
        result, deformed = model.solve(target.actuation)
        error = target_error_mm(deformed, target)
        rest = target_error_mm(bundle.outer.vertices_mm, target)
        pose_dir = out / "poses" / target.name
        pose_dir.mkdir(parents=True, exist_ok=True)
        save_surface(pose_dir / "deformed_outer.ply", deformed, bundle.outer.faces)
        row = {
            "name": target.name,
            "converged": bool(result.converged),
            "newton_iterations": int(result.newton_iterations),
            "error_mean_mm": float(error.mean()),
            "error_max_mm": float(error.max()),
            "neutral_error_mean_mm": float(rest.mean()),
            "neutral_error_max_mm": float(rest.max()),
            "wall_seconds": float(result.wall_seconds),
        }
        rows.append(row)
        say(
            f"demo: {target.name:16s} {'ok ' if result.converged else 'NOT converged'} error mean "
            f"{row['error_mean_mm']:.2f} mm, max {row['error_max_mm']:.2f} mm (neutral face: mean "
            f"{row['neutral_error_mean_mm']:.2f}, max {row['neutral_error_max_mm']:.2f}) "
            f"[{result.wall_seconds:.1f} s]"
        )
        if render:
            render_comparison(
                out / "renders" / f"{target.name}.png",
                bundle.outer.faces,
                target.surface.vertices_mm,
                deformed,
                f"{target.name}: simulated from a hand-set actuation",
            )
            sheet.append((target.name, deformed))
    if render:
        render_sheet(out / "renders" / "all_simulated.png", bundle.outer.faces, sheet)
    summary = {
        "bundle": build,
        "mesh": meshed["mesh"],
        "embedding": meshed["embedding"],
        "actuator_map": {k: v for k, v in fit.items() if k != "links"},
        "expressions": rows,
        "all_converged": all(r["converged"] for r in rows),
        "mean_error_mm": float(np.mean([r["error_mean_mm"] for r in rows])),
        "wall_s": time.perf_counter() - started,
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    return summary
