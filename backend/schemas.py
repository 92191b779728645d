"""Typed request and response bodies of the API (pydantic), one per resource, as in docs/api.md."""

from __future__ import annotations

from datetime import datetime
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field


class Out(BaseModel):
    model_config = ConfigDict(from_attributes=True)


class ErrorOut(BaseModel):
    detail: str
    code: str


class Health(BaseModel):
    status: Literal["ok"]
    database: str
    version: str


class UserCreate(BaseModel):
    name: str = Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_.@-]+$")
    is_admin: bool = False


class UserOut(Out):
    id: int
    name: str
    is_admin: bool
    created_at: datetime


class UserWithToken(UserOut):
    token: str


class TokenOut(BaseModel):
    id: int
    token: str


class TokenInfo(BaseModel):
    """A token as listed: never its value (only its hash is stored)."""

    id: int
    created_at: datetime
    expires_at: datetime | None
    revoked: bool


class RevokedCount(BaseModel):
    revoked: int


class ProjectCreate(BaseModel):
    name: str = Field(min_length=1, max_length=200)


class ProjectUpdate(BaseModel):
    name: str = Field(min_length=1, max_length=200)


class ProjectOut(Out):
    id: int
    name: str
    owner_id: int
    created_at: datetime
    updated_at: datetime


FileKind = Literal["scan", "bundle", "problem", "calibration", "material"]


class FileOut(Out):
    id: int
    project_id: int
    kind: str
    name: str
    content_type: str
    size_bytes: int
    sha256: str
    meta: dict[str, Any]
    created_at: datetime


class JobCreate(BaseModel):
    kind: str = Field(min_length=1, max_length=32)
    params: dict[str, Any] = Field(default_factory=dict)


class ProgressOut(BaseModel):
    stage: str
    iteration: int
    total: int | None
    objective: float | None
    residual_norm_n: float | None
    match_error_mean_mm: float | None
    match_error_max_mm: float | None
    optimality: float | None
    message: str
    eta_s: float | None
    step: str | None


class JobOut(Out):
    id: int
    project_id: int
    kind: str
    params: dict[str, Any]
    state: str
    progress: ProgressOut
    steps_total: int
    steps_done: int
    attempts: int
    error: str | None
    summary: dict[str, Any] | None
    cancel_requested: bool
    created_at: datetime
    started_at: datetime | None
    finished_at: datetime | None
    updated_at: datetime

    @classmethod
    def of(cls, job: Any) -> JobOut:
        progress = ProgressOut(
            stage=job.stage,
            iteration=job.iteration,
            total=job.total,
            objective=job.objective,
            residual_norm_n=job.residual_norm_n,
            match_error_mean_mm=job.match_error_mean_mm,
            match_error_max_mm=job.match_error_max_mm,
            optimality=job.optimality,
            message=job.message,
            eta_s=job.eta_s,
            step=job.step,
        )
        fields = {name: getattr(job, name) for name in cls.model_fields if name != "progress"}
        return cls(progress=progress, **fields)


class JobEventOut(Out):
    id: int
    job_id: int
    at: datetime
    kind: str
    step: str | None
    data: dict[str, Any]


class ArtifactOut(Out):
    id: int
    job_id: int
    name: str
    size_bytes: int
    sha256: str
    content_type: str
    created_at: datetime


class JobKindOut(BaseModel):
    kind: str
    available: bool
    engine: str
    detail: str
