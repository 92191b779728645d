"""The job step task: claim, run the engine, report progress, store outputs, finish the job.

A job is a set of steps (one per pose for fan-out kinds). `run_step(step_id)` claims its step with a
conditional UPDATE, so that of two deliveries of the same message only one runs; while it runs, a
heartbeat thread refreshes the step's `heartbeat_at` and watches for a cancel request. Outputs go to
blob storage and are recorded (artifacts + step state) in one transaction that succeeds only if this
worker still owns the step, so a step's artifacts are never duplicated. Finished steps are never rerun:
they are the per-pose checkpoints; long single steps also get a `checkpoint_dir` the engine resumes
from. The last step to finish completes the job. The per-pose join is done in the database rather
than with a Celery chord, whose counter lives in Redis and does not survive a lost worker or a Redis
restart.
"""

from __future__ import annotations

import contextlib
import logging
import os
import re
import shutil
import socket
import threading
import time
import traceback
import uuid
from collections.abc import Iterator
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

import redis
from celery import group
from celery.exceptions import SoftTimeLimitExceeded
from sqlalchemy import delete, func, or_, select, update
from sqlalchemy.exc import OperationalError
from sqlalchemy.orm import Session

from backend import names
from backend.blob_gc import collect_if_due
from backend.core.config import Settings, get_settings
from backend.crud import ensure_blob
from backend.db import session_scope
from backend.models import Artifact, File, Job, JobEvent, JobStep
from backend.storage import BlobStore, disk_full
from worker.celery_app import app
from worker.engine.errors import Cancelled, InputError, NotConverged
from worker.engine.progress import Progress
from worker.tasks.kinds import KINDS, EngineUnavailable, StepContext, scrub_json_files, summary_json

logger = logging.getLogger(__name__)

FINAL_STATES = ("succeeded", "failed", "cancelled")
TRANSIENT = (OperationalError, ConnectionError, TimeoutError)
RUN_STEP = "facecloning.run_step"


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


def now() -> datetime:
    return datetime.now(UTC)


def worker_name() -> str:
    return f"{socket.gethostname()}:{os.getpid()}"


def add_event(
    session: Session, job_id: int, kind: str, data: dict[str, Any], step: str | None = None
) -> None:
    session.add(JobEvent(job_id=job_id, kind=kind, step=step, data=data, at=now()))


def lock_job(session: Session, job_id: int) -> None:
    """Serialize the transactions that decide a job's fate (complete, cancel, fail, claim).

    Every such transaction takes the job row first, with a write, which locks the row on PostgreSQL
    and the database on SQLite; without it two steps finishing at once each count the other as not
    done yet under READ COMMITTED and neither completes the job. Taking it first everywhere also
    keeps the lock order fixed (job, then steps), so these transactions cannot deadlock.
    """
    session.execute(update(Job).where(Job.id == job_id).values(updated_at=now()))


def enqueue_steps(step_ids: list[int]) -> None:
    """Send one message per step (after the rows describing them are committed), as one group."""
    if not step_ids:
        return
    settings = get_settings()
    task_ids = {step_id: uuid.uuid4().hex for step_id in step_ids}
    with session_scope() as session:
        kinds = dict(
            session.execute(
                select(JobStep.id, Job.kind)
                .join(Job, Job.id == JobStep.job_id)
                .where(JobStep.id.in_(step_ids))
            ).all()
        )
        for step_id, task_id in task_ids.items():
            session.execute(
                update(JobStep).where(JobStep.id == step_id).values(task_id=task_id, enqueued_at=now())
            )
    try:
        group(
            app.signature(
                RUN_STEP, args=[step_id], task_id=task_id, **time_limits(settings, kinds.get(step_id))
            )
            for step_id, task_id in task_ids.items()
        ).apply_async()
    except Exception:
        # Not sent: mark the steps unsent, so the next recovery round sends them.
        with session_scope() as session:
            session.execute(update(JobStep).where(JobStep.id.in_(step_ids)).values(enqueued_at=None))
        raise


def time_limits(settings: Settings, kind: str | None) -> dict[str, float]:
    """Celery's per-message soft and hard time limits for a step of job kind `kind`."""
    soft = settings.time_limit_s(kind or "")
    return {"soft_time_limit": soft, "time_limit": soft + settings.time_limit_grace_s}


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

    def __init__(self, step_id: int, job_id: int, key: str, attempt: int) -> None:
        self.settings = get_settings()
        self.step_id, self.job_id, self.key, self.attempt = step_id, job_id, key, attempt
        self.worker = worker_name()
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
                with session_scope() as session:
                    owned = session.execute(
                        update(JobStep)
                        .where(
                            JobStep.id == self.step_id,
                            JobStep.worker == self.worker,
                            JobStep.attempts == self.attempt,
                            JobStep.state == "running",
                        )
                        .values(heartbeat_at=now())
                    ).rowcount
                    if not owned:
                        self.lost.set()
                    job = session.get(Job, self.job_id)
                    # Cancelled, or failed in another step: stop computing what nobody will use.
                    if job.cancel_requested or job.state in FINAL_STATES:
                        self.cancel.set()
            except TRANSIENT:
                continue  # a database hiccup: the step stays ours until the heartbeat goes stale

    def callback(self, progress: Progress) -> bool:
        """The engine's progress callback: mirror into the database (throttled); ask to stop when
        the job was cancelled or another worker took this step over."""
        moment = time.monotonic()
        if (
            progress.stage != self.last_stage
            or moment - self.last_write >= self.settings.progress_min_interval_s
        ):
            self.last_stage, self.last_write = progress.stage, moment
            try:
                write_progress(self, progress)
            except TRANSIENT:
                pass  # progress is advisory; the heartbeat decides whether the step is lost
        return self.cancel.is_set() or self.lost.is_set()


def write_progress(run: StepRun, progress: Progress) -> None:
    with session_scope() as session:
        job = session.get(Job, run.job_id)
        fraction = job.steps_done
        if progress.total:
            fraction += min(1.0, progress.iteration / progress.total)
        fraction /= max(1, job.steps_total)
        eta_s = None
        if job.started_at is not None and fraction > 0:
            started = job.started_at if job.started_at.tzinfo else job.started_at.replace(tzinfo=UTC)
            eta_s = (now() - started).total_seconds() * (1 - fraction) / fraction
        fields = {
            "stage": progress.stage[:64],
            "iteration": int(progress.iteration),
            "total": progress.total,
            "objective": _float(progress.objective),
            "residual_norm_n": _float(progress.residual_norm_n),
            "match_error_mean_mm": _float(progress.match_error_mean_mm),
            "match_error_max_mm": _float(progress.match_error_max_mm),
            "optimality": _float(progress.optimality),
            "message": progress.message[:2000],
            "eta_s": eta_s,
            "step": run.key,
        }
        session.execute(update(Job).where(Job.id == run.job_id).values(**fields))
        add_event(
            session,
            run.job_id,
            "progress",
            {**fields, "steps_done": job.steps_done, "steps_total": job.steps_total},
            step=run.key,
        )
        run.progress_written += 1
        cap = run.settings.max_job_progress_events
        if run.progress_written % max(1, cap // 10) == 0:  # at most a tenth over the cap, in between
            prune_progress(session, run.job_id, cap)


def prune_progress(session: Session, job_id: int, keep: int) -> None:
    """Delete all but the newest `keep` progress events of a job (a long job writes ~5 a second per
    step); its state and log events stay. Readers resume by event id, so a gap is harmless."""
    newest_dropped = session.scalar(
        select(JobEvent.id)
        .where(JobEvent.job_id == job_id, JobEvent.kind == "progress")
        .order_by(JobEvent.id.desc())
        .offset(keep)
        .limit(1)
    )
    if newest_dropped is not None:
        session.execute(
            delete(JobEvent).where(
                JobEvent.job_id == job_id, JobEvent.kind == "progress", JobEvent.id <= newest_dropped
            )
        )


def _float(value: Any) -> float | None:
    return None if value is None else float(value)


def claim(step_id: int) -> tuple[int, str, int] | None:
    """Take the step if it is queued or its owner went silent; None when someone else has it."""
    settings = get_settings()
    stale = now() - timedelta(seconds=settings.stale_after_s)
    with session_scope() as session:
        job_id = session.scalar(select(JobStep.job_id).where(JobStep.id == step_id))
        if job_id is None:
            return None
        lock_job(session, job_id)
        spent = session.get(JobStep, step_id)
        if spent.attempts >= settings.max_step_attempts and (
            spent.state == "queued" or (spent.state == "running" and _aware(spent.heartbeat_at) < stale)
        ):
            give_up(session, spent, settings.max_step_attempts)
            return None
        claimed = session.execute(
            update(JobStep)
            .where(
                JobStep.id == step_id,
                or_(JobStep.state == "queued", (JobStep.state == "running") & (JobStep.heartbeat_at < stale)),
            )
            .values(
                state="running",
                worker=worker_name(),
                heartbeat_at=now(),
                attempts=JobStep.attempts + 1,
                started_at=func.coalesce(JobStep.started_at, now()),
            )
        ).rowcount
        if not claimed:
            return None
        step = session.get(JobStep, step_id)
        job = session.get(Job, step.job_id)
        if job.cancel_requested or job.state in FINAL_STATES:
            step.state = "cancelled"
            finish_if_cancelled(session, job)
            return None
        if job.state == "queued":
            job.state, job.started_at = "running", job.started_at or now()
            add_event(session, job.id, "state", {"state": "running"})
        job.attempts = max(job.attempts, step.attempts)
        add_event(
            session,
            job.id,
            "log",
            {"level": "info", "message": f"step {step.key} attempt {step.attempts} on {worker_name()}"},
            step=step.key,
        )
        return step.job_id, step.key, step.attempts


def finish_if_cancelled(session: Session, job: Job) -> None:
    running = session.scalar(select(func.count()).where(JobStep.job_id == job.id, JobStep.state == "running"))
    if running == 0 and job.state not in FINAL_STATES:
        session.execute(
            update(JobStep)
            .where(JobStep.job_id == job.id, JobStep.state == "queued")
            .values(state="cancelled")
        )
        job.state, job.finished_at, job.stage = "cancelled", now(), "cancelled"
        add_event(session, job.id, "state", {"state": "cancelled"})


def _aware(moment: datetime | None) -> datetime:
    if moment is None:
        return datetime.min.replace(tzinfo=UTC)
    return moment if moment.tzinfo else moment.replace(tzinfo=UTC)


# An absolute path (two or more parts, not inside a word or a number like 10/20): users see its name.
ABSOLUTE_PATH = re.compile(r"(?<![\w.:/])/(?:[\w.+@-]+/)+([\w.+@-]+)")


def public_text(text: str) -> str:
    """`text` with every absolute path cut to its last part: a job's error is shown to its user, who
    need not learn the worker's folders (or that a path exists on the server)."""
    return ABSOLUTE_PATH.sub(r"\1", text)


def fail_job(
    job_id: int, step_key: str, attempt: int, message: str, log: str | None = None, worker: str | None = None
) -> bool:
    """Fail the step (and with it the job) if this attempt, on `worker`, still owns it; False when
    another worker took the step over meanwhile, whose result then decides. `message` is shown to the
    job's user (absolute paths cut to names); `log` (a traceback) goes to this worker's own log only,
    and the job's log says where it is."""
    message = public_text(message)
    with session_scope() as session:
        lock_job(session, job_id)
        owned = session.execute(
            update(JobStep)
            .where(
                JobStep.job_id == job_id,
                JobStep.key == step_key,
                JobStep.attempts == attempt,
                JobStep.state == "running",
                JobStep.worker == (worker or worker_name()),
            )
            .values(state="failed", error=message, finished_at=now())
        ).rowcount
        if not owned:
            return False
        if log:
            reference = f"job {job_id} step {step_key} attempt {attempt}"
            logger.error("%s failed: %s\n%s", reference, message, log)
            where = f"details in the log of worker {worker or worker_name()} ({reference})"
            add_event(session, job_id, "log", {"level": "error", "message": where}, step=step_key)
        _fail(session, session.get(Job, job_id), message)
    return True


def _fail(session: Session, job: Job, message: str) -> None:
    if job.state not in FINAL_STATES:
        job.state, job.error, job.finished_at, job.stage = "failed", message, now(), "failed"
        session.execute(
            update(JobStep)
            .where(JobStep.job_id == job.id, JobStep.state == "queued")
            .values(state="cancelled")
        )
        add_event(session, job.id, "state", {"state": "failed", "error": message})


def give_up(session: Session, step: JobStep, limit: int) -> None:
    """Fail a step that used up its attempts without a result, and its job (the job is locked)."""
    message = (
        f"{step.key}: gave up after {step.attempts} attempts (at most {limit}); each ended without a "
        f"result: its worker was lost (killed, out of memory, or past its hard time limit)"
    )
    step.state, step.error, step.finished_at = "failed", message, now()
    add_event(session, step.job_id, "log", {"level": "error", "message": message}, step=step.key)
    _fail(session, session.get(Job, step.job_id), message)


def materialize(
    session: Session, store: BlobStore, job: Job, kind_name: str, work_dir: Path
) -> tuple[dict[int, Path], Path | None]:
    """Copy the job's input files (and a source job's artifacts) out of blob storage."""
    kind = KINDS[kind_name]
    params = kind.validate(job.params)
    inputs: dict[int, Path] = {}
    for file_id in kind.file_ids(params):
        row = session.get(File, file_id)
        inputs[file_id] = store.copy_to(row.sha256, work_dir / "inputs" / f"{file_id}-{row.name}")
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
    """Record the step's outputs and completion atomically; False when the step is no longer ours."""
    import mimetypes

    named = []
    for path in sorted(p for p in out_dir.rglob("*") if p.is_file()):
        relative = path.relative_to(out_dir).as_posix()
        name = f"{run.key}/{relative}" if fan_out else relative
        if not names.is_relative_name(name):
            raise InputError(f"{run.key}: output {relative!r} is not a plain relative name")
        named.append((path, name))
    stored = [(name, *store.put_file(path)) for path, name in named]
    with session_scope() as session:
        lock_job(session, run.job_id)
        owned = session.execute(
            update(JobStep)
            .where(*_still_ours(run))
            .values(state="done", summary=summary, finished_at=now())
        ).rowcount
        if not owned:
            session.rollback()
            return False
        for name, sha256, size in stored:
            ensure_blob(session, sha256, size)
            existing = session.scalar(
                select(Artifact).where(Artifact.job_id == run.job_id, Artifact.name == name)
            )
            if existing is not None:
                session.delete(existing)
                session.flush()
            session.add(
                Artifact(
                    job_id=run.job_id,
                    name=name,
                    sha256=sha256,
                    size_bytes=size,
                    content_type=mimetypes.guess_type(name)[0] or "application/octet-stream",
                )
            )
        done = session.scalar(
            select(func.count()).where(JobStep.job_id == run.job_id, JobStep.state == "done")
        )
        job = session.get(Job, run.job_id)
        job.steps_done = done
        add_event(
            session, run.job_id, "log", {"level": "info", "message": f"step {run.key} done"}, step=run.key
        )
        if done == job.steps_total and job.state not in FINAL_STATES:
            complete(session, job, fan_out)
    return True


def complete(session: Session, job: Job, fan_out: bool) -> None:
    steps = session.scalars(select(JobStep).where(JobStep.job_id == job.id).order_by(JobStep.id)).all()
    job.summary = {"poses": {s.key: s.summary for s in steps}} if fan_out else (steps[0].summary or {})
    job.state, job.finished_at, job.stage, job.eta_s = "succeeded", now(), "done", 0.0
    add_event(session, job.id, "state", {"state": "succeeded"})


@app.task(name=RUN_STEP, bind=True, acks_late=True, reject_on_worker_lost=True, max_retries=5)
def run_step(self: Any, step_id: int) -> None:
    """Run one job step to completion (idempotent on `step_id`)."""
    settings = get_settings()
    try:
        claimed = claim(step_id)
    except TRANSIENT as error:
        raise self.retry(exc=error, countdown=min(60, 2**self.request.retries)) from error
    if claimed is None:
        return
    job_id, key, attempt = claimed
    run = StepRun(step_id, job_id, key, attempt)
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
            summary = summary_json(kind.run(function, context), work_dir)
            scrub_json_files(out_dir, work_dir)
            run.done.set()
            if store_outputs(run, store, out_dir, kind.fan_out, summary):  # False: no longer ours
                # A finished step is never rerun: its checkpoints are of no more use.
                shutil.rmtree(checkpoint_dir, ignore_errors=True)
            run.end()
    except Cancelled:
        run.end()
        if not run.lost.is_set():
            with session_scope() as session:
                lock_job(session, job_id)
                session.execute(
                    update(JobStep)
                    .where(JobStep.id == step_id, JobStep.attempts == attempt)
                    .values(state="cancelled", finished_at=now())
                )
                finish_if_cancelled(session, session.get(Job, job_id))
    except DiskFull as error:
        run.end()
        retries = self.request.retries
        if retries < settings.disk_full_retries and requeue_disk_full(run):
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
        limit = time_limits(settings, run.kind)["soft_time_limit"]
        fail_job(job_id, key, attempt, f"{key}: ran past its time limit of {limit:g} s", worker=run.worker)
    except (InputError, NotConverged, EngineUnavailable) as error:
        run.end()
        fail_job(job_id, key, attempt, f"{key}: {error}", worker=run.worker)
    except TRANSIENT as error:
        run.end()
        with session_scope() as session:
            session.execute(
                update(JobStep)
                .where(JobStep.id == step_id, JobStep.attempts == attempt)
                .values(state="queued", enqueued_at=now())
            )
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


def _still_ours(run: StepRun) -> tuple:
    """The conditions under which the step row is still this run's: the same attempt, by this worker,
    still running (a recovered or cancelled step is someone else's)."""
    return (JobStep.id == run.step_id, JobStep.attempts == run.attempt, JobStep.worker == run.worker,
            JobStep.state == "running")


def requeue_disk_full(run: StepRun) -> bool:
    """Put a step that found the disk full back in the queue, as if this attempt had not been made
    (it says nothing about the step); False when the step is no longer ours."""
    with session_scope() as session:
        lock_job(session, run.job_id)
        owned = session.execute(
            update(JobStep)
            .where(*_still_ours(run))
            .values(state="queued", enqueued_at=now(), attempts=JobStep.attempts - 1)
        ).rowcount
        if owned:
            add_event(
                session,
                run.job_id,
                "log",
                {"level": "warning", "message": f"no space left on {run.worker}'s disk; retrying"},
                step=run.key,
            )
    return bool(owned)


def recover() -> list[int]:
    """Requeue steps whose worker went silent, and steps whose message was lost; returns their ids."""
    settings = get_settings()
    stale = now() - timedelta(seconds=settings.stale_after_s)
    lost_message = now() - timedelta(seconds=settings.lost_message_after_s)
    spent: list[tuple[int, int]] = []  # (step, job): lost on their last attempt
    with session_scope() as session:
        orphans = session.scalars(
            select(JobStep.id)
            .join(Job, Job.id == JobStep.job_id)
            .where(
                Job.state.not_in(FINAL_STATES),
                or_(
                    (JobStep.state == "running") & (JobStep.heartbeat_at < stale),
                    (JobStep.state == "queued")
                    & (
                        (JobStep.enqueued_at.is_(None) & (Job.created_at < stale))
                        | (JobStep.enqueued_at < lost_message)
                    ),
                ),
            )
        ).all()
        long_queued = [
            step_id
            for step_id in orphans
            if (step := session.get(JobStep, step_id)).state == "queued" and step.enqueued_at is not None
        ]
        for step_id in orphans:
            step = session.get(JobStep, step_id)
            if step.state == "running" and step.attempts >= settings.max_step_attempts:
                spent.append((step_id, step.job_id))
                continue
            session.execute(
                update(JobStep)
                .where(JobStep.id == step_id, JobStep.state == "running", JobStep.heartbeat_at < stale)
                .values(state="queued")
            )
            add_event(
                session,
                session.get(JobStep, step_id).job_id,
                "log",
                {"level": "warning", "message": f"step {step_id} requeued by {worker_name()}"},
            )
    for step_id, job_id in spent:
        with session_scope() as session:
            lock_job(session, job_id)  # job first, as everywhere, then re-read the step under it
            step = session.get(JobStep, step_id, populate_existing=True)
            if step.state == "running" and _aware(step.heartbeat_at) < stale:
                give_up(session, step, settings.max_step_attempts)
    requeued = [step_id for step_id in orphans if step_id not in {step for step, _job in spent}]
    requeued = [step_id for step_id in requeued if step_id not in waiting_in_queue(long_queued)]
    enqueue_steps(requeued)
    settle_jobs()
    sweep_job_folders(settings)
    collect_if_due(settings)
    return requeued


def waiting_in_queue(step_ids: list[int]) -> set[int]:
    """Of steps sent long ago and still queued, those whose messages are presumably still in the
    queue: all of them while it holds at least as many messages (a backlog behind busy workers,
    which re-sending would only grow, from every worker, every `lost_message_after_s`), none when
    it holds fewer (a Redis that restarted without its data lost them) or cannot be asked."""
    if not step_ids:
        return set()
    try:
        client = redis.Redis.from_url(get_settings().redis_url, socket_timeout=5, socket_connect_timeout=5)
        try:
            waiting = int(client.llen(app.conf.task_default_queue))
        finally:
            client.close()
    except redis.RedisError:
        return set()
    return set(step_ids) if waiting >= len(step_ids) else set()


def sweep_job_folders(settings: Settings) -> list[Path]:
    """Remove the scratch and checkpoint folders of jobs that ended (succeeded, failed, cancelled:
    by a worker, by the API's cancel, or given up after their workers died) once none of their steps
    runs any more, and of jobs deleted with their project; returns what was removed. A step removes
    its own scratch as it ends; this catches what no step was left to remove, and the checkpoints of
    steps that will never run again."""
    roots = [settings.scratch_dir, settings.checkpoint_dir]
    found: dict[int, list[Path]] = {}
    for root in roots:
        with contextlib.suppress(FileNotFoundError):
            for folder in root.iterdir():
                if folder.is_dir() and folder.name.isdigit() and int(folder.name) < 2**31:
                    found.setdefault(int(folder.name), []).append(folder)
    if not found:
        return []
    with session_scope() as session:
        states = dict(session.execute(select(Job.id, Job.state).where(Job.id.in_(found))).all())
        # ended, or gone (its project deleted, which waits for its jobs to end)
        ended = {job_id for job_id in found if states.get(job_id, "succeeded") in FINAL_STATES}
        busy = set(
            session.scalars(
                select(JobStep.job_id).where(JobStep.job_id.in_(ended), JobStep.state == "running")
            ).all()
        )
    removed = []
    for job_id in sorted(ended - busy):
        for folder in found[job_id]:
            shutil.rmtree(names.inside(folder.parent, folder.name), ignore_errors=True)
            removed.append(folder)
    return removed


def settle_jobs() -> None:
    """Finish jobs whose steps all ended but whose own state did not follow (a worker lost between
    the two, or a database from before the job lock): all done → succeeded; nothing running while
    cancelling → cancelled. Looks first without the lock, so that open jobs cost one read per round."""

    def unsettled(session: Session, job: Job) -> bool:
        states = list(session.scalars(select(JobStep.state).where(JobStep.job_id == job.id)))
        if job.state in FINAL_STATES or not states:
            return False
        return all(state == "done" for state in states) or (job.cancel_requested and "running" not in states)

    with session_scope() as session:
        candidates = [
            job.id
            for job in session.scalars(select(Job).where(Job.state.in_(("queued", "running", "cancelling"))))
            if unsettled(session, job)
        ]
    for job_id in candidates:
        with session_scope() as session:
            lock_job(session, job_id)
            job = session.get(Job, job_id)
            if not unsettled(session, job):
                continue
            if job.cancel_requested:
                finish_if_cancelled(session, job)
            else:
                job.steps_done = job.steps_total
                complete(session, job, KINDS[job.kind].fan_out if job.kind in KINDS else True)
