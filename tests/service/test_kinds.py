"""Every bundle and material job kind through the whole service — mesh, simulate-pose, fit-actuation,
optimize, refine, mold, fit-material — submitted over HTTP, run by a real Celery worker on a real Redis,
reporting progress, and yielding artifacts whose content is checked against what is known about the
input: the small bundle's target was simulated at a known actuation (`small_bundle`), so simulating
that actuation reproduces it and fitting the actuation recovers it. Bad parameters are refused at
submission with a 422 and a `detail`, or end in a failed job whose `error` says why (never a 500).

These run on SQLite only: the database paths they use are the simulate kind's, which test_jobs runs
on both databases, and the engine work is the same either way.
"""

from __future__ import annotations

import io
import json
import re
import tempfile
import zipfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest

from tests.service import small_bundle
from tests.service.stack import Stack
from tests.service.test_jobs import wait_state

pytestmark = [pytest.mark.integration, pytest.mark.parametrize("stack", ["sqlite"], indirect=True)]

FINAL = ("succeeded", "failed", "cancelled")
MATERIALS_CSV = "srmd_ecoflex_00_30_uniaxial.csv"


@pytest.fixture(scope="module")
def bundle_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return small_bundle.build_small_bundle(tmp_path_factory.mktemp("small") / "bundle")


@pytest.fixture()
def project(user: httpx.Client) -> int:
    return user.post("/api/projects", json={"name": "kinds"}).json()["id"]


def upload(client: httpx.Client, project: int, kind: str, name: str, data: bytes, content_type: str) -> int:
    response = client.post(
        f"/api/projects/{project}/files",
        params={"kind": kind, "name": name},
        content=data,
        headers={"Content-Type": content_type},
        timeout=120,
    )
    assert response.status_code == 201, response.text
    return response.json()["id"]


def upload_bundle(
    client: httpx.Client, project: int, folder: Path, meshed: bool = True, **changes: Any
) -> int:
    """The bundle as a zip; without its ready mesh when not `meshed`; `changes` replace project.json
    sections (e.g. design=...)."""
    data = json.loads((folder / "project.json").read_text())
    if not meshed:
        del data["skin"]["mesh"]
    data.update(changes)
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", zipfile.ZIP_DEFLATED) as archive:
        for path in sorted(folder.rglob("*")):
            name = path.relative_to(folder).as_posix()
            if path.is_file() and name != "project.json" and (meshed or name != "skin.vtu"):
                archive.write(path, name)
        archive.writestr("project.json", json.dumps(data))
    return upload(client, project, "bundle", "small.zip", buffer.getvalue(), "application/zip")


def submit(client: httpx.Client, project: int, kind: str, params: dict[str, Any]) -> httpx.Response:
    return client.post(f"/api/projects/{project}/jobs", json={"kind": kind, "params": params})


def run_job(
    client: httpx.Client, project: int, kind: str, params: dict[str, Any], timeout_s: float = 180
) -> dict:
    response = submit(client, project, kind, params)
    assert response.status_code == 201, response.text
    return wait_state(client, response.json()["id"], FINAL, timeout_s=timeout_s)


def succeeded(client: httpx.Client, project: int, kind: str, params: dict[str, Any]) -> dict:
    job = run_job(client, project, kind, params)
    assert job["state"] == "succeeded", job["error"]
    assert job["steps_done"] == job["steps_total"] and job["finished_at"]
    return job


def refused(client: httpx.Client, project: int, kind: str, params: dict[str, Any], *fragments: str) -> None:
    """Refused at submission: a 422 whose detail names what is wrong; no job is recorded."""
    before = len(client.get(f"/api/projects/{project}/jobs").json())
    response = submit(client, project, kind, params)
    assert response.status_code == 422, (params, response.text)
    body = response.json()
    assert body["code"] == "validation_error"
    for fragment in fragments:
        assert fragment in body["detail"], (fragment, body["detail"])
    assert len(client.get(f"/api/projects/{project}/jobs").json()) == before


def failed(client: httpx.Client, project: int, kind: str, params: dict[str, Any], *fragments: str) -> dict:
    """Accepted, then failed on the worker with a reason (the engine refused its input), no artifacts."""
    job = run_job(client, project, kind, params)
    assert job["state"] == "failed"
    assert "internal error" not in job["error"], job["error"]
    # The engine names the file, not the worker's scratch folder it read it from (the service cuts a
    # path to its last part, which would still show a message naming the folder itself: "attempt-1").
    assert not re.search(r"scratch|attempt-\d", job["error"]), job["error"]
    for fragment in fragments:
        assert fragment in job["error"], (fragment, job["error"])
    assert client.get(f"/api/jobs/{job['id']}/artifacts").json() == []
    return job


def progress_stages(client: httpx.Client, job_id: int) -> set[str]:
    log = client.get(f"/api/jobs/{job_id}/log", params={"limit": 200}).json()
    return {event["data"]["stage"] for event in log if event["kind"] == "progress"}


def artifacts(client: httpx.Client, job_id: int) -> dict[str, int]:
    rows = client.get(f"/api/jobs/{job_id}/artifacts", params={"limit": 200}).json()
    names = [row["name"] for row in rows]
    assert len(names) == len(set(names))
    assert all(row["size_bytes"] > 0 for row in rows)
    return {row["name"]: row["id"] for row in rows}


def download(client: httpx.Client, artifact_id: int) -> bytes:
    response = client.get(f"/api/artifacts/{artifact_id}")
    assert response.status_code == 200
    return response.content


class downloaded:
    """An artifact written to a temporary file, for readers that want a path."""

    def __init__(self, client: httpx.Client, artifact_id: int, suffix: str) -> None:
        self.file = tempfile.NamedTemporaryFile(suffix=suffix)
        self.file.write(download(client, artifact_id))
        self.file.flush()

    def __enter__(self) -> Path:
        return Path(self.file.name)

    def __exit__(self, *_exc: object) -> None:
        self.file.close()


def no_server_paths(stack: Stack, job: dict) -> None:
    text = json.dumps(job["summary"])
    assert str(stack.data_dir) not in text and "/tmp/" not in text, "no server paths in what clients see"


def test_mesh_job_past_the_tet_bound_fails_before_meshing(
    stack: Stack, user: httpx.Client, project: int, bundle_dir: Path
) -> None:
    """0.3 mm over the cap's ~40 cm³ is at least ~10⁷ regular tets: refused before fTetWild runs."""
    bundle = upload_bundle(user, project, bundle_dir, meshed=False)
    job = failed(user, project, "mesh", {"bundle": bundle, "target_edge_mm": 0.3}, "at most 500000 allowed")
    assert job["error"].startswith("main: target_edge_mm 0.3 would mesh the skin ("), job["error"]
    assert "tetrahedralize" not in progress_stages(user, job["id"])


def test_mesh_job(stack: Stack, user: httpx.Client, project: int, bundle_dir: Path) -> None:
    """fTetWild meshes the cap's shell: a valid tagged mesh whose outer nodes are the scan's vertices."""
    from worker.engine.geometry import read_skin_vtu

    bundle = upload_bundle(user, project, bundle_dir, meshed=False)
    refused(user, project, "mesh", {"bundle": bundle, "target_edge_mm": 0.1}, "target_edge_mm")
    refused(user, project, "mesh", {"bundle": bundle, "edge": 7}, "edge")
    job = succeeded(
        user, project, "mesh", {"bundle": bundle, "target_edge_mm": small_bundle.EDGE_MM, "epsilon_rel": 2e-3}
    )
    assert "tetrahedralize" in progress_stages(user, job["id"])
    names = artifacts(user, job["id"])
    assert {"skin.vtu", "embedding.npz", "shell.ply", "summary.json"} <= set(names)
    quality = job["summary"]["mesh"]
    assert quality["tets"] > 100 and quality["inverted_tets"] == 0 and quality["degenerate_tets"] == 0
    assert quality["hausdorff_mm"] < 0.5
    no_server_paths(stack, job)
    with downloaded(user, names["skin.vtu"], ".vtu") as path:
        mesh = read_skin_vtu(path)
    assert mesh.n_tets == quality["tets"]
    # The shell lies between two concentric spheres: outer nodes on the scan's, inner ones on the
    # head's (within the facets' sag and fTetWild's envelope).
    radius = np.linalg.norm(mesh.points_mm, axis=1)
    outer_r = radius[mesh.outer & ~mesh.inner]
    inner_r = radius[mesh.inner & ~mesh.outer]
    head_r = small_bundle.RADIUS_MM - small_bundle.THICKNESS_MM
    assert outer_r.size >= len(small_bundle.outer_vertices(bundle_dir)) // 2 and inner_r.size > 0
    assert np.abs(outer_r - small_bundle.RADIUS_MM).max() < 0.6
    assert np.abs(inner_r - head_r).max() < 0.6
    written = json.loads(download(user, names["summary.json"]))
    assert written["mesh"]["tets"] == quality["tets"]
    assert written["bundle"] == "small.zip", "the bundle by the name it was uploaded as, no scratch folder"


def test_simulate_pose_job(stack: Stack, user: httpx.Client, project: int, bundle_dir: Path) -> None:
    """One step per pose. The target was simulated at lift = TARGET_LIFT_MM, so that pose reproduces it;
    rest leaves the face at rest; the target's hand-set actuation lands in between."""
    from worker.engine.geometry import load_surface

    bundle = upload_bundle(user, project, bundle_dir)
    target, lift = small_bundle.TARGET, small_bundle.TARGET_LIFT_MM
    poses = [
        {"name": "rest", "actuation": [0.0]},
        {"name": "made", "actuation": [lift], "target": target},
        {"name": "hand", "target": target},
    ]
    job = succeeded(user, project, "simulate-pose", {"bundle": bundle, "poses": poses})
    assert job["steps_total"] == 3 and "simulate" in progress_stages(user, job["id"])
    names = artifacts(user, job["id"])
    assert set(names) == {
        f"{p['name']}/{f}" for p in poses for f in ("deformed.vtu", "deformed_outer.ply", "summary.json")
    }
    summaries = job["summary"]["poses"]
    assert all(s["solver"]["converged"] for s in summaries.values())
    # The target went through a PLY file (float32 coordinates: ~3e-6 mm at 50 mm) and the solver's
    # tolerance; anything near 1e-4 mm is the same surface.
    assert summaries["made"]["target"]["error_max_mm"] < 1e-4
    assert summaries["hand"]["actuation"] == {"lift": small_bundle.HAND_SET_LIFT_MM}
    assert (
        0.1 < summaries["hand"]["target"]["error_mean_mm"] < summaries["hand"]["target"]["rest_error_mean_mm"]
    )
    scan = small_bundle.outer_vertices(bundle_dir)
    with downloaded(user, names["rest/deformed_outer.ply"], ".ply") as path:
        rest = load_surface(path).vertices_mm
    assert rest.shape == scan.shape and np.abs(rest - scan).max() < 1e-4
    with downloaded(user, names["made/deformed_outer.ply"], ".ply") as path:
        made = load_surface(path).vertices_mm
    expected = load_surface(bundle_dir / "targets" / f"{target}.ply").vertices_mm
    assert np.abs(made - expected).max() < 1e-4

    url = {"bundle": bundle}
    refused(
        user,
        project,
        "simulate-pose",
        {**url, "poses": [{"name": "x", "target": "yawn"}]},
        "poses.0.target",
        "no target named 'yawn'",
    )
    refused(
        user,
        project,
        "simulate-pose",
        {**url, "poses": [{"name": "x", "actuation": [1.0, 2.0]}]},
        "2 values given, the head has 1 actuators (lift)",
    )
    refused(user, project, "simulate-pose", {**url, "poses": [{"name": "x"}]}, "give an actuation")
    refused(
        user,
        project,
        "simulate-pose",
        {**url, "poses": [{"name": "../x", "actuation": [1.0]}]},
        "poses.0.name",
    )
    refused(
        user, project, "simulate-pose", {**url, "poses": [{"name": "a", "actuation": [1.0]}] * 2}, "unique"
    )
    failed(
        user,
        project,
        "simulate-pose",
        {**url, "poses": [{"name": "far", "actuation": [9.0]}]},
        "far: ",
        "lift = 9 is outside its range [0, 4]",
    )


def test_fit_actuation_job(stack: Stack, user: httpx.Client, project: int, bundle_dir: Path) -> None:
    """Fitting the target's actuation from its hand-set 1 mm recovers the 3 mm it was made with."""
    bundle = upload_bundle(user, project, bundle_dir)
    target = small_bundle.TARGET
    job = succeeded(
        user, project, "fit-actuation", {"bundle": bundle, "targets": [target], "max_iterations": 4}
    )
    assert "actuation" in progress_stages(user, job["id"])
    names = artifacts(user, job["id"])
    assert {
        f"{target}/result.json",
        f"{target}/poses/{target}.ply",
        f"{target}/optimized_skin.vtu",
        f"{target}/convergence_actuation.json",
    } <= set(names)
    result = json.loads(download(user, names[f"{target}/result.json"]))
    assert result["what"] == "actuation" and result["method"] == "adjoint" and result["thickness"] is None
    [pose] = result["poses"]
    assert pose["actuation"]["lift"] == pytest.approx(small_bundle.TARGET_LIFT_MM, abs=0.15)
    assert pose["error_mm_after"]["mean"] < 0.25 * pose["error_mm_before"]["mean"]
    assert job["summary"]["poses"][target]["poses"][0]["actuation"] == pose["actuation"]
    no_server_paths(stack, job)

    refused(user, project, "fit-actuation", {"bundle": bundle, "targets": ["yawn"]}, "no target named 'yawn'")
    refused(
        user, project, "fit-actuation", {"bundle": bundle, "targets": [target], "method": "newton"}, "method"
    )
    refused(user, project, "fit-actuation", {"bundle": bundle, "targets": []}, "targets")


def test_optimize_job(stack: Stack, user: httpx.Client, project: int, bundle_dir: Path) -> None:
    """Actuation, then thickness, then actuation again: every output promised, the thickness within
    the design's bounds, the error lower than at the hand-set actuation."""
    bundle = upload_bundle(user, project, bundle_dir)
    job = succeeded(user, project, "optimize", {"bundle": bundle, "what": "both", "max_iterations": 2})
    stages = progress_stages(user, job["id"])
    assert {"setup", "actuation", "thickness"} <= stages, stages
    names = artifacts(user, job["id"])
    assert {
        "result.json",
        f"errors/{small_bundle.TARGET}.json",
        f"errors/{small_bundle.TARGET}.png",
        "thickness.png",
        "optimized_skin.vtu",
        "inner_surface.stl",
        f"poses/{small_bundle.TARGET}.ply",
        "convergence_actuation.json",
        "convergence_thickness.json",
        "convergence_actuation_refit.json",
    } <= set(names)
    result = json.loads(download(user, names["result.json"]))
    assert result == job["summary"]
    assert result["what"] == "both" and result["iterations"] >= 1
    thickness = result["thickness"]
    design = json.loads((bundle_dir / "project.json").read_text())["design"]
    assert len(thickness["alpha"]) == design["thickness_samples"]
    assert thickness["min_thickness_mm"] >= design["min_thickness_mm"] - 1e-6
    [pose] = result["poses"]
    assert pose["error_mm_after"]["mean"] < pose["error_mm_before"]["mean"]

    refused(user, project, "optimize", {"bundle": bundle, "what": "everything"}, "what")
    refused(user, project, "optimize", {"bundle": bundle, "poses": ["yawn"]}, "no target named 'yawn'")
    refused(user, project, "optimize", {"bundle": bundle, "max_iterations": 0}, "max_iterations")
    refused(user, project, "optimize", {"bundle": bundle, "select_poses": 2}, "cannot select 2 poses from 1")
    refused(
        user, project, "optimize", {"bundle": bundle, "what": "actuation", "select_poses": 1}, "select_poses"
    )
    thick = upload_bundle(user, project, bundle_dir, design={**design, "min_thickness_mm": 50.0})
    failed(
        user, project, "optimize", {"bundle": thick, "what": "thickness"}, "main: ", "above the available gap"
    )


def test_optimize_starts_from_a_fit_actuation_job(
    stack: Stack, user: httpx.Client, project: int, bundle_dir: Path
) -> None:
    """`actuation_from` (the CLI's `--actuation-from`): the thickness run starts at the fitted 3 mm, not
    the bundle's hand-set 1 mm, and from the fit's own equilibrium, so its 'before' error is the fit's
    'after' error. A job of another kind is refused at submission."""
    bundle = upload_bundle(user, project, bundle_dir)
    target = small_bundle.TARGET
    fit = succeeded(
        user, project, "fit-actuation", {"bundle": bundle, "targets": [target], "max_iterations": 4}
    )
    [fitted] = fit["summary"]["poses"][target]["poses"]
    assert fitted["actuation"]["lift"] == pytest.approx(small_bundle.TARGET_LIFT_MM, abs=0.15)
    job = succeeded(
        user,
        project,
        "optimize",
        {"bundle": bundle, "what": "thickness", "actuation_from": fit["id"], "max_iterations": 2},
    )
    [pose] = job["summary"]["poses"]
    assert pose["actuation"] == fitted["actuation"]  # the thickness stage keeps the actuation it starts with
    assert pose["error_mm_before"]["mean"] == pytest.approx(fitted["error_mm_after"]["mean"], rel=1e-3)
    # ... and an optimize job's result starts the next one just as well
    again = succeeded(
        user,
        project,
        "optimize",
        {"bundle": bundle, "what": "thickness", "actuation_from": job["id"], "max_iterations": 1},
    )
    assert again["summary"]["poses"][0]["actuation"] == fitted["actuation"]

    refused(user, project, "optimize", {"bundle": bundle, "actuation_from": 10**6}, "is not a succeeded job")
    refused(
        user,
        project,
        "mold",
        {"source_job": fit["id"]},
        f"source_job {fit['id']} is a fit-actuation job; mold reads the results of mesh or optimize or "
        "refine jobs",
    )


def test_optimize_shares_its_poses_with_another_worker(
    stack: Stack, user: httpx.Client, project: int, bundle_dir: Path, tmp_path: Path
) -> None:
    """The thickness stage over two poses with a second worker running: that worker evaluates some of
    the poses (its share is counted in the summary), and the result is the engine's on its own."""
    import shutil

    from worker.engine.design import optimize_design

    data = json.loads((bundle_dir / "project.json").read_text())
    [target] = data["targets"]
    targets = [target, {**target, "name": "lift_twin", "actuation": [2.0]}]
    bundle = upload_bundle(user, project, bundle_dir, targets=targets)
    helper = stack.start_worker()
    try:
        stack.wait_worker_ready(helper)
        params = {"bundle": bundle, "what": "thickness", "max_iterations": 2}
        job = succeeded(user, project, "optimize", params)
    finally:
        stack.kill_worker(helper)
    counts = job["summary"]["pose_evaluations"]
    assert counts["here"] > 0 and counts["elsewhere"] > 0, counts
    names = artifacts(user, job["id"])
    result = json.loads(download(user, names["result.json"]))
    assert result["pose_evaluations"] == counts
    assert {"errors/lift.png", "errors/lift_twin.png", "errors/lift_twin_after.ply"} <= set(names)

    alone_bundle = tmp_path / "bundle"
    shutil.copytree(bundle_dir, alone_bundle)
    (alone_bundle / "project.json").write_text(json.dumps({**data, "targets": targets}))
    alone = optimize_design(alone_bundle, tmp_path / "out", what="thickness", max_iterations=2)
    assert job["summary"]["iterations"] == alone["iterations"]
    np.testing.assert_allclose(job["summary"]["thickness"]["alpha"], alone["thickness"]["alpha"], rtol=1e-6)
    for shared, own in zip(job["summary"]["poses"], alone["poses"], strict=True):
        assert shared["error_mm_after"]["mean"] == pytest.approx(own["error_mm_after"]["mean"], rel=1e-6)
    for name in ("lift", "lift_twin"):  # error maps rendered by either worker: the same as alone
        shared_map = json.loads(download(user, names[f"errors/{name}.json"]))
        assert shared_map == json.loads((tmp_path / "out" / "errors" / f"{name}.json").read_text())
    assert not any((stack.data_dir / "exchange").iterdir()), "the step removes its exchange folder"


def test_refine_job(stack: Stack, user: httpx.Client, project: int, bundle_dir: Path) -> None:
    """The CLI's `refine` as a job: the cap's +y half meshed finely over an optimize job's skin, its
    thickness optimized again; the local mesh starts within 0.2 mm of the coarse error over the region
    and the optimization does not raise it. Bad regions and sources are refused at submission."""
    bundle = upload_bundle(user, project, bundle_dir)
    coarse = succeeded(
        user, project, "optimize", {"bundle": bundle, "what": "thickness", "max_iterations": 1}
    )
    half = {"box_mm": [[-60.0, 5.0, 0.0], [60.0, 60.0, 60.0]]}
    params = {"bundle": bundle, "source_job": coarse["id"], "region": half, "target_edge_mm": 4.0}
    job = succeeded(user, project, "refine", {**params, "samples": 6, "max_iterations": 2})
    assert "refine" in progress_stages(user, job["id"])
    assert {"result.json", "refined_skin.vtu", "convergence_refine.json"} <= set(artifacts(user, job["id"]))
    summary = job["summary"]
    assert summary["n_tets"] > summary["coarse_tets"] / 4 and summary["held_nodes"] > 0
    [row] = summary["poses"]
    assert row["name"] == small_bundle.TARGET
    assert abs(row["error_mm_before"]["mean"] - row["error_mm_coarse"]["mean"]) < 0.2
    assert row["error_mm_after"]["mean"] <= row["error_mm_before"]["mean"] + 1e-9
    no_server_paths(stack, job)

    # The mold of the refined skin: the refine job's region merged into the coarse optimized skin it
    # holds, cast whole (a refine result molds on its own).
    mold = succeeded(user, project, "mold", {"source_job": job["id"], "parts": 6})
    merged = mold["summary"]["refined_region"]
    assert merged is not None and merged["source"] == "refined_skin.vtu" and merged["vertices_moved"] > 0
    assert mold["summary"]["source"] == "coarse_skin.vtu"
    assert mold["summary"]["silicone_ok"] and mold["summary"]["all_parts_watertight"]
    no_server_paths(stack, mold)

    refused(user, project, "refine", {**params, "region": {}}, "exactly one of 'scan_vertices' or 'box_mm'")
    refused(user, project, "refine", {**params, "region": {"scan_vertices": [1, 2]}}, "region.scan_vertices")
    refused(user, project, "refine", {**params, "target_edge_mm": 0}, "target_edge_mm")
    refused(user, project, "refine", {**params, "poses": ["yawn"]}, "no target named 'yawn'")
    refused(
        user,
        project,
        "refine",
        {**params, "source_job": job["id"]},
        f"source_job {job['id']} is a refine job; refine reads the results of optimize jobs",
    )
    failed(
        user,
        project,
        "refine",
        {**params, "region": {"box_mm": [[500.0, 500.0, 500.0], [600.0, 600.0, 600.0]]}},
        "main: ",
        "selects 0 scan vertices",
    )


def test_mold_job(stack: Stack, user: httpx.Client, project: int, bundle_dir: Path) -> None:
    """The mold of the bundle's ready skin mesh: a core and six outer parts, every STL downloadable,
    and the cavity holds the skin's volume (the tet mesh's, computed here)."""
    import meshio

    from worker.engine.geometry import tet_volumes_mm3

    bundle = upload_bundle(user, project, bundle_dir)
    job = succeeded(user, project, "mold", {"bundle": bundle, "parts": 6})
    assert "mold" in progress_stages(user, job["id"])
    names = artifacts(user, job["id"])
    parts = [part["file"] for part in job["summary"]["parts"]]
    assert len(parts) == 7 and parts[0] == "core.stl"
    assert {"mold.json", "mold.png", "skin.stl", *parts} <= set(names)
    mesh = meshio.read(bundle_dir / "skin.vtu")
    volume_mm3 = float(np.abs(tet_volumes_mm3(mesh.points, mesh.cells_dict["tetra"])).sum())
    summary = job["summary"]
    assert summary["silicone_volume_ml"] == pytest.approx(volume_mm3 / 1000, rel=1e-3)
    assert summary["reassembly_ok"] and summary["silicone_ok"] and summary["all_parts_watertight"]
    assert summary["source"] == "skin.vtu"
    assert json.loads(download(user, names["mold.json"]))["source"] == "skin.vtu"
    no_server_paths(stack, job)
    stl = download(user, names["core.stl"])
    assert len(stl) > 84 and (stl[:5] == b"solid" or int.from_bytes(stl[80:84], "little") > 0)

    refused(user, project, "mold", {"bundle": bundle, "parts": 0}, "parts")
    refused(user, project, "mold", {"parts": 6}, "exactly one of 'bundle' or 'source_job'")
    refused(user, project, "mold", {"bundle": bundle, "source_job": job["id"]}, "exactly one")
    refused(user, project, "mold", {"source_job": 10**6}, "is not a succeeded job")


def test_preview_job(stack: Stack, user: httpx.Client, project: int, bundle_dir: Path) -> None:
    """The reduced model of the bundle's skin as a job: its file and report, and the model predicts the
    target's surface from the actuation that made it (simulated, so known to within the FEM's error)."""
    from worker.engine.geometry import load_surface
    from worker.engine.preview import load_preview

    bundle = upload_bundle(user, project, bundle_dir)
    job = succeeded(user, project, "preview", {"bundle": bundle, "samples": 6, "held_out": 2, "seed": 1})
    assert {"setup", "solve", "held-out"} <= progress_stages(user, job["id"])
    names = artifacts(user, job["id"])
    assert {"preview.npz", "preview.json", "worst_fem.ply", "worst_preview.ply"} <= set(names)
    summary = job["summary"]
    assert json.loads(download(user, names["preview.json"]))["held_out_error"] == summary["held_out_error"]
    assert summary["held_out"]["solved"] == 2 and summary["held_out_error"]["max_mm"] < 0.05
    no_server_paths(stack, job)
    with downloaded(user, names["preview.npz"], ".npz") as path:
        predicted = load_preview(path).predict_outer_mm(np.array([small_bundle.TARGET_LIFT_MM]))
    target = load_surface(bundle_dir / "targets" / f"{small_bundle.TARGET}.ply").vertices_mm
    assert np.linalg.norm(predicted - target, axis=1).max() < 0.05

    refused(user, project, "preview", {"bundle": bundle, "samples": 2}, "samples")
    refused(user, project, "preview", {"bundle": bundle, "held_out": 0}, "held_out")
    refused(
        user,
        project,
        "preview",
        {"bundle": bundle, "source_job": job["id"]},
        f"source_job {job['id']} is a preview job; preview reads the results of optimize jobs",
    )


def test_preview_of_an_optimized_skin(
    stack: Stack, user: httpx.Client, project: int, bundle_dir: Path
) -> None:
    """With `source_job`, the preview models the optimize job's skin: the job reads its artifacts, and
    no worker path reaches the client."""
    bundle = upload_bundle(user, project, bundle_dir)
    optimize = {"bundle": bundle, "what": "thickness", "max_iterations": 1}
    optimized = succeeded(user, project, "optimize", optimize)
    params = {"bundle": bundle, "source_job": optimized["id"], "samples": 4, "held_out": 1}
    job = succeeded(user, project, "preview", params)
    assert job["summary"]["source"] is not None and job["summary"]["held_out"]["solved"] == 1
    no_server_paths(stack, job)


@pytest.fixture()
def material_csv(materials_data_dir: Path) -> Iterator[bytes]:
    yield (materials_data_dir / MATERIALS_CSV).read_bytes()


def test_fit_material_job(stack: Stack, user: httpx.Client, project: int, material_csv: bytes) -> None:
    """Ecoflex 00-30 in tension on a sliding-grip bar at a given ν: E of tens of kPa (Smooth-On gives a
    100 % modulus of 69 kPa), and the fit's figure."""
    sample = upload(user, project, "material", MATERIALS_CSV, material_csv, "text/csv")
    params = {
        "samples": [sample],
        "test": "tension",
        "specimen": "bar:55x5x2:sliding",
        "poisson_ratio": 0.49,
        "mesh_scale": 2.0,
    }
    job = succeeded(user, project, "fit-material", params)
    assert "fit-material" in progress_stages(user, job["id"])
    names = artifacts(user, job["id"])
    assert {"fit.json", "fit.png"} <= set(names)
    fit = json.loads(download(user, names["fit.json"]))
    assert 20e3 < fit["youngs_modulus_pa"] < 120e3
    assert fit["poisson_ratio"] == 0.49 and fit["poisson_ratio_source"] == "given"
    assert fit["specimens"]["tension"]["specimen"] == "bar:55x5x2:sliding"
    assert job["summary"]["youngs_modulus_pa"] == fit["youngs_modulus_pa"]
    no_server_paths(stack, job)

    refused(user, project, "fit-material", {**params, "poisson_ratio": 0.5}, "poisson_ratio")
    refused(user, project, "fit-material", {**params, "test": "torsion"}, "test")
    refused(user, project, "fit-material", {**params, "specimen": {"kind": "bar"}}, "specimen")
    refused(user, project, "fit-material", {**params, "samples": []}, "samples")
    failed(user, project, "fit-material", {**params, "strain_range": [0.1, 0.5]}, "main: ", "strain range")
    failed(user, project, "fit-material", {**params, "specimen": "plate:1x2"}, "main: ")
    bad = upload(
        user, project, "material", "bad.csv", material_csv.replace(b"1.09084", b"n/a", 1), "text/csv"
    )
    failed(user, project, "fit-material", {**params, "samples": [bad]}, "bad.csv: line 3, column 'stretch'")


def test_face_recovery_job(stack: Stack, user: httpx.Client, project: int, bundle_dir: Path) -> None:
    """The face-scale validation as a job: its parameters checked against the bundle at submission,
    the whole run on the worker (on the small cap: three meshes, the targets, the optimization) and
    its figures in the job's summary and result.json; the figures themselves are tested on the demo
    face in tests/engine/design/test_face_recovery.py."""
    bundle = upload_bundle(user, project, bundle_dir)
    refused(
        user, project, "face-recovery", {"bundle": bundle, "expressions": ["yawn"]}, "no target named 'yawn'"
    )
    refused(
        user, project, "face-recovery", {"bundle": bundle, "expressions": [small_bundle.TARGET] * 2}, "unique"
    )
    refused(
        user,
        project,
        "face-recovery",
        {"bundle": bundle, "select_poses": 2, "expressions": [small_bundle.TARGET]},
        "cannot select 2",
    )
    refused(user, project, "face-recovery", {"bundle": bundle, "target_edge_mm": 0}, "target_edge_mm")
    job = succeeded(
        user,
        project,
        "face-recovery",
        {"bundle": bundle, "expressions": [small_bundle.TARGET], "target_edge_mm": small_bundle.EDGE_MM},
    )
    summary = job["summary"]
    assert summary["optimizer"]["message"] and summary["overall"]["start_mm"]["mean"] > 0
    assert any(name.endswith("result.json") for name in artifacts(user, job["id"]))
