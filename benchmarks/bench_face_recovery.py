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

  python benchmarks/bench_face_recovery.py --rerun DIR [--iterations 40] [--workers 1] [--label L]

re-runs only the optimization of an earlier run's output DIR (`validate face-recovery --out DIR`) on
its perturbed bundle, into DIR/optimize_L, with the code as it is now, and prints the same figures
(DIR/rerun_L/result.json); the meshes, targets and the floor's simulations are DIR's (the floor's are
simulated once and kept as DIR/remeshed_NAME.npy). Minutes instead of the whole command's quarter hour
at the test settings: to compare optimizers on the same meshes.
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
    parser.add_argument("--rerun", default=None, help="an earlier run's output: re-run its optimization only")
    parser.add_argument("--label", default="rerun", help="with --rerun: names DIR/optimize_LABEL")
    args = parser.parse_args()
    if args.rerun:
        _rerun(Path(args.rerun), args)
        return
    expressions = args.expressions.split(",") if args.expressions else None
    rows = []
    for seed in (int(s) for s in args.seeds.split(",")):
        started = time.perf_counter()

        def progress(p, started=started):  # where a long run is, on stderr
            print(
                f"{time.perf_counter() - started:8.1f} s  {p.stage} {p.iteration}/{p.total or '-'}  "
                f"{p.message}",
                file=sys.stderr,
                flush=True,
            )

        s = validate_face_recovery(
            Path(args.out) / str(seed),
            seed=seed,
            target_edge_mm=args.edge,
            epsilon_rel=args.epsilon,
            num_opt_iter=args.mesh_iterations,
            expressions=expressions,
            max_iterations=args.iterations,
            workers=args.workers,
            callback=progress,
        )
        row = {
            "seed": seed,
            "n_tets": s["n_tets"],
            "wall_s": round(time.perf_counter() - started, 1),
            # ru_maxrss is in KiB on Linux; the optimizer's worker processes are counted apart
            "peak_rss_gb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20, 2),
            "peak_rss_children_gb": round(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 2**20, 2),
            "iterations": s["optimizer"]["iterations"],
            "message": s["optimizer"]["message"],
            "excess_removed": s["thickness"]["excess_removed"],
            "thickness_abs_difference_mm": [
                s["thickness"]["start_abs_difference_mm"],
                s["thickness"]["optimized_abs_difference_mm"],
            ],
            "warp_max_inner": s["thickness"]["warp_max_inner"],
            "expressions": {r["name"]: _figures(r) for r in s["expressions"]},
            "overall": _figures(s["overall"]),
        }
        rows.append(row)
        print(json.dumps(row), flush=True)
    Path(args.out).mkdir(parents=True, exist_ok=True)
    (Path(args.out) / "face_recovery.json").write_text(json.dumps(rows, indent=1))
    print(
        "| seed | tets (A, A', B) | start mm | optimized mm | floor mm | gap closed | excess removed "
        "| iterations | stop | wall s |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        o = r["overall"]
        print(
            f"| {r['seed']} | {', '.join(str(n) for n in r['n_tets'].values())} | {o['start']:.3f} "
            f"| {o['optimized']:.3f} | {o['floor']:.3f} | {_percent(o['gap_closed'])} "
            f"| {_percent(r['excess_removed'])} | {r['iterations']} | {r['message']} | {r['wall_s']:.0f} |"
        )


def _rerun(out: Path, args) -> None:
    """The optimization of an earlier run, again, on its own meshes; result.json as the command's."""
    import numpy as np

    from worker.engine.design import optimize_design
    from worker.engine.design.face_recovery import FaceRecovery, _surface_vertices

    earlier = json.loads((out / "result.json").read_text())
    names = [r["name"] for r in earlier["expressions"]]
    run = FaceRecovery(
        out / f"rerun_{args.label}",
        seed=earlier["seed"],
        expressions=names,
        max_iterations=args.iterations,
        workers=args.workers,
        **earlier["mesher"],
    )
    meshes = (out / "reference_mesh", out / "reference_remesh", out / "perturbed_mesh")
    targets = {n: _surface_vertices(meshes[2] / "simulated_targets" / f"{n}.ply") for n in names}
    cached = {n: out / f"remeshed_{n}.npy" for n in names}
    if not all(c.is_file() for c in cached.values()):
        for n, surface in run._simulate(meshes[1], "remeshed").items():
            np.save(cached[n], surface)
    remeshed = {n: np.load(c) for n, c in cached.items()}
    started = time.perf_counter()
    # FaceRecovery's summary reads the optimization from its own out/optimize
    run.out.mkdir(parents=True, exist_ok=True)

    def progress(p):
        print(
            f"{time.perf_counter() - started:8.1f} s  {p.stage} {p.iteration}/{p.total or '-'}  "
            f"{p.message} f={p.objective} opt={p.optimality}",
            file=sys.stderr,
            flush=True,
        )

    optimized = optimize_design(
        meshes[2],
        run.out / "optimize",
        what="thickness",
        poses=names,
        workers=args.workers,
        max_iterations=args.iterations,
        callback=progress,
    )
    s = run._summary(
        out / "reference", targets, remeshed, optimized, np.load(out / "perturbation.npy"), meshes
    )
    s["wall_seconds"] = time.perf_counter() - started
    (run.out / "result.json").write_text(json.dumps(s, indent=1))
    rows = json.loads((run.out / "optimize" / "convergence_thickness.json").read_text())
    o = s["overall"]
    print(
        json.dumps(
            {
                "label": args.label,
                "seed": s["seed"],
                "start": o["start_mm"]["mean"],
                "optimized": o["optimized_mm"]["mean"],
                "floor": o["floor_mm"]["mean"],
                "gap_closed": o["gap_closed"],
                "excess_removed": s["thickness"]["excess_removed"],
                "objective": [rows[0]["objective"], rows[-1]["objective"]],
                "optimality_rel": rows[-1]["optimality"] / rows[0]["optimality"],
                "iterations": s["optimizer"]["iterations"],
                "message": s["optimizer"]["message"],
                "optimizer_s": rows[-1]["time_s"],
                "wall_s": round(s["wall_seconds"], 1),
                "warp_max_inner": s["thickness"]["warp_max_inner"],
                "expressions": {r["name"]: _figures(r) for r in s["expressions"]},
            }
        ),
        flush=True,
    )


def _figures(row) -> dict:
    return {
        "start": row["start_mm"]["mean"],
        "optimized": row["optimized_mm"]["mean"],
        "floor": row["floor_mm"]["mean"],
        "gap_closed": row["gap_closed"],
    }


def _percent(share) -> str:
    return "—" if share is None else f"{100 * share:.0f} %"


if __name__ == "__main__":
    main()
