"""Progress reporting and cooperative cancellation for long engine computations.

Every long-running engine function accepts `callback: ProgressCallback | None`. It is called with a
`Progress` record at each stage/iteration; it returns a truthy value to ask the run to stop, and the
engine then raises `Cancelled` at that safe point. This is how the worker mirrors progress into the
database and how a cancel from the API reaches the numerical loop (SciPy's callback convention).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any

from .errors import Cancelled


@dataclass
class Progress:
    """One progress record. Units are in the names; unknown figures stay None."""

    stage: str
    iteration: int = 0
    total: int | None = None
    objective: float | None = None
    residual_norm_n: float | None = None
    match_error_mean_mm: float | None = None
    match_error_max_mm: float | None = None
    # The optimizer's first-order optimality measure (projected gradient, objective units); where it
    # approaches zero the optimization has converged, whatever the objective's size.
    optimality: float | None = None
    message: str = ""
    extra: dict[str, Any] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


ProgressCallback = Callable[[Progress], bool | None]


def report(callback: ProgressCallback | None, stage: str, **fields: Any) -> None:
    """Send one progress record; raise `Cancelled` if the callback asks to stop."""
    if callback is None:
        return
    if callback(Progress(stage=stage, **fields)):
        raise Cancelled(f"stopped by request during {stage}")
