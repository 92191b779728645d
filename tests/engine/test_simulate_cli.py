"""`facecloning simulate PROBLEM.json --out DIR`: the file contract, exit codes and every bad input."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import meshio
import numpy as np
import pytest

from worker.cli.main import main
from worker.engine.fem.structured import box_tet_mesh

LENGTH = 12.0


def _write_problem(folder: Path, **changes) -> Path:
    """A 12 × 3 × 3 mm bar: clamped end, far end turned by a transform, one node pulled to a position
    and one sliding node; `changes` replace or (value None) delete top-level keys."""
    mesh = box_tet_mesh((LENGTH, 3.0, 3.0), (4, 1, 1))
    meshio.write(folder / "bar.vtu", meshio.Mesh(mesh.points_mm, [("tetra", mesh.tets)]))
    X = mesh.points_mm
    far = np.flatnonzero(np.isclose(X[:, 0], LENGTH)).tolist()
    problem = {
        "mesh": "bar.vtu",
        "material": {"youngs_modulus_pa": 78000, "poisson_ratio": 0.47},
        "density_kg_m3": 1070,
        "gravity_m_s2": [0, -9.81, 0],
        "constraints": [
            {"nodes": np.flatnonzero(X[:, 0] == 0).tolist(), "displacement_mm": [0.0, 0.0, 0.0]},
            {"nodes": far, "transform": [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 1.5], [0, 0, 0, 1]]},
            {"nodes": [6], "positions_mm": [(X[6] + [0.0, 0.4, 0.0]).tolist()]},
            {"nodes": [9], "displacement_mm": [None, -0.2, None]},
        ],
        "load_steps": 3,
    }
    for key, value in changes.items():
        if value is None:
            problem.pop(key)
        else:
            problem[key] = value
    path = folder / "problem.json"
    path.write_text(json.dumps(problem))
    return path


def test_console_script_writes_result_and_summary(tmp_path):
    problem = _write_problem(tmp_path)
    out = tmp_path / "out"
    script = Path(sys.executable).with_name("facecloning")
    completed = subprocess.run(
        [str(script), "simulate", str(problem), "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert completed.returncode == 0, completed.stderr
    assert str(out) in completed.stdout
    summary = json.loads((out / "summary.json").read_text())
    for key in (
        "converged",
        "newton_iterations",
        "load_steps",
        "residual_norm_n",
        "energy_j",
        "reaction_forces_n",
        "wall_seconds",
        "tetrahedra",
        "nodes",
        "linear_solver",
    ):
        assert key in summary
    assert summary["converged"] is True and summary["load_steps"] == 3
    assert summary["tetrahedra"] == 24 and summary["nodes"] == 20
    assert summary["linear_solver"].startswith("pardiso")
    # reactions: one per constraint, in order; together they carry the bar's weight
    reactions = np.array(summary["reaction_forces_n"])
    assert reactions.shape == (4, 3)
    weight = 1070 * LENGTH * 9 * 1e-9 * 9.81
    assert reactions.sum(axis=0) == pytest.approx([0.0, weight, 0.0], abs=1e-8)
    assert reactions[3, 0] == 0.0 and reactions[3, 2] == 0.0  # free components carry nothing
    result = meshio.read(out / "result.vtu")
    displacement = result.point_data["displacement_mm"]
    X = result.points
    far = np.isclose(X[:, 0], LENGTH)
    assert np.allclose(displacement[far], [0.0, 0.0, 1.5], atol=1e-12)
    assert np.allclose(displacement[6], [0.0, 0.4, 0.0], atol=1e-12)
    assert displacement[9, 1] == pytest.approx(-0.2, abs=1e-12)
    assert np.allclose(displacement[X[:, 0] == 0], 0.0)
    J = result.cell_data["J"][0]
    assert J.shape == (24,) and J.min() > 0 and abs(J.max() - 1) < 0.5


def _run(args: list[str], capsys) -> tuple[int, str]:
    code = main(args)
    captured = capsys.readouterr()
    return code, captured.err


BAD_INPUTS = {
    "unknown key": ({"solver": "fast"}, "unknown key 'solver'"),
    "missing mesh file": ({"mesh": "nowhere.vtu"}, "mesh file not found"),
    "node out of range": ({"constraints": [{"nodes": [0, 99], "displacement_mm": [0, 0, 0]}]}, "node 99"),
    "node in two constraints": (
        {
            "constraints": [
                {"nodes": [0, 1], "displacement_mm": [0, 0, 0]},
                {"nodes": [1], "displacement_mm": [None, 1.0, None]},
            ]
        },
        "node 1 is in constraint 0 and constraint 1",
    ),
    "NaN in a number": ({"density_kg_m3": math.nan}, "NaN"),
    "NaN in positions": ({"constraints": [{"nodes": [0], "positions_mm": [[None, 0, 0]]}]}, "NaN"),
    "poisson 0.5": ({"material": {"youngs_modulus_pa": 78000, "poisson_ratio": 0.5}}, "poisson_ratio"),
    "poisson -1": ({"material": {"youngs_modulus_pa": 78000, "poisson_ratio": -1.0}}, "poisson_ratio"),
    "E zero": ({"material": {"youngs_modulus_pa": 0, "poisson_ratio": 0.3}}, "youngs_modulus_pa"),
    "E negative": ({"material": {"youngs_modulus_pa": -5, "poisson_ratio": 0.3}}, "youngs_modulus_pa"),
    "density without gravity": ({"gravity_m_s2": None}, "together"),
    "non-rigid transform": (
        {
            "constraints": [
                {"nodes": [0], "transform": [[2, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]}
            ]
        },
        "rigid",
    ),
    "two kinds in one constraint": (
        {"constraints": [{"nodes": [0], "displacement_mm": [0, 0, 0], "positions_mm": [[0, 0, 0]]}]},
        "exactly one of",
    ),
    "zero load steps": ({"load_steps": 0}, "load_steps"),
}


@pytest.mark.parametrize("case", sorted(BAD_INPUTS))
def test_bad_input_exits_2_with_one_line(tmp_path, capsys, case):
    changes, expected = BAD_INPUTS[case]
    problem = _write_problem(tmp_path, **changes)
    code, err = _run(["simulate", str(problem), "--out", str(tmp_path / "out")], capsys)
    assert code == 2
    assert err.count("\n") == 1 and expected in err, err
    assert not (tmp_path / "out" / "summary.json").exists()


def test_missing_problem_file_and_mesh_without_tets(tmp_path, capsys):
    code, err = _run(["simulate", str(tmp_path / "absent.json"), "--out", str(tmp_path / "o")], capsys)
    assert code == 2 and "problem file not found" in err and err.count("\n") == 1
    problem = _write_problem(tmp_path, mesh="surface.vtu")
    mesh = box_tet_mesh((1.0, 1.0, 1.0), (1, 1, 1))
    meshio.write(tmp_path / "surface.vtu", meshio.Mesh(mesh.points_mm, [("triangle", mesh.tets[:, :3])]))
    code, err = _run(["simulate", str(problem), "--out", str(tmp_path / "o")], capsys)
    assert code == 2 and "no tetrahedra" in err and err.count("\n") == 1
    (tmp_path / "broken.json").write_text("{not json")
    code, err = _run(["simulate", str(tmp_path / "broken.json"), "--out", str(tmp_path / "o")], capsys)
    assert code == 2 and "not valid JSON" in err and err.count("\n") == 1


def test_inverted_rest_mesh_is_refused_naming_the_tets(tmp_path, capsys):
    problem = _write_problem(tmp_path)
    mesh = box_tet_mesh((LENGTH, 3.0, 3.0), (4, 1, 1))
    tets = mesh.tets.copy()
    tets[5, [2, 3]] = tets[5, [3, 2]]
    meshio.write(tmp_path / "bar.vtu", meshio.Mesh(mesh.points_mm, [("tetra", tets)]))
    code, err = _run(["simulate", str(problem), "--out", str(tmp_path / "o")], capsys)
    assert code == 2 and "1 inverted" in err and "tet 5 at (" in err


def test_non_convergence_exits_1_and_writes_summary(tmp_path, capsys):
    mesh = box_tet_mesh((LENGTH, 3.0, 3.0), (4, 1, 1))
    X = mesh.points_mm
    impossible = [  # the far face pushed through the clamped one: no equilibrium without inversion
        {"nodes": np.flatnonzero(X[:, 0] == 0).tolist(), "displacement_mm": [0, 0, 0]},
        {
            "nodes": np.flatnonzero(np.isclose(X[:, 0], LENGTH)).tolist(),
            "displacement_mm": [-1.5 * LENGTH, 0, 0],
        },
    ]
    problem = _write_problem(tmp_path, constraints=impossible, load_steps=1)
    out = tmp_path / "out"
    code, _ = _run(["simulate", str(problem), "--out", str(out)], capsys)
    assert code == 1
    summary = json.loads((out / "summary.json").read_text())
    assert summary["converged"] is False
    assert meshio.read(out / "result.vtu").cell_data["J"][0].min() > 0
