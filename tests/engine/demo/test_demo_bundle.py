"""The demo bundle: the documented actuators, a believable skull, its links, the licence, the mesh
quality, and simulated expressions that move toward their targets."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest
import trimesh

from worker.cli.main import main
from worker.engine.bundle import bundle_shell, check_bundle, load_bundle
from worker.engine.geometry import INNER, read_skin_vtu
from worker.engine.head.simulate import build_pose_model, target_error_mm


def _documented_actuators(repo_root) -> list[tuple[str, str, float, float, float]]:
    text = (repo_root / "docs" / "engine-api.md").read_text()
    section = text.split("The demo head's 13 actuators")[1]
    rows = re.findall(r"^\| ([a-z_]+) \| (mm|deg) \| (-?\d+) \| (-?\d+) \| (-?\d+) \|", section, re.M)
    return [(name, unit, float(lo), float(hi), float(rest)) for name, unit, lo, hi, rest in rows]


def test_actuators_have_exactly_the_documented_names_and_order(demo_bundle, repo_root):
    documented = _documented_actuators(repo_root)
    assert len(documented) == 13
    project = json.loads((demo_bundle / "project.json").read_text())
    actuators = project["head"]["actuators"]
    assert [a["name"] for a in actuators] == [d[0] for d in documented]
    for actuator, (_, unit, low, high, rest) in zip(actuators, documented, strict=True):
        assert actuator["unit"] == unit and actuator["rest"] == rest
        assert actuator["min"] <= low and actuator["max"] >= high  # refined ranges contain the documented


def test_licence_ships_with_the_bundle(demo_bundle, ict_face_dir):
    assert (demo_bundle / "LICENSE.txt").read_text() == (ict_face_dir / "LICENSE.txt").read_text()
    assert "MIT" in (demo_bundle / "LICENSE.txt").read_text()


def test_skull_is_believable(demo_bundle, ict_face_dir):
    summary = check_bundle(demo_bundle)
    assert 4.0 - 1e-6 <= summary["skin"]["thickness_min_mm"] and summary["skin"]["thickness_max_mm"] <= 20.0
    bundle = load_bundle(demo_bundle)
    landmarks = json.loads((ict_face_dir / "face_regions.json").read_text())["landmarks_multipie68"]
    from worker.engine.bundle import inner_surface_vertices

    depth = np.linalg.norm(bundle.outer.vertices_mm - inner_surface_vertices(bundle), axis=1)
    nose_bridge = depth[landmarks[27]]
    brows = depth[[landmarks[i] for i in (19, 24)]].mean()
    lips = depth[[landmarks[i] for i in (51, 57)]].mean()
    cheeks = depth[np.argmin(np.linalg.norm(bundle.outer.vertices_mm[:, :2] - [45.0, -10.0], axis=1))]
    assert nose_bridge < 6.0 and brows < 8.0
    assert lips > 10.0 and cheeks > 14.0
    # The skull the skin is cast on is the head surface where the shell keeps it: 4–20 mm under the face.
    shell = bundle_shell(bundle)
    face = shell.inner_in_shell
    assert 4.0 - 1e-6 <= depth[face].min() and depth[face].max() <= 20.0
    # The nose is measured on its own, by the lead's decision: an offset skull would pass through the
    # nostril pockets (deeper than the skin is thick), so the head has a nose core, as real animatronic
    # heads do, and the nose tip over it is solid silicone, thicker than 20 mm. What must hold there: the
    # core covers the nose only, and silicone at least 3 mm thick (castable) everywhere between it and
    # the face, pockets included, and at most ~25 mm (the nose's own depth).
    nose = bundle.outer.vertices_mm[shell.over_core]
    assert shell.cores == 1 and len(nose) > 0
    assert np.all(np.abs(nose[:, 0]) < 25.0) and np.all(np.abs(nose[:, 1] - 3.0) < 20.0)
    inside = trimesh.Trimesh(shell.vertices_mm, shell.faces[shell.labels == INNER], process=False)
    _, silicone_mm, _ = trimesh.proximity.closest_point(inside, nose)
    assert silicone_mm.min() >= 3.0 and silicone_mm.max() <= 25.0


def test_links_are_the_head_of_the_issue(demo_bundle):
    project = json.loads((demo_bundle / "project.json").read_text())
    kinds = {link["name"]: link["kind"] for link in project["head"]["links"]}
    assert {n for n, k in kinds.items() if k == "static"} == {"rim", "forehead", "nose_bridge"}
    assert {n for n, k in kinds.items() if k == "moving"} == {
        "mouth_corner_left", "mouth_corner_right", "upper_lip", "lower_lip", "jaw", "brow_inner_left",
        "brow_inner_right", "brow_outer_left", "brow_outer_right", "cheek_left", "cheek_right"}
    summary = check_bundle(demo_bundle)
    # Held-out calibration samples are reproduced within the 0.1 mm tracking noise (per axis).
    assert summary["calibration"]["validation"]["translation_component_rms_mm"] < 0.125


def test_demo_mesh_quality(demo_mesh):
    summary = json.loads((demo_mesh / "summary.json").read_text())
    quality = summary["mesh"]
    assert quality["inverted_tets"] == 0 and quality["degenerate_tets"] == 0
    assert quality["min_dihedral_deg"] > 1.0
    assert quality["outer_nodes"] > 0 and quality["inner_nodes"] > 0 and quality["rim_nodes"] > 0
    assert quality["mean_scan_to_mesh_mm"] < 0.5
    assert summary["embedding"]["embedding_error_rest_max_mm"] < 1e-8
    mesh = read_skin_vtu(demo_mesh / "skin.vtu")
    assert mesh.n_tets == quality["tets"]


@pytest.mark.parametrize("name", ["smile", "brow_raise"])
def test_hand_set_expressions_move_toward_their_targets(meshed_bundle, name):
    bundle = load_bundle(meshed_bundle)
    model = build_pose_model(bundle)
    target = bundle.target(name)
    result, deformed = model.solve(target.actuation)
    assert result.converged
    error = target_error_mm(deformed, target)
    neutral = target_error_mm(bundle.outer.vertices_mm, target)
    # Where the expression moves the face (> 3 mm) the simulated skin goes most of the way there;
    # elsewhere it stays close. Measured: 0.61 for smile, 0.56 for brow_raise on the 5k mesh; 0.70
    # and 0.53 on a 10,244-tet build of the ~10k test mesh (fTetWild differs run to run, and the
    # smile's corners hold a handful of nodes each), so the bound leaves that spread room.
    moved = neutral > 3.0
    assert error[moved].mean() < 0.75 * neutral[moved].mean()
    assert error.mean() < neutral.mean()


def test_demo_build_cli(tmp_path, ict_face_dir, capsys):
    assert main(["demo", "build", "--out", str(tmp_path / "b"), "--data", str(ict_face_dir)]) == 0
    assert "15 targets, 14 links" in capsys.readouterr().out
    assert main(["demo", "build", "--out", str(tmp_path / "c"), "--data", str(tmp_path)]) == 2
    assert "face data not found" in capsys.readouterr().err
