"""Conversions between the elastic constants of the compressible neo-Hookean skin model.

The paper (Sec. 5.1, eq. 2) parameterises the material by the shear modulus mu and bulk modulus kappa;
measurements and the fabricated skin are described by Young's modulus E and Poisson's ratio nu. These
are the plain, documented functions every other module uses, so the relation lives in one place
(scikit-fem's `lame_parameters` habit). All moduli in Pa.
"""

from __future__ import annotations

from worker.engine.errors import InputError


def check_poisson_ratio(poisson_ratio: float) -> float:
    """Return nu as a float, or raise `InputError` when it is not in the open interval (-1, 0.5)."""
    nu = float(poisson_ratio)
    if not -1.0 < nu < 0.5:
        raise InputError(f"Poisson's ratio must lie in (-1, 0.5), got {nu}")
    return nu


def shear_bulk_from_youngs_poisson(youngs_modulus_pa: float, poisson_ratio: float) -> tuple[float, float]:
    """(mu, kappa) in Pa from E in Pa and nu: mu = E / (2 (1 + nu)), kappa = E / (3 (1 - 2 nu))."""
    nu = check_poisson_ratio(poisson_ratio)
    e = float(youngs_modulus_pa)
    return e / (2.0 * (1.0 + nu)), e / (3.0 * (1.0 - 2.0 * nu))


def youngs_poisson_from_shear_bulk(shear_modulus_pa: float, bulk_modulus_pa: float) -> tuple[float, float]:
    """(E, nu) from (mu, kappa), paper eq. 2: E = 9 mu k / (3 k + mu), nu = (3 k - 2 mu) / (2 (3 k + mu))."""
    mu, kappa = float(shear_modulus_pa), float(bulk_modulus_pa)
    if mu <= 0.0 or kappa <= 0.0:
        raise InputError(f"shear and bulk moduli must be positive, got mu={mu} Pa, kappa={kappa} Pa")
    return 9.0 * mu * kappa / (3.0 * kappa + mu), (3.0 * kappa - 2.0 * mu) / (2.0 * (3.0 * kappa + mu))


def bulk_to_shear_ratio(poisson_ratio: float) -> float:
    """kappa / mu = 2 (1 + nu) / (3 (1 - 2 nu)).

    Under displacement-controlled loading this ratio alone fixes the equilibrium shape of a neo-Hookean
    body, which is why a virtual experiment is run once per nu and its forces scale with E.
    """
    nu = check_poisson_ratio(poisson_ratio)
    return 2.0 * (1.0 + nu) / (3.0 * (1.0 - 2.0 * nu))
