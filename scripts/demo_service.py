"""`make demo`'s service half: runs the demo face through the running service, end to end.

Uploads the demo bundle (a zip of `facecloning demo build`'s folder), then runs each job kind whose
engine exists in this build — mesh, simulate-pose on a few expressions, fit-actuation, optimize,
error map of a simulated pose against its scan, mold — waiting for each and printing where its
results are. Kinds this build cannot run (`/api/kinds`) are reported and skipped.
Usage: demo_service.py URL TOKEN BUNDLE_ZIP
"""

from __future__ import annotations

import io
import json
import os
import sys
import time
import zipfile
from pathlib import Path

import httpx

POSES = os.environ.get("FACECLONING_DEMO_POSES", "smile").split(",")
# A coarse skin (the bundle asks for 4.5 mm) keeps the demo to minutes on a small machine.
EDGE_MM = float(os.environ.get("FACECLONING_DEMO_EDGE_MM", "9"))


def wait_job(client: httpx.Client, job: dict, timeout_s: float = 3600) -> dict:
    started = time.monotonic()
    last = ""
    while time.monotonic() - started < timeout_s:
        job = client.get(f"/api/jobs/{job['id']}").json()
        steps = f"{job['steps_done']}/{job['steps_total']}"
        line = f"  {job['kind']}: {job['state']} {steps} {job['progress']['stage']}"
        if line != last:
            print(line, flush=True)
            last = line
        if job["state"] in ("succeeded", "failed", "cancelled"):
            return job
        time.sleep(1.0)
    raise SystemExit(f"demo: job {job['id']} did not finish in {timeout_s} s")


def run(
    client: httpx.Client, project: int, kind: str, params: dict, available: dict[str, bool]
) -> dict | None:
    if not available.get(kind):
        print(f"{kind}: skipped (its engine function is not in this build)")
        return None
    started = time.monotonic()
    response = client.post(f"/api/projects/{project}/jobs", json={"kind": kind, "params": params})
    if response.status_code != 201:
        print(f"{kind}: refused: {response.json()['detail']}")
        return None
    job = wait_job(client, response.json())
    artifacts = client.get(f"/api/jobs/{job['id']}/artifacts", params={"limit": 200}).json()
    where = f"{str(client.base_url).rstrip('/')}/api/jobs/{job['id']}/artifacts"
    why = f" — {job['error']}" if job["error"] else ""
    took = f"{time.monotonic() - started:.0f} s"
    print(f"{kind}: {job['state']} in {took}, {len(artifacts)} artifacts ({where}){why}")
    return job if job["state"] == "succeeded" else None


def upload(client: httpx.Client, project: int, kind: str, name: str, data: bytes, content_type: str) -> int:
    response = client.post(
        f"/api/projects/{project}/files",
        params={"kind": kind, "name": name},
        content=data,
        headers={"Content-Type": content_type},
        timeout=600,
    )
    if response.status_code != 201:
        raise Refused(f"upload of {name} refused: {response.json()['detail']}")
    return response.json()["id"]


class Refused(Exception):
    pass


def upload_meshed(client: httpx.Client, project: int, mesh_job: dict, bundle_zip: Path) -> int:
    """The bundle again with the mesh job's skin.vtu as its ready skin mesh, so later jobs reuse it."""
    artifacts = client.get(f"/api/jobs/{mesh_job['id']}/artifacts", params={"limit": 200}).json()
    skin = next(a for a in artifacts if a["name"] == "skin.vtu")
    buffer = io.BytesIO()
    with zipfile.ZipFile(bundle_zip) as source, zipfile.ZipFile(buffer, "w", zipfile.ZIP_DEFLATED) as out:
        for member in source.namelist():
            if member != "project.json":
                out.writestr(member, source.read(member))
        data = json.loads(source.read("project.json"))
        data["skin"]["mesh"] = "skin.vtu"
        out.writestr("project.json", json.dumps(data, indent=1))
        out.writestr("skin.vtu", client.get(f"/api/artifacts/{skin['id']}").content)
    print("uploading the bundle with its meshed skin", flush=True)
    return upload(client, project, "bundle", "demo-meshed.zip", buffer.getvalue(), "application/zip")


def main(url: str, token: str, bundle_zip: str) -> int:
    client = httpx.Client(base_url=url, headers={"Authorization": f"Bearer {token}"}, timeout=60)
    for _ in range(300):
        try:
            if client.get("/api/health").status_code == 200:
                break
        except httpx.HTTPError:
            pass
        time.sleep(0.5)
    available = {k["kind"]: k["available"] for k in client.get("/api/kinds").json()}
    project = client.post("/api/projects", json={"name": f"demo face {time.strftime('%H:%M:%S')}"}).json()[
        "id"
    ]
    print(f"project {project}: uploading the demo bundle", flush=True)
    bundle = upload(client, project, "bundle", "demo.zip", Path(bundle_zip).read_bytes(), "application/zip")
    with zipfile.ZipFile(bundle_zip) as archive:
        target_mesh = {t["name"]: t["mesh"] for t in json.loads(archive.read("project.json"))["targets"]}
        scan_bytes = archive.read(target_mesh[POSES[0]])
    meshed = run(
        client, project, "mesh", {"bundle": bundle, "target_edge_mm": EDGE_MM, "epsilon_rel": 3e-3}, available
    )
    if meshed is not None:
        try:
            bundle = upload_meshed(client, project, meshed, Path(bundle_zip))
        except Refused as error:
            print(f"{error}; the next jobs mesh the original bundle themselves")
    poses = run(
        client,
        project,
        "simulate-pose",
        {"bundle": bundle, "poses": [{"name": name, "target": name} for name in POSES]},
        available,
    )
    run(client, project, "fit-actuation", {"bundle": bundle, "targets": POSES}, available)
    optimized = run(client, project, "optimize", {"bundle": bundle, "poses": POSES}, available)
    if poses is not None:
        artifacts = client.get(f"/api/jobs/{poses['id']}/artifacts", params={"limit": 200}).json()
        simulated = next((a for a in artifacts if a["name"] == f"{POSES[0]}/deformed_outer.ply"), None)
        if simulated is not None:
            simulated_bytes = client.get(f"/api/artifacts/{simulated['id']}").content
            scan = upload(client, project, "scan", f"scan_{POSES[0]}.obj", scan_bytes, "model/obj")
            mine = upload(
                client,
                project,
                "scan",
                f"simulated_{POSES[0]}.ply",
                simulated_bytes,
                "application/octet-stream",
            )
            run(client, project, "errors", {"a": scan, "b": mine}, available)
    source = {"source_job": optimized["id"]} if optimized else {"bundle": bundle}
    run(client, project, "mold", {**source, "parts": 6}, available)
    print(
        f"\ndemo: results of project {project} are at {url}/api/projects/{project}/jobs "
        f"(export everything: {url}/api/projects/{project}/bundle)"
    )
    print(f"demo: viewer at {url}/ (log in with the token in the data folder's admin.token)")
    return 0


def cli() -> int:
    try:
        return main(*sys.argv[1:4])
    except Refused as error:
        print(f"demo: {error}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(cli())
