"""`facecloning refine BUNDLE --from OPT_DIR --region SPEC --edge MM --out DIR`: optimize the thickness
of one region again on a finer local mesh, the rest of the skin held at the coarse result of
`facecloning optimize` (design/refine.py). SPEC: JSON, inline or `@file.json`: {"scan_vertices":
[...]} or {"box_mm": [[x0, y0, z0], [x1, y1, z1]]}. Exit 0 when the optimization converged, 1 otherwise.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("refine", help="refine the thickness of one region on a finer local mesh")
    parser.add_argument("bundle", help="bundle folder or .zip")
    parser.add_argument("--from", dest="coarse", required=True, help="a `facecloning optimize` output folder")
    parser.add_argument(
        "--region",
        required=True,
        help='JSON or @FILE: {"scan_vertices": [...]} or {"box_mm": [[x0,y0,z0],[x1,y1,z1]]}',
    )
    parser.add_argument("--edge", type=float, required=True, help="local target tet edge in mm")
    parser.add_argument("--out", required=True, help="output directory")
    parser.add_argument("--poses", default=None, help="comma-separated target names (default: all)")
    parser.add_argument("--samples", type=int, default=60, help="thickness samples of the local field")
    parser.add_argument("--workers", type=int, default=1, help="worker processes for per-pose work")
    parser.add_argument("--max-iterations", type=int, default=None)
    parser.set_defaults(run=run)


def read_region(text: str) -> dict:
    from worker.engine.errors import InputError

    source = "--region"
    if text.startswith("@"):
        source = text[1:]
        try:
            text = Path(source).read_text()
        except OSError as error:
            raise InputError(f"--region: cannot read {source} ({error.strerror})") from None
    try:
        return json.loads(text)
    except json.JSONDecodeError as error:
        raise InputError(f"{source}: not JSON ({error.msg} at line {error.lineno})") from None


def run(args: argparse.Namespace) -> int:
    from worker.engine.design import tolerances as tol
    from worker.engine.design.refine import refine_region
    from worker.engine.errors import InputError

    if args.workers < 1 or args.samples < 1:
        raise InputError("--workers and --samples must be at least 1")
    poses = [p.strip() for p in args.poses.split(",") if p.strip()] if args.poses else None
    summary = refine_region(
        args.bundle,
        args.coarse,
        args.out,
        read_region(args.region),
        args.edge,
        poses=poses,
        workers=args.workers,
        samples=args.samples,
        max_iterations=args.max_iterations or tol.OPTIMIZER_MAX_ITERATIONS,
    )
    brief = {
        "converged": summary["converged"],
        "iterations": summary["iterations"],
        "n_tets": summary["n_tets"],
        "wall_seconds": round(summary["wall_seconds"], 2),
        "region_error_mm_mean": {
            p["name"]: {k: round(p[f"error_mm_{k}"]["mean"], 3) for k in ("coarse", "before", "after")}
            for p in summary["poses"]
        },
    }
    print(json.dumps(brief))
    return 0 if summary["converged"] else 1
