"""The job step task: claim, run the engine, report progress, store outputs, finish the job.

`run_step(step_id)` runs one step of a job on this worker. Which transitions a step and its job may
make, and when the job ends, is the backend's job lifecycle (`backend.jobs.lifecycle`): this module
claims through it, heartbeats and mirrors progress through it, and records the outcome through it.
What is the worker's own is the step's folders (scratch per attempt, checkpoints per step, which the
engine resumes from), copying inputs out of blob storage and outputs into it, calling the kind's
runner (`worker.tasks.kinds.RUNNERS`), and turning the engine's errors into the step's outcome.
"""

from __future__ import annotations

import contextlib
import mimetypes
import os
import shutil
import socket
import threading
import time
import traceback
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from celery.exceptions import SoftTimeLimitExceeded
from sqlalchemy import select
from sqlalchemy.exc import OperationalError
from sqlalchemy.orm import Session

from backend import names
from backend.core.config import get_settings
from backend.db import session_scope
from backend.jobs import lifecycle
from backend.jobs.kinds import KINDS, EngineUnavailable
from backend.jobs.lifecycle import (
    StepClaim,
    fail_job,
    now,  # noqa: F401 (benchmarks/record_preview_build.py reads it here)
    time_limits,
)
from backend.jobs.queue import RUN_STEP
from backend.models import Artifact, File, Job, JobStep
from backend.storage import BlobStore, disk_full
from worker.celery_app import app
from worker.engine.errors import Cancelled, InputError, NotConverged
from worker.engine.progress import Progress
from worker.tasks.kinds import RUNNERS, StepContext, summary_json

TRANSIENT = (OperationalError, ConnectionError, TimeoutError)


class DiskFull(Exception):
    """The step's disk (scratch, checkpoints, blobs) is full: a fault, retried, never bad input."""


@contextlib.contextmanager
def disk_full_as_fault() -> Iterator[None]:
    """Re-raise a full disk, however the engine wrapped it (an InputError "cannot write ..."), as
    `DiskFull`."""
    try:
        yield
    except DiskFull:
        raise
    except Exception as error:
        if disk_full(error):
            raise DiskFull("no space left on device") from error
        raise


def worker_name() -> str:
    return f"{socket.gethostname()}:{os.getpid()}"


def step_dir(root: Path, job_id: int, key: str) -> Path:
    """`root/<job>/<key>`, the folder of one step under `root` (scratch, checkpoints); refused with
    InputError unless the key is a plain name and the folder resolves inside `root`."""
    if not names.is_key(key):
        raise InputError(f"step key {key!r} is not a plain name")
    try:
        return names.inside(root, str(int(job_id)), key)
    except ValueError as error:
        raise InputError(f"step {key!r}: {error}") from error


class StepRun:
    """The state of one claimed step while its engine call runs."""

    def __init__(self, held: StepClaim) -> None:
        self.settings = get_settings()
        self.held = held
        self.step_id, self.job_id, self.key, self.attempt = held.step_id, held.job_id, held.key, held.attempt
        self.worker = held.worker
        self.cancel = threading.Event()
        self.lost = threading.Event()
        self.done = threading.Event()
        self.last_write = 0.0
        self.last_stage = ""
        self.kind = ""
        self.work_dir: Path | None = None  # this attempt's own scratch folder, once known
        self.progress_written = 0

    def end(self) -> None:
        """The engine call is over: stop the heartbeat and remove this attempt's scratch folder (and
        the step's and job's, once empty), before the step's final state is written, so that whoever
        sees the job end sees the folders gone."""
        self.done.set()
        if self.work_dir is not None:
            shutil.rmtree(self.work_dir, ignore_errors=True)
            for folder in (self.work_dir.parent, self.work_dir.parent.parent):
                with contextlib.suppress(OSError):  # not empty: another step's or attempt's
                    folder.rmdir()

    def heartbeat(self) -> None:
        while not self.done.wait(self.settings.heartbeat_s):
            try:
                owned, stop = lifecycle.beat(self.held)
            except TRANSIENT:
                continue  # a database hiccup: the step stays ours until the heartbeat goes stale
            if not owned:
                self.lost.set()
            if stop:  # cancelled, or failed in another step: stop computing what nobody will use
                self.cancel.set()

    def callback(self, progress: Progress) -> bool:
        """The engine's progress callback: mirror into the database (throttled); ask to stop when
        the job was cancelled or another worker took this step over."""
        moment = time.monotonic()
        if (
            progress.stage != self.last_stage
            or moment - self.last_write >= self.settings.progress_min_interval_s
        ):
            self.last_stage, self.last_write = progress.stage, moment
            cap = self.settings.max_job_progress_events
            # the job's old progress events are pruned every tenth of the cap: at most a tenth over it
            prune = (self.progress_written + 1) % max(1, cap // 10) == 0
            try:
                lifecycle.record_progress(self.held, progress, cap if prune else None)
                self.progress_written += 1
            except TRANSIENT:
                pass  # progress is advisory; the heartbeat decides whether the step is lost
        return self.cancel.is_set() or self.lost.is_set()


def materialize(
    session: Session, store: BlobStore, job: Job, kind_name: str, work_dir: Path
) -> tuple[dict[int, Path], Path | None]:
    """Copy the job's input files (and a source job's artifacts) out of blob storage."""
    kind = KINDS[kind_name]
    params = kind.validate(job.params)
    inputs: dict[int, Path] = {}
    for file_id in kind.file_ids(params):
        row = session.get(File, file_id)
        # A folder per file, so the engine (which names an input by its file name) says the user's own
        # name in its messages and results, and two files of one name stay apart.
        inputs[file_id] = store.copy_to(row.sha256, work_dir / "inputs" / str(file_id) / row.name)
    source_dir = None
    source_job = kind.source_job(params)
    if source_job is not None:
        source_dir = work_dir / "source"
        for artifact in session.scalars(select(Artifact).where(Artifact.job_id == int(source_job))):
            store.copy_to(artifact.sha256, source_dir / artifact.name)
    return inputs, source_dir


def store_outputs(
    run: StepRun, store: BlobStore, out_dir: Path, fan_out: bool, summary: dict[str, Any]
) -> bool:
    """Store the step's outputs as blobs and record them and its completion atomically; False when the
    step is no longer ours."""
    named = []
    for path in sorted(p for p in out_dir.rglob("*") if p.is_file()):
        relative = path.relative_to(out_dir).as_posix()
        name = f"{run.key}/{relative}" if fan_out else relative
        if not names.is_relative_name(name):
            raise InputError(f"{run.key}: output {relative!r} is not a plain relative name")
        named.append((path, name))
    stored = [
        (name, *store.put_file(path), mimetypes.guess_type(name)[0] or "application/octet-stream")
        for path, name in named
    ]
    return lifecycle.finish_step(run.held, stored, fan_out, summary)


@app.task(name=RUN_STEP, bind=True, acks_late=True, reject_on_worker_lost=True, max_retries=5)
def run_step(self: Any, step_id: int) -> None:
    """Run one job step to completion (idempotent on `step_id`)."""
    settings = get_settings()
    try:
        held = lifecycle.claim(step_id, worker_name())
    except TRANSIENT as error:
        raise self.retry(exc=error, countdown=min(60, 2**self.request.retries)) from error
    if held is None:
        return
    job_id, key, attempt = held.job_id, held.key, held.attempt
    run = StepRun(held)
    beat = threading.Thread(target=run.heartbeat, name=f"heartbeat-{step_id}", daemon=True)
    beat.start()
    try:
        with disk_full_as_fault():
            # Each attempt has its own scratch folder, so that one which lost its step to another
            # cannot remove or mix into the new owner's; the checkpoints are the step's, shared.
            step_scratch = step_dir(settings.scratch_dir, job_id, key)
            checkpoint_dir = step_dir(settings.checkpoint_dir, job_id, key)
            for earlier in step_scratch.glob("attempt-*"):  # what killed attempts left
                shutil.rmtree(earlier, ignore_errors=True)
            work_dir = run.work_dir = step_scratch / f"attempt-{attempt}"
            with session_scope() as session:
                job = session.get(Job, job_id)
                step = session.get(JobStep, step_id)
                kind, run.kind = KINDS[job.kind], job.kind
                params, args = dict(job.params), dict(step.args)
                store = BlobStore(settings.blob_dir)
                inputs, source_dir = materialize(session, store, job, job.kind, work_dir)
            out_dir = work_dir / "out"
            out_dir.mkdir(parents=True)
            function = kind.load()
            context = StepContext(
                params=params,
                args=args,
                inputs=inputs,
                source_dir=source_dir,
                work_dir=work_dir,
                out_dir=out_dir,
                checkpoint_dir=checkpoint_dir,
                callback=run.callback,
                name=f"{job_id}-{key}",
                max_tets=settings.max_tets,
            )
            summary = summary_json(RUNNERS[kind.name](function, context))
            run.done.set()
            if store_outputs(run, store, out_dir, kind.fan_out, summary):  # False: no longer ours
                # A finished step is never rerun: its checkpoints are of no more use.
                shutil.rmtree(checkpoint_dir, ignore_errors=True)
            run.end()
    except Cancelled:
        run.end()
        if not run.lost.is_set():
            lifecycle.cancel_step(held)
    except DiskFull as error:
        run.end()
        retries = self.request.retries
        if retries < settings.disk_full_retries and lifecycle.requeue_disk_full(held):
            retry = {"countdown": min(60, 2**retries), "max_retries": settings.disk_full_retries}
            raise self.retry(exc=error, **retry) from error
        fail_job(
            job_id,
            key,
            attempt,
            f"{key}: no space left on the worker's disk ({retries + 1} tries): a fault of the service, "
            "not of this job's input; run the job again once space is freed",
            worker=run.worker,
        )
    except SoftTimeLimitExceeded:
        run.end()
        limit = time_limits(settings, run.kind)[0]
        fail_job(job_id, key, attempt, f"{key}: ran past its time limit of {limit:g} s", worker=run.worker)
    except (InputError, NotConverged, EngineUnavailable) as error:
        run.end()
        fail_job(job_id, key, attempt, f"{key}: {error}", worker=run.worker)
    except TRANSIENT as error:
        run.end()
        lifecycle.requeue_step(held)
        raise self.retry(exc=error, countdown=min(60, 2**self.request.retries)) from error
    except Exception as error:
        run.end()
        fail_job(
            job_id,
            key,
            attempt,
            f"{key}: internal error: {type(error).__name__}: {error}",
            log=traceback.format_exc(),
            worker=run.worker,
        )
    finally:
        run.end()
