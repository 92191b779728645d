"""The design package's element kernels: gradient, Hessian and the mixed derivative d(dW/dx)/dX against
central finite differences at rest and at small random states, frame invariance, PSD projection, and
agreement with the FEM package's ElasticBody (the same energy, written independently)."""

from __future__ import annotations

import numpy as np
import pytest

from worker.engine.design import shapes
from worker.engine.design.elastic import ElasticModel
from worker.engine.design.problem import rotation_matrix

MU, KAPPA = 0.0265, 0.433  # MPa: E = 78 kPa, nu = 0.47


@pytest.fixture(scope="module")
def small():
    body = shapes.block(4.0, 3.0, 2.0, cells=(2, 1, 1))
    return body.points_mm, ElasticModel(body.tets, len(body.points_mm), MU, KAPPA)


def _central(fun, x, h=1e-6):
    x = x.ravel()
    cols = []
    for i in range(x.size):
        e = np.zeros_like(x)
        e[i] = h
        cols.append((fun(x + e) - fun(x - e)) / (2 * h))
    return np.array(cols).T


@pytest.mark.parametrize("scale", [0.0, 0.05, 0.2])
def test_derivatives_match_finite_differences(small, scale):
    rest, model = small
    rng = np.random.default_rng(1)
    x = rest + scale * rng.normal(size=rest.shape)
    rest2 = rest + 0.5 * scale * rng.normal(size=rest.shape)
    g = model.gradient_n(x, rest2)
    fd_g = _central(lambda v: np.array(model.energy_nmm(v, rest2)), x).ravel()
    assert np.allclose(g, fd_g, atol=1e-7 * max(1, np.abs(g).max()))
    h = model.hessian(x, rest2).toarray()
    fd_h = _central(lambda v: model.gradient_n(v, rest2), x)
    assert np.allclose(h, fd_h, atol=1e-6 * np.abs(h).max())
    mixed = model.mixed(x, rest2).toarray()
    fd_m = _central(lambda v: model.gradient_n(x, v), rest2)
    assert np.allclose(mixed, fd_m, atol=1e-6 * np.abs(mixed).max())
    assert np.abs(mixed).max() > 1e-3  # the check compared something


def test_rest_state_is_stress_free_and_frame_invariant(small):
    rest, model = small
    assert model.energy_nmm(rest, rest) == pytest.approx(0.0, abs=1e-14)
    assert np.abs(model.gradient_n(rest, rest)).max() < 1e-14
    r = rotation_matrix(np.array([0.3, -0.7, 1.1]))
    moved = rest @ r.T + [1.0, 2.0, 3.0]
    assert model.energy_nmm(moved, rest) == pytest.approx(0.0, abs=1e-12)
    x = rest * [1.1, 0.95, 1.0]
    assert model.energy_nmm(x @ r.T, rest) == pytest.approx(model.energy_nmm(x, rest), rel=1e-12)
    # Rigid motion of both configurations together changes nothing either.
    assert model.energy_nmm(x @ r.T, rest @ r.T) == pytest.approx(model.energy_nmm(x, rest), rel=1e-12)


def test_inverted_element_has_infinite_energy(small):
    rest, model = small
    x = rest.copy()
    x[:, 2] *= -1
    assert model.energy_nmm(x, rest) == np.inf


def test_psd_projection(small):
    rest, model = small
    x = rest.copy()
    x[:, 0] *= 0.5  # strong compression makes the true stiffness indefinite
    h = model.hessian(x, rest).toarray()
    hp = model.hessian(x, rest, project_psd=True).toarray()
    assert np.linalg.eigvalsh(h).min() < -1e-6
    assert np.allclose(hp, hp.T)
    assert np.linalg.eigvalsh(hp).min() > -1e-10 * np.abs(hp).max()


def test_agrees_with_fem_package(small):
    from worker.engine.fem import ElasticBody, NeoHookean, TetMesh

    rest, model = small
    material = NeoHookean.from_moduli(MU * 1e6, KAPPA * 1e6)
    body = ElasticBody(TetMesh(rest, model.tets), material)
    x = rest + 0.05 * np.random.default_rng(3).normal(size=rest.shape)
    assert body.energy_nmm(x) == pytest.approx(model.energy_nmm(x, rest), rel=1e-10)
    assert np.allclose(body.gradient_n(x), model.gradient_n(x, rest), atol=1e-12)
    assert np.allclose(body.hessian(x).toarray(), model.hessian(x, rest).toarray(), atol=1e-10)
