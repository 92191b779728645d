"""The instant preview's accuracy and build time on the demo head.

  python benchmarks/bench_preview.py BUNDLE [--samples 256] [--held-out 60] [--seed 0] [--workers 2]
          [--out DIR]
  python benchmarks/bench_preview.py --report DIR     (the tables and picture of an earlier build)

BUNDLE: a meshed demo bundle (the demo bundle with the test mesh as skin.mesh, as
tests/engine/demo/demo_skin.py's `meshed_bundle_dir` makes it). Builds the preview (`build_preview`)
and prints the held-out error table (overall, by reach quartile, by dominant actuator), every candidate
map's leave-one-out and held-out errors, the file size and the wall times, and renders the worst
held-out pose (DIR/worst/errors.png: preview | FEM | their distance, as `facecloning errors` draws a
pair, on a scale that ends at the pose's largest distance rounded up). Timings on
a shared machine vary; docs/benchmarks.md says how loaded it was.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import resource
from pathlib import Path


def _row(label: str, stats: dict) -> str:
    return (
        f"| {label} | {stats.get('poses', '')} | {stats['mean_mm']:.3f} | {stats['p95_mm']:.3f} "
        f"| {stats['max_mm']:.3f} |"
    )


def print_tables(summary: dict) -> None:
    held = summary["held_out_error"]
    print(
        f"model {summary['model']['map']} on {summary['basis']['modes']} modes, "
        f"{summary['bytes'] / 1e6:.2f} MB, {summary['vertices']} vertices; training poses "
        f"{summary['samples']['solved']}/{summary['samples']['training']}, held-out "
        f"{summary['held_out']['solved']}/{summary['held_out']['requested']}; wall "
        f"{summary['wall_seconds']['total']:.0f} s (solves {summary['wall_seconds']['solves']:.0f} s, "
        f"load {os.getloadavg()[0]:.1f})"
    )
    print("| held-out poses | poses | mean (mm) | p95 (mm) | max (mm) |\n|---|---|---|---|---|")
    print(_row("all", held))
    for b in held["by_reach"]:
        print(_row(f"reach {b['reach'][0]:.2f}–{b['reach'][1]:.2f}", b))
    for name, stats in held["by_dominant_actuator"].items():
        print(_row(f"dominant {name}", stats))
    print(_row("basis alone (floor)", summary["basis"]["held_out_floor"]))
    print("\n| map | numbers | leave-one-out vertex RMS (mm) | held-out mean | p95 | max (mm) |")
    print("|---|---|---|---|---|---|")
    for c in summary["candidates"]:
        h = c["held_out"]
        print(
            f"| {c['map']} | {c['numbers']} | {c['loo_vertex_rms_mm']:.3f} | {h['mean_mm']:.3f} | "
            f"{h['p95_mm']:.3f} | {h['max_mm']:.3f} |"
        )


def nice_ceil(x: float) -> float:
    """The smallest 1, 2 or 5 x 10^k at or above x > 0 (the Actuation page's difference scale)."""
    power = 10.0 ** math.floor(math.log10(x))
    return next(m * power for m in (1, 2, 5, 10) if m * power >= x * (1 - 1e-9))


def render_worst(out: Path, summary: dict) -> dict:
    """The worst held-out pose: preview | FEM | their distance. The paper's 0-4 mm scale would paint a
    1.4 mm worst case in blues and greens, so the scale ends at its largest distance, rounded up."""
    from worker.engine.evaluate import error_map_files

    vmax_mm = nice_ceil(summary["held_out_error"]["worst_pose"]["max_mm"])
    return error_map_files(
        str(out / "worst_preview.ply"), str(out / "worst_fem.ply"), str(out / "worst"), vmax_mm=vmax_mm
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("bundle", nargs="?")
    parser.add_argument("--report", help="print the tables of an earlier build's folder instead")
    parser.add_argument("--samples", type=int, default=256)
    parser.add_argument("--held-out", type=int, default=60)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--out", default="/tmp/bench_preview")
    args = parser.parse_args()
    from worker.engine.preview import build_preview

    if args.report:
        out = Path(args.report)
        summary = json.loads((out / "preview.json").read_text())
    else:
        out = Path(args.out)
        summary = build_preview(
            args.bundle,
            out,
            samples=args.samples,
            held_out=args.held_out,
            seed=args.seed,
            workers=args.workers,
        )
        # the pool's processes have ended, so their CPU time is in RUSAGE_CHILDREN
        used = [resource.getrusage(who) for who in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN)]
        cpu_s = sum(u.ru_utime + u.ru_stime for u in used)
        print(f"CPU time of the build, all processes: {cpu_s:.0f} s ({cpu_s / 2:.0f} s on 2 idle cores)")
    print_tables(summary)
    worst = render_worst(out, summary)
    print(
        f"worst held-out pose {summary['held_out_error']['worst_pose']['actuation']}: "
        f"{worst.get('png', 'errors.png')} in {out / 'worst'}"
    )


if __name__ == "__main__":
    main()
