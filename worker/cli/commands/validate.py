"""`facecloning validate thickness-recovery`: the paper's optimization validation (Sec. 9, Fig. 7/8).

A random MLS thickness on a block, a curved shell or the 95 mm bar of Fig. 8 is recovered from
targets simulated with it (and, with --what actuation|both, hidden actuation values of a synthetic
two-link head). Writes DIR/result.json with alpha_error_max_rel, match_error_mm_max and converged;
exit 0 when the recovery met its tolerances, 1 when it ran but did not.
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


def run(args: argparse.Namespace) -> int:
    from worker.engine.design import validate_thickness_recovery
    from worker.engine.errors import InputError

    if args.workers < 1:
        raise InputError("--workers must be at least 1")
    summary = validate_thickness_recovery(args.out, shape=args.shape, seed=args.seed, method=args.method,
                                          what=args.what, workers=args.workers)
    keys = ("alpha_error_max_rel", "match_error_mm_max", "converged", "iterations", "wall_seconds")
    print(json.dumps({k: summary[k] for k in keys}))
    return 0 if summary["converged"] else 1
