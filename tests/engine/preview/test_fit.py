"""The reduced model's numerics against oracles: exact reproduction of what a map can represent, and
the closed-form leave-one-out errors against refitting without each point."""

from __future__ import annotations

import numpy as np

from worker.engine.preview.fit import (
    fit_polynomial,
    fit_rbf,
    monomial_exponents,
    monomials,
    normalize,
    pca_basis,
)


def test_pca_basis_keeps_the_rank_of_low_rank_displacements():
    rng = np.random.default_rng(0)
    modes = rng.normal(size=(3, 60))
    data = rng.normal(size=(40, 3)) @ modes + 5.0
    mean, basis, kept = pca_basis(data)
    assert basis.shape == (3, 60)
    np.testing.assert_allclose(basis @ basis.T, np.eye(3), atol=1e-10)
    reconstructed = mean + (data - mean) @ basis.T @ basis
    np.testing.assert_allclose(reconstructed, data, atol=1e-9)
    assert kept > 1 - 1e-12


def test_monomial_count_is_the_binomial_coefficient():
    assert len(monomial_exponents(13, 2)) == 105  # C(15, 2)
    assert len(monomial_exponents(13, 3)) == 560  # C(16, 3)
    assert monomial_exponents(2, 2).sum(axis=1).max() == 2


def test_normalize_maps_the_range_to_minus_one_one():
    u = normalize(np.array([[-6.0, 0.0], [12.0, 25.0]]), np.array([-6.0, 0.0]), np.array([12.0, 25.0]))
    np.testing.assert_allclose(u, [[-1, -1], [1, 1]])


def _quadratic(u):
    return np.stack([1 + u[:, 0] - 2 * u[:, 1] ** 2, u[:, 0] * u[:, 2] + 0.5 * u[:, 1]], axis=1)


def test_quadratic_polynomial_reproduces_a_quadratic_with_tiny_leave_one_out_error():
    rng = np.random.default_rng(1)
    u = rng.uniform(-1, 1, size=(40, 3))
    fitted = fit_polynomial(u, _quadratic(u), degree=2)
    test = rng.uniform(-1, 1, size=(10, 3))
    np.testing.assert_allclose(fitted(test), _quadratic(test), atol=1e-6)
    assert fitted.loo_rms < 1e-6


def test_ridge_leave_one_out_matches_refitting_without_each_point():
    rng = np.random.default_rng(2)
    u = rng.uniform(-1, 1, size=(25, 2))
    y = np.sin(3 * u[:, :1]) + u[:, 1:] ** 3
    ridge = np.array([1e-3])
    fitted = fit_polynomial(u, y, degree=2, ridges=ridge)
    errors = []
    for i in range(len(u)):
        keep = np.arange(len(u)) != i
        # the full fit's absolute ridge: relative to the full features' top singular value squared
        x_all = monomials(u, fitted.exponents)
        lam = 1e-3 * np.linalg.svd(x_all, compute_uv=False)[0] ** 2
        x = x_all[keep]
        w = np.linalg.solve(x.T @ x + lam * np.eye(x.shape[1]), x.T @ y[keep])
        errors.append(y[i] - x_all[i] @ w)
    brute = float(np.sqrt(np.mean(np.sum(np.array(errors) ** 2, axis=1))))
    assert abs(fitted.loo_rms - brute) < 1e-9 * max(1.0, brute)


def test_rbf_interpolates_its_centers_and_reproduces_its_tail():
    rng = np.random.default_rng(3)
    u = rng.uniform(-1, 1, size=(30, 3))
    y = np.stack([np.cos(2 * u[:, 0]) * u[:, 1], u[:, 2] ** 2], axis=1)
    fitted = fit_rbf(u, y, tail_degree=1, smoothings=np.array([0.0]))
    np.testing.assert_allclose(fitted(u), y, atol=1e-7)
    linear = u @ np.array([[1.0], [-2.0], [0.5]]) + 3.0
    exact = fit_rbf(u, linear, tail_degree=1, smoothings=np.array([0.0]))
    test = rng.uniform(-1, 1, size=(5, 3))
    np.testing.assert_allclose(exact(test), test @ np.array([[1.0], [-2.0], [0.5]]) + 3.0, atol=1e-7)


def test_rbf_leave_one_out_matches_refitting_without_each_point():
    rng = np.random.default_rng(4)
    u = rng.uniform(-1, 1, size=(20, 2))
    y = np.exp(u[:, :1]) * u[:, 1:]
    fitted = fit_rbf(u, y, tail_degree=1, smoothings=np.array([0.0]))
    errors = []
    for i in range(len(u)):
        keep = np.arange(len(u)) != i
        refit = fit_rbf(u[keep], y[keep], tail_degree=1, smoothings=np.array([0.0]))
        errors.append(y[i] - refit(u[i : i + 1])[0])
    brute = float(np.sqrt(np.mean(np.sum(np.array(errors) ** 2, axis=1))))
    assert abs(fitted.loo_rms - brute) < 1e-6 * max(1.0, brute)
