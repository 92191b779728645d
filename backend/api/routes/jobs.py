"""Jobs: create (validated, committed, then queued), list, read, cancel, log, the live progress stream
(Server-Sent Events), artifacts and their download, and the list of job kinds this build can run."""

from __future__ import annotations

import asyncio
import json
from collections.abc import AsyncIterator
from typing import Annotated, Any

from fastapi import APIRouter, Header, Query, Request, Response
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import FileResponse, StreamingResponse
from sqlalchemy import select

from backend import crud
from backend.api.deps import (
    ApiError,
    CurrentUser,
    PageDep,
    PathId,
    QueueDep,
    SessionDep,
    SettingsDep,
    StreamUser,
    errors,
    owned_artifact,
    owned_job,
    owned_project,
)
from backend.db import session_factory
from backend.jobs import lifecycle
from backend.jobs.kinds import KINDS, EngineUnavailable
from backend.jobs.states import FINAL
from backend.models import Artifact, Job, JobEvent
from backend.schemas import ArtifactOut, JobCreate, JobEventOut, JobKindOut, JobOut
from backend.storage import BlobStore

router = APIRouter(tags=["jobs"])

# The reads that clients poll (job state, lists) are `async def`: each is one or two indexed queries, so
# they run on the event loop, first come first served, instead of contending for the GIL in the thread
# pool, which under 50 pollers made a few requests wait seconds. Writes and engine imports stay in
# the thread pool.

POLL_S = 0.25
KEEPALIVE_S = 15.0


@router.get("/kinds", operation_id="list_job_kinds", response_model=list[JobKindOut])
def list_job_kinds(_user: CurrentUser) -> list[JobKindOut]:
    out = []
    for kind in KINDS.values():
        try:
            kind.load()
            out.append(JobKindOut(kind=kind.name, available=True, engine=kind.engine, detail=""))
        except EngineUnavailable as error:
            out.append(JobKindOut(kind=kind.name, available=False, engine=kind.engine, detail=str(error)))
    return out


@router.post(
    "/projects/{project_id}/jobs",
    operation_id="create_job",
    response_model=JobOut,
    status_code=201,
    responses=errors(
        (409, "engine_unavailable"),
        (413, "quota_exceeded: your stored bytes fill your quota"),
        (429, "too_many_jobs: your unfinished jobs at their quota"),
    ),
)
def create_job(
    project_id: PathId,
    body: JobCreate,
    user: CurrentUser,
    session: SessionDep,
    settings: SettingsDep,
    queue: QueueDep,
) -> JobOut:
    owned_project(session, user, project_id)
    try:
        job = lifecycle.submit_job(session, settings, user.id, project_id, body.kind, body.params, queue)
    except lifecycle.JobRefused as error:
        raise ApiError(error.status, error.code, error.detail) from error
    return JobOut.of(job)


@router.get("/projects/{project_id}/jobs", operation_id="list_jobs", response_model=list[JobOut])
async def list_jobs(
    project_id: PathId, user: CurrentUser, session: SessionDep, page: PageDep, response: Response
) -> list[JobOut]:
    owned_project(session, user, project_id)
    query = select(Job).where(Job.project_id == project_id).order_by(Job.id.desc())
    return [JobOut.of(job) for job in crud.paged(session, query, page.limit, page.offset, response)]


@router.get("/jobs/{job_id}", operation_id="read_job", response_model=JobOut)
async def read_job(job_id: PathId, user: CurrentUser, session: SessionDep) -> JobOut:
    return JobOut.of(owned_job(session, user, job_id))


@router.post(
    "/jobs/{job_id}/cancel",
    operation_id="cancel_job",
    response_model=JobOut,
    status_code=202,
    responses=errors((409, "conflict: the job already ended")),
)
def cancel_job(job_id: PathId, user: CurrentUser, session: SessionDep, queue: QueueDep) -> JobOut:
    # an admin may stop anyone's job (one that is hogging the workers); others only their own
    if not (user.is_admin and session.get(Job, job_id) is not None):
        owned_job(session, user, job_id)
    who = f"admin {user.name}" if user.is_admin else user.name
    try:
        job = lifecycle.cancel_job(session, job_id, who, queue)
    except lifecycle.JobRefused as error:
        raise ApiError(error.status, error.code, error.detail) from error
    return JobOut.of(job)


@router.get("/jobs/{job_id}/log", operation_id="read_job_log", response_model=list[JobEventOut])
async def read_job_log(
    job_id: PathId,
    user: CurrentUser,
    session: SessionDep,
    page: PageDep,
    response: Response,
    after: Annotated[int, Query(ge=0, le=2**31 - 1)] = 0,
) -> list[JobEvent]:
    owned_job(session, user, job_id)
    query = select(JobEvent).where(JobEvent.job_id == job_id, JobEvent.id > after).order_by(JobEvent.id)
    return crud.paged(session, query, page.limit, page.offset, response)


def _events_after(settings: Any, job_id: PathId, after: int) -> tuple[list[dict[str, Any]], str]:
    with session_factory(settings)() as session:
        rows = session.scalars(
            select(JobEvent)
            .where(JobEvent.job_id == job_id, JobEvent.id > after)
            .order_by(JobEvent.id)
            .limit(500)
        ).all()
        state = session.scalar(select(Job.state).where(Job.id == job_id))
        return [JobEventOut.model_validate(row).model_dump(mode="json") for row in rows], state


@router.get(
    "/jobs/{job_id}/events",
    operation_id="stream_job_events",
    responses={200: {"content": {"text/event-stream": {}}, "description": "Server-Sent Events"}},
)
async def stream_job_events(
    job_id: PathId,
    request: Request,
    user: StreamUser,
    session: SessionDep,
    settings: SettingsDep,
    after: Annotated[int, Query(ge=0, le=2**31 - 1)] = 0,
    last_event_id: Annotated[str | None, Header(max_length=20)] = None,
) -> StreamingResponse:
    owned_job(session, user, job_id)
    session.close()
    if last_event_id and last_event_id.isdigit():
        after = max(after, int(last_event_id))

    async def events() -> AsyncIterator[str]:
        cursor, idle = after, 0.0
        while True:
            rows, state = await run_in_threadpool(_events_after, settings, job_id, cursor)
            for row in rows:
                cursor = row["id"]
                yield f"id: {row['id']}\nevent: {row['kind']}\ndata: {json.dumps(row)}\n\n"
            if rows:
                idle = 0.0
                continue
            if state in FINAL:
                yield f"event: end\ndata: {json.dumps({'state': state})}\n\n"
                return
            if await request.is_disconnected():
                return
            await asyncio.sleep(POLL_S)
            idle += POLL_S
            if idle >= KEEPALIVE_S:
                idle = 0.0
                yield ": keep-alive\n\n"

    return StreamingResponse(
        events(),
        media_type="text/event-stream",
        headers={"Cache-Control": "no-cache", "X-Accel-Buffering": "no"},
    )


@router.get("/jobs/{job_id}/artifacts", operation_id="list_artifacts", response_model=list[ArtifactOut])
async def list_artifacts(
    job_id: PathId, user: CurrentUser, session: SessionDep, page: PageDep, response: Response
) -> list[Artifact]:
    owned_job(session, user, job_id)
    query = select(Artifact).where(Artifact.job_id == job_id).order_by(Artifact.name)
    return crud.paged(session, query, page.limit, page.offset, response)


@router.get(
    "/artifacts/{artifact_id}",
    operation_id="download_artifact",
    responses={200: {"content": {"application/octet-stream": {}}}},
)
def download_artifact(
    artifact_id: PathId, user: CurrentUser, session: SessionDep, settings: SettingsDep
) -> FileResponse:
    artifact = owned_artifact(session, user, artifact_id)
    return FileResponse(
        BlobStore(settings.blob_dir).path(artifact.sha256),
        media_type=artifact.content_type,
        filename=artifact.name.replace("/", "_"),
    )
