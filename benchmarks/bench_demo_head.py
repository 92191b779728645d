"""The demo head's headline table: how close the head gets to each expression.

  python benchmarks/bench_demo_head.py MESHED_BUNDLE [--poses a,b,...] [--workers 2]
          [--max-iterations 10] --out DIR

MESHED_BUNDLE: the demo bundle with a tet mesh as `skin.mesh` (tests/engine/demo/demo_skin.py makes the
test one; `facecloning mesh BUNDLE --edge 4.2 --epsilon 1e-3 --optimization-iterations 20` the ~60k one).
Runs `facecloning optimize --what actuation` on every target (default; --poses to choose) into DIR/fit,
then writes DIR/headline.json and prints the table: per expression the area-weighted mean / p95 / max
error to the target of the neutral face, of the hand-set actuation and of the fitted one
(`worker.engine.demo.headline`), and which expressions are in the bundle's design set.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from worker.engine.demo.headline import headline_rows, headline_table
from worker.engine.design import optimize_bundle


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("bundle")
    parser.add_argument("--poses", default=None, help="comma-separated targets (default: all of them)")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--max-iterations", type=int, default=10)
    parser.add_argument("--out", required=True)
    args = parser.parse_args()
    out = Path(args.out)
    started = time.perf_counter()
    if args.poses:
        poses = [p.strip() for p in args.poses.split(",") if p.strip()]
    else:
        poses = [t["name"] for t in json.loads((Path(args.bundle) / "project.json").read_text())["targets"]]
    summary = optimize_bundle(args.bundle, out / "fit", what="actuation", poses=poses, workers=args.workers,
                              max_iterations=args.max_iterations)
    rows = headline_rows(args.bundle, out / "fit")
    wall_s = time.perf_counter() - started
    (out / "headline.json").write_text(json.dumps({"rows": rows, "n_tets": summary["n_tets"],
                                                   "wall_s": wall_s}, indent=1))
    print(f"{summary['n_tets']} tets, {len(rows)} expressions, {wall_s:.0f} s (mean / p95 / max mm, "
          "area-weighted)")
    print(headline_table(rows))


if __name__ == "__main__":
    main()
