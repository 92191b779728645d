"""The Celery application: Redis broker, settings for long, idempotent jobs, and the recovery loop.

Every task here is idempotent on its job step id, which is what makes `acks_late` +
`task_reject_on_worker_lost` + prefetch 1 safe: a message may be delivered twice (after a worker loss or
a Redis restart) and the second delivery finds the step claimed or done and does nothing. Redis only
redelivers an unacknowledged message after `visibility_timeout`, which must exceed the longest job, so a
SIGKILLed worker's step would wait hours; instead each live worker runs a recovery loop that requeues
steps whose database heartbeat went silent (see `worker.tasks.jobs.recover`).
"""

from __future__ import annotations

import threading

from celery import Celery
from celery.signals import worker_ready, worker_shutdown

from backend.core.config import get_settings

settings = get_settings()

app = Celery("facecloning", include=["worker.tasks.jobs", "worker.tasks.spread"])
app.conf.update(
    broker_url=settings.redis_url,
    broker_connection_retry_on_startup=True,
    broker_transport_options={"visibility_timeout": settings.visibility_timeout_s},
    task_serializer="json",
    accept_content=["json"],
    task_ignore_result=True,  # results live in the database; Redis carries only ids
    task_acks_late=True,
    task_reject_on_worker_lost=True,
    worker_prefetch_multiplier=1,
    worker_cancel_long_running_tasks_on_connection_loss=False,
    task_default_queue="facecloning",
    worker_hijack_root_logger=False,
)

_stop = threading.Event()


def _recovery_loop() -> None:
    from worker.tasks.jobs import recover

    while not _stop.is_set():
        try:
            recover()
        except Exception as error:  # the database or Redis may be briefly away; try again next round
            print(f"facecloning recovery: {type(error).__name__}: {error}", flush=True)
        _stop.wait(settings.recovery_interval_s)


@worker_ready.connect
def _start_recovery(**_kwargs: object) -> None:
    threading.Thread(target=_recovery_loop, name="facecloning-recovery", daemon=True).start()


@worker_shutdown.connect
def _stop_recovery(**_kwargs: object) -> None:
    _stop.set()
