"""Material fitting: refinement study, synthetic recovery, real-curve fits and the wall time of one fit.

Run: `.venv/bin/python benchmarks/bench_material_fit.py [--quick]`. Prints a JSON summary and writes
it with the per-fit outputs under benchmarks/results/material_fit/ (git-ignored). The numbers in
docs/materials.md and docs/benchmarks.md ("## Material fitting") come from this script. --quick skips
the finest refinement level and fits only a few real curves.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "tests" / "engine" / "materials"))

from synthetic import bar_surface_points, write_curve, write_field  # noqa: E402

from worker.engine.materials import fit_material_files, parse_specimen  # noqa: E402
from worker.engine.materials.experiments import refinement_study  # noqa: E402

REAL = [
    "kawamura2001_pdms_uniaxial_tension_compression.csv",
    "meunier2008_silicone_uniaxial_tension_compression.csv",
    "srmd_ecoflex_00_10_uniaxial.csv",
    "srmd_ecoflex_00_30_uniaxial.csv",
    "srmd_ecoflex_00_35_fast_uniaxial.csv",
    "srmd_ecoflex_00_50_uniaxial.csv",
    "srmd_dragon_skin_10_medium_uniaxial.csv",
    "srmd_dragon_skin_20_uniaxial.csv",
    "srmd_dragon_skin_30_uniaxial.csv",
    "srmd_dragon_skin_fx_pro_uniaxial.csv",
]


def shared_data() -> Path:
    import os

    configured = os.environ.get("FACECLONING_SHARED_DATA")
    return Path(configured) if configured else REPO.parent / "shared" / "data"


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--only", choices=("refinement", "synthetic", "real"), default=None)
    args = parser.parse_args()
    out = REPO / "benchmarks" / "results" / "material_fit"
    out.mkdir(parents=True, exist_ok=True)
    summary: dict = {}

    if args.only in (None, "refinement"):
        sizes = [1.0, 0.5, 0.25] if args.quick else [1.0, 0.5, 0.25, 0.125]
        summary["refinement"] = [
            refinement_study(parse_specimen("bar:55x5x2:clamped"), nu, sizes) for nu in (0.47, 0.49)
        ] + [
            refinement_study(
                parse_specimen("cylinder:50x12:bonded"), 0.47, [4.0, 2.0, 1.0] + ([] if args.quick else [0.5])
            ),
            refinement_study(parse_specimen("bar:55x5x2:sliding"), 0.47, [5.0, 2.5, 1.25]),
            refinement_study(parse_specimen("cylinder:50x12:frictionless"), 0.47, [5.0, 2.5, 1.25]),
        ]
        print(json.dumps(summary["refinement"], indent=1), flush=True)

    if args.only in (None, "synthetic"):
        # Data from a mesh twice as fine as the fit's (so the fit also carries its discretization error).
        rng = np.random.default_rng(11)
        data = out / "synthetic"
        data.mkdir(exist_ok=True)
        e, nu = 78e3, 0.46
        write_curve(data / "tension.csv", "bar:55x5x2", e, nu, np.linspace(0.02, 0.5, 25), 0.01, rng, 0.125)
        write_curve(data / "compression.csv", "cylinder:50x12", e, nu, -np.linspace(0.01, 0.2, 20), 0.01, rng)
        write_field(data / "field.csv", "bar:55x5x2", nu, 0.3, bar_surface_points(200, rng), 0.01, rng, 0.125)
        runs = {}
        for name, files in {
            "tension+compression": ["tension.csv", "compression.csv"],
            "tension+field": ["tension.csv", "field.csv"],
        }.items():
            started, cpu = time.perf_counter(), time.process_time()
            s = fit_material_files([data / f for f in files], out / f"synthetic_{name}")
            runs[name] = {
                "true": {"youngs_modulus_pa": e, "poisson_ratio": nu},
                "youngs_modulus_pa": s["youngs_modulus_pa"],
                "youngs_modulus_error": s["youngs_modulus_pa"] / e - 1,
                "poisson_ratio": s["poisson_ratio"],
                "poisson_ratio_error": s["poisson_ratio"] - nu,
                "poisson_ratio_identified": s["poisson_ratio_identified"],
                "standard_errors": s["standard_errors"],
                "rms_residual": s["rms_residual"],
                "fem_sweeps": s["fem_sweeps"],
                "wall_seconds": time.perf_counter() - started,
                "cpu_seconds": time.process_time() - cpu,
            }
            print(name, json.dumps(runs[name]), flush=True)
        summary["synthetic"] = runs

    if args.only in (None, "real"):
        rows = []
        for name in REAL[:3] if args.quick else REAL:
            started, cpu = time.perf_counter(), time.process_time()
            s = fit_material_files([shared_data() / "materials" / name], out / Path(name).stem)
            rows.append(
                {
                    "file": name,
                    "youngs_modulus_pa": s["youngs_modulus_pa"],
                    "youngs_modulus_stderr_pa": s["standard_errors"]["youngs_modulus_pa"],
                    "shear_modulus_pa": s["shear_modulus_pa"],
                    "poisson_ratio": s["poisson_ratio"],
                    "poisson_ratio_identified": s["poisson_ratio_identified"],
                    "nu_stderr_screen": s["poisson_ratio_data_stderr"],
                    "rms_residual": s["rms_residual"],
                    "max_residual": s["max_residual"],
                    "points_used": s["points_used"],
                    "per_curve": [(c["test"], c["points_used"], c["rms_residual"]) for c in s["curves"]],
                    "fem_sweeps": s["fem_sweeps"],
                    "wall_seconds": time.perf_counter() - started,
                    "cpu_seconds": time.process_time() - cpu,
                }
            )
            print(json.dumps(rows[-1]), flush=True)
        summary["real"] = rows

    (out / f"summary{'_' + args.only if args.only else ''}.json").write_text(json.dumps(summary, indent=2))


if __name__ == "__main__":
    main()
