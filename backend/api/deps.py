"""Typed FastAPI dependencies: the settings, a database session per request, the calling user.

`CurrentUser` reads `Authorization: Bearer <token>`; `StreamUser` also accepts `?access_token=` for the
SSE stream, because a browser's EventSource cannot set headers. Ownership lookups answer 404 for
someone else's resource, exactly as for a missing one, so ids reveal nothing.
"""

from __future__ import annotations

from collections.abc import AsyncIterator
from datetime import UTC, datetime, timedelta
from typing import Annotated, Any

from fastapi import Depends, HTTPException, Path, Query, Request
from sqlalchemy import select
from sqlalchemy.orm import Session

from backend.core.config import Settings
from backend.core.security import hash_token
from backend.db import read_session_factory, session_factory
from backend.jobs.queue import StepQueue, get_queue
from backend.models import ApiToken, Artifact, File, Job, Project, User, utcnow
from backend.schemas import ErrorOut

# Ids are 32-bit integers in every supported database; bigger path ids are refused with 422.
PathId = Annotated[int, Path(ge=1, le=2**31 - 1)]


async def get_app_settings(request: Request) -> Settings:
    """The settings the app was created with (`create_app`). Read from the app rather than installed as
    a dependency override, because FastAPI re-analyses an override's signature on every request."""
    return request.app.state.settings


SettingsDep = Annotated[Settings, Depends(get_app_settings)]

# The cheap dependencies are `async def` on purpose: FastAPI runs every sync dependency in its thread
# pool, and those hops, not the queries, dominated a request's cost under load. The token lookup is one
# indexed query, done on the event loop.


# Methods whose handlers only read: their session needs no transaction (and refuses to flush).
READ_ONLY_METHODS = frozenset({"GET", "HEAD", "OPTIONS"})


async def get_session(settings: SettingsDep, request: Request) -> AsyncIterator[Session]:
    factory = read_session_factory if request.method in READ_ONLY_METHODS else session_factory
    session = factory(settings)()
    try:
        yield session
    finally:
        session.close()


SessionDep = Annotated[Session, Depends(get_session)]


async def get_job_queue() -> StepQueue:
    """The queue jobs' steps are sent on (`backend.jobs.queue`), made on first use."""
    return get_queue()


QueueDep = Annotated[StepQueue, Depends(get_job_queue)]


def errors(*statuses: tuple[int, str]) -> dict[int | str, dict[str, Any]]:
    """An operation's `responses`: its error statuses (besides 400, 401, 404 and 422, which every
    operation documents), each `{"detail", "code"}`, described by its codes."""
    return {status: {"model": ErrorOut, "description": codes} for status, codes in statuses}


class ApiError(HTTPException):
    """An HTTP error carrying the stable `code` of docs/api.md."""

    def __init__(
        self, status_code: int, code: str, detail: str, headers: dict[str, str] | None = None
    ) -> None:
        super().__init__(status_code=status_code, detail=detail, headers=headers)
        self.code = code


def unauthorized(detail: str) -> ApiError:
    return ApiError(401, "unauthorized", detail, headers={"WWW-Authenticate": "Bearer"})


def not_found(what: str, ident: int) -> ApiError:
    return ApiError(404, "not_found", f"{what} {ident} not found")


def _user_for(session: Session, settings: Settings, token: str | None) -> User:
    if not token:
        raise unauthorized("missing bearer token (Authorization: Bearer <token>)")
    # one query for token and user: it runs on every request, and the lazy load of `ApiToken.user`
    # would be a second round trip
    row = session.execute(
        select(User, ApiToken.revoked, ApiToken.created_at)
        .join(ApiToken, ApiToken.user_id == User.id)
        .where(ApiToken.token_hash == hash_token(token, settings.secret_key))
    ).first()
    if row is None or row.revoked:
        raise unauthorized("invalid or revoked token")
    expires_at = token_expiry(row.created_at, settings)
    if expires_at is not None and expires_at <= utcnow():
        raise unauthorized(
            f"token expired on {expires_at:%Y-%m-%d}; sign in with a newer one "
            "(POST /api/users/me/tokens, or `facecloning admin create-user`)"
        )
    return row.User


def token_expiry(created_at: datetime, settings: Settings) -> datetime | None:
    """When a token issued at `created_at` stops working (None: never)."""
    if not settings.token_lifetime_days:
        return None
    aware = created_at if created_at.tzinfo else created_at.replace(tzinfo=UTC)  # SQLite drops the zone
    return aware + timedelta(days=settings.token_lifetime_days)


def _bearer(request: Request) -> str | None:
    header = request.headers.get("authorization", "")
    scheme, _, token = header.partition(" ")
    if header and scheme.lower() != "bearer":
        raise unauthorized("the Authorization header must use the Bearer scheme")
    return token.strip() or None


async def get_current_user(request: Request, session: SessionDep, settings: SettingsDep) -> User:
    return _user_for(session, settings, _bearer(request))


def get_stream_user(
    request: Request,
    session: SessionDep,
    settings: SettingsDep,
    access_token: Annotated[str | None, Query(max_length=200)] = None,
) -> User:
    return _user_for(session, settings, _bearer(request) or access_token)


CurrentUser = Annotated[User, Depends(get_current_user)]
StreamUser = Annotated[User, Depends(get_stream_user)]


async def get_admin(user: CurrentUser) -> User:
    if not user.is_admin:
        raise ApiError(403, "forbidden", "this needs an admin account")
    return user


AdminUser = Annotated[User, Depends(get_admin)]


def owned_project(session: Session, user: User, project_id: int) -> Project:
    project = session.get(Project, project_id)
    if project is None or project.owner_id != user.id:
        raise not_found("project", project_id)
    return project


# Each lookup below is one query, ownership included: a monitoring client polls `read_job` every
# second, so a second round trip for the project would be a third of that request's database time.


def owned_file(session: Session, user: User, file_id: int) -> File:
    row = session.scalar(
        select(File)
        .join(Project, Project.id == File.project_id)
        .where(File.id == file_id, Project.owner_id == user.id)
    )
    if row is None:
        raise not_found("file", file_id)
    return row


def owned_job(session: Session, user: User, job_id: int) -> Job:
    job = session.scalar(
        select(Job)
        .join(Project, Project.id == Job.project_id)
        .where(Job.id == job_id, Project.owner_id == user.id)
    )
    if job is None:
        raise not_found("job", job_id)
    return job


def owned_artifact(session: Session, user: User, artifact_id: int) -> Artifact:
    artifact = session.scalar(
        select(Artifact)
        .join(Job, Job.id == Artifact.job_id)
        .join(Project, Project.id == Job.project_id)
        .where(Artifact.id == artifact_id, Project.owner_id == user.id)
    )
    if artifact is None:
        raise not_found("artifact", artifact_id)
    return artifact


class Page:
    """`?limit=&offset=` for list endpoints."""

    def __init__(
        self,
        limit: Annotated[int, Query(ge=1, le=200)] = 50,
        offset: Annotated[int, Query(ge=0, le=2**31 - 1)] = 0,
    ) -> None:
        self.limit, self.offset = limit, offset


PageDep = Annotated[Page, Depends()]
