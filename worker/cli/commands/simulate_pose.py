"""`facecloning simulate-pose BUNDLE --actuation v1,...,v13 | --actuation-file F [--target NAME] --out DIR`.

Simulates the skin for one actuation: DIR/deformed.vtu, DIR/deformed_outer.ply (neutral vertex order) and
summary.json (solver figures; for a target, the per-vertex error mean/max in mm). Exit 1 when Newton did
not converge, 2 on bad input (wrong length or out-of-range actuation, unknown target, bad bundle).
"""

from __future__ import annotations

import argparse


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("simulate-pose", help="simulate the skin for one actuation of the head")
    parser.add_argument("bundle", help="bundle folder or .zip")
    source = parser.add_mutually_exclusive_group()
    source.add_argument("--actuation", help="comma-separated values, one per actuator, in bundle order")
    source.add_argument(
        "--actuation-file", help="file with the values (JSON list, JSON {name: value}, or text)"
    )
    parser.add_argument(
        "--target",
        help="target name: report the error to it (and use its hand-set actuation when none is given)",
    )
    parser.add_argument("--out", required=True, help="output folder")
    parser.set_defaults(run=run)


def read_actuation_file(path: str, names: list[str]) -> list[float]:
    """Values from a JSON list, a JSON object keyed by actuator name (missing names: error), or text."""
    import json
    from pathlib import Path

    from worker.engine.errors import InputError

    file = Path(path)
    if not file.is_file():
        raise InputError(f"{file.name}: actuation file not found")
    text = file.read_text()
    try:
        data = json.loads(text)
    except json.JSONDecodeError:
        data = [p for p in text.replace(",", " ").split() if p]
    if isinstance(data, dict):
        missing = [n for n in names if n not in data]
        unknown = [k for k in data if k not in names]
        if missing or unknown:
            raise InputError(
                f"{file.name}: "
                + "; ".join(
                    part
                    for part in (
                        f"missing {', '.join(missing)}" if missing else "",
                        f"unknown {', '.join(unknown)}" if unknown else "",
                    )
                    if part
                )
            )
        data = [data[n] for n in names]
    try:
        return [float(v) for v in data]
    except (TypeError, ValueError) as error:
        raise InputError(f"{file.name}: not a list of numbers ({error})") from error


def run(args: argparse.Namespace) -> int:
    from worker.engine.bundle import open_bundle
    from worker.engine.errors import InputError
    from worker.engine.head import parse_actuation, simulate_pose

    actuation = None
    if args.actuation is not None or args.actuation_file is not None:
        with open_bundle(args.bundle) as bundle:
            if args.actuation is not None:
                actuation = parse_actuation(args.actuation, bundle.actuators).tolist()
            else:
                actuation = read_actuation_file(args.actuation_file, [a.name for a in bundle.actuators])
    elif args.target is None:
        raise InputError("give --actuation, --actuation-file or a --target with a hand-set actuation")
    summary = simulate_pose(args.bundle, args.out, actuation=actuation, target=args.target)
    solver = summary["solver"]
    state = "converged" if solver["converged"] else "did NOT converge"
    line = (
        f"simulate-pose: {state} in {solver['newton_iterations']} Newton iterations "
        f"({summary['mesh']['tets']} tets, {solver['wall_seconds']:.1f} s)"
    )
    if "target" in summary:
        t = summary["target"]
        line += (
            f"; error to {t['name']}: mean {t['error_mean_mm']:.2f} mm, max {t['error_max_mm']:.2f} mm "
            f"(neutral: mean {t['rest_error_mean_mm']:.2f}, max {t['rest_error_max_mm']:.2f})"
        )
    print(line + f"; results in {args.out}")
    return 0 if solver["converged"] else 1
