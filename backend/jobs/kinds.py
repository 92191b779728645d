"""The job kinds: which engine entry point each wraps, its parameters, and how it splits into steps.

Each kind names one function of docs/engine-api.md ("Entry points"), imported lazily so that the
service runs (and says `engine_unavailable`) while an engine package is still missing. A kind's
`plan` turns validated parameters into steps — one per pose for fan-out kinds, which the workers run
in parallel. How a step calls the engine is the worker's (`worker.tasks.kinds.RUNNERS`, one runner
per kind named here); what a job is, and whether it may be submitted, is decided here.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from backend.names import KEY_PATTERN
from worker.engine.errors import InputError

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
class JobKind:
    name: str
    module: str
    function: str
    params_model: type[Params]
    file_fields: dict[str, str]
    plan: Callable[[Params, dict[int, dict[str, Any]]], list[tuple[str, dict[str, Any]]]]
    fan_out: bool = False
    # the parameter naming an earlier job whose artifacts this one reads (copied to the step's
    # `source_dir` on the worker), and the kinds that job may be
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


def _plan_refine(params: Params, meta: dict[int, dict[str, Any]]) -> list[tuple[str, dict[str, Any]]]:
    assert isinstance(params, RefineParams)
    facts = BundleFacts(meta.get(params.bundle))
    facts.require_dense_targets(params.poses, "refine params.poses")
    return _single(params, meta)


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
            fan_out=True,
        ),
        JobKind("mesh", "bundle", "mesh_bundle", MeshParams, {"bundle": "bundle"}, _single),
        JobKind(
            "fit-material",
            "materials",
            "fit_material_files",
            FitMaterialParams,
            {"samples": "material"},
            _single,
        ),
        JobKind(
            "simulate-pose",
            "head",
            "simulate_pose",
            SimulatePoseParams,
            {"bundle": "bundle"},
            _plan_poses,
            fan_out=True,
        ),
        JobKind(
            "fit-actuation",
            "design",
            "optimize_design",
            FitActuationParams,
            {"bundle": "bundle"},
            _plan_targets,
            fan_out=True,
        ),
        JobKind(
            "optimize",
            "design",
            "optimize_design",
            OptimizeParams,
            {"bundle": "bundle"},
            _plan_optimize,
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
        ),
        JobKind(
            "mold",
            "fabrication",
            "make_mold",
            MoldParams,
            {"bundle": "bundle"},
            _single,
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
        ),
    ]
}
