"""Readers for material measurements: force-strain curves and surface displacement fields (CSV).

Curve files have a header and either `displacement_mm,force_n` (raw machine output; the specimen says
how to turn it into strain) or `stretch,nominal_stress_<unit>` with unit pa, kpa or mpa (the convention
of `shared/data/materials/*.csv`: stretch = 1 + engineering strain, nominal stress = force / undeformed
area). Rows with negative strain are compression, the others tension; both may be mixed in one file.
An optional `curve` column splits one file into several curves; the bookkeeping columns of the shared
data (`time_s`, `engineering_strain`, `true_strain`, `true_stress_<unit>`, `mode`) are accepted and
ignored. Anything else is refused with a one-line `InputError`.

Displacement-field files (what a stereo capture of the loaded sample gives, paper Sec. 4) have
`x_mm,y_mm,z_mm` (rest positions of surface points in specimen coordinates, origin at the centre, the
loading axis x for the bar and z for the cylinder), `x_deformed_mm,y_deformed_mm,z_deformed_mm` and the
known load as `grip_displacement_mm` or `force_n` (one value per captured state; rows with equal load
form one state). Positive load = tension (bar), negative = compression (cylinder).
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from worker.engine.errors import InputError

STRESS_UNITS_PA = {"pa": 1.0, "kpa": 1e3, "mpa": 1e6}
IGNORED_COLUMNS = {"time_s", "engineering_strain", "true_strain", "mode"}
# Values of an optional `mode` column that describe a uniaxial test; other modes (equibiaxial, pure shear)
# need other virtual experiments and are refused rather than silently fitted as uniaxial.
UNIAXIAL_MODES = {"tension", "compression", "uniaxial", "uniaxial_tension", "uniaxial_compression"}
FIELD_COLUMNS = ("x_mm", "y_mm", "z_mm", "x_deformed_mm", "y_deformed_mm", "z_deformed_mm")


@dataclass
class Curve:
    """One measured force-strain curve of one test kind.

    strain: (k,) engineering strain (stretch - 1 or displacement / gauge length), >0 tension, <0 compression.
    Exactly one of (displacement_mm, force_n) or nominal_stress_pa is given, matching the file's columns.
    """

    source: str
    label: str
    test: str
    strain: np.ndarray
    nominal_stress_pa: np.ndarray | None = None
    displacement_mm: np.ndarray | None = None
    force_n: np.ndarray | None = None

    @property
    def n_points(self) -> int:
        return len(self.strain)


@dataclass
class DisplacementField:
    """Measured positions of surface points at one known load.

    rest_mm, deformed_mm: (k, 3) float, mm. Exactly one of grip_displacement_mm / force_n is set.
    """

    source: str
    label: str
    test: str
    rest_mm: np.ndarray
    deformed_mm: np.ndarray
    grip_displacement_mm: float | None = None
    force_n: float | None = None
    extra: dict = field(default_factory=dict)


def _read_table(path: Path) -> tuple[list[str], list[list[str]]]:
    if not path.is_file():
        raise InputError(f"{path.name}: no such file")
    try:
        text = path.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError:
        raise InputError(f"{path.name}: not a UTF-8 text CSV file") from None
    rows = [row for row in csv.reader(text.splitlines()) if any(cell.strip() for cell in row)]
    if not rows:
        raise InputError(f"{path.name}: empty file (expected a header and data rows)")
    header = [cell.strip().lower() for cell in rows[0]]
    if len(set(header)) != len(header):
        raise InputError(f"{path.name}: duplicate column names in the header {rows[0]}")
    for number, row in enumerate(rows[1:], start=2):
        if len(row) != len(header):
            raise InputError(f"{path.name}: line {number} has {len(row)} cells, the header has {len(header)}")
    return header, rows[1:]


def _numeric(path: Path, header: list[str], rows: list[list[str]], column: str) -> np.ndarray:
    index = header.index(column)
    values = np.empty(len(rows))
    for number, row in enumerate(rows, start=2):
        try:
            values[number - 2] = float(row[index])
        except ValueError:
            raise InputError(
                f"{path.name}: line {number}, column {column!r}: {row[index]!r} is not a number"
            ) from None
        if not math.isfinite(values[number - 2]):
            raise InputError(f"{path.name}: line {number}, column {column!r}: {row[index]!r} is not finite")
    return values


def _stress_column(path: Path, header: list[str]) -> tuple[str | None, float]:
    """The first nominal-stress column with a known unit, its factor to Pa; None when there is none."""
    candidates = [c for c in header if c.startswith("nominal_stress")]
    for column in candidates:
        unit = column[len("nominal_stress") :].lstrip("_")
        if unit in STRESS_UNITS_PA:
            return column, STRESS_UNITS_PA[unit]
    if candidates:
        unit = candidates[0][len("nominal_stress") :].lstrip("_")
        if not unit:
            raise InputError(
                f"{path.name}: column 'nominal_stress' has no unit; name it nominal_stress_pa, _kpa or _mpa"
            )
        raise InputError(
            f"{path.name}: unknown stress unit {unit!r} in column {candidates[0]!r} (use pa, kpa or mpa)"
        )
    return None, 1.0


def is_field_file(path: str | Path) -> bool:
    """True when the CSV's header names displacement-field columns (x_mm ...)."""
    header, _ = _read_table(Path(path))
    return "x_mm" in header


def read_curves(path: str | Path) -> list[Curve]:
    """All curves of one CSV file, split by the optional `curve` column and by the sign of the strain."""
    path = Path(path)
    header, rows = _read_table(path)
    if not rows:
        raise InputError(f"{path.name}: no data rows after the header")
    stress_column, factor = _stress_column(path, header)
    has_raw = "displacement_mm" in header or "force_n" in header
    if has_raw and stress_column is not None:
        raise InputError(
            f"{path.name}: both displacement_mm/force_n and stretch/nominal_stress columns; keep one pair"
        )
    if has_raw:
        for needed in ("displacement_mm", "force_n"):
            if needed not in header:
                raise InputError(
                    f"{path.name}: column {needed!r} missing (raw curves need displacement_mm and force_n)"
                )
        used = {"displacement_mm", "force_n"}
    else:
        if "stretch" not in header or stress_column is None:
            missing = "stretch" if "stretch" not in header else "nominal_stress_<pa|kpa|mpa>"
            raise InputError(
                f"{path.name}: column {missing!r} missing; a curve needs displacement_mm,force_n or "
                "stretch,nominal_stress_<pa|kpa|mpa>"
            )
        used = {"stretch", stress_column}
    for column in header:
        if column in used or column in IGNORED_COLUMNS or column == "curve":
            continue
        if column.startswith("nominal_stress") or column.startswith("true_stress"):
            continue
        raise InputError(f"{path.name}: unknown column {column!r}")

    if has_raw:
        displacement = _numeric(path, header, rows, "displacement_mm")
        force = _numeric(path, header, rows, "force_n")
        strain = None
    else:
        stretch = _numeric(path, header, rows, "stretch")
        stress = _numeric(path, header, rows, stress_column) * factor
        if np.any(stretch <= 0):
            raise InputError(
                f"{path.name}: stretch must be positive (line {int(np.argmax(stretch <= 0)) + 2})"
            )
        strain = stretch - 1.0
    if "mode" in header:
        for number, row in enumerate(rows, start=2):
            mode = row[header.index("mode")].strip().lower()
            if mode not in UNIAXIAL_MODES:
                raise InputError(
                    f"{path.name}: line {number}: mode {mode!r} is not a uniaxial tension/compression test"
                )
    ids = [row[header.index("curve")].strip() for row in rows] if "curve" in header else [""] * len(rows)
    sign_source = displacement if has_raw else strain
    curves = []
    for curve_id in dict.fromkeys(ids):
        in_curve = np.array([i == curve_id for i in ids])
        for test, in_test in (("compression", sign_source < 0), ("tension", sign_source >= 0)):
            pick = in_curve & in_test
            if not pick.any():
                continue
            label = (
                path.stem
                + (f"[{curve_id}]" if curve_id else "")
                + (f" {test}" if np.any(in_curve & ~in_test) else "")
            )
            if has_raw:
                curves.append(
                    Curve(
                        str(path),
                        label,
                        test,
                        np.full(pick.sum(), np.nan),
                        displacement_mm=displacement[pick],
                        force_n=force[pick],
                    )
                )
            else:
                curves.append(Curve(str(path), label, test, strain[pick], nominal_stress_pa=stress[pick]))
    return curves


def read_displacement_fields(path: str | Path) -> list[DisplacementField]:
    """All captured states of one displacement-field CSV (rows grouped by their load value)."""
    path = Path(path)
    header, rows = _read_table(path)
    for needed in FIELD_COLUMNS:
        if needed not in header:
            raise InputError(
                f"{path.name}: column {needed!r} missing (a displacement field needs "
                f"{', '.join(FIELD_COLUMNS)})"
            )
    loads = [c for c in ("grip_displacement_mm", "force_n") if c in header]
    if len(loads) != 1:
        raise InputError(
            f"{path.name}: a displacement field needs exactly one of grip_displacement_mm or force_n"
        )
    for column in header:
        if column not in FIELD_COLUMNS and column != loads[0]:
            raise InputError(f"{path.name}: unknown column {column!r}")
    if not rows:
        raise InputError(f"{path.name}: no data rows after the header")
    values = np.stack([_numeric(path, header, rows, c) for c in FIELD_COLUMNS], axis=1)
    load = _numeric(path, header, rows, loads[0])
    fields = []
    for value in dict.fromkeys(load.tolist()):
        if value == 0.0:
            raise InputError(f"{path.name}: a displacement field at zero load carries no information")
        pick = load == value
        test = "tension" if value > 0 else "compression"
        label = f"{path.stem} @ {value:g} {'mm' if loads[0] == 'grip_displacement_mm' else 'N'}"
        kwargs = {"grip_displacement_mm": value} if loads[0] == "grip_displacement_mm" else {"force_n": value}
        fields.append(DisplacementField(str(path), label, test, values[pick, :3], values[pick, 3:], **kwargs))
    return fields
