"""Recovery of known (E, nu) from FEM-synthesized measurements with 1 % noise, and the nu decision.

The synthetic data come from the same virtual experiments on the same (coarse) mesh as the fit, so
these tests check the fitting logic (variable projection, global + local search over nu, standard
errors, identifiability); the FEM itself is checked against closed forms in test_experiments.py.
"""

from pathlib import Path

import numpy as np
import pytest

from worker.engine.materials import fit_material_files

from .synthetic import bar_surface_points, write_curve, write_field

COARSE = 4.0  # x default element size: clamped bar 1 mm at the grip
BAR_SIZE_MM = 1.0


@pytest.fixture(scope="module")
def synthetic_dir(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("synthetic")
    rng = np.random.default_rng(7)
    e, nu = 90e3, 0.45
    write_curve(out / "tension.csv", "bar:55x5x2", e, nu, np.linspace(0.02, 0.3, 15), 0.01, rng, BAR_SIZE_MM)
    write_curve(out / "compression.csv", "cylinder:50x12", e, nu, -np.linspace(0.01, 0.2, 20), 0.01, rng)
    write_field(
        out / "field.csv", "bar:55x5x2", nu, 0.3, bar_surface_points(200, rng), 0.01, rng, BAR_SIZE_MM
    )
    write_field(
        out / "field_force.csv",
        "bar:55x5x2",
        nu,
        0.25,
        bar_surface_points(100, rng),
        0.01,
        rng,
        BAR_SIZE_MM,
        force_from_e_pa=e,
    )
    # a narrow-range tension-only curve with 3 % noise: no information about nu
    write_curve(out / "narrow.csv", "bar:55x5x2", e, nu, np.linspace(0.01, 0.1, 10), 0.03, rng, BAR_SIZE_MM)
    return out


def test_tension_with_displacement_field_recovers_e_and_nu(synthetic_dir, tmp_path):
    progress = []
    summary = fit_material_files(
        [synthetic_dir / "tension.csv", synthetic_dir / "field.csv"],
        tmp_path,
        mesh_scale=COARSE,
        callback=progress.append,
    )
    assert summary["poisson_ratio_identified"] is True and summary["poisson_ratio_source"] == "fitted"
    assert summary["youngs_modulus_pa"] == pytest.approx(90e3, rel=0.01)
    assert summary["poisson_ratio"] == pytest.approx(0.45, abs=0.01)
    assert summary["standard_errors"]["poisson_ratio"] < 0.01
    assert summary["rms_residual"] == pytest.approx(0.01, rel=0.5)  # the noise level
    assert summary["field_points_used"] == 200
    assert any(p.stage.startswith("fit-material: global") for p in progress)
    assert (tmp_path / "fit.png").stat().st_size > 10_000


def test_joint_tension_compression_with_given_nu(synthetic_dir, tmp_path):
    summary = fit_material_files(
        [synthetic_dir / "tension.csv", synthetic_dir / "compression.csv"],
        tmp_path,
        mesh_scale=COARSE,
        poisson_ratio=0.45,
    )
    assert summary["youngs_modulus_pa"] == pytest.approx(90e3, rel=0.01)
    assert summary["poisson_ratio_source"] == "given" and summary["poisson_ratio_identified"] is False
    assert {c["test"] for c in summary["curves"]} == {"tension", "compression"}
    assert summary["points_used"] == 35
    e_se = summary["standard_errors"]["youngs_modulus_pa"]
    assert 0 < e_se < 0.01 * 90e3
    mu, kappa = summary["shear_modulus_pa"], summary["bulk_modulus_pa"]
    assert 9 * mu * kappa / (3 * kappa + mu) == pytest.approx(summary["youngs_modulus_pa"], rel=1e-12)


def test_uninformative_curve_fixes_nu_with_a_warning(synthetic_dir, tmp_path):
    summary = fit_material_files([synthetic_dir / "narrow.csv"], tmp_path, mesh_scale=COARSE)
    assert summary["poisson_ratio_identified"] is False and summary["poisson_ratio"] == 0.47
    assert summary["poisson_ratio_data_stderr"] > 0.01 and summary["standard_errors"]["poisson_ratio"] is None
    assert any("do not determine Poisson" in w for w in summary["warnings"])
    # at small strain E is insensitive to nu: still within the noise's reach of the truth
    assert summary["youngs_modulus_pa"] == pytest.approx(90e3, rel=0.02)
    assert summary["global_evaluations"] == 0  # the screen skipped the global search


def test_force_controlled_field_constrains_e_too(synthetic_dir, tmp_path):
    """A field captured at a known force: its grip stroke depends on E, so it enters the E fit."""
    summary = fit_material_files(
        [synthetic_dir / "narrow.csv", synthetic_dir / "field_force.csv"],
        tmp_path,
        mesh_scale=COARSE,
        poisson_ratio=0.45,
    )
    assert summary["youngs_modulus_pa"] == pytest.approx(90e3, rel=0.01)
    assert summary["field_rms_residual_mm"] < 0.05


def test_cancel_from_the_callback(synthetic_dir, tmp_path):
    from worker.engine.errors import Cancelled

    with pytest.raises(Cancelled):
        fit_material_files(
            [synthetic_dir / "narrow.csv"], tmp_path, mesh_scale=COARSE, callback=lambda p: True
        )
