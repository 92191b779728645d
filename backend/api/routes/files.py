"""Uploaded files (scans, bundles, problems, CSVs): streamed upload with a size limit, validation,
content-addressed storage; listing, download, deletion; and the project bundle export.

An upload's bytes are the raw request body (no multipart), so the server streams them straight into
blob storage's staging area, hashing as they arrive and stopping at the limit; only a file that passed
its kind's checks is moved into place and recorded, so a refused upload leaves nothing behind.
"""

from __future__ import annotations

import shutil
import tempfile
import zipfile
from pathlib import Path
from typing import Annotated

from fastapi import APIRouter, BackgroundTasks, Query, Request, Response
from fastapi.responses import FileResponse
from sqlalchemy import select

from backend import crud, files, names, quotas, uploads
from backend.api.deps import (
    ApiError,
    CurrentUser,
    PageDep,
    PathId,
    SessionDep,
    SettingsDep,
    errors,
    owned_file,
    owned_project,
)
from backend.jobs.kinds import KINDS
from backend.jobs.states import UNFINISHED, JobState
from backend.models import Artifact, File, Job
from backend.schemas import FileKind, FileOut
from backend.storage import BlobStore

router = APIRouter(tags=["files"])

UPLOAD_BODY = {
    "requestBody": {
        "required": True,
        "content": {
            media: {"schema": {"type": "string", "format": "binary"}}
            for media in [
                "application/octet-stream",
                "text/plain",
                "text/csv",
                "application/zip",
                "application/json",
                "model/obj",
                "model/stl",
                "model/ply",
            ]
        },
    }
}


@router.post(
    "/projects/{project_id}/files",
    operation_id="upload_file",
    response_model=FileOut,
    status_code=201,
    openapi_extra=UPLOAD_BODY,
    responses=errors(
        (411, "length_required"),
        (413, "too_large, quota_exceeded"),
        (415, "unsupported_media_type"),
        (503, "storage_full"),
    ),
)
async def upload_file(
    project_id: PathId,
    request: Request,
    user: CurrentUser,
    session: SessionDep,
    settings: SettingsDep,
    kind: Annotated[FileKind, Query()],
    name: Annotated[str, Query(min_length=1, max_length=256)],
) -> File:
    owned_project(session, user, project_id)
    try:
        return await files.receive_upload(
            session,
            settings,
            user.id,
            project_id,
            kind,
            name,
            request.headers.get("content-type"),
            request.headers.get("content-length"),
            request.stream(),
        )
    except (uploads.Rejected, quotas.QuotaExceeded) as error:
        raise ApiError(error.status, error.code, error.detail) from error


@router.get("/projects/{project_id}/files", operation_id="list_files", response_model=list[FileOut])
async def list_files(
    project_id: PathId,
    user: CurrentUser,
    session: SessionDep,
    page: PageDep,
    response: Response,
    kind: Annotated[FileKind | None, Query()] = None,
) -> list[File]:
    owned_project(session, user, project_id)
    query = select(File).where(File.project_id == project_id).order_by(File.id)
    if kind is not None:
        query = query.where(File.kind == kind)
    return crud.paged(session, query, page.limit, page.offset, response)


@router.get("/files/{file_id}", operation_id="read_file", response_model=FileOut)
async def read_file(file_id: PathId, user: CurrentUser, session: SessionDep) -> File:
    return owned_file(session, user, file_id)


@router.get(
    "/files/{file_id}/content",
    operation_id="download_file",
    responses={200: {"content": {"application/octet-stream": {}}}},
)
def download_file(
    file_id: PathId, user: CurrentUser, session: SessionDep, settings: SettingsDep
) -> FileResponse:
    row = owned_file(session, user, file_id)
    return FileResponse(
        BlobStore(settings.blob_dir).path(row.sha256), media_type=row.content_type, filename=row.name
    )


@router.delete(
    "/files/{file_id}",
    operation_id="delete_file",
    status_code=204,
    responses=errors((409, "conflict: an input of a job that has not ended")),
)
def delete_file(file_id: PathId, user: CurrentUser, session: SessionDep) -> Response:
    row = owned_file(session, user, file_id)
    for job in session.scalars(
        select(Job).where(Job.project_id == row.project_id, Job.state.in_(UNFINISHED))
    ):
        if file_id in _referenced_files(job):
            raise ApiError(409, "conflict", f"file {file_id} is an input of unfinished job {job.id}")
    session.delete(row)
    session.commit()
    return Response(status_code=204)


def _referenced_files(job: Job) -> set[int]:
    kind = KINDS.get(job.kind)
    return set(kind.file_ids(kind.validate(job.params))) if kind else set()


@router.get(
    "/projects/{project_id}/bundle",
    operation_id="export_bundle",
    responses={200: {"content": {"application/zip": {}}}, **errors((409, "conflict: no bundle file"))},
)
def export_bundle(
    project_id: PathId,
    user: CurrentUser,
    session: SessionDep,
    settings: SettingsDep,
    background: BackgroundTasks,
) -> FileResponse:
    project = owned_project(session, user, project_id)
    bundle = session.scalar(
        select(File).where(File.project_id == project.id, File.kind == "bundle").order_by(File.id.desc())
    )
    if bundle is None:
        raise ApiError(
            409, "conflict", f"project {project_id} has no bundle file to export; upload one first"
        )
    store = BlobStore(settings.blob_dir)
    handle = tempfile.NamedTemporaryFile(dir=store.tmp, prefix="export-", suffix=".zip", delete=False)
    handle.close()
    path = Path(handle.name)
    with (
        zipfile.ZipFile(store.path(bundle.sha256)) as source,
        zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as out,
    ):
        for member in source.infolist():  # checked at upload: names inside the bundle
            if member.is_dir():
                out.writestr(member, b"")
                continue
            with source.open(member) as reader, out.open(member, "w") as writer:
                shutil.copyfileobj(reader, writer, 1 << 20)
        succeeded = select(Job).where(Job.project_id == project.id, Job.state == JobState.SUCCEEDED)
        jobs = session.scalars(succeeded)
        for job in jobs:
            for artifact in session.scalars(select(Artifact).where(Artifact.job_id == job.id)):
                # Workers record only plain relative names; one that is not (recorded before they
                # checked) would leave results/ (zipfile folds `..` away), so it stays out.
                if names.is_relative_name(artifact.name):
                    out.write(store.path(artifact.sha256), f"results/{job.id}-{job.kind}/{artifact.name}")
    background.add_task(path.unlink, missing_ok=True)
    return FileResponse(
        path, media_type="application/zip", filename=f"project-{project.id}.zip", background=background
    )
