"""Fits of the shared silicone curves through the CLI, checked against the data's own independent notes.

SOURCES.md (written by whoever assembled the data, from an incompressible closed-form analysis, not by
this code) puts the Kawamura PDMS at mu ~ 60-72 kPa, i.e. E ~ 180-215 kPa. The FEM fit must land in
that band (widened for the compressible nu = 0.47 and the clamped grips), and every output the CLI
promises must be there, with the data's licence note carried along.
"""

import json

import pytest

from worker.cli.main import main
from worker.engine.errors import InputError
from worker.engine.materials import interpolate_fraction


def test_cli_fits_kawamura_tension_and_compression(materials_data_dir, tmp_path, capsys):
    csv = materials_data_dir / "kawamura2001_pdms_uniaxial_tension_compression.csv"
    out = tmp_path / "fit"
    # twice the default element size keeps the suite fast; the docs' table uses the default mesh
    code = main(
        ["fit-material", str(csv), "--out", str(out), "--strain-range", "-0.2,0.5", "--mesh-scale", "2"]
    )
    assert code == 0, capsys.readouterr().err
    summary = json.loads((out / "fit.json").read_text())
    for key in (
        "youngs_modulus_pa",
        "poisson_ratio",
        "shear_modulus_pa",
        "bulk_modulus_pa",
        "rms_residual",
        "strain_range",
        "points_used",
        "poisson_ratio_identified",
    ):
        assert key in summary
    assert summary["strain_range"] == [-0.2, 0.5]
    assert {c["test"] for c in summary["curves"]} == {"tension", "compression"}
    # rows of the file inside -20 %..+50 %: 6 compression + 9 tension
    assert summary["points_used"] == 15
    assert 170e3 < summary["youngs_modulus_pa"] < 230e3
    assert summary["poisson_ratio_identified"] is False and summary["warnings"]
    assert summary["rms_residual"] < 0.25
    assert "MIT" in summary["provenance"][csv.name]
    assert (out / "fit.png").stat().st_size > 10_000


def test_cli_tension_only_srmd_with_explicit_specimen(materials_data_dir, tmp_path, capsys):
    csv = materials_data_dir / "srmd_ecoflex_00_30_uniaxial.csv"
    code = main(
        [
            "fit-material",
            str(csv),
            "--test",
            "tension",
            "--specimen",
            "bar:55x5x2:sliding",
            "--poisson-ratio",
            "0.49",
            "--out",
            str(tmp_path),
        ]
    )
    assert code == 0, capsys.readouterr().err
    summary = json.loads((tmp_path / "fit.json").read_text())
    assert summary["poisson_ratio"] == 0.49 and summary["poisson_ratio_source"] == "given"
    assert summary["specimens"]["tension"]["specimen"] == "bar:55x5x2:sliding"
    # Ecoflex 00-30: tens of kPa (Smooth-On's 100 % modulus is 69 kPa)
    assert 20e3 < summary["youngs_modulus_pa"] < 120e3
    assert "ODbL" in summary["provenance"][csv.name]


def test_material_table_recommends_the_fraction(tmp_path, capsys):
    """Three FEM-synthesized samples whose E follows a known log-linear law in the plasticizer fraction."""
    import numpy as np

    from .synthetic import write_curve

    rng = np.random.default_rng(3)
    fractions = [0.0, 0.2, 0.4]
    paths = []
    for f in fractions:
        path = tmp_path / f"sample_{f}.csv"
        e = 300e3 * np.exp(-4.0 * f)  # law used only to make the data
        write_curve(path, "cylinder:50x12", e, 0.47, -np.linspace(0.02, 0.2, 10), 0.005, rng)
        paths.append(str(path))
    required = 300e3 * np.exp(-4.0 * 0.3)
    code = main(
        [
            "fit-material",
            *paths,
            "--plasticizer-fractions",
            "0,0.2,0.4",
            "--poisson-ratio",
            "0.47",
            "--required-youngs-modulus-pa",
            str(required),
            "--out",
            str(tmp_path / "table"),
        ]
    )
    assert code == 0, capsys.readouterr().err
    table = json.loads((tmp_path / "table" / "table.json").read_text())
    assert [s["plasticizer_fraction"] for s in table["samples"]] == fractions
    assert table["recommended_plasticizer_fraction"] == pytest.approx(0.3, abs=0.01)
    assert (tmp_path / "table" / "table.png").is_file()
    moduli = [sample["youngs_modulus_pa"] for sample in table["samples"]]
    with pytest.raises(InputError, match="outside the fitted range"):
        interpolate_fraction(np.array(fractions), np.array(moduli), 1e7)
    with pytest.raises(InputError, match="not monotonic"):
        interpolate_fraction(np.array([0.0, 0.1, 0.2]), np.array([3e5, 1e5, 2e5]), 1.5e5)
