"""The compressible neo-Hookean material of the paper (Sec. 5.1), as plain documented values.

Ψ(F) = μ/2 (J^(-2/3) tr C − 3) + κ/2 (J − 1)², with J = det F and C = FᵀF. The paper's eq. (1) prints
a minus before κ; that is a typo (the energy would be unbounded below as J → ∞). The moduli relate to
Young's modulus E and Poisson's ratio ν by μ = E / (2(1+ν)) and κ = E / (3(1−2ν)) (paper eq. 2
inverted). Inside the FEM moduli are in MPa (= N/mm²) so that with mm geometry forces come out in N.

This module is the one place that relates E, ν and μ, κ: the material fitting, the analytic oracles,
the design and the bundle's material all convert through it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from worker.engine.errors import InputError

PA_PER_MPA = 1e6


def check_poisson_ratio(poisson_ratio: float) -> float:
    """ν as a float; refuses one outside the open interval (−1, 0.5) (or not a number)."""
    nu = float(poisson_ratio)
    if not math.isfinite(nu) or not -1.0 < nu < 0.5:
        raise InputError(f"Poisson's ratio must lie in (-1, 0.5), got {nu}")
    return nu


def shear_bulk_from_youngs_poisson(youngs_modulus_pa: float, poisson_ratio: float) -> tuple[float, float]:
    """(μ, κ) in Pa from E in Pa and ν: μ = E / (2(1+ν)), κ = E / (3(1−2ν)); refuses E ≤ 0."""
    nu = check_poisson_ratio(poisson_ratio)
    e = float(youngs_modulus_pa)
    if not math.isfinite(e) or e <= 0:
        raise InputError(f"Young's modulus must be a positive number of Pa, got {youngs_modulus_pa}")
    return e / (2.0 * (1.0 + nu)), e / (3.0 * (1.0 - 2.0 * nu))


def shear_bulk_stderr_pa(
    youngs_modulus_pa: float,
    poisson_ratio: float,
    youngs_modulus_stderr_pa: float,
    poisson_ratio_stderr: float = 0.0,
) -> tuple[float, float]:
    """Standard errors of (μ, κ) in Pa from those of E and ν, independent (the delta method on the
    relation above: ∂μ/∂E = 1/(2(1+ν)), ∂μ/∂ν = −μ/(1+ν), ∂κ/∂E = 1/(3(1−2ν)), ∂κ/∂ν = 2κ/(1−2ν))."""
    mu, kappa = shear_bulk_from_youngs_poisson(youngs_modulus_pa, poisson_ratio)
    nu = float(poisson_ratio)
    return (
        math.hypot(youngs_modulus_stderr_pa / (2.0 * (1.0 + nu)), mu / (1.0 + nu) * poisson_ratio_stderr),
        math.hypot(
            youngs_modulus_stderr_pa / (3.0 * (1.0 - 2.0 * nu)),
            2.0 * kappa / (1.0 - 2.0 * nu) * poisson_ratio_stderr,
        ),
    )


def youngs_poisson_from_shear_bulk(shear_modulus_pa: float, bulk_modulus_pa: float) -> tuple[float, float]:
    """(E, ν) from (μ, κ), paper eq. 2: E = 9μκ / (3κ + μ), ν = (3κ − 2μ) / (2(3κ + μ))."""
    mu, kappa = float(shear_modulus_pa), float(bulk_modulus_pa)
    if not (mu > 0 and kappa > 0 and math.isfinite(mu) and math.isfinite(kappa)):
        raise InputError(f"shear and bulk moduli must be positive, got mu={mu} Pa, kappa={kappa} Pa")
    return 9.0 * mu * kappa / (3.0 * kappa + mu), (3.0 * kappa - 2.0 * mu) / (2.0 * (3.0 * kappa + mu))


def bulk_to_shear_ratio(poisson_ratio: float) -> float:
    """κ / μ = 2(1+ν) / (3(1−2ν)).

    Under displacement-controlled loading this ratio alone fixes the equilibrium shape of a neo-Hookean
    body, which is why a virtual experiment is run once per ν and its forces scale with E.
    """
    nu = check_poisson_ratio(poisson_ratio)
    return 2.0 * (1.0 + nu) / (3.0 * (1.0 - 2.0 * nu))


@dataclass(frozen=True)
class NeoHookean:
    """Compressible neo-Hookean solid given by Young's modulus (Pa) and Poisson's ratio."""

    youngs_modulus_pa: float
    poisson_ratio: float

    def __post_init__(self) -> None:
        shear_bulk_from_youngs_poisson(self.youngs_modulus_pa, self.poisson_ratio)  # refuses bad values

    @classmethod
    def from_moduli(cls, shear_modulus_pa: float, bulk_modulus_pa: float) -> NeoHookean:
        """The material with shear modulus μ and bulk modulus κ (paper eq. 2)."""
        youngs, poisson = youngs_poisson_from_shear_bulk(shear_modulus_pa, bulk_modulus_pa)
        return cls(youngs, poisson)

    @property
    def shear_modulus_pa(self) -> float:
        return shear_bulk_from_youngs_poisson(self.youngs_modulus_pa, self.poisson_ratio)[0]

    @property
    def bulk_modulus_pa(self) -> float:
        return shear_bulk_from_youngs_poisson(self.youngs_modulus_pa, self.poisson_ratio)[1]

    @property
    def shear_modulus_mpa(self) -> float:
        return self.shear_modulus_pa / PA_PER_MPA

    @property
    def bulk_modulus_mpa(self) -> float:
        return self.bulk_modulus_pa / PA_PER_MPA
