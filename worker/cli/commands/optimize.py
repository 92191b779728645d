"""`facecloning optimize BUNDLE --out DIR`: fit actuation per expression and/or optimize the skin
thickness over expressions (paper Sec. 6), by the adjoint method (default) or the paper's penalty
method. Writes DIR/result.json (errors before/after per expression, actuation, thickness summary),
the optimized rest skin (.vtu), its inner surface (.stl), per-expression deformed outer surfaces (.ply)
and the convergence records. Exit 0 when every stage converged, 1 otherwise.
"""

from __future__ import annotations

import argparse
import json


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("optimize", help="optimize actuation and skin thickness for a bundle")
    parser.add_argument("bundle", help="bundle folder or .zip")
    parser.add_argument("--out", required=True, help="output directory")
    parser.add_argument("--method", default="adjoint", choices=["adjoint", "penalty"])
    parser.add_argument("--what", default="both", choices=["actuation", "thickness", "both"])
    parser.add_argument(
        "--poses",
        default=None,
        help="comma-separated target names (the thickness set; default: the bundle's "
        "design set, design.poses, else all targets)",
    )
    parser.add_argument(
        "--select-poses",
        type=int,
        default=None,
        metavar="K",
        help="optimize the thickness on the K most informative of the --poses targets",
    )
    parser.add_argument(
        "--actuation-from",
        default=None,
        metavar="RESULT_JSON",
        help="start every target's actuation (and, on the same mesh, its equilibrium) "
        "from an earlier result.json",
    )
    parser.add_argument("--workers", type=int, default=1, help="worker processes for per-pose work")
    parser.add_argument("--max-iterations", type=int, default=None)
    parser.add_argument("--checkpoint-dir", default=None, help="save state here and resume from it")
    parser.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from worker.engine.design import optimize_design
    from worker.engine.design import tolerances as tol
    from worker.engine.design.results import read_result_actuation, read_result_states
    from worker.engine.errors import InputError

    if args.workers < 1:
        raise InputError("--workers must be at least 1")
    poses = [p.strip() for p in args.poses.split(",") if p.strip()] if args.poses else None
    if args.poses is not None and not poses:
        raise InputError("--poses names no target")
    summary = optimize_design(
        args.bundle,
        args.out,
        method=args.method,
        what=args.what,
        poses=poses,
        workers=args.workers,
        checkpoint_dir=args.checkpoint_dir,
        max_iterations=args.max_iterations or tol.OPTIMIZER_MAX_ITERATIONS,
        select_poses=args.select_poses,
        start_actuation=read_result_actuation(args.actuation_from) if args.actuation_from else None,
        start_states=read_result_states(args.actuation_from) if args.actuation_from else None,
    )
    brief = {
        "converged": summary["converged"],
        "iterations": summary["iterations"],
        "wall_seconds": round(summary["wall_seconds"], 2),
        "error_mm_after_mean": {p["name"]: round(p["error_mm_after"]["mean"], 3) for p in summary["poses"]},
    }
    if summary.get("pose_selection"):
        brief["thickness_set"] = summary["pose_selection"]["selected"]
    print(json.dumps(brief))
    return 0 if summary["converged"] else 1
