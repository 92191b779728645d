"""Fixtures for the gateway tests: a real simulated head, a real gateway process, Debian's mbpoll.

The head runs either as the `facecloning simulated-head` process (when a test kills and restarts it)
or in a thread of the test process (when a test reads the head's own record of what arrived on the
wire). The gateway always runs as the `facecloning gateway` process on free loopback ports, reached
over HTTP, so killing it is killing a real gateway.
"""

from __future__ import annotations

import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest

from hardware_gateway.register_map import DEFAULT_REGISTER_MAP_PATH, load_register_map
from hardware_gateway.simulated_head import SimulatedHead, SimulatedHeadThread

TOKEN = "test-gateway-token"
REPO = Path(__file__).resolve().parents[2]
CLI = [sys.executable, "-m", "worker.cli.main"]


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def wait_until(predicate: Callable[[], Any], timeout_s: float, what: str, interval_s: float = 0.01) -> Any:
    """Poll `predicate` until it returns something truthy; fail naming `what` after `timeout_s`."""
    deadline = time.monotonic() + timeout_s
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
        time.sleep(interval_s)


def _port_open(port: int) -> bool:
    with socket.socket() as sock:
        sock.settimeout(0.2)
        return sock.connect_ex(("127.0.0.1", port)) == 0


class HeadProcess:
    """`facecloning simulated-head` in its own process."""

    def __init__(self, port: int, log_path: Path) -> None:
        self.port = port
        # A file, not a pipe: nobody reads a pipe while the test runs, and a full one blocks the writer.
        self.log = log_path.open("ab")
        self.process: subprocess.Popen[bytes] | None = None

    def start(self) -> HeadProcess:
        self.process = subprocess.Popen(
            [*CLI, "simulated-head", "--port", str(self.port)],
            cwd=REPO,
            stdout=subprocess.DEVNULL,
            stderr=self.log,
        )
        wait_until(lambda: _port_open(self.port) or self.process.poll() is not None, 20, "the simulated head")
        assert self.process.poll() is None, Path(self.log.name).read_text()
        return self

    def kill(self) -> None:
        if self.process is not None and self.process.poll() is None:
            self.process.send_signal(signal.SIGKILL)
            self.process.wait(5)


class GatewayProcess:
    """`facecloning gateway` in its own process, with an HTTP client that carries the token."""

    def __init__(self, head_port: int, audit_log: Path, extra_env: dict[str, str] | None = None) -> None:
        self.head_port, self.port = head_port, free_port()
        # A file, not a pipe: nobody reads a pipe while the test runs, and a full one blocks the writer.
        self.log = audit_log.with_suffix(".stderr.log").open("ab")
        self.env = {
            **os.environ,
            "GATEWAY_TOKEN": TOKEN,
            "GATEWAY_AUDIT_LOG": str(audit_log),
            # Its own e-stop latch file: a latch one test leaves must not start another's gateway latched.
            "GATEWAY_ESTOP_LATCH": str(audit_log.with_suffix(".estop.json")),
            "GATEWAY_RECONNECT_MAX_S": "0.4",
            # The test machine is shared and loaded; a head that answers late is not what these tests
            # are about (a killed head refuses the connection at once, whatever this timeout).
            "GATEWAY_REQUEST_TIMEOUT_S": "1.0",
            **(extra_env or {}),
        }
        self.process: subprocess.Popen[bytes] | None = None
        self.http = httpx.Client(
            base_url=f"http://127.0.0.1:{self.port}", headers={"Authorization": f"Bearer {TOKEN}"}, timeout=5
        )

    def start(self) -> GatewayProcess:
        self.process = subprocess.Popen(
            [*CLI, "gateway", "--head", f"127.0.0.1:{self.head_port}", "--port", str(self.port)],
            cwd=REPO,
            env=self.env,
            stdout=subprocess.DEVNULL,
            stderr=self.log,
        )

        def up() -> bool:
            if self.process.poll() is not None:
                raise AssertionError(f"gateway exited: {Path(self.log.name).read_text()}")
            try:
                return self.http.get("/api/health").status_code == 200
            except httpx.TransportError:
                return False

        wait_until(up, 30, "the gateway's HTTP port", interval_s=0.05)
        return self

    def status(self) -> dict[str, Any]:
        response = self.http.get("/api/status")
        assert response.status_code == 200, response.text
        return response.json()

    def wait_connected(self, timeout_s: float = 5.0) -> dict[str, Any]:
        return wait_until(
            lambda: (s := self.status())["connected"] and s["actual"] is not None and s,
            timeout_s,
            "connection",
        )

    def kill(self) -> None:
        if self.process is not None and self.process.poll() is None:
            self.process.send_signal(signal.SIGKILL)
            self.process.wait(5)
        self.http.close()


@pytest.fixture(scope="module")
def register_map():
    return load_register_map()


@pytest.fixture()
def head_thread() -> Iterator[SimulatedHeadThread]:
    head = SimulatedHeadThread(SimulatedHead(load_register_map()), port=free_port()).start()
    yield head
    head.stop()


@pytest.fixture(scope="module")
def rig(tmp_path_factory) -> Iterator[tuple[SimulatedHeadThread, GatewayProcess]]:
    """One head (in a thread) and one gateway process shared by a module's tests.

    Their map is the demo map with a 1 s watchdog instead of 0.5 s: on the shared CI machine a
    process can be starved for half a second, and a trip in the middle of an unrelated test would
    make it fail. The watchdog test itself runs with the default map.
    """
    folder = tmp_path_factory.mktemp("gateway")
    relaxed = folder / "map.toml"
    default = DEFAULT_REGISTER_MAP_PATH.read_text()
    relaxed.write_text(default.replace("watchdog_timeout_s = 0.5 ", "watchdog_timeout_s = 1.0 "))
    register_map = load_register_map(relaxed)
    assert register_map.watchdog_timeout_s == 1.0
    head = SimulatedHeadThread(SimulatedHead(register_map), port=free_port()).start()
    gateway = GatewayProcess(
        head.port, folder / "audit.jsonl", extra_env={"GATEWAY_REGISTER_MAP": str(relaxed)}
    ).start()
    gateway.wait_connected()
    yield head, gateway
    gateway.kill()
    head.stop()


@pytest.fixture()
def gateway(rig) -> GatewayProcess:
    """The shared gateway, reset and at rest, with no sequence playing."""
    head, gateway = rig
    gateway.http.post("/api/stop")
    # A reset also re-syncs the gateway with the head, whose registers a test may have written itself.
    response = gateway.http.post("/api/reset")
    assert response.status_code == 200, response.text
    response = gateway.http.put("/api/pose", json={"values": load_register_map().rest_pose})
    assert response.status_code == 200, response.text
    wait_until(
        lambda: all(abs(v) < 1e-3 for v in head.head.snapshot().actual.values()), 5, "the head at rest"
    )
    return gateway


MBPOLL = shutil.which("mbpoll")
_MBPOLL_LINE = re.compile(r"^\[(\d+)\]:\s+(\S+)\s*$", re.MULTILINE)


def mbpoll(
    port: int, table: str, reference: int, count: int = 1, write: list[str] | None = None
) -> dict[int, str]:
    """Run Debian's mbpoll once against 127.0.0.1:port (0-based addresses, big-endian words).

    table: mbpoll's -t (0 coil, 1 discrete input, 3 input register, 4 holding register, ":float").
    Returns {address: printed value} for a read; {} for a write.
    """
    if MBPOLL is None:
        raise AssertionError("mbpoll is not installed (apt-get install mbpoll; requirements/apt-gateway.txt)")
    command = [MBPOLL, "-0", "-B", "-1", "-a", "1", "-p", str(port), "-t", table, "-r", str(reference)]
    if write is None:
        command += ["-c", str(count), "127.0.0.1"]
    else:
        command += ["127.0.0.1", "--", *write]
    result = subprocess.run(command, capture_output=True, text=True, timeout=10)
    assert result.returncode == 0, result.stdout + result.stderr
    return {int(address): value for address, value in _MBPOLL_LINE.findall(result.stdout)}
