"""The demo head's headline table: how close the head gets to each expression.

  python benchmarks/bench_demo_head.py BUNDLE [--mesh SKIN_VTU] [--poses a,b,...] [--workers 2]
          [--max-iterations 10] --out DIR

BUNDLE: the demo bundle (`facecloning demo build`) with a tet mesh as `skin.mesh`, or with `--mesh` the
skin.vtu of `facecloning mesh BUNDLE --out M` (the test mesh: `--edge 7.5 --epsilon 5e-3
--optimization-iterations 10`; the ~60k one: `--edge 4.2 --epsilon 1e-3 --optimization-iterations 20`),
which is then set as `skin.mesh` in a copy of the bundle under DIR/bundle.
Runs `facecloning optimize --what actuation` on every target (default; --poses to choose) into DIR/fit,
then writes DIR/headline.json and prints the table: per expression the area-weighted mean / p95 / max
error to the target of the neutral face, of the hand-set actuation and of the fitted one
(`worker.engine.demo.headline`), and which expressions are in the bundle's design set.
"""

from __future__ import annotations

import argparse
import json
import shutil
import time
from pathlib import Path

from worker.engine.demo.headline import headline_rows, headline_table
from worker.engine.design import optimize_design


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("bundle")
    parser.add_argument("--mesh", default=None, help="skin.vtu to use as the bundle's skin.mesh")
    parser.add_argument("--poses", default=None, help="comma-separated targets (default: all of them)")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--max-iterations", type=int, default=10)
    parser.add_argument("--out", required=True)
    args = parser.parse_args()
    out = Path(args.out)
    bundle = Path(args.bundle)
    if args.mesh:
        shutil.copytree(bundle, out / "bundle", dirs_exist_ok=True)
        bundle = out / "bundle"
        shutil.copyfile(args.mesh, bundle / "skin.vtu")
        project = json.loads((bundle / "project.json").read_text())
        project["skin"]["mesh"] = "skin.vtu"
        (bundle / "project.json").write_text(json.dumps(project, indent=1))
    started = time.perf_counter()
    if args.poses:
        poses = [p.strip() for p in args.poses.split(",") if p.strip()]
    else:
        poses = [t["name"] for t in json.loads((bundle / "project.json").read_text())["targets"]]
    summary = optimize_design(
        bundle,
        out / "fit",
        what="actuation",
        poses=poses,
        workers=args.workers,
        max_iterations=args.max_iterations,
    )
    rows = headline_rows(bundle, out / "fit")
    wall_s = time.perf_counter() - started
    (out / "headline.json").write_text(
        json.dumps({"rows": rows, "n_tets": summary["n_tets"], "wall_s": wall_s}, indent=1)
    )
    print(
        f"{summary['n_tets']} tets, {len(rows)} expressions, {wall_s:.0f} s (mean / p95 / max mm, "
        "area-weighted)"
    )
    print(headline_table(rows))


if __name__ == "__main__":
    main()
