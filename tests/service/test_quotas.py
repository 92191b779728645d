"""Per-user quotas through the running service: stored bytes (uploads and job artifacts) and
unfinished (queued, running, cancelling) jobs. One user at a quota is refused with one sentence;
other users are not affected; deleting files or waiting for a job makes room again. On a private
stack (its own small quotas), on SQLite and PostgreSQL."""

from __future__ import annotations

from pathlib import Path

import httpx
import pytest

from tests.service.problems import bar_poses_zip
from tests.service.test_faults import started_stack
from tests.service.test_jobs import wait_state

pytestmark = pytest.mark.integration

PROBLEM = bar_poses_zip(1, (8, 2, 2), 4)
QUOTA_BYTES = 2 * len(PROBLEM) + 400  # two problems fit, a third does not
FINAL = ("succeeded", "failed", "cancelled")


def upload(client: httpx.Client, project: int, content: object, headers: dict[str, str] | None = None):  # type: ignore[no-untyped-def]
    return client.post(
        f"/api/projects/{project}/files",
        params={"kind": "problem", "name": "p.zip"},
        content=content,
        headers={"Content-Type": "application/zip", **(headers or {})},
    )


def new_job(client: httpx.Client, project: int, problem: int) -> httpx.Response:
    body = {"kind": "simulate", "params": {"problem": problem}}
    return client.post(f"/api/projects/{project}/jobs", json=body)


def refused(response: httpx.Response, status: int, code: str) -> str:
    assert response.status_code == status, response.text
    body = response.json()
    assert body["code"] == code, body
    assert "\n" not in body["detail"] and "Traceback" not in body["detail"]
    return body["detail"]


def blobs(data_dir: Path) -> set[Path]:
    return {path for path in (data_dir / "blobs").rglob("*") if path.is_file()}


@pytest.mark.parametrize("database", ["sqlite", "postgresql"])
def test_quotas_on_stored_bytes_and_unfinished_jobs(database: str, tmp_path: Path) -> None:
    env = {
        "FACECLONING_MAX_USER_STORED_MB": str(QUOTA_BYTES / 2**20),
        "FACECLONING_MAX_USER_UNFINISHED_JOBS": "1",
    }
    with started_stack(database, tmp_path, env) as stack:
        with stack.client(stack.new_user()) as user, stack.client(stack.new_user()) as other:
            project = user.post("/api/projects", json={"name": "q"}).json()["id"]
            kept, second = (upload(user, project, PROBLEM).json()["id"] for _ in range(2))
            stored = blobs(stack.data_dir)

            # Stored bytes: a third file is refused from its declared length, or (streamed without
            # one) where the room ends; nothing is kept either way.
            detail = refused(upload(user, project, PROBLEM), 413, "quota_exceeded")
            assert "storage quota" in detail and "delete files or projects" in detail
            chunks = iter([PROBLEM[:1000], PROBLEM[1000:]])
            refused(upload(user, project, chunks), 413, "quota_exceeded")
            assert blobs(stack.data_dir) == stored
            assert int(user.get(f"/api/projects/{project}/files").headers["X-Total-Count"]) == 2
            other_project = other.post("/api/projects", json={"name": "o"}).json()["id"]
            assert upload(other, other_project, PROBLEM).status_code == 201  # their own quota
            assert user.delete(f"/api/files/{second}").status_code == 204  # room again

            # Unfinished jobs: no worker yet, so the first stays queued and the second waits for it.
            first = new_job(user, project, kept)
            assert first.status_code == 201, first.text
            detail = refused(new_job(user, project, kept), 429, "too_many_jobs")
            assert "1 queued or running" in detail
            other_problem = other.get(f"/api/projects/{other_project}/files").json()[0]["id"]
            other_job = new_job(other, other_project, other_problem)
            assert other_job.status_code == 201, other_job.text
            assert user.post(f"/api/jobs/{first.json()['id']}/cancel").status_code == 202
            assert wait_state(user, first.json()["id"], FINAL)["state"] == "cancelled"
            assert other.post(f"/api/jobs/{other_job.json()['id']}/cancel").status_code == 202

            # Artifacts count too: a job's results take the user past the quota, and then neither
            # an upload nor a new job fits until something is deleted.
            stack.wait_worker_ready(stack.start_worker())
            job = new_job(user, project, kept)
            assert job.status_code == 201, job.text
            assert wait_state(user, job.json()["id"], FINAL, timeout_s=120)["state"] == "succeeded"
            artifacts = user.get(f"/api/jobs/{job.json()['id']}/artifacts").json()
            assert len(PROBLEM) + sum(a["size_bytes"] for a in artifacts) >= QUOTA_BYTES
            refused(new_job(user, project, kept), 413, "quota_exceeded")
            refused(upload(user, project, PROBLEM[:100]), 413, "quota_exceeded")
