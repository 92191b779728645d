"""The mixed derivative ∂f/∂X (how the nodal forces change when the rest shape moves) against central
differences of the forces over the rest positions, at rest, at small and at large random states."""

from __future__ import annotations

import numpy as np
import pytest

from worker.engine.fem import ElasticBody, NeoHookean
from worker.engine.fem.structured import box_tet_mesh

MATERIAL = NeoHookean(78_000.0, 0.47)


def _body() -> ElasticBody:
    return ElasticBody(box_tet_mesh((3.0, 2.0, 1.5), (2, 1, 1)), MATERIAL)


def _forces_at_rest(body: ElasticBody, x: np.ndarray, rest: np.ndarray) -> np.ndarray:
    body.set_rest_points(rest.reshape(-1, 3))
    return body.gradient_n(x)


@pytest.mark.parametrize("seed, amplitude, large", [(0, 0.0, False), (1, 0.05, False), (2, 0.2, True)])
def test_rest_derivative_matches_central_differences(seed: int, amplitude: float, large: bool):
    body = _body()
    rng = np.random.default_rng(seed)
    rest = body.rest_points_mm + 0.5 * amplitude * rng.standard_normal(body.rest_points_mm.shape)
    x = rest @ (np.diag([1.3, 0.85, 1.1]) + 0.2 * rng.uniform(-1, 1, (3, 3))).T if large else rest.copy()
    x = x + amplitude * rng.standard_normal(x.shape)
    body.set_rest_points(rest)
    assert body.element_J(x).min() > 0.2  # not inverted
    analytic = body.rest_derivative(x).toarray()
    h = 1e-6
    numeric = np.empty_like(analytic)
    for j in range(rest.size):
        step = np.zeros(rest.size)
        step[j] = h
        plus = _forces_at_rest(body, x, rest.ravel() + step)
        minus = _forces_at_rest(body, x, rest.ravel() - step)
        numeric[:, j] = (plus - minus) / (2 * h)
    scale = np.abs(numeric).max()
    assert scale > 1e-3  # the comparison compares something
    assert np.abs(analytic - numeric).max() < 1e-6 * scale


def test_at_rest_it_is_minus_the_stiffness():
    # Undeformed, moving a rest node is moving the body the other way: ∂f/∂X = −K.
    body = _body()
    x = body.rest_points_mm
    assert np.allclose(body.rest_derivative(x).toarray(), -body.hessian(x).toarray(), atol=1e-12)


def test_an_inverted_element_contributes_nothing():
    body = _body()
    x = body.rest_points_mm.copy()
    x[:, 2] *= -1  # every element inverted
    assert body.energy_nmm(x) == np.inf
    assert np.abs(body.rest_derivative(x).toarray()).max() == 0.0


def test_a_body_with_gravity_refuses():
    body = ElasticBody(box_tet_mesh((3.0, 2.0, 1.5), (1, 1, 1)), MATERIAL, 1070.0, [0.0, -9.81, 0.0])
    with pytest.raises(ValueError, match="gravity"):
        body.rest_derivative(body.rest_points_mm)
