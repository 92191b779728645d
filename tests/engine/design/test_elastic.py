"""W(x, X) as the design optimizers see it (the FEM's ElasticBody moved to the rest shape each call
names): gradient, Hessian and the mixed derivative d(dW/dx)/dX against central finite differences
with the rest shape an argument, frame invariance, PSD projection, a rest shape that alternates
between calls, an inverted rest shape, and what a worker process is sent."""

from __future__ import annotations

import pickle

import numpy as np
import pytest

from worker.engine.design import shapes
from worker.engine.design.elastic import ElasticModel
from worker.engine.design.problem import rotation_matrix
from worker.engine.fem import NeoHookean

MATERIAL = NeoHookean(78_000.0, 0.47)


@pytest.fixture(scope="module")
def small():
    body = shapes.block(4.0, 3.0, 2.0, cells=(2, 1, 1))
    return body.points_mm, ElasticModel(body.tets, len(body.points_mm), MATERIAL)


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


def test_the_rest_shape_of_each_call_is_the_one_used(small):
    # The regularizer's reference and the current design alternate between calls on one model.
    rest, model = small
    other = rest * [1.05, 1.0, 0.97]
    x = rest + 0.05 * np.random.default_rng(3).normal(size=rest.shape)
    first = (model.energy_nmm(x, rest), model.gradient_n(x, rest))
    second = (model.energy_nmm(x, other), model.gradient_n(x, other))
    assert first[0] != pytest.approx(second[0])
    again = (model.energy_nmm(x, rest), model.gradient_n(x, rest))
    assert again[0] == first[0] and np.array_equal(again[1], first[1])


def test_an_inverted_rest_shape_has_infinite_energy_and_keeps_the_model_usable(small):
    rest, model = small
    flipped = rest.copy()
    flipped[:, 2] *= -1
    x = rest + 0.02
    before = model.energy_nmm(x, rest)
    assert model.energy_nmm(x, flipped) == np.inf
    assert model.energy_nmm(x, rest) == before


def test_a_worker_is_sent_the_mesh_and_material_not_the_buffers(small):
    rest, model = small
    model.hessian(rest, rest)  # the body and its per-element buffers exist here
    copy = pickle.loads(pickle.dumps(model))
    assert copy._body is None and copy.material == MATERIAL
    x = rest + 0.05
    assert copy.energy_nmm(x, rest) == model.energy_nmm(x, rest)
