"""Service benchmark: API latency under load while a job runs, and worker scaling on a multi-pose job.

1. Scaling: one multi-pose `simulate` job (each pose a separate subtask) on 1, then 2 Celery worker
   processes; the service's own job timestamps (created → finished) give the time. Each worker process
   is limited to one numerical thread, so the figure shows what a second worker *process* (another
   machine, in production) adds. `--repeats` alternating pairs of runs; the medians are compared.
2. Latency: 50 concurrent clients alternately list projects and poll the job while a multi-pose job
   runs on one worker; p50 / p95 / max latency, throughput and the error count. Twice: as monitoring
   clients do, each polling once per `--poll-interval-s` (default 1 s, phases spread evenly over the
   period, every client built before the clock starts), and closed-loop
   (every client sends its next request the moment the last one returns: the server's throughput
   limit, where latency is concurrency / throughput).

Runs the real stack (private Redis, uvicorn, Celery workers, SQLite or PostgreSQL) from
`tests.service.stack`. Prints a Markdown table for docs/benchmarks.md and writes
benchmarks/results/service-<db>.json.
Usage: `.venv/bin/python benchmarks/bench_service.py [--database postgresql] [--api-processes 2]`.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import statistics
import sys
import tempfile
import time
from datetime import datetime
from pathlib import Path

import httpx

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from tests.service.problems import bar_poses_zip  # noqa: E402
from tests.service.stack import private_stack, wait_for  # noqa: E402

ONE_THREAD = {
    "OMP_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
    "NUMBA_NUM_THREADS": "1",
    "OPENBLAS_NUM_THREADS": "1",
}


def submit(client: httpx.Client, project_id: int, problem_id: int) -> int:
    response = client.post(
        f"/api/projects/{project_id}/jobs", json={"kind": "simulate", "params": {"problem": problem_id}}
    )
    response.raise_for_status()
    return response.json()["id"]


def wait_done(client: httpx.Client, job_id: int, timeout_s: float = 1800) -> dict:
    job = wait_for(
        lambda: (
            (j := client.get(f"/api/jobs/{job_id}").json())["state"] in ("succeeded", "failed", "cancelled")
            and j
        ),
        timeout_s,
        f"job {job_id}",
        interval_s=0.5,
    )
    if job["state"] != "succeeded":
        raise SystemExit(f"job {job_id} {job['state']}: {job['error']}")
    return job


def job_seconds(job: dict) -> float:
    return (
        datetime.fromisoformat(job["finished_at"]) - datetime.fromisoformat(job["created_at"])
    ).total_seconds()


def upload(
    client: httpx.Client, project_id: int, poses: int, divisions: tuple[int, int, int], steps: int
) -> int:
    response = client.post(
        f"/api/projects/{project_id}/files",
        params={"kind": "problem", "name": f"p{poses}.zip"},
        content=bar_poses_zip(poses, divisions, steps),
        headers={"Content-Type": "application/zip"},
    )
    response.raise_for_status()
    return response.json()["id"]


async def hammer(
    url: str, token: str, job_id: int, clients: int, requests: int, interval_s: float = 0.0
) -> tuple[list[float], int]:
    latencies: list[float] = []
    errors = 0
    # Every client is built before the clock starts: an httpx client loads its TLS trust store when it
    # is made (~15 ms of CPU each), and building 50 inside the timed loop blocked the event loop for
    # most of a second, so the first clients' phases ran out together and they polled in one burst of
    # 30+ requests every period instead of spread evenly across it.
    pool = [
        httpx.AsyncClient(base_url=url, headers={"Authorization": f"Bearer {token}"}, timeout=30)
        for _ in range(clients)
    ]
    start = time.perf_counter()

    async def one_client(index: int, client: httpx.AsyncClient) -> None:
        nonlocal errors
        # A fixed schedule, phases spread over one period: a slow answer delays this client only.
        next_at = start + interval_s * index / clients
        for i in range(requests):
            await asyncio.sleep(max(0.0, next_at - time.perf_counter()))
            next_at += interval_s
            path = "/api/projects" if (i + index) % 2 == 0 else f"/api/jobs/{job_id}"
            started = time.perf_counter()
            try:
                response = await client.get(path)
                ok = response.status_code == 200
            except httpx.HTTPError:
                ok = False
            latencies.append(time.perf_counter() - started)
            errors += not ok

    try:
        await asyncio.gather(*(one_client(i, c) for i, c in enumerate(pool)))
    finally:
        await asyncio.gather(*(c.aclose() for c in pool))
    return latencies, errors


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--database", choices=["sqlite", "postgresql"], default="sqlite")
    parser.add_argument("--poses", type=int, default=8)
    # 24k tets and 10 load steps: about 1.5 s per pose, so the job's cost is the poses', not the queue's
    parser.add_argument("--divisions", default="40,10,10", help="bar mesh cells per axis")
    parser.add_argument("--load-steps", type=int, default=10)
    parser.add_argument("--repeats", type=int, default=3, help="1- and 2-worker runs of the scaling job")
    parser.add_argument("--clients", type=int, default=50)
    parser.add_argument("--requests", type=int, default=20, help="requests per client")
    parser.add_argument(
        "--worker-niceness",
        type=int,
        default=10,
        help="nice value of the workers, as `make serve` starts them (0: same as the API)",
    )
    parser.add_argument("--poll-interval-s", type=float, default=1.0, help="monitoring clients' poll period")
    parser.add_argument("--api-processes", type=int, default=2, help="uvicorn worker processes")
    args = parser.parse_args()
    divisions = tuple(int(v) for v in args.divisions.split(","))
    results: dict = {
        "database": args.database,
        "poses": args.poses,
        "divisions": divisions,
        "load_steps": args.load_steps,
    }
    env = {**ONE_THREAD, "FACECLONING_MAX_UPLOAD_MB": "50"}
    with tempfile.TemporaryDirectory() as tmp, private_stack(args.database, Path(tmp), env) as stack:
        created = stack.run_cli("admin", "create-user", "bench", "--admin")
        token = created.stdout.strip().splitlines()[-1]
        stack.start_api(args.api_processes)
        client = stack.client(token)
        project = client.post("/api/projects", json={"name": "bench"}).json()["id"]
        warm = upload(client, project, 2, divisions, args.load_steps)
        work = upload(client, project, args.poses, divisions, args.load_steps)
        # The latency run needs a job that outlasts the 50 clients' requests.
        long_job = upload(client, project, 6 * args.poses, divisions, args.load_steps)
        # Alternating 1- and 2-worker runs, the median of each: one pass scatters by ±15 % on the
        # shared VM, and alternating spreads a slow spell over both counts.
        timings: dict[int, list[float]] = {1: [], 2: []}
        for _ in range(args.repeats):
            for workers in (1, 2):
                for _ in range(workers):
                    stack.start_worker(niceness=args.worker_niceness)
                wait_done(client, submit(client, project, warm))  # import + JIT in the worker processes
                job = wait_done(client, submit(client, project, work))
                timings[workers].append(job_seconds(job))
                print(f"{workers} worker(s): {args.poses} poses in {timings[workers][-1]:.1f} s", flush=True)
                stack.stop_workers()
        for workers, seconds in timings.items():
            results[f"workers_{workers}_s"] = statistics.median(seconds)
            results[f"workers_{workers}_all_s"] = seconds
        results["speedup"] = results["workers_1_s"] / results["workers_2_s"]

        stack.start_worker(niceness=args.worker_niceness)
        wait_done(client, submit(client, project, warm))
        job_id = submit(client, project, long_job)
        wait_for(
            lambda: client.get(f"/api/jobs/{job_id}").json()["state"] == "running", 120, "the job to run"
        )
        results["clients"] = args.clients
        for mode, interval in (("polling", args.poll_interval_s), ("closed_loop", 0.0)):
            started = time.perf_counter()
            latencies, errors = asyncio.run(
                hammer(stack.url, token, job_id, args.clients, args.requests, interval)
            )
            took = time.perf_counter() - started
            running = client.get(f"/api/jobs/{job_id}").json()["state"] == "running"
            latencies.sort()
            results[mode] = {
                "interval_s": interval,
                "requests": len(latencies),
                "errors": errors,
                "requests_per_s": len(latencies) / took,
                "p50_ms": 1000 * statistics.median(latencies),
                "p95_ms": 1000 * latencies[int(0.95 * (len(latencies) - 1))],
                "max_ms": 1000 * latencies[-1],
                "job_still_running": running,
            }
        client.post(f"/api/jobs/{job_id}/cancel")
    out = REPO / "benchmarks" / "results"
    out.mkdir(parents=True, exist_ok=True)
    (out / f"service-{args.database}.json").write_text(json.dumps(results, indent=2))
    r = results
    columns = "database | clients × requests | mode | req/s | p50 ms | p95 ms | max ms | errors | job running"
    print(f"\n| {columns} |")
    print("|---|---|---|---|---|---|---|---|---|")
    for mode in ("polling", "closed_loop"):
        m = r[mode]
        label = f"poll every {m['interval_s']:g} s" if m["interval_s"] else "closed loop"
        print(
            f"| {r['database']} | {r['clients']} × {args.requests} | {label} | {m['requests_per_s']:.0f} | "
            f"{m['p50_ms']:.1f} | {m['p95_ms']:.1f} | {m['max_ms']:.1f} | {m['errors']} | "
            f"{m['job_still_running']} |"
        )
    print("\n| database | poses | 1 worker s (median; all) | 2 workers s (median; all) | speed-up |")
    print("|---|---|---|---|---|")
    every = {w: ", ".join(f"{s:.1f}" for s in r[f"workers_{w}_all_s"]) for w in (1, 2)}
    print(
        f"| {r['database']} | {r['poses']} | {r['workers_1_s']:.1f}; {every[1]} | "
        f"{r['workers_2_s']:.1f}; {every[2]} | {r['speedup']:.2f}× |"
    )
    return 0 if r["polling"]["errors"] == 0 and r["closed_loop"]["errors"] == 0 else 1


if __name__ == "__main__":
    raise SystemExit(main())
