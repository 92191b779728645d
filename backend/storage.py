"""Content-addressed blob storage on a local (or shared, mounted) directory.

A blob's name is the SHA-256 of its bytes, stored as `<root>/ab/cdef...`. Writers stream into a
temporary file under `<root>/tmp/`, hashing as they go and stopping at a size limit, then `os.replace`
it into place, so a reader never sees a half-written blob and an interrupted upload leaves at most a
temporary file that `discard` (or `collect_garbage`) removes. Identical content is stored once.
Every blob is fsynced before its rename, and its folder after, so a crash leaves the whole blob or none.

Garbage collection removes only blobs that no database row references and that nobody committed
lately. A commit of content that is already stored touches the blob (its mtime is when it was last
committed), and a row referencing it is written right after; the collector moves a candidate out of
place first (atomically), then deletes it only if no commit touched it meanwhile, and a commit that
finds its blob moved away puts its own copy in place. So a blob being committed is never collected.
"""

from __future__ import annotations

import errno
import hashlib
import os
import shutil
import tempfile
import time
import uuid
from collections.abc import AsyncIterator, Iterable
from dataclasses import dataclass
from pathlib import Path

CHUNK_BYTES = 1 << 20
DISK_FULL_ERRNOS = (errno.ENOSPC, errno.EDQUOT)


def disk_full(error: BaseException | None) -> bool:
    """Whether `error`, or an error it was raised from or while handling, is a full disk (or quota):
    a fault of the machine to report as such, never as bad input."""
    seen: set[int] = set()
    while error is not None and id(error) not in seen:
        seen.add(id(error))
        if isinstance(error, OSError) and error.errno in DISK_FULL_ERRNOS:
            return True
        error = error.__cause__ or error.__context__
    return False


class TooLarge(Exception):
    """The stream exceeded the size limit; nothing was kept."""


@dataclass
class Staged:
    """A fully received upload waiting to be validated and then committed (or discarded)."""

    path: Path
    sha256: str
    size_bytes: int


class BlobStore:
    def __init__(self, root: Path) -> None:
        self.root = Path(root)
        self.tmp = self.root / "tmp"
        self.tmp.mkdir(parents=True, exist_ok=True)

    def path(self, sha256: str) -> Path:
        if len(sha256) != 64 or any(c not in "0123456789abcdef" for c in sha256):
            raise ValueError(f"not a sha256 hex digest: {sha256!r}")
        return self.root / sha256[:2] / sha256[2:]

    def exists(self, sha256: str) -> bool:
        return self.path(sha256).is_file()

    async def stage_stream(self, chunks: AsyncIterator[bytes], max_bytes: int) -> Staged:
        """Receive a stream into a temporary file, hashing it; raise `TooLarge` past `max_bytes`."""
        digest = hashlib.sha256()
        size = 0
        fd, name = tempfile.mkstemp(dir=self.tmp, prefix="upload-")
        try:
            with os.fdopen(fd, "wb") as out:
                async for chunk in chunks:
                    size += len(chunk)
                    if size > max_bytes:
                        raise TooLarge(f"upload exceeds {max_bytes} bytes")
                    digest.update(chunk)
                    out.write(chunk)
                out.flush()
                os.fsync(out.fileno())
        except BaseException:
            os.unlink(name)
            raise
        return Staged(Path(name), digest.hexdigest(), size)

    def commit(self, staged: Staged) -> str:
        """Move a staged file into its content address (atomic). A duplicate is dropped, and the
        stored blob touched, which tells `collect_garbage` it is being committed again."""
        target = self.path(staged.sha256)
        target.parent.mkdir(parents=True, exist_ok=True)
        if target.exists():
            try:
                os.utime(target)
            except FileNotFoundError:  # the collector moved it away just now: this copy replaces it
                self._place(staged, target)
            else:
                staged.path.unlink(missing_ok=True)
        else:
            self._place(staged, target)
        return staged.sha256

    @staticmethod
    def _place(staged: Staged, target: Path) -> None:
        os.chmod(staged.path, 0o444)
        os.replace(staged.path, target)
        folder = os.open(target.parent, os.O_RDONLY)
        try:
            os.fsync(folder)  # the rename itself survives a crash
        finally:
            os.close(folder)

    def discard(self, staged: Staged) -> None:
        staged.path.unlink(missing_ok=True)

    def put_file(self, source: Path) -> tuple[str, int]:
        """Copy a local file into the store; returns (sha256, size)."""
        digest = hashlib.sha256()
        fd, name = tempfile.mkstemp(dir=self.tmp, prefix="put-")
        size = 0
        try:
            with open(source, "rb") as src, os.fdopen(fd, "wb") as out:
                while chunk := src.read(CHUNK_BYTES):
                    digest.update(chunk)
                    out.write(chunk)
                    size += len(chunk)
                out.flush()
                os.fsync(out.fileno())
        except BaseException:
            os.unlink(name)
            raise
        return self.commit(Staged(Path(name), digest.hexdigest(), size)), size

    def copy_to(self, sha256: str, destination: Path) -> Path:
        destination.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(self.path(sha256), destination)
        return destination

    def collect_garbage(self, referenced: Iterable[str], older_than_s: float = 3600.0) -> list[str]:
        """Remove blobs not in `referenced` and stale temporary files; returns the removed digests.

        `older_than_s` protects blobs written by a job that has not yet committed its rows."""
        keep = set(referenced)
        cutoff = time.time() - older_than_s
        removed: list[str] = []
        for entry in self.tmp.iterdir():
            if entry.stat().st_mtime < cutoff:
                entry.unlink(missing_ok=True)
        for prefix in self.root.iterdir():
            if prefix == self.tmp or not prefix.is_dir() or len(prefix.name) != 2:
                continue
            for blob in prefix.iterdir():
                digest = prefix.name + blob.name
                if digest in keep or blob.stat().st_mtime >= cutoff:
                    continue
                grave = self.tmp / f"gc-{digest}-{uuid.uuid4().hex}"
                try:
                    os.replace(blob, grave)  # from now on a commit of this content puts its own copy
                except FileNotFoundError:
                    continue
                if grave.stat().st_mtime >= cutoff:  # committed again between the look and the move
                    os.replace(grave, blob)
                    continue
                grave.unlink()
                removed.append(digest)
        return removed
