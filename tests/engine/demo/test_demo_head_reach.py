"""The demo head reaches the expressions of its design set on the test mesh.

The headline table (docs/benchmarks.md, "Demo head: the headline table") on the test mesh: per
design-set expression the area-weighted error to the target of the hand-set actuation and of the
actuation fit must end well below the neutral face's (how far the expression moves the face). A head
that lacks the motion an expression needs (the previous demo head had no cheek puffer: its fitted
cheek_puff ended at 1.01x the neutral face's mean and p95) fails it.

Measured on the seed-0 test mesh (10,402 tets; scan vertices embedded by side), 10 fit iterations
(`benchmarks/bench_demo_head.py`, the command in docs/benchmarks.md), ratios fitted / neutral: p95 at
most 0.76 (brow_lower; the others 0.25-0.61), mean at most 0.93 (brow_lower; the others 0.34-0.79),
the design set's average mean ratio 0.64; the hand-set actuation alone: p95 ratios at most 0.73, mean
at most 0.97 (brow_lower), average 0.65. The p95 and average bounds leave about 0.1 for another mesh
of the same settings (simulated faces 0.1-0.5 mm apart in mean between mesher seeds: docs/benchmarks.md,
"Mesh independence") and for the 4 fit iterations run here. The per-expression mean bound is the
neutral face itself (a head that reaches an expression ends below it): brow_lower, which moves the face
0.76 mm on average, is within 0.03-0.07 of it.
"""

from __future__ import annotations

import json

import pytest

from worker.engine.demo.headline import headline_rows
from worker.engine.design import optimize_design

P95_RATIO_MAX = 0.85  # fitted p95 / neutral p95, every design-set expression
MEAN_RATIO_MAX = 1.0  # fitted mean / neutral mean, every design-set expression
MEAN_RATIO_AVERAGE_MAX = 0.75  # ... averaged over the design set
FIT_ITERATIONS = 4


@pytest.fixture(scope="module")
def rows(meshed_bundle, tmp_path_factory):
    out = tmp_path_factory.mktemp("demo-head-reach")
    # No poses named: the bundle's design set.
    optimize_design(meshed_bundle, out, what="actuation", workers=2, max_iterations=FIT_ITERATIONS)
    return headline_rows(meshed_bundle, out)


def test_the_design_set_is_what_the_head_can_make(meshed_bundle, rows):
    project = json.loads((meshed_bundle / "project.json").read_text())
    design_set = project["design"]["poses"]
    assert [row["name"] for row in rows] == design_set
    assert all(row["in_design_set"] for row in rows)
    # What the docs say no such head makes on this skin (docs/head-layout.md, "The demo head").
    assert {t["name"] for t in project["targets"]} - set(design_set) == {"eye_blink", "frown", "lip_stretch"}


@pytest.mark.parametrize("stage", ["hand_set", "fitted"])
def test_every_design_expression_ends_well_below_the_neutral_face(rows, stage):
    ratios = {}
    for row in rows:
        neutral, reached = row["neutral"], row[stage]
        assert reached["p95_mm"] <= P95_RATIO_MAX * neutral["p95_mm"], (row["name"], reached, neutral)
        assert reached["mean_mm"] <= MEAN_RATIO_MAX * neutral["mean_mm"], (row["name"], reached, neutral)
        ratios[row["name"]] = reached["mean_mm"] / neutral["mean_mm"]
    assert sum(ratios.values()) / len(ratios) <= MEAN_RATIO_AVERAGE_MAX, ratios
