"""CSV readers: the shared material data parse as documented, and bad files give one line and exit 2."""

from pathlib import Path

import numpy as np
import pytest

from worker.cli.main import main
from worker.engine.errors import InputError
from worker.engine.materials import read_curves, read_displacement_fields


def test_srmd_curve_units_and_points(materials_data_dir):
    (curve,) = read_curves(materials_data_dir / "srmd_ecoflex_00_30_uniaxial.csv")
    assert curve.test == "tension" and curve.n_points == 705  # SOURCES.md table
    # first data row: stretch 1.06795, 1.49 kPa
    assert curve.strain[0] == pytest.approx(0.06795)
    assert curve.nominal_stress_pa[0] == pytest.approx(1490.0)


def test_mixed_tension_compression_file_splits_by_sign(materials_data_dir):
    curves = read_curves(materials_data_dir / "kawamura2001_pdms_uniaxial_tension_compression.csv")
    by_test = {c.test: c for c in curves}
    assert set(by_test) == {"tension", "compression"}
    assert by_test["compression"].n_points + by_test["tension"].n_points == 33
    assert np.all(by_test["compression"].nominal_stress_pa < 0) and np.all(by_test["compression"].strain < 0)
    assert by_test["compression"].nominal_stress_pa[0] == pytest.approx(-0.2391893237e6)  # MPa -> Pa


def test_raw_curve_and_curve_column(tmp_path):
    path = tmp_path / "raw.csv"
    path.write_text("curve,displacement_mm,force_n\na,1,0.5\na,2,1.0\nb,-1,-3\nb,-2,-7\n")
    curves = read_curves(path)
    assert [(c.test, c.n_points) for c in curves] == [("tension", 2), ("compression", 2)]
    assert curves[1].force_n.tolist() == [-3.0, -7.0]


def test_displacement_field_groups_states(tmp_path):
    path = tmp_path / "field.csv"
    path.write_text(
        "x_mm,y_mm,z_mm,x_deformed_mm,y_deformed_mm,z_deformed_mm,grip_displacement_mm\n"
        "1,2.5,0,1.2,2.4,0,5\n2,2.5,0,2.3,2.4,0,5\n1,2.5,0,1.4,2.3,0,10\n"
    )
    fields = read_displacement_fields(path)
    assert [len(f.rest_mm) for f in fields] == [2, 1]
    assert fields[1].grip_displacement_mm == 10 and fields[0].test == "tension"


BAD = {
    "empty": ("", "empty file"),
    "header_only": ("stretch,nominal_stress_kpa\n", "no data rows"),
    "missing_column": ("stretch,time_s\n1.1,0\n1.2,1\n", "missing"),
    "unknown_column": (
        "stretch,nominal_stress_kpa,colour\n1.1,1,red\n1.2,2,blue\n",
        "unknown column 'colour'",
    ),
    "non_numeric": ("stretch,nominal_stress_kpa\n1.1,1\n1.2,abc\n", "line 3.*'abc' is not a number"),
    "one_point": ("stretch,nominal_stress_kpa\n1.1,1\n", "at least 2"),
    "outside_range": ("stretch,nominal_stress_kpa\n2.0,100\n2.5,150\n", "outside the strain range"),
    "unit_missing": ("stretch,nominal_stress\n1.1,1\n1.2,2\n", "no unit"),
    "unknown_unit": ("stretch,nominal_stress_psi\n1.1,1\n1.2,2\n", "unknown stress unit 'psi'"),
    "ragged": ("stretch,nominal_stress_kpa\n1.1,1,7\n1.2,2\n", "line 2 has 3 cells"),
    "equibiaxial_mode": (
        "stretch,nominal_stress_kpa,mode\n1.1,1,equibiaxial\n1.2,2,equibiaxial\n",
        "not a uniaxial",
    ),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_csv_gives_one_line_and_exit_2(case, tmp_path, capsys):
    text, message = BAD[case]
    path = tmp_path / f"{case}.csv"
    path.write_text(text)
    code = main(["fit-material", str(path), "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert code == 2
    assert err.count("\n") == 1 and "Traceback" not in err
    import re

    assert re.search(message, err), err
    assert not (tmp_path / "out" / "fit.json").exists()


def test_missing_file_and_bad_specimen_are_input_errors(tmp_path, capsys):
    assert main(["fit-material", str(tmp_path / "nope.csv"), "--out", str(tmp_path)]) == 2
    path = tmp_path / "ok.csv"
    path.write_text("stretch,nominal_stress_kpa\n1.1,1\n1.2,2\n")
    assert main(["fit-material", str(path), "--specimen", "bar:55x5", "--out", str(tmp_path)]) == 2
    assert main(["fit-material", str(path), "--test", "compression", "--out", str(tmp_path)]) == 2
    assert main(["fit-material", str(path), "--poisson-ratio", "0.5", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 4 and all("error:" in line for line in err)
    with pytest.raises(InputError):
        read_curves(Path(tmp_path / "nope.csv"))
