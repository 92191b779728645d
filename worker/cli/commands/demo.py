"""`facecloning demo build --out DIR` writes the demo bundle; `facecloning demo run --out DIR` builds it,
meshes the skin, simulates every expression from a hand-set actuation, prints each error and renders the
results; `facecloning demo download --out DIR` fetches ICT-FaceKit at the pinned commit and rebuilds the
face files for users without ../shared/data.
"""

from __future__ import annotations

import argparse


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("demo", help="the demo project (build, run, download the face data)")
    actions = parser.add_subparsers(dest="demo_command", required=True, parser_class=type(parser))
    build = actions.add_parser("build", help="write the demo bundle folder")
    build.add_argument("--out", required=True, help="bundle folder to write")
    build.add_argument("--data", help="face data folder (default: the shared data setting)")
    build.set_defaults(run=run_build)
    run = actions.add_parser("run", help="build + mesh + simulate every expression, print errors, render")
    run.add_argument("--out", required=True, help="output folder")
    run.add_argument("--data", help="face data folder (default: the shared data setting)")
    run.add_argument("--edge", type=float, default=None, help="tet edge in mm (default: the bundle's)")
    run.add_argument(
        "--epsilon",
        type=float,
        default=None,
        help="fTetWild envelope relative to the bounding-box diagonal (default 1e-3)",
    )
    run.add_argument("--no-render", action="store_true", help="skip the PNG renders")
    run.set_defaults(run=run_run)
    download = actions.add_parser("download", help="download ICT-FaceKit and rebuild the face files")
    download.add_argument("--out", required=True, help="folder for neutral.obj, expr_*.obj, LICENSE.txt")
    download.set_defaults(run=run_download)


def run_build(args: argparse.Namespace) -> int:
    from worker.engine.demo import build_demo_bundle

    summary = build_demo_bundle(args.out, args.data)
    print(
        f"demo build: bundle in {args.out} ({summary['targets']} targets, {len(summary['links'])} links, "
        f"skull {summary['skull_depth_min_mm']:.1f}–{summary['skull_depth_max_mm']:.1f} mm deep)"
    )
    return 0


def run_run(args: argparse.Namespace) -> int:
    from worker.engine.demo.run import run_demo

    summary = run_demo(
        args.out,
        args.data,
        target_edge_mm=args.edge,
        render=not args.no_render,
        echo=lambda line: print(line, flush=True),
        epsilon_rel=args.epsilon,
    )
    print(
        f"demo run: {len(summary['expressions'])} expressions, mean error "
        f"{summary['mean_error_mm']:.2f} mm, {summary['wall_s']:.0f} s; results in {args.out}"
    )
    return 0 if summary["all_converged"] else 1


def run_download(args: argparse.Namespace) -> int:
    from worker.engine.demo import download_ict_face

    written = download_ict_face(args.out)
    print(f"demo download: {len(written)} files in {args.out}")
    return 0
