"""`facecloning mesh BUNDLE --out DIR [--edge MM] [--seed N]`: tetrahedralize a bundle's skin volume.

The same bundle, edge and seed give the same mesh on every run; another seed an independent mesh.

Writes DIR/skin.vtu (node tags outer/inner/rim), embedding.npz (matrix S of eq. 11), shell.ply and
summary.json with the quality figures; prints tets, nodes, min dihedral angle and Hausdorff distance.
"""

from __future__ import annotations

import argparse


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("mesh", help="tetrahedralize a bundle's skin and report its quality")
    parser.add_argument("bundle", help="bundle folder or .zip")
    parser.add_argument("--out", required=True, help="output folder")
    parser.add_argument(
        "--edge",
        type=float,
        default=None,
        help="target tet edge in mm (default: the bundle's skin.target_edge_mm)",
    )
    parser.add_argument(
        "--epsilon",
        type=float,
        default=None,
        help="fTetWild's envelope relative to the bounding-box diagonal (default 1e-3)",
    )
    parser.add_argument(
        "--optimization-iterations",
        type=int,
        default=None,
        help="fTetWild's mesh-improvement iterations (default 20; the tests use 10)",
    )
    parser.add_argument(
        "--link-edge",
        type=float,
        default=None,
        help="refine the mesh to this edge in mm at the head's links (default: the bundle's "
        "skin.link_edge_mm; none: not refined)",
    )
    parser.add_argument(
        "--seed",
        type=int,
        default=0,
        help="the mesher's seed (default 0): another seed gives another valid mesh",
    )
    parser.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from worker.engine.bundle import mesh_bundle

    summary = mesh_bundle(
        args.bundle,
        args.out,
        target_edge_mm=args.edge,
        epsilon_rel=args.epsilon,
        num_opt_iter=args.optimization_iterations,
        seed=args.seed,
        link_edge_mm=args.link_edge,
    )
    q = summary["mesh"]
    embedding = summary["embedding"]
    print(
        f"mesh: {q['tets']} tets, {q['nodes']} nodes, min dihedral {q['min_dihedral_deg']:.2f} deg, "
        f"{q['inverted_tets']} inverted, {q['degenerate_tets']} degenerate; Hausdorff outer boundary "
        f"<-> scan {q['hausdorff_mm']:.2f} mm (mean {q['mean_scan_to_mesh_mm']:.3f} mm); embedding "
        f"error at rest {embedding['embedding_error_rest_max_mm']:.1e} mm; fTetWild "
        f"{q['tetwild_wall_s']:.0f} s (seed {q['seed']}"
        f"{'' if q['deterministic'] else ', NOT reproducible: the seeded random library is missing'}); "
        f"results in {args.out}"
    )
    return 0
