"""`facecloning errors A B [--align] --out DIR`: error map of surface B against surface A.

Writes DIR/errors.json (mean/RMS/p95/max in mm, area fractions, whether and how B was aligned, the
4x4 transform applied to B), DIR/errors.ply (A coloured blue 0 -> red 4 mm, raw `error_mm` per vertex)
and DIR/errors.png (A, B and the map side by side).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "errors",
        help="error map between two surfaces (simulation, target, scan)",
        description="Per-vertex distances from surface A to surface B (in correspondence when they share "
        "triangles, else signed closest point), statistics, PLY and PNG.",
    )
    parser.add_argument("surface_a", type=Path, help="reference surface (the map is drawn on it)")
    parser.add_argument("surface_b", type=Path, help="compared surface (e.g. a scan)")
    parser.add_argument(
        "--align",
        action="store_true",
        help="align B rigidly onto A first (Kabsch on correspondence, else robust ICP)",
    )
    parser.add_argument("--out", type=Path, required=True, help="output folder")
    parser.add_argument("--scale-max-mm", type=float, default=4.0, help="red end of the colour scale")
    parser.add_argument(
        "--regions", type=Path, help="JSON {region name: [vertex indices of A]} for per-region statistics"
    )
    parser.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from worker.engine.errors import InputError
    from worker.engine.evaluate import error_map_files

    regions = None
    if args.regions is not None:
        try:
            regions = json.loads(args.regions.read_text())
        except (OSError, ValueError) as error:
            raise InputError(f"--regions {args.regions}: cannot read a JSON object ({error})") from None
        if not isinstance(regions, dict):
            raise InputError(f"--regions {args.regions}: expected a JSON object of index lists")
    summary = error_map_files(
        args.surface_a, args.surface_b, args.out, align=args.align, regions=regions, vmax_mm=args.scale_max_mm
    )
    print(
        f"mean {summary['mean_mm']:.3f} mm, rms {summary['rms_mm']:.3f} mm, "
        f"p95 {summary['p95_mm']:.3f} mm, "
        f"max {summary['max_mm']:.3f} mm ({summary['mode']}); wrote {args.out}/errors.json, .ply, .png"
    )
    return 0
