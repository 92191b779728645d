"""Design optimization benchmarks and the validation matrix (ground truths the optimizer must recover).

  python benchmarks/bench_design.py validate [--seeds 5] [--out DIR]
      thickness recovery (block, shell; adjoint, penalty) and actuation recovery (block), 5 seeds each:
      alpha / actuation error, matching error, iterations, wall time -> DIR/validation.json + table.
  python benchmarks/bench_design.py demo BUNDLE [--fit-pose smile] [--thickness-poses a,b,...]
          [--actuation-from RESULT.json] [--max-iterations N] [--stages actuation,thickness] [--out DIR]
      optimize_design on a (meshed) bundle: one actuation fit (of --fit-pose) and the thickness
      optimization over --thickness-poses (from the actuations of --actuation-from, e.g. an earlier
      fit), penalty vs adjoint, 1 vs 2 worker processes; wall time and peak memory of each run, run
      one after another in their own processes, so the rows share the machine's state.

Timings on a shared machine vary; docs/benchmarks.md says how loaded it was.
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time
from pathlib import Path


def _validate(args) -> None:
    from worker.engine.design import validate_thickness_recovery

    rows = []
    methods = ("adjoint", "penalty")
    cases = [(shape, method, "thickness") for shape in ("block", "shell") for method in methods]
    cases += [("block", method, "actuation") for method in ("adjoint", "penalty")]
    for shape, method, what in cases:
        for seed in range(args.seeds):
            out = Path(args.out) / f"{what}_{shape}_{method}_{seed}"
            t0 = time.perf_counter()
            s = validate_thickness_recovery(out, shape=shape, seed=seed, method=method, what=what)
            row = {
                "what": what,
                "shape": shape,
                "method": method,
                "seed": seed,
                "alpha_error_max_rel": s["alpha_error_max_rel"],
                "match_error_mm_max": s["match_error_mm_max"],
                "actuation_error_max": s.get("actuation_error_max"),
                "iterations": s["iterations"],
                "converged": s["converged"],
                "wall_s": time.perf_counter() - t0,
            }
            rows.append(row)
            print(json.dumps(row), flush=True)
    Path(args.out).mkdir(parents=True, exist_ok=True)
    (Path(args.out) / "validation.json").write_text(json.dumps(rows, indent=1))
    print(
        "| what | shape | method | seeds converged | max α err (rel) | max match err (mm) | max p err "
        "| mean wall (s) |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for shape, method, what in cases:
        sel = [r for r in rows if (r["shape"], r["method"], r["what"]) == (shape, method, what)]
        perr = max((r["actuation_error_max"] or 0.0) for r in sel)
        print(
            f"| {what} | {shape} | {method} | {sum(r['converged'] for r in sel)}/{len(sel)} | "
            f"{max(r['alpha_error_max_rel'] for r in sel):.1e} | "
            f"{max(r['match_error_mm_max'] for r in sel):.1e} | "
            f"{perr:.1e} | {sum(r['wall_s'] for r in sel) / len(sel):.1f} |"
        )


def _one(args) -> None:
    """Child process: one optimize_design run; prints wall time and peak RSS."""
    from worker.engine.design import optimize_design
    from worker.engine.design import tolerances as tol
    from worker.engine.design.results import read_result_actuation, read_result_states

    poses = args.poses.split(",") if args.poses else None
    start = read_result_actuation(args.actuation_from) if args.actuation_from else None
    states = read_result_states(args.actuation_from) if args.actuation_from else None
    t0 = time.perf_counter()
    s = optimize_design(
        args.bundle,
        args.out,
        method=args.method,
        what=args.what,
        poses=poses,
        workers=args.workers,
        start_actuation=start,
        start_states=states,
        max_iterations=args.max_iterations or tol.OPTIMIZER_MAX_ITERATIONS,
    )
    usage = resource.getrusage(resource.RUSAGE_SELF)
    peak_mb = usage.ru_maxrss / 1024
    child_mb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
    # The optimizer's own time (its convergence record's clock), without set-up and the forward
    # simulations of the before/after report.
    rows = json.loads((Path(args.out) / f"convergence_{args.what}.json").read_text())
    print(
        json.dumps(
            {
                "method": args.method,
                "what": args.what,
                "workers": args.workers,
                "wall_s": time.perf_counter() - t0,
                "optimizer_s": rows[-1]["time_s"],
                # CPU time of this process: on a shared machine, the figure that load does not inflate
                "cpu_s": usage.ru_utime + usage.ru_stime,
                "peak_rss_mb": peak_mb,
                "peak_rss_worker_mb": child_mb,
                "n_tets": s["n_tets"],
                "iterations": s["iterations"],
                "converged": s["converged"],
                "poses": [
                    (
                        p["name"],
                        p["in_thickness_set"],
                        round(p["error_mm_before"]["mean"], 3),
                        round(p["error_mm_after"]["mean"], 3),
                    )
                    for p in s["poses"]
                ],
            }
        ),
        flush=True,
    )


def _demo(args) -> None:
    poses = {"actuation": args.fit_pose, "thickness": args.thickness_poses}
    rows: dict[tuple[str, str, int], dict] = {}
    for what in args.stages.split(","):
        for method in ("adjoint", "penalty"):
            for workers in (1, 2):
                if method == "penalty" and workers == 2:
                    continue  # the penalty method is one coupled system: nothing to farm out
                if what == "actuation" and workers == 2:
                    continue  # one expression: nothing to farm out either
                out = Path(args.out) / f"{what}_{method}_{workers}"
                cmd = [
                    sys.executable,
                    __file__,
                    "one",
                    args.bundle,
                    "--what",
                    what,
                    "--method",
                    method,
                    "--workers",
                    str(workers),
                    "--out",
                    str(out),
                ]
                if poses[what]:
                    cmd += ["--poses", poses[what]]
                if args.actuation_from and what == "thickness":
                    cmd += ["--actuation-from", args.actuation_from]
                if args.max_iterations:
                    cmd += ["--max-iterations", str(args.max_iterations)]
                proc = subprocess.run(cmd, capture_output=True, text=True)
                print(proc.stdout.strip() or proc.stderr.strip().splitlines()[-1], flush=True)
                if proc.returncode in (0, 1) and proc.stdout.strip():
                    rows[(what, method, workers)] = json.loads(proc.stdout.strip().splitlines()[-1])
    # The ratios to each row's reference: penalty against adjoint (1 worker), 2 workers against 1.
    for (what, method, workers), row in rows.items():
        reference = rows.get((what, "adjoint", 1))
        if reference is None or (method, workers) == ("adjoint", 1):
            continue
        label = "penalty / adjoint" if method == "penalty" else "adjoint, 1 / 2 workers"
        ratio = (
            row["wall_s"] / reference["wall_s"]
            if method == "penalty"
            else reference["optimizer_s"] / row["optimizer_s"]
        )
        what_ratio = "wall" if method == "penalty" else "optimizer time"
        print(f"{what}: {label}: {ratio:.2f}x ({what_ratio})", flush=True)


def main() -> None:
    parser = argparse.ArgumentParser()
    sub = parser.add_subparsers(dest="mode", required=True)
    v = sub.add_parser("validate")
    v.add_argument("--seeds", type=int, default=5)
    v.add_argument("--out", default="bench-design-validation")
    d = sub.add_parser("demo")
    d.add_argument("bundle")
    d.add_argument("--fit-pose", default="smile", help="the expression of the one actuation fit")
    d.add_argument("--thickness-poses", default=None, help="the thickness set (default: every target)")
    d.add_argument(
        "--actuation-from", default=None, help="result.json whose actuations the thickness runs use"
    )
    d.add_argument("--max-iterations", type=int, default=None)
    d.add_argument("--stages", default="actuation,thickness")
    d.add_argument("--out", default="bench-design-demo")
    o = sub.add_parser("one")
    o.add_argument("bundle")
    o.add_argument("--what", default="actuation")
    o.add_argument("--method", default="adjoint")
    o.add_argument("--workers", type=int, default=1)
    o.add_argument("--poses", default=None)
    o.add_argument("--actuation-from", default=None)
    o.add_argument("--max-iterations", type=int, default=None)
    o.add_argument("--out", required=True)
    args = parser.parse_args()
    {"validate": _validate, "demo": _demo, "one": _one}[args.mode](args)


if __name__ == "__main__":
    main()
