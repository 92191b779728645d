"""`make demo`'s service half: the demo face through the running service, end to end, as a user's
client would drive it (scripts/demo.sh starts the service and calls this).

Steps, each a job over the REST API whose artifacts are downloaded to OUT_DIR/<NN-step>/:
  mesh            the skin between the face and the skull, by fTetWild at FACECLONING_DEMO_EDGE_MM
                  (default 9 mm: ~7k tets, minutes on a small machine; the bundle asks for 4.5 mm);
                  the bundle is then uploaded again with that mesh as its ready skin, for every later job
  simulate-pose   each expression in FACECLONING_DEMO_POSES (default smile) at its hand-set actuation
  fit-actuation   the actuation that best matches each expression (FACECLONING_DEMO_ITERATIONS, default 8)
  optimize        the skin's thickness over those expressions, starting from the fit's actuations and
                  equilibria (`actuation_from`: the fit-actuation job)
  errors          error maps of each expression's scan against the simulation at the hand-set
                  actuation (before) and against the optimized skin at the fitted one (after)
  mold            the injection mold of the optimized skin (of the meshed skin if optimize failed)
A step whose input is missing because an earlier step failed is reported as skipped. At the end a table
says how each step went; the exit status is 0 only when every step succeeded.

Usage: demo_service.py URL TOKEN BUNDLE_ZIP OUT_DIR
"""

from __future__ import annotations

import io
import json
import os
import sys
import time
import zipfile
from pathlib import Path
from typing import Any

import httpx

POSES = [p for p in os.environ.get("FACECLONING_DEMO_POSES", "smile").split(",") if p]
EDGE_MM = float(os.environ.get("FACECLONING_DEMO_EDGE_MM", "9"))
EPSILON_REL = 3e-3  # fTetWild's envelope, relative to the face's size: coarse enough for minutes
ITERATIONS = int(os.environ.get("FACECLONING_DEMO_ITERATIONS", "8"))
FINAL = ("succeeded", "failed", "cancelled")


class Refused(Exception):
    """The service refused a request the demo needs (upload or job submission)."""


class Demo:
    def __init__(self, client: httpx.Client, out_dir: Path) -> None:
        self.client = client
        self.out_dir = out_dir
        self.url = str(client.base_url).rstrip("/")
        self.outcomes: list[tuple[str, str, str]] = []  # step, outcome, what it gave or why not
        self.available = {k["kind"]: k["available"] for k in self.get("/api/kinds")}
        self.project = self.post("/api/projects", {"name": f"demo face {time.strftime('%Y-%m-%d %H:%M')}"})[
            "id"
        ]
        self.running: int | None = None

    def get(self, path: str, **params: Any) -> Any:
        response = self.client.get(path, params=params)
        response.raise_for_status()
        return response.json()

    def post(self, path: str, body: dict[str, Any]) -> Any:
        response = self.client.post(path, json=body)
        if response.status_code >= 400:
            raise Refused(f"{path}: {response.status_code} {response.json().get('detail', response.text)}")
        return response.json()

    def upload(self, kind: str, name: str, data: bytes, content_type: str) -> int:
        response = self.client.post(
            f"/api/projects/{self.project}/files",
            params={"kind": kind, "name": name},
            content=data,
            headers={"Content-Type": content_type},
            timeout=600,
        )
        if response.status_code != 201:
            raise Refused(f"upload of {name} refused: {response.json().get('detail', response.text)}")
        return response.json()["id"]

    def skip(self, step: str, why: str) -> None:
        print(f"{step}: skipped ({why})", flush=True)
        self.outcomes.append((step, "skipped", why))

    def job(self, step: str, kind: str, params: dict[str, Any], figures: Any = None) -> dict | None:
        """Run one job to its end, download its artifacts, record the outcome; the job when it succeeded.
        figures(job) -> str: the few numbers worth printing for it."""
        if not self.available.get(kind):
            self.skip(step, f"the {kind} engine is not in this build")
            return None
        print(f"{step}: starting {kind}", flush=True)
        started = time.monotonic()
        try:
            job = self.post(f"/api/projects/{self.project}/jobs", {"kind": kind, "params": params})
        except Refused as error:
            print(f"{step}: refused: {error}", flush=True)
            self.outcomes.append((step, "refused", str(error)))
            return None
        self.running = job["id"]
        job = self.wait(step, job)
        self.running = None
        took = f"{time.monotonic() - started:.0f} s"
        folder = self.out_dir / f"{len(self.outcomes) + 1:02d}-{step}"
        count = self.download(job, folder) if job["state"] == "succeeded" else 0
        if job["state"] != "succeeded":
            why = job["error"] or job["state"]
            print(f"{step}: {job['state']} after {took}: {why}", flush=True)
            self.outcomes.append((step, job["state"], f"job {job['id']}: {why}"))
            return None
        detail = figures(job) if figures else ""
        print(f"{step}: succeeded in {took}; {count} files in {folder}  {detail}", flush=True)
        self.outcomes.append((step, "succeeded", f"{took}, job {job['id']}, {folder}  {detail}".rstrip()))
        return job

    def wait(self, step: str, job: dict) -> dict:
        last = ""
        while True:
            job = self.get(f"/api/jobs/{job['id']}")
            progress = job["progress"]
            line = f"  {step}: {job['state']} {job['steps_done']}/{job['steps_total']} {progress['stage']}"
            if progress.get("objective") is not None:
                line += f" iteration {progress['iteration']} objective {progress['objective']:.4g}"
            if line != last:
                print(line, flush=True)
                last = line
            if job["state"] in FINAL:
                return job
            time.sleep(2.0)

    def download(self, job: dict, folder: Path) -> int:
        rows = self.get(f"/api/jobs/{job['id']}/artifacts", limit=200)
        for row in rows:
            path = folder / row["name"]
            path.parent.mkdir(parents=True, exist_ok=True)
            with self.client.stream("GET", f"/api/artifacts/{row['id']}", timeout=600) as response:
                response.raise_for_status()
                with path.open("wb") as handle:
                    for chunk in response.iter_bytes():
                        handle.write(chunk)
        (folder / "job.json").parent.mkdir(parents=True, exist_ok=True)
        (folder / "job.json").write_text(json.dumps(job, indent=1))
        return len(rows)

    def artifact(self, job: dict, name: str) -> bytes | None:
        rows = self.get(f"/api/jobs/{job['id']}/artifacts", limit=200)
        row = next((r for r in rows if r["name"] == name), None)
        return None if row is None else self.client.get(f"/api/artifacts/{row['id']}", timeout=600).content


def rebundled(bundle_zip: bytes, change: Any, extra: dict[str, bytes] | None = None) -> bytes:
    """The bundle zip with project.json passed through change(project) and extra files added."""
    buffer = io.BytesIO()
    with (
        zipfile.ZipFile(io.BytesIO(bundle_zip)) as source,
        zipfile.ZipFile(buffer, "w", zipfile.ZIP_DEFLATED) as out,
    ):
        root = min((m for m in source.namelist() if Path(m).name == "project.json"), key=len)
        prefix = root[: -len("project.json")]
        for member in source.namelist():
            if member != root and not member.endswith("/"):
                out.writestr(member, source.read(member))
        project = json.loads(source.read(root))
        change(project)
        out.writestr(root, json.dumps(project, indent=1))
        for name, data in (extra or {}).items():
            out.writestr(prefix + name, data)
    return buffer.getvalue()


def pose_figures(job: dict) -> str:
    return ", ".join(
        f"{name}: mean error {t['error_mean_mm']:.2f} mm (neutral face: {t['rest_error_mean_mm']:.2f})"
        for name, t in ((name, s["target"]) for name, s in job["summary"]["poses"].items() if s.get("target"))
    )


def design_figures(rows: list[dict]) -> str:
    return ", ".join(
        f"{r['name']}: mean error {r['error_mm_before']['mean']:.2f} → {r['error_mm_after']['mean']:.2f} mm"
        for r in rows
    )


def read_bundle(bundle_zip: bytes) -> tuple[dict, dict[str, bytes]]:
    """project.json and the scans of the chosen expressions; Refused when one is not in the bundle."""
    with zipfile.ZipFile(io.BytesIO(bundle_zip)) as archive:
        root = min((m for m in archive.namelist() if Path(m).name == "project.json"), key=len)
        project = json.loads(archive.read(root))
        prefix = root[: -len("project.json")]
        targets = {t["name"]: t for t in project["targets"]}
        unknown = [p for p in POSES if p not in targets]
        if unknown or not POSES:
            raise Refused(f"FACECLONING_DEMO_POSES names {unknown}; the demo bundle has {sorted(targets)}")
        return project, {name: archive.read(prefix + targets[name]["mesh"]) for name in POSES}


def run(demo: Demo, bundle_zip: bytes, project: dict, scans: dict[str, bytes]) -> None:
    targets = {t["name"]: t for t in project["targets"]}
    print(f"project {demo.project}: uploading the demo bundle ({len(bundle_zip) / 1e6:.1f} MB)", flush=True)
    bundle = demo.upload("bundle", "demo.zip", bundle_zip, "application/zip")
    demo.outcomes.append(("upload", "succeeded", f"file {bundle}"))

    mesh = demo.job(
        "mesh",
        "mesh",
        {"bundle": bundle, "target_edge_mm": EDGE_MM, "epsilon_rel": EPSILON_REL},
        lambda j: f"{j['summary']['mesh']['tets']} tets, {j['summary']['mesh']['nodes']} nodes",
    )
    if mesh is None:
        for step in ("simulate-pose", "fit-actuation", "optimize", "errors", "mold"):
            demo.skip(step, "no skin mesh")
        return
    skin = demo.artifact(mesh, "skin.vtu")
    assert skin is not None, "a succeeded mesh job has skin.vtu"

    def with_mesh(data: dict) -> None:
        data["skin"]["mesh"] = "skin.vtu"

    meshed_zip = rebundled(bundle_zip, with_mesh, {"skin.vtu": skin})
    meshed = demo.upload("bundle", "demo-meshed.zip", meshed_zip, "application/zip")

    poses = demo.job(
        "simulate-pose",
        "simulate-pose",
        {"bundle": meshed, "poses": [{"name": name, "target": name} for name in POSES]},
        pose_figures,
    )
    fit = demo.job(
        "fit-actuation",
        "fit-actuation",
        {"bundle": meshed, "targets": POSES, "max_iterations": ITERATIONS},
        lambda j: design_figures([s["poses"][0] for s in j["summary"]["poses"].values()]),
    )
    optimized = None
    if fit is None:
        demo.skip("optimize", "no fitted actuation")
    else:
        optimized = demo.job(
            "optimize",
            "optimize",
            {
                "bundle": meshed,
                "what": "thickness",
                "poses": POSES,
                "actuation_from": fit["id"],
                "max_iterations": ITERATIONS,
            },
            lambda j: (
                design_figures(j["summary"]["poses"])
                + f"; thickness ≥ {j['summary']['thickness']['min_thickness_mm']:.1f} mm"
            ),
        )

    compared = 0
    for name in POSES:
        scan = None
        for label, job, artifact in (
            ("before", poses, f"{name}/deformed_outer.ply"),
            ("after", optimized, f"poses/{name}.ply"),
        ):
            surface = demo.artifact(job, artifact) if job is not None else None
            if surface is None:
                continue
            suffix = Path(targets[name]["mesh"]).suffix
            scan = scan or demo.upload(
                "scan", f"scan_{name}{suffix}", scans[name], "application/octet-stream"
            )
            result = demo.upload("scan", f"{label}_{name}.ply", surface, "application/octet-stream")
            demo.job(
                f"errors-{name}-{label}",
                "errors",
                {"a": scan, "b": result},
                lambda j: f"mean {j['summary']['mean_mm']:.2f} mm, max {j['summary']['max_mm']:.2f} mm",
            )
            compared += 1
    if compared == 0:
        demo.skip("errors", "no simulated or optimized surface to compare")

    source = {"source_job": optimized["id"]} if optimized else {"bundle": meshed}
    demo.job(
        "mold",
        "mold",
        {**source, "parts": 6},
        lambda j: (
            f"{len(j['summary']['parts'])} parts, {j['summary']['silicone_volume_ml']:.0f} ml of silicone, "
            f"outer parts demoldable: {j['summary']['outer_parts_demoldable']}"
        ),
    )


def main(url: str, token: str, bundle_zip: str, out_dir: str) -> int:
    client = httpx.Client(base_url=url, headers={"Authorization": f"Bearer {token}"}, timeout=60)
    out = Path(out_dir)
    data = Path(bundle_zip).read_bytes()
    try:
        project, scans = read_bundle(data)
    except Refused as error:
        print(f"demo: {error}", file=sys.stderr)
        return 2
    out.mkdir(parents=True, exist_ok=True)
    demo = Demo(client, out)
    started = time.monotonic()
    try:
        run(demo, data, project, scans)
    except KeyboardInterrupt:
        if demo.running is not None:
            client.post(f"/api/jobs/{demo.running}/cancel")
            print(f"\ndemo: interrupted; job {demo.running} cancelled", flush=True)
        raise
    except Refused as error:
        demo.outcomes.append(("demo", "refused", str(error)))
    print(f"\ndemo: {time.monotonic() - started:.0f} s; the steps:")
    for step, outcome, detail in demo.outcomes:
        print(f"  {step:<22} {outcome:<10} {detail}")
    print(f"\ndemo: results downloaded to {out}/ (one folder per step)")
    print(f"demo: the project in the API: {url}/api/projects/{demo.project}/jobs")
    print(f"demo: everything as one bundle zip: {url}/api/projects/{demo.project}/bundle")
    front = client.get("/")
    if front.status_code == 200 and "html" in front.headers.get("content-type", ""):
        print(f"demo: viewer: {url}/#/projects/{demo.project}/viewer (sign in with the token below)")
    else:
        print(
            f"demo: no viewer: {url}/ answered {front.status_code} {front.headers.get('content-type', '')} "
            "(build the frontend: cd frontend && npm ci && npx vite build, then restart the service)"
        )
    bad = [step for step, outcome, _ in demo.outcomes if outcome != "succeeded"]
    if bad:
        print(f"demo: NOT everything ran: {', '.join(bad)} did not succeed", flush=True)
        return 1
    return 0


if __name__ == "__main__":
    if len(sys.argv) != 5:
        raise SystemExit(__doc__.split("Usage: ")[-1].strip())
    raise SystemExit(main(*sys.argv[1:5]))
