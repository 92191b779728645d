"""FEM virtual experiments against closed-form neo-Hookean uniaxial states and by refinement."""

import numpy as np
import pytest

from worker.engine.fem import ElasticBody, NeoHookean, TetMesh, solve_static
from worker.engine.materials import VirtualExperiment, parse_specimen
from worker.engine.materials.analytic import uniaxial_lateral_stretch, uniaxial_nominal_stress_pa
from worker.engine.materials.experiments import REFERENCE_MODULUS_PA, refinement_study


@pytest.mark.parametrize(
    "text, limit, nu",
    [
        ("bar:55x5x2:sliding", 0.5, 0.47),
        ("cylinder:50x12:frictionless", -0.2, 0.45),
    ],
)
def test_homogeneous_tests_match_the_closed_form(text, limit, nu):
    spec = parse_specimen(text)
    experiment = VirtualExperiment(spec, limit)
    sweep = experiment.sweep(nu)
    stretch = 1 + sweep.strains[1:]
    expected = uniaxial_nominal_stress_pa(stretch, 1.0, nu) * spec.cross_section_mm2 * 1e-6
    assert sweep.force_per_pa[1:] == pytest.approx(expected, rel=1e-8)
    # lateral surface point: u = (a - 1) * rest coordinate
    a = uniaxial_lateral_stretch(stretch[-1:], 1.0, nu)[0]
    rest = experiment.mesh.points_mm
    lateral = 1 if spec.kind == "bar" else 0
    node = int(np.argmax(rest[:, lateral]))
    assert sweep.displacements_mm[-1][node, lateral] == pytest.approx((a - 1) * rest[node, lateral], rel=1e-7)


def test_force_scales_with_youngs_modulus_at_fixed_poisson_ratio():
    """The premise of fitting E linearly: same shape, force proportional to E, under displacement control."""
    experiment = VirtualExperiment(parse_specimen("bar:55x5x2:clamped"), 0.3, 2.0)
    sweep = experiment.sweep(0.47)
    mesh = TetMesh(experiment.mesh.points_mm, experiment.mesh.tets)
    e = 0.08e6
    body = ElasticBody(mesh, NeoHookean(e, 0.47))
    constraints = experiment.constraints_at(0.3 * 55.0)
    result = solve_static(body, constraints, load_steps=12)
    assert result.converged
    grad = body.gradient_n(result.x_mm.ravel()).reshape(-1, 3)
    force = grad[experiment.mesh.loaded_nodes, 0].sum() * 4
    assert force / e == pytest.approx(sweep.force_per_pa[-1], rel=1e-7)
    assert np.allclose(result.x_mm - mesh.points_mm, sweep.displacements_mm[-1], atol=1e-6)
    assert sweep.force_per_pa[-1] * REFERENCE_MODULUS_PA > 0


def test_spline_between_samples_matches_a_direct_solve():
    spec = parse_specimen("bar:55x5x2:clamped")
    between = 0.3125  # halfway between two 0.025 samples
    plain = VirtualExperiment(spec, 0.5, 2.0).sweep(0.47)
    exact = VirtualExperiment(spec, 0.5, 2.0, extra_strains=(between,)).sweep(0.47)
    direct = exact.force_per_pa[np.argmin(np.abs(exact.strains - between))]
    assert plain.force_per_pa_at(np.array([between]))[0] == pytest.approx(direct, rel=1e-4)


def test_clamped_grips_stiffen_and_converge_under_refinement():
    spec = parse_specimen("bar:55x5x2:clamped")
    study = refinement_study(spec, 0.47, [2.0, 1.0, 0.5])
    homogeneous = uniaxial_nominal_stress_pa(np.array([1.5]), 1.0, 0.47)[0] * 10e-6
    forces = np.array(study["force_per_pa"])
    assert np.all(forces > homogeneous)  # the grips stop the ends from contracting
    assert np.all(np.diff(forces) < 0)  # monotone from above
    errors = study["relative_error"]
    assert errors[0] > errors[1] > errors[2]
    assert study["observed_order"] > 0.5


def test_bonded_platens_are_stiffer_than_frictionless():
    frictionless = VirtualExperiment(parse_specimen("cylinder:50x12"), -0.1).sweep(0.47)
    bonded = VirtualExperiment(parse_specimen("cylinder:50x12:bonded"), -0.1, 4.0).sweep(0.47)
    assert bonded.force_per_pa[-1] < 1.3 * frictionless.force_per_pa[-1] < 0
