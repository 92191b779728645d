"""Service benchmark: one multi-pose thickness optimization (`optimize`, what "thickness") on 1, then 2
Celery worker processes, each limited to one numerical thread, so the second process stands for a
second machine. With two, the other worker takes its share of every batch of the step's per-pose work
(forward simulations, pose evaluations, error maps: worker/tasks/spread.py). The job's own created →
finished timestamps give the times; `--repeats` alternating pairs, medians compared; every run must
reach the same thickness.

The bundle: a folder with a ready skin mesh (`skin.mesh`); by default the suite's ~10k-tet demo skin
(tests/engine/demo/demo_skin.py, built and cached on first use). Runs the real stack (private Redis,
uvicorn, workers, SQLite or PostgreSQL) from `tests.service.stack`; prints a Markdown row for
docs/benchmarks.md and writes benchmarks/results/service-design-<db>.json.
Usage: `.venv/bin/python benchmarks/bench_service_design.py [BUNDLE_DIR] [--poses a,b,...]
[--max-iterations 3] [--repeats 2] [--database postgresql]`.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
from datetime import datetime
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from benchmarks.bench_service import ONE_THREAD, job_seconds, wait_done  # noqa: E402
from tests.service.stack import private_stack, zipped  # noqa: E402

EIGHT_POSES = "smile,jaw_open,brow_raise,pucker,lip_funnel,cheek_puff,mouth_left,surprise"


def submit(client, project: int, params: dict) -> int:  # type: ignore[no-untyped-def]
    response = client.post(f"/api/projects/{project}/jobs", json={"kind": "optimize", "params": params})
    response.raise_for_status()
    return response.json()["id"]


def stage_starts(client, job: dict) -> dict[str, float]:  # type: ignore[no-untyped-def]
    """When each progress stage first reported, in seconds after the job was created."""
    created = datetime.fromisoformat(job["created_at"])
    starts: dict[str, float] = {}
    after = 0
    while True:
        events = client.get(f"/api/jobs/{job['id']}/log", params={"after": after, "limit": 200}).json()
        if not events:
            return starts
        for event in events:
            stage = event["data"].get("stage") if event["kind"] == "progress" else None
            if stage and stage not in starts:
                starts[stage] = round((datetime.fromisoformat(event["at"]) - created).total_seconds(), 1)
        after = events[-1]["id"]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("bundle", nargs="?", default=None, help="bundle folder with skin.mesh")
    parser.add_argument("--poses", default=EIGHT_POSES, help="the thickness set (comma-separated targets)")
    parser.add_argument("--max-iterations", type=int, default=3)
    parser.add_argument("--database", choices=["sqlite", "postgresql"], default="sqlite")
    parser.add_argument("--repeats", type=int, default=2, help="alternating pairs of 1- and 2-worker runs")
    args = parser.parse_args()
    if args.bundle is None:
        from tests.engine.demo.demo_skin import meshed_bundle_dir

        bundle_dir = meshed_bundle_dir()
    else:
        bundle_dir = Path(args.bundle)
    poses = [p for p in args.poses.split(",") if p]
    results: dict = {"database": args.database, "bundle": bundle_dir.name, "poses": poses}
    env = {**ONE_THREAD, "FACECLONING_MAX_UPLOAD_MB": "200"}
    with tempfile.TemporaryDirectory() as tmp, private_stack(args.database, Path(tmp), env) as stack:
        token = stack.run_cli("admin", "create-user", "bench", "--admin").stdout.strip().splitlines()[-1]
        stack.start_api()
        client = stack.client(token)
        client.timeout = 300
        project = client.post("/api/projects", json={"name": "bench"}).json()["id"]
        response = client.post(
            f"/api/projects/{project}/files",
            params={"kind": "bundle", "name": "bundle.zip"},
            content=zipped(bundle_dir),
            headers={"Content-Type": "application/zip"},
        )
        response.raise_for_status()
        bundle = response.json()["id"]
        params = {
            "bundle": bundle,
            "what": "thickness",
            "poses": poses,
            "max_iterations": args.max_iterations,
        }
        runs: dict[int, list[dict]] = {1: [], 2: []}
        # Alternating 1- and 2-worker runs (`--repeats` pairs); the medians are compared.
        for _ in range(args.repeats):
            for workers in (1, 2):
                started = [stack.start_worker() for _ in range(workers)]
                for worker in started:
                    stack.wait_worker_ready(worker)
                # Warm every worker process (imports, numba's compilation) as a long-lived one is:
                # a short run over two poses, which the other worker helps with.
                wait_done(
                    client, submit(client, project, {**params, "poses": poses[:2], "max_iterations": 1})
                )
                job = wait_done(client, submit(client, project, params), timeout_s=3600)
                summary = job["summary"]
                run = {
                    "seconds": job_seconds(job),
                    "iterations": summary["iterations"],
                    "pose_evaluations": summary.get("pose_evaluations"),
                    "stage_starts_s": stage_starts(client, job),
                    "alpha": summary["thickness"]["alpha"],
                }
                runs[workers].append(run)
                print(
                    f"{workers} worker(s): {run['seconds']:.1f} s, {run['pose_evaluations']}, "
                    f"stages start at {run['stage_starts_s']} s",
                    flush=True,
                )
                stack.stop_workers()
        results["runs"] = runs
    seconds = {w: [r["seconds"] for r in runs[w]] for w in (1, 2)}
    results["median_s"] = {w: statistics.median(seconds[w]) for w in (1, 2)}
    results["speedup"] = results["median_s"][1] / results["median_s"][2]
    alphas = [r["alpha"] for w in (1, 2) for r in runs[w]]
    results["alpha_max_difference"] = float(np.max(np.abs(np.subtract(alphas, alphas[0]))))
    out = REPO / "benchmarks" / "results"
    out.mkdir(parents=True, exist_ok=True)
    (out / f"service-design-{args.database}.json").write_text(json.dumps(results, indent=2))
    shared = runs[2][-1]["pose_evaluations"] or {}
    columns = "poses | iterations | 1 worker s (median; all) | 2 workers s (median; all) | speed-up"
    print(f"\n| database | {columns} | items here / elsewhere (last 2-worker run) | max Δα over all runs |")
    print("|---|---|---|---|---|---|---|---|")
    every = {w: ", ".join(f"{v:.1f}" for v in seconds[w]) for w in (1, 2)}
    cells = [
        args.database,
        len(poses),
        " / ".join(str(r["iterations"]) for w in (1, 2) for r in runs[w]),
        f"{results['median_s'][1]:.1f}; {every[1]}",
        f"{results['median_s'][2]:.1f}; {every[2]}",
        f"{results['speedup']:.2f}×",
        f"{shared.get('here')} / {shared.get('elsewhere')}",
        f"{results['alpha_max_difference']:.1e}",
    ]
    print("| " + " | ".join(str(c) for c in cells) + " |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
