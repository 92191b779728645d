"""Database operations shared by routes and the admin CLI (users, tokens, paging, job creation)."""

from __future__ import annotations

from collections.abc import Callable, Iterable
from typing import Any

from fastapi import Response
from sqlalchemy import Select, delete, func, select, update
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from backend.core.config import Settings
from backend.core.security import hash_token, new_token
from backend.jobs.states import JobState
from backend.models import ApiToken, Artifact, Blob, File, Job, JobEvent, JobStep, User


class NameTaken(Exception):
    pass


def create_user(session: Session, settings: Settings, name: str, is_admin: bool = False) -> tuple[User, str]:
    """A new user and their first token (returned in clear, once). Commits."""
    if session.scalar(select(User).where(User.name == name)) is not None:
        raise NameTaken(f"user {name!r} already exists")
    user = User(name=name, is_admin=is_admin)
    session.add(user)
    session.flush()
    token = create_token(session, settings, user)[1]
    session.commit()
    return user, token


def create_token(session: Session, settings: Settings, user: User) -> tuple[ApiToken, str]:
    token = new_token()
    row = ApiToken(user_id=user.id, token_hash=hash_token(token, settings.secret_key))
    session.add(row)
    session.flush()
    return row, token


def revoke_tokens(session: Session, user_id: int, token_id: int | None = None) -> int:
    """Revoke one of a user's tokens (token_id) or all of them; returns how many were live."""
    query = update(ApiToken).where(ApiToken.user_id == user_id, ApiToken.revoked.is_(False))
    if token_id is not None:
        query = query.where(ApiToken.id == token_id)
    count = session.execute(query.values(revoked=True)).rowcount
    session.commit()
    return int(count)


def paged(session: Session, query: Select[Any], limit: int, offset: int, response: Response) -> list[Any]:
    """One page of `query`, with the total in `X-Total-Count`. The total rides along each row as a
    window count, so a page is one query; only a page past the end needs a separate count."""
    rows = session.execute(query.add_columns(func.count().over()).limit(limit).offset(offset)).all()
    if rows:
        total = rows[0][-1]
    else:
        total = session.scalar(select(func.count()).select_from(query.order_by(None).subquery()))
    response.headers["X-Total-Count"] = str(total)
    return [row[0] for row in rows]


def create_job(
    session: Session,
    project_id: int,
    kind: str,
    params: dict[str, Any],
    steps: list[tuple[str, dict[str, Any]]],
) -> tuple[Job, list[int]]:
    """The job row and its step rows, committed (the work is enqueued only after this)."""
    job = Job(project_id=project_id, kind=kind, params=params, state=JobState.QUEUED, steps_total=len(steps))
    session.add(job)
    session.flush()
    rows = [JobStep(job_id=job.id, key=key, args=args) for key, args in steps]
    session.add_all(rows)
    session.add(JobEvent(job_id=job.id, kind="state", data={"state": JobState.QUEUED}))
    session.commit()
    return job, [row.id for row in rows]


def ensure_blob(session: Session, sha256: str, size_bytes: int) -> None:
    """Record a stored blob; a concurrent writer of the same content is not an error. The row is
    written even when it exists, so that it stays locked until the caller commits the row that
    references it: `forget_blobs` cannot delete it in between."""
    values = {"sha256": sha256, "size_bytes": size_bytes}
    if session.get_bind().dialect.name == "postgresql":
        from sqlalchemy.dialects.postgresql import insert
    else:
        from sqlalchemy.dialects.sqlite import insert
    statement = insert(Blob).values(**values)
    session.execute(
        statement.on_conflict_do_update(
            index_elements=["sha256"], set_={"size_bytes": statement.excluded.size_bytes}
        )
    )


def forget_blobs(session: Session, digests: Iterable[str], exists: Callable[[str], bool]) -> list[str]:
    """Delete the rows of blobs whose files garbage collection removed, unless one came back (a
    commit put its copy in place: `exists`) or a row references it now; returns those deleted.
    Commits. A row an upload is committing a reference to is locked by its `ensure_blob`: the
    delete waits for it, and then fails on the reference, which keeps the row."""
    forgotten = []
    for digest in digests:
        if exists(digest):
            continue
        try:
            with session.begin_nested():
                deleted = session.execute(
                    delete(Blob).where(
                        Blob.sha256 == digest,
                        ~select(File.id).where(File.sha256 == digest).exists(),
                        ~select(Artifact.id).where(Artifact.sha256 == digest).exists(),
                    )
                ).rowcount
        except IntegrityError:  # referenced after all
            continue
        if deleted:
            forgotten.append(digest)
    session.commit()
    return forgotten
