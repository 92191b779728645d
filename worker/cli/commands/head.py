"""`facecloning head propose BUNDLE_OR_FACE [--expressions NAME,...] --actuators N --out DIR`: propose a
head layout (anchors, their actuators and ranges) that reaches the face's expressions.

Writes DIR as a bundle with the proposed head (project.json, calibration.csv, the face files), plus
proposal.json (reach per expression, every anchor's motion), anchors.png and candidates.csv. Exit 2
with one line on bad input (unknown expression, mismatched vertex counts, no face found, fewer than one
actuator, a pad radius out of range, --out equal to the input).
"""

from __future__ import annotations

import argparse


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("head", help="animatronic head tools (propose a layout)")
    actions = parser.add_subparsers(dest="head_command", required=True, parser_class=type(parser))
    propose = actions.add_parser("propose", help="propose anchors and actuators that reach the expressions")
    propose.add_argument(
        "source", help="bundle folder or .zip, or a folder with neutral.obj and expression OBJs"
    )
    propose.add_argument("--expressions", help="comma-separated expression names (default: all)")
    propose.add_argument("--actuators", type=int, default=13, help="number of actuators (default 13)")
    propose.add_argument(
        "--pad-radius",
        type=float,
        default=None,
        help="anchor pad radius in mm (default 4; larger pads drag more skin)",
    )
    propose.add_argument("--out", required=True, help="output folder (a bundle with the proposed head)")
    propose.set_defaults(run=run_propose)


def run_propose(args: argparse.Namespace) -> int:
    from worker.engine.head import tolerances
    from worker.engine.head.propose import propose_head

    names = args.expressions.split(",") if args.expressions else None
    radius = tolerances.PAD_RADIUS_MM if args.pad_radius is None else args.pad_radius
    summary = propose_head(
        args.source, args.out, expressions=names, n_actuators=args.actuators, pad_radius_mm=radius
    )
    reach = summary["reach"]
    worst = min(reach["per_expression"].items(), key=lambda item: item[1])
    print(
        f"head propose: {len(summary['links'])} anchors, {len(summary['actuators'])} actuators from "
        f"{summary['candidates']} candidate pads; reach {reach['overall']:.1%} overall, lowest "
        f"{worst[0]} {worst[1]:.1%}; bundle, proposal.json and anchors.png in {args.out}"
    )
    return 0
