"""Property-based checks of the whole OpenAPI surface with schemathesis: whatever it sends (fuzzing and
stateful phases, a few examples per operation, fixed seed), the server never answers 5xx, and every
answer is one its schema documents (status, content type, headers, body); invalid requests are refused."""

from __future__ import annotations

import subprocess

from tests.service.stack import BIN, Stack


def test_schemathesis_finds_no_server_error(stack: Stack) -> None:
    token = stack.new_user()
    result = subprocess.run(
        [
            str(BIN / "schemathesis"),
            "run",
            f"{stack.url}/api/openapi.json",
            "-H",
            f"Authorization: Bearer {token}",
            # Every check but one: positive_data_acceptance expects every schema-valid request to be
            # accepted, and an upload's content (a PNG named as a scan) or a job's kind-dependent
            # params are judged beyond what a schema can say; those 4xx are the point.
            "--checks",
            "all",
            "--exclude-checks",
            "positive_data_acceptance",
            "--max-examples",
            "10",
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
