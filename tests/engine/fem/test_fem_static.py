"""solve_static against analytic solutions: uniaxial stretch, rigid motions, balance of forces,
quadratic Newton convergence, constraint kinds and the failure paths."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import brentq
from scipy.spatial.transform import Rotation

from worker.engine.errors import Cancelled, InputError
from worker.engine.fem import Dirichlet, ElasticBody, NeoHookean, solve_static
from worker.engine.fem.structured import box_tet_mesh
from worker.engine.fem.tolerances import NewtonTolerances

LENGTH, WIDTH, HEIGHT = 6.0, 5.0, 4.0  # stubby: a slender bar buckles under 20 % compression


def _uniaxial_reference(stretch: float, material: NeoHookean) -> tuple[float, float]:
    """(axial first Piola stress in MPa, lateral stretch) of homogeneous uniaxial stress: F =
    diag(λ, λ_l, λ_l) with P_22 = 0 solved numerically; P = μJ^(-2/3)(F − I1/3 F^-T) + κ(J−1)J F^-T."""
    mu, kappa = material.shear_modulus_mpa, material.bulk_modulus_mpa

    def piola(axial: float, lateral: float, component: int) -> float:
        J, I1 = axial * lateral**2, axial**2 + 2 * lateral**2
        s = axial if component == 0 else lateral
        return mu * J ** (-2 / 3) * (s - I1 / (3 * s)) + kappa * (J - 1) * J / s

    lateral = brentq(lambda l: piola(stretch, l, 1), 0.2, 3.0, xtol=1e-16, rtol=1e-15)
    return piola(stretch, lateral, 0), lateral


def _uniaxial_constraints(X: np.ndarray, stretch: float) -> list[Dirichlet]:
    """x=0 face slides in its plane (one corner pinned, one more node kept from spinning about x),
    x=L face displaced axially and free laterally; lateral faces free."""
    left = np.isclose(X[:, 0], 0.0)
    origin = np.flatnonzero(left & np.isclose(X[:, 1], 0.0) & np.isclose(X[:, 2], 0.0))
    spin_stop = np.flatnonzero(left & np.isclose(X[:, 1], WIDTH) & np.isclose(X[:, 2], 0.0))
    sliding = np.setdiff1d(np.flatnonzero(left), np.concatenate([origin, spin_stop]))
    return [
        Dirichlet.displacement(sliding, [0.0, None, None]),
        Dirichlet.displacement(origin, [0.0, 0.0, 0.0]),
        Dirichlet.displacement(spin_stop, [0.0, None, 0.0]),
        Dirichlet.displacement(
            np.flatnonzero(np.isclose(X[:, 0], LENGTH)), [(stretch - 1) * LENGTH, None, None]
        ),
    ]


@pytest.fixture(scope="module")
def bar_mesh():
    return box_tet_mesh((LENGTH, WIDTH, HEIGHT), (3, 2, 2))


@pytest.mark.parametrize("stretch", [0.8, 1.2, 1.5])
@pytest.mark.parametrize("poisson", [0.3, 0.4, 0.49])
def test_uniaxial_stretch_matches_analytic_neo_hookean(bar_mesh, stretch, poisson):
    material = NeoHookean(78_000.0, poisson)
    body = ElasticBody(bar_mesh, material)
    result = solve_static(body, _uniaxial_constraints(bar_mesh.points_mm, stretch), load_steps=4)
    assert result.converged
    stress, lateral = _uniaxial_reference(stretch, material)
    axial_reaction = result.reaction_forces_n[3, 0]
    assert axial_reaction == pytest.approx(stress * WIDTH * HEIGHT, rel=1e-6)
    # the deformation is homogeneous: every node at diag(λ, λ_l, λ_l) X
    expected = bar_mesh.points_mm * np.array([stretch, lateral, lateral])
    # (ν → 0.5 makes the system stiff: a 1e-8 relative residual leaves ~1e-7 relative error)
    assert np.abs(result.x_mm - expected).max() <= 1e-6 * LENGTH
    # the sliding face carries the opposite force; the lateral reactions vanish
    assert result.reaction_forces_n[:3, 0].sum() == pytest.approx(-axial_reaction, rel=1e-7)
    assert np.abs(result.reaction_forces_n[:, 1:]).max() <= 1e-6 * abs(axial_reaction)


def test_newton_converges_quadratically(bar_mesh):
    X = bar_mesh.points_mm
    body = ElasticBody(bar_mesh, NeoHookean(78_000.0, 0.45))
    end = np.flatnonzero(np.isclose(X[:, 0], LENGTH))
    rotation = Rotation.from_euler("y", 35, degrees=True).as_matrix()
    transform = np.eye(4)
    transform[:3, :3] = rotation
    transform[:3, 3] = X[end].mean(axis=0) - rotation @ X[end].mean(axis=0)
    constraints = [
        Dirichlet.displacement(np.flatnonzero(X[:, 0] == 0), [0, 0, 0]),
        Dirichlet.transform(end, transform),
    ]
    tight = NewtonTolerances(relative_residual=1e-13, chord_below=0.0)  # pure Newton steps
    result = solve_static(body, constraints, load_steps=1, tolerances=tight)
    assert result.converged
    residuals = np.array([h["residual_norm_n"] for h in result.history])
    # convergence order p = log(r_k+1 / r_k) / log(r_k / r_k-1) over the iterates above round-off
    usable = residuals[residuals > 1e-13 * residuals[0]]
    assert len(usable) >= 4
    orders = np.log(usable[2:] / usable[1:-1]) / np.log(usable[1:-1] / usable[:-2])
    assert orders[-1] >= 1.8, (residuals, orders)
    # and r_k+1 / r_k² stays bounded over the last iterates (quadratic, not merely superlinear)
    ratios = usable[1:] / usable[:-1] ** 2
    assert ratios[-1] <= 2.0 * ratios[-2], (residuals, ratios)


def test_rigid_positions_give_a_rigid_stress_free_solution(bar_mesh):
    X = bar_mesh.points_mm
    body = ElasticBody(bar_mesh, NeoHookean(78_000.0, 0.45))
    rotation = Rotation.from_rotvec([0.3, -1.2, 0.8]).as_matrix()
    moved = X @ rotation.T + np.array([10.0, -4.0, 7.0])
    ends = [np.flatnonzero(np.isclose(X[:, 0], 0.0)), np.flatnonzero(np.isclose(X[:, 0], LENGTH))]
    constraints = [Dirichlet.positions(nodes, moved[nodes]) for nodes in ends]
    # solved far below the default 1e-8 relative residual, so that the rigid solution itself, not
    # the stopping rule, is what the 1e-9 mm check measures
    tight = NewtonTolerances(relative_residual=1e-12)
    result = solve_static(body, constraints, load_steps=3, tolerances=tight)
    assert result.converged
    assert np.abs(result.x_mm - moved).max() <= 1e-9
    assert abs(result.energy_j) <= 1e-15 and np.abs(result.reaction_forces_n).max() <= 1e-10


def test_transform_ramp_is_rigid_at_every_load_fraction(bar_mesh):
    X = bar_mesh.points_mm
    nodes = np.arange(0, len(X), 3)
    matrix = np.eye(4)
    matrix[:3, :3] = Rotation.from_rotvec([0.0, 0.0, 2.5]).as_matrix()
    matrix[:3, 3] = [1.0, 2.0, 3.0]
    constraint = Dirichlet.transform(nodes, matrix)
    rest_distances = np.linalg.norm(X[nodes][:, None] - X[nodes][None], axis=-1)
    for t in (0.0, 0.3, 0.7, 1.0):
        targets = constraint.targets_at(t, X)
        assert np.allclose(
            np.linalg.norm(targets[:, None] - targets[None], axis=-1), rest_distances, atol=1e-12
        )
    assert np.allclose(constraint.targets_at(1.0, X), X[nodes] @ matrix[:3, :3].T + matrix[:3, 3], atol=1e-12)
    assert np.allclose(constraint.targets_at(0.0, X), X[nodes])


def test_reactions_balance_gravity():
    mesh = box_tet_mesh((20.0, 4.0, 4.0), (10, 2, 2))
    X = mesh.points_mm
    body = ElasticBody(mesh, NeoHookean(78_000.0, 0.47), density_kg_m3=1070.0, gravity_m_s2=[0, -9.81, 0])
    constraints = [Dirichlet.displacement(np.flatnonzero(X[:, 0] == 0), [0, 0, 0])]
    result = solve_static(body, constraints, load_steps=2)
    weight = 1070.0 * 20 * 4 * 4 * 1e-9 * 9.81
    assert result.converged
    assert result.reaction_forces_n[0] == pytest.approx([0.0, weight, 0.0], abs=1e-9 * weight)
    assert result.x_mm[:, 1].min() < X[:, 1].min() - 0.5  # it sags (tip under gravity)
    assert body.element_J(result.x_mm).min() > 0


def test_projection_and_identity_shift_reach_the_same_equilibrium(bar_mesh):
    # nearly incompressible and stretched 50 % in two load steps: some Newton tangents are
    # indefinite here (with four steps the second-order predictor keeps every tangent definite)
    body = ElasticBody(bar_mesh, NeoHookean(78_000.0, 0.49))
    constraints = _uniaxial_constraints(bar_mesh.points_mm, 1.5)
    results = {
        fix: solve_static(body, constraints, load_steps=2, definiteness_fix=fix)
        for fix in ("project", "shift")
    }
    assert all(r.converged for r in results.values())
    assert all(r.definiteness_fixes > 0 for r in results.values())  # the fix was exercised
    assert np.abs(results["project"].x_mm - results["shift"].x_mm).max() <= 1e-6 * LENGTH


def test_bad_constraints_are_input_errors(bar_mesh):
    body = ElasticBody(bar_mesh, NeoHookean(78_000.0, 0.45))
    with pytest.raises(InputError, match="node 3 is in constraint 0 and constraint 1"):
        solve_static(
            body, [Dirichlet.displacement([1, 3], [0, 0, 0]), Dirichlet.displacement([3], [1, None, 0])]
        )
    with pytest.raises(InputError, match="names node 999"):
        solve_static(body, [Dirichlet.displacement([999], [0, 0, 0])])
    with pytest.raises(InputError, match="rigid"):
        Dirichlet.transform([0], np.diag([2.0, 1.0, 1.0, 1.0]))
    with pytest.raises(InputError, match="NaN"):
        Dirichlet.positions([0], [[np.nan, 0.0, 0.0]])
    with pytest.raises(InputError, match="no component"):
        Dirichlet.displacement([0], [None, None, None])
    with pytest.raises(InputError, match="load_steps"):
        solve_static(body, [Dirichlet.displacement([0], [0, 0, 0])], load_steps=0)


def _pushed_through(bar_mesh):
    """The bar with its far face pushed through the clamped one: impossible without inversion."""
    X = bar_mesh.points_mm
    body = ElasticBody(bar_mesh, NeoHookean(78_000.0, 0.45))
    left, right = np.flatnonzero(np.isclose(X[:, 0], 0.0)), np.flatnonzero(np.isclose(X[:, 0], LENGTH))
    return body, [
        Dirichlet.displacement(left, [0, 0, 0]),
        Dirichlet.displacement(right, [-1.5 * LENGTH, 0, 0]),
    ]


def test_a_problem_that_would_invert_elements_fails_without_inverting(bar_mesh):
    body, constraints = _pushed_through(bar_mesh)
    result = solve_static(body, constraints, load_steps=1, tolerances=NewtonTolerances(max_step_cuts=3))
    assert not result.converged and result.step_cuts == 3 and "failed" in result.message
    assert body.element_J(result.x_mm).min() > 0


def test_iteration_limit_reports_non_convergence(bar_mesh):
    body = ElasticBody(bar_mesh, NeoHookean(78_000.0, 0.45))
    constraints = _uniaxial_constraints(bar_mesh.points_mm, 1.5)
    strict = NewtonTolerances(max_iterations_per_step=1, max_step_cuts=0)
    result = solve_static(body, constraints, load_steps=1, tolerances=strict)
    assert not result.converged and result.newton_iterations == 1


def test_increments_below_the_floor_end_the_solve_not_crash_it(bar_mesh):
    """With cuts to spare, a load path that cannot be followed past some t (the far face pushed through
    the clamped one) is halved down to MIN_LOAD_INCREMENT and the solve ends, not converged, with its
    reason. Without the floor the halving goes on through every cut allowed (here all 200; on the test
    head's links it went on until the increment rounded to zero, a ZeroDivisionError in the predictor)."""
    from worker.engine.fem import static

    body, constraints = _pushed_through(bar_mesh)
    result = solve_static(body, constraints, load_steps=1, tolerances=NewtonTolerances(max_step_cuts=200))
    assert not result.converged and "failed after" in result.message
    # ~30 halvings reach 1e-9, far fewer than the 200 allowed: the floor stopped it
    assert 20 <= result.step_cuts <= -np.log2(static.MIN_LOAD_INCREMENT) + 2


def test_callback_can_cancel(bar_mesh):
    body = ElasticBody(bar_mesh, NeoHookean(78_000.0, 0.45))
    seen = []
    with pytest.raises(Cancelled):
        solve_static(
            body, _uniaxial_constraints(bar_mesh.points_mm, 1.2), callback=lambda p: seen.append(p) or True
        )
    assert seen and seen[0].stage == "simulate"


def test_predictor_and_chord_steps_reach_the_pure_newton_equilibrium_with_fewer_factorizations():
    mesh = box_tet_mesh((24.0, 4.0, 4.0), (12, 2, 2))
    X = mesh.points_mm
    body = ElasticBody(mesh, NeoHookean(78_000.0, 0.47), density_kg_m3=1070.0, gravity_m_s2=[0, -9.81, 0])
    end = np.flatnonzero(np.isclose(X[:, 0], 24.0))
    transform = np.eye(4)
    transform[:3, :3] = Rotation.from_euler("z", 30, degrees=True).as_matrix()
    transform[:3, 3] = X[end].mean(axis=0) - transform[:3, :3] @ X[end].mean(axis=0)
    constraints = [
        Dirichlet.displacement(np.flatnonzero(X[:, 0] == 0), [0, 0, 0]),
        Dirichlet.transform(end, transform),
    ]
    fast = solve_static(body, constraints, load_steps=5)
    pure = solve_static(body, constraints, load_steps=5, tolerances=NewtonTolerances(chord_below=0.0))
    assert fast.converged and pure.converged
    assert np.abs(fast.x_mm - pure.x_mm).max() <= 1e-7
    assert fast.factorizations < pure.factorizations
    # from the second step on, one factorization per step suffices
    assert fast.factorizations <= 1 + 3 + (5 - 1)


def test_an_element_crushed_by_its_constraints_fails_cleanly():
    # Tet (0, 1, 2, 3) has every node prescribed and node 3 is driven through the face (0, 1, 2):
    # no free node can relieve it, so no equilibrium exists past the point where it inverts. The
    # halved load steps close in on that point; the solve must end as not converged, with a reason.
    from worker.engine.fem import TetMesh

    points = np.array([[0.0, 0, 0], [10, 0, 0], [0, 10, 0], [0, 0, 10], [5, 5, 12]])
    body = ElasticBody(TetMesh(points, np.array([[0, 1, 2, 3], [1, 2, 3, 4]])), NeoHookean(78_000.0, 0.45))
    pushed = points[:4].copy()
    pushed[3, 2] = -10.0
    result = solve_static(body, [Dirichlet.positions([0, 1, 2, 3], pushed)], load_steps=4)
    assert not result.converged
    assert "failed" in result.message


@pytest.mark.parametrize("amplitude_mm", [1e-1, 1e-2, 1e-3])
def test_a_faint_motion_converges_in_a_few_newton_steps_at_a_tight_tolerance(amplitude_mm):
    # Under a small motion the total energy is tiny, but its rounding is set by its O(μ V) terms: the
    # line search once took that rounding for a rise in energy, refused the exact Newton step and
    # halved it (0.1 mm here: 174 iterations where 4 reach the equilibrium).
    mesh = box_tet_mesh((60.0, 20.0, 10.0), (12, 4, 2))
    body = ElasticBody(mesh, NeoHookean(78_000.0, 0.47))
    x = mesh.points_mm
    left, right = np.flatnonzero(x[:, 0] < 1e-9), np.flatnonzero(x[:, 0] > 60.0 - 1e-9)
    target = x[right] + [0.0, amplitude_mm, 0.3 * amplitude_mm]
    result = solve_static(
        body,
        [Dirichlet.positions(np.r_[left, right], np.r_[x[left], target])],
        load_steps=4,
        tolerances=NewtonTolerances(relative_residual=1e-11, max_iterations_per_step=60),
    )
    assert result.converged
    assert result.newton_iterations <= 8
