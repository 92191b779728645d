"""The compressible neo-Hookean material of the paper (Sec. 5.1), as plain documented values.

Ψ(F) = μ/2 (J^(-2/3) tr C − 3) + κ/2 (J − 1)², with J = det F and C = FᵀF. The paper's eq. (1) prints
a minus before κ; that is a typo (the energy would be unbounded below as J → ∞). The moduli relate to
Young's modulus E and Poisson's ratio ν by μ = E / (2(1+ν)) and κ = E / (3(1−2ν)) (paper eq. 2
inverted). Inside the FEM moduli are in MPa (= N/mm²) so that with mm geometry forces come out in N.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from worker.engine.errors import InputError

PA_PER_MPA = 1e6


def lame_from_youngs(youngs_modulus_pa: float, poisson_ratio: float) -> tuple[float, float]:
    """(shear_modulus_pa, bulk_modulus_pa) from E and ν; refuses E ≤ 0 and ν outside (−1, 0.5)."""
    if not math.isfinite(youngs_modulus_pa) or youngs_modulus_pa <= 0:
        raise InputError(f"youngs_modulus_pa must be a positive number, got {youngs_modulus_pa}")
    if not math.isfinite(poisson_ratio) or not -1.0 < poisson_ratio < 0.5:
        raise InputError(f"poisson_ratio must lie in (-1, 0.5), got {poisson_ratio}")
    shear = youngs_modulus_pa / (2.0 * (1.0 + poisson_ratio))
    bulk = youngs_modulus_pa / (3.0 * (1.0 - 2.0 * poisson_ratio))
    return shear, bulk


@dataclass(frozen=True)
class NeoHookean:
    """Compressible neo-Hookean solid given by Young's modulus (Pa) and Poisson's ratio."""

    youngs_modulus_pa: float
    poisson_ratio: float

    def __post_init__(self) -> None:
        lame_from_youngs(float(self.youngs_modulus_pa), float(self.poisson_ratio))

    @classmethod
    def from_moduli(cls, shear_modulus_pa: float, bulk_modulus_pa: float) -> NeoHookean:
        """The material with shear modulus μ and bulk modulus κ (paper eq. 2)."""
        mu, kappa = float(shear_modulus_pa), float(bulk_modulus_pa)
        if not (mu > 0 and kappa > 0 and math.isfinite(mu) and math.isfinite(kappa)):
            raise InputError(f"shear and bulk moduli must be positive, got {mu}, {kappa}")
        youngs = 9.0 * mu * kappa / (3.0 * kappa + mu)
        poisson = (3.0 * kappa - 2.0 * mu) / (2.0 * (3.0 * kappa + mu))
        return cls(youngs, poisson)

    @property
    def shear_modulus_pa(self) -> float:
        return lame_from_youngs(self.youngs_modulus_pa, self.poisson_ratio)[0]

    @property
    def bulk_modulus_pa(self) -> float:
        return lame_from_youngs(self.youngs_modulus_pa, self.poisson_ratio)[1]

    @property
    def shear_modulus_mpa(self) -> float:
        return self.shear_modulus_pa / PA_PER_MPA

    @property
    def bulk_modulus_mpa(self) -> float:
        return self.bulk_modulus_pa / PA_PER_MPA
