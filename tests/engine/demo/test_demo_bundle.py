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
from worker.engine.demo import mechanism
from worker.engine.geometry import INNER, read_skin_vtu
from worker.engine.head.simulate import build_pose_model, target_error_mm


def _documented_actuators(repo_root, heading: str) -> list[tuple[str, str, float, float, float]]:
    """The table under `heading` in docs/engine-api.md: (name, unit, min, max, rest) rows."""
    section = (repo_root / "docs" / "engine-api.md").read_text().split(heading)[1].split("\n## ")[0]
    rows = re.findall(r"^\| ([a-z_]+) \| (mm|deg) \| (-?\d+) \| (-?\d+) \| (-?\d+) \|", section, re.M)
    return [(name, unit, float(lo), float(hi), float(rest)) for name, unit, lo, hi, rest in rows]


def test_actuators_are_the_documented_ones(demo_bundle, repo_root):
    # One table is the contract of the bundle, the gateway's default register map and the browser.
    project = json.loads((demo_bundle / "project.json").read_text())
    actuators = [(a["name"], a["unit"], a["min"], a["max"], a["rest"]) for a in project["head"]["actuators"]]
    documented = _documented_actuators(repo_root, "## The demo head's 18 actuators")
    assert len(documented) == 18
    assert actuators == documented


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


def test_links_are_small_pads_on_a_jaw_that_turns_and_slides(demo_bundle, meshed_bundle):
    project = json.loads((demo_bundle / "project.json").read_text())
    links = {link["name"]: link for link in project["head"]["links"]}
    assert {n for n, link in links.items() if link["kind"] == "static"} == {"nose", "rim"}
    sides = (
        "mouth_corner",
        "brow_inner",
        "brow_outer",
        "cheek",
        "eyelid",
        "cheek_puff",
        "cheek_smile",
        "cheek_lower",
        "jaw_side",
    )
    assert {n for n, link in links.items() if link["kind"] == "moving"} == {
        "upper_lip",
        "lower_lip",
        "jaw",
        "jaw_under",
    } | {f"{s}_{side}" for s in sides for side in ("left", "right")}
    vertices = load_bundle(demo_bundle).outer.vertices_mm
    for design in mechanism.PADS + mechanism.STATIC_PADS:
        # A pad: the scan vertices within its radius along the skin (edge paths) of the vertex nearest
        # its anchor, so within that radius of it in space too.
        seed = vertices[np.argmin(np.linalg.norm(vertices - np.asarray(design.anchor_mm), axis=1))]
        pad = vertices[links[design.name]["region"]["scan_vertices"]]
        assert np.linalg.norm(pad - seed, axis=1).max() <= mechanism.PAD_RADIUS_MM, design.name
    assert set(links["jaw"]["actuators"]) == {"jaw_open"}
    assert set(links["lower_lip"]["actuators"]) == {"jaw_open", "lower_lip_lower"}
    summary = check_bundle(demo_bundle)
    # Held-out calibration samples are reproduced within the 0.1 mm tracking noise (per axis).
    assert summary["calibration"]["validation"]["translation_component_rms_mm"] < 0.125
    # On the test mesh every pad holds several nodes but the lower lip's (the shell trims the head
    # surface back along the mouth slit): measured 3-7, the lower lip 2.
    nodes = {name: link["nodes"] for name, link in check_bundle(meshed_bundle)["links"].items()}
    assert nodes["lower_lip"] >= 2 and all(n >= 3 for name, n in nodes.items() if name != "lower_lip"), nodes


def test_the_jaw_turns_about_its_hinge_and_slides_forward(demo_bundle, ict_face_dir):
    from worker.engine.demo.build import build_demo_head
    from worker.engine.geometry import load_surface

    head, _ = build_demo_head(ict_face_dir, load_surface(ict_face_dir / "neutral.obj"))
    slide = head.jaw_slide_per_deg_mm * 20.0
    assert slide[2] > 2.0 and slide[1] < 0.0  # 20 degrees open: the hinge 2+ mm forward, and down
    matrix = head.jaw_matrix(20.0)
    hinge = mechanism.JAW_HINGE_MM
    np.testing.assert_allclose(matrix[:3, :3] @ hinge + matrix[:3, 3] - hinge, slide, atol=1e-9)
    # jaw_open asks for about 21 degrees (the chin drops ~40 mm), the others for less.
    angles = dict(zip(head.motion.names, head.jaw_angle_deg, strict=True))
    assert 18.0 < angles["jaw_open"] < 25.0 and angles["smile"] < 1.0 and angles["brow_raise"] < 1.0


def test_the_hand_set_blink_closes_both_eyelids(demo_bundle):
    project = json.loads((demo_bundle / "project.json").read_text())
    names = [a["name"] for a in project["head"]["actuators"]]
    blink = next(t for t in project["targets"] if t["name"] == "eye_blink")["actuation"]
    assert blink[names.index("eyelid_left_close")] > 3.0 and blink[names.index("eyelid_right_close")] > 3.0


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
    assert "15 targets, 24 links" in capsys.readouterr().out
    assert main(["demo", "build", "--out", str(tmp_path / "c"), "--data", str(tmp_path)]) == 2
    assert "face data not found" in capsys.readouterr().err
