"""Benchmark: mesh the demo face's skin at the ~60k and ~10k tet sizes and report the quality figures.

Usage: .venv/bin/python benchmarks/bench_skin_mesh.py [--edges 4.2 7.8] [--out benchmarks/results/skin_mesh]
Builds the demo bundle from the shared data, runs `mesh_bundle` at each edge length and prints one line
per mesh (tets, nodes, min dihedral, inverted/degenerate, Hausdorff, fTetWild wall time); the summaries
land in OUT/edge_<mm>/summary.json. fTetWild's time depends strongly on machine load.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from worker.engine.bundle import mesh_bundle
from worker.engine.demo import build_demo_bundle


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--edges", type=float, nargs="+", default=[4.2, 7.8])
    parser.add_argument("--out", default="benchmarks/results/skin_mesh")
    args = parser.parse_args()
    out = Path(args.out)
    build_demo_bundle(out / "bundle")
    for edge in args.edges:
        started = time.perf_counter()
        summary = mesh_bundle(out / "bundle", out / f"edge_{edge:g}", target_edge_mm=edge)
        q, e = summary["mesh"], summary["embedding"]
        print(
            json.dumps(
                {
                    "edge_mm": edge,
                    "tets": q["tets"],
                    "nodes": q["nodes"],
                    "min_dihedral_deg": round(q["min_dihedral_deg"], 2),
                    "inverted": q["inverted_tets"],
                    "degenerate": q["degenerate_tets"],
                    "hausdorff_mm": round(q["hausdorff_mm"], 2),
                    "mean_scan_to_mesh_mm": round(q["mean_scan_to_mesh_mm"], 3),
                    "embedded_outside_max_mm": round(e["embedded_outside_max_mm"], 2),
                    "tetwild_s": round(q["tetwild_wall_s"], 1),
                    "total_s": round(time.perf_counter() - started, 1),
                }
            ),
            flush=True,
        )


if __name__ == "__main__":
    main()
