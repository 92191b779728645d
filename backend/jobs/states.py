"""The states a job and its steps go through: the one place that names them.

A job is `queued` until a worker claims its first step, `running` until its last step ends, and then
`succeeded`, `failed` or `cancelled`; a cancel request makes an unfinished job `cancelling` until no
step of it runs any more. A step is `queued`, `running` (claimed by one worker), then `done`, `failed`
or `cancelled`; a step whose worker went silent goes back to `queued`.
"""

from __future__ import annotations

from enum import StrEnum


class JobState(StrEnum):
    QUEUED = "queued"
    RUNNING = "running"
    CANCELLING = "cancelling"
    SUCCEEDED = "succeeded"
    FAILED = "failed"
    CANCELLED = "cancelled"


class StepState(StrEnum):
    QUEUED = "queued"
    RUNNING = "running"
    DONE = "done"
    FAILED = "failed"
    CANCELLED = "cancelled"


FINAL = (JobState.SUCCEEDED, JobState.FAILED, JobState.CANCELLED)
UNFINISHED = (JobState.QUEUED, JobState.RUNNING, JobState.CANCELLING)
