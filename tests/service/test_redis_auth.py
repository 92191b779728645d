"""Redis with a password: `make serve`'s own redis-server requires one (scripts/local_redis.sh, run
here as serve.sh runs it), and the whole service (API, Celery worker) runs on a Redis that requires
one, its password in REDIS_URL. The machine's Redis, which may have none, is left as it is."""

from __future__ import annotations

import os
import stat
import subprocess
from pathlib import Path
from urllib.parse import urlsplit

import pytest
import redis

from tests.service.stack import REPO, free_port, private_stack, wait_for
from tests.service.test_faults import submit
from tests.service.test_jobs import wait_state

pytestmark = pytest.mark.integration


def start_serve_redis(data: Path, url: str) -> tuple[str, int]:
    """serve.sh's Redis step for `url`: the REDIS_URL it then exports, and the server's pid."""
    script = (
        'source scripts/local_redis.sh; start_local_redis "$DATA" "$DATA"; '
        'echo "$REDIS_URL"; echo "$REDIS_PID"'
    )
    env = {**os.environ, "REDIS_URL": url, "DATA": str(data)}
    result = subprocess.run(
        ["bash", "-c", script], cwd=REPO, env=env, capture_output=True, text=True, timeout=30
    )
    assert result.returncode == 0, result.stderr
    exported, pid = result.stdout.split()
    return exported, int(pid)


def refused(port: int) -> bool:
    try:
        redis.Redis(port=port, socket_timeout=2).ping()
    except redis.AuthenticationError:
        return True
    return False


def gone(pid: int) -> bool:
    """Exited (a zombie, too: the server was orphaned when serve's shell exited)."""
    stat_file = Path(f"/proc/{pid}/stat")
    return not stat_file.exists() or stat_file.read_text().split()[2] == "Z"


def stop(pid: int) -> None:
    os.kill(pid, 15)
    wait_for(lambda: gone(pid), 10, "redis-server to stop")


def test_serve_starts_its_redis_with_a_password(tmp_path: Path) -> None:
    port = free_port()
    url, pid = start_serve_redis(tmp_path, f"redis://127.0.0.1:{port}/0")
    try:
        assert pid > 0
        password = urlsplit(url).password
        assert password and len(password) >= 32, url
        assert url == f"redis://:{password}@127.0.0.1:{port}/0"
        assert refused(port)
        assert redis.Redis.from_url(url).ping()
        for kept in ("redis/password", "redis/redis.conf"):  # only its owner reads the password
            assert stat.S_IMODE((tmp_path / kept).stat().st_mode) == 0o600, kept
        assert password not in Path(f"/proc/{pid}/cmdline").read_text()
    finally:
        stop(pid)
    again, pid = start_serve_redis(tmp_path, f"redis://127.0.0.1:{port}/0")  # the next `make serve`
    stop(pid)
    assert again == url


def test_serve_uses_the_password_of_its_url(tmp_path: Path) -> None:
    port = free_port()
    url = f"redis://:given0password@127.0.0.1:{port}/3"
    exported, pid = start_serve_redis(tmp_path, url)
    try:
        assert exported == url
        assert refused(port)
        assert redis.Redis.from_url(url).ping()
    finally:
        stop(pid)


def test_serve_leaves_a_redis_that_answers_as_it_is(tmp_path: Path) -> None:
    # CI's and the tests' Redis on 127.0.0.1:6379, which may have no password.
    url = "redis://127.0.0.1:6379/0"
    assert start_serve_redis(tmp_path, url) == (url, 0)


def test_serve_refuses_a_password_that_does_not_fit_a_url(tmp_path: Path) -> None:
    script = 'source scripts/local_redis.sh; start_local_redis "$DATA" "$DATA"'
    env = {**os.environ, "REDIS_URL": f"redis://:a%2Fb@127.0.0.1:{free_port()}/0", "DATA": str(tmp_path)}
    result = subprocess.run(
        ["bash", "-c", script], cwd=REPO, env=env, capture_output=True, text=True, timeout=30
    )
    assert result.returncode == 1
    assert result.stderr.strip().splitlines() == [
        "serve: REDIS_URL's password must be letters, digits and ._~- (it sits in a URL)"
    ]


def test_the_service_runs_on_a_redis_that_requires_a_password(tmp_path: Path) -> None:
    with private_stack("sqlite", tmp_path, redis_password="stack0password") as stack:
        assert refused(stack.redis.port)
        assert urlsplit(stack.env["REDIS_URL"]).password == "stack0password"
        stack.admin_token = stack.bootstrap_admin()
        stack.start_api()
        stack.wait_worker_ready(stack.start_worker())
        with stack.client(stack.new_user()) as user:
            job = submit(user, (8, 2, 2), 4)
            assert wait_state(user, job, ("succeeded", "failed"), timeout_s=120)["state"] == "succeeded"
            log = user.get(f"/api/jobs/{job}/log", params={"limit": 200}).json()
            assert not any("queue unavailable" in str(event["data"]) for event in log)  # sent at once
