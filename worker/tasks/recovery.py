"""The recovery loop: every live worker, every few seconds, requeues the steps of workers that went
silent (and messages Redis lost), finishes jobs whose steps all ended, removes the folders of ended
jobs and collects unreferenced blobs when due.

Redis only redelivers an unacknowledged message after `visibility_timeout`, which must exceed the
longest job, so a SIGKILLed worker's step would wait hours; instead the database heartbeats show
which steps lost their worker (`backend.jobs.lifecycle.recover_lost_steps`).
"""

from __future__ import annotations

import contextlib
import shutil
import threading
from pathlib import Path

from celery.signals import worker_ready, worker_shutdown
from sqlalchemy import select

from backend import names
from backend.blob_gc import collect_if_due
from backend.core.config import Settings, get_settings
from backend.db import session_scope
from backend.jobs import lifecycle
from backend.jobs.queue import CeleryQueue
from backend.jobs.states import FINAL, JobState, StepState
from backend.models import Job, JobStep
from worker.celery_app import app
from worker.tasks.jobs import worker_name

_queue: CeleryQueue | None = None


def queue() -> CeleryQueue:
    """The queue this worker sends recovered steps on: its own Celery app."""
    global _queue
    if _queue is None:
        _queue = CeleryQueue(app)
    return _queue


def recover() -> list[int]:
    """One round of the recovery loop: requeue lost steps (returns their ids), finish jobs whose steps
    all ended, remove ended jobs' folders, collect unreferenced blobs when due."""
    settings = get_settings()
    requeued = lifecycle.recover_lost_steps(queue(), worker_name())
    lifecycle.settle_jobs()
    sweep_job_folders(settings)
    collect_if_due(settings)
    return requeued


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
        ended = {job_id for job_id in found if states.get(job_id, JobState.SUCCEEDED) in FINAL}
        busy = set(
            session.scalars(
                select(JobStep.job_id).where(JobStep.job_id.in_(ended), JobStep.state == StepState.RUNNING)
            ).all()
        )
    removed = []
    for job_id in sorted(ended - busy):
        for folder in found[job_id]:
            shutil.rmtree(names.inside(folder.parent, folder.name), ignore_errors=True)
            removed.append(folder)
    return removed


_stop = threading.Event()


def _recovery_loop() -> None:
    while not _stop.is_set():
        try:
            recover()
        except Exception as error:  # the database or Redis may be briefly away; try again next round
            print(f"facecloning recovery: {type(error).__name__}: {error}", flush=True)
        _stop.wait(get_settings().recovery_interval_s)


@worker_ready.connect
def _start_recovery(**_kwargs: object) -> None:
    threading.Thread(target=_recovery_loop, name="facecloning-recovery", daemon=True).start()


@worker_shutdown.connect
def _stop_recovery(**_kwargs: object) -> None:
    _stop.set()
