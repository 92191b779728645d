"""Entry points: fit measurement files (`facecloning fit-material`) and build a material table.

`fit_material_files` reads curve and displacement-field CSVs, assigns them to virtual specimens
(tension -> bar, compression -> cylinder; joint fit when both exist), fits, and writes `fit.json`
(parameters, residuals, standard errors, warnings, inputs and the data's provenance notes) and
`fit.png` (measured vs simulated force-strain, the paper's Fig. 4). `fit_material_table` fits one
sample per plasticizer fraction, interpolates log E over the fraction and recommends the fraction for
a required E (the paper picks the silicone composition so the actuators' force limits are met).
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import numpy as np

from worker.engine.errors import InputError
from worker.engine.fem.material import check_poisson_ratio
from worker.engine.paths import recorded_path
from worker.engine.progress import ProgressCallback, report

from .experiments import VirtualExperiment
from .fitting import FitResult, Problem, curve_observation, field_observation, fit
from .measurements import is_field_file, read_curves, read_displacement_fields
from .plot import plot_fit, plot_table
from .specimens import (
    DEFAULT_COMPRESSION_SPECIMEN,
    DEFAULT_TENSION_SPECIMEN,
    Specimen,
    default_element_size_mm,
    parse_specimen,
)

TESTS = ("auto", "tension", "compression")


def _specimens(specimen) -> dict[str, Specimen]:
    chosen = {"tension": DEFAULT_TENSION_SPECIMEN, "compression": DEFAULT_COMPRESSION_SPECIMEN}
    if specimen is None:
        return chosen
    items = [specimen] if isinstance(specimen, (str, Specimen)) else list(specimen)
    seen: set[str] = set()
    for item in items:
        spec = parse_specimen(item) if isinstance(item, str) else item
        if spec.test in seen:
            raise InputError(f"two {spec.kind} specimens given; give at most one bar and one cylinder")
        seen.add(spec.test)
        chosen[spec.test] = spec
    return chosen


def _strain_range(strain_range) -> tuple[float, float]:
    try:
        lo, hi = (float(v) for v in strain_range)
    except (TypeError, ValueError):
        raise InputError(f"strain range must be two numbers 'lo,hi', got {strain_range!r}") from None
    if not (math.isfinite(lo) and math.isfinite(hi)) or not -0.9 < lo < hi or lo > 0 or hi < 0:
        raise InputError(f"strain range must satisfy -0.9 < lo <= 0 <= hi and lo < hi, got {lo}, {hi}")
    return lo, hi


def _provenance(paths: list[Path]) -> dict[str, str]:
    """Each source's provenance/licence section, when a PROVENANCE_PER_FILE.md sits beside it."""
    notes: dict[str, str] = {}
    for path in paths:
        sheet = path.parent / "PROVENANCE_PER_FILE.md"
        if not sheet.is_file():
            continue
        text = sheet.read_text(encoding="utf-8")
        marker = f"## {path.name}\n"
        if marker in text:
            section = text.split(marker, 1)[1].split("\n## ", 1)[0]
            notes[path.name] = section.strip()
    return notes


def build_problem(
    csv_paths, test: str = "auto", specimen=None, strain_range=(-0.2, 0.5), mesh_scale: float = 1.0
) -> tuple[Problem, dict[str, Specimen]]:
    """Read the files and set up the observations on their virtual specimens (see fit_material_files)."""
    if test not in TESTS:
        raise InputError(f"test must be one of {', '.join(TESTS)}, got {test!r}")
    paths = [Path(p) for p in ([csv_paths] if isinstance(csv_paths, (str, Path)) else csv_paths)]
    if not paths:
        raise InputError("no measurement files given")
    lo, hi = _strain_range(strain_range)
    specimens = _specimens(specimen)
    curves, fields = [], []
    for path in paths:
        if is_field_file(path):
            fields.extend(read_displacement_fields(path))
        else:
            found = read_curves(path)
            for curve in found:
                if curve.n_points < 2:
                    raise InputError(
                        f"{recorded_path(path)}: the {curve.test} curve has {curve.n_points} point; "
                        "at least 2 needed"
                    )
            curves.extend(found)
    if test != "auto":
        for item in [*curves, *fields]:
            if item.test != test:
                raise InputError(
                    f"{recorded_path(item.source)}: contains {item.test} data but --test is {test} (use auto)"
                )
    strains: dict[str, list[float]] = {"tension": [], "compression": []}
    for curve in curves:
        spec = specimens[curve.test]
        s = (
            curve.strain
            if curve.nominal_stress_pa is not None
            else curve.displacement_mm / spec.gauge_length_mm
        )
        inside = s[(s >= lo) & (s <= hi) & (s != 0)]
        strains[curve.test].extend(inside.tolist())
    field_strains: dict[str, list[float]] = {"tension": [], "compression": []}
    for item in fields:
        if item.grip_displacement_mm is not None:
            s = item.grip_displacement_mm / specimens[item.test].gauge_length_mm
            if not lo <= s <= hi:
                raise InputError(
                    f"{recorded_path(item.source)}: field strain {s:.3f} lies outside the strain range "
                    f"{lo}..{hi}"
                )
            field_strains[item.test].append(s)
    experiments: dict[str, VirtualExperiment] = {}
    for kind in ("tension", "compression"):
        wanted = strains[kind] + field_strains[kind]
        has_force_fields = any(f.test == kind and f.force_n is not None for f in fields)
        if not wanted and not has_force_fields:
            continue
        limit = hi if kind == "tension" else lo
        if not has_force_fields:
            limit = max(wanted) if kind == "tension" else min(wanted)
        if limit == 0:
            continue
        spec = specimens[kind]
        size = default_element_size_mm(spec) * mesh_scale
        experiments[kind] = VirtualExperiment(spec, limit, size, tuple(field_strains[kind]))
    observations = []
    for curve in curves:
        if curve.test in experiments:
            o = curve_observation(curve, experiments[curve.test], (lo, hi))
            if o is not None:
                observations.append(o)
    if not observations:
        raise InputError(f"all curve points lie outside the strain range {lo:g}..{hi:g}")
    located = [field_observation(item, experiments[item.test]) for item in fields if item.test in experiments]
    return Problem(observations, located), specimens


def fit_material_files(
    csv_paths,
    out_dir,
    test: str = "auto",
    specimen=None,
    strain_range=(-0.2, 0.5),
    poisson_ratio: float | None = None,
    callback: ProgressCallback | None = None,
    mesh_scale: float = 1.0,
) -> dict:
    """Fit the neo-Hookean E (and nu when determinable) to measurement CSVs; write fit.json and fit.png.

    csv_paths: curve and displacement-field CSVs (see `measurements`). test: "auto" | "tension" |
    "compression". specimen: None, "bar:LxWxT[:clamped|sliding]", "cylinder:DxH[:frictionless|bonded]",
    a Specimen, or a list of them (defaults: the paper's 55x5x2 mm clamped bar and 50x12 mm cylinder
    between frictionless platens). strain_range: (lo, hi) engineering strain. poisson_ratio: fix nu
    instead of testing whether the data determine it. mesh_scale: multiplies the default element size
    (tests use coarse meshes). Returns the summary written to out_dir/fit.json.
    """
    started = time.perf_counter()
    if not (isinstance(mesh_scale, int | float) and math.isfinite(mesh_scale) and 0.1 <= mesh_scale <= 10):
        raise InputError(f"mesh scale must be a number in 0.1..10, got {mesh_scale!r}")
    if poisson_ratio is not None:
        poisson_ratio = check_poisson_ratio(poisson_ratio)
    out = Path(out_dir)
    problem, specimens = build_problem(csv_paths, test, specimen, strain_range, mesh_scale)
    report(callback, "fit-material", message=f"{len(problem.curves)} curves, {len(problem.fields)} fields")
    result: FitResult = fit(problem, poisson_ratio, callback)
    out.mkdir(parents=True, exist_ok=True)
    summary = result.as_dict()
    sources = sorted(
        {Path(o.curve.source) for o in problem.curves} | {Path(o.field.source) for o in problem.fields}
    )
    summary.update(
        {
            "strain_range": list(_strain_range(strain_range)),
            "test": test,
            "inputs": [recorded_path(p) for p in sources],  # by name, as each curve's "source"
            "specimens": {
                x.specimen.test: {
                    "specimen": x.specimen.describe(),
                    "mesh": "eighth-symmetry model",
                    "nodes": x.mesh.n_nodes,
                    "tets": int(len(x.mesh.tets)),
                    "element_size_mm": x.mesh.element_size_mm,
                    "sweep_strains": x.strains.tolist(),
                }
                for x in problem.experiments
            },
            "provenance": _provenance(sources),
            "wall_seconds": time.perf_counter() - started,
        }
    )
    plot_fit(problem, result, out / "fit.png")
    (out / "fit.json").write_text(json.dumps(summary, indent=2))
    return summary


def interpolate_fraction(fractions: np.ndarray, moduli_pa: np.ndarray, required_pa: float) -> float:
    """Plasticizer fraction giving E = required_pa, interpolating log E linearly between samples.

    Raises InputError when E is not monotonic in the fraction or the required E lies outside the table.
    """
    order = np.argsort(fractions)
    f, log_e = np.asarray(fractions)[order], np.log(np.asarray(moduli_pa)[order])
    steps = np.diff(log_e)
    if not (np.all(steps < 0) or np.all(steps > 0)):
        raise InputError("fitted E is not monotonic in the plasticizer fraction; cannot recommend a fraction")
    target = math.log(required_pa)
    if not min(log_e) <= target <= max(log_e):
        raise InputError(
            f"required E {required_pa:g} Pa lies outside the fitted range {math.exp(min(log_e)):.4g}.."
            f"{math.exp(max(log_e)):.4g} Pa"
        )
    if steps[0] < 0:
        f, log_e = f[::-1], log_e[::-1]
    return float(np.interp(target, log_e, f))


def fit_material_table(
    samples,
    out_dir,
    required_youngs_modulus_pa: float | None = None,
    callback: ProgressCallback | None = None,
    **fit_options,
) -> dict:
    """Fit each (plasticizer_fraction, csv_paths) sample and tabulate E, nu, mu, kappa over the fraction.

    Writes out_dir/sample_<i>/fit.json|png, out_dir/table.json and out_dir/table.png; with
    required_youngs_modulus_pa also the recommended fraction (log-linear interpolation).
    """
    samples = list(samples)
    if len(samples) < 2:
        raise InputError("a material table needs at least two samples at different plasticizer fractions")
    fractions = np.array([float(f) for f, _ in samples])
    if len(set(fractions.tolist())) != len(fractions) or np.any((fractions < 0) | (fractions > 1)):
        raise InputError("plasticizer fractions must be distinct numbers in [0, 1]")
    out = Path(out_dir)
    rows = []
    for index, (fraction, paths) in enumerate(samples):
        report(
            callback, "material table", iteration=index, total=len(samples), message=f"fraction {fraction}"
        )
        summary = fit_material_files(paths, out / f"sample_{index}", callback=callback, **fit_options)
        rows.append(
            {
                "plasticizer_fraction": float(fraction),
                "inputs": summary["inputs"],
                **{
                    k: summary[k]
                    for k in (
                        "youngs_modulus_pa",
                        "poisson_ratio",
                        "shear_modulus_pa",
                        "bulk_modulus_pa",
                        "rms_residual",
                        "poisson_ratio_identified",
                    )
                },
                "youngs_modulus_stderr_pa": summary["standard_errors"]["youngs_modulus_pa"],
            }
        )
    moduli = np.array([r["youngs_modulus_pa"] for r in rows])
    table = {
        "samples": sorted(rows, key=lambda r: r["plasticizer_fraction"]),
        "interpolation": "log E linear in the plasticizer fraction between fitted samples",
    }
    recommended = None
    if required_youngs_modulus_pa is not None:
        recommended = interpolate_fraction(fractions, moduli, float(required_youngs_modulus_pa))
        table["required_youngs_modulus_pa"] = float(required_youngs_modulus_pa)
        table["recommended_plasticizer_fraction"] = recommended
    out.mkdir(parents=True, exist_ok=True)
    plot_table(fractions, moduli, out / "table.png", required_youngs_modulus_pa, recommended)
    (out / "table.json").write_text(json.dumps(table, indent=2))
    return table
