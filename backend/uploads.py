"""What each kind of uploaded file must be: name, content type, and content checks.

A check reads the staged (not yet committed) file and returns its `meta` for the database, or raises
`Rejected` with the HTTP status, error code and a one-line reason; the route then discards the staged
bytes, so a refused upload leaves nothing behind.
"""

from __future__ import annotations

import csv
import io
import json
import math
import re
import zipfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path, PurePosixPath
from typing import Any

NAME_PATTERN = re.compile(r"^[A-Za-z0-9_-][A-Za-z0-9._-]{0,127}$")
BINARY = "application/octet-stream"
CSV_TYPES = {"text/csv", "text/plain", BINARY}
ZIP_TYPES = {"application/zip", "application/x-zip-compressed", BINARY}


class Rejected(Exception):
    def __init__(self, status: int, code: str, detail: str) -> None:
        super().__init__(detail)
        self.status, self.code, self.detail = status, code, detail


@dataclass(frozen=True)
class UploadKind:
    suffixes: tuple[str, ...]
    content_types: frozenset[str]
    check: Callable[[Path, str], dict[str, Any]]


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


def _check_mesh(path: Path, name: str) -> dict[str, Any]:
    import numpy as np
    import trimesh

    suffix = Path(name).suffix.lower().lstrip(".")
    try:
        # process=False and maintain_order=True: vertex order is the correspondence between scans.
        mesh = trimesh.load(str(path), file_type=suffix, process=False, maintain_order=True, force="mesh")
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


def _safe_members(archive: zipfile.ZipFile, name: str) -> list[str]:
    members = archive.namelist()
    for member in members:
        parts = PurePosixPath(member).parts
        if member.startswith(("/", "\\")) or ".." in parts or "\\" in member or ":" in member:
            raise Rejected(
                422, "invalid_bundle", f"{name!r}: member {member!r} would land outside the bundle"
            )
    bad = archive.testzip()
    if bad is not None:
        raise Rejected(422, "invalid_bundle", f"{name!r}: member {bad!r} is corrupt")
    return members


def _open_zip(path: Path, name: str) -> zipfile.ZipFile:
    try:
        return zipfile.ZipFile(path)
    except (zipfile.BadZipFile, OSError) as error:
        raise Rejected(422, "invalid_bundle", f"{name!r} is not a zip archive") from error


def _check_bundle(path: Path, name: str) -> dict[str, Any]:
    with _open_zip(path, name) as archive:
        members = _safe_members(archive, name)
        roots = [
            m for m in members if PurePosixPath(m).name == "project.json" and len(PurePosixPath(m).parts) <= 2
        ]
        if not roots:
            raise Rejected(422, "invalid_bundle", f"{name!r} has no project.json")
        try:
            project = json.loads(archive.read(roots[0]))
        except ValueError as error:
            raise Rejected(422, "invalid_bundle", f"{name!r}: project.json is not JSON ({error})") from error
    if not isinstance(project, dict):
        raise Rejected(422, "invalid_bundle", f"{name!r}: project.json must hold an object")
    meta: dict[str, Any] = {"files": len(members), "format": project.get("format")}
    try:
        from worker.engine.bundle import check_bundle
    except Exception:  # the bundle engine is optional: structural checks above still apply
        return meta
    from worker.engine.errors import InputError

    try:
        summary = check_bundle(str(path))
    except InputError as error:
        raise Rejected(422, "invalid_bundle", f"{name!r}: {error}") from error
    if isinstance(summary, dict):
        meta["summary"] = json.loads(json.dumps(summary, default=str))
    return meta


def _problem_json(data: bytes, label: str) -> dict[str, Any]:
    try:
        problem = json.loads(data)
    except ValueError as error:
        raise Rejected(422, "invalid_input", f"{label} is not JSON ({error})") from error
    if not isinstance(problem, dict) or "mesh" not in problem:
        raise Rejected(422, "invalid_input", f"{label} is not a simulation problem (no 'mesh')")
    return problem


def _check_problem(path: Path, name: str) -> dict[str, Any]:
    if name.lower().endswith(".json"):
        _problem_json(path.read_bytes(), repr(name))
        return {"problems": [name]}
    with _open_zip(path, name) as archive:
        members = set(_safe_members(archive, name))
        problems = sorted(m for m in members if m.endswith(".json") and "/" not in m)
        if not problems:
            raise Rejected(422, "invalid_input", f"{name!r} holds no PROBLEM .json at its top level")
        for member in problems:
            problem = _problem_json(archive.read(member), f"{name!r}:{member}")
            mesh = str(PurePosixPath(member).parent / str(problem["mesh"]))
            if PurePosixPath(mesh).as_posix().lstrip("./") not in {m.lstrip("./") for m in members}:
                raise Rejected(
                    422,
                    "invalid_input",
                    f"{name!r}:{member} names mesh {problem['mesh']!r}, which is not in the archive",
                )
    return {"problems": problems}


def _check_csv(path: Path, name: str) -> dict[str, Any]:
    try:
        text = path.read_bytes().decode("utf-8-sig")
    except UnicodeDecodeError as error:
        raise Rejected(422, "invalid_csv", f"{name!r} is not UTF-8 text") from error
    rows = list(csv.reader(io.StringIO(text)))
    rows = [row for row in rows if any(cell.strip() for cell in row)]
    if len(rows) < 2:
        raise Rejected(422, "invalid_csv", f"{name!r} needs a header and at least one data row")
    header, width = rows[0], len(rows[0])
    for number, row in enumerate(rows[1:], start=2):
        if len(row) != width:
            raise Rejected(
                422, "invalid_csv", f"{name!r} line {number}: {len(row)} fields, header has {width}"
            )
    numeric = 0
    for row in rows[1:]:
        for cell in row:
            try:
                numeric += math.isfinite(float(cell))
            except ValueError:
                pass
    if numeric == 0:
        raise Rejected(422, "invalid_csv", f"{name!r} has no numeric values")
    return {"columns": [cell.strip() for cell in header], "rows": len(rows) - 1}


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
    "problem": UploadKind((".zip", ".json"), frozenset(ZIP_TYPES | {"application/json"}), _check_problem),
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
