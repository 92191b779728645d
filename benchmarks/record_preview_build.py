"""Record a `facecloning preview build` output folder as a succeeded `preview` job of a project, so that
the Actuation page loads that model as it loads a job's (bench_preview_frames.mjs measures it there).

  FACECLONING_DATA_DIR=... python benchmarks/record_preview_build.py PROJECT_ID BUNDLE_FILE_ID PREVIEW_DIR

The full-size model takes hundreds of FEM solves (docs/benchmarks.md: 6-20 min on 2 workers); building
it again inside the benchmark's stack would measure the build, not the browser. So the folder a CLI
build wrote is stored as the worker stores a step's outputs (blobs, artifact rows, the step done, the
job succeeded, its summary the build's preview.json), in one transaction, so no worker ever sees the
job queued. The job's params are the build's (bundle, samples, held-out poses, seed). Prints the job id.
"""

from __future__ import annotations

import json
import mimetypes
import sys
from pathlib import Path

from backend.core.config import get_settings
from backend.crud import ensure_blob
from backend.db import session_scope
from backend.models import Artifact, File, Job, JobEvent, JobStep
from backend.storage import BlobStore
from worker.tasks.jobs import now
from worker.tasks.kinds import KINDS


def record(project_id: int, bundle_file_id: int, preview_dir: Path) -> int:
    """Store preview_dir's files as the artifacts of a new succeeded preview job; returns its id."""
    settings = get_settings()
    summary = json.loads((preview_dir / "preview.json").read_text())
    kind = KINDS["preview"]
    params = kind.validate(
        {
            "bundle": bundle_file_id,
            "samples": summary["samples"]["design"],
            "held_out": summary["held_out"]["requested"],
            "seed": summary["seed"],
        }
    )
    store = BlobStore(settings.blob_dir)
    stored = [(path.name, *store.put_file(path)) for path in sorted(preview_dir.iterdir()) if path.is_file()]
    with session_scope(settings) as session:
        bundle = session.get(File, bundle_file_id)
        if bundle is None or bundle.project_id != project_id or bundle.kind != "bundle":
            raise SystemExit(f"file {bundle_file_id} is not a bundle of project {project_id}")
        ((key, args),) = kind.plan(params, {bundle_file_id: bundle.meta})
        finished = now()
        job = Job(
            project_id=project_id,
            kind=kind.name,
            params=params.model_dump(mode="json"),
            state="succeeded",
            steps_total=1,
            steps_done=1,
            stage="done",
            eta_s=0.0,
            summary=summary,
            finished_at=finished,
            message=f"recorded from the CLI build in {preview_dir}",
        )
        session.add(job)
        session.flush()
        session.add(
            JobStep(job_id=job.id, key=key, args=args, state="done", summary=summary, finished_at=finished)
        )
        for name, sha256, size in stored:
            ensure_blob(session, sha256, size)
            session.add(
                Artifact(
                    job_id=job.id,
                    name=name,
                    sha256=sha256,
                    size_bytes=size,
                    content_type=mimetypes.guess_type(name)[0] or "application/octet-stream",
                )
            )
        session.add(JobEvent(job_id=job.id, kind="state", data={"state": "succeeded"}, at=finished))
        session.flush()
        return job.id


if __name__ == "__main__":
    if len(sys.argv) != 4:
        print(__doc__.strip().splitlines()[2].strip(), file=sys.stderr)
        sys.exit(2)
    print(record(int(sys.argv[1]), int(sys.argv[2]), Path(sys.argv[3])))
