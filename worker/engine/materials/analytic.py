"""Closed-form homogeneous uniaxial response of the compressible neo-Hookean model (paper eq. 1).

These are test oracles: the fits themselves always go through the FEM virtual experiments. A bar
stretched between sliding grips, or a cylinder squeezed between frictionless platens, deforms
homogeneously, F = diag(lambda, a, a), so the FEM must reproduce these values to solver accuracy; the
clamped and bonded cases must converge towards something stiffer.

With J = lambda a^2 and I1 = lambda^2 + 2 a^2, Psi = mu/2 (J^(-2/3) I1 - 3) + kappa/2 (J - 1)^2 gives
    P22 = 0  <=>  mu J^(-2/3) (a^2 - lambda^2) / 3 + kappa J (J - 1) = 0          (lateral stretch a)
    P11 = (2 mu / 3) J^(-2/3) (lambda^2 - a^2) / lambda + kappa J (J - 1) / lambda   (nominal stress)
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import brentq

from worker.engine.fem.material import shear_bulk_from_youngs_poisson


def _lateral_stretch(stretch: float, mu: float, kappa: float) -> float:
    def lateral_stress_times_a(a: float) -> float:
        j = stretch * a * a
        return mu * j ** (-2.0 / 3.0) * (a * a - stretch * stretch) / 3.0 + kappa * j * (j - 1.0)

    return float(brentq(lateral_stress_times_a, 1e-4, 1e2, xtol=1e-15, rtol=1e-14, maxiter=200))


def uniaxial_lateral_stretch(
    stretch: np.ndarray, youngs_modulus_pa: float, poisson_ratio: float
) -> np.ndarray:
    """Lateral stretch a(lambda) of a traction-free homogeneous uniaxial state. stretch: (k,) float."""
    mu, kappa = shear_bulk_from_youngs_poisson(youngs_modulus_pa, poisson_ratio)
    return np.array([_lateral_stretch(float(s), mu, kappa) for s in np.atleast_1d(stretch)])


def uniaxial_nominal_stress_pa(
    stretch: np.ndarray, youngs_modulus_pa: float, poisson_ratio: float
) -> np.ndarray:
    """First Piola-Kirchhoff stress P11 (Pa) of homogeneous uniaxial tension/compression at stretch lambda."""
    lam = np.atleast_1d(np.asarray(stretch, dtype=float))
    mu, kappa = shear_bulk_from_youngs_poisson(youngs_modulus_pa, poisson_ratio)
    a = uniaxial_lateral_stretch(lam, youngs_modulus_pa, poisson_ratio)
    j = lam * a * a
    return (2.0 * mu / 3.0) * j ** (-2.0 / 3.0) * (lam**2 - a**2) / lam + kappa * j * (j - 1.0) / lam
