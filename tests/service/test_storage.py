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
