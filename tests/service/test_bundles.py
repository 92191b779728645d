"""Project bundles through the service: the demo bundle (the engine's real one) uploads as a zip, is
validated by the engine's `check_bundle` (its summary lands in the file's meta), and the project
exports as a zip holding the same bundle files; a bundle the engine refuses is a 422."""

from __future__ import annotations

import io
import json
import sys
import zipfile
from pathlib import Path

import httpx
import pytest

from tests.service.stack import Stack, zipped

sys.path.insert(0, str(Path(__file__).parents[1] / "engine" / "demo"))
import demo_skin  # noqa: E402  (the demo bundle, built once per test session)


@pytest.mark.parametrize("stack", ["sqlite"], indirect=True)
def test_bundle_import_and_export(stack: Stack, user: httpx.Client) -> None:
    folder = demo_skin.demo_bundle_dir()
    data = zipped(folder)
    assert len(data) < 4 * 1024 * 1024, "the test stack's upload limit is 4 MiB"
    project = user.post("/api/projects", json={"name": "demo"}).json()
    url = f"/api/projects/{project['id']}/files"
    assert user.get(f"/api/projects/{project['id']}/bundle").status_code == 409
    response = user.post(
        url,
        params={"kind": "bundle", "name": "demo.zip"},
        content=data,
        headers={"Content-Type": "application/zip"},
        timeout=300,
    )
    assert response.status_code == 201, response.text
    meta = response.json()["meta"]
    targets = [t["name"] for t in json.loads((folder / "project.json").read_text())["targets"]]
    assert meta["summary"]["format"] == 1 and len(meta["summary"]["actuators"]) == 18
    exported = user.get(f"/api/projects/{project['id']}/bundle")
    assert exported.status_code == 200 and exported.headers["content-type"] == "application/zip"
    with (
        zipfile.ZipFile(io.BytesIO(exported.content)) as archive,
        zipfile.ZipFile(io.BytesIO(data)) as original,
    ):
        assert set(original.namelist()) <= set(archive.namelist())
        assert archive.read("project.json") == original.read("project.json")
        assert [t["name"] for t in json.loads(archive.read("project.json"))["targets"]] == targets

    broken = json.loads((folder / "project.json").read_text())
    del broken["skin"]
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w") as archive:
        archive.writestr("project.json", json.dumps(broken))
    refused = user.post(
        url,
        params={"kind": "bundle", "name": "broken.zip"},
        content=buffer.getvalue(),
        headers={"Content-Type": "application/zip"},
    )
    assert refused.status_code == 422 and refused.json()["code"] == "invalid_bundle"
    assert "skin" in refused.json()["detail"]
