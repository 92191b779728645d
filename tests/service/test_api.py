"""The API's fixed points, authentication, isolation between users, and upload validation, against
the real service (uvicorn + database) on both SQLite and PostgreSQL."""

from __future__ import annotations

from pathlib import Path

import httpx
import pytest

from tests.service.stack import Stack

CUBE_OBJ = b"""v 0 0 0
v 10 0 0
v 0 10 0
v 0 0 10
f 1 3 2
f 1 2 4
f 1 4 3
f 2 3 4
"""


def stored_files(stack: Stack) -> list[Path]:
    """Everything in blob storage, staging area included."""
    return sorted(p for p in (stack.data_dir / "blobs").rglob("*") if p.is_file())


def test_health_needs_no_token(stack: Stack) -> None:
    with stack.client() as anonymous:
        response = anonymous.get("/api/health")
    assert response.status_code == 200
    assert response.json()["status"] == "ok"


def test_openapi_has_stable_operation_ids(stack: Stack) -> None:
    with stack.client() as anonymous:
        schema = anonymous.get("/api/openapi.json").json()
    ids = {op["operationId"] for path in schema["paths"].values() for op in path.values()}
    assert {
        "health",
        "create_project",
        "list_projects",
        "read_project",
        "upload_file",
        "create_job",
        "read_job",
        "cancel_job",
        "stream_job_events",
        "download_artifact",
    } <= ids


def test_bad_or_missing_token_is_401_with_error_model(stack: Stack) -> None:
    for headers in ({}, {"Authorization": "Bearer fc_not-a-real-token"}, {"Authorization": "Basic abc"}):
        response = httpx.get(f"{stack.url}/api/projects", headers=headers)
        assert response.status_code == 401
        body = response.json()
        assert body["code"] == "unauthorized" and body["detail"]
        assert response.headers["www-authenticate"] == "Bearer"


def test_projects_crud_and_pagination(stack: Stack, user: httpx.Client) -> None:
    created = [user.post("/api/projects", json={"name": f"face {i}"}) for i in range(3)]
    assert all(r.status_code == 201 for r in created)
    ids = [r.json()["id"] for r in created]
    listed = user.get("/api/projects")
    assert [p["id"] for p in listed.json()] == ids and listed.headers["x-total-count"] == "3"
    page = user.get("/api/projects", params={"limit": 2, "offset": 1})
    assert [p["id"] for p in page.json()] == ids[1:] and page.headers["x-total-count"] == "3"
    # the total rides on the rows; a page past the end counts separately and still knows it
    beyond = user.get("/api/projects", params={"limit": 2, "offset": 5})
    assert beyond.json() == [] and beyond.headers["x-total-count"] == "3"
    assert user.get(f"/api/projects/{ids[0]}").json()["name"] == "face 0"
    assert user.patch(f"/api/projects/{ids[0]}", json={"name": "renamed"}).json()["name"] == "renamed"
    assert user.delete(f"/api/projects/{ids[2]}").status_code == 204
    assert user.get(f"/api/projects/{ids[2]}").status_code == 404
    bad = user.post("/api/projects", json={"name": ""})
    assert bad.status_code == 422 and bad.json()["code"] == "validation_error"


def test_two_users_cannot_see_each_other(stack: Stack, user: httpx.Client) -> None:
    project = user.post("/api/projects", json={"name": "mine"}).json()
    upload = user.post(
        f"/api/projects/{project['id']}/files",
        params={"kind": "scan", "name": "neutral.obj"},
        content=CUBE_OBJ,
        headers={"Content-Type": "model/obj"},
    )
    assert upload.status_code == 201, upload.text
    file_id = upload.json()["id"]
    with stack.client(stack.new_user()) as other:
        assert other.get("/api/projects").json() == []
        for path in (
            f"/api/projects/{project['id']}",
            f"/api/projects/{project['id']}/files",
            f"/api/files/{file_id}",
            f"/api/files/{file_id}/content",
        ):
            response = other.get(path)
            assert response.status_code == 404, path
            assert response.json()["code"] == "not_found"
        assert other.delete(f"/api/projects/{project['id']}").status_code == 404
        assert (
            other.post(
                f"/api/projects/{project['id']}/files",
                params={"kind": "scan", "name": "x.obj"},
                content=CUBE_OBJ,
            ).status_code
            == 404
        )
    assert user.get(f"/api/files/{file_id}/content").content == CUBE_OBJ


def test_scan_upload_keeps_bytes_vertex_order_and_checksum(stack: Stack, user: httpx.Client) -> None:
    import hashlib

    project = user.post("/api/projects", json={"name": "scan"}).json()
    response = user.post(
        f"/api/projects/{project['id']}/files",
        params={"kind": "scan", "name": "n.obj"},
        content=CUBE_OBJ,
        headers={"Content-Type": "text/plain"},
    )
    assert response.status_code == 201, response.text
    row = response.json()
    assert row["sha256"] == hashlib.sha256(CUBE_OBJ).hexdigest()
    assert row["meta"]["vertices"] == 4 and row["meta"]["faces"] == 4
    assert row["meta"]["bounds_mm"] == [[0, 0, 0], [10, 10, 10]]
    assert user.get(f"/api/files/{row['id']}/content").content == CUBE_OBJ


def test_refused_uploads_leave_nothing_behind(stack: Stack, user: httpx.Client) -> None:
    project = user.post("/api/projects", json={"name": "refusals"}).json()
    url = f"/api/projects/{project['id']}/files"
    before = stored_files(stack)
    cases = [
        (
            "oversize",
            {"kind": "scan", "name": "big.obj"},
            b"v 0 0 0\n" * 600_000,
            "model/obj",
            413,
            "too_large",
        ),
        (
            "malformed",
            {"kind": "scan", "name": "bad.obj"},
            b"this is not a mesh\n",
            "model/obj",
            422,
            "invalid_mesh",
        ),
        (
            "no faces",
            {"kind": "scan", "name": "pts.obj"},
            b"v 0 0 0\nv 1 0 0\n",
            "model/obj",
            422,
            "invalid_mesh",
        ),
        (
            "wrong type",
            {"kind": "scan", "name": "n.obj"},
            CUBE_OBJ,
            "image/png",
            415,
            "unsupported_media_type",
        ),
        (
            "traversal",
            {"kind": "scan", "name": "../../etc/n.obj"},
            CUBE_OBJ,
            "model/obj",
            422,
            "validation_error",
        ),
        ("dotdot", {"kind": "scan", "name": "..n.obj"}, CUBE_OBJ, "model/obj", 422, "validation_error"),
        ("backslash", {"kind": "scan", "name": "a\\n.obj"}, CUBE_OBJ, "model/obj", 422, "validation_error"),
        ("suffix", {"kind": "scan", "name": "n.exe"}, CUBE_OBJ, "model/obj", 422, "validation_error"),
        (
            "bad zip",
            {"kind": "bundle", "name": "b.zip"},
            b"PK\x03\x04 broken",
            "application/zip",
            422,
            "invalid_bundle",
        ),
        (
            "bad csv",
            {"kind": "material", "name": "m.csv"},
            b"strain,stress\n",
            "text/csv",
            422,
            "invalid_csv",
        ),
    ]
    for label, params, body, content_type, status, code in cases:
        response = user.post(url, params=params, content=body, headers={"Content-Type": content_type})
        assert response.status_code == status, (label, response.text)
        assert response.json()["code"] == code, label
        assert response.json()["detail"], label
    assert user.get(url).json() == []
    assert stored_files(stack) == before


def test_chunked_oversize_upload_is_cut_off(stack: Stack, user: httpx.Client) -> None:
    """Without Content-Length the limit is enforced while streaming, and the partial file is removed."""
    project = user.post("/api/projects", json={"name": "stream"}).json()
    before = stored_files(stack)

    def body():  # type: ignore[no-untyped-def]
        for _ in range(80):
            yield b"v 0 0 0\n" * 8192  # 64 KiB chunks, 5 MiB in all > the 4 MiB test limit

    response = user.post(
        f"/api/projects/{project['id']}/files",
        params={"kind": "scan", "name": "big.obj"},
        content=body(),
        headers={"Content-Type": "model/obj"},
    )
    assert response.status_code == 413
    assert stored_files(stack) == before


def test_zip_with_path_traversal_member_is_refused(stack: Stack, user: httpx.Client) -> None:
    import io
    import zipfile

    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w") as archive:
        archive.writestr("project.json", '{"format": 1}')
        archive.writestr("../../escape.obj", CUBE_OBJ)
    project = user.post("/api/projects", json={"name": "zip"}).json()
    response = user.post(
        f"/api/projects/{project['id']}/files",
        params={"kind": "bundle", "name": "b.zip"},
        content=buffer.getvalue(),
        headers={"Content-Type": "application/zip"},
    )
    assert response.status_code == 422 and "outside" in response.json()["detail"]


def test_admin_only_user_creation(stack: Stack, user: httpx.Client) -> None:
    response = user.post("/api/users", json={"name": "intruder"})
    assert response.status_code == 403 and response.json()["code"] == "forbidden"
    assert user.get("/api/users/me").json()["is_admin"] is False


@pytest.mark.parametrize(
    "stack", ["sqlite"], indirect=True
)  # the fixture already bootstraps both via the CLI
def test_admin_cli_prints_working_token_on_last_line(
    stack: Stack, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    result = stack.run_cli("admin", "create-user", "cli-user")
    assert result.returncode == 0, result.stderr
    token = result.stdout.strip().splitlines()[-1]
    with stack.client(token) as client:
        assert client.get("/api/users/me").json()["name"] == "cli-user"

    # The refusal path in-process (same code as the console script, one interpreter start saved).
    from backend.core.config import get_settings
    from worker.cli.main import main

    for name in ("DATABASE_URL", "FACECLONING_DATA_DIR"):
        monkeypatch.setenv(name, stack.env[name])
    get_settings.cache_clear()
    try:
        assert main(["admin", "create-user", "cli-user"]) == 2
    finally:
        get_settings.cache_clear()
    error = capsys.readouterr().err
    assert "already exists" in error and "Traceback" not in error
