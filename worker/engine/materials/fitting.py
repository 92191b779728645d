"""Least-squares fit of the neo-Hookean parameters to measured curves and displacement fields.

Paper Sec. 4: the FEM parameters that best reproduce the measurements are found by simulated annealing.
Here the objective is the sum of squared relative residuals: for each curve point
(F_sim - F_meas) / max(|F_meas|, floor * max|F_meas| of its curve), and for each displacement-field
component (u_sim - u_meas) / max(|u_meas|, floor * max|u_meas| of its field).

Because a displacement-controlled virtual experiment gives force / E at a fixed nu (see
`experiments`), E is eliminated in closed form (variable projection) and the global stage, scipy's
`dual_annealing` (the paper's simulated annealing), searches nu alone; a bounded scalar minimisation
refines it. Standard errors come from the Jacobian of the residuals (central differences in nu over
cached sweeps, analytic in E): cov = s^2 (J^T J)^-1 with s^2 = RSS / (n - p).

Tension/compression curves barely constrain nu. The data's information about nu is screened first at
the default nu by the same Jacobian: when the standard error of nu would exceed
tolerances.POISSON_RATIO_IDENTIFIED_STDERR, nu is fixed to the default (0.47, the paper's skin) and
the result says so. A displacement field (lateral contraction, bulging) usually determines it.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import dual_annealing, minimize_scalar

from worker.engine.errors import InputError
from worker.engine.fem.material import shear_bulk_from_youngs_poisson, shear_bulk_stderr_pa
from worker.engine.paths import recorded_path
from worker.engine.progress import ProgressCallback, report

from . import tolerances
from .experiments import VirtualExperiment
from .measurements import Curve, DisplacementField
from .specimens import locate_points


@dataclass
class CurveObservation:
    """The used points of one curve on its virtual specimen. Arrays (k,): strain, force_n, scale_n."""

    curve: Curve
    experiment: VirtualExperiment
    strain: np.ndarray
    force_n: np.ndarray
    scale_n: np.ndarray


@dataclass
class FieldObservation:
    """One displacement field located in its specimen mesh. measured_mm, scale_mm: (k, 3)."""

    field: DisplacementField
    experiment: VirtualExperiment
    tets: np.ndarray
    weights: np.ndarray
    sign: np.ndarray
    measured_mm: np.ndarray
    scale_mm: np.ndarray


@dataclass
class FitResult:
    """Fitted parameters and their quality; `as_dict` is what fit.json holds."""

    youngs_modulus_pa: float
    poisson_ratio: float
    poisson_ratio_identified: bool
    poisson_ratio_source: str
    youngs_modulus_stderr_pa: float
    poisson_ratio_stderr: float | None
    rms_residual: float
    max_residual: float
    field_rms_residual_mm: float | None
    field_max_residual_mm: float | None
    points_used: int
    field_points_used: int
    warnings: list[str]
    global_evaluations: int
    sweeps_run: int
    fem_seconds: float
    wall_seconds: float
    per_curve: list[dict] = field(default_factory=list)

    @property
    def shear_modulus_pa(self) -> float:
        return shear_bulk_from_youngs_poisson(self.youngs_modulus_pa, self.poisson_ratio)[0]

    @property
    def bulk_modulus_pa(self) -> float:
        return shear_bulk_from_youngs_poisson(self.youngs_modulus_pa, self.poisson_ratio)[1]

    def as_dict(self) -> dict:
        e, nu = self.youngs_modulus_pa, self.poisson_ratio
        mu, kappa = self.shear_modulus_pa, self.bulk_modulus_pa
        # nu's error counts only when nu was fitted.
        s_nu = (self.poisson_ratio_stderr or 0.0) if self.poisson_ratio_identified else 0.0
        mu_se, kappa_se = shear_bulk_stderr_pa(e, nu, self.youngs_modulus_stderr_pa, s_nu)
        return {
            "youngs_modulus_pa": e,
            "poisson_ratio": nu,
            "shear_modulus_pa": mu,
            "bulk_modulus_pa": kappa,
            "poisson_ratio_identified": self.poisson_ratio_identified,
            "poisson_ratio_source": self.poisson_ratio_source,
            "standard_errors": {
                "youngs_modulus_pa": self.youngs_modulus_stderr_pa,
                "poisson_ratio": self.poisson_ratio_stderr if self.poisson_ratio_identified else None,
                "shear_modulus_pa": mu_se,
                "bulk_modulus_pa": kappa_se,
            },
            # what the data say about nu: its standard error at the fitted nu, or at the default when
            # the screen found the data uninformative (None when nu was given)
            "poisson_ratio_data_stderr": self.poisson_ratio_stderr,
            "rms_residual": self.rms_residual,
            "max_residual": self.max_residual,
            "residual_definition": (
                "relative force residual (F_sim - F_meas) / max(|F_meas|, "
                f"{tolerances.RELATIVE_RESIDUAL_FLOOR} * max|F_meas| of the curve)"
            ),
            "field_rms_residual_mm": self.field_rms_residual_mm,
            "field_max_residual_mm": self.field_max_residual_mm,
            "points_used": self.points_used,
            "field_points_used": self.field_points_used,
            "warnings": self.warnings,
            "global_evaluations": self.global_evaluations,
            "fem_sweeps": self.sweeps_run,
            "fem_seconds": self.fem_seconds,
            "wall_seconds": self.wall_seconds,
            "curves": self.per_curve,
        }


def _relative_scale(values: np.ndarray) -> np.ndarray:
    peak = float(np.max(np.abs(values))) if values.size else 0.0
    return np.maximum(np.abs(values), tolerances.RELATIVE_RESIDUAL_FLOOR * peak)


def curve_observation(
    curve: Curve, experiment: VirtualExperiment, strain_range: tuple[float, float]
) -> CurveObservation | None:
    """The curve's points inside the strain range on the specimen (None when none remain)."""
    spec = experiment.specimen
    if curve.nominal_stress_pa is not None:
        strain = curve.strain
        force = curve.nominal_stress_pa * spec.cross_section_mm2 * 1e-6  # Pa * mm^2 = 1e-6 N
    else:
        strain = curve.displacement_mm / spec.gauge_length_mm
        force = curve.force_n
    lo, hi = strain_range
    keep = (strain >= lo - 1e-12) & (strain <= hi + 1e-12) & (np.abs(strain) > tolerances.MIN_ABS_STRAIN)
    if not keep.any():
        return None
    return CurveObservation(curve, experiment, strain[keep], force[keep], _relative_scale(force[keep]))


def field_observation(item: DisplacementField, experiment: VirtualExperiment) -> FieldObservation:
    tets, weights, sign = locate_points(experiment.mesh, item.rest_mm)
    measured = item.deformed_mm - item.rest_mm
    return FieldObservation(item, experiment, tets, weights, sign, measured, _relative_scale(measured))


class Problem:
    """All observations with their virtual experiments; evaluates residuals at (E, nu)."""

    def __init__(self, curves: list[CurveObservation], fields: list[FieldObservation]) -> None:
        if not curves:
            raise InputError("no curve points inside the strain range: nothing to fit")
        self.curves, self.fields = curves, fields
        self.experiments = list({id(o.experiment): o.experiment for o in [*curves, *fields]}.values())
        self.force_controlled = any(f.field.force_n is not None for f in fields)
        self.evaluations = 0

    def _curve_parts(self, nu: float) -> tuple[np.ndarray, np.ndarray]:
        """a, b with relative curve residuals = E * a - b."""
        a = [o.experiment.sweep(nu).force_per_pa_at(o.strain) / o.scale_n for o in self.curves]
        b = [o.force_n / o.scale_n for o in self.curves]
        return np.concatenate(a), np.concatenate(b)

    def field_displacements(self, o: FieldObservation, e: float, nu: float) -> np.ndarray:
        """(k, 3) simulated displacements of a field's points at modulus e (Pa) and nu."""
        sweep = o.experiment.sweep(nu)
        gauge = o.experiment.specimen.gauge_length_mm
        if o.field.grip_displacement_mm is not None:
            strain = o.field.grip_displacement_mm / gauge
        else:
            strain = sweep.strain_at_force_per_pa(o.field.force_n / e)
        nodal = sweep.displacements_at(strain)
        return np.einsum("kj,kjc->kc", o.weights, nodal[o.experiment.mesh.tets[o.tets]]) * o.sign

    def residuals(self, e: float, nu: float) -> np.ndarray:
        a, b = self._curve_parts(nu)
        parts = [e * a - b]
        for o in self.fields:
            parts.append(((self.field_displacements(o, e, nu) - o.measured_mm) / o.scale_mm).ravel())
        return np.concatenate(parts)

    def best_modulus(self, nu: float) -> float:
        """E minimising the residuals at this nu: closed form, refined when a field is force-controlled."""
        a, b = self._curve_parts(nu)
        e = float(a @ b / (a @ a))
        if e <= 0:
            raise InputError("the measured forces have the wrong sign for the tests (tension must pull)")
        if self.force_controlled:

            def rss(log_e: float) -> float:
                return float(np.sum(self.residuals(math.exp(log_e), nu) ** 2))

            out = minimize_scalar(
                rss, bounds=(math.log(e) - 0.7, math.log(e) + 0.7), method="bounded", options={"xatol": 1e-7}
            )
            e = math.exp(out.x)
        return e

    def profile(self, nu: float) -> float:
        """Residual sum of squares with E eliminated."""
        self.evaluations += 1
        return float(np.sum(self.residuals(self.best_modulus(nu), nu) ** 2))

    def covariance(self, e: float, nu: float, with_nu: bool) -> np.ndarray:
        r = self.residuals(e, nu)
        h_e = 1e-6 * e
        columns = [(self.residuals(e + h_e, nu) - self.residuals(e - h_e, nu)) / (2 * h_e)]
        if with_nu:
            h = tolerances.POISSON_RATIO_FD_STEP
            columns.append((self.residuals(e, nu + h) - self.residuals(e, nu - h)) / (2 * h))
        jac = np.stack(columns, axis=1)
        dof = max(len(r) - jac.shape[1], 1)
        s2 = float(r @ r) / dof
        return s2 * np.linalg.pinv(jac.T @ jac)

    def curve_residuals(self, e: float, nu: float) -> list[np.ndarray]:
        return [
            (e * o.experiment.sweep(nu).force_per_pa_at(o.strain) - o.force_n) / o.scale_n
            for o in self.curves
        ]


def fit(
    problem: Problem, poisson_ratio: float | None = None, callback: ProgressCallback | None = None
) -> FitResult:
    """Fit E (and nu when given None and the data determine it). See the module docstring."""
    started = time.perf_counter()
    warnings: list[str] = []
    lo, hi = tolerances.POISSON_RATIO_BOUNDS
    identified = False
    nu_se: float | None = None
    if poisson_ratio is not None:
        nu, source = float(poisson_ratio), "given"
        report(callback, "fit-material", message=f"nu fixed at {nu} as given; fitting E")
    else:
        nu = tolerances.DEFAULT_POISSON_RATIO
        report(callback, "fit-material", message=f"screening whether the data determine nu (at nu={nu})")
        screen_se = math.sqrt(max(problem.covariance(problem.best_modulus(nu), nu, with_nu=True)[1, 1], 0.0))
        if screen_se <= tolerances.POISSON_RATIO_IDENTIFIED_STDERR:

            def objective(v: np.ndarray) -> float:
                value = problem.profile(float(v[0]))
                report(
                    callback,
                    "fit-material: global search over nu",
                    iteration=problem.evaluations,
                    total=tolerances.ANNEALING_MAXFUN,
                    objective=value,
                    extra={"poisson_ratio": float(v[0])},
                )
                return value

            best = dual_annealing(
                objective,
                bounds=[(lo, hi)],
                maxfun=tolerances.ANNEALING_MAXFUN,
                seed=tolerances.ANNEALING_SEED,
                no_local_search=True,
            )
            nu0 = float(best.x[0])
            step = 0.01
            local = minimize_scalar(
                problem.profile,
                bounds=(max(lo, nu0 - step), min(hi, nu0 + step)),
                method="bounded",
                options={"xatol": 2e-4},
            )
            nu = float(local.x) if local.fun <= best.fun else nu0
            e = problem.best_modulus(nu)
            nu_se = math.sqrt(max(problem.covariance(e, nu, with_nu=True)[1, 1], 0.0))
            at_bound = min(nu - lo, hi - nu) < 1e-3
            identified = nu_se <= tolerances.POISSON_RATIO_IDENTIFIED_STDERR and not at_bound
            if not identified:
                why = (
                    f"it ended at the search bound {lo}..{hi}"
                    if at_bound
                    else f"its standard error is {nu_se:.3f}"
                )
                warnings.append(
                    f"nu was fitted to {nu:.4f} but {why}; nu fixed to the default "
                    f"{tolerances.DEFAULT_POISSON_RATIO} instead"
                )
        else:
            nu_se = screen_se
            warnings.append(
                f"the data do not determine Poisson's ratio (standard error {screen_se:.3g} at nu="
                f"{tolerances.DEFAULT_POISSON_RATIO}; curves alone barely constrain the bulk modulus): nu "
                f"fixed to the default {tolerances.DEFAULT_POISSON_RATIO}; add a displacement field or pass "
                "--poisson-ratio"
            )
        if identified:
            source = "fitted"
        else:
            nu, source = tolerances.DEFAULT_POISSON_RATIO, "default"
    e = problem.best_modulus(nu)
    cov = problem.covariance(e, nu, with_nu=identified)
    e_se = math.sqrt(max(cov[0, 0], 0.0))
    per_curve_r = problem.curve_residuals(e, nu)
    all_r = np.concatenate(per_curve_r)
    field_err = [
        np.linalg.norm(problem.field_displacements(o, e, nu) - o.measured_mm, axis=1) for o in problem.fields
    ]
    field_all = np.concatenate(field_err) if field_err else np.zeros(0)
    per_curve = [
        {
            "label": o.curve.label,
            "source": recorded_path(o.curve.source),  # the CSV by name: fit.json travels without it
            "test": o.curve.test,
            "specimen": o.experiment.specimen.describe(),
            "points_used": int(len(o.strain)),
            "rms_residual": float(np.sqrt(np.mean(r**2))),
            "max_residual": float(np.max(np.abs(r))),
        }
        for o, r in zip(problem.curves, per_curve_r, strict=True)
    ]
    report(
        callback,
        "fit-material",
        objective=float(all_r @ all_r),
        message="done",
        extra={"youngs_modulus_pa": e, "poisson_ratio": nu},
    )
    return FitResult(
        youngs_modulus_pa=e,
        poisson_ratio=nu,
        poisson_ratio_identified=identified,
        poisson_ratio_source=source,
        youngs_modulus_stderr_pa=e_se,
        poisson_ratio_stderr=nu_se,
        rms_residual=float(np.sqrt(np.mean(all_r**2))),
        max_residual=float(np.max(np.abs(all_r))),
        field_rms_residual_mm=float(np.sqrt(np.mean(field_all**2))) if field_err else None,
        field_max_residual_mm=float(np.max(field_all)) if field_err else None,
        points_used=int(all_r.size),
        field_points_used=int(field_all.size),
        warnings=warnings,
        global_evaluations=problem.evaluations,
        sweeps_run=sum(x.sweeps_run for x in problem.experiments),
        fem_seconds=sum(x.fem_seconds for x in problem.experiments),
        wall_seconds=time.perf_counter() - started,
        per_curve=per_curve,
    )
