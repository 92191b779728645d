"""Neo-Hookean element energy, forces and stiffness against finite differences and invariances."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from worker.engine.fem import ElasticBody, NeoHookean
from worker.engine.fem.structured import box_tet_mesh


@pytest.fixture(scope="module")
def body() -> ElasticBody:
    mesh = box_tet_mesh((3.0, 2.0, 1.5), (2, 2, 1))
    return ElasticBody(mesh, NeoHookean(78_000.0, 0.45), density_kg_m3=1070.0, gravity_m_s2=[0, -9.81, 0])


def _random_state(body: ElasticBody, seed: int, amplitude: float, large: bool = False) -> np.ndarray:
    """Rest + noise; with `large`, first a finite homogeneous stretch/shear (about 40 %)."""
    rng = np.random.default_rng(seed)
    x = body.rest_points_mm
    if large:
        x = x @ (np.diag([1.4, 0.8, 1.1]) + 0.3 * rng.uniform(-1, 1, (3, 3))).T
    x = x + amplitude * rng.standard_normal(x.shape)
    assert body.element_J(x).min() > 0.2  # a non-inverted deformation, as the test requires
    return x


def _relative_error(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.abs(a - b).max() / np.abs(b).max())


@pytest.mark.parametrize(
    "seed, amplitude, large", [(0, 0.0, False), (1, 0.05, False), (2, 0.12, False), (3, 0.05, True)]
)
def test_gradient_and_hessian_match_central_differences(
    body: ElasticBody, seed: int, amplitude: float, large: bool
):
    x = _random_state(body, seed, amplitude, large).ravel()
    energy, gradient, hessian = body.energy_gradient_hessian(x)
    h = 1e-5
    unit = np.eye(x.size)
    fd_gradient = np.array(
        [(body.energy_nmm(x + h * e) - body.energy_nmm(x - h * e)) / (2 * h) for e in unit]
    )
    fd_hessian = np.array([(body.gradient_n(x + h * e) - body.gradient_n(x - h * e)) / (2 * h) for e in unit])
    assert _relative_error(gradient, fd_gradient) <= 1e-6
    assert _relative_error(hessian.toarray(), fd_hessian) <= 1e-6
    assert energy == pytest.approx(body.energy_nmm(x), rel=1e-14)


def test_zero_energy_and_force_at_rest_and_under_rigid_motion():
    mesh = box_tet_mesh((3.0, 2.0, 1.5), (2, 2, 1))
    body = ElasticBody(mesh, NeoHookean(78_000.0, 0.45))
    force_scale = body.material.bulk_modulus_mpa * 1.0  # stress scale × face area (mm²)
    for seed in range(4):
        rotation = Rotation.random(random_state=seed).as_matrix() if seed else np.eye(3)
        x = mesh.points_mm @ rotation.T + np.array([5.0, -3.0, 2.0]) * seed
        assert abs(body.energy_nmm(x)) <= 1e-13 * body.material.bulk_modulus_mpa * body.rest_volumes_mm3.sum()
        assert np.abs(body.gradient_n(x)).max() <= 1e-13 * force_scale
        assert np.allclose(body.element_J(x), 1.0, atol=1e-13)


def test_stiffness_is_symmetric_and_annihilates_rigid_modes_at_rest(body: ElasticBody):
    K = body.hessian(body.rest_points_mm).toarray()
    assert np.abs(K - K.T).max() <= 1e-14 * np.abs(K).max()
    X = body.rest_points_mm
    translations = [np.tile(axis, len(X)) for axis in np.eye(3)]
    rotations = [np.cross(axis, X).ravel() for axis in np.eye(3)]
    for mode in translations + rotations:
        assert np.abs(K @ mode).max() <= 1e-12 * np.abs(K).max() * np.abs(mode).max()


def test_inverted_element_has_infinite_energy(body: ElasticBody):
    x = body.rest_points_mm.copy()
    x[:, 2] *= -1.0  # mirror: every tet inverted
    assert body.energy_nmm(x) == np.inf
    assert np.all(body.element_J(x) < 0)


def test_psd_projection_clamps_only_indefinite_elements():
    mesh = box_tet_mesh((2.0, 2.0, 2.0), (2, 2, 2))
    body = ElasticBody(mesh, NeoHookean(78_000.0, 0.3))
    x = mesh.points_mm * np.array([0.55, 1.0, 1.0])  # strong compression: indefinite tangent
    K = body.hessian(x).toarray()
    assert np.linalg.eigvalsh(K).min() < -1e-6 * np.abs(K).max()
    Kp = body.hessian(x, project_psd=True).toarray()
    assert body.last_projected_elements > 0
    assert np.linalg.eigvalsh(Kp).min() >= -1e-12 * np.abs(Kp).max()
    # at a mild, definite state the projection changes nothing
    y = mesh.points_mm * np.array([1.05, 1.0, 1.0])
    assert np.array_equal(body.hessian(y, project_psd=True).toarray(), body.hessian(y).toarray())
    assert body.last_projected_elements == 0


def test_sparsity_pattern_is_fixed_with_explicit_zeros(body: ElasticBody):
    rest = body.hessian(body.rest_points_mm)
    deformed = body.hessian(_random_state(body, 5, 0.1))
    assert np.array_equal(rest.indices, deformed.indices) and np.array_equal(rest.indptr, deformed.indptr)
    # the pattern is the full node-block graph: 9 entries per pair of nodes sharing a tet
    pairs = {(a, b) for tet in body.mesh.tets for a in tet for b in tet}
    assert rest.nnz == 9 * len(pairs)
    assert np.any(rest.data == 0.0)  # explicit zeros are stored (e.g. Poisson-free couplings at rest)


def test_gravity_load_sums_to_the_weight(body: ElasticBody):
    volume_m3 = 3.0 * 2.0 * 1.5 * 1e-9
    weight_n = 1070.0 * volume_m3 * 9.81
    load = body.gravity_load_n.reshape(-1, 3).sum(axis=0)
    assert load == pytest.approx([0.0, -weight_n, 0.0], abs=1e-15)
    # the gradient at rest is minus the gravity load
    assert np.allclose(body.gradient_n(body.rest_points_mm), -body.gravity_load_n, atol=1e-18)
