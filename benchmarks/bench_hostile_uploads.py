"""The API's memory while hostile uploads arrive: a 1 GiB zip bomb (1 MB on the wire), a 200 MB CSV,
and the worst bundle the limits let through to a parse (a project.json of numbers just under
`max_json_mb`, deflating about 5x). For each: the answer, the API process's resident memory (idle and
peak, sampled every 50 ms) and whether `/api/health` kept answering meanwhile, and how fast.

Runs the real stack (private Redis, uvicorn, SQLite) from `tests.service.stack` with the default
limits, the upload limit raised to 250 MB so that the CSV is read at all. Prints one line per upload.
Usage: `.venv/bin/python benchmarks/bench_hostile_uploads.py`.
"""

from __future__ import annotations

import random
import sys
import tempfile
import threading
import time
import zipfile
from pathlib import Path

import httpx

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from tests.service.stack import private_stack  # noqa: E402


def rss_kib(pid: int) -> int:
    for line in open(f"/proc/{pid}/status"):
        if line.startswith("VmRSS"):
            return int(line.split()[1])
    raise RuntimeError("no VmRSS")


def bomb(path: Path) -> None:
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as archive:
        with archive.open("project.json", "w", force_zip64=True) as out:
            out.write(b'{"format": 1, "pad": "')
            for _ in range(1024):
                out.write(b" " * (1 << 20))
            out.write(b'"}')


def numbers(path: Path) -> None:
    random.seed(1)
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as archive:
        with archive.open("project.json", "w") as out:
            out.write(b'{"format": 1, "pad": [')
            written = 0
            while written < 15 * 2**20:
                piece = ",".join(f"{random.random():.6f}" for _ in range(10000)).encode() + b","
                out.write(piece)
                written += len(piece)
            out.write(b"0]}")


def csv(path: Path) -> None:
    with open(path, "wb") as out:
        out.write(b"strain,stress\n")
        rows = b"0.1,2\n" * (1 << 16)
        while out.tell() < 200_000_000:
            out.write(rows)


def measure(stack, client: httpx.Client, project: int, kind: str, path: Path, content_type: str) -> str:  # type: ignore[no-untyped-def]
    pid = stack.api.pid
    idle = rss_kib(pid)
    peak, health, stop = [idle], [], threading.Event()

    def sample() -> None:
        with httpx.Client(base_url=stack.url, timeout=5) as probe:
            while not stop.is_set():
                peak.append(rss_kib(pid))
                started = time.perf_counter()
                health.append((probe.get("/api/health").status_code, time.perf_counter() - started))
                time.sleep(0.05)

    thread = threading.Thread(target=sample)
    thread.start()
    started = time.perf_counter()
    with open(path, "rb") as body:
        response = client.post(
            f"/api/projects/{project}/files",
            params={"kind": kind, "name": path.name},
            content=body,
            headers={"Content-Type": content_type},
            timeout=600,
        )
    took = time.perf_counter() - started
    stop.set()
    thread.join()
    after = time.perf_counter()
    health.append((client.get("/api/health").status_code, time.perf_counter() - after))  # and after it
    ok = sum(status == 200 for status, _ in health)
    slowest_ms = max(seconds for _, seconds in health) * 1000
    return (
        f"{path.name} ({path.stat().st_size / 1e6:.1f} MB): {response.status_code} "
        f"{response.json().get('detail', '')[:100]!r} in {took:.1f} s; API RSS idle {idle / 1024:.0f} MiB, "
        f"peak +{(max(peak) - idle) / 1024:.0f} MiB; "
        f"health {ok}/{len(health)} ok, slowest {slowest_ms:.0f} ms"
    )


def main() -> None:
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        bomb(folder / "bomb.zip")
        csv(folder / "big.csv")
        numbers(folder / "numbers.zip")
        env = {"FACECLONING_MAX_UPLOAD_MB": "250", "FACECLONING_MAX_UNZIPPED_MB": "512"}
        with private_stack("sqlite", folder / "stack", env) as stack:
            stack.admin_token = stack.bootstrap_admin()
            stack.start_api()
            with stack.client(stack.new_user()) as client:
                project = client.post("/api/projects", json={"name": "hostile"}).json()["id"]
                for kind, name, content_type in (
                    ("bundle", "bomb.zip", "application/zip"),
                    ("material", "big.csv", "text/csv"),
                    ("bundle", "numbers.zip", "application/zip"),
                ):
                    print(measure(stack, client, project, kind, folder / name, content_type), flush=True)


if __name__ == "__main__":
    main()
