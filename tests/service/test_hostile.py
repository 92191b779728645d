"""Hostile input through the real service: names and paths that try to leave their folder, archives
and CSVs that try to make the API decompress or parse without bound, parameters that try to make one
job occupy the workers for ever. Each refusal is one 4xx with a `detail`, and stores nothing."""

from __future__ import annotations

import io
import json
import sys
import zipfile
from pathlib import Path

import httpx
import pytest

from tests.service.problems import ENDLESS_POSE, bar_poses_zip
from tests.service.stack import Stack

HERE = Path(__file__).parent


def bar_members() -> dict[str, bytes]:
    with zipfile.ZipFile(io.BytesIO(bar_poses_zip(1))) as source:
        return {name: source.read(name) for name in source.namelist()}


def pose(mesh: str = "bar.vtu", **changes: object) -> bytes:
    problem = json.loads(bar_members()["pose_0.json"])
    problem["mesh"] = mesh
    problem.update(changes)
    return json.dumps(problem).encode()


def zip_of(members: dict[str, bytes], compression: int = zipfile.ZIP_STORED) -> bytes:
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", compression) as archive:
        for name, data in members.items():
            archive.writestr(name, data)
    return buffer.getvalue()


def new_project(client: httpx.Client) -> int:
    return client.post("/api/projects", json={"name": "hostile"}).json()["id"]


def upload(
    client: httpx.Client, project: int, kind: str, name: str, body: bytes, content_type: str
) -> httpx.Response:
    return client.post(
        f"/api/projects/{project}/files",
        params={"kind": kind, "name": name},
        content=body,
        headers={"Content-Type": content_type},
    )


def refused(response: httpx.Response, status: int = 422) -> str:
    assert response.status_code == status, response.text
    detail = response.json()["detail"]
    assert detail and "Traceback" not in detail
    return detail


def test_problem_member_whose_stem_is_dotdot_is_refused(stack: Stack, user: httpx.Client) -> None:
    """`...json` has the stem `..`: as a step key it named the scratch folder's parent."""
    project = new_project(user)
    for member in ("...json", ".hidden.json", "-.json"):
        body = zip_of({"bar.vtu": bar_members()["bar.vtu"], member: pose()})
        detail = refused(upload(user, project, "problem", "p.zip", body, "application/zip"))
        assert repr(member) in detail, detail
    assert user.get(f"/api/projects/{project}/files").json() == []


def test_pose_name_dotdot_is_refused(stack: Stack, user: httpx.Client) -> None:
    project = new_project(user)
    for name in ("..", ".", ".x", "a/b"):
        response = user.post(
            f"/api/projects/{project}/jobs",
            json={
                "kind": "simulate-pose",
                "params": {"bundle": 1, "poses": [{"name": name, "actuation": []}]},
            },
        )
        assert "poses.0.name" in refused(response), name


@pytest.mark.parametrize(
    "mesh", ["./../x/bar.vtu", "../bar.vtu", "/x/bar.vtu", "x/../../bar.vtu", "x\\bar.vtu"]
)
def test_problem_mesh_outside_its_folder_is_refused(stack: Stack, user: httpx.Client, mesh: str) -> None:
    mesh_bytes = bar_members()["bar.vtu"]
    body = zip_of({"bar.vtu": mesh_bytes, "x/bar.vtu": mesh_bytes, "pose_0.json": pose(mesh)})
    detail = refused(upload(user, new_project(user), "problem", "p.zip", body, "application/zip"))
    assert "mesh" in detail and str(stack.data_dir) not in detail


def test_single_json_problem_kind_is_gone(stack: Stack, user: httpx.Client) -> None:
    """A lone PROBLEM.json can never find its mesh on a worker: only zips are problems."""
    detail = refused(upload(user, new_project(user), "problem", "p.json", pose(), "application/json"))
    assert ".zip" in detail


def test_engine_refuses_mesh_outside_the_problem_folder(tmp_path: Path) -> None:
    from worker.engine.errors import InputError
    from worker.engine.simulate import simulate_problem

    (tmp_path / "bar.vtu").write_bytes(bar_members()["bar.vtu"])
    folder = tmp_path / "problem"
    folder.mkdir()
    for mesh in ("../bar.vtu", str(tmp_path / "bar.vtu"), "missing.vtu"):
        (folder / "p.json").write_bytes(pose(mesh))
        with pytest.raises(InputError) as caught:
            simulate_problem(folder / "p.json", tmp_path / "out")
        assert "mesh" in str(caught.value) and str(tmp_path) not in str(caught.value), mesh


def test_load_steps_are_bounded(stack: Stack, user: httpx.Client) -> None:
    body = zip_of({"bar.vtu": bar_members()["bar.vtu"], "pose_0.json": pose(load_steps=10**6)})
    assert "load_steps" in refused(
        upload(user, new_project(user), "problem", "p.zip", body, "application/zip")
    )


def test_zip_bomb_is_refused_from_its_headers(stack: Stack, user: httpx.Client) -> None:
    """20 MB of spaces deflate to 20 kB; the test stack allows 16 MB unzipped."""
    bomb = b'{"format": 1' + b" " * (20 * 2**20) + b"}"
    body = zip_of({"project.json": bomb}, zipfile.ZIP_DEFLATED)
    assert len(body) < 100_000
    project = new_project(user)
    detail = refused(upload(user, project, "bundle", "b.zip", body, "application/zip"))
    assert "uncompressed" in detail
    ratio = zip_of({"project.json": b'{"format": 1}', "pad.bin": b"\0" * 2**21}, zipfile.ZIP_DEFLATED)
    assert "ratio" in refused(upload(user, project, "bundle", "r.zip", ratio, "application/zip"))
    many = zip_of({"project.json": b'{"format": 1}', **{f"f{i}.txt": b"x" for i in range(1001)}})
    assert "members" in refused(upload(user, project, "bundle", "m.zip", many, "application/zip"))
    assert user.get(f"/api/projects/{project}/files").json() == []


def test_zip_declaring_too_many_members_is_refused_before_its_directory_is_read(
    stack: Stack, user: httpx.Client
) -> None:
    """Reading a central directory costs memory per member (a 200 MB zip of empty members holds
    millions), so the count in the end record is judged first."""
    data = bytearray(zip_of({"project.json": b'{"format": 1}'}))
    end = data.rfind(b"PK\x05\x06")
    data[end + 8 : end + 12] = (60_000).to_bytes(2, "little") * 2  # entries on this disk, in all
    detail = refused(upload(user, new_project(user), "bundle", "b.zip", bytes(data), "application/zip"))
    assert "60000 members" in detail


def test_zip_member_larger_than_its_header_says_is_refused(stack: Stack, user: httpx.Client) -> None:
    """A central directory that understates a member's size must not let it decompress further."""
    data = bytearray(zip_of({"project.json": b'{"format": 1}' + b" " * 100_000}, zipfile.ZIP_DEFLATED))
    with zipfile.ZipFile(io.BytesIO(bytes(data))) as archive:
        info = archive.infolist()[0]
    central = data.rfind(b"PK\x01\x02")
    data[central + 24 : central + 28] = (13).to_bytes(4, "little")  # uncompressed size: 13 bytes
    local = info.header_offset
    data[local + 22 : local + 26] = (13).to_bytes(4, "little")
    refused(upload(user, new_project(user), "bundle", "b.zip", bytes(data), "application/zip"))


def test_csv_with_a_huge_field_is_a_422(stack: Stack, user: httpx.Client) -> None:
    project = new_project(user)
    body = b"strain,stress\n0," + b"1" * 200_000 + b"\n0.1,2\n"
    assert "characters" in refused(upload(user, project, "material", "m.csv", body, "text/csv"))
    rows = b"strain,stress\n" + b"0.1,2\n" * 200_001  # the default allows 200,000 rows
    assert "rows" in refused(upload(user, project, "material", "r.csv", rows, "text/csv"))
    assert user.get(f"/api/projects/{project}/files").json() == []


def test_obj_upload_does_not_follow_mtllib(tmp_path: Path) -> None:
    """The check reads the scan alone: an `mtllib` naming another file on the server is not opened."""
    from backend import uploads
    from backend.core.config import Settings

    secret = tmp_path / "secret.mtl"
    secret.write_text("newmtl x\nKd 1 0 0\n")
    scan = tmp_path / "scan.obj"
    scan.write_text(
        f"mtllib {secret.name}\nmtllib ../../../../../../{secret}\nusemtl x\n"
        "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n"
    )
    opened: list[str] = []

    def audit(event: str, args: tuple) -> None:  # type: ignore[type-arg]
        if event == "open" and isinstance(args[0], str | Path) and str(args[0]).endswith(".mtl"):
            opened.append(str(args[0]))

    sys.addaudithook(audit)
    meta = uploads.KINDS["scan"].check(scan, "scan.obj", uploads.Limits.of(Settings()))
    assert meta["faces"] == 1 and opened == []


def test_job_step_count_is_bounded(stack: Stack, user: httpx.Client) -> None:
    """Jobs have at most 256 steps by default; a 257-pose problem is a 422 at submission."""
    project = new_project(user)
    members = {"bar.vtu": bar_members()["bar.vtu"], **{f"p{i}.json": pose() for i in range(257)}}
    problem = upload(user, project, "problem", "p.zip", zip_of(members), "application/zip")
    assert problem.status_code == 201, problem.text
    response = user.post(
        f"/api/projects/{project}/jobs",
        json={"kind": "simulate", "params": {"problem": problem.json()["id"]}},
    )
    assert "257 steps" in refused(response)
    assert user.get(f"/api/projects/{project}/jobs").json() == []


def test_admin_cancels_another_users_job(stack: Stack, user: httpx.Client) -> None:
    """A job that would run for minutes: only its owner and an admin can stop it."""
    from tests.service.test_jobs import wait_state

    project = new_project(user)
    endless = bar_poses_zip(1, **ENDLESS_POSE)
    problem = upload(user, project, "problem", "p.zip", endless, "application/zip").json()
    job = user.post(
        f"/api/projects/{project}/jobs", json={"kind": "simulate", "params": {"problem": problem["id"]}}
    ).json()
    with stack.client(stack.new_user()) as other:
        assert other.post(f"/api/jobs/{job['id']}/cancel").status_code == 404
    with stack.client(stack.admin_token) as admin:
        response = admin.post(f"/api/jobs/{job['id']}/cancel")
    assert response.status_code == 202, response.text
    assert response.json()["state"] in ("cancelling", "cancelled")
    assert wait_state(user, job["id"], ("succeeded", "failed", "cancelled"))["state"] == "cancelled"
    log = user.get(f"/api/jobs/{job['id']}/log", params={"limit": 200}).json()
    assert any("cancel requested by admin" in e["data"].get("message", "") for e in log)


def test_bundle_export_emits_no_entry_outside_the_bundle(stack: Stack, user: httpx.Client) -> None:
    """Even an artifact recorded under a hostile name (as older workers could) stays inside."""
    from backend import crud
    from backend.core.config import Settings
    from backend.db import session_factory
    from backend.models import Artifact, File, Job
    from backend.storage import BlobStore

    project = new_project(user)
    settings = Settings(database_url=stack.env["DATABASE_URL"], data_dir=stack.data_dir)
    source = stack.data_dir / "hostile-bundle.zip"
    source.write_bytes(zip_of({"project.json": b'{"format": 1}'}))
    sha256, size = BlobStore(settings.blob_dir).put_file(source)
    with session_factory(settings)() as session:
        crud.ensure_blob(session, sha256, size)
        session.add(
            File(
                project_id=project,
                kind="bundle",
                name="b.zip",
                sha256=sha256,
                size_bytes=size,
                content_type="application/zip",
                meta={},
            )
        )
        job = Job(project_id=project, kind="mesh", params={}, state="succeeded")
        session.add(job)
        session.flush()
        for name in ("../../project.json", "../../../escape.txt", "/abs.txt", "ok/result.json"):
            session.add(
                Artifact(job_id=job.id, name=name, sha256=sha256, size_bytes=size, content_type="text/plain")
            )
        session.commit()
    exported = user.get(f"/api/projects/{project}/bundle")
    assert exported.status_code == 200
    with zipfile.ZipFile(io.BytesIO(exported.content)) as archive:
        names = archive.namelist()
    # zipfile itself folds `..` away, so a hostile name would become a second project.json or land
    # at the top: every result must stay under results/
    assert names == ["project.json", f"results/{job.id}-mesh/ok/result.json"], names


def test_step_folders_stay_inside_their_root(tmp_path: Path) -> None:
    from worker.engine.errors import InputError
    from worker.tasks.jobs import step_dir

    assert step_dir(tmp_path, 7, "pose_1") == tmp_path / "7" / "pose_1"
    for key in ("..", ".", "", "a/b", "../x", "/etc"):
        with pytest.raises(InputError):
            step_dir(tmp_path, 7, key)


def test_responses_carry_security_headers(stack: Stack, user: httpx.Client) -> None:
    """No sniffing a download into HTML, no framing (clickjacking), scripts only from the app itself.
    The Swagger page loads its scripts from a CDN, so it alone goes without the CSP."""
    for response in (user.get("/api/health"), user.get("/api/projects"), user.get("/api/files/999999")):
        assert response.headers["x-content-type-options"] == "nosniff"
        assert response.headers["x-frame-options"] == "DENY"
        csp = response.headers["content-security-policy"]
        assert "default-src 'self'" in csp and "frame-ancestors 'none'" in csp
    docs = user.get("/api/docs")
    assert docs.status_code == 200 and "content-security-policy" not in docs.headers
    assert docs.headers["x-frame-options"] == "DENY"


def test_meshes_over_the_tet_bound_are_refused_at_upload(stack: Stack, user: httpx.Client) -> None:
    # A VTU declaring 10^9 cells: refused from its header, before anything parses the mesh (a problem's
    # mesh, and a bundle's skin before the bundle check reads it).
    members = bar_members()
    huge = members["bar.vtu"].replace(b'NumberOfCells="192"', b'NumberOfCells="1000000000"')
    project = new_project(user)
    detail = refused(
        upload(user, project, "problem", "p.zip", zip_of({**members, "bar.vtu": huge}), "application/zip")
    )
    assert "'bar.vtu' has 1000000000 cells; at most 500000 tetrahedra allowed" in detail
    bundle = zip_of({"project.json": b'{"format": "facecloning-bundle/1"}', "skin/skin.vtu": huge})
    detail = refused(upload(user, project, "bundle", "b.zip", bundle, "application/zip"))
    assert "'skin/skin.vtu' has 1000000000 cells" in detail
    assert user.get(f"/api/projects/{project}/files").json() == []


def test_engine_refuses_a_mesh_over_its_tet_bound(tmp_path: Path) -> None:
    from worker.engine.errors import InputError
    from worker.engine.simulate import simulate_problem

    for name, data in bar_members().items():
        (tmp_path / name).write_bytes(data)
    with pytest.raises(InputError, match=r"^mesh bar.vtu has 192 tetrahedra; at most 191 allowed$"):
        simulate_problem(tmp_path / "pose_0.json", tmp_path / "out", max_tets=191)
    assert not (tmp_path / "out").exists()


def test_mesh_bundle_refuses_a_mesh_past_the_tet_bound(tmp_path: Path) -> None:
    # A mesh the lower bound let through is counted too (here the bundle's ready one).
    from tests.service.small_bundle import build_small_bundle
    from worker.engine.bundle import mesh_bundle
    from worker.engine.errors import InputError

    bundle = build_small_bundle(tmp_path / "bundle")
    with pytest.raises(InputError, match=r"^the skin mesh has \d+ tetrahedra; at most 10 allowed"):
        mesh_bundle(bundle, tmp_path / "out", max_tets=10)
    assert not (tmp_path / "out" / "skin.vtu").exists()


@pytest.mark.parametrize(
    ("limit", "refusal"),
    [
        ({"FACECLONING_BUNDLE_CHECK_TIME_LIMIT_S": "0.3"}, "the bundle check ran past its 0.3 s"),
        ({"FACECLONING_BUNDLE_CHECK_MEMORY_MB": "200"}, "the bundle check needed more than its 200 MB"),
    ],
)
def test_the_bundle_check_runs_apart_within_limits(tmp_path: Path, limit: dict, refusal: str) -> None:
    # The engine's geometry check ran in the API's process, unbounded in memory and time; now in a
    # child under limits (tiny here, so the small test bundle is over them), and the API answers on.
    from tests.service.small_bundle import build_small_bundle
    from tests.service.stack import zipped
    from tests.service.test_faults import started_stack

    bundle = zipped(build_small_bundle(tmp_path / "bundle"))
    with started_stack("sqlite", tmp_path / "stack", limit) as stack:
        with stack.client(stack.new_user()) as user:
            project = new_project(user)
            detail = refused(upload(user, project, "bundle", "b.zip", bundle, "application/zip"))
            assert detail == f"'b.zip': {refusal}"
            assert user.get(f"/api/projects/{project}/files").json() == []
            assert user.get("/api/health").status_code == 200
