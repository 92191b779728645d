"""`facecloning validate thickness-recovery`: the paper's optimization validation (Sec. 9, Fig. 7/8).

A random MLS thickness on a block, a curved shell or the 95 mm bar of Fig. 8 is recovered from
targets simulated with it (and, with --what actuation|both, hidden actuation values of a synthetic
two-link head). Writes DIR/result.json with alpha_error_max_rel, match_error_mm_max and converged;
exit 0 when the recovery met its tolerances, 1 when it ran but did not.

`facecloning validate face-recovery --out DIR [--seed N] [--edge MM]`: the same on the face. A head
pushed deeper by a random smooth seeded field (zero at the links) is meshed apart from the reference
skin, and its thickness optimized onto the reference's simulated expressions. Writes DIR/result.json
with the error at the start, optimized and the remeshing floor, the share of that gap closed, and the
recovered thickness; exit 0 when it ran (the share is a figure, not a pass mark).
"""

from __future__ import annotations

import argparse
import json


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("validate", help="validation experiments of the design optimization")
    sub = parser.add_subparsers(dest="experiment", required=True, parser_class=type(parser))
    rec = sub.add_parser("thickness-recovery", help="recover a random MLS thickness from simulated targets")
    rec.add_argument("--shape", default="block", choices=["block", "shell", "bar"])
    rec.add_argument("--seed", type=int, default=0)
    rec.add_argument("--method", default="adjoint", choices=["adjoint", "penalty"])
    rec.add_argument("--what", default="thickness", choices=["thickness", "actuation", "both"])
    rec.add_argument("--workers", type=int, default=1)
    rec.add_argument("--out", required=True, help="output directory")
    rec.set_defaults(run=run)

    face = sub.add_parser("face-recovery", help="recover a perturbed head's skin thickness on the face")
    face.add_argument("--out", required=True, help="output directory")
    face.add_argument(
        "--bundle", default=None, help="reference bundle folder or .zip (default: the demo bundle, built now)"
    )
    face.add_argument(
        "--seed",
        type=int,
        default=0,
        help="the perturbation's seed; the three meshes use mesher seeds 3N, 3N+1, 3N+2",
    )
    face.add_argument("--edge", type=float, default=7.5, help="target tet edge in mm (7.5: ~10k tets)")
    face.add_argument("--epsilon", type=float, default=5e-3, help="fTetWild's envelope (relative)")
    face.add_argument(
        "--optimization-iterations", type=int, default=10, help="fTetWild's mesh-improvement iterations"
    )
    face.add_argument(
        "--expressions",
        default=None,
        help="comma-separated targets to optimize the thickness over "
        "(default: jaw_open,smile,brow_raise,cheek_puff)",
    )
    face.add_argument(
        "--select-poses",
        type=int,
        default=None,
        metavar="K",
        help="optimize on the K most informative of --expressions",
    )
    face.add_argument("--max-iterations", type=int, default=None, help="thickness optimizer iterations")
    face.add_argument("--method", default="adjoint", choices=["adjoint", "penalty"])
    face.add_argument("--workers", type=int, default=1)
    face.set_defaults(run=run_face)


def run(args: argparse.Namespace) -> int:
    from worker.engine.design import validate_thickness_recovery
    from worker.engine.errors import InputError

    if args.workers < 1:
        raise InputError("--workers must be at least 1")
    summary = validate_thickness_recovery(
        args.out, shape=args.shape, seed=args.seed, method=args.method, what=args.what, workers=args.workers
    )
    keys = ("alpha_error_max_rel", "match_error_mm_max", "converged", "iterations", "wall_seconds")
    print(json.dumps({k: summary[k] for k in keys}))
    return 0 if summary["converged"] else 1


def run_face(args: argparse.Namespace) -> int:
    from worker.engine.design import tolerances as tol
    from worker.engine.design.face_recovery import validate_face_recovery
    from worker.engine.errors import InputError

    if args.workers < 1:
        raise InputError("--workers must be at least 1")
    if args.max_iterations is not None and args.max_iterations < 1:
        raise InputError("--max-iterations must be at least 1")
    expressions = None
    if args.expressions is not None:
        expressions = [e.strip() for e in args.expressions.split(",") if e.strip()]
        if not expressions:
            raise InputError("--expressions names no target")
    summary = validate_face_recovery(
        args.out,
        bundle_path=args.bundle,
        seed=args.seed,
        target_edge_mm=args.edge,
        epsilon_rel=args.epsilon,
        num_opt_iter=args.optimization_iterations,
        expressions=expressions,
        select_poses=args.select_poses,
        max_iterations=args.max_iterations or tol.OPTIMIZER_MAX_ITERATIONS,
        method=args.method,
        workers=args.workers,
    )
    overall = summary["overall"]
    print(
        json.dumps(
            {
                "start_mm": round(overall["start_mm"]["mean"], 3),
                "optimized_mm": round(overall["optimized_mm"]["mean"], 3),
                "floor_mm": round(overall["floor_mm"]["mean"], 3),
                "gap_closed": overall["gap_closed"],
                "excess_removed": summary["thickness"]["excess_removed"],
                "iterations": summary["optimizer"]["iterations"],
                "message": summary["optimizer"]["message"],
                "wall_seconds": round(summary["wall_seconds"], 1),
            }
        )
    )
    return 0
