"""Jobs through the whole service: submitted over HTTP, run by real Celery worker processes on a real
Redis, progress streamed over SSE, artifacts downloaded; cancel; a worker SIGKILLed mid-job and a Redis
restart mid-job, after which the job resumes from its per-pose checkpoints and completes with every
artifact present exactly once. Each runs on SQLite and on PostgreSQL."""

from __future__ import annotations

import io
import json
import time
from collections import Counter

import httpx
import meshio
import numpy as np
import pytest

from backend.jobs.kinds import EngineUnavailable, JobKind, MeshParams, _single
from tests.service.problems import bar_poses_zip
from tests.service.stack import Stack, wait_for

pytestmark = pytest.mark.integration

# Poses that run for seconds even on an idle machine, so that a poll sees a pose mid-run (progress is
# written at most every 0.2 s) before the job ends: ramped over many load steps.
LONG_POSE = {"divisions": (16, 4, 4), "load_steps": 120}


def submit(client: httpx.Client, poses: int, divisions=(8, 2, 2), load_steps=4) -> dict:  # type: ignore[no-untyped-def]
    project = client.post("/api/projects", json={"name": "bar"}).json()
    upload = client.post(
        f"/api/projects/{project['id']}/files",
        params={"kind": "problem", "name": "bar.zip"},
        content=bar_poses_zip(poses, divisions, load_steps),
        headers={"Content-Type": "application/zip"},
    )
    assert upload.status_code == 201, upload.text
    assert upload.json()["meta"]["problems"] == [f"pose_{i}.json" for i in range(poses)]
    job = client.post(
        f"/api/projects/{project['id']}/jobs",
        json={"kind": "simulate", "params": {"problem": upload.json()["id"]}},
    )
    assert job.status_code == 201, job.text
    return job.json()


def job_state(client: httpx.Client, job_id: int) -> dict:
    return client.get(f"/api/jobs/{job_id}").json()


def wait_state(client: httpx.Client, job_id: int, states: tuple[str, ...], timeout_s: float = 90) -> dict:
    return wait_for(
        lambda: (j := job_state(client, job_id))["state"] in states and j,
        timeout_s,
        f"job {job_id} to reach {states}",
        interval_s=0.2,
    )


def attempts_by_step(client: httpx.Client, job_id: int) -> Counter[str]:
    log = client.get(f"/api/jobs/{job_id}/log", params={"limit": 200}).json()
    starts = [
        e
        for e in log
        if e["kind"] == "log"
        and e["data"]["message"].startswith("step ")
        and " attempt " in e["data"]["message"]
    ]
    return Counter(e["step"] for e in starts)


def check_artifacts(client: httpx.Client, job_id: int, poses: int) -> None:
    """Each pose has its result exactly once, and its displacement meets the pose's prescription."""
    artifacts = client.get(f"/api/jobs/{job_id}/artifacts", params={"limit": 200}).json()
    names = [a["name"] for a in artifacts]
    assert len(names) == len(set(names))
    assert sorted(names) == sorted(
        f"pose_{i}/{f}" for i in range(poses) for f in ("result.vtu", "summary.json")
    )
    by_name = {a["name"]: a for a in artifacts}
    for i in range(poses):
        summary = client.get(f"/api/artifacts/{by_name[f'pose_{i}/summary.json']['id']}").json()
        assert summary["converged"] is True
        vtu = client.get(f"/api/artifacts/{by_name[f'pose_{i}/result.vtu']['id']}").content
        with open_vtu(vtu) as mesh:
            free_end = np.isclose(mesh.points[:, 0], 40.0)
            displacement = mesh.point_data["displacement_mm"][free_end]
        np.testing.assert_allclose(
            displacement, np.tile([6.0 * (i + 1) / poses, float(i), 0.0], (free_end.sum(), 1)), atol=1e-9
        )


class open_vtu:
    def __init__(self, data: bytes) -> None:
        import tempfile

        self.file = tempfile.NamedTemporaryFile(suffix=".vtu")
        self.file.write(data)
        self.file.flush()

    def __enter__(self) -> meshio.Mesh:
        return meshio.read(self.file.name)

    def __exit__(self, *_exc: object) -> None:
        self.file.close()


def test_job_streams_progress_and_yields_artifacts(stack: Stack, user: httpx.Client) -> None:
    job = submit(user, poses=2)
    assert job["state"] == "queued" and job["steps_total"] == 2
    events: list[tuple[str, dict]] = []
    token = user.headers["authorization"].split()[1]
    with httpx.stream(
        "GET", f"{stack.url}/api/jobs/{job['id']}/events", params={"access_token": token}, timeout=90
    ) as stream:
        assert stream.headers["content-type"].startswith("text/event-stream")
        name = None
        for line in stream.iter_lines():
            if line.startswith("event: "):
                name = line.removeprefix("event: ")
            elif line.startswith("data: "):
                events.append((name, json.loads(line.removeprefix("data: "))))
                if name == "end":
                    break
    assert events[-1] == ("end", {"state": "succeeded"})
    progress = [data["data"] for kind, data in events if kind == "progress"]
    assert progress and {p["stage"] for p in progress} >= {"simulate"}
    assert {e["step"] for k, e in events if k == "progress"} == {"pose_0", "pose_1"}
    assert any(p["residual_norm_n"] is not None for p in progress)
    done = job_state(user, job["id"])
    assert (
        done["steps_done"] == 2
        and done["finished_at"]
        and set(done["summary"]["poses"]) == {"pose_0", "pose_1"}
    )
    check_artifacts(user, job["id"], 2)
    # Replaying from the last id gives nothing more than the end marker.
    last_id = max(data["id"] for kind, data in events if kind != "end")
    replay = user.get(f"/api/jobs/{job['id']}/events", headers={"Last-Event-ID": str(last_id)})
    assert replay.text.strip() == 'event: end\ndata: {"state": "succeeded"}'
    with stack.client(stack.new_user()) as other:
        assert other.get(f"/api/jobs/{job['id']}").status_code == 404
        artifact = user.get(f"/api/jobs/{job['id']}/artifacts").json()[0]
        assert other.get(f"/api/artifacts/{artifact['id']}").status_code == 404
        assert other.get(f"/api/jobs/{job['id']}/events").status_code == 404


def test_cancel_stops_a_running_job(stack: Stack, user: httpx.Client) -> None:
    job = submit(user, poses=6, **LONG_POSE)
    wait_for(lambda: job_state(user, job["id"])["progress"]["iteration"] > 0, 60, "the job to make progress")
    asked = time.monotonic()
    response = user.post(f"/api/jobs/{job['id']}/cancel")
    assert response.status_code == 202 and response.json()["cancel_requested"] is True
    final = wait_state(user, job["id"], ("cancelled", "succeeded", "failed"), timeout_s=20)
    assert final["state"] == "cancelled"
    assert time.monotonic() - asked < 10
    assert final["steps_done"] < 6
    assert user.post(f"/api/jobs/{job['id']}/cancel").status_code == 409


def test_worker_killed_mid_job_resumes_from_checkpoint(stack: Stack, user: httpx.Client) -> None:
    poses = 3
    job = submit(user, poses=poses, **LONG_POSE)
    wait_for(
        lambda: (
            (j := job_state(user, job["id"]))["steps_done"] >= 1
            and j["state"] == "running"
            # One worker runs the poses in queue order: pose_<done> reporting means it is mid-run.
            and j["progress"]["step"] == f"pose_{j['steps_done']}"
            and j["progress"]["iteration"] > 0
        ),
        90,
        "one pose done and the next one running",
    )
    [worker] = stack.workers
    stack.kill_worker(worker)
    killed_at = job_state(user, job["id"])
    assert killed_at["state"] == "running" and killed_at["steps_done"] < poses
    stack.start_worker()
    final = wait_state(user, job["id"], ("succeeded", "failed", "cancelled"), timeout_s=120)
    assert final["state"] == "succeeded", final["error"]
    assert final["steps_done"] == poses
    attempts = attempts_by_step(user, job["id"])
    # Poses finished before the kill were not recomputed; the one killed mid-run ran again.
    assert all(attempts[f"pose_{i}"] == 1 for i in range(killed_at["steps_done"]))
    assert max(attempts.values()) == 2 and sum(v == 2 for v in attempts.values()) == 1
    check_artifacts(user, job["id"], poses)


def test_redis_restart_mid_job(stack: Stack, user: httpx.Client) -> None:
    poses = 3
    job = submit(user, poses=poses, **LONG_POSE)
    wait_for(lambda: job_state(user, job["id"])["progress"]["iteration"] > 0, 60, "the job to make progress")
    stack.redis.restart()
    final = wait_state(user, job["id"], ("succeeded", "failed", "cancelled"), timeout_s=120)
    assert final["state"] == "succeeded", final["error"]
    check_artifacts(user, job["id"], poses)
    assert all(count <= 2 for count in attempts_by_step(user, job["id"]).values())


def test_job_parameters_are_validated(stack: Stack, user: httpx.Client) -> None:
    project = user.post("/api/projects", json={"name": "params"}).json()
    url = f"/api/projects/{project['id']}/jobs"
    upload = user.post(
        f"/api/projects/{project['id']}/files",
        params={"kind": "problem", "name": "p.zip"},
        content=bar_poses_zip(1),
        headers={"Content-Type": "application/zip"},
    ).json()
    other = user.post("/api/projects", json={"name": "other"}).json()
    cases = [
        {"kind": "no-such-kind", "params": {}},
        {"kind": "simulate", "params": {"problem": upload["id"], "bogus": 1}},
        {"kind": "simulate", "params": {}},
        {"kind": "simulate", "params": {"problem": 10**9}},
        {"kind": "simulate", "params": {"problem": upload["id"], "poses": ["missing.json"]}},
    ]
    for body in cases:
        response = user.post(url, json=body)
        assert response.status_code == 422, (body, response.text)
        assert response.json()["code"] == "validation_error"
    foreign = user.post(
        f"/api/projects/{other['id']}/jobs", json={"kind": "simulate", "params": {"problem": upload["id"]}}
    )
    assert foreign.status_code == 422 and "not a file of project" in foreign.json()["detail"]
    assert user.get(url).json() == []


def test_unavailable_engine_kind_answers_409(stack: Stack, user: httpx.Client) -> None:
    kinds = {k["kind"]: k for k in user.get("/api/kinds").json()}
    assert kinds["simulate"]["available"] is True
    project = user.post("/api/projects", json={"name": "kinds"}).json()
    for kind in (k for k, v in kinds.items() if not v["available"]):
        response = user.post(f"/api/projects/{project['id']}/jobs", json={"kind": kind, "params": {}})
        assert response.status_code == 409 and response.json()["code"] == "engine_unavailable", kind
        assert kinds[kind]["engine"] in response.json()["detail"]


def test_a_kind_whose_engine_module_is_missing_is_unavailable() -> None:
    kind = JobKind("ghost", "no_such_package", "no_function", MeshParams, {"bundle": "bundle"}, _single)
    with pytest.raises(EngineUnavailable, match="worker.engine.no_such_package.no_function"):
        kind.load()


def test_every_job_kind_has_one_runner() -> None:
    from backend.jobs.kinds import KINDS
    from worker.tasks.kinds import RUNNERS

    assert set(RUNNERS) == set(KINDS)


def test_error_map_job_recovers_known_displacement(stack: Stack, user: httpx.Client) -> None:
    """A single-step kind: B is A with one vertex moved 3 mm, so the map's maximum must be 3 mm."""
    scan_a = b"v 0 0 0\nv 10 0 0\nv 0 10 0\nv 0 0 10\nf 1 3 2\nf 1 2 4\nf 1 4 3\nf 2 3 4\n"
    scan_b = scan_a.replace(b"v 0 0 10", b"v 0 0 13")
    project = user.post("/api/projects", json={"name": "errors"}).json()
    ids = []
    for name, body in (("a.obj", scan_a), ("b.obj", scan_b)):
        response = user.post(
            f"/api/projects/{project['id']}/files",
            params={"kind": "scan", "name": name},
            content=body,
            headers={"Content-Type": "model/obj"},
        )
        ids.append(response.json()["id"])
    kinds = {k["kind"]: k["available"] for k in user.get("/api/kinds").json()}
    assert kinds["errors"], "worker.engine.evaluate.error_map_files is part of this build"
    job = user.post(
        f"/api/projects/{project['id']}/jobs", json={"kind": "errors", "params": {"a": ids[0], "b": ids[1]}}
    ).json()
    final = wait_state(user, job["id"], ("succeeded", "failed", "cancelled"))
    assert final["state"] == "succeeded", final["error"]
    assert final["summary"]["max_mm"] == pytest.approx(3.0)
    assert str(stack.data_dir) not in json.dumps(final["summary"]), "no server paths in what clients see"
    names = {a["name"] for a in user.get(f"/api/jobs/{job['id']}/artifacts").json()}
    assert {"errors.json", "errors.ply", "errors.png"} <= names


def test_a_failed_job_records_why(stack: Stack, user: httpx.Client) -> None:
    """The engine refuses ν = 0.5 (InputError): the job fails with that reason, and keeps no artifact."""
    import zipfile

    source = zipfile.ZipFile(io.BytesIO(bar_poses_zip(1)))
    problem = json.loads(source.read("pose_0.json"))
    problem["material"]["poisson_ratio"] = 0.5
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w") as archive:
        archive.writestr("bar.vtu", source.read("bar.vtu"))
        archive.writestr("pose_0.json", json.dumps(problem))
    project = user.post("/api/projects", json={"name": "fails"}).json()
    upload = user.post(
        f"/api/projects/{project['id']}/files",
        params={"kind": "problem", "name": "bad.zip"},
        content=buffer.getvalue(),
        headers={"Content-Type": "application/zip"},
    ).json()
    job = user.post(
        f"/api/projects/{project['id']}/jobs", json={"kind": "simulate", "params": {"problem": upload["id"]}}
    ).json()
    final = wait_state(user, job["id"], ("succeeded", "failed", "cancelled"))
    assert final["state"] == "failed"
    assert final["error"].startswith("pose_0: ") and "poisson" in final["error"].lower()
    assert user.get(f"/api/jobs/{job['id']}/artifacts").json() == []


def test_two_workers_share_a_job_and_complete_it(stack: Stack, user: httpx.Client) -> None:
    """Two equal poses queued before two fresh workers start: both begin at once and finish at about
    the same moment, the case that lost the job's completion on PostgreSQL before the job lock (both
    steps counted the other as unfinished). The check is probabilistic, not a proof."""
    stack.stop_workers()
    job = submit(user, poses=2)
    first, second = stack.start_worker(), stack.start_worker()
    try:
        final = wait_state(user, job["id"], ("succeeded", "failed", "cancelled"), timeout_s=120)
        assert final["state"] == "succeeded", final["error"]
        log = user.get(f"/api/jobs/{job['id']}/log", params={"limit": 200}).json()
        starts = [
            e["data"]["message"] for e in log if e["kind"] == "log" and " attempt " in e["data"]["message"]
        ]
        assert len({message.split(" on ")[-1] for message in starts}) == 2, starts
        check_artifacts(user, job["id"], 2)
    finally:
        stack.kill_worker(second)
    assert stack.workers == [first]
