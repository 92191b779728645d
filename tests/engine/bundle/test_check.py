"""`facecloning bundle check`: the demo bundle passes; each kind of broken bundle is refused with exit 2
and one line naming the file and field."""

from __future__ import annotations

import csv
import json
import shutil
import zipfile
from pathlib import Path

import numpy as np
import pytest
from demo_skin import copy_bundle

from worker.cli.main import main
from worker.engine.bundle import check_bundle


def _edit(bundle: Path, change) -> None:
    project = json.loads((bundle / "project.json").read_text())
    change(project)
    (bundle / "project.json").write_text(json.dumps(project))


def _check_fails(bundle: Path, capsys, *fragments: str) -> str:
    code = main(["bundle", "check", str(bundle)])
    err = capsys.readouterr().err
    assert code == 2
    assert err.count("\n") == 1 and "Traceback" not in err
    for fragment in fragments:
        assert fragment in err, err
    return err


def test_demo_bundle_is_valid_and_summarized(demo_bundle, capsys):
    assert main(["bundle", "check", str(demo_bundle)]) == 0
    out = capsys.readouterr().out
    assert out.startswith("bundle check: OK — 6706 outer vertices, 18 actuators, 24 links, 240 calibration")
    summary = check_bundle(demo_bundle)
    assert summary["skin"]["thickness_min_mm"] >= 4.0 - 1e-6
    assert summary["skin"]["thickness_max_mm"] <= 20.0
    assert all(link["nodes"] > 0 for link in summary["links"].values())


def test_zipped_bundle_checks_the_same(demo_bundle, tmp_path):
    archive = tmp_path / "demo.zip"
    with zipfile.ZipFile(archive, "w") as handle:
        for path in demo_bundle.rglob("*"):
            handle.write(path, Path("demo") / path.relative_to(demo_bundle))
    assert check_bundle(archive)["links"] == check_bundle(demo_bundle)["links"]


def test_missing_file(demo_bundle, tmp_path, capsys):
    bundle = copy_bundle(tmp_path / "b", demo_bundle)
    (bundle / "expressions" / "expr_01_smile.obj").unlink()
    _check_fails(
        bundle, capsys, "project.json: targets[0].mesh", "expressions/expr_01_smile.obj", "not found"
    )


def test_missing_field(demo_bundle, tmp_path, capsys):
    bundle = copy_bundle(tmp_path / "b", demo_bundle)
    _edit(bundle, lambda p: p["material"].pop("youngs_modulus_pa"))
    _check_fails(bundle, capsys, "project.json: material.youngs_modulus_pa: missing")


@pytest.mark.parametrize(
    "value, fragment", [(0.2, "must be at least 1 mm"), (-3, "must be a positive finite number")]
)
def test_a_link_edge_too_fine_for_any_mesh_is_refused(demo_bundle, tmp_path, capsys, value, fragment):
    bundle = copy_bundle(tmp_path / "b", demo_bundle)
    _edit(bundle, lambda p: p["skin"].update(link_edge_mm=value))
    _check_fails(bundle, capsys, "project.json: skin.link_edge_mm", fragment)


def test_target_vertex_count_mismatch(demo_bundle, tmp_path, capsys):
    bundle = copy_bundle(tmp_path / "b", demo_bundle)
    lines = (bundle / "expressions" / "expr_02_jaw_open.obj").read_text().splitlines()
    lines.insert(next(i for i, line in enumerate(lines) if line.startswith("v ")), "v 0 0 0")
    faces_shifted = [
        line if not line.startswith("f ") else "f " + " ".join(str(int(v) + 1) for v in line.split()[1:])
        for line in lines
    ]
    (bundle / "expressions" / "expr_02_jaw_open.obj").write_text("\n".join(faces_shifted) + "\n")
    _check_fails(bundle, capsys, "expr_02_jaw_open.obj (targets[1].mesh)", "6707 vertices", "6706")


def test_non_manifold_outer_surface(demo_bundle, tmp_path, capsys):
    bundle = copy_bundle(tmp_path / "b", demo_bundle)
    with (bundle / "neutral.obj").open("a") as handle:
        handle.write("f 1 2 3\n")  # duplicates an edge use: three faces on one edge or a repeated face
    _check_fails(bundle, capsys, "neutral.obj (skin.outer)")


def test_self_intersecting_outer_surface(demo_bundle, ict_face_dir, tmp_path, capsys):
    bundle = copy_bundle(tmp_path / "b", demo_bundle)
    data = np.load(ict_face_dir / "blendshapes_face.npz")  # the exact source neutral: lips cross
    vertices, faces = data["neutral_source_mm"], data["triangles"]
    text = [f"v {x:.4f} {y:.4f} {z:.4f}" for x, y, z in vertices]
    text += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in faces]
    (bundle / "neutral.obj").write_text("\n".join(text) + "\n")
    _check_fails(bundle, capsys, "neutral.obj (skin.outer): self-intersecting surface")


def test_link_that_selects_no_node(demo_bundle, tmp_path, capsys):
    bundle = copy_bundle(tmp_path / "b", demo_bundle)
    _edit(
        bundle,
        lambda p: p["head"]["links"].append(
            {"name": "ghost", "kind": "static", "region": {"inner_nodes": [10**7]}}
        ),
    )
    _check_fails(bundle, capsys, "head.links[24] (ghost): region selects no inner-surface node")


def test_link_whose_region_is_taken_by_earlier_links(demo_bundle, tmp_path, capsys):
    bundle = copy_bundle(tmp_path / "b", demo_bundle)
    project = json.loads((bundle / "project.json").read_text())
    jaw = next(link for link in project["head"]["links"] if link["name"] == "jaw")
    _edit(
        bundle,
        lambda p: p["head"]["links"].append(
            {
                "name": "chin_again",
                "kind": "static",
                "region": {"scan_vertices": jaw["region"]["scan_vertices"]},
            }
        ),
    )
    _check_fails(bundle, capsys, "(chin_again): region selects no inner-surface node")


def test_target_actuation_out_of_range_and_wrong_length(demo_bundle, tmp_path, capsys):
    bundle = copy_bundle(tmp_path / "b", demo_bundle)
    _edit(bundle, lambda p: p["targets"][0]["actuation"].__setitem__(6, 40.0))
    _check_fails(bundle, capsys, "targets[0].actuation", "jaw_open = 40 is outside its range [0, 25]")
    _edit(bundle, lambda p: p["targets"][0].__setitem__("actuation", [0.0] * 12))
    _check_fails(bundle, capsys, "targets[0].actuation", "12 values given, the head has 18 actuators")


def test_design_set_names_only_targets(demo_bundle, tmp_path, capsys):
    bundle = copy_bundle(tmp_path / "b", demo_bundle)
    _edit(bundle, lambda p: p["design"].__setitem__("poses", ["smile", "yawn"]))
    _check_fails(bundle, capsys, "design.poses", "no target named 'yawn'")
    _edit(bundle, lambda p: p["design"].__setitem__("poses", []))
    _check_fails(bundle, capsys, "design.poses", "expected a non-empty list of target names")


def test_calibration_missing_column(demo_bundle, tmp_path, capsys):
    bundle = copy_bundle(tmp_path / "b", demo_bundle)
    rows = list(csv.reader((bundle / "calibration.csv").open()))
    drop = rows[0].index("jaw_rz")
    with (bundle / "calibration.csv").open("w", newline="") as handle:
        csv.writer(handle).writerows([row[:drop] + row[drop + 1 :] for row in rows])
    _check_fails(bundle, capsys, "calibration.csv (head.calibration): missing column(s) jaw_rz")


@pytest.mark.parametrize(
    "field, value, message",
    [
        ("format", 2, "format: expected 1"),
        ("units", "cm", 'units: expected "mm"'),
    ],
)
def test_format_and_units(demo_bundle, tmp_path, capsys, field, value, message):
    bundle = copy_bundle(tmp_path / "b", demo_bundle)
    _edit(bundle, lambda p: p.__setitem__(field, value))
    _check_fails(bundle, capsys, message)


def test_not_a_bundle(tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    _check_fails(tmp_path / "empty", capsys, "project.json not found")
    shutil.copyfile(__file__, tmp_path / "x.zip")
    _check_fails(tmp_path / "x.zip", capsys, "neither a bundle folder nor a .zip")


def test_written_calibration_reads_back(tmp_path):
    from worker.engine.bundle import read_calibration, write_calibration
    from worker.engine.head import Actuator

    actuators = [Actuator("a", -2.0, 5.0, 0.0), Actuator("b", 0.0, 10.0, 0.0)]
    rng = np.random.default_rng(3)
    actuations = rng.uniform([-2.0, 0.0], [5.0, 10.0], size=(7, 2))
    poses = rng.normal(size=(7, 3, 6))
    write_calibration(tmp_path / "c.csv", actuators, ["x", "y", "z"], actuations, poses)
    read_actuations, read_poses = read_calibration(tmp_path / "c.csv", actuators, ["x", "y", "z"])
    assert np.allclose(read_actuations, actuations, atol=5e-5)
    assert np.allclose(read_poses, poses, atol=5e-6)


@pytest.mark.parametrize(
    "flags, message",
    [
        (["--seed", "-1"], "seed must be"),
        (["--epsilon", "0"], "epsilon_rel must lie"),
        (["--optimization-iterations", "-5"], "num_opt_iter must lie"),
        (["--edge", "-3"], "target_edge_mm must be positive"),
        (["--link-edge", "0.2"], "link edge 0.2 mm: must be at least 1 mm"),
        (["--link-edge", "nan"], "link edge nan mm: must be at least 1 mm"),
    ],
)
def test_bad_mesher_settings_exit_2_and_write_nothing(demo_bundle, tmp_path, capsys, flags, message):
    out = tmp_path / "mesh"
    assert main(["mesh", str(demo_bundle), "--out", str(out), *flags]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0], err
    assert not out.exists()  # refused before the shell (seconds of work) was built or written
