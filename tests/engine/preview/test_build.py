"""The preview build on the small bundle (one actuator, a spherical-cap skin that solves in a fraction
of a second): files and report, the model against fresh FEM solves it never saw, and bad input."""

from __future__ import annotations

import json
import shutil
import zipfile

import numpy as np
import pytest

from tests.service import small_bundle
from worker.engine.errors import InputError
from worker.engine.geometry import load_surface
from worker.engine.head import simulate_pose
from worker.engine.preview import build_preview, load_preview
from worker.engine.preview.build import reach

from .conftest import HELD_OUT, SAMPLES


def test_build_writes_a_compact_model_and_its_held_out_report(built):
    out, summary = built
    assert json.loads((out / "preview.json").read_text()) == json.loads(json.dumps(summary))
    assert (out / "preview.npz").stat().st_size == summary["bytes"]
    assert summary["samples"]["training"] == SAMPLES + 2  # the rest pose and the hand-set actuation
    held = summary["held_out_error"]
    assert held["poses"] == HELD_OUT
    assert sum(b["poses"] for b in held["by_reach"]) == HELD_OUT
    assert held["mean_mm"] <= held["p95_mm"] <= held["max_mm"] < 0.05
    assert summary["model"]["map"] == summary["candidates"][0]["map"]
    loo = [c["loo_vertex_rms_mm"] for c in summary["candidates"]]
    assert loo == sorted(loo)
    assert len(load_surface(out / "worst_fem.ply").vertices_mm) == summary["vertices"]


def test_model_matches_a_fem_solve_it_never_saw(built, bundle, tmp_path):
    out, _ = built
    model = load_preview(out)
    lift = 2.7  # not a design point: the design is seeded Sobol, the held-out a Latin hypercube
    fem = simulate_pose(bundle, tmp_path / "fem", actuation=[lift])
    assert fem["solver"]["converged"]
    exact = load_surface(tmp_path / "fem" / "deformed_outer.ply").vertices_mm
    predicted = model.predict_outer_mm(np.array([lift]))
    moved = np.linalg.norm(exact - small_bundle.outer_vertices(bundle), axis=1).max()
    assert moved > 1.0  # the pose moves the skin by millimetres ...
    assert np.linalg.norm(predicted - exact, axis=1).max() < 0.05  # ... and the model follows it


def test_rest_pose_predicts_the_rest_surface(built, bundle):
    model = load_preview(built[0])
    rest = model.predict_outer_mm(model.rest)
    np.testing.assert_allclose(rest, small_bundle.outer_vertices(bundle), atol=0.01)


def test_an_optimize_folder_replaces_the_skin(bundle, tmp_path):
    source = tmp_path / "opt"
    source.mkdir()
    shutil.copyfile(bundle / "skin.vtu", source / "optimized_skin.vtu")  # the same rest shape
    summary = build_preview(bundle, tmp_path / "out", samples=4, held_out=1, source_dir=source)
    assert summary["source"] == "opt"  # the folder by name: preview.json travels without it
    with pytest.raises(InputError, match="optimized_skin.vtu is missing"):
        build_preview(bundle, tmp_path / "bad", samples=4, held_out=1, source_dir=tmp_path)


@pytest.mark.parametrize(("samples", "held_out"), [(3, 5), (8, 0)])
def test_too_few_poses_is_bad_input(bundle, tmp_path, samples, held_out):
    with pytest.raises(InputError, match="at least"):
        build_preview(bundle, tmp_path / "out", samples=samples, held_out=held_out)


def test_reach_is_the_largest_fraction_of_a_range_side():
    low, high, rest = np.array([-6.0, 0.0]), np.array([12.0, 25.0]), np.array([0.0, 0.0])
    values = reach(np.array([[0.0, 0.0], [-3.0, 5.0], [6.0, 25.0]]), low, high, rest)
    np.testing.assert_allclose(values, [0.0, 0.5, 1.0])


def test_model_file_stores_its_arrays_uncompressed_for_the_browser(built):
    with zipfile.ZipFile(built[0] / "preview.npz") as archive:
        infos = archive.infolist()
    assert {i.filename for i in infos} >= {"basis.npy", "mean_mm.npy", "rest_outer_mm.npy", "centers.npy"}
    assert all(i.compress_type == zipfile.ZIP_STORED for i in infos)
    with np.load(built[0] / "preview.npz") as arrays:  # C order: the browser reads rows in place
        assert all(arrays[name].flags.c_contiguous for name in arrays.files)
