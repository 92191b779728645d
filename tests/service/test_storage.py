"""Blob storage: content addressing, the streamed size limit, atomic commit, and garbage collection
that never removes a referenced blob."""

from __future__ import annotations

import asyncio
import hashlib
import os
import time
from collections.abc import AsyncIterator
from pathlib import Path

import pytest

from backend.storage import BlobStore, TooLarge


async def chunks(*parts: bytes) -> AsyncIterator[bytes]:
    for part in parts:
        yield part


def test_stage_commit_is_content_addressed_and_deduplicated(tmp_path: Path) -> None:
    store = BlobStore(tmp_path)
    data = b"v 0 0 0\n" * 1000
    staged = asyncio.run(store.stage_stream(chunks(data[:3000], data[3000:]), max_bytes=len(data)))
    assert staged.sha256 == hashlib.sha256(data).hexdigest() and staged.size_bytes == len(data)
    digest = store.commit(staged)
    assert store.path(digest).read_bytes() == data
    again = asyncio.run(store.stage_stream(chunks(data), max_bytes=len(data)))
    assert store.commit(again) == digest and not again.path.exists()
    assert list(store.tmp.iterdir()) == []


def test_size_limit_while_streaming_leaves_nothing(tmp_path: Path) -> None:
    store = BlobStore(tmp_path)
    with pytest.raises(TooLarge):
        asyncio.run(store.stage_stream(chunks(b"a" * 600, b"b" * 600), max_bytes=1000))
    assert [p for p in tmp_path.rglob("*") if p.is_file()] == []


def test_garbage_collection_keeps_referenced_and_recent_blobs(tmp_path: Path) -> None:
    store = BlobStore(tmp_path)
    sources = {}
    for name in ("kept", "orphan", "young-orphan"):
        path = tmp_path / f"{name}.txt"
        path.write_text(name)
        sources[name] = store.put_file(path)[0]
    old = time.time() - 7200
    for name in ("kept", "orphan"):
        os.utime(store.path(sources[name]), (old, old))
    removed = store.collect_garbage({sources["kept"]}, older_than_s=3600)
    assert removed == [sources["orphan"]]
    assert store.exists(sources["kept"]) and store.exists(sources["young-orphan"])
    assert not store.exists(sources["orphan"])


def test_a_blob_committed_again_is_not_collected(tmp_path: Path) -> None:
    # An upload whose content is stored already (an old, unreferenced blob) commits while the
    # collector runs from a snapshot of the references taken before the upload's row existed.
    store = BlobStore(tmp_path)
    source = tmp_path / "scan.obj"
    source.write_text("v 0 0 0\n")
    digest = store.put_file(source)[0]
    old = time.time() - 7200
    os.utime(store.path(digest), (old, old))
    snapshot: set[str] = set()  # no row references it yet
    assert store.put_file(source)[0] == digest  # the duplicate commit
    assert store.collect_garbage(snapshot, older_than_s=3600) == []
    assert store.path(digest).read_text() == "v 0 0 0\n"
    assert [p.name for p in store.tmp.iterdir()] == []


def test_path_refuses_anything_but_a_digest(tmp_path: Path) -> None:
    with pytest.raises(ValueError):
        BlobStore(tmp_path).path("../../etc/passwd" + "0" * 48)


@pytest.mark.parametrize("database", ["sqlite", "postgresql"])
def test_gc_cannot_forget_a_blob_row_an_upload_is_referencing(database: str, tmp_path: Path) -> None:
    """The upload has recorded the blob (`ensure_blob`) and not yet committed its file row when the
    collector, whose file was gone, deletes the blob's row: the delete waits for the upload and then
    keeps the row, and the upload commits (its reference was a foreign-key error)."""
    import threading

    from sqlalchemy import select

    from backend import crud
    from backend.core.config import Settings
    from backend.db import migrate, session_factory
    from backend.models import Blob, File, Project, User
    from tests.service.stack import drop_schema, postgres_schema

    schema = None
    if database == "sqlite":
        url = f"sqlite:///{tmp_path / 'gc.db'}"
    else:
        schema, url = postgres_schema()
    try:
        settings = Settings(database_url=url, data_dir=tmp_path)
        migrate(settings)
        sessions = session_factory(settings)
        digest = hashlib.sha256(b"scan").hexdigest()
        with sessions() as setup:
            user = User(name="gc")
            setup.add(user)
            setup.flush()
            project = Project(owner_id=user.id, name="p")
            setup.add(project)
            crud.ensure_blob(setup, digest, 4)  # an old blob nothing references
            setup.commit()
            project_id = project.id
        upload, collector = sessions(), sessions()
        crud.ensure_blob(upload, digest, 4)  # the upload of the same content, in flight
        forgotten: list[list[str]] = []

        def collect() -> None:
            forgotten.append(crud.forget_blobs(collector, [digest], lambda _digest: False))  # file gone

        gc = threading.Thread(target=collect)
        gc.start()
        time.sleep(0.5)  # the collector waits on the upload's row
        upload.add(File(project_id=project_id, kind="scan", name="s.obj", content_type="model/obj",
                        size_bytes=4, sha256=digest, meta={}))  # fmt: skip
        upload.commit()
        gc.join(30)
        assert forgotten == [[]]
        with sessions() as check:
            assert check.get(Blob, digest) is not None
            assert check.scalar(select(File.sha256)) == digest
        upload.close()
        collector.close()
    finally:
        if schema:
            drop_schema(schema)


def _stored_pair(settings, tmp_path: Path) -> tuple[BlobStore, dict[str, str]]:
    """Two blobs two hours old, 'kept' referenced by a file and 'orphan' by nothing."""
    from backend import crud
    from backend.db import migrate, session_factory
    from backend.models import File, Project, User

    migrate(settings)
    store = BlobStore(settings.blob_dir)
    digests = {}
    for name in ("kept", "orphan"):
        (tmp_path / name).write_text(name)
        digests[name] = store.put_file(tmp_path / name)[0]
        old = time.time() - 7200
        os.utime(store.path(digests[name]), (old, old))
    with session_factory(settings)() as session:
        user = User(name="gc")
        session.add(user)
        session.flush()
        project = Project(owner_id=user.id, name="p")
        session.add(project)
        session.flush()
        for digest in digests.values():
            crud.ensure_blob(session, digest, 4)
        session.add(File(project_id=project.id, kind="scan", name="k.obj", content_type="model/obj",
                         size_bytes=4, sha256=digests["kept"], meta={}))  # fmt: skip
        session.commit()
    return store, digests


def test_admin_gc_removes_unreferenced_blobs_and_their_rows(tmp_path: Path) -> None:
    import subprocess

    from backend.core.config import Settings
    from backend.db import session_factory
    from backend.models import Blob
    from tests.service.stack import BIN, REPO

    settings = Settings(database_url=f"sqlite:///{tmp_path / 'gc.db'}", data_dir=tmp_path)
    store, digests = _stored_pair(settings, tmp_path)
    env = {**os.environ, "DATABASE_URL": settings.resolved_database_url}
    env["FACECLONING_DATA_DIR"] = str(tmp_path)
    done = subprocess.run([str(BIN / "facecloning"), "admin", "gc"], env=env, cwd=REPO, capture_output=True,
                          text=True, timeout=120)  # fmt: skip
    assert done.returncode == 0 and "removed 1 unreferenced blob(s)" in done.stdout, done.stderr
    assert store.exists(digests["kept"]) and not store.exists(digests["orphan"])
    with session_factory(settings)() as session:
        assert session.get(Blob, digests["orphan"]) is None and session.get(Blob, digests["kept"]) is not None


def test_workers_collect_garbage_on_their_own_once_per_interval(tmp_path: Path) -> None:
    # The recovery loop every worker runs collects when the last collection is older than the
    # interval, one collector at a time; a service left alone does not keep every orphan forever.
    from backend.blob_gc import LOCK_NAME, STAMP_NAME, collect_if_due
    from backend.core.config import Settings

    settings = Settings(database_url=f"sqlite:///{tmp_path / 'gc.db'}", data_dir=tmp_path,
                        blob_gc_interval_s=600)  # fmt: skip
    store, digests = _stored_pair(settings, tmp_path)
    (settings.blob_dir / LOCK_NAME).touch()  # another worker is collecting: leave it to that one
    assert collect_if_due(settings) is None and store.exists(digests["orphan"])
    (settings.blob_dir / LOCK_NAME).unlink()
    assert collect_if_due(settings) == [digests["orphan"]]
    assert store.exists(digests["kept"]) and not store.exists(digests["orphan"])
    assert not (settings.blob_dir / LOCK_NAME).exists()
    (tmp_path / "late").write_text("late")
    late = store.put_file(tmp_path / "late")[0]
    os.utime(store.path(late), (time.time() - 7200,) * 2)
    assert collect_if_due(settings) is None and store.exists(late)  # not due again yet
    old = time.time() - 601
    os.utime(settings.blob_dir / STAMP_NAME, (old, old))
    assert collect_if_due(settings) == [late]
    off = Settings(database_url=settings.resolved_database_url, data_dir=tmp_path, blob_gc_interval_s=0)
    os.utime(settings.blob_dir / STAMP_NAME, (0, 0))
    assert collect_if_due(off) is None
