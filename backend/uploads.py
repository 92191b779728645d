"""What each kind of uploaded file must be: name, content type, and content checks.

A check reads the staged (not yet committed) file and returns its `meta` for the database, or raises
`Rejected` with the HTTP status, error code and a one-line reason; the route then discards the staged
bytes, so a refused upload leaves nothing behind.

A check reads no more than its `Limits` allow: a zip is judged from its central directory (member
count, total uncompressed size, ratio) before any member is decompressed, and members are then read
in chunks that stop at their declared size; CSVs are read row by row; an OBJ is parsed from its own
bytes, never following `mtllib` to other files.
"""

from __future__ import annotations

import csv
import io
import json
import math
import re
import subprocess
import sys
import tempfile
import zipfile
import zlib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path, PurePosixPath
from typing import Any

from backend import names
from backend.core.config import REPO_ROOT, Settings

NAME_PATTERN = re.compile(r"^[A-Za-z0-9_-][A-Za-z0-9._-]{0,127}$")
BINARY = "application/octet-stream"
CSV_TYPES = {"text/csv", "text/plain", BINARY}
ZIP_TYPES = {"application/zip", "application/x-zip-compressed", BINARY}


# Below this many uncompressed bytes an archive's ratio is not judged: a few small, repetitive
# members (JSON, CSV) deflate far better than 100x and cannot hurt anyone.
RATIO_FLOOR_BYTES = 1 << 20
CHUNK_BYTES = 1 << 20


@dataclass(frozen=True)
class Limits:
    """How much an upload check may read (the `max_*` fields of `Settings`)."""

    zip_members: int
    unzipped_bytes: int
    zip_ratio: float
    json_bytes: int
    csv_rows: int
    csv_cell_chars: int
    load_steps: int
    tets: int
    check_memory_bytes: int
    check_time_s: float

    @classmethod
    def of(cls, settings: Settings) -> Limits:
        return cls(
            zip_members=settings.max_zip_members,
            unzipped_bytes=settings.max_unzipped_bytes,
            zip_ratio=settings.max_zip_ratio,
            json_bytes=settings.max_json_bytes,
            csv_rows=settings.max_csv_rows,
            csv_cell_chars=settings.max_csv_cell_chars,
            load_steps=settings.max_load_steps,
            tets=settings.max_tets,
            check_memory_bytes=int(settings.bundle_check_memory_mb * 1024 * 1024),
            check_time_s=settings.bundle_check_time_limit_s,
        )


class Rejected(Exception):
    def __init__(self, status: int, code: str, detail: str) -> None:
        super().__init__(detail)
        self.status, self.code, self.detail = status, code, detail


@dataclass(frozen=True)
class UploadKind:
    suffixes: tuple[str, ...]
    content_types: frozenset[str]
    check: Callable[[Path, str, Limits], dict[str, Any]]


def check_name(name: str) -> str:
    """Refuse (never rewrite) names that could leave the upload's place: `..`, slashes, odd bytes."""
    if not NAME_PATTERN.match(name) or ".." in name:
        raise Rejected(
            422,
            "validation_error",
            f"file name {name!r} is not allowed: use 1-128 letters, digits, '.', '_' or '-', "
            "no path separators, no '..', no leading dot",
        )
    return name


def media_type(content_type: str | None) -> str:
    return (content_type or "").split(";")[0].strip().lower()


def _check_mesh(path: Path, name: str, _limits: Limits) -> dict[str, Any]:
    import numpy as np
    import trimesh

    suffix = Path(name).suffix.lower().lstrip(".")
    try:
        # process=False and maintain_order=True: vertex order is the correspondence between scans.
        # From bytes with no name, so that trimesh has no folder to resolve an OBJ's `mtllib` (or a
        # texture) against: an upload must not make the API open other files on the server.
        mesh = trimesh.load(
            io.BytesIO(path.read_bytes()),
            file_type=suffix,
            resolver=None,
            process=False,
            maintain_order=True,
            force="mesh",
        )
    except Exception as error:
        raise Rejected(
            422,
            "invalid_mesh",
            f"scan {name!r} is not a readable {suffix.upper()} mesh: "
            f"{str(error)[:200] or type(error).__name__}",
        ) from error
    vertices = np.asarray(getattr(mesh, "vertices", np.empty((0, 3))), dtype=float)
    faces = np.asarray(getattr(mesh, "faces", np.empty((0, 3))))
    if len(vertices) == 0 or len(faces) == 0:
        raise Rejected(
            422,
            "invalid_mesh",
            f"scan {name!r} has no triangles ({len(vertices)} vertices, {len(faces)} faces)",
        )
    if not np.isfinite(vertices).all():
        raise Rejected(422, "invalid_mesh", f"scan {name!r} has non-finite vertex coordinates")
    if faces.min() < 0 or faces.max() >= len(vertices):
        raise Rejected(422, "invalid_mesh", f"scan {name!r} has faces referencing missing vertices")
    return {
        "vertices": int(len(vertices)),
        "faces": int(len(faces)),
        "bounds_mm": [vertices.min(axis=0).tolist(), vertices.max(axis=0).tolist()],
    }


def _safe_members(archive: zipfile.ZipFile, name: str, limits: Limits) -> list[str]:
    """The members' names, once the central directory says the archive is within `limits` and every
    member decompresses (within its declared size) and passes its CRC."""
    infos = archive.infolist()
    if len(infos) > limits.zip_members:
        raise Rejected(
            422,
            "invalid_bundle",
            f"{name!r} has {len(infos)} members; at most {limits.zip_members} are allowed",
        )
    for info in infos:
        member = info.filename
        parts = PurePosixPath(member).parts
        if member.startswith(("/", "\\")) or ".." in parts or "\\" in member or ":" in member:
            raise Rejected(
                422, "invalid_bundle", f"{name!r}: member {member!r} would land outside the bundle"
            )
    total = sum(info.file_size for info in infos)
    if total > limits.unzipped_bytes:
        raise Rejected(
            422,
            "invalid_bundle",
            f"{name!r} would be {total} bytes uncompressed; the limit is {limits.unzipped_bytes} bytes",
        )
    packed = max(1, sum(info.compress_size for info in infos))
    if total > RATIO_FLOOR_BYTES and total / packed > limits.zip_ratio:
        raise Rejected(
            422,
            "invalid_bundle",
            f"{name!r} has a compression ratio of {total / packed:.0f}; "
            f"at most {limits.zip_ratio:g} is allowed",
        )
    for info in infos:
        if not info.is_dir():
            _read_member(archive, info, name, keep=False)
    return [info.filename for info in infos]


def _read_member(archive: zipfile.ZipFile, info: zipfile.ZipInfo, name: str, keep: bool = True) -> bytes:
    """A member's bytes (or b"" when not `keep`), read in chunks and refused past its declared size:
    the central directory was judged, so a member that would decompress further is corrupt."""
    chunks, read = [], 0
    try:
        with archive.open(info) as handle:
            while chunk := handle.read(CHUNK_BYTES):
                read += len(chunk)
                if read > info.file_size:
                    raise zipfile.BadZipFile("larger than its header says")
                if keep:
                    chunks.append(chunk)
    except (zipfile.BadZipFile, zlib.error, EOFError, NotImplementedError, RuntimeError) as error:
        raise Rejected(
            422, "invalid_bundle", f"{name!r}: member {info.filename!r} is corrupt or unsupported ({error})"
        ) from error
    return b"".join(chunks)


def _read_json_member(archive: zipfile.ZipFile, member: str, name: str, limits: Limits) -> bytes:
    info = archive.getinfo(member)
    if info.file_size > limits.json_bytes:
        raise Rejected(
            422,
            "invalid_bundle",
            f"{name!r}: {member} is {info.file_size} bytes; JSON members may be at most {limits.json_bytes}",
        )
    return _read_member(archive, info, name)


# Bytes of central directory allowed per member: a record is 46 bytes plus its name and extras.
DIRECTORY_BYTES_PER_MEMBER = 1024


def _end_record(path: Path) -> tuple[int, int] | None:
    """(members, central directory bytes) as a zip's end record declares them (zip64 too), read
    without the central directory; None when there is no end record (then `zipfile` refuses it)."""
    with path.open("rb") as handle:
        # zipfile's own end-record reader (private, but unchanged for many releases): the public API
        # reads the whole central directory first, which is the cost this check is there to avoid
        end = zipfile._EndRecData(handle)  # type: ignore[attr-defined]
    if end is None:
        return None
    return int(end[zipfile._ECD_ENTRIES_TOTAL]), int(end[zipfile._ECD_SIZE])  # type: ignore[attr-defined]


def _open_zip(path: Path, name: str, limits: Limits) -> zipfile.ZipFile:
    """The archive, once its end record is within `limits`: zipfile then reads exactly the declared
    directory bytes, so neither a count nor a directory size can make it parse more."""
    try:
        declared = _end_record(path)
        if declared is not None and declared[0] > limits.zip_members:
            raise Rejected(
                422,
                "invalid_bundle",
                f"{name!r} declares {declared[0]} members; at most {limits.zip_members} are allowed",
            )
        if declared is not None and declared[1] > limits.zip_members * DIRECTORY_BYTES_PER_MEMBER:
            raise Rejected(
                422, "invalid_bundle", f"{name!r} declares a central directory of {declared[1]} bytes"
            )
        return zipfile.ZipFile(path)
    except (zipfile.BadZipFile, OSError) as error:
        raise Rejected(422, "invalid_bundle", f"{name!r} is not a zip archive") from error


# A VTU's <Piece NumberOfCells="..."> comes before its data arrays: within the first few hundred bytes.
VTU_HEADER_BYTES = 64 * 1024
VTU_PIECE = re.compile(rb"<Piece\b[^>]*?\bNumberOfCells\s*=\s*[\"'](\d+)[\"']")


def _check_vtu_cells(archive: zipfile.ZipFile, member: str, name: str, limits: Limits, code: str) -> None:
    """Refuse a VTU member declaring more cells than `limits.tets`, from its header alone (before
    anything parses the mesh). Pieces after the first 64 KiB are counted by the worker, which
    counts every mesh again before solving."""
    with archive.open(member) as handle:
        head = handle.read(VTU_HEADER_BYTES)
    cells = sum(int(count) for count in VTU_PIECE.findall(head))
    if cells > limits.tets:
        detail = f"{name!r}: mesh {member!r} has {cells} cells; at most {limits.tets} tetrahedra allowed"
        raise Rejected(422, code, detail)


def _check_bundle(path: Path, name: str, limits: Limits) -> dict[str, Any]:
    with _open_zip(path, name, limits) as archive:
        members = _safe_members(archive, name, limits)
        for member in members:
            if member.lower().endswith(".vtu"):  # before check_bundle reads a skin mesh
                _check_vtu_cells(archive, member, name, limits, "invalid_bundle")
        roots = [
            m for m in members if PurePosixPath(m).name == "project.json" and len(PurePosixPath(m).parts) <= 2
        ]
        if not roots:
            raise Rejected(422, "invalid_bundle", f"{name!r} has no project.json")
        try:
            project = json.loads(_read_json_member(archive, roots[0], name, limits))
        except ValueError as error:
            raise Rejected(422, "invalid_bundle", f"{name!r}: project.json is not JSON ({error})") from error
    if not isinstance(project, dict):
        raise Rejected(422, "invalid_bundle", f"{name!r}: project.json must hold an object")
    meta: dict[str, Any] = {"files": len(members), "format": project.get("format")}
    try:
        import worker.engine.bundle  # noqa: F401
    except Exception:  # the bundle engine is optional: structural checks above still apply
        return meta
    summary = _check_bundle_apart(path, name, limits)
    if isinstance(summary, dict):
        meta["summary"] = summary
    return meta


# The engine's check in a child process, its address space capped (what it allocates, its imports too).
CHECK_LAUNCHER = (
    "import resource, sys; limit = int(sys.argv[1]); resource.setrlimit(resource.RLIMIT_AS, (limit, limit)); "
    "from worker.cli.main import main; sys.exit(main(sys.argv[2:]))"
)
EXIT_BAD_INPUT = 2  # the CLI's exit status for an InputError (one line on stderr)
# How a process past RLIMIT_AS dies: Python's own, malloc's, and the loader's (an import cut short).
OUT_OF_MEMORY = ("MemoryError", "Cannot allocate memory", "failed to map segment")


def _check_bundle_apart(path: Path, name: str, limits: Limits) -> Any:
    """`facecloning bundle check` on the upload, in a process of its own under `limits`' memory and
    time: its summary, or the refusal it printed; over a limit, a refusal naming it."""
    with tempfile.TemporaryDirectory(prefix="bundle-check-") as folder:
        out = Path(folder) / "summary.json"
        command = [sys.executable, "-c", CHECK_LAUNCHER, str(limits.check_memory_bytes),
                   "bundle", "check", str(path), "--out", str(out)]  # fmt: skip
        try:
            done = subprocess.run(
                command, capture_output=True, text=True, timeout=limits.check_time_s, cwd=REPO_ROOT
            )
        except subprocess.TimeoutExpired as error:
            raise Rejected(
                422, "invalid_bundle", f"{name!r}: the bundle check ran past its {limits.check_time_s:g} s"
            ) from error
        if done.returncode == 0:
            return json.loads(out.read_text())
    said = done.stderr.strip().splitlines()
    if done.returncode == EXIT_BAD_INPUT and said:
        reason = said[-1].split(": error: ", 1)[-1]
        raise Rejected(422, "invalid_bundle", f"{name!r}: {reason}")
    if done.returncode < 0 or any(sign in line for line in said for sign in OUT_OF_MEMORY):
        raise Rejected(
            422,
            "invalid_bundle",
            f"{name!r}: the bundle check needed more than its {limits.check_memory_bytes // 2**20} MB",
        )
    raise RuntimeError(f"bundle check exited {done.returncode}: {said[-1] if said else ''}")


def _problem_json(data: bytes, label: str) -> dict[str, Any]:
    try:
        problem = json.loads(data)
    except ValueError as error:
        raise Rejected(422, "invalid_input", f"{label} is not JSON ({error})") from error
    if not isinstance(problem, dict) or "mesh" not in problem:
        raise Rejected(422, "invalid_input", f"{label} is not a simulation problem (no 'mesh')")
    return problem


def _mesh_member(mesh: Any) -> str | None:
    """The archive member a top-level problem's `mesh` names, or None when it could leave the
    archive: absolute, with a `..` part, a backslash or a drive. `./` parts are allowed and dropped."""
    if not isinstance(mesh, str) or "\\" in mesh or ":" in mesh or mesh.startswith("/"):
        return None
    parts = [part for part in mesh.split("/") if part != "."]
    if not parts or any(part in ("", "..") for part in parts):
        return None
    return "/".join(parts)


def _check_problem(path: Path, name: str, limits: Limits) -> dict[str, Any]:
    with _open_zip(path, name, limits) as archive:
        members = set(_safe_members(archive, name, limits))
        problems = sorted(m for m in members if m.endswith(".json") and "/" not in m)
        if not problems:
            raise Rejected(422, "invalid_input", f"{name!r} holds no PROBLEM .json at its top level")
        for member in problems:
            # the problem's stem names its step, hence the step's folders on the workers
            if not names.is_key(PurePosixPath(member).stem):
                raise Rejected(
                    422,
                    "invalid_input",
                    f"{name!r}: problem {member!r} names a pose, so its stem must be {names.KEY_RULE}",
                )
            label = f"{name!r}:{member}"
            problem = _problem_json(_read_json_member(archive, member, name, limits), label)
            mesh = _mesh_member(problem["mesh"])
            if mesh is None:
                raise Rejected(
                    422,
                    "invalid_input",
                    f"{label}: mesh {problem['mesh']!r} must be a path inside the archive, relative to the "
                    "problem file, with no '..' part",
                )
            if mesh not in members:
                raise Rejected(
                    422,
                    "invalid_input",
                    f"{label} names mesh {problem['mesh']!r}, which is not in the archive",
                )
            if mesh.lower().endswith(".vtu"):
                _check_vtu_cells(archive, mesh, name, limits, "invalid_input")
            steps = problem.get("load_steps")
            if isinstance(steps, int) and steps > limits.load_steps:
                raise Rejected(
                    422,
                    "invalid_input",
                    f"{label}: load_steps is {steps}; at most {limits.load_steps} allowed",
                )
    return {"problems": problems}


def _check_csv(path: Path, name: str, limits: Limits) -> dict[str, Any]:
    header: list[str] | None = None
    rows = numeric = 0
    try:
        with path.open(encoding="utf-8-sig", newline="") as handle:
            reader = csv.reader(handle)
            for row in reader:
                if not any(cell.strip() for cell in row):
                    continue
                if any(len(cell) > limits.csv_cell_chars for cell in row):
                    raise Rejected(
                        422,
                        "invalid_csv",
                        f"{name!r} line {reader.line_num}: a field of more than {limits.csv_cell_chars} "
                        "characters",
                    )
                if header is None:
                    header = row
                    continue
                rows += 1
                if rows > limits.csv_rows:
                    raise Rejected(422, "invalid_csv", f"{name!r} has more than {limits.csv_rows} data rows")
                if len(row) != len(header):
                    raise Rejected(
                        422,
                        "invalid_csv",
                        f"{name!r} line {reader.line_num}: {len(row)} fields, header has {len(header)}",
                    )
                for cell in row:
                    try:
                        numeric += math.isfinite(float(cell))
                    except ValueError:
                        pass
    except UnicodeDecodeError as error:
        raise Rejected(422, "invalid_csv", f"{name!r} is not UTF-8 text") from error
    except csv.Error as error:
        # the csv module's own field limit (131,072 characters) is the only way here on valid UTF-8
        raise Rejected(
            422,
            "invalid_csv",
            f"{name!r} is not a readable CSV ({error}); fields may hold at most "
            f"{limits.csv_cell_chars} characters",
        ) from error
    if header is None or rows == 0:
        raise Rejected(422, "invalid_csv", f"{name!r} needs a header and at least one data row")
    if numeric == 0:
        raise Rejected(422, "invalid_csv", f"{name!r} has no numeric values")
    return {"columns": [cell.strip() for cell in header], "rows": rows}


MESH_TYPES = frozenset(
    {
        BINARY,
        "text/plain",
        "model/obj",
        "model/stl",
        "application/sla",
        "application/ply",
        "model/ply",
        "model/x.stl-binary",
        "model/x.stl-ascii",
    }
)

KINDS: dict[str, UploadKind] = {
    "scan": UploadKind((".obj", ".ply", ".stl"), MESH_TYPES, _check_mesh),
    "bundle": UploadKind((".zip",), frozenset(ZIP_TYPES), _check_bundle),
    # zips only: a lone PROBLEM.json names a mesh that is not there
    "problem": UploadKind((".zip",), frozenset(ZIP_TYPES), _check_problem),
    "calibration": UploadKind((".csv",), frozenset(CSV_TYPES), _check_csv),
    "material": UploadKind((".csv",), frozenset(CSV_TYPES), _check_csv),
}


def check_request(kind: str, name: str, content_type: str | None) -> UploadKind:
    """Checks that need no bytes: run before streaming the body."""
    spec = KINDS.get(kind)
    if spec is None:
        raise Rejected(422, "validation_error", f"unknown file kind {kind!r}; one of {sorted(KINDS)}")
    check_name(name)
    if not name.lower().endswith(spec.suffixes):
        raise Rejected(
            422, "validation_error", f"a {kind} file name must end in {' or '.join(spec.suffixes)}"
        )
    if media_type(content_type) not in spec.content_types:
        raise Rejected(
            415,
            "unsupported_media_type",
            f"Content-Type {media_type(content_type) or '(none)'!r} is not accepted for {kind} "
            f"files; use one of {sorted(spec.content_types)}",
        )
    return spec
