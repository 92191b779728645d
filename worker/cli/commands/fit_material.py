"""`facecloning fit-material CSV [CSV ...]`: neo-Hookean parameters of a silicone from its test curves.

Writes DIR/fit.json (E, nu, mu, kappa, residuals, standard errors, whether nu was identified, warnings,
the data's provenance) and DIR/fit.png (measured vs simulated force-strain, the paper's Fig. 4). With
--plasticizer-fractions (one per CSV) each CSV is one sample of a material table: DIR/table.json,
DIR/table.png and, with --required-youngs-modulus-pa, the recommended fraction.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path


def _pair(text: str) -> tuple[float, float]:
    parts = text.split(",")
    if len(parts) != 2:
        raise argparse.ArgumentTypeError(f"expected lo,hi (e.g. -0.2,0.5), got {text!r}")
    try:
        return float(parts[0]), float(parts[1])
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected two numbers lo,hi, got {text!r}") from None


def _fractions(text: str) -> list[float]:
    try:
        return [float(v) for v in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}") from None


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "fit-material",
        help="fit neo-Hookean E and nu to tension/compression curves",
        description="Fit the skin material (paper Sec. 4) with FEM virtual experiments: curves as "
        "displacement_mm,force_n or stretch,nominal_stress_<pa|kpa|mpa>; optional displacement "
        "fields (x_mm,y_mm,z_mm,x_deformed_mm,y_deformed_mm,z_deformed_mm + grip_displacement_mm "
        "or force_n).",
    )
    # `--strain-range -0.2,0.5` (the spelling): argparse would take "-0.2,0.5" for an option; teach
    # this parser that a comma-separated pair of numbers starting with "-" is a value.
    parser._negative_number_matcher = re.compile(r"^-\d*\.?\d+(,-?\d*\.?\d+)?$")
    parser.add_argument("csv", type=Path, nargs="+", help="curve or displacement-field CSV files")
    parser.add_argument(
        "--test",
        choices=("auto", "tension", "compression"),
        default="auto",
        help="which test the curves are (auto: by the sign of the strain; both fitted jointly)",
    )
    parser.add_argument(
        "--specimen",
        action="append",
        default=None,
        help="bar:LxWxT[:clamped|sliding] or cylinder:DxH[:frictionless|bonded] in mm "
        "(repeat for both; default bar:55x5x2:clamped, cylinder:50x12:frictionless)",
    )
    parser.add_argument("--strain-range", type=_pair, default=(-0.2, 0.5), help="fitted strain range lo,hi")
    parser.add_argument(
        "--poisson-ratio",
        type=float,
        default=None,
        help="fix nu instead of fitting it (default: fitted when the data determine it, else 0.47)",
    )
    parser.add_argument(
        "--plasticizer-fractions",
        type=_fractions,
        default=None,
        help="one fraction per CSV: fit each CSV as a sample and build a material table",
    )
    parser.add_argument(
        "--required-youngs-modulus-pa",
        type=float,
        default=None,
        help="with --plasticizer-fractions: recommend the fraction giving this E",
    )
    parser.add_argument(
        "--mesh-scale",
        type=float,
        default=1.0,
        help="multiply the specimen element size (default 1: force discretization error < 0.5 %%)",
    )
    parser.add_argument("--out", type=Path, required=True, help="output folder")
    parser.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from worker.engine.materials import SweepFailed

    try:
        return _run(args)
    except SweepFailed as error:  # the input was fine but a virtual experiment did not converge: exit 1
        sys.stderr.write(f"facecloning fit-material: {error}\n")
        return 1


def _run(args: argparse.Namespace) -> int:
    from worker.engine.errors import InputError
    from worker.engine.materials import fit_material_files, fit_material_table

    options = dict(
        test=args.test,
        specimen=args.specimen,
        strain_range=args.strain_range,
        poisson_ratio=args.poisson_ratio,
        mesh_scale=args.mesh_scale,
    )
    if args.plasticizer_fractions is not None:
        if len(args.plasticizer_fractions) != len(args.csv):
            raise InputError(
                f"{len(args.plasticizer_fractions)} plasticizer fractions for {len(args.csv)} CSV files"
            )
        table = fit_material_table(
            list(zip(args.plasticizer_fractions, [[p] for p in args.csv], strict=True)),
            args.out,
            required_youngs_modulus_pa=args.required_youngs_modulus_pa,
            **options,
        )
        print(json.dumps(table, indent=2))
        return 0
    if args.required_youngs_modulus_pa is not None:
        raise InputError("--required-youngs-modulus-pa needs --plasticizer-fractions")
    summary = fit_material_files(args.csv, args.out, **options)
    keys = (
        "youngs_modulus_pa",
        "poisson_ratio",
        "shear_modulus_pa",
        "bulk_modulus_pa",
        "poisson_ratio_identified",
        "rms_residual",
        "max_residual",
        "points_used",
        "warnings",
    )
    print(json.dumps({k: summary[k] for k in keys}, indent=2))
    print(f"wrote {args.out / 'fit.json'} and {args.out / 'fit.png'}")
    return 0
