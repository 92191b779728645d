"""Planning an optimize job: what is refused at submission, before any worker runs (no stack needed)."""

from __future__ import annotations

import pytest

from backend.jobs.kinds import OptimizeParams, _plan_optimize
from worker.engine.errors import InputError


def test_optimize_selection_counts_the_bundles_design_set() -> None:
    # Without named poses optimize designs for the bundle's design set (design.poses), so a pose
    # selection larger than it is refused at submission, not on a worker.
    summary = {
        "actuators": ["a"],
        "targets": [{"name": n, "dense": True} for n in ("x", "y", "z")],
        "design": {"poses": ["x", "y"]},
    }
    params = OptimizeParams(bundle=1, what="thickness", select_poses=3)
    with pytest.raises(InputError, match="cannot select 3 poses from 2 candidate targets"):
        _plan_optimize(params, {1: {"summary": summary}})
    del summary["design"]
    assert _plan_optimize(params, {1: {"summary": summary}})
