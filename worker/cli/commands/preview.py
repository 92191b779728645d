"""`facecloning preview build BUNDLE [--from OPT_DIR] --samples N [--held-out M] [--seed S] [--workers W]
--out DIR` and `facecloning preview eval DIR --actuation v1,...,vN --out FILE.ply`.

build: solve N space-filling actuations (plus the rest pose and every target's hand-set actuation) and
M held-out ones with the FEM, fit the reduced model of the outer surface: DIR/preview.npz and
DIR/preview.json (held-out error mean/p95/max overall and per actuator-range region). eval: the
predicted outer surface for one actuation, in the scan's vertex order (as simulate-pose's
deformed_outer.ply). Exit 2 on bad input (one line), 1 when too few poses found an equilibrium.
"""

from __future__ import annotations

import argparse


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("preview", help="instant preview: a reduced skin model (build, eval)")
    actions = parser.add_subparsers(dest="preview_command", required=True, parser_class=type(parser))
    build = actions.add_parser("build", help="fit the reduced model of a bundle's skin to FEM solves")
    build.add_argument("bundle", help="bundle folder or .zip")
    build.add_argument("--from", dest="source", help="a `facecloning optimize` output folder: its skin")
    build.add_argument("--samples", type=int, required=True, help="space-filling training actuations")
    build.add_argument("--held-out", type=int, default=50, help="FEM poses for the error report")
    build.add_argument("--seed", type=int, default=0)
    build.add_argument("--workers", type=int, default=1, help="worker processes for the FEM solves")
    build.add_argument("--out", required=True, help="output folder")
    build.set_defaults(run=run_build)
    evaluate = actions.add_parser("eval", help="the predicted outer surface for one actuation")
    evaluate.add_argument("preview", help="a `preview build` output folder (or its preview.npz)")
    evaluate.add_argument("--actuation", required=True, help="comma-separated values, one per actuator")
    evaluate.add_argument("--out", required=True, help="output .ply")
    evaluate.set_defaults(run=run_eval)


def run_build(args: argparse.Namespace) -> int:
    from worker.engine.errors import InputError
    from worker.engine.preview import build_preview

    if args.workers < 1:
        raise InputError("--workers must be at least 1")
    summary = build_preview(
        args.bundle,
        args.out,
        samples=args.samples,
        held_out=args.held_out,
        seed=args.seed,
        source_dir=args.source,
        workers=args.workers,
    )
    held = summary["held_out_error"]
    print(
        f"preview build: {summary['model']['map']} on {summary['basis']['modes']} modes, "
        f"{summary['bytes'] / 1e6:.2f} MB; held-out error over {held['poses']} FEM poses: mean "
        f"{held['mean_mm']:.3f} mm, p95 {held['p95_mm']:.3f} mm, max {held['max_mm']:.3f} mm "
        f"({summary['wall_seconds']['total']:.0f} s); results in {args.out}"
    )
    return 0


def run_eval(args: argparse.Namespace) -> int:
    from worker.engine.head import parse_actuation
    from worker.engine.preview import evaluate_preview, load_preview

    values = parse_actuation(args.actuation, load_preview(args.preview).actuators)
    summary = evaluate_preview(args.preview, values, args.out)
    print(
        f"preview eval: {summary['vertices']} vertices, largest displacement "
        f"{summary['displacement_max_mm']:.2f} mm; surface in {args.out}"
    )
    return 0
