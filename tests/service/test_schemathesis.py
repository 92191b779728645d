"""Property-based checks of the whole OpenAPI surface with schemathesis: whatever it sends (fuzzing and
stateful phases, a few examples per operation, fixed seed), the server never answers 5xx."""

from __future__ import annotations

import subprocess

import pytest

from tests.service.stack import BIN, Stack


@pytest.mark.parametrize("stack", ["sqlite"], indirect=True)
def test_schemathesis_finds_no_server_error(stack: Stack) -> None:
    token = stack.new_user()
    result = subprocess.run(
        [
            str(BIN / "schemathesis"),
            "run",
            f"{stack.url}/api/openapi.json",
            "-H",
            f"Authorization: Bearer {token}",
            "--checks",
            "not_a_server_error",
            "--max-examples",
            "3",
            "--seed",
            "7",
            "--request-timeout",
            "20",
            "--no-color",
            # The coverage phase (~700 boundary cases) would double the suite's time; fuzzing and the
            # stateful phase (which chains real ids: projects, files, jobs) are what reach the handlers.
            "--phases",
            "examples,fuzzing,stateful",
            "--generation-database",
            "none",
        ],
        cwd=stack.data_dir,  # schemathesis writes a .schemathesis/ cache into its working directory
        capture_output=True,
        text=True,
        timeout=200,
    )
    tail = result.stdout[-4000:]
    assert result.returncode == 0, tail
    assert "Server error" not in result.stdout
