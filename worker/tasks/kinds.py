"""The job kinds: which engine entry point each wraps, its parameters, and how it splits into steps.

Each kind names one function of docs/engine-api.md ("Entry points"), imported lazily so that the
service runs (and says `engine_unavailable`) while an engine package is still missing. A kind's
`plan` turns validated parameters into steps — one per pose for fan-out kinds, which the workers run
in parallel — and its `run` calls the engine for one step with local input paths, an output directory,
a progress callback and, where the engine supports it, a checkpoint directory.
"""

from __future__ import annotations

import importlib
import inspect
import json
import zipfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from backend.names import KEY_PATTERN
from worker.engine.errors import InputError
from worker.engine.progress import ProgressCallback

# Ids are 32-bit in the database; a larger number can only be a typo and must not reach SQL.
DbId = Annotated[int, Field(ge=1, le=2**31 - 1)]
# JSON as Python parses it admits NaN and Infinity; no engine parameter means either.
Finite = Annotated[float, Field(allow_inf_nan=False)]


class Params(BaseModel):
    model_config = ConfigDict(extra="forbid")


class SimulateParams(Params):
    problem: DbId
    poses: list[str] | None = None


class MeshParams(Params):
    bundle: DbId
    target_edge_mm: float | None = Field(default=None, gt=0.2, le=50.0)
    epsilon_rel: float | None = Field(default=None, gt=0.0, le=0.1)
    seed: int = Field(default=0, ge=0, le=2**31 - 1)


class FitMaterialParams(Params):
    samples: list[DbId] = Field(min_length=1)
    test: Literal["auto", "tension", "compression"] = "auto"
    # The engine's specimen strings: "bar:55x5x2:sliding", "cylinder:50x12:bonded" (one or a list).
    specimen: str | list[str] | None = None
    strain_range: tuple[Finite, Finite] = (-0.2, 0.5)
    poisson_ratio: float | None = Field(default=None, ge=0.0, lt=0.5)
    mesh_scale: float = Field(default=1.0, ge=0.1, le=10.0)


class PoseSpec(BaseModel):
    model_config = ConfigDict(extra="forbid")
    # names the step, hence its folders on the workers and its artifacts: never '.', '..' or hidden
    name: str = Field(min_length=1, max_length=100, pattern=KEY_PATTERN)
    actuation: list[Finite] | None = None
    target: str | None = None


class SimulatePoseParams(Params):
    bundle: DbId
    poses: list[PoseSpec] = Field(min_length=1)


class FitActuationParams(Params):
    bundle: DbId
    targets: list[str] = Field(min_length=1)
    method: Literal["adjoint", "penalty"] = "adjoint"
    max_iterations: int | None = Field(default=None, ge=1, le=10_000)


class OptimizeParams(Params):
    bundle: DbId
    method: Literal["adjoint", "penalty"] = "adjoint"
    max_iterations: int | None = Field(default=None, ge=1, le=10_000)
    what: Literal["actuation", "thickness", "both"] = "both"
    poses: list[str] | None = None
    # optimize the thickness on this many automatically chosen poses of `poses` (design/selection.py)
    select_poses: int | None = Field(default=None, ge=1, le=10_000)
    # a succeeded fit-actuation or optimize job: its actuations (and, on the same mesh, equilibria)
    # start this run, as the CLI's `--actuation-from RESULT.json` does
    actuation_from: DbId | None = None


class RegionSpec(BaseModel):
    """The region to refine: scan vertex ids, or an axis-aligned box in the scan's frame."""

    model_config = ConfigDict(extra="forbid")
    scan_vertices: list[Annotated[int, Field(ge=0, le=2**31 - 1)]] | None = Field(default=None, min_length=3)
    box_mm: tuple[tuple[Finite, Finite, Finite], tuple[Finite, Finite, Finite]] | None = None

    @model_validator(mode="after")
    def _one_way(self) -> RegionSpec:
        if (self.scan_vertices is None) == (self.box_mm is None):
            raise ValueError("give exactly one of 'scan_vertices' or 'box_mm'")
        return self


class RefineParams(Params):
    bundle: DbId
    # the succeeded optimize job whose skin and actuations are refined (the CLI's `--from OPT_DIR`)
    source_job: DbId
    region: RegionSpec
    target_edge_mm: float = Field(gt=0.2, le=50.0)
    poses: list[str] | None = None
    samples: int = Field(default=60, ge=1, le=10_000)
    max_iterations: int | None = Field(default=None, ge=1, le=10_000)


class ErrorsParams(Params):
    a: DbId
    b: DbId
    align: bool = False


class MoldParams(Params):
    bundle: DbId | None = None
    source_job: DbId | None = None
    parts: int = Field(default=6, ge=1, le=32)

    @model_validator(mode="after")
    def _one_source(self) -> MoldParams:
        if (self.bundle is None) == (self.source_job is None):
            raise ValueError("give exactly one of 'bundle' or 'source_job'")
        return self


class PreviewParams(Params):
    bundle: DbId
    # a succeeded optimize job whose skin (optimized_skin.vtu) the preview models (the CLI's `--from`)
    source_job: DbId | None = None
    # FEM solves: about 2 s each at the 10k-tet test mesh on one core; 4096 + 1024 is hours on 2 workers
    samples: int = Field(default=256, ge=4, le=4096)
    held_out: int = Field(default=50, ge=1, le=1024)
    seed: int = Field(default=0, ge=0, le=2**31 - 1)


class FaceRecoveryParams(Params):
    """`validate face-recovery` on an uploaded reference bundle (the demo bundle): see
    design/face_recovery.py. Three meshes at these settings and one thickness optimization."""

    bundle: DbId
    seed: int = Field(default=0, ge=0, le=2**28)  # the mesher seeds are 3 seed .. 3 seed + 2
    target_edge_mm: float = Field(default=7.5, gt=0.2, le=50.0)
    epsilon_rel: float = Field(default=5e-3, gt=0.0, le=0.1)
    expressions: list[str] | None = Field(default=None, min_length=1)
    select_poses: int | None = Field(default=None, ge=1, le=10_000)
    method: Literal["adjoint", "penalty"] = "adjoint"
    max_iterations: int | None = Field(default=None, ge=1, le=10_000)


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


@dataclass
class JobKind:
    name: str
    module: str
    function: str
    params_model: type[Params]
    file_fields: dict[str, str]
    plan: Callable[[Params, dict[int, dict[str, Any]]], list[tuple[str, dict[str, Any]]]]
    run: Callable[[Callable[..., dict[str, Any]], StepContext], dict[str, Any]]
    fan_out: bool = False
    # the parameter naming an earlier job whose artifacts this one reads (`StepContext.source_dir`),
    # and the kinds that job may be
    source_field: str | None = None
    source_kinds: tuple[str, ...] = ()

    @property
    def engine(self) -> str:
        return f"worker.engine.{self.module}.{self.function}"

    def load(self) -> Callable[..., dict[str, Any]]:
        """The engine function; raises `EngineUnavailable` when it cannot be imported."""
        try:
            module = importlib.import_module(f"worker.engine.{self.module}")
            return getattr(module, self.function)
        except Exception as error:  # an engine package being written may fail in any way on import
            raise EngineUnavailable(
                f"job kind {self.name!r} needs {self.engine}, which this installation cannot import "
                f"({type(error).__name__}: {str(error)[:200]})"
            ) from error

    def validate(self, params: dict[str, Any]) -> Params:
        try:
            return self.params_model.model_validate(params)
        except ValidationError as error:
            first = error.errors()[0]
            where = ".".join(str(part) for part in first["loc"]) or "params"
            raise InputError(f"{self.name} params.{where}: {first['msg']}") from error

    def source_job(self, params: Params) -> int | None:
        """The earlier job whose artifacts the parameters name, if any."""
        return getattr(params, self.source_field) if self.source_field else None

    def file_ids(self, params: Params) -> dict[int, str]:
        """Every file id the parameters reference, with the file kind it must have."""
        wanted: dict[int, str] = {}
        for field_name, file_kind in self.file_fields.items():
            value = getattr(params, field_name)
            for file_id in value if isinstance(value, list) else [value]:
                if file_id is not None:
                    wanted[int(file_id)] = file_kind
        return wanted


class EngineUnavailable(Exception):
    """The engine function a job kind wraps is not importable in this installation."""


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


def _single(_params: Params, _meta: dict[int, dict[str, Any]]) -> list[tuple[str, dict[str, Any]]]:
    return [("main", {})]


# --- simulate: a zip of PROBLEM.json files (one per pose) and their meshes -------------------------


def _plan_simulate(params: Params, meta: dict[int, dict[str, Any]]) -> list[tuple[str, dict[str, Any]]]:
    assert isinstance(params, SimulateParams)
    available = meta[params.problem]["problems"]
    chosen = params.poses or available
    unknown = sorted(set(chosen) - set(available))
    if unknown:
        raise InputError(f"simulate params.poses: {unknown} not in the problem file (has {available})")
    return [(Path(name).stem, {"problem_json": name}) for name in chosen]


def _run_simulate(function: Callable[..., dict[str, Any]], ctx: StepContext) -> dict[str, Any]:
    source = ctx.inputs[ctx.params["problem"]]
    problem_dir = ctx.work_dir / "problem"
    if source.suffix != ".zip":
        raise InputError(f"simulate: problem file {source.name.split('-', 1)[-1]!r} is not a zip")
    with zipfile.ZipFile(source) as archive:  # its names and sizes were checked at upload
        archive.extractall(problem_dir)
    # Counted at upload only for VTU meshes (from their headers): every format is counted here.
    bound = {"max_tets": ctx.max_tets} if "max_tets" in inspect.signature(function).parameters else {}
    return _call(function, ctx, str(problem_dir / ctx.args["problem_json"]), str(ctx.out_dir), **bound)


# --- bundle-based kinds ---------------------------------------------------------------------------


def _run_mesh(function: Callable[..., dict[str, Any]], ctx: StepContext) -> dict[str, Any]:
    extra = {
        key: ctx.params[key] for key in ("target_edge_mm", "epsilon_rel", "seed")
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


class BundleFacts:
    """What the upload check recorded about a bundle (its `meta.summary`): actuator names and targets.
    Lets a job naming a missing target or giving the wrong number of actuator values be refused at
    submission instead of failing on a worker. Empty when the bundle engine did not check it."""

    def __init__(self, meta: dict[str, Any] | None) -> None:
        summary = (meta or {}).get("summary") or {}
        self.checked = bool(summary)
        self.actuators: list[str] = list(summary.get("actuators") or [])
        self.targets: dict[str, dict[str, Any]] = {t["name"]: t for t in summary.get("targets") or []}
        # The design set (`design.poses`): what optimize designs for when no poses are named.
        self.design_set: list[str] = list((summary.get("design") or {}).get("poses") or self.targets)

    def require_target(self, name: str, where: str, dense: bool = False) -> None:
        if not self.checked:
            return
        if name not in self.targets:
            have = ", ".join(self.targets) or "none"
            raise InputError(f"{where}: no target named {name!r} in the bundle (has: {have})")
        if dense and not self.targets[name].get("dense", True):
            raise InputError(f"{where}: target {name!r} has no vertex correspondence with the outer scan")

    def require_dense_targets(self, names: list[str] | None, where: str) -> None:
        """`require_target` (dense) for each name of the list at `where` (`where.0`, `where.1`, ...)."""
        for index, name in enumerate(names or []):
            self.require_target(name, f"{where}.{index}", dense=True)


def _plan_poses(params: Params, meta: dict[int, dict[str, Any]]) -> list[tuple[str, dict[str, Any]]]:
    assert isinstance(params, SimulatePoseParams)
    names = [pose.name for pose in params.poses]
    if len(set(names)) != len(names):
        raise InputError("simulate-pose params.poses: pose names must be unique")
    facts = BundleFacts(meta.get(params.bundle))
    for index, pose in enumerate(params.poses):
        where = f"simulate-pose params.poses.{index}"
        if pose.target is not None:
            facts.require_target(pose.target, f"{where}.target")
        if facts.checked and pose.actuation is not None and len(pose.actuation) != len(facts.actuators):
            raise InputError(
                f"{where}.actuation: {len(pose.actuation)} values given, the head has "
                f"{len(facts.actuators)} actuators ({', '.join(facts.actuators)})"
            )
        if pose.actuation is None and (
            pose.target is None or (facts.checked and not facts.targets[pose.target].get("actuation"))
        ):
            raise InputError(f"{where}: give an actuation, or a target with a hand-set actuation")
    return [(pose.name, pose.model_dump()) for pose in params.poses]


def _run_pose(function: Callable[..., dict[str, Any]], ctx: StepContext) -> dict[str, Any]:
    return _call(
        function,
        ctx,
        str(ctx.inputs[ctx.params["bundle"]]),
        str(ctx.out_dir),
        actuation=ctx.args.get("actuation"),
        target=ctx.args.get("target"),
    )


def _plan_targets(params: Params, meta: dict[int, dict[str, Any]]) -> list[tuple[str, dict[str, Any]]]:
    assert isinstance(params, FitActuationParams)
    if len(set(params.targets)) != len(params.targets):
        raise InputError("fit-actuation params.targets: target names must be unique")
    facts = BundleFacts(meta.get(params.bundle))
    facts.require_dense_targets(params.targets, "fit-actuation params.targets")
    return [(name, {"target": name}) for name in params.targets]


def _plan_optimize(params: Params, meta: dict[int, dict[str, Any]]) -> list[tuple[str, dict[str, Any]]]:
    assert isinstance(params, OptimizeParams)
    facts = BundleFacts(meta.get(params.bundle))
    if facts.checked and not facts.targets:
        raise InputError("optimize: the bundle has no targets to optimize for")
    facts.require_dense_targets(params.poses, "optimize params.poses")
    if params.select_poses is not None:
        if params.what == "actuation":
            raise InputError("optimize params.select_poses: pose selection needs what 'thickness' or 'both'")
        candidates = len(params.poses) if params.poses else (len(facts.design_set) if facts.checked else None)
        if candidates is not None and params.select_poses > candidates:
            raise InputError(
                f"optimize params.select_poses: cannot select {params.select_poses} poses "
                f"from {candidates} candidate targets"
            )
    return _single(params, meta)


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
        summary = _call(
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
    if spread.batch:
        # how the per-pose work was shared: computed by this step, by other workers
        summary["pose_evaluations"] = spread.counts()
        written = ctx.out_dir / "result.json"
        if written.is_file():
            data = json.loads(written.read_text())
            data["pose_evaluations"] = summary["pose_evaluations"]
            written.write_text(json.dumps(data, indent=1))
    return summary


def _fitted_start(source_dir: Path | None, job_id: int) -> dict[str, Any]:
    """`start_actuation` and `start_states` from an earlier job's result.json files: one at the top of
    an optimize job's artifacts, one per target (TARGET/result.json) of a fit-actuation job's."""
    from worker.engine.design.results import read_result_actuation, read_result_states

    results = sorted(source_dir.rglob("result.json")) if source_dir is not None else []
    if not results:
        raise InputError(f"optimize params.actuation_from: job {job_id} left no result.json")
    actuation: dict[str, Any] = {}
    states: dict[str, Any] = {}
    for path in results:
        where = f"optimize params.actuation_from: job {job_id}'s {path.relative_to(source_dir)}"
        actuation.update(read_result_actuation(str(path), where=where))
        states.update(read_result_states(str(path)))
    return {"start_actuation": actuation, "start_states": states}


def _plan_refine(params: Params, meta: dict[int, dict[str, Any]]) -> list[tuple[str, dict[str, Any]]]:
    assert isinstance(params, RefineParams)
    facts = BundleFacts(meta.get(params.bundle))
    facts.require_dense_targets(params.poses, "refine params.poses")
    return _single(params, meta)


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
    summary = _call(function, ctx, str(source), str(ctx.out_dir), parts=int(p.get("parts", 6)))
    if isinstance(summary.get("source"), str):
        # The mesh's path in the worker's scratch folder says nothing to a client (and should not
        # reach one); its name does. mold.json carries the same summary.
        summary["source"] = Path(summary["source"]).name
        written = ctx.out_dir / "mold.json"
        if written.is_file():
            data = json.loads(written.read_text())
            data["source"] = summary["source"]
            written.write_text(json.dumps(data, indent=2) + "\n")
    return summary


def _run_preview(function: Callable[..., dict[str, Any]], ctx: StepContext) -> dict[str, Any]:
    from worker.tasks.spread import CelerySpread

    p = ctx.params
    if p.get("source_job") is not None and ctx.source_dir is None:
        raise InputError(f"preview params.source_job: job {p['source_job']} left no results")
    spread = CelerySpread(name=ctx.name)  # the FEM poses shared with whichever workers are free
    try:
        summary = _call(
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
    if spread.batch:
        summary["pose_evaluations"] = spread.counts()
    return summary


def _plan_face_recovery(params: Params, meta: dict[int, dict[str, Any]]) -> list[tuple[str, dict[str, Any]]]:
    assert isinstance(params, FaceRecoveryParams)
    facts = BundleFacts(meta.get(params.bundle))
    names = params.expressions
    if names is not None and len(set(names)) != len(names):
        raise InputError("face-recovery params.expressions: target names must be unique")
    for index, name in enumerate(names or []):
        facts.require_target(name, f"face-recovery params.expressions.{index}")
        if facts.checked and not facts.targets[name].get("actuation"):
            raise InputError(
                f"face-recovery params.expressions.{index}: target {name!r} has no hand-set actuation"
            )
    if params.select_poses is not None and names is not None and params.select_poses > len(names):
        raise InputError(
            f"face-recovery params.select_poses: cannot select {params.select_poses} poses "
            f"from {len(names)} expressions"
        )
    return _single(params, meta)


def _run_face_recovery(function: Callable[..., dict[str, Any]], ctx: StepContext) -> dict[str, Any]:
    from worker.tasks.spread import CelerySpread

    p = ctx.params
    spread = CelerySpread(name=ctx.name)  # the optimization's per-pose work, as optimize's
    try:
        summary = _call(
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
    return summary


KINDS: dict[str, JobKind] = {
    kind.name: kind
    for kind in [
        JobKind(
            "simulate",
            "simulate",
            "simulate_problem",
            SimulateParams,
            {"problem": "problem"},
            _plan_simulate,
            _run_simulate,
            fan_out=True,
        ),
        JobKind("mesh", "bundle", "mesh_bundle", MeshParams, {"bundle": "bundle"}, _single, _run_mesh),
        JobKind(
            "fit-material",
            "materials",
            "fit_material_files",
            FitMaterialParams,
            {"samples": "material"},
            _single,
            _run_fit_material,
        ),
        JobKind(
            "simulate-pose",
            "head",
            "simulate_pose",
            SimulatePoseParams,
            {"bundle": "bundle"},
            _plan_poses,
            _run_pose,
            fan_out=True,
        ),
        JobKind(
            "fit-actuation",
            "design",
            "optimize_bundle",
            FitActuationParams,
            {"bundle": "bundle"},
            _plan_targets,
            _run_fit_actuation,
            fan_out=True,
        ),
        JobKind(
            "optimize",
            "design",
            "optimize_bundle",
            OptimizeParams,
            {"bundle": "bundle"},
            _plan_optimize,
            _run_optimize,
            source_field="actuation_from",
            source_kinds=("fit-actuation", "optimize"),
        ),
        JobKind(
            "refine",
            "design.refine",
            "refine_region",
            RefineParams,
            {"bundle": "bundle"},
            _plan_refine,
            _run_refine,
            source_field="source_job",
            source_kinds=("optimize",),
        ),
        JobKind(
            "errors",
            "evaluate",
            "error_map_files",
            ErrorsParams,
            {"a": "scan", "b": "scan"},
            _single,
            _run_errors,
        ),
        JobKind(
            "mold",
            "fabrication",
            "make_mold",
            MoldParams,
            {"bundle": "bundle"},
            _single,
            _run_mold,
            source_field="source_job",
            # a refine job's results hold the coarse skin beside the region: the mold merges them
            source_kinds=("mesh", "optimize", "refine"),
        ),
        JobKind(
            "preview",
            "preview",
            "build_preview",
            PreviewParams,
            {"bundle": "bundle"},
            _single,
            _run_preview,
            source_field="source_job",
            source_kinds=("optimize",),
        ),
        JobKind(
            "face-recovery",
            "design.face_recovery",
            "validate_face_recovery",
            FaceRecoveryParams,
            {"bundle": "bundle"},
            _plan_face_recovery,
            _run_face_recovery,
        ),
    ]
}


def scrub_json_files(out_dir: Path, work_dir: Path, limit_bytes: int = 20 * 2**20) -> None:
    """Cut the worker's scratch folder out of the paths in the JSON files a step wrote (the engine
    records its input paths, e.g. a mesh summary's "bundle"), as `summary_json` does for the summary."""
    prefix = json.dumps(str(work_dir) + "/")[1:-1]
    for path in out_dir.rglob("*.json"):
        if path.is_file() and path.stat().st_size <= limit_bytes:
            text = path.read_text(errors="surrogateescape")
            if prefix in text:
                path.write_text(text.replace(prefix, ""), errors="surrogateescape")


def summary_json(summary: dict[str, Any], work_dir: Path | None = None) -> dict[str, Any]:
    """A summary made JSON-safe (numpy scalars, paths) for the database, with the worker's scratch
    folder cut out of any path in it (clients see names relative to the job's inputs and outputs)."""
    text = json.dumps(summary, default=lambda value: value.item() if hasattr(value, "item") else str(value))
    if work_dir is not None:
        text = text.replace(json.dumps(str(work_dir) + "/")[1:-1], "")
    return json.loads(text)
