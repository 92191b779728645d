"""One bad job must not take out the workers: a step whose worker dies each time it runs it fails its
job after `max_step_attempts` with that reason while the next job still runs; a step past its kind's
time limit fails with that reason and leaves its worker alive. Each on a private stack (its own
settings), on SQLite and PostgreSQL."""

from __future__ import annotations

import contextlib
import json
import subprocess
import time
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import httpx
import pytest

from tests.service.problems import ENDLESS_POSE, bar_poses_zip
from tests.service.stack import REPO, Stack, private_stack, wait_for
from tests.service.test_jobs import attempts_by_step, wait_state

pytestmark = pytest.mark.integration

FINAL = ("succeeded", "failed", "cancelled")
ENDLESS = (ENDLESS_POSE["divisions"], ENDLESS_POSE["load_steps"])


@contextmanager
def started_stack(database: str, directory: Path, env: dict[str, str]) -> Iterator[Stack]:
    with private_stack(database, directory, env) as stack:
        stack.admin_token = stack.bootstrap_admin()
        stack.start_api()
        yield stack


def submit(client: httpx.Client, divisions: tuple[int, int, int], load_steps: int) -> int:
    project = client.post("/api/projects", json={"name": f"p-{uuid.uuid4().hex[:6]}"}).json()["id"]
    return submit_to(client, project, bar_poses_zip(1, divisions, load_steps))


def submit_to(client: httpx.Client, project: int, problem_zip: bytes) -> int:
    problem = client.post(
        f"/api/projects/{project}/files",
        params={"kind": "problem", "name": "p.zip"},
        content=problem_zip,
        headers={"Content-Type": "application/zip"},
    )
    assert problem.status_code == 201, problem.text
    job = client.post(
        f"/api/projects/{project}/jobs",
        json={"kind": "simulate", "params": {"problem": problem.json()["id"]}},
    )
    assert job.status_code == 201, job.text
    return job.json()["id"]


@pytest.mark.parametrize("database", ["sqlite", "postgresql"])
def test_poison_step_fails_after_its_attempts_and_the_next_job_runs(database: str, tmp_path: Path) -> None:
    """The test kills the worker each time it runs the poison step (as an out-of-memory kill would):
    after the second attempt the next worker to find it stale fails the job, and runs the other one."""
    with started_stack(database, tmp_path, {"FACECLONING_MAX_STEP_ATTEMPTS": "2"}) as stack:
        with stack.client(stack.new_user()) as user:
            stack.wait_worker_ready(stack.start_worker())
            poison = submit(user, *ENDLESS)
            normal = submit(user, (8, 2, 2), 4)
            for attempt in (1, 2):
                wait_for(
                    lambda: attempts_by_step(user, poison)["pose_0"] == attempt,  # noqa: B023
                    120,
                    f"attempt {attempt} of the poison step",
                )
                [worker] = stack.workers
                stack.kill_worker(worker)
                stack.start_worker()
            final = wait_state(user, poison, FINAL, timeout_s=120)
            assert final["state"] == "failed"
            assert (
                "pose_0: gave up after 2 attempts" in final["error"] and "worker was lost" in final["error"]
            )
            assert attempts_by_step(user, poison)["pose_0"] == 2, "never a third attempt"
            done = wait_state(user, normal, FINAL, timeout_s=120)
            assert done["state"] == "succeeded", done["error"]
            [worker] = stack.workers
            assert worker.poll() is None, "the worker that gave up is alive"


@pytest.mark.parametrize("database", ["sqlite", "postgresql"])
def test_step_past_its_time_limit_fails_with_that_reason(database: str, tmp_path: Path) -> None:
    env = {"FACECLONING_TIME_LIMITS_S": '{"simulate": 2}', "FACECLONING_TIME_LIMIT_GRACE_S": "60"}
    with started_stack(database, tmp_path, env) as stack:
        with stack.client(stack.new_user()) as user:
            worker = stack.start_worker()
            job = submit(user, *ENDLESS)
            final = wait_state(user, job, FINAL, timeout_s=120)
            assert final["state"] == "failed"
            assert final["error"] == "pose_0: ran past its time limit of 2 s"
            assert attempts_by_step(user, job)["pose_0"] == 1
            assert worker.poll() is None and stack.workers == [worker]


def test_a_worker_that_lost_its_step_cannot_fail_the_job(
    stack: Stack, user: httpx.Client, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Its step was taken over (attempt 2 on another worker): the old attempt's failure is refused,
    the owner's counts. Rows written directly: a running step with no heartbeat, which no recovery
    round touches."""
    from backend.core.config import Settings, get_settings
    from backend.db import session_factory
    from backend.jobs.lifecycle import fail_job
    from backend.models import Job, JobStep

    project = user.post("/api/projects", json={"name": "lost"}).json()["id"]
    settings = Settings(database_url=stack.env["DATABASE_URL"], data_dir=stack.data_dir)
    with session_factory(settings)() as session:
        job = Job(project_id=project, kind="simulate", params={}, state="running")
        session.add(job)
        session.flush()
        session.add(JobStep(job_id=job.id, key="pose_0", state="running", attempts=2, worker="new:2"))
        session.commit()
        job_id = job.id
    for name in ("DATABASE_URL", "FACECLONING_DATA_DIR"):
        monkeypatch.setenv(name, stack.env[name])
    get_settings.cache_clear()
    try:
        assert fail_job(job_id, "pose_0", 1, "pose_0: stale failure", worker="old:1") is False
        assert user.get(f"/api/jobs/{job_id}").json()["state"] == "running"
        assert fail_job(job_id, "pose_0", 2, "pose_0: real failure", worker="new:2") is True
    finally:
        get_settings.cache_clear()
    final = user.get(f"/api/jobs/{job_id}").json()
    assert final["state"] == "failed" and final["error"] == "pose_0: real failure"


def test_a_step_that_fails_or_is_cancelled_leaves_no_scratch(stack: Stack, user: httpx.Client) -> None:
    """The worker removes its attempt's scratch folder before it writes the step's final state, so a
    client that sees the job end sees the folder gone."""
    import io
    import json
    import zipfile

    project = user.post("/api/projects", json={"name": "scratch"}).json()["id"]
    with zipfile.ZipFile(io.BytesIO(bar_poses_zip(1))) as source:
        problem = json.loads(source.read("pose_0.json"))
        problem["material"]["poisson_ratio"] = 0.5  # the engine refuses it: InputError on the worker
        buffer = io.BytesIO()
        with zipfile.ZipFile(buffer, "w") as archive:
            archive.writestr("bar.vtu", source.read("bar.vtu"))
            archive.writestr("pose_0.json", json.dumps(problem))
    jobs = []
    for body in (buffer.getvalue(), bar_poses_zip(1, *ENDLESS)):
        upload = user.post(
            f"/api/projects/{project}/files",
            params={"kind": "problem", "name": "p.zip"},
            content=body,
            headers={"Content-Type": "application/zip"},
        ).json()
        params = {"kind": "simulate", "params": {"problem": upload["id"]}}
        jobs.append(user.post(f"/api/projects/{project}/jobs", json=params).json()["id"])
    failing, endless = jobs
    assert wait_state(user, failing, FINAL)["state"] == "failed"
    wait_for(lambda: attempts_by_step(user, endless)["pose_0"] == 1, 120, "the endless step to start")
    assert user.post(f"/api/jobs/{endless}/cancel").status_code == 202
    assert wait_state(user, endless, FINAL)["state"] == "cancelled"
    for job in jobs:
        assert not (stack.data_dir / "scratch" / str(job)).exists(), job


def test_a_mesh_over_the_tet_bound_fails_its_job_before_it_is_solved(tmp_path: Path) -> None:
    # Only VTU headers are counted at upload; a mesh in another format (here Gmsh's) is counted by the
    # worker, which fails the step with the reason instead of solving it.
    import io
    import json
    import zipfile

    import meshio

    with zipfile.ZipFile(io.BytesIO(bar_poses_zip(1))) as source:
        (tmp_path / "bar.vtu").write_bytes(source.read("bar.vtu"))
        problem = json.loads(source.read("pose_0.json"))
    meshio.write(tmp_path / "bar.msh", meshio.read(tmp_path / "bar.vtu"), file_format="gmsh22", binary=False)
    problem["mesh"] = "bar.msh"
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w") as archive:
        archive.writestr("bar.msh", (tmp_path / "bar.msh").read_bytes())
        archive.writestr("pose_0.json", json.dumps(problem))
    with started_stack("sqlite", tmp_path / "stack", {"FACECLONING_MAX_TETS": "100"}) as stack:
        with stack.client(stack.new_user()) as user:
            stack.wait_worker_ready(stack.start_worker())
            project = user.post("/api/projects", json={"name": "tets"}).json()["id"]
            vtu = user.post(
                f"/api/projects/{project}/files",
                params={"kind": "problem", "name": "v.zip"},
                content=bar_poses_zip(1),
                headers={"Content-Type": "application/zip"},
            )
            assert vtu.status_code == 422 and "at most 100 tetrahedra" in vtu.json()["detail"]
            msh = user.post(
                f"/api/projects/{project}/files",
                params={"kind": "problem", "name": "m.zip"},
                content=buffer.getvalue(),
                headers={"Content-Type": "application/zip"},
            )
            assert msh.status_code == 201, msh.text
            job = user.post(
                f"/api/projects/{project}/jobs",
                json={"kind": "simulate", "params": {"problem": msh.json()["id"]}},
            ).json()["id"]
            final = wait_state(user, job, FINAL, timeout_s=120)
            assert final["state"] == "failed"
            assert final["error"] == "pose_0: mesh bar.msh has 192 tetrahedra; at most 100 allowed"


def test_every_ended_job_leaves_no_scratch_or_checkpoints(stack: Stack, user: httpx.Client) -> None:
    """Folders a killed attempt would leave (planted here, since these steps write no checkpoints of
    their own) are removed once their job ends in any way, by whatever ended it: a worker
    (succeeded), the API (cancelled while queued), and they stay while their job still runs."""
    project = user.post("/api/projects", json={"name": "leftovers"}).json()["id"]

    def plant(job: int) -> list[Path]:
        folders = [
            stack.data_dir / root / str(job) / "pose_0" / "attempt-9" for root in ("checkpoints", "scratch")
        ]
        for folder in folders:
            folder.mkdir(parents=True, exist_ok=True)
            (folder / "state.npz").write_bytes(b"x" * 1000)
        return [folder.parent.parent for folder in folders]

    endless = submit_to(user, project, bar_poses_zip(1, *ENDLESS))
    wait_for(lambda: attempts_by_step(user, endless)["pose_0"] == 1, 120, "the endless step to start")
    running = plant(endless)
    queued = submit_to(user, project, bar_poses_zip(1))  # waits behind the endless one (one worker)
    waiting = plant(queued)
    time.sleep(3)  # several recovery rounds: the running job's folders and the queued one's stay
    assert all(folder.exists() for folder in running + waiting)
    assert user.post(f"/api/jobs/{queued}/cancel").status_code == 202  # ended by the API
    assert wait_state(user, queued, FINAL)["state"] == "cancelled"
    wait_for(lambda: not any(folder.exists() for folder in waiting), 20, "the cancelled job's folders to go")
    assert user.post(f"/api/jobs/{endless}/cancel").status_code == 202
    assert wait_state(user, endless, FINAL)["state"] == "cancelled"
    wait_for(lambda: not any(folder.exists() for folder in running), 20, "the endless job's folders to go")
    done = submit_to(user, project, bar_poses_zip(1))
    planted = plant(done)
    assert wait_state(user, done, FINAL)["state"] == "succeeded"
    wait_for(lambda: not any(folder.exists() for folder in planted), 20, "the succeeded job's folders to go")


def test_progress_events_are_capped(tmp_path: Path) -> None:
    with started_stack("sqlite", tmp_path, {"FACECLONING_MAX_JOB_PROGRESS_EVENTS": "20"}) as stack:
        with stack.client(stack.new_user()) as user:
            stack.wait_worker_ready(stack.start_worker())
            job = submit(user, (16, 4, 4), 300)
            assert wait_state(user, job, FINAL, timeout_s=180)["state"] == "succeeded"
            log = user.get(f"/api/jobs/{job}/log", params={"limit": 200}).json()
    kinds = [event["kind"] for event in log]
    assert 0 < kinds.count("progress") <= 22, kinds  # the cap, and at most a tenth over it
    states = [event["data"]["state"] for event in log if event["kind"] == "state"]
    assert states == ["queued", "running", "succeeded"]


@contextmanager
def full_disk(folder: Path) -> Iterator[Path]:
    """`folder` on a tmpfs of its own, filled to the last byte (a real ENOSPC, no mock); yields the
    filler, whose removal frees the space. Needs to mount (root), else the test is skipped."""
    folder.mkdir(parents=True, exist_ok=True)
    mounted = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", "size=256k", "tmpfs", str(folder)], capture_output=True, text=True
    )
    if mounted.returncode != 0:
        pytest.skip(f"a full disk is made by mounting a tmpfs, which needs root: {mounted.stderr.strip()}")
    try:
        filler = folder / "filler"
        with contextlib.suppress(OSError), filler.open("wb") as handle:
            while True:
                handle.write(b"\0" * 4096)
                handle.flush()
        yield filler
    finally:
        subprocess.run(["umount", "-l", str(folder)], check=False)


def test_a_full_disk_is_a_fault_retried_not_bad_input(tmp_path: Path) -> None:
    env = {"FACECLONING_DISK_FULL_RETRIES": "2"}
    with started_stack("sqlite", tmp_path, env) as stack:
        with stack.client(stack.new_user()) as user:
            stack.wait_worker_ready(stack.start_worker())
            project = user.post("/api/projects", json={"name": "full"}).json()["id"]
            problem = bar_poses_zip(1)
            with full_disk(stack.data_dir / "blobs" / "tmp"):  # where uploads are received
                refused = user.post(
                    f"/api/projects/{project}/files",
                    params={"kind": "problem", "name": "p.zip"},
                    content=problem,
                    headers={"Content-Type": "application/zip"},
                )
                assert refused.status_code == 503 and refused.json()["code"] == "storage_full", refused.text
            with full_disk(stack.data_dir / "scratch") as filler:  # where steps work
                job = submit_to(user, project, problem)

                def retried() -> bool:
                    log = user.get(f"/api/jobs/{job}/log", params={"limit": 200}).json()
                    return any("no space left on" in str(event["data"]) for event in log)

                wait_for(retried, 60, "the step to meet the full disk")
                filler.unlink()  # space freed: the retry succeeds
                final = wait_state(user, job, FINAL, timeout_s=120)
                assert final["state"] == "succeeded", final["error"]
                assert final["attempts"] == 1  # a full disk is not an attempt used up
                filler.write_bytes(b"")
                with contextlib.suppress(OSError), filler.open("wb") as handle:
                    while True:
                        handle.write(b"\0" * 4096)
                        handle.flush()
                stuck = submit_to(user, project, problem)
                final = wait_state(user, stuck, FINAL, timeout_s=120)
            assert final["state"] == "failed"
            assert final["error"] == (
                "pose_0: no space left on the worker's disk (3 tries): a fault of the service, not of "
                "this job's input; run the job again once space is freed"
            )
            assert str(stack.data_dir) not in final["error"]


def test_job_errors_show_no_server_paths_or_tracebacks(
    stack: Stack, user: httpx.Client, monkeypatch: pytest.MonkeyPatch
) -> None:
    """An internal error as the worker reports it (its message naming a scratch file, its traceback):
    the user sees the file's name and where the details are, not the worker's folders or code."""
    from backend.core.config import Settings, get_settings
    from backend.db import session_factory
    from backend.jobs.lifecycle import fail_job
    from backend.models import Job, JobStep

    project = user.post("/api/projects", json={"name": "paths"}).json()["id"]
    settings = Settings(database_url=stack.env["DATABASE_URL"], data_dir=stack.data_dir)
    with session_factory(settings)() as session:
        job = Job(project_id=project, kind="simulate", params={}, state="running")
        session.add(job)
        session.flush()
        session.add(JobStep(job_id=job.id, key="pose_0", state="running", attempts=1, worker="w:1"))
        session.commit()
        job_id = job.id
    scratch = stack.data_dir / "scratch" / str(job_id) / "pose_0" / "attempt-1" / "out" / "result.vtu"
    message = f"pose_0: internal error: FileNotFoundError: [Errno 2] No such file or directory: '{scratch}'"
    traceback = f'Traceback (most recent call last):\n  File "{REPO}/worker/tasks/jobs.py", line 1\n'
    for name in ("DATABASE_URL", "FACECLONING_DATA_DIR"):
        monkeypatch.setenv(name, stack.env[name])
    get_settings.cache_clear()
    try:
        assert fail_job(job_id, "pose_0", 1, message, log=traceback, worker="w:1")
    finally:
        get_settings.cache_clear()
    final = user.get(f"/api/jobs/{job_id}").json()
    assert final["error"] == (
        "pose_0: internal error: FileNotFoundError: [Errno 2] No such file or directory: 'result.vtu'"
    )
    shown = json.dumps(user.get(f"/api/jobs/{job_id}/log").json())
    assert "Traceback" not in shown and str(REPO) not in shown and str(stack.data_dir) not in shown
    assert "details in the log of worker w:1" in shown


def test_a_backlog_is_not_sent_again_and_lost_messages_are(tmp_path: Path) -> None:
    """A step queued behind a busy worker longer than FACECLONING_LOST_MESSAGE_AFTER_S: its message
    is still in the queue, so no recovery round sends another (every worker sent one every round);
    once the queue lost it (a Redis restarted without its data), the next round sends it again."""
    import redis

    env = {"FACECLONING_LOST_MESSAGE_AFTER_S": "1"}
    with started_stack("sqlite", tmp_path, env) as stack:
        queue = redis.Redis.from_url(stack.redis.url)
        with stack.client(stack.new_user()) as user:
            stack.wait_worker_ready(stack.start_worker())
            endless = submit(user, *ENDLESS)
            wait_for(lambda: attempts_by_step(user, endless)["pose_0"] == 1, 120, "the endless step to start")
            waiting = submit(user, (8, 2, 2), 4)
            wait_for(lambda: queue.llen("facecloning") == 1, 10, "the waiting step's message")
            time.sleep(5)  # five recovery rounds, each past the lost-message age
            assert queue.llen("facecloning") == 1
            queue.delete("facecloning")  # lost with a Redis that forgot its data
            wait_for(lambda: queue.llen("facecloning") == 1, 20, "the lost message to be sent again")
            for job in (waiting, endless):
                assert user.post(f"/api/jobs/{job}/cancel").status_code == 202
                assert wait_state(user, job, FINAL)["state"] == "cancelled"
