"""`optimize_design` on the coarse demo bundle: the actuation fit lowers every selected expression's error
from its hand-set actuation, keeps p_act within the actuators' ranges, writes the promised files, and the
bad settings are refused with InputError."""

from __future__ import annotations

import json
import shutil

import pytest

from worker.engine.design import optimize_design
from worker.engine.errors import InputError

POSES = ["jaw_open", "smile"]


@pytest.mark.slow
def test_actuation_fit_on_demo(meshed_bundle, tmp_path):
    summary = optimize_design(meshed_bundle, tmp_path, what="actuation", poses=POSES, max_iterations=8)
    result = json.loads((tmp_path / "result.json").read_text())
    assert result["method"] == "adjoint" and [p["name"] for p in result["poses"]] == POSES
    project = json.loads((meshed_bundle / "project.json").read_text())
    ranges = {a["name"]: (a["min"], a["max"]) for a in project["head"]["actuators"]}
    for pose in summary["poses"]:
        assert pose["error_mm_after"]["mean"] < pose["error_mm_before"]["mean"]
        for name, value in pose["actuation"].items():
            assert ranges[name][0] - 1e-9 <= value <= ranges[name][1] + 1e-9
        assert (tmp_path / "poses" / f"{pose['name']}.ply").stat().st_size > 0
        maps = json.loads((tmp_path / "errors" / f"{pose['name']}.json").read_text())
        # the maps are area-weighted, the summary's errors are per vertex: same fields, other weights
        assert 0 < maps["after"]["mean_mm"] < maps["before"]["mean_mm"]
        assert maps["before"]["max_mm"] == pytest.approx(pose["error_mm_before"]["max"], rel=1e-6)
        assert maps["after"]["max_mm"] == pytest.approx(pose["error_mm_after"]["max"], rel=1e-6)
        for name in ("png", "ply_before", "ply_after"):
            assert (tmp_path / "errors" / maps["files"][name]).stat().st_size > 0
    assert (tmp_path / "optimized_skin.vtu").exists() and (tmp_path / "inner_surface.stl").exists()
    assert (tmp_path / "convergence_actuation.json").exists()


def test_bad_settings(meshed_bundle, tmp_path):
    with pytest.raises(InputError, match="no target named"):
        optimize_design(meshed_bundle, tmp_path, poses=["no_such_expression"])
    with pytest.raises(InputError, match="unknown method"):
        optimize_design(meshed_bundle, tmp_path, method="newton")
    with pytest.raises(InputError, match="pose selection chooses a thickness set"):
        optimize_design(meshed_bundle, tmp_path, what="actuation", select_poses=1)
    with pytest.raises(InputError, match="cannot select 3 poses from 2 candidate targets"):
        optimize_design(meshed_bundle, tmp_path, what="thickness", poses=POSES, select_poses=3)
    bundle = shutil.copytree(meshed_bundle, tmp_path / "b")
    project = json.loads((bundle / "project.json").read_text())
    project["design"]["min_thickness_mm"] = 500.0
    (bundle / "project.json").write_text(json.dumps(project))
    with pytest.raises(InputError, match="above the available gap"):
        optimize_design(bundle, tmp_path / "o", what="thickness", poses=POSES[:1])


@pytest.mark.slow
def test_actuation_fits_in_worker_processes_match_the_serial_ones(meshed_bundle, tmp_path):
    # Each expression is fitted on its own; in two spawned processes the results must be those of
    # the serial run (same optimizer, same starting point), in the targets' order. To 1e-7, not
    # bit for bit: the worker processes run numba on one thread, the serial run on the machine's, so
    # sums are taken in another order (a CI run differed by 1.008e-9 in one actuation value).
    settings = {"what": "actuation", "poses": POSES, "max_iterations": 2}
    serial = optimize_design(meshed_bundle, tmp_path / "one", **settings)
    parallel = optimize_design(meshed_bundle, tmp_path / "two", workers=2, **settings)
    assert [p["name"] for p in parallel["poses"]] == POSES
    for a, b in zip(serial["poses"], parallel["poses"], strict=True):
        assert a["actuation"] == pytest.approx(b["actuation"], abs=1e-7)
        assert a["error_mm_after"]["mean"] == pytest.approx(b["error_mm_after"]["mean"], rel=1e-7)
    rows = json.loads((tmp_path / "two" / "convergence_actuation.json").read_text())
    assert rows[0]["iteration"] == 0 and rows[-1]["objective"] <= rows[0]["objective"]


@pytest.mark.slow
def test_thickness_from_fitted_actuation_reports_every_expression(meshed_bundle, tmp_path):
    # Fit once, then optimize the thickness on a subset from those actuations: the run starts where
    # the fit ended (its "before" is the fit's "after") and also reports the expressions left out.
    fit = optimize_design(meshed_bundle, tmp_path / "fit", what="actuation", poses=POSES, max_iterations=2)
    from worker.engine.design.results import read_result_actuation, read_result_states

    start = read_result_actuation(str(tmp_path / "fit" / "result.json"))
    states = read_result_states(str(tmp_path / "fit" / "result.json"))
    assert sorted(states) == sorted(POSES) and all(x.shape == (fit["n_nodes"], 3) for x in states.values())
    thick = optimize_design(
        meshed_bundle,
        tmp_path / "thk",
        what="thickness",
        poses=POSES[:1],
        max_iterations=1,
        start_actuation=start,
        start_states=states,
    )
    rows = {p["name"]: p for p in thick["poses"]}
    project = json.loads((meshed_bundle / "project.json").read_text())
    assert sorted(rows) == sorted(t["name"] for t in project["targets"])
    assert [n for n, p in rows.items() if p["in_thickness_set"]] == POSES[:1]
    assert set(fit["stages"]["actuation"]["poses"]) == set(POSES)
    assert all(o["message"] for o in fit["stages"]["actuation"]["poses"].values())
    assert thick["stages"]["thickness"]["iterations"] <= 1 and thick["stages"]["thickness"]["message"]
    for pose in fit["poses"]:
        row = rows[pose["name"]]
        assert row["actuation"] == pytest.approx(pose["actuation"], abs=1e-12)
        assert row["error_mm_before"]["mean"] == pytest.approx(pose["error_mm_after"]["mean"], abs=1e-3)


def test_bad_start_actuation(meshed_bundle, tmp_path, capsys):
    from worker.cli.main import main

    with pytest.raises(InputError, match="the bundle has no target 'yawn'"):
        optimize_design(meshed_bundle, tmp_path, what="thickness", start_actuation={"yawn": [0.0]})
    with pytest.raises(InputError, match="start actuation of smile: 1 values given"):
        optimize_design(meshed_bundle, tmp_path, what="thickness", start_actuation={"smile": [0.0]})
    with pytest.raises(InputError, match="start actuation of smile: missing .*; unknown tail"):
        optimize_design(meshed_bundle, tmp_path, what="thickness", start_actuation={"smile": {"tail": 1}})
    (tmp_path / "bad.json").write_text('{"poses": 3}')
    for path, message in (
        (tmp_path / "none.json", "does not exist"),
        (tmp_path / "bad.json", "is not an optimize result"),
    ):
        code = main(
            ["optimize", str(meshed_bundle), "--out", str(tmp_path / "o"), "--actuation-from", str(path)]
        )
        err = capsys.readouterr().err.strip().splitlines()
        assert code == 2 and len(err) == 1 and message in err[0]


def test_a_penalty_run_too_large_is_refused_before_any_simulation(
    meshed_bundle, tmp_path, monkeypatch, capsys
):
    # The 10k test mesh's four expressions couple ~30,000 state unknowns; with the limit set below
    # that, the run must end with one line naming the limit, before a single forward simulation (at
    # 60k and the real limit, those came first and ran 10 minutes to 9 GB).
    from worker.cli.main import main
    from worker.engine.design import optimize as design_optimize
    from worker.engine.design import tolerances as tol

    def no_simulation(*args, **kwargs):
        raise AssertionError("a forward simulation ran before the penalty method's size check")

    monkeypatch.setattr(tol, "PENALTY_MAX_STATE_UNKNOWNS", 20_000)
    monkeypatch.setattr(design_optimize, "forward_solve_all", no_simulation)
    code = main(
        [
            "optimize",
            str(meshed_bundle),
            "--out",
            str(tmp_path / "o"),
            "--what",
            "thickness",
            "--method",
            "penalty",
            "--poses",
            "jaw_open,smile,brow_raise,cheek_puff",
        ]
    )
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "state unknowns" in err[0] and "adjoint" in err[0]
    # the adjoint method is not refused (it is stopped here by the stand-in, after the check)
    with pytest.raises(AssertionError, match="forward simulation ran"):
        optimize_design(meshed_bundle, tmp_path / "a", what="thickness", poses=POSES)


def test_a_checkpoint_is_found_wherever_the_same_bundle_is_read_from(meshed_bundle, tmp_path):
    # A service step's every attempt reads its bundle from a scratch folder of its own: a checkpoint
    # keyed by the bundle's path was never found again, so a restarted optimization began anew.
    checkpoints = tmp_path / "checkpoints"
    settings = dict(what="actuation", poses=["smile"], max_iterations=1, checkpoint_dir=checkpoints)
    first = shutil.copytree(meshed_bundle, tmp_path / "attempt-1" / "bundle")
    optimize_design(first, tmp_path / "out-1", **settings)
    written = sorted(p.name for p in checkpoints.iterdir())
    assert written
    second = shutil.copytree(meshed_bundle, tmp_path / "attempt-2" / "bundle")
    optimize_design(second, tmp_path / "out-2", **settings)
    assert sorted(p.name for p in checkpoints.iterdir()) == written
    # Another bundle is another problem: its state is not taken for this one's.
    changed = shutil.copytree(meshed_bundle, tmp_path / "changed")
    project = json.loads((changed / "project.json").read_text())
    project["material"]["youngs_modulus_pa"] *= 1.5
    (changed / "project.json").write_text(json.dumps(project))
    optimize_design(changed, tmp_path / "out-3", **settings)
    assert len(list(checkpoints.iterdir())) > len(written)
