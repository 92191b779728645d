"""Pose simulation on the demo head (coarse mesh): rest is rest, links move their nodes rigidly, the
skin follows toward the target, and the CLI refuses bad actuations with exit 2."""

from __future__ import annotations

import json

import numpy as np
import pytest

from worker.cli.main import main
from worker.engine.bundle import load_bundle
from worker.engine.geometry import load_surface, read_skin_vtu
from worker.engine.head.simulate import build_pose_model, target_error_mm


@pytest.fixture(scope="module")
def model(meshed_bundle):
    return build_pose_model(load_bundle(meshed_bundle))


def test_rest_actuation_leaves_the_skin_at_rest(model):
    rest = np.array([a.rest for a in model.bundle.actuators])
    result, deformed = model.solve(rest, load_steps=1)
    assert result.converged
    # The map reproduces the rest pose only up to its fit (tracking noise), so links move by ~0.1 mm.
    assert np.max(np.linalg.norm(result.x_mm - model.mesh.points_mm, axis=1)) < 0.5
    assert np.max(np.linalg.norm(deformed - model.bundle.outer.vertices_mm, axis=1)) < 0.5


def test_jaw_opening_moves_linked_nodes_rigidly_and_the_chin_toward_the_target(model):
    actuation = np.array(model.bundle.target("jaw_open").actuation)
    result, deformed = model.solve(actuation)
    assert result.converged
    transforms = model.head_map.transforms(actuation)
    for link in model.links:
        nodes = model.link_nodes[link.name]
        matrix = transforms[link.name] if link.kind == "moving" else np.eye(4)
        expected = model.mesh.points_mm[nodes] @ matrix[:3, :3].T + matrix[:3, 3]
        assert np.allclose(result.x_mm[nodes], expected, atol=1e-6), link.name
    target = model.bundle.target("jaw_open")
    error = target_error_mm(deformed, target)
    neutral = target_error_mm(model.bundle.outer.vertices_mm, target)
    assert error.mean() < 0.7 * neutral.mean()
    # The chin tip (frontmost point below the mouth) is ~125 mm from the hinge: 20 deg lowers it ~25 mm.
    vertices = model.bundle.outer.vertices_mm
    low = np.flatnonzero(vertices[:, 1] < -65.0)
    chin = low[np.argmax(vertices[low, 2])]
    assert deformed[chin, 1] < vertices[chin, 1] - 15.0


def test_simulate_pose_cli_writes_results(meshed_bundle, tmp_path, capsys):
    out = tmp_path / "pose"
    assert main(["simulate-pose", str(meshed_bundle), "--target", "smile", "--out", str(out)]) == 0
    line = capsys.readouterr().out
    assert "error to smile: mean" in line
    summary = json.loads((out / "summary.json").read_text())
    assert summary["solver"]["converged"]
    assert summary["target"]["error_mean_mm"] < summary["target"]["rest_error_mean_mm"]
    surface = load_surface(out / "deformed_outer.ply")
    neutral = load_bundle(meshed_bundle).outer
    assert surface.n_vertices == neutral.n_vertices and np.array_equal(surface.faces, neutral.faces)
    skin = read_skin_vtu(out / "deformed.vtu")
    assert skin.n_tets == summary["mesh"]["tets"]


def test_actuation_file_formats(tmp_path):
    from worker.cli.commands.simulate_pose import read_actuation_file
    from worker.engine.errors import InputError

    names = ["jaw_open", "upper_lip_raise"]
    (tmp_path / "a.json").write_text(json.dumps({"upper_lip_raise": 2.0, "jaw_open": 5.0}))
    assert read_actuation_file(str(tmp_path / "a.json"), names) == [5.0, 2.0]
    (tmp_path / "b.json").write_text("[5, 2]")
    assert read_actuation_file(str(tmp_path / "b.json"), names) == [5.0, 2.0]
    (tmp_path / "c.txt").write_text("5, 2\n")
    assert read_actuation_file(str(tmp_path / "c.txt"), names) == [5.0, 2.0]
    (tmp_path / "d.json").write_text(json.dumps({"jaw_open": 5.0, "smirk": 1.0}))
    with pytest.raises(InputError, match="missing upper_lip_raise; unknown smirk"):
        read_actuation_file(str(tmp_path / "d.json"), names)


@pytest.mark.parametrize("arguments, message", [
    (["--actuation", "0,0,0"], "3 values given, the head has 13 actuators"),
    (["--actuation", "0,0,0,0,0,0,30,0,0,0,0,0,0"], "jaw_open = 30 is outside its range [0, 25]"),
    (["--actuation", "0,0,0,0,0,0,x,0,0,0,0,0,0"], "not a list of numbers"),
    (["--target", "yawn"], "no target named 'yawn'"),
])
def test_bad_actuation_exits_2_with_one_line(meshed_bundle, tmp_path, capsys, arguments, message):
    code = main(["simulate-pose", str(meshed_bundle), *arguments, "--out", str(tmp_path / "x")])
    err = capsys.readouterr().err
    assert code == 2 and message in err and err.count("\n") == 1
