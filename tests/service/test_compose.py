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

import pytest
import yaml

from tests.service.stack import BIN, REPO

ENV = {
    **os.environ,
    "FACECLONING_SECRET_KEY": "compose-check-secret-0123",
    "POSTGRES_PASSWORD": "pw",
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


def test_missing_secrets_are_refused() -> None:
    env = {k: v for k, v in ENV.items() if k != "FACECLONING_SECRET_KEY"}
    result = subprocess.run(
        ["docker-compose", "config", "-q"], cwd=REPO, env=env, capture_output=True, text=True, timeout=60
    )
    assert result.returncode != 0 and "FACECLONING_SECRET_KEY" in result.stderr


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
