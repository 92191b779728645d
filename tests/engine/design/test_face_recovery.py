"""`validate face-recovery` on the demo face at the test mesh settings (about 10k tets per mesh, three
meshes, 10 thickness iterations on two expressions, to keep it near two minutes of CPU): what holds
for every valid outcome, whatever share of the gap the optimizer closes. The reference's own
remeshing disagrees less than the perturbed head does, the optimization does not make the face
worse, no inner node ends up inside B's head, and the figures are all there. The share itself is
measured and reported (docs/design.md), not pinned here.
"""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from demo_skin import TEST_EDGE_MM, TEST_EPSILON_REL, TEST_OPT_ITERATIONS

from worker.engine.design.face_recovery import (
    TAPER_END_MM,
    TAPER_START_MM,
    perturbation_field,
    validate_face_recovery,
)
from worker.engine.errors import InputError

# jaw_open, the default's first, is left out: its remeshing floor is the largest (about 1 mm).
EXPRESSIONS = ["smile", "brow_raise"]


@pytest.fixture(scope="module")
def recovery(demo_bundle, tmp_path_factory):
    """One run, shared by the tests below: (its out_dir, the summary it returned)."""
    out = tmp_path_factory.mktemp("face-recovery")
    summary = validate_face_recovery(
        out,
        bundle_path=demo_bundle,
        seed=0,
        target_edge_mm=TEST_EDGE_MM,
        epsilon_rel=TEST_EPSILON_REL,
        num_opt_iter=TEST_OPT_ITERATIONS,
        expressions=EXPRESSIONS,
        max_iterations=10,
    )
    return out, summary


@pytest.mark.slow
def test_face_recovery_on_the_demo(recovery):
    out, summary = recovery
    result = json.loads((out / "result.json").read_text())
    assert result == json.loads(json.dumps(summary))
    assert [row["name"] for row in result["expressions"]] == EXPRESSIONS
    assert set(result["mesher_seeds"].values()) == {0, 1, 2}
    for row in result["expressions"]:
        assert row["moving_vertices"] > 0
        # the perturbed head disagrees more than a second mesh of the reference does
        assert row["start_mm"]["mean"] > row["floor_mm"]["mean"]
        assert row["gap_closed"] is not None
    overall = result["overall"]
    assert overall["start_mm"]["mean"] > overall["floor_mm"]["mean"]
    assert overall["optimized_mm"]["mean"] <= overall["start_mm"]["mean"]
    closed = (overall["start_mm"]["mean"] - overall["optimized_mm"]["mean"]) / (
        overall["start_mm"]["mean"] - overall["floor_mm"]["mean"]
    )
    assert overall["gap_closed"] == pytest.approx(closed)
    assert 1 <= result["optimizer"]["iterations"] <= 10 and result["optimizer"]["message"]
    thickness = result["thickness"]
    assert thickness["perturbed_vertices"] > 0
    assert thickness["start_mm_mean"] > thickness["reference_mm_mean"]
    assert np.isfinite(thickness["excess_removed"])
    for name in ("perturbed_mesh/mesh/skin.vtu", "optimize/optimized_skin.vtu", "optimize/result.json"):
        assert (out / name).stat().st_size > 0


@pytest.mark.slow
def test_no_inner_node_ends_inside_the_perturbed_head(recovery):
    # The warp only thins (w <= 1 at every inner node): B's skin never reaches past B's head.
    thickness = recovery[1]["thickness"]
    assert thickness["warp_max_inner"] <= 1.0 + 1e-9 and thickness["inner_nodes_inside_head"] == 0


def test_perturbation_is_zero_at_the_held_vertices_and_reaches_its_maximum():
    rng = np.random.default_rng(3)
    points = rng.uniform(-60.0, 60.0, (4000, 3)) * [1.0, 1.0, 0.1]
    held = np.flatnonzero(np.abs(points[:, 0]) > 45.0)
    excess = perturbation_field(points, held, seed=7)
    assert excess.min() >= 0.0 and excess.max() == pytest.approx(0.8)
    distance_mm = np.linalg.norm(points[:, None, :] - points[None, held, :], axis=2).min(1)
    assert np.all(excess[distance_mm <= TAPER_START_MM] == 0.0)
    assert np.all(excess[distance_mm > TAPER_END_MM] > 0.0)
    assert np.array_equal(excess, perturbation_field(points, held, seed=7))
    assert not np.array_equal(excess, perturbation_field(points, held, seed=8))
    with pytest.raises(InputError, match="no room"):
        perturbation_field(points, np.arange(len(points)), seed=0)


@pytest.mark.parametrize(
    "args, message",
    [
        (["--workers", "0"], "--workers"),
        (["--edge", "-1"], "target_edge_mm"),
        (["--seed", "-1"], "seed"),
        (["--expressions", ","], "--expressions"),
        (["--max-iterations", "0"], "--max-iterations"),
        (["--bundle", "no/such/bundle"], "bundle not found"),
    ],
)
def test_bad_input_is_one_line_exit_2(args, message, tmp_path):
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "worker.cli.main",
            "validate",
            "face-recovery",
            "--out",
            str(tmp_path / "out"),
            *args,
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2, proc.stderr
    assert message in proc.stderr and len(proc.stderr.strip().splitlines()) == 1


def test_bad_settings_are_refused(demo_bundle, tmp_path):
    with pytest.raises(InputError, match="no target named 'yawn'"):
        validate_face_recovery(tmp_path, bundle_path=demo_bundle, expressions=["smile", "yawn"])
    with pytest.raises(InputError, match="cannot select 3 poses from 2"):
        validate_face_recovery(
            tmp_path, bundle_path=demo_bundle, expressions=["smile", "frown"], select_poses=3
        )
    with pytest.raises(InputError, match="unknown method"):
        validate_face_recovery(tmp_path, bundle_path=demo_bundle, method="newton")
