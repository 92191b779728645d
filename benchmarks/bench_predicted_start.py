"""The thickness optimizer's trial equilibria from a predicted start against from the last equilibrium.

  python benchmarks/bench_predicted_start.py MESHED_BUNDLE [--poses smile,jaw_open]
         [--max-iterations 4] [--out DIR]

Runs the same `optimize --what thickness` twice in this process, one after the other on 1 worker: the
reference with the prediction switched off (every trial's Newton starts at the accepted iterate's
equilibrium, as before), then as shipped (from x + dx/dalpha · dalpha, `adjoint.predicted_start`).
Prints each run's wall time, Newton iterations over all equilibria and the ratios, and whether both
ran through the same iterates (objective per iteration). MESHED_BUNDLE: a bundle with `skin.mesh`
(e.g. the demo bundle with a ~60k mesh, docs/benchmarks.md "Newton from a predicted equilibrium").
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path


def _run(bundle: str, out: Path, poses: list[str], max_iterations: int, predicted: bool) -> dict:
    from worker.engine.design import adjoint
    from worker.engine.design.optimize import optimize_design

    shares, solve = adjoint.PREDICTOR_SHARES, adjoint.solve_equilibrium
    newton = []

    def counted(*args, **kwargs):
        equilibrium = solve(*args, **kwargs)
        newton.append(equilibrium.iterations)
        return equilibrium

    adjoint.PREDICTOR_SHARES = shares if predicted else ()
    adjoint.solve_equilibrium = counted
    try:
        started = time.perf_counter()
        optimize_design(bundle, out, what="thickness", poses=poses, workers=1, max_iterations=max_iterations)
        wall_s = time.perf_counter() - started
    finally:
        adjoint.PREDICTOR_SHARES, adjoint.solve_equilibrium = shares, solve
    rows = json.loads((out / "convergence_thickness.json").read_text())
    return {
        "wall_s": wall_s,
        "optimizer_s": rows[-1]["time_s"],
        "newton": sum(newton),
        "solves": len(newton),
        "objective": [r["objective"] for r in rows],
    }


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("bundle")
    parser.add_argument("--poses", default="smile,jaw_open")
    parser.add_argument("--max-iterations", type=int, default=4)
    parser.add_argument("--out", default="bench-predicted-start")
    args = parser.parse_args()
    out, poses = Path(args.out), args.poses.split(",")
    reference = _run(args.bundle, out / "from-last-equilibrium", poses, args.max_iterations, predicted=False)
    predicted = _run(args.bundle, out / "from-prediction", poses, args.max_iterations, predicted=True)
    for name, row in (
        ("from the last equilibrium (reference)", reference),
        ("from the prediction", predicted),
    ):
        print(
            f"{name:40s} {row['wall_s']:7.1f} s in all, {row['optimizer_s']:7.1f} s in the optimizer, "
            f"{row['newton']:5d} Newton iterations in {row['solves']} solves"
        )
    print(
        f"ratio to the reference: wall {predicted['wall_s'] / reference['wall_s']:.2f}, optimizer "
        f"{predicted['optimizer_s'] / reference['optimizer_s']:.2f}, Newton iterations "
        f"{predicted['newton'] / max(reference['newton'], 1):.2f}"
    )
    same = len(reference["objective"]) == len(predicted["objective"]) and all(
        abs(a - b) <= 1e-6 * abs(a)
        for a, b in zip(reference["objective"], predicted["objective"], strict=True)
    )
    print("the same iterates (objective per iteration to 1e-6):", same)


if __name__ == "__main__":
    main()
