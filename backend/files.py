"""Receiving an uploaded file into a project: the checks that need no bytes, the user's quota, the
stream into blob storage's staging area, the kind's check of the bytes, and the row, committed.

The upload route hands over the request's body and headers and turns the two refusals raised here,
`uploads.Rejected` and `quotas.QuotaExceeded` (each an HTTP status, a stable code and one sentence),
into the API's error. A refused upload leaves nothing behind: the staged bytes are discarded, and
only a file that passed its kind's checks is moved into place and recorded.
"""

from __future__ import annotations

from collections.abc import AsyncIterator

from fastapi.concurrency import run_in_threadpool
from sqlalchemy.orm import Session

from backend import crud, quotas, uploads
from backend.core.config import Settings
from backend.models import File
from backend.storage import BlobStore, TooLarge, disk_full


def storage_full() -> uploads.Rejected:
    # 503: the server's fault and passing; the same upload succeeds once space is freed.
    return uploads.Rejected(503, "storage_full", "the server's storage is full; try the upload again later")


async def receive_upload(
    session: Session,
    settings: Settings,
    user_id: int,
    project_id: int,
    kind: str,
    name: str,
    content_type: str | None,
    declared: str | None,
    body: AsyncIterator[bytes],
) -> File:
    """Store `body` as a new file `name` of `kind` in project `project_id` (which the caller checked
    the user owns) and record it, committed; `declared` is the request's Content-Length header."""
    spec = uploads.check_request(kind, name, content_type)
    limit = settings.max_upload_bytes
    if declared is not None and declared.isdigit() and int(declared) > limit:
        raise uploads.Rejected(
            413, "too_large", f"upload of {declared} bytes exceeds the limit of {limit} bytes"
        )
    if declared is not None and declared == "0":
        raise uploads.Rejected(411, "length_required", "the request body (the file's bytes) is empty")
    # The quota is judged before the body is read (from its declared length, else by stopping the
    # stream where the user's room ends), and again, under the user's lock, before it is committed.
    room = quotas.upload_room(session, settings, user_id)
    if declared is not None and declared.isdigit():
        quotas.check_upload(session, settings, user_id, int(declared))
    elif room == 0:
        quotas.check_upload(session, settings, user_id, 1)
    session.rollback()  # no transaction held open while the body streams in
    store = BlobStore(settings.blob_dir)
    try:
        staged = await store.stage_stream(body, min(limit, room))
    except OSError as error:
        if disk_full(error):
            raise storage_full() from error
        raise
    except TooLarge as error:
        if room < limit:
            raise uploads.Rejected(
                413, "quota_exceeded", f"upload exceeds the {room} bytes left of your storage quota"
            ) from error
        raise uploads.Rejected(413, "too_large", f"upload exceeds the limit of {limit} bytes") from error
    try:
        if staged.size_bytes == 0:
            raise uploads.Rejected(411, "length_required", "the request body (the file's bytes) is empty")
        meta = await run_in_threadpool(spec.check, staged.path, name, uploads.Limits.of(settings))
    except BaseException:
        store.discard(staged)
        raise
    quotas.lock_user(session, user_id)  # held until the file's row is committed
    try:
        quotas.check_upload(session, settings, user_id, staged.size_bytes)
    except quotas.QuotaExceeded:
        session.rollback()
        store.discard(staged)
        raise
    try:
        store.commit(staged)
    except OSError as error:
        store.discard(staged)
        if disk_full(error):
            raise storage_full() from error
        raise
    crud.ensure_blob(session, staged.sha256, staged.size_bytes)
    row = File(
        project_id=project_id,
        kind=kind,
        name=name,
        sha256=staged.sha256,
        size_bytes=staged.size_bytes,
        content_type=uploads.media_type(content_type),
        meta=meta,
    )
    session.add(row)
    session.commit()
    return row
