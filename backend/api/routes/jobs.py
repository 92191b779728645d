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
from sqlalchemy import select, update

from backend import crud, names, quotas
from backend.api.deps import (
    ApiError,
    CurrentUser,
    PageDep,
    PathId,
    SessionDep,
    SettingsDep,
    StreamUser,
    errors,
    owned_artifact,
    owned_job,
    owned_project,
)
from backend.db import session_factory
from backend.models import Artifact, File, Job, JobEvent, JobStep
from backend.schemas import ArtifactOut, JobCreate, JobEventOut, JobKindOut, JobOut
from backend.storage import BlobStore
from worker.engine.errors import InputError
from worker.tasks.kinds import KINDS, EngineUnavailable

router = APIRouter(tags=["jobs"])

# The reads that clients poll (job state, lists) are `async def`: each is one or two indexed queries, so
# they run on the event loop, first come first served, instead of contending for the GIL in the thread
# pool, which under 50 pollers made a few requests wait seconds. Writes and engine imports stay in
# the thread pool.

FINAL = ("succeeded", "failed", "cancelled")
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
    project_id: PathId, body: JobCreate, user: CurrentUser, session: SessionDep, settings: SettingsDep
) -> JobOut:
    from worker.tasks.jobs import add_event, enqueue_steps

    owned_project(session, user, project_id)
    kind = KINDS.get(body.kind)
    if kind is None:
        raise ApiError(422, "validation_error", f"unknown job kind {body.kind!r}; one of {sorted(KINDS)}")
    try:
        kind.load()
    except EngineUnavailable as error:
        raise ApiError(409, "engine_unavailable", str(error)) from error
    try:
        params = kind.validate(body.params)
    except InputError as error:
        raise ApiError(422, "validation_error", str(error)) from error
    meta: dict[int, dict[str, Any]] = {}
    for file_id, file_kind in kind.file_ids(params).items():
        row = session.get(File, file_id)
        if row is None or row.project_id != project_id:
            raise ApiError(422, "validation_error", f"file {file_id} is not a file of project {project_id}")
        if row.kind != file_kind:
            raise ApiError(
                422,
                "validation_error",
                f"file {file_id} is a {row.kind} file; {body.kind} needs a {file_kind} file there",
            )
        meta[file_id] = row.meta
    source_job = kind.source_job(params)
    if source_job is not None:
        source = session.get(Job, source_job)
        if source is None or source.project_id != project_id or source.state != "succeeded":
            raise ApiError(
                422,
                "validation_error",
                f"{kind.source_field} {source_job} is not a succeeded job of project {project_id}",
            )
        if source.kind not in kind.source_kinds:
            raise ApiError(
                422,
                "validation_error",
                f"{kind.source_field} {source_job} is a {source.kind} job; {kind.name} reads the results "
                f"of {' or '.join(kind.source_kinds)} jobs",
            )
    try:
        steps = kind.plan(params, meta)
    except InputError as error:
        raise ApiError(422, "validation_error", str(error)) from error
    if len(steps) > settings.max_job_steps:
        raise ApiError(
            422,
            "validation_error",
            f"{kind.name}: {len(steps)} steps (poses) in one job; at most {settings.max_job_steps} allowed",
        )
    for key, _args in steps:  # a key names the step's folders on the workers
        if not names.is_key(key):
            raise ApiError(
                422,
                "validation_error",
                f"{kind.name}: step name {key!r} must be {names.KEY_RULE}",
            )
    quotas.lock_user(session, user.id)  # held until the job's row is committed
    try:
        quotas.check_new_job(session, settings, user.id)
    except quotas.QuotaExceeded as error:
        session.rollback()
        raise ApiError(error.status, error.code, error.detail) from error
    job, step_ids = crud.create_job(session, project_id, kind.name, params.model_dump(mode="json"), steps)
    try:
        enqueue_steps(step_ids)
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
def cancel_job(job_id: PathId, user: CurrentUser, session: SessionDep) -> JobOut:
    from worker.celery_app import app
    from worker.tasks.jobs import add_event, finish_if_cancelled, lock_job

    # an admin may stop anyone's job (one that is hogging the workers); others only their own
    if not (user.is_admin and session.get(Job, job_id) is not None):
        owned_job(session, user, job_id)
    lock_job(session, job_id)
    job = session.get(Job, job_id, populate_existing=True)
    if job.state in FINAL:
        raise ApiError(409, "conflict", f"job {job_id} already {job.state}")
    job.cancel_requested = True
    session.execute(update(Job).where(Job.id == job_id, Job.state.not_in(FINAL)).values(state="cancelling"))
    session.refresh(job)
    who = f"admin {user.name}" if user.is_admin else user.name
    add_event(session, job_id, "log", {"level": "info", "message": f"cancel requested by {who}"})
    waiting = list(
        session.scalars(select(JobStep.task_id).where(JobStep.job_id == job_id, JobStep.state == "queued"))
    )
    finish_if_cancelled(session, job)
    session.commit()
    # Running steps stop at their next progress callback (cooperative); queued ones are revoked so no
    # worker picks them up, and a step that starts anyway sees `cancel_requested` when it claims.
    if waiting:
        try:
            app.control.revoke([task_id for task_id in waiting if task_id])
        except Exception:  # Redis away: claims still see `cancel_requested`, revoking only saves a start
            pass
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
