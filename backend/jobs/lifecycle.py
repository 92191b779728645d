"""The job lifecycle: submission, every transition of a job and of its steps, cancellation, recovery.

A job is a set of steps (one per pose for fan-out kinds). A worker `claim`s a step with a conditional
UPDATE, so that of two deliveries of the same message only one runs; while it runs, its heartbeat
(`beat`) keeps the claim fresh and learns of a cancel request. Its outputs are recorded (artifacts +
step state) by `finish_step` in one transaction that succeeds only if that worker still owns the step,
so a step's artifacts are never duplicated. Finished steps are never rerun: they are the per-pose
checkpoints. The last step to finish completes the job. The per-pose join is done in the database
rather than with a Celery chord, whose counter lives in Redis and does not survive a lost worker or
a Redis restart.

Every transaction that decides a job's fate takes the job's row first (`lock_job`). The API's routes
(submit, cancel) and the workers' tasks (claim, progress, finish, fail, recover) both call in here;
steps reach the workers through a `StepQueue`, by task name.
"""

from __future__ import annotations

import logging
import re
import uuid
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from typing import Any

from sqlalchemy import delete, func, or_, select, update
from sqlalchemy.orm import Session

from backend import crud, names, quotas
from backend.core.config import Settings, get_settings
from backend.db import session_scope
from backend.jobs.kinds import KINDS, EngineUnavailable, JobKind, Params
from backend.jobs.queue import StepMessage, StepQueue
from backend.jobs.states import FINAL, UNFINISHED, JobState, StepState
from backend.models import Artifact, File, Job, JobEvent, JobStep
from worker.engine.errors import InputError
from worker.engine.progress import Progress

logger = logging.getLogger(__name__)


class JobRefused(Exception):
    """A submission or cancel the lifecycle refuses: HTTP `status`, stable `code`, one sentence."""

    def __init__(self, status: int, code: str, detail: str) -> None:
        super().__init__(detail)
        self.status, self.code, self.detail = status, code, detail


def now() -> datetime:
    return datetime.now(UTC)


def _aware(moment: datetime | None) -> datetime:
    if moment is None:
        return datetime.min.replace(tzinfo=UTC)
    return moment if moment.tzinfo else moment.replace(tzinfo=UTC)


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


# --- submission and cancellation (the API's side) -------------------------------------------------


def _invalid(detail: str) -> JobRefused:
    return JobRefused(422, "validation_error", detail)


def plan_job(
    session: Session, settings: Settings, project_id: int, kind_name: str, raw_params: dict[str, Any]
) -> tuple[JobKind, Params, list[tuple[str, dict[str, Any]]]]:
    """The kind, validated parameters and steps of a job of `kind_name` in project `project_id`;
    raises `JobRefused` for one that may not run (an unknown kind, a kind whose engine is missing,
    bad parameters, input files or a source job that are not the project's or not of the right kind,
    too many steps). Reads only."""
    kind = KINDS.get(kind_name)
    if kind is None:
        raise _invalid(f"unknown job kind {kind_name!r}; one of {sorted(KINDS)}")
    try:
        kind.load()
    except EngineUnavailable as error:
        raise JobRefused(409, "engine_unavailable", str(error)) from error
    try:
        params = kind.validate(raw_params)
    except InputError as error:
        raise _invalid(str(error)) from error
    meta: dict[int, dict[str, Any]] = {}
    for file_id, file_kind in kind.file_ids(params).items():
        row = session.get(File, file_id)
        if row is None or row.project_id != project_id:
            raise _invalid(f"file {file_id} is not a file of project {project_id}")
        if row.kind != file_kind:
            raise _invalid(f"file {file_id} is a {row.kind} file; {kind_name} needs a {file_kind} file there")
        meta[file_id] = row.meta
    source_job = kind.source_job(params)
    if source_job is not None:
        source = session.get(Job, source_job)
        if source is None or source.project_id != project_id or source.state != JobState.SUCCEEDED:
            raise _invalid(f"{kind.source_field} {source_job} is not a succeeded job of project {project_id}")
        if source.kind not in kind.source_kinds:
            raise _invalid(
                f"{kind.source_field} {source_job} is a {source.kind} job; {kind.name} reads the results "
                f"of {' or '.join(kind.source_kinds)} jobs"
            )
    try:
        steps = kind.plan(params, meta)
    except InputError as error:
        raise _invalid(str(error)) from error
    if len(steps) > settings.max_job_steps:
        raise _invalid(
            f"{kind.name}: {len(steps)} steps (poses) in one job; at most {settings.max_job_steps} allowed"
        )
    for key, _args in steps:  # a key names the step's folders on the workers
        if not names.is_key(key):
            raise _invalid(f"{kind.name}: step name {key!r} must be {names.KEY_RULE}")
    return kind, params, steps


def submit_job(
    session: Session,
    settings: Settings,
    user_id: int,
    project_id: int,
    kind_name: str,
    raw_params: dict[str, Any],
    queue: StepQueue,
) -> Job:
    """Plan a job of `kind_name` in the user's project (`plan_job`), record it and its steps within the
    user's quota (committed), then send them; raises `JobRefused` for a job that may not run. A queue
    that is away does not refuse the job: the workers' recovery sends it later."""
    kind, params, steps = plan_job(session, settings, project_id, kind_name, raw_params)
    quotas.lock_user(session, user_id)  # held until the job's row is committed
    try:
        quotas.check_new_job(session, settings, user_id)
    except quotas.QuotaExceeded as error:
        session.rollback()
        raise JobRefused(error.status, error.code, error.detail) from error
    job, step_ids = crud.create_job(session, project_id, kind.name, params.model_dump(mode="json"), steps)
    try:
        enqueue_steps(step_ids, queue)
    except Exception as error:  # Redis away: the job is recorded; the workers' recovery loop sends it later
        add_event(
            session,
            job.id,
            "log",
            {
                "level": "warning",
                "message": f"queue unavailable ({error}); "
                "the job will be sent when a worker's recovery loop runs",
            },
        )
        session.commit()
    return job


def cancel_job(session: Session, job_id: int, who: str, queue: StepQueue) -> Job:
    """Ask job `job_id` to stop (committed); `JobRefused` (409) when it already ended. Running steps
    stop at their next progress callback (cooperative); queued ones are revoked so no worker picks
    them up, and a step that starts anyway sees `cancel_requested` when it claims."""
    lock_job(session, job_id)
    job = session.get(Job, job_id, populate_existing=True)
    if job.state in FINAL:
        raise JobRefused(409, "conflict", f"job {job_id} already {job.state}")
    job.cancel_requested = True
    session.execute(
        update(Job).where(Job.id == job_id, Job.state.not_in(FINAL)).values(state=JobState.CANCELLING)
    )
    session.refresh(job)
    add_event(session, job_id, "log", {"level": "info", "message": f"cancel requested by {who}"})
    waiting = list(
        session.scalars(
            select(JobStep.task_id).where(JobStep.job_id == job_id, JobStep.state == StepState.QUEUED)
        )
    )
    finish_if_cancelled(session, job)
    session.commit()
    if waiting:
        try:
            queue.revoke([task_id for task_id in waiting if task_id])
        except Exception:  # Redis away: claims still see `cancel_requested`, revoking only saves a start
            pass
    return job


def time_limits(settings: Settings, kind: str | None) -> tuple[float, float]:
    """Celery's per-message soft and hard time limits (s) for a step of job kind `kind`."""
    soft = settings.time_limit_s(kind or "")
    return soft, soft + settings.time_limit_grace_s


def enqueue_steps(step_ids: list[int], queue: StepQueue) -> None:
    """Send one message per step (after the rows describing them are committed)."""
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
        queue.send(
            [
                StepMessage(step_id, task_id, *time_limits(settings, kinds.get(step_id)))
                for step_id, task_id in task_ids.items()
            ]
        )
    except Exception:
        # Not sent: mark the steps unsent, so the next recovery round sends them.
        with session_scope() as session:
            session.execute(update(JobStep).where(JobStep.id.in_(step_ids)).values(enqueued_at=None))
        raise


# --- a step on a worker ---------------------------------------------------------------------------


@dataclass(frozen=True)
class StepClaim:
    """A step as one worker holds it: which attempt, by whom. Every write of the step's outcome is
    conditional on it, so an attempt that lost its step (to recovery, after a silent heartbeat)
    cannot overwrite the new owner's."""

    step_id: int
    job_id: int
    key: str
    attempt: int
    worker: str

    def still_ours(self) -> tuple[Any, ...]:
        """The conditions under which the step row is still this claim's: the same attempt, by this
        worker, still running (a recovered or cancelled step is someone else's)."""
        return (
            JobStep.id == self.step_id,
            JobStep.attempts == self.attempt,
            JobStep.worker == self.worker,
            JobStep.state == StepState.RUNNING,
        )


def claim(step_id: int, worker: str) -> StepClaim | None:
    """Take the step for `worker` if it is queued or its owner went silent; None when someone else
    has it, or it ran out of attempts (then failed), or its job is being cancelled."""
    settings = get_settings()
    stale = now() - timedelta(seconds=settings.stale_after_s)
    with session_scope() as session:
        job_id = session.scalar(select(JobStep.job_id).where(JobStep.id == step_id))
        if job_id is None:
            return None
        lock_job(session, job_id)
        spent = session.get(JobStep, step_id)
        if spent.attempts >= settings.max_step_attempts and (
            spent.state == StepState.QUEUED
            or (spent.state == StepState.RUNNING and _aware(spent.heartbeat_at) < stale)
        ):
            give_up(session, spent, settings.max_step_attempts)
            return None
        claimed = session.execute(
            update(JobStep)
            .where(
                JobStep.id == step_id,
                or_(
                    JobStep.state == StepState.QUEUED,
                    (JobStep.state == StepState.RUNNING) & (JobStep.heartbeat_at < stale),
                ),
            )
            .values(
                state=StepState.RUNNING,
                worker=worker,
                heartbeat_at=now(),
                attempts=JobStep.attempts + 1,
                started_at=func.coalesce(JobStep.started_at, now()),
            )
        ).rowcount
        if not claimed:
            return None
        step = session.get(JobStep, step_id)
        job = session.get(Job, step.job_id)
        if job.cancel_requested or job.state in FINAL:
            step.state = StepState.CANCELLED
            finish_if_cancelled(session, job)
            return None
        if job.state == JobState.QUEUED:
            job.state, job.started_at = JobState.RUNNING, job.started_at or now()
            add_event(session, job.id, "state", {"state": JobState.RUNNING})
        job.attempts = max(job.attempts, step.attempts)
        add_event(
            session,
            job.id,
            "log",
            {"level": "info", "message": f"step {step.key} attempt {step.attempts} on {worker}"},
            step=step.key,
        )
        return StepClaim(step_id, step.job_id, step.key, step.attempts, worker)


def beat(held: StepClaim) -> tuple[bool, bool]:
    """Refresh the step's heartbeat; returns (still ours, should stop): a job cancelled, or failed in
    another step, need not be computed any further."""
    with session_scope() as session:
        owned = session.execute(update(JobStep).where(*held.still_ours()).values(heartbeat_at=now())).rowcount
        job = session.get(Job, held.job_id)
        return bool(owned), bool(job.cancel_requested or job.state in FINAL)


def record_progress(held: StepClaim, progress: Progress, keep_progress_events: int | None = None) -> None:
    """Mirror the engine's progress into the job row and a progress event; with `keep_progress_events`,
    also drop the job's older progress events past that many."""
    with session_scope() as session:
        job = session.get(Job, held.job_id)
        fraction = job.steps_done
        if progress.total:
            fraction += min(1.0, progress.iteration / progress.total)
        fraction /= max(1, job.steps_total)
        eta_s = None
        if job.started_at is not None and fraction > 0:
            eta_s = (now() - _aware(job.started_at)).total_seconds() * (1 - fraction) / fraction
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
            "step": held.key,
        }
        session.execute(update(Job).where(Job.id == held.job_id).values(**fields))
        add_event(
            session,
            held.job_id,
            "progress",
            {**fields, "steps_done": job.steps_done, "steps_total": job.steps_total},
            step=held.key,
        )
        if keep_progress_events is not None:
            prune_progress(session, held.job_id, keep_progress_events)


def _float(value: Any) -> float | None:
    return None if value is None else float(value)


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


def finish_step(
    held: StepClaim, stored: list[tuple[str, str, int, str]], fan_out: bool, summary: dict[str, Any]
) -> bool:
    """Record the step done with its outputs `stored` (name, sha256, size in bytes, content type, the
    blobs already in storage), and complete the job if it was the last; all in one transaction, and
    only if the step is still ours (False otherwise)."""
    with session_scope() as session:
        lock_job(session, held.job_id)
        owned = session.execute(
            update(JobStep)
            .where(*held.still_ours())
            .values(state=StepState.DONE, summary=summary, finished_at=now())
        ).rowcount
        if not owned:
            session.rollback()
            return False
        for name, sha256, size, content_type in stored:
            crud.ensure_blob(session, sha256, size)
            existing = session.scalar(
                select(Artifact).where(Artifact.job_id == held.job_id, Artifact.name == name)
            )
            if existing is not None:
                session.delete(existing)
                session.flush()
            session.add(
                Artifact(
                    job_id=held.job_id, name=name, sha256=sha256, size_bytes=size, content_type=content_type
                )
            )
        done = session.scalar(
            select(func.count()).where(JobStep.job_id == held.job_id, JobStep.state == StepState.DONE)
        )
        job = session.get(Job, held.job_id)
        job.steps_done = done
        add_event(
            session, held.job_id, "log", {"level": "info", "message": f"step {held.key} done"}, step=held.key
        )
        if done == job.steps_total and job.state not in FINAL:
            complete(session, job, fan_out)
    return True


def complete(session: Session, job: Job, fan_out: bool) -> None:
    steps = session.scalars(select(JobStep).where(JobStep.job_id == job.id).order_by(JobStep.id)).all()
    job.summary = {"poses": {s.key: s.summary for s in steps}} if fan_out else (steps[0].summary or {})
    job.state, job.finished_at, job.stage, job.eta_s = JobState.SUCCEEDED, now(), "done", 0.0
    add_event(session, job.id, "state", {"state": JobState.SUCCEEDED})


def cancel_step(held: StepClaim) -> None:
    """The step stopped on a cancel request: mark it cancelled, and the job once nothing else runs."""
    with session_scope() as session:
        lock_job(session, held.job_id)
        session.execute(
            update(JobStep)
            .where(JobStep.id == held.step_id, JobStep.attempts == held.attempt)
            .values(state=StepState.CANCELLED, finished_at=now())
        )
        finish_if_cancelled(session, session.get(Job, held.job_id))


def finish_if_cancelled(session: Session, job: Job) -> None:
    running = session.scalar(
        select(func.count()).where(JobStep.job_id == job.id, JobStep.state == StepState.RUNNING)
    )
    if running == 0 and job.state not in FINAL:
        session.execute(
            update(JobStep)
            .where(JobStep.job_id == job.id, JobStep.state == StepState.QUEUED)
            .values(state=StepState.CANCELLED)
        )
        job.state, job.finished_at, job.stage = JobState.CANCELLED, now(), "cancelled"
        add_event(session, job.id, "state", {"state": JobState.CANCELLED})


def requeue_step(held: StepClaim) -> None:
    """Put the step back in the queue after a passing fault (the database or Redis briefly away)."""
    with session_scope() as session:
        session.execute(
            update(JobStep)
            .where(JobStep.id == held.step_id, JobStep.attempts == held.attempt)
            .values(state=StepState.QUEUED, enqueued_at=now())
        )


def requeue_disk_full(held: StepClaim) -> bool:
    """Put a step that found the disk full back in the queue, as if this attempt had not been made
    (it says nothing about the step); False when the step is no longer ours."""
    with session_scope() as session:
        lock_job(session, held.job_id)
        owned = session.execute(
            update(JobStep)
            .where(*held.still_ours())
            .values(state=StepState.QUEUED, enqueued_at=now(), attempts=JobStep.attempts - 1)
        ).rowcount
        if owned:
            add_event(
                session,
                held.job_id,
                "log",
                {"level": "warning", "message": f"no space left on {held.worker}'s disk; retrying"},
                step=held.key,
            )
    return bool(owned)


# An absolute path (two or more parts, not inside a word or a number like 10/20): users see its name.
ABSOLUTE_PATH = re.compile(r"(?<![\w.:/])/(?:[\w.+@-]+/)+([\w.+@-]+)")


def public_text(text: str) -> str:
    """`text` with every absolute path cut to its last part: a job's error is shown to its user, who
    need not learn the worker's folders (or that a path exists on the server)."""
    return ABSOLUTE_PATH.sub(r"\1", text)


def fail_job(
    job_id: int, step_key: str, attempt: int, message: str, log: str | None = None, *, worker: str
) -> bool:
    """Fail the step (and with it the job) if this attempt, on `worker`, still owns it; False when
    another worker took the step over meanwhile, whose result then decides. `message` is shown to the
    job's user (absolute paths cut to names); `log` (a traceback) goes to this process's own log only,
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
                JobStep.state == StepState.RUNNING,
                JobStep.worker == worker,
            )
            .values(state=StepState.FAILED, error=message, finished_at=now())
        ).rowcount
        if not owned:
            return False
        if log:
            reference = f"job {job_id} step {step_key} attempt {attempt}"
            logger.error("%s failed: %s\n%s", reference, message, log)
            where = f"details in the log of worker {worker} ({reference})"
            add_event(session, job_id, "log", {"level": "error", "message": where}, step=step_key)
        _fail(session, session.get(Job, job_id), message)
    return True


def _fail(session: Session, job: Job, message: str) -> None:
    if job.state not in FINAL:
        job.state, job.error, job.finished_at, job.stage = JobState.FAILED, message, now(), "failed"
        session.execute(
            update(JobStep)
            .where(JobStep.job_id == job.id, JobStep.state == StepState.QUEUED)
            .values(state=StepState.CANCELLED)
        )
        add_event(session, job.id, "state", {"state": JobState.FAILED, "error": message})


def give_up(session: Session, step: JobStep, limit: int) -> None:
    """Fail a step that used up its attempts without a result, and its job (the job is locked)."""
    message = (
        f"{step.key}: gave up after {step.attempts} attempts (at most {limit}); each ended without a "
        f"result: its worker was lost (killed, out of memory, or past its hard time limit)"
    )
    step.state, step.error, step.finished_at = StepState.FAILED, message, now()
    add_event(session, step.job_id, "log", {"level": "error", "message": message}, step=step.key)
    _fail(session, session.get(Job, step.job_id), message)


# --- recovery (run by every live worker, every few seconds) ---------------------------------------


def recover_lost_steps(queue: StepQueue, by: str) -> list[int]:
    """Requeue steps whose worker went silent, and steps whose message was lost; fail those lost on
    their last attempt. `by` names who recovers them in the job's log. Returns the requeued ids."""
    settings = get_settings()
    stale = now() - timedelta(seconds=settings.stale_after_s)
    lost_message = now() - timedelta(seconds=settings.lost_message_after_s)
    spent: list[tuple[int, int]] = []  # (step, job): lost on their last attempt
    with session_scope() as session:
        orphans = session.scalars(
            select(JobStep.id)
            .join(Job, Job.id == JobStep.job_id)
            .where(
                Job.state.not_in(FINAL),
                or_(
                    (JobStep.state == StepState.RUNNING) & (JobStep.heartbeat_at < stale),
                    (JobStep.state == StepState.QUEUED)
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
            if (step := session.get(JobStep, step_id)).state == StepState.QUEUED
            and step.enqueued_at is not None
        ]
        for step_id in orphans:
            step = session.get(JobStep, step_id)
            if step.state == StepState.RUNNING and step.attempts >= settings.max_step_attempts:
                spent.append((step_id, step.job_id))
                continue
            session.execute(
                update(JobStep)
                .where(
                    JobStep.id == step_id, JobStep.state == StepState.RUNNING, JobStep.heartbeat_at < stale
                )
                .values(state=StepState.QUEUED)
            )
            add_event(
                session,
                session.get(JobStep, step_id).job_id,
                "log",
                {"level": "warning", "message": f"step {step_id} requeued by {by}"},
            )
    for step_id, job_id in spent:
        with session_scope() as session:
            lock_job(session, job_id)  # job first, as everywhere, then re-read the step under it
            step = session.get(JobStep, step_id, populate_existing=True)
            if step.state == StepState.RUNNING and _aware(step.heartbeat_at) < stale:
                give_up(session, step, settings.max_step_attempts)
    requeued = [step_id for step_id in orphans if step_id not in {step for step, _job in spent}]
    requeued = [step_id for step_id in requeued if step_id not in waiting_in_queue(long_queued, queue)]
    enqueue_steps(requeued, queue)
    return requeued


def waiting_in_queue(step_ids: list[int], queue: StepQueue) -> set[int]:
    """Of steps sent long ago and still queued, those whose messages are presumably still in the
    queue: all of them while it holds at least as many messages (a backlog behind busy workers,
    which re-sending would only grow, from every worker, every `lost_message_after_s`), none when
    it holds fewer (a Redis that restarted without its data lost them) or cannot be asked."""
    if not step_ids:
        return set()
    try:
        waiting = queue.waiting()
    except Exception:
        return set()
    return set(step_ids) if waiting >= len(step_ids) else set()


def settle_jobs() -> None:
    """Finish jobs whose steps all ended but whose own state did not follow (a worker lost between
    the two, or a database from before the job lock): all done → succeeded; nothing running while
    cancelling → cancelled. Looks first without the lock, so that open jobs cost one read per round."""

    def unsettled(session: Session, job: Job) -> bool:
        states = list(session.scalars(select(JobStep.state).where(JobStep.job_id == job.id)))
        if job.state in FINAL or not states:
            return False
        return all(state == StepState.DONE for state in states) or (
            job.cancel_requested and StepState.RUNNING not in states
        )

    with session_scope() as session:
        candidates = [
            job.id
            for job in session.scalars(select(Job).where(Job.state.in_(UNFINISHED)))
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
