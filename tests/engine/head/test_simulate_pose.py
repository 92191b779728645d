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


def test_no_element_is_crushed_between_links_and_the_jaw_opens_to_its_limit(model):
    # A tet whose nodes all belong to differently moving links (jaw and a static one) cannot deform
    # freely: it inverts as the jaw opens and no equilibrium exists beyond. None may remain.
    group = np.full(model.mesh.n_nodes, -1)
    for index, link in enumerate(model.links):
        group[model.link_nodes[link.name]] = index if link.kind == "moving" else len(model.links)
    tet_groups = group[model.mesh.tets]
    assert not np.any(np.all(tet_groups >= 0, axis=1) & (tet_groups.min(axis=1) != tet_groups.max(axis=1)))
    actuation = np.array([a.rest for a in model.bundle.actuators])
    jaw = [a.name for a in model.bundle.actuators].index("jaw_open")
    actuation[jaw] = model.bundle.actuators[jaw].max
    result, _ = model.solve(actuation)
    assert result.converged, result.message


def test_release_crushed_elements_frees_the_minority_link_in_each_shared_tet():
    from types import SimpleNamespace

    from worker.engine.errors import InputError
    from worker.engine.head.links import release_crushed_elements

    links = [
        SimpleNamespace(name="jaw", kind="moving"),
        SimpleNamespace(name="rim", kind="static"),
        SimpleNamespace(name="skull", kind="static"),
    ]
    tets = np.array(
        [
            [0, 1, 2, 3],  # jaw 0, 1, 2 + rim 3: node 3 is released
            [4, 5, 6, 7],  # rim 4, 5 + skull 6, 7: both static, nothing to release
            [0, 8, 9, 10],
        ]
    )  # one free node (10): the tet can deform, nothing to release
    nodes = {"jaw": np.array([0, 1, 2, 8]), "rim": np.array([3, 4, 5, 9]), "skull": np.array([6, 7])}
    kept, released = release_crushed_elements(links, nodes, tets)
    assert released == 1
    assert kept["jaw"].tolist() == [0, 1, 2, 8] and kept["rim"].tolist() == [4, 5, 9]
    assert kept["skull"].tolist() == [6, 7]
    with pytest.raises(InputError, match=r"head.links\[1\] \(rim\): every node"):
        release_crushed_elements(links[:2], {"jaw": np.array([0, 1, 2]), "rim": np.array([3])}, tets[:1])


def test_the_actuators_path_follows_the_map_and_ends_at_the_same_equilibrium(model):
    # The fallback for poses the rigid ramp cannot reach: the links sit where the map puts them for
    # actuators moved part of the way, and the end state is the same equilibrium (hyperelastic, unique).
    from worker.engine.fem import solve_static

    rest = np.array([a.rest for a in model.bundle.actuators])
    actuation = np.array(model.bundle.target("jaw_open").actuation)
    path = model.path_constraints(actuation)
    for t in (0.0, 0.5, 1.0):
        transforms = model.head_map.transforms(rest + t * (actuation - rest))
        for link, constraint in zip(model.links, path, strict=True):
            nodes = model.link_nodes[link.name]
            matrix = transforms[link.name] if link.kind == "moving" else np.eye(4)
            expected = model.mesh.points_mm[nodes] @ matrix[:3, :3].T + matrix[:3, 3]
            assert np.allclose(constraint.targets_at(t, model.mesh.points_mm), expected, atol=1e-12)
    along_path = solve_static(model.body, path, load_steps=10)
    by_ramp, _ = model.solve(actuation)
    assert along_path.converged and by_ramp.converged
    assert np.max(np.linalg.norm(along_path.x_mm - by_ramp.x_mm, axis=1)) < 1e-4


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


@pytest.mark.parametrize(
    "arguments, message",
    [
        (["--actuation", "0,0,0"], "3 values given, the head has 18 actuators"),
        (["--actuation", "0,0,0,0,0,0,30" + ",0" * 11], "jaw_open = 30 is outside its range [0, 25]"),
        (["--actuation", "0,0,0,0,0,0,x" + ",0" * 11], "not a list of numbers"),
        (["--target", "yawn"], "no target named 'yawn'"),
    ],
)
def test_bad_actuation_exits_2_with_one_line(meshed_bundle, tmp_path, capsys, arguments, message):
    code = main(["simulate-pose", str(meshed_bundle), *arguments, "--out", str(tmp_path / "x")])
    err = capsys.readouterr().err
    assert code == 2 and message in err and err.count("\n") == 1
