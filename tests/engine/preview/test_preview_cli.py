"""`facecloning preview build` and `preview eval`: outputs, and one line with exit 2 on bad input."""

from __future__ import annotations

import json

import numpy as np
import pytest

from worker.cli.main import main
from worker.engine.geometry import load_surface
from worker.engine.preview import load_preview


def _run(argv, capsys):
    code = main(argv)
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def test_build_then_eval_writes_the_predicted_surface(bundle, tmp_path, capsys):
    out = tmp_path / "preview"
    code, printed, _ = _run(
        [
            "preview",
            "build",
            str(bundle),
            "--samples",
            "4",
            "--held-out",
            "2",
            "--seed",
            "1",
            "--out",
            str(out),
        ],
        capsys,
    )
    assert code == 0 and "held-out error over 2 FEM poses" in printed
    assert json.loads((out / "preview.json").read_text())["held_out"]["solved"] == 2
    code, printed, _ = _run(
        ["preview", "eval", str(out), "--actuation", "2.5", "--out", str(tmp_path / "pose.ply")], capsys
    )
    assert code == 0, printed
    surface = load_surface(tmp_path / "pose.ply")
    expected = load_preview(out).predict_outer_mm(np.array([2.5]))
    np.testing.assert_allclose(surface.vertices_mm, expected, atol=1e-4)
    np.testing.assert_array_equal(surface.faces, load_preview(out).faces)


BAD = {
    "wrong count": (["eval", "{built}", "--actuation", "1,2"], "2 values given"),
    "out of range": (["eval", "{built}", "--actuation", "40"], "lift"),
    "not numbers": (["eval", "{built}", "--actuation", "up"], "not a list of numbers"),
    "no model": (["eval", "{tmp}", "--actuation", "1"], "no preview.npz"),
    "too few samples": (["build", "{bundle}", "--samples", "2"], "at least 4 samples"),
    "no optimize result": (["build", "{bundle}", "--samples", "4", "--from", "{tmp}"], "optimized_skin.vtu"),
    "no bundle": (["build", "{tmp}/none", "--samples", "4"], ""),
    "zero workers": (["build", "{bundle}", "--samples", "4", "--workers", "0"], "--workers"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_input_exits_2_with_one_line(case, bundle, built, tmp_path, capsys):
    argv, expected = BAD[case]
    where = {"built": str(built[0]), "bundle": str(bundle), "tmp": str(tmp_path)}
    argv = [part.format(**where) for part in argv]
    out = ["--out", str(tmp_path / ("x.ply" if argv[0] == "eval" else "out"))]
    code, _, err = _run(["preview", *argv, *out], capsys)
    assert code == 2, err
    assert err.count("\n") == 1 and expected in err, err
