"""The sparse direct solver: accuracy, SPD detection, symbolic reuse, and every backend here."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

from worker.engine.fem import ElasticBody, NeoHookean, NotPositiveDefinite, SparseSPDSolver
from worker.engine.fem.structured import box_tet_mesh


@pytest.fixture(scope="module")
def stiffness() -> sp.csr_matrix:
    """A real FEM stiffness made SPD by a Dirichlet-like diagonal term on the first face's dofs."""
    mesh = box_tet_mesh((4.0, 2.0, 2.0), (4, 2, 2))
    body = ElasticBody(mesh, NeoHookean(78_000.0, 0.45))
    K = body.hessian(mesh.points_mm * np.array([1.2, 0.95, 0.95]))
    fixed = np.flatnonzero(np.repeat(mesh.points_mm[:, 0] == 0.0, 3))
    K = K.tolil()
    K[fixed, fixed] = K[fixed, fixed].toarray() + np.abs(K).max()
    return K.tocsr()


@pytest.mark.parametrize("backend", ["pardiso", "superlu"])
def test_solves_spd_systems_to_machine_precision_and_reuses_the_analysis(stiffness, backend):
    solver = SparseSPDSolver(prefer=backend)
    assert backend in solver.name
    rng = np.random.default_rng(0)
    b = rng.standard_normal(stiffness.shape[0])
    solver.factor(stiffness)
    x = solver.solve(b)
    reference = np.linalg.solve(stiffness.toarray(), b)
    assert np.abs(x - reference).max() <= 1e-10 * np.abs(reference).max()
    # new values, same pattern: no new symbolic analysis
    scaled = sp.csr_matrix((stiffness.data * 2.0, stiffness.indices, stiffness.indptr), shape=stiffness.shape)
    solver.factor(scaled)
    assert np.abs(solver.solve(b) - reference / 2.0).max() <= 1e-10 * np.abs(reference).max()
    assert solver.analyses == 1


@pytest.mark.parametrize("backend", ["pardiso", "superlu"])
def test_indefinite_matrix_is_reported_not_silently_factored(stiffness, backend):
    solver = SparseSPDSolver(prefer=backend)
    shift = 0.5 * np.abs(stiffness.diagonal()).max()
    indefinite = (stiffness - shift * sp.eye(stiffness.shape[0])).tocsr()
    with pytest.raises(NotPositiveDefinite):
        solver.factor(indefinite)


def test_upper_triangle_input_and_explicit_zeros_keep_the_pattern(stiffness):
    solver = SparseSPDSolver(prefer="pardiso")
    upper = sp.triu(stiffness, format="csr")
    with_zero = upper.copy()
    with_zero.data[1] = 0.0  # an explicit zero stays in the pattern
    solver.factor(upper, upper=True)
    solver.factor(with_zero, upper=True)
    assert solver.analyses == 1
    b = np.ones(stiffness.shape[0])
    full = (with_zero + sp.triu(with_zero, k=1).T).toarray()
    assert (
        np.abs(solver.solve(b) - np.linalg.solve(full, b)).max()
        <= 1e-9 * np.abs(np.linalg.solve(full, b)).max()
    )


def test_default_backend_is_pardiso():
    assert SparseSPDSolver().name.startswith("pardiso")
