"""The runners: how one step of each job kind calls its engine entry point.

`RUNNERS[kind](function, context)` calls the engine function the kind names (`backend.jobs.kinds`,
which also validates and plans the job) for one step, with local input paths, an output directory, a
progress callback and, where the engine supports it, a checkpoint directory. Every kind of
`backend.jobs.kinds.KINDS` has one runner here (tests/service/test_jobs.py checks it).
"""

from __future__ import annotations

import inspect
import json
import zipfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from backend.jobs.kinds import KINDS  # noqa: F401 (benchmarks/record_preview_build.py reads it here)
from worker.engine.errors import InputError
from worker.engine.progress import ProgressCallback

Runner = Callable[[Callable[..., dict[str, Any]], "StepContext"], dict[str, Any]]


@dataclass
class StepContext:
    """Everything one step's engine call needs, all local: no database, no Redis."""

    params: dict[str, Any]
    args: dict[str, Any]
    inputs: dict[int, Path]
    source_dir: Path | None
    work_dir: Path
    out_dir: Path
    checkpoint_dir: Path
    callback: ProgressCallback
    name: str = "step"  # "<job id>-<step key>": names what this step leaves in shared folders
    max_tets: int | None = None  # the largest mesh the step may compute on (Settings.max_tets)


def _call(
    function: Callable[..., dict[str, Any]], ctx: StepContext, *args: Any, **kwargs: Any
) -> dict[str, Any]:
    """Call an engine entry point, passing `callback`/`checkpoint_dir` only where it accepts them."""
    accepted = inspect.signature(function).parameters
    if "callback" in accepted:
        kwargs["callback"] = ctx.callback
    if "checkpoint_dir" in accepted:
        ctx.checkpoint_dir.mkdir(parents=True, exist_ok=True)
        kwargs["checkpoint_dir"] = str(ctx.checkpoint_dir)
    summary = function(*args, **kwargs)
    return summary if isinstance(summary, dict) else {"result": summary}


def _run_simulate(function: Callable[..., dict[str, Any]], ctx: StepContext) -> dict[str, Any]:
    source = ctx.inputs[ctx.params["problem"]]
    problem_dir = ctx.work_dir / "problem"
    if source.suffix != ".zip":
        raise InputError(f"simulate: problem file {source.name!r} is not a zip")
    with zipfile.ZipFile(source) as archive:  # its names and sizes were checked at upload
        archive.extractall(problem_dir)
    # Counted at upload only for VTU meshes (from their headers): every format is counted here.
    bound = {"max_tets": ctx.max_tets} if "max_tets" in inspect.signature(function).parameters else {}
    return _call(function, ctx, str(problem_dir / ctx.args["problem_json"]), str(ctx.out_dir), **bound)


# --- bundle-based kinds ---------------------------------------------------------------------------


def _run_mesh(function: Callable[..., dict[str, Any]], ctx: StepContext) -> dict[str, Any]:
    extra = {
        key: ctx.params[key]
        for key in ("target_edge_mm", "epsilon_rel", "seed")
        if ctx.params.get(key) is not None
    }
    if "max_tets" in inspect.signature(function).parameters:
        extra["max_tets"] = ctx.max_tets
    return _call(function, ctx, str(ctx.inputs[ctx.params["bundle"]]), str(ctx.out_dir), **extra)


def _run_fit_material(function: Callable[..., dict[str, Any]], ctx: StepContext) -> dict[str, Any]:
    p = ctx.params
    paths = [str(ctx.inputs[file_id]) for file_id in p["samples"]]
    return _call(
        function,
        ctx,
        paths,
        str(ctx.out_dir),
        test=p.get("test", "auto"),
        specimen=p.get("specimen"),
        strain_range=tuple(p.get("strain_range") or (-0.2, 0.5)),
        poisson_ratio=p.get("poisson_ratio"),
        **({"mesh_scale": p["mesh_scale"]} if "mesh_scale" in inspect.signature(function).parameters else {}),
    )


def _run_pose(function: Callable[..., dict[str, Any]], ctx: StepContext) -> dict[str, Any]:
    return _call(
        function,
        ctx,
        str(ctx.inputs[ctx.params["bundle"]]),
        str(ctx.out_dir),
        actuation=ctx.args.get("actuation"),
        target=ctx.args.get("target"),
    )


def _run_fit_actuation(function: Callable[..., dict[str, Any]], ctx: StepContext) -> dict[str, Any]:
    # Each expression's actuation is fitted independently (thickness fixed), so one target per step.
    return _call(
        function,
        ctx,
        str(ctx.inputs[ctx.params["bundle"]]),
        str(ctx.out_dir),
        method=ctx.params.get("method", "adjoint"),
        what="actuation",
        poses=[ctx.args["target"]],
        **_iterations(ctx.params),
    )


def _iterations(params: dict[str, Any]) -> dict[str, Any]:
    limit = params.get("max_iterations")
    return {} if limit is None else {"max_iterations": int(limit)}


def _run_optimize(function: Callable[..., dict[str, Any]], ctx: StepContext) -> dict[str, Any]:
    from worker.tasks.spread import CelerySpread

    p = ctx.params
    start: dict[str, Any] = {}
    if p.get("actuation_from") is not None:
        start = _fitted_start(ctx.source_dir, int(p["actuation_from"]))
    spread = CelerySpread(name=ctx.name)  # per-pose work shared with whichever workers are free
    try:
        # the engine records how the spread shared the work (result.json's "pose_evaluations")
        return _call(
            function,
            ctx,
            str(ctx.inputs[p["bundle"]]),
            str(ctx.out_dir),
            method=p.get("method", "adjoint"),
            what=p.get("what", "both"),
            poses=p.get("poses"),
            select_poses=p.get("select_poses"),
            spread=spread,
            **start,
            **_iterations(p),
        )
    finally:
        spread.close()


def _fitted_start(source_dir: Path | None, job_id: int) -> dict[str, Any]:
    """`start_actuation` and `start_states` from an earlier job's result.json files: one at the top of
    an optimize job's artifacts, one per target (TARGET/result.json) of a fit-actuation job's."""
    from worker.engine.design.results import read_result_actuation, read_result_states

    results = sorted(source_dir.rglob("result.json")) if source_dir is not None else []
    if not results:
        raise InputError(f"optimize params.actuation_from: job {job_id} left no result.json")
    actuation: dict[str, Any] = {}
    states: dict[str, Any] = {}
    where = f"optimize params.actuation_from (job {job_id})"
    for path in results:
        actuation.update(read_result_actuation(str(path), where=where, folder=source_dir))
        states.update(read_result_states(str(path)))
    return {"start_actuation": actuation, "start_states": states}


def _run_refine(function: Callable[..., dict[str, Any]], ctx: StepContext) -> dict[str, Any]:
    p = ctx.params
    if ctx.source_dir is None:
        raise InputError(f"refine params.source_job: job {p['source_job']} left no results")
    return _call(
        function,
        ctx,
        str(ctx.inputs[p["bundle"]]),
        str(ctx.source_dir),
        str(ctx.out_dir),
        {key: value for key, value in p["region"].items() if value is not None},
        float(p["target_edge_mm"]),
        poses=p.get("poses"),
        samples=int(p.get("samples", 60)),
        **_iterations(p),
    )


def _run_errors(function: Callable[..., dict[str, Any]], ctx: StepContext) -> dict[str, Any]:
    p = ctx.params
    return _call(
        function,
        ctx,
        str(ctx.inputs[p["a"]]),
        str(ctx.inputs[p["b"]]),
        str(ctx.out_dir),
        align=bool(p.get("align", False)),
    )


def _run_mold(function: Callable[..., dict[str, Any]], ctx: StepContext) -> dict[str, Any]:
    p = ctx.params
    if p.get("source_job") is not None:
        if ctx.source_dir is None:
            raise InputError("mold: the source job has no results")
        source = ctx.source_dir
    elif p.get("bundle") is not None:
        source = ctx.inputs[p["bundle"]]
    else:
        raise InputError("mold params: give either 'bundle' or 'source_job'")
    return _call(function, ctx, str(source), str(ctx.out_dir), parts=int(p.get("parts", 6)))


def _run_preview(function: Callable[..., dict[str, Any]], ctx: StepContext) -> dict[str, Any]:
    from worker.tasks.spread import CelerySpread

    p = ctx.params
    if p.get("source_job") is not None and ctx.source_dir is None:
        raise InputError(f"preview params.source_job: job {p['source_job']} left no results")
    spread = CelerySpread(name=ctx.name)  # the FEM poses shared with whichever workers are free
    try:
        return _call(
            function,
            ctx,
            str(ctx.inputs[p["bundle"]]),
            str(ctx.out_dir),
            samples=int(p.get("samples", 256)),
            held_out=int(p.get("held_out", 50)),
            seed=int(p.get("seed", 0)),
            source_dir=None if ctx.source_dir is None else str(ctx.source_dir),
            spread=spread,
        )
    finally:
        spread.close()


def _run_face_recovery(function: Callable[..., dict[str, Any]], ctx: StepContext) -> dict[str, Any]:
    from worker.tasks.spread import CelerySpread

    p = ctx.params
    spread = CelerySpread(name=ctx.name)  # the optimization's per-pose work, as optimize's
    try:
        return _call(
            function,
            ctx,
            str(ctx.out_dir),
            bundle_path=str(ctx.inputs[p["bundle"]]),
            seed=int(p.get("seed", 0)),
            target_edge_mm=float(p.get("target_edge_mm", 7.5)),
            epsilon_rel=float(p.get("epsilon_rel", 5e-3)),
            expressions=p.get("expressions"),
            select_poses=p.get("select_poses"),
            method=p.get("method", "adjoint"),
            spread=spread,
            **_iterations(p),
        )
    finally:
        spread.close()


RUNNERS: dict[str, Runner] = {
    "simulate": _run_simulate,
    "mesh": _run_mesh,
    "fit-material": _run_fit_material,
    "simulate-pose": _run_pose,
    "fit-actuation": _run_fit_actuation,
    "optimize": _run_optimize,
    "refine": _run_refine,
    "errors": _run_errors,
    "mold": _run_mold,
    "preview": _run_preview,
    "face-recovery": _run_face_recovery,
}


def summary_json(summary: dict[str, Any]) -> dict[str, Any]:
    """A summary made JSON-safe (numpy scalars, paths) for the database. The engine names files
    relative to its output folder or by their names (worker/engine/paths.py), so nothing of the
    worker's scratch folder is in it to cut out."""
    return json.loads(
        json.dumps(summary, default=lambda value: value.item() if hasattr(value, "item") else str(value))
    )
