"""Regional refinement on the coarse demo skin: the local mesh starts where the coarse skin is (its
walls at the coarse equilibrium, its error over the region close to the coarse one), the optimization
does not raise the objective, and bad regions are refused with one line and exit 2."""

from __future__ import annotations

import json

import numpy as np
import pytest

from worker.cli.main import main
from worker.engine.design import optimize_design
from worker.engine.design.refine import refine_region, region_vertices
from worker.engine.errors import InputError

FOREHEAD = {"box_mm": [[-60.0, 55.0, 0.0], [60.0, 200.0, 200.0]]}


@pytest.fixture(scope="module")
def coarse(meshed_bundle, tmp_path_factory):
    out = tmp_path_factory.mktemp("coarse")
    optimize_design(meshed_bundle, out, what="thickness", poses=["brow_raise"], max_iterations=1)
    return out


@pytest.mark.slow
def test_refined_forehead_starts_at_the_coarse_skin_and_does_not_get_worse(meshed_bundle, coarse, tmp_path):
    summary = refine_region(
        meshed_bundle,
        coarse,
        tmp_path,
        FOREHEAD,
        target_edge_mm=6.0,
        poses=["brow_raise"],
        max_iterations=3,
        samples=8,
    )
    assert summary["n_tets"] > 0 and summary["held_nodes"] > 0
    row = summary["poses"][0]
    # The local mesh at the coarse thickness reproduces the coarse deformation over the region
    # (what differs is the discretization).
    assert abs(row["error_mm_before"]["mean"] - row["error_mm_coarse"]["mean"]) < 0.2
    # The optimization never accepts a step that raises what it minimizes: the objective (squared
    # distances at the matched points plus the smoothness term), iteration after iteration. (On the
    # seed-0 test mesh it makes no step at all: near the brow links the local field is frozen and its
    # projected gradient vanishes at the start, the taper the design optimization still lacks.)
    rows = json.loads((tmp_path / "convergence_refine.json").read_text())
    objectives = [r["objective"] for r in rows]
    assert all(b <= a for a, b in zip(objectives, objectives[1:], strict=False))
    assert summary["converged"] or len(objectives) >= 2, summary["message"]
    # The mean distance over every region vertex is not that objective: a step that lowers the squared
    # error and the smoothness term may move it either way by a hair (+0.0006 mm on one valid mesh),
    # but never visibly.
    assert row["error_mm_after"]["mean"] <= 1.01 * row["error_mm_before"]["mean"]
    assert (tmp_path / "refined_skin.vtu").stat().st_size > 0


def test_region_specs_are_checked():
    vertices = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [5.0, 5.0, 5.0]])
    assert region_vertices({"box_mm": [[-1, -1, -1], [2, 2, 2]]}, vertices).tolist() == [0, 1, 2]
    assert region_vertices({"scan_vertices": [2, 0, 1, 1]}, vertices).tolist() == [0, 1, 2]
    for spec, message in (
        ({"sphere": 3}, "exactly one of"),
        ({"box_mm": [[0, 0, 0], [0, 1, 1]]}, "x0 < x1"),
        ({"scan_vertices": [0, 9]}, "must lie in 0..3"),
        ({"box_mm": [[4, 4, 4], [6, 6, 6]]}, "selects 1 scan vertices"),
    ):
        with pytest.raises(InputError, match=message):
            region_vertices(spec, vertices)


def test_bad_refine_inputs_exit_2_with_one_line(meshed_bundle, coarse, tmp_path, capsys):
    cases = [
        (
            ["--from", str(tmp_path), "--region", json.dumps(FOREHEAD)],
            "the optimize result has no result.json",
        ),
        (["--from", str(coarse), "--region", "{box"], "not JSON"),
        (["--from", str(coarse), "--region", "@" + str(tmp_path / "none.json")], "cannot read"),
        (["--from", str(coarse), "--region", json.dumps(FOREHEAD), "--poses", "yawn"], "no target named"),
    ]
    for extra, message in cases:
        code = main(["refine", str(meshed_bundle), "--edge", "6", "--out", str(tmp_path / "o"), *extra])
        err = capsys.readouterr().err.strip().splitlines()
        assert code == 2 and len(err) == 1 and message in err[0], (extra, err)
