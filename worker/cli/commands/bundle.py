"""`facecloning bundle check DIR|ZIP`: validate a project bundle and print its summary.

Exit 0 when the bundle is valid (summary printed as JSON, or written with --out), 2 with one line naming
the file and field when it is not.
"""

from __future__ import annotations

import argparse


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("bundle", help="project bundle tools (check)")
    actions = parser.add_subparsers(dest="bundle_command", required=True, parser_class=type(parser))
    check = actions.add_parser("check", help="validate a bundle folder or .zip and summarize it")
    check.add_argument("bundle", help="bundle folder or .zip")
    check.add_argument("--out", help="also write the summary JSON to this file")
    check.set_defaults(run=run_check)


def run_check(args: argparse.Namespace) -> int:
    import json
    from pathlib import Path

    from worker.engine.bundle import check_bundle

    summary = check_bundle(args.bundle)
    text = json.dumps(summary, indent=2, default=str)
    if args.out:
        Path(args.out).write_text(text)
    validation = summary["calibration"]["validation"]
    print(
        f"bundle check: OK — {summary['outer']['vertices']} outer vertices, {len(summary['actuators'])} "
        f"actuators, {len(summary['links'])} links, {summary['calibration']['samples']} calibration "
        f"samples (leave-out RMS {validation['translation_component_rms_mm']:.3f} mm per axis), "
        f"{len(summary['targets'])} targets"
    )
    if not args.out:
        print(text)
    return 0
