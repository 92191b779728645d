"""The workers' Celery application: the backend's queue configuration (`backend.jobs.queue`) and the
task modules it runs.

This module imports no task: Celery imports the modules in `include` when a worker starts, and they
register their tasks on `app` under the names the backend sends (`backend.jobs.queue.RUN_STEP`), so
the dependency runs one way, tasks → app. The recovery loop starts with each worker
(`worker.tasks.recovery`).
"""

from __future__ import annotations

from celery import Celery

from backend.core.config import get_settings
from backend.jobs.queue import celery_config

settings = get_settings()

app = Celery("facecloning", include=["worker.tasks.jobs", "worker.tasks.spread", "worker.tasks.recovery"])
app.conf.update(celery_config(settings))
