"""`facecloning simulate PROBLEM.json --out DIR`: static neo-Hookean simulation of one problem.

Writes DIR/result.vtu and DIR/summary.json (see worker.engine.simulate). Exit 0 when Newton
converged, 1 when it ran but did not converge (the summary says `"converged": false`), 2 on bad input.
"""

from __future__ import annotations

import argparse


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "simulate",
        help="solve a static neo-Hookean problem (PROBLEM.json) and write result.vtu + summary.json",
    )
    parser.add_argument("problem", help="PROBLEM.json (mesh path relative to it)")
    parser.add_argument("--out", required=True, help="output folder")
    parser.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from worker.engine.simulate import simulate_problem

    summary = simulate_problem(args.problem, args.out)
    state = "converged" if summary["converged"] else "did NOT converge"
    print(
        f"simulate: {state} in {summary['newton_iterations']} Newton iterations over "
        f"{summary['load_steps']} load steps ({summary['tetrahedra']} tets, {summary['linear_solver']}, "
        f"{summary['wall_seconds']:.2f} s); results in {args.out}"
    )
    return 0 if summary["converged"] else 1
