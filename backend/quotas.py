"""Per-user quotas: the bytes a user's projects hold (their uploaded files and their jobs' artifacts)
and the jobs they have queued or running. One user cannot fill the disk or the queue for everyone.

Each decision that adds to a total takes `lock_user` first, in the transaction that then commits the
addition, so two uploads (or two job submissions) arriving together cannot both fit under a limit
that only one of them fits: the write locks the user's row on PostgreSQL and the database on SQLite.
"""

from __future__ import annotations

from sqlalchemy import func, select, update
from sqlalchemy.orm import Session

from backend.core.config import Settings
from backend.jobs.states import UNFINISHED
from backend.models import Artifact, File, Job, Project, User

MIB = 1024 * 1024


class QuotaExceeded(Exception):
    """A request that would take a user past a quota: HTTP `status`, stable `code`, one sentence."""

    def __init__(self, status: int, code: str, detail: str) -> None:
        super().__init__(detail)
        self.status, self.code, self.detail = status, code, detail


def lock_user(session: Session, user_id: int) -> None:
    """Serialize the transactions that add to one user's totals (a no-op write to their row)."""
    session.execute(update(User).where(User.id == user_id).values(name=User.name))


def stored_bytes(session: Session, user_id: int) -> int:
    """Bytes of every file and artifact in the user's projects (each row counts, shared blobs too:
    what a user holds is what they would download)."""
    files = select(func.coalesce(func.sum(File.size_bytes), 0)).join(Project, Project.id == File.project_id)
    artifacts = (
        select(func.coalesce(func.sum(Artifact.size_bytes), 0))
        .join(Job, Job.id == Artifact.job_id)
        .join(Project, Project.id == Job.project_id)
    )
    return int(session.scalar(files.where(Project.owner_id == user_id)) or 0) + int(
        session.scalar(artifacts.where(Project.owner_id == user_id)) or 0
    )


def unfinished_jobs(session: Session, user_id: int) -> int:
    """The user's jobs that are queued, running or being cancelled."""
    query = (
        select(func.count())
        .select_from(Job)
        .join(Project, Project.id == Job.project_id)
        .where(Project.owner_id == user_id, Job.state.in_(UNFINISHED))
    )
    return int(session.scalar(query) or 0)


def _mib(size_bytes: int) -> str:
    return f"{size_bytes / MIB:.1f} MiB"


def upload_room(session: Session, settings: Settings, user_id: int) -> int:
    """The bytes the user may still upload (0 or more)."""
    return max(0, settings.max_user_stored_bytes - stored_bytes(session, user_id))


def check_upload(session: Session, settings: Settings, user_id: int, size_bytes: int) -> None:
    """Refuse an upload of `size_bytes` that would take the user past their stored-bytes quota."""
    used = stored_bytes(session, user_id)
    if used + size_bytes > settings.max_user_stored_bytes:
        raise QuotaExceeded(
            413,
            "quota_exceeded",
            f"an upload of {_mib(size_bytes)} would exceed your storage quota: "
            f"{_mib(used)} of {_mib(settings.max_user_stored_bytes)} used (delete files or projects)",
        )


def check_new_job(session: Session, settings: Settings, user_id: int) -> None:
    """Refuse a job from a user at their unfinished-jobs quota, or whose stored bytes (their jobs'
    artifacts included) already reach their storage quota."""
    running = unfinished_jobs(session, user_id)
    if running >= settings.max_user_unfinished_jobs:
        raise QuotaExceeded(
            429,
            "too_many_jobs",
            f"you have {running} queued or running jobs, the most allowed at once; "
            "submit this one when one of them has ended (or cancel one)",
        )
    used = stored_bytes(session, user_id)
    if used >= settings.max_user_stored_bytes:
        raise QuotaExceeded(
            413,
            "quota_exceeded",
            f"your files and results fill your storage quota ({_mib(used)} of "
            f"{_mib(settings.max_user_stored_bytes)}): delete files or projects before starting a job",
        )
