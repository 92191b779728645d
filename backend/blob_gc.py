"""Garbage collection of stored content: blobs that no file and no artifact references any more.

`facecloning admin gc` runs it on demand; every live worker's recovery loop also offers it every
`blob_gc_interval_s`, and the one that takes the lock file in the blob folder runs it, so a service
left alone does not grow without bound. It is safe against uploads and jobs committing the same
content meanwhile (BlobStore.collect_garbage and crud.forget_blobs say how) and against a second
collector (the lock; one that died holding it is taken over after an hour)."""

from __future__ import annotations

import os
import time

from backend.core.config import Settings

STAMP_NAME = ".gc-done"  # its mtime: when the last collection finished
LOCK_NAME = ".gc-lock"
STALE_LOCK_S = 3600.0


def collect_unreferenced_blobs(settings: Settings, older_than_s: float) -> list[str]:
    """Remove the blobs no file or artifact references, older than older_than_s (younger ones may
    belong to a job that has not committed its rows yet); returns the removed digests."""
    from sqlalchemy import select, union

    from backend import crud
    from backend.db import session_factory
    from backend.models import Artifact, File
    from backend.storage import BlobStore

    store = BlobStore(settings.blob_dir)
    with session_factory(settings)() as session:
        referenced = set(session.scalars(union(select(File.sha256), select(Artifact.sha256))))
        session.rollback()  # the snapshot is taken; hold no transaction while the files are removed
        removed = store.collect_garbage(referenced, older_than_s)
        crud.forget_blobs(session, removed, store.exists)
    return removed


def collect_if_due(settings: Settings) -> list[str] | None:
    """Collect when the last collection is older than blob_gc_interval_s (0: never) and no other
    collector holds the lock; returns the removed digests, or None when it did not run."""
    interval = settings.blob_gc_interval_s
    if interval <= 0:
        return None
    folder = settings.blob_dir
    stamp, lock = folder / STAMP_NAME, folder / LOCK_NAME
    if not folder.is_dir() or (stamp.exists() and time.time() - stamp.stat().st_mtime < interval):
        return None
    try:
        handle = os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
    except FileExistsError:
        try:
            if time.time() - lock.stat().st_mtime > STALE_LOCK_S:
                lock.unlink(missing_ok=True)  # its collector died; the next round takes over
        except FileNotFoundError:
            pass
        return None
    try:
        removed = collect_unreferenced_blobs(settings, settings.blob_gc_min_age_s)
        stamp.touch()
        return removed
    finally:
        os.close(handle)
        lock.unlink(missing_ok=True)
