"""The real service as separate processes, for the service tests and the benchmark: a private Redis
(its own port, append-only persistence, so it can be restarted without disturbing anyone else), the
API under uvicorn, Celery worker processes, and a fresh database (SQLite file or PostgreSQL schema).
Heartbeats and staleness are shortened so that a killed worker's step is recovered within seconds.
"""

from __future__ import annotations

import io
import os
import signal
import socket
import subprocess
import sys
import time
import uuid
import zipfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import httpx

REPO = Path(__file__).resolve().parents[2]
BIN = Path(sys.executable).parent
PG_URL = "postgresql+psycopg://postgres@127.0.0.1:5432/test"


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def wait_for(predicate, timeout_s: float, what: str, interval_s: float = 0.1):  # type: ignore[no-untyped-def]
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(interval_s)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")


def answers(port: int) -> bool:
    try:
        with socket.create_connection(("127.0.0.1", port), timeout=0.2):
            return True
    except OSError:
        return False


class RedisServer:
    """A private redis-server; with `password`, it requires it (`requirepass`, given on stdin so
    that it is not on a command line) and `url` carries it."""

    def __init__(self, directory: Path, password: str | None = None) -> None:
        self.port = free_port()
        self.directory = directory
        self.password = password
        self.process: subprocess.Popen[bytes] | None = None

    @property
    def url(self) -> str:
        auth = f":{self.password}@" if self.password else ""
        return f"redis://{auth}127.0.0.1:{self.port}/0"

    def start(self) -> None:
        self.directory.mkdir(parents=True, exist_ok=True)
        config = f'requirepass "{self.password}"\n' if self.password else ""
        self.process = subprocess.Popen(
            [
                "redis-server",
                "-",  # the configuration file is stdin
                "--port",
                str(self.port),
                "--bind",
                "127.0.0.1",
                "--save",
                "",
                "--appendonly",
                "yes",
                "--appendfsync",
                "always",
                "--dir",
                str(self.directory),
            ],
            stdin=subprocess.PIPE,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        self.process.stdin.write(config.encode())  # type: ignore[union-attr]
        self.process.stdin.close()  # type: ignore[union-attr]
        wait_for(lambda: answers(self.port), 10, "redis-server")

    def stop(self) -> None:
        if self.process is not None:
            self.process.terminate()
            self.process.wait(10)
            self.process = None

    def restart(self) -> None:
        self.stop()
        self.start()


class Stack:
    """The running service: API URL, environment, and worker processes that tests start and kill."""

    def __init__(self, database: str, database_url: str, data_dir: Path, redis: RedisServer) -> None:
        self.database = database
        self.data_dir = data_dir
        self.redis = redis
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.env = {
            **os.environ,
            "DATABASE_URL": database_url,
            "REDIS_URL": redis.url,
            "FACECLONING_DATA_DIR": str(data_dir),
            "FACECLONING_MAX_UPLOAD_MB": "4",
            "FACECLONING_MAX_UNZIPPED_MB": "16",
            "FACECLONING_HEARTBEAT_S": "0.5",
            "FACECLONING_STALE_AFTER_S": "3",
            "FACECLONING_RECOVERY_INTERVAL_S": "1",
            "FACECLONING_PROGRESS_MIN_INTERVAL_S": "0.1",
            "PYTHONUNBUFFERED": "1",
            # the repository on the path, so a worker can unpickle test-module functions a test
            # spreads to it (tests.service.spread_items); the project itself is installed
            "PYTHONPATH": os.pathsep.join(p for p in (str(REPO), os.environ.get("PYTHONPATH", "")) if p),
        }
        self.api: subprocess.Popen[bytes] | None = None
        self.workers: list[subprocess.Popen[bytes]] = []
        self.admin_token = ""

    def run_cli(self, *args: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run(
            [str(BIN / "facecloning"), *args],
            env=self.env,
            cwd=REPO,
            capture_output=True,
            text=True,
            timeout=120,
        )

    def bootstrap_admin(self) -> str:
        """Migrate the database and create an admin, in-process (test_api checks the CLI way)."""
        from backend import crud
        from backend.core.config import Settings
        from backend.db import migrate, session_factory

        settings = Settings(database_url=self.env["DATABASE_URL"], data_dir=self.data_dir)
        migrate(settings)
        with session_factory(settings)() as session:
            return crud.create_user(session, settings, f"admin-{uuid.uuid4().hex[:6]}", is_admin=True)[1]

    def start_api(self, processes: int = 1) -> None:
        log = open(self.data_dir / "api.log", "ab")
        self.api = subprocess.Popen(
            [
                str(BIN / "uvicorn"),
                "--workers",
                str(processes),
                "backend.main:app",
                "--host",
                "127.0.0.1",
                "--port",
                str(self.port),
                "--log-level",
                "warning",
            ],
            env=self.env,
            cwd=REPO,
            stdout=log,
            stderr=log,
            start_new_session=True,
        )
        wait_for(lambda: answers(self.port), 60, "the API to listen")

    def start_worker(self, concurrency: int = 1, niceness: int = 0) -> subprocess.Popen[bytes]:
        tag = f"w{len(self.workers)}-{uuid.uuid4().hex[:6]}"
        name = f"{tag}@%h"
        log_path = self.data_dir / f"worker-{tag}.log"
        log = open(log_path, "ab")
        worker = subprocess.Popen(
            (["nice", "-n", str(niceness)] if niceness else [])
            + [
                str(BIN / "celery"),
                "-A",
                "worker.celery_app",
                "worker",
                "--pool",
                "prefork",
                "--concurrency",
                str(concurrency),
                "-n",
                name,
                "-Q",
                "facecloning",
                "--without-gossip",
                "--without-mingle",
                "--loglevel",
                "info",
            ],
            env=self.env,
            cwd=REPO,
            stdout=log,
            stderr=log,
            start_new_session=True,
        )
        worker.log_path = log_path  # type: ignore[attr-defined]
        self.workers.append(worker)
        return worker

    def wait_worker_ready(self, worker: subprocess.Popen[bytes], timeout_s: float = 60) -> None:
        """Until Celery logs that this worker consumes from the queue."""
        path: Path = worker.log_path  # type: ignore[attr-defined]
        wait_for(lambda: " ready." in path.read_text(errors="replace"), timeout_s, "the worker to be ready")

    def kill_worker(self, worker: subprocess.Popen[bytes]) -> None:
        """SIGKILL the worker and its pool children at once, as when its machine dies."""
        os.killpg(worker.pid, signal.SIGKILL)
        worker.wait(10)
        self.workers.remove(worker)

    def stop_workers(self) -> None:
        for worker in list(self.workers):
            self.kill_worker(worker)

    def client(self, token: str | None = None) -> httpx.Client:
        headers = {"Authorization": f"Bearer {token}"} if token else {}
        return httpx.Client(base_url=self.url, headers=headers, timeout=30)

    def new_user(self, name: str | None = None) -> str:
        name = name or f"user-{uuid.uuid4().hex[:8]}"
        with self.client(self.admin_token) as admin:
            response = admin.post("/api/users", json={"name": name})
        assert response.status_code == 201, response.text
        return response.json()["token"]

    def stop(self) -> None:
        self.stop_workers()
        if self.api is not None:
            os.killpg(self.api.pid, signal.SIGTERM)
            self.api.wait(10)


def postgres_schema() -> tuple[str, str]:
    import psycopg

    schema = f"fc_{uuid.uuid4().hex[:12]}"
    with psycopg.connect("postgresql://postgres@127.0.0.1:5432/test", autocommit=True) as connection:
        connection.execute(f'CREATE SCHEMA "{schema}"')
    return schema, f"{PG_URL}?options=-csearch_path%3D{schema}"


def drop_schema(schema: str) -> None:
    import psycopg

    with psycopg.connect("postgresql://postgres@127.0.0.1:5432/test", autocommit=True) as connection:
        connection.execute(f'DROP SCHEMA IF EXISTS "{schema}" CASCADE')


@contextmanager
def private_stack(
    database: str, directory: Path, env: dict[str, str] | None = None, redis_password: str | None = None
) -> Iterator[Stack]:
    """A stack of its own for a benchmark: a private Redis (requiring `redis_password` when given) and
    a fresh SQLite file or PostgreSQL schema (API and workers are the caller's to start), all torn
    down at exit."""
    redis = RedisServer(directory / "redis", redis_password)
    redis.start()
    schema = None
    if database == "sqlite":
        url = f"sqlite:///{directory / 'bench.db'}"
    else:
        schema, url = postgres_schema()
    stack = Stack(database, url, directory, redis)
    stack.env.update(env or {})
    try:
        yield stack
    finally:
        stack.stop()
        redis.stop()
        if schema:
            drop_schema(schema)


def zipped(folder: Path) -> bytes:
    """A folder as a zip (a bundle, as a user would upload it)."""
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", zipfile.ZIP_DEFLATED) as archive:
        for path in sorted(folder.rglob("*")):
            if path.is_file():
                archive.write(path, path.relative_to(folder).as_posix())
    return buffer.getvalue()
