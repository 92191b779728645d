"""Face-scale thickness recovery (`validate face-recovery`) at ~60k tets, or any mesh settings.

  python benchmarks/bench_face_recovery.py [--seeds 0] [--edge 4.2] [--epsilon 1e-3]
          [--mesh-iterations 20] [--iterations 20] [--workers 2] [--out DIR]

For each seed: the demo bundle, a head pushed deeper by the seed's field, three meshes (reference,
reference again, perturbed), the reference's expressions as targets, the thickness optimized on the
perturbed skin. Prints per expression and overall the mean error over the moving vertices at the
start, optimized and the remeshing floor, the share of the gap closed, the excess thickness removed,
the optimizer's iterations and stop message, wall time and peak memory; writes DIR/SEED/result.json
and DIR/face_recovery.json. At the defaults (three ~60k meshes, 20 iterations on 4 expressions)
expect tens of minutes per seed on a shared 2-core machine.

The test settings (edge 7.5, epsilon 5e-3, 10 mesh iterations, 10 optimizer iterations) give the
~10k figures of docs/design.md.
"""

from __future__ import annotations

import argparse
import json
import resource
import sys
import time
from pathlib import Path


def main() -> None:
    from worker.engine.design.face_recovery import validate_face_recovery

    parser = argparse.ArgumentParser()
    parser.add_argument("--seeds", default="0", help="comma-separated perturbation seeds")
    parser.add_argument("--edge", type=float, default=4.2, help="target tet edge, mm (4.2: ~60k tets)")
    parser.add_argument("--epsilon", type=float, default=1e-3)
    parser.add_argument("--mesh-iterations", type=int, default=20, help="fTetWild's improvement iterations")
    parser.add_argument("--iterations", type=int, default=20, help="thickness optimizer iterations")
    parser.add_argument("--expressions", default=None, help="comma-separated (default: the engine's four)")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--out", default="bench-face-recovery")
    args = parser.parse_args()
    expressions = args.expressions.split(",") if args.expressions else None
    rows = []
    for seed in (int(s) for s in args.seeds.split(",")):
        started = time.perf_counter()

        def progress(p, started=started):  # where a long run is, on stderr
            print(f"{time.perf_counter() - started:8.1f} s  {p.stage} {p.iteration}/{p.total or '-'}  "
                  f"{p.message}", file=sys.stderr, flush=True)

        s = validate_face_recovery(Path(args.out) / str(seed), seed=seed, target_edge_mm=args.edge,
                                   epsilon_rel=args.epsilon, num_opt_iter=args.mesh_iterations,
                                   expressions=expressions, max_iterations=args.iterations,
                                   workers=args.workers, callback=progress)
        row = {"seed": seed, "n_tets": s["n_tets"], "wall_s": round(time.perf_counter() - started, 1),
               # ru_maxrss is in KiB on Linux; the optimizer's worker processes are counted apart
               "peak_rss_gb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20, 2),
               "peak_rss_children_gb": round(
                   resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 2**20, 2),
               "iterations": s["optimizer"]["iterations"], "message": s["optimizer"]["message"],
               "excess_removed": s["thickness"]["excess_removed"],
               "thickness_abs_difference_mm": [s["thickness"]["start_abs_difference_mm"],
                                               s["thickness"]["optimized_abs_difference_mm"]],
               "warp_max_inner": s["thickness"]["warp_max_inner"],
               "expressions": {r["name"]: _figures(r) for r in s["expressions"]},
               "overall": _figures(s["overall"])}
        rows.append(row)
        print(json.dumps(row), flush=True)
    Path(args.out).mkdir(parents=True, exist_ok=True)
    (Path(args.out) / "face_recovery.json").write_text(json.dumps(rows, indent=1))
    print("| seed | tets (A, A', B) | start mm | optimized mm | floor mm | gap closed | excess removed "
          "| iterations | stop | wall s |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        o = r["overall"]
        print(f"| {r['seed']} | {', '.join(str(n) for n in r['n_tets'].values())} | {o['start']:.3f} "
              f"| {o['optimized']:.3f} | {o['floor']:.3f} | {_percent(o['gap_closed'])} "
              f"| {_percent(r['excess_removed'])} | {r['iterations']} | {r['message']} | {r['wall_s']:.0f} |")


def _figures(row) -> dict:
    return {"start": row["start_mm"]["mean"], "optimized": row["optimized_mm"]["mean"],
            "floor": row["floor_mm"]["mean"], "gap_closed": row["gap_closed"]}


def _percent(share) -> str:
    return "—" if share is None else f"{100 * share:.0f} %"


if __name__ == "__main__":
    main()
