"""Elastic-constant conversions (paper eq. 2) and the closed-form uniaxial oracle used by the FEM tests."""

import numpy as np
import pytest

from worker.engine.errors import InputError
from worker.engine.fem.material import (
    bulk_to_shear_ratio,
    shear_bulk_from_youngs_poisson,
    shear_bulk_stderr_pa,
    youngs_poisson_from_shear_bulk,
)
from worker.engine.materials.analytic import uniaxial_lateral_stretch, uniaxial_nominal_stress_pa


@pytest.mark.parametrize("e, nu", [(78e3, 0.47), (1.2e6, 0.3), (5e4, 0.0), (2e5, 0.499)])
def test_conversions_round_trip_and_match_paper_eq2(e, nu):
    mu, kappa = shear_bulk_from_youngs_poisson(e, nu)
    # eq. 2 written out independently
    assert 9 * mu * kappa / (3 * kappa + mu) == pytest.approx(e, rel=1e-12)
    assert (3 * kappa - 2 * mu) / (2 * (3 * kappa + mu)) == pytest.approx(nu, abs=1e-12)
    assert youngs_poisson_from_shear_bulk(mu, kappa) == pytest.approx((e, nu), rel=1e-12, abs=1e-12)
    assert bulk_to_shear_ratio(nu) == pytest.approx(kappa / mu, rel=1e-12)


def test_moduli_standard_errors_follow_the_relations_derivatives():
    # The delta method against central differences of the relation itself.
    e, nu, s_e, s_nu, h = 2e5, 0.45, 3e3, 0.01, 1e-6
    d_de = np.subtract(
        shear_bulk_from_youngs_poisson(e * (1 + h), nu), shear_bulk_from_youngs_poisson(e * (1 - h), nu)
    ) / (2 * e * h)
    d_dnu = np.subtract(
        shear_bulk_from_youngs_poisson(e, nu + h), shear_bulk_from_youngs_poisson(e, nu - h)
    ) / (2 * h)
    expected = np.hypot(d_de * s_e, d_dnu * s_nu)
    assert shear_bulk_stderr_pa(e, nu, s_e, s_nu) == pytest.approx(expected, rel=1e-6)
    assert shear_bulk_stderr_pa(e, nu, s_e) == pytest.approx(d_de * s_e, rel=1e-6)


@pytest.mark.parametrize("nu", [0.5, 0.7, -1.0])
def test_poisson_ratio_outside_range_is_refused(nu):
    with pytest.raises(InputError, match="Poisson"):
        shear_bulk_from_youngs_poisson(1e5, nu)


def test_oracle_small_strain_limit_is_linear_elasticity():
    e, nu, eps = 1e5, 0.47, 1e-6
    stress = uniaxial_nominal_stress_pa(np.array([1 + eps, 1 - eps]), e, nu)
    assert stress == pytest.approx([e * eps, -e * eps], rel=1e-4)
    assert uniaxial_lateral_stretch(np.array([1 + eps]), e, nu)[0] == pytest.approx(1 - nu * eps, rel=1e-10)


def test_oracle_approaches_incompressible_neo_hookean():
    # incompressible neo-Hookean: P = mu (lambda - lambda^-2), an independent textbook formula
    stretch = np.array([0.8, 1.2, 1.5])
    e, nu = 1e5, 0.49999
    mu = e / (2 * (1 + nu))
    assert uniaxial_nominal_stress_pa(stretch, e, nu) == pytest.approx(mu * (stretch - stretch**-2), rel=2e-4)
    assert uniaxial_lateral_stretch(stretch, e, nu) == pytest.approx(stretch**-0.5, rel=1e-4)
