"""docker-compose.yml: Debian's `docker-compose config` parses it (no Docker engine needed), every
required service is there with a health check, and every command of a service built from this
project resolves to something the project really has (console script, importable app, CLI sub-command
whose arguments the real parser accepts)."""

from __future__ import annotations

import importlib
import json
import os
import shutil
import subprocess
from pathlib import Path
from urllib.parse import urlsplit

import pytest
import redis
import yaml

from tests.service.stack import BIN, REPO

ENV = {
    **os.environ,
    "FACECLONING_SECRET_KEY": "compose-check-secret-0123",
    "POSTGRES_PASSWORD": "pw",
    "REDIS_PASSWORD": "redis0pw1",
    "GATEWAY_TOKEN": "gw",
}


@pytest.fixture(scope="module")
def compose() -> dict:
    assert shutil.which("docker-compose"), "docker-compose missing: see requirements/apt-service.txt"
    result = subprocess.run(
        ["docker-compose", "config"], cwd=REPO, env=ENV, capture_output=True, text=True, timeout=60
    )
    assert result.returncode == 0, result.stderr
    return yaml.safe_load(result.stdout)


def test_required_services_with_health_checks(compose: dict) -> None:
    services = compose["services"]
    assert {"backend", "worker", "redis", "postgres", "gateway", "frontend"} <= set(services)
    for name, service in services.items():
        assert service.get("healthcheck", {}).get("test"), f"{name} has no health check"
    assert "ports" not in services["worker"], "workers must be scalable (--scale worker=N): no fixed ports"


@pytest.mark.parametrize("secret", ["FACECLONING_SECRET_KEY", "REDIS_PASSWORD"])
def test_missing_secrets_are_refused(secret: str) -> None:
    env = {k: v for k, v in ENV.items() if k != secret}
    result = subprocess.run(
        ["docker-compose", "config", "-q"], cwd=REPO, env=env, capture_output=True, text=True, timeout=60
    )
    assert result.returncode != 0 and secret in result.stderr


def test_every_redis_url_carries_the_password(compose: dict) -> None:
    # Whoever reaches Redis can queue work for the workers: every client logs in.
    urls = {
        name: service["environment"]["REDIS_URL"]
        for name, service in compose["services"].items()
        if "REDIS_URL" in service.get("environment", {})
    }
    assert {"backend", "worker"} <= set(urls)
    for name, url in urls.items():
        assert urlsplit(url).password == ENV["REDIS_PASSWORD"], (name, url)
    redis_service = compose["services"]["redis"]
    assert redis_service["environment"]["REDISCLI_AUTH"] == ENV["REDIS_PASSWORD"]
    assert "PONG" in " ".join(redis_service["healthcheck"]["test"])  # redis-cli exits 0 on NOAUTH


def test_compose_redis_requires_its_password(compose: dict, tmp_path) -> None:
    # The compose command line itself, run here: only the port and the folder made local.
    from tests.service.stack import free_port, wait_for

    shell, flag, script = compose["services"]["redis"]["command"]
    port = free_port()
    script = script.replace("$$", "$").replace(
        "--appendonly yes", f"--appendonly yes --port {port} --bind 127.0.0.1 --save '' --dir {tmp_path}"
    )
    assert ENV["REDIS_PASSWORD"] not in script  # not on the command line that `ps` shows
    process = subprocess.Popen(
        [shell, flag, script], env={**ENV}, cwd=tmp_path, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )
    try:
        anonymous = redis.Redis(port=port, socket_timeout=2)
        wait_for(lambda: _refused(anonymous), 10, "redis-server")
        assert redis.Redis(port=port, password=ENV["REDIS_PASSWORD"], socket_timeout=2).ping()
        assert ENV["REDIS_PASSWORD"] not in Path(f"/proc/{process.pid}/cmdline").read_text()
    finally:
        process.kill()
        process.wait()


def _refused(client: redis.Redis) -> bool:
    try:
        client.ping()
    except redis.AuthenticationError:
        return True
    except redis.ConnectionError:
        return False
    raise AssertionError("Redis answered without a password")


def test_every_project_command_exists(compose: dict) -> None:
    from worker.cli.main import build_parser

    for name, service in compose["services"].items():
        build = service.get("build")
        if build is None:
            continue
        dockerfile = REPO / build.get("dockerfile", "Dockerfile")
        assert dockerfile.is_file(), f"{name}: {dockerfile} missing"
        for line in dockerfile.read_text().splitlines():
            if line.startswith("COPY ") and "--from" not in line:
                for source in line.split()[1:-1]:
                    assert (REPO / source).exists(), f"{name}: {dockerfile.name} copies missing {source}"
        command = service.get("command")
        if command is None:  # the image's default (nginx serving the built frontend)
            assert json.loads((REPO / "frontend" / "package.json").read_text())["scripts"]["build"]
            continue
        program, args = command[0], command[1:]
        assert (BIN / program).is_file(), f"{name}: {program} is not installed by the project's requirements"
        if program == "uvicorn":
            module, _, attribute = args[0].partition(":")
            assert hasattr(importlib.import_module(module), attribute), f"{name}: {args[0]} not found"
        elif program == "celery":
            app_module = args[args.index("-A") + 1]
            assert hasattr(importlib.import_module(app_module), "app"), f"{name}: {app_module}.app not found"
            assert args[args.index("-A") + 2] == "worker"
        elif program == "facecloning":
            parsed = build_parser().parse_args(args)  # exits 2 on an unknown sub-command or option
            assert callable(parsed.run), name
        else:
            pytest.fail(f"{name}: unexpected command {program}")


def _listening_hosts(port: int) -> set[str]:
    """Local addresses (hex, as /proc/net/tcp{,6} write them) of sockets listening on `port`."""
    hosts = set()
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        with open(table) as handle:
            for row in handle.read().splitlines()[1:]:
                local, state = row.split()[1], row.split()[3]
                address, _, hex_port = local.partition(":")
                if state == "0A" and int(hex_port, 16) == port:  # 0A: LISTEN
                    hosts.add(address)
    return hosts


def test_gateway_listens_beyond_its_container(compose: dict, tmp_path) -> None:
    # Inside its container the gateway must bind every interface: bound to loopback there, the
    # published port 8100 led nowhere while its health check (from inside) still passed. Run here with
    # the compose command line itself, only the head's address and the port made local.
    from tests.gateway.conftest import free_port, wait_until

    args = list(compose["services"]["gateway"]["command"][1:])
    port = free_port()
    args[args.index("--head") + 1] = f"127.0.0.1:{free_port()}"  # no head: the HTTP side binds anyway
    args[args.index("--port") + 1] = str(port)
    env = {
        **ENV,
        "GATEWAY_TOKEN": "gw",
        "GATEWAY_AUDIT_LOG": str(tmp_path / "audit.log"),
        "GATEWAY_ESTOP_LATCH": str(tmp_path / "estop.json"),
    }
    process = subprocess.Popen(
        [str(BIN / "facecloning"), *args],
        cwd=REPO,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        hosts = wait_until(lambda: _listening_hosts(port), 30, "the gateway's HTTP port", interval_s=0.05)
    finally:
        process.kill()
        process.wait()
    any_interface = {"00000000", "00000000000000000000000000000000"}
    assert hosts <= any_interface, f"the gateway listens only on {hosts} (hex), not every interface"


def test_only_the_gateway_reaches_the_simulated_head(compose: dict) -> None:
    # The head's Modbus port takes any write: only the gateway, which checks and clamps, may reach it.
    services = compose["services"]
    head_networks = set(services["head"].get("networks", {"default": None}))
    assert "default" not in head_networks, "the simulated head is on the default network"
    sharing = {
        name
        for name, service in services.items()
        if name != "head" and head_networks & set(service.get("networks", {"default": None}))
    }
    assert sharing == {"gateway"}, sharing


def test_gateway_audit_log_is_on_a_volume(compose: dict) -> None:
    gateway = compose["services"]["gateway"]
    log = gateway["environment"]["GATEWAY_AUDIT_LOG"]
    # `docker-compose config` writes a mount as "source:target[:mode]" or as a mapping.
    mounts = [
        volume["target"] if isinstance(volume, dict) else volume.split(":")[1]
        for volume in gateway.get("volumes", [])
    ]
    assert any(log.startswith(target.rstrip("/") + "/") for target in mounts), (log, mounts)


def test_every_container_has_a_memory_limit_and_none_runs_as_root(compose: dict) -> None:
    # One hostile upload or step must not take the machine's memory; subverted, a process holds only
    # its own user's rights.
    services = compose["services"]
    for name, service in services.items():
        assert service.get("mem_limit"), f"{name} has no memory limit"
    dockerfile = (REPO / "docker" / "service.Dockerfile").read_text().splitlines()
    users = [line.split()[1] for line in dockerfile if line.startswith("USER ")]
    assert users and users[-1] not in ("root", "0"), "the service image runs as root"
    assert services["redis"].get("user") == "redis"  # its shell command keeps the image from dropping root
