"""The job queue as the job lifecycle sees it: send a step's message to the workers, revoke messages
still waiting, count what waits.

Messages name their task (`RUN_STEP`) rather than import it (Celery's `send_task`), so the API never
imports the workers' code; the workers register their tasks under these names, on a Celery app
configured by the same `celery_config`. Only ids travel: a step's id, and the message's task id that
its row records. `StepQueue` is the interface the lifecycle needs; `CeleryQueue` its one
implementation, over Redis.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import Any, Protocol

import redis
from celery import Celery

from backend.core.config import Settings, get_settings

RUN_STEP = "facecloning.run_step"
QUEUE = "facecloning"


def celery_config(settings: Settings) -> dict[str, Any]:
    """The Celery settings of the API's sender and of the workers: one broker, one queue, JSON only.

    Every task is idempotent on its job step id, which is what makes `acks_late` +
    `task_reject_on_worker_lost` + prefetch 1 safe: a message may be delivered twice (after a worker
    loss or a Redis restart) and the second delivery finds the step claimed or done and does nothing.
    Redis only redelivers an unacknowledged message after `visibility_timeout`, which must exceed the
    longest job; lost work is recovered earlier, from the database heartbeats (`recover_lost_steps`).
    """
    return {
        "broker_url": settings.redis_url,
        "broker_connection_retry_on_startup": True,
        "broker_transport_options": {"visibility_timeout": settings.visibility_timeout_s},
        "task_serializer": "json",
        "accept_content": ["json"],
        "task_ignore_result": True,  # results live in the database; Redis carries only ids
        "task_acks_late": True,
        "task_reject_on_worker_lost": True,
        "worker_prefetch_multiplier": 1,
        "worker_cancel_long_running_tasks_on_connection_loss": False,
        "task_default_queue": QUEUE,
        "worker_hijack_root_logger": False,
    }


@dataclass(frozen=True)
class StepMessage:
    """One step's message: the step to run, the message's id, Celery's soft and hard time limits."""

    step_id: int
    task_id: str
    soft_time_limit_s: float
    time_limit_s: float


class StepQueue(Protocol):
    def send(self, messages: list[StepMessage]) -> None:
        """Send every message, or raise (some may have been sent: duplicates are harmless)."""

    def revoke(self, task_ids: list[str]) -> None:
        """Ask the workers to drop these messages unstarted (advisory: claims decide)."""

    def waiting(self) -> int:
        """Messages waiting in the queue; raises `redis.RedisError` when it cannot be asked."""


class CeleryQueue:
    """`StepQueue` over Celery and Redis. `app` is the workers' own app inside a worker; by default a
    sender-only app (no tasks, not made Celery's current app) with the workers' configuration."""

    def __init__(self, app: Celery | None = None, settings: Settings | None = None) -> None:
        self.settings = settings or get_settings()
        if app is None:
            app = Celery("facecloning", set_as_current=False)
            app.conf.update(celery_config(self.settings))
        self.app = app

    def send(self, messages: list[StepMessage]) -> None:
        with self.app.producer_or_acquire() as producer:
            for message in messages:
                self.app.send_task(
                    RUN_STEP,
                    args=[message.step_id],
                    task_id=message.task_id,
                    soft_time_limit=message.soft_time_limit_s,
                    time_limit=message.time_limit_s,
                    producer=producer,
                )

    def revoke(self, task_ids: list[str]) -> None:
        self.app.control.revoke(task_ids)

    def waiting(self) -> int:
        client = redis.Redis.from_url(self.settings.redis_url, socket_timeout=5, socket_connect_timeout=5)
        try:
            return int(client.llen(self.app.conf.task_default_queue))
        finally:
            client.close()


@lru_cache
def get_queue() -> StepQueue:
    """The API process's queue (created on first use: importing the API connects to nothing)."""
    return CeleryQueue()
