"""The reduced model's numerics: a PCA basis of surface displacements and the maps from normalized
actuations to the basis coefficients, with their leave-one-out errors.

Every map is one formula, so that a browser evaluates whichever was chosen with the same code:

    c(u) = phi(|u - centers|) @ rbf_weights + monomials(u, exponents) @ poly_weights,  phi(r) = r^3

A polynomial has no centers; a radial basis function (RBF) interpolant has a low-degree polynomial
tail. u is the actuation scaled to [-1, 1] over each actuator's range. Ridge and smoothing parameters
are chosen by closed-form leave-one-out error on the training poses (hat-matrix diagonal for ridge,
Rippa's formula for the RBF), so the held-out poses stay untouched by every choice.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

# The share of the training displacements' energy (sum of squared singular values about the mean)
# the basis keeps: at 1e-5 left out, the truncation error is about 0.3 % of the RMS displacement.
ENERGY_FRACTION = 0.99999
MAX_MODES = 96  # 96 modes x 6,706 vertices x 3 x float32 = 7.7 MB: the file's size cap
RIDGE_GRID = np.logspace(-10, 0, 11)  # relative to the largest squared singular value of the features
SMOOTHING_GRID = np.array([0.0, 1e-8, 1e-6, 1e-4, 1e-2])  # relative to the kernel matrix's mean |entry|


@dataclass
class CoefficientMap:
    """c(u) as above. centers: (s, n) float; rbf_weights: (s, k); exponents: (f, n) int;
    poly_weights: (f, k). name: e.g. "poly2", "rbf-cubic+poly1"; loo_rms: leave-one-out RMS over the
    training poses of the coefficient vector's error, which is the norm of the whole displacement
    field's error (mm, the basis being orthonormal; divide by sqrt(q) for a vertex RMS); parameter:
    the chosen ridge or smoothing."""

    name: str
    centers: np.ndarray
    rbf_weights: np.ndarray
    exponents: np.ndarray
    poly_weights: np.ndarray
    loo_rms: float
    parameter: float

    def __call__(self, u: np.ndarray) -> np.ndarray:
        """Coefficients (p, k) for normalized actuations u (p, n)."""
        u = np.atleast_2d(u)
        value = monomials(u, self.exponents) @ self.poly_weights
        if len(self.centers):
            value = value + kernel(u, self.centers) @ self.rbf_weights
        return value

    @property
    def n_numbers(self) -> int:
        return self.centers.size + self.rbf_weights.size + self.exponents.size + self.poly_weights.size


def normalize(actuation: np.ndarray, low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """Actuations (p, n) in actuator units -> (p, n) in [-1, 1] over each range [low, high]."""
    return 2.0 * (np.asarray(actuation, dtype=np.float64) - low) / (high - low) - 1.0


def pca_basis(
    displacements: np.ndarray, energy_fraction: float = ENERGY_FRACTION, max_modes: int = MAX_MODES
) -> tuple[np.ndarray, np.ndarray, float]:
    """(mean (d,), basis (k, d) orthonormal rows, kept energy fraction) of displacements (p, d): the
    fewest modes keeping `energy_fraction` of the energy about the mean, at most `max_modes`."""
    mean = displacements.mean(axis=0)
    _, singular, vt = np.linalg.svd(displacements - mean, full_matrices=False)
    energy = np.cumsum(singular**2)
    total = energy[-1] if energy[-1] > 0 else 1.0
    k = int(np.searchsorted(energy / total, energy_fraction) + 1)
    k = max(1, min(k, max_modes, len(singular)))
    return mean, vt[:k], float(energy[k - 1] / total)


def monomial_exponents(n_inputs: int, degree: int) -> np.ndarray:
    """(f, n) exponents of every monomial of total degree <= `degree` in n inputs, constant first."""
    rows = [np.zeros(n_inputs, dtype=np.int64)]
    for d in range(1, degree + 1):
        for combo in itertools.combinations_with_replacement(range(n_inputs), d):
            row = np.zeros(n_inputs, dtype=np.int64)
            np.add.at(row, list(combo), 1)
            rows.append(row)
    return np.array(rows, dtype=np.int64)


def monomials(u: np.ndarray, exponents: np.ndarray) -> np.ndarray:
    """(p, f) monomial values of inputs u (p, n)."""
    return np.prod(u[:, None, :] ** exponents[None, :, :], axis=2)


def kernel(u: np.ndarray, centers: np.ndarray) -> np.ndarray:
    """(p, s) cubic polyharmonic kernel r^3 between u (p, n) and centers (s, n)."""
    r = np.linalg.norm(u[:, None, :] - centers[None, :, :], axis=2)
    return r**3


def fit_polynomial(
    u: np.ndarray, coefficients: np.ndarray, degree: int, ridges: np.ndarray = RIDGE_GRID
) -> CoefficientMap:
    """Ridge least squares of coefficients (p, k) on the monomials of u (p, n) up to `degree`, the
    ridge (relative to the largest squared singular value) chosen by leave-one-out error."""
    exponents = monomial_exponents(u.shape[1], degree)
    features = monomials(u, exponents)
    left, singular, vt = np.linalg.svd(features, full_matrices=False)
    projected = left.T @ coefficients
    best = None
    for ridge in ridges:
        lam = ridge * singular[0] ** 2
        shrink = singular**2 / (singular**2 + lam)
        hat_diagonal = np.einsum("ij,j,ij->i", left, shrink, left)
        residual = coefficients - left @ (shrink[:, None] * projected)
        loo = residual / np.maximum(1.0 - hat_diagonal, 1e-12)[:, None]
        rms = float(np.sqrt(np.mean(np.sum(loo**2, axis=1))))
        if best is None or rms < best[0]:
            best = (rms, ridge, (vt.T * (singular / (singular**2 + lam))) @ projected)
    rms, ridge, weights = best
    n = u.shape[1]
    return CoefficientMap(
        f"poly{degree}",
        np.zeros((0, n)),
        np.zeros((0, coefficients.shape[1])),
        exponents,
        weights,
        rms,
        float(ridge),
    )


def fit_rbf(
    u: np.ndarray, coefficients: np.ndarray, tail_degree: int, smoothings: np.ndarray = SMOOTHING_GRID
) -> CoefficientMap:
    """Cubic RBF interpolant of coefficients (p, k) at u (p, n) with a polynomial tail of
    `tail_degree`, the smoothing chosen by Rippa's leave-one-out error (e_i = (M^-1 y)_i / (M^-1)_ii)."""
    exponents = monomial_exponents(u.shape[1], tail_degree)
    tail = monomials(u, exponents)
    phi = kernel(u, u)
    p, f = tail.shape
    scale = float(np.mean(np.abs(phi))) or 1.0
    rhs = np.concatenate([coefficients, np.zeros((f, coefficients.shape[1]))])
    best = None
    for smoothing in smoothings:
        system = np.block([[phi + smoothing * scale * np.eye(p), tail], [tail.T, np.zeros((f, f))]])
        inverse = np.linalg.pinv(system)
        solution = inverse @ rhs
        loo = solution[:p] / np.diag(inverse)[:p, None]
        rms = float(np.sqrt(np.mean(np.sum(loo**2, axis=1))))
        if best is None or rms < best[0]:
            best = (rms, smoothing, solution)
    rms, smoothing, solution = best
    return CoefficientMap(
        f"rbf-cubic+poly{tail_degree}", u.copy(), solution[:p], exponents, solution[p:], rms, float(smoothing)
    )
