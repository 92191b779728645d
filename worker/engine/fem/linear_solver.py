"""Sparse direct solver for the symmetric stiffness, with the symbolic analysis reused per pattern.

Choice (measured on this kind of machine, 61k / 160k tets, factor+solve): PARDISO (MKL)
0.30 s / 1.35 s, CHOLMOD 0.52 s / 1.95 s, SuperLU 7.9 s / 66 s. PARDISO is both the fastest and the
most reliable to install (the `pypardiso` wheel ships the MKL runtime; CHOLMOD needs apt SuiteSparse,
a threaded BLAS and an old scikit-sparse). We call MKL's `pardiso` directly through ctypes with
mtype=2 (real SPD, upper triangle) — pypardiso's default mtype=11 (unsymmetric) is 1.8× slower with
twice the memory — running phase 11 (ordering + symbolic) once per sparsity pattern, phase 22
(numeric Cholesky) per matrix and phase 33 per solve. Fallbacks, in order: CHOLMOD when scikit-sparse
imports, then SciPy's SuperLU (still direct, far slower). `name` says which one runs.

`factor` raises `NotPositiveDefinite` when the matrix has a non-positive pivot; Newton then applies
its definiteness fix. The pattern must not change between calls for the analysis to be reused,
which is why the FEM keeps explicit zeros (`(K + K.T)/2` style operations would drop them).
"""

from __future__ import annotations

import ctypes
import glob
import logging
import os
import sys
from ctypes.util import find_library

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import splu

log = logging.getLogger(__name__)


class NotPositiveDefinite(ArithmeticError):
    """The factorization met a non-positive pivot: the matrix is not (numerically) SPD."""


def _upper_mask(indptr: np.ndarray, indices: np.ndarray) -> np.ndarray:
    rows = np.repeat(np.arange(len(indptr) - 1), np.diff(indptr))
    return indices >= rows


class _Pattern:
    """The upper-triangle CSR structure derived from a full pattern, cached by identity/equality."""

    def __init__(self, matrix: sp.csr_matrix, upper: bool) -> None:
        self.full_indptr = matrix.indptr
        self.full_indices = matrix.indices
        self.shape = matrix.shape
        if upper:
            self.mask = None
            indptr, indices = matrix.indptr, matrix.indices
        else:
            self.mask = _upper_mask(matrix.indptr, matrix.indices)
            counts = np.add.reduceat(self.mask, matrix.indptr[:-1]) if matrix.nnz else np.zeros(0)
            counts[np.diff(matrix.indptr) == 0] = 0
            indptr = np.zeros(matrix.shape[0] + 1, dtype=np.int64)
            np.cumsum(counts, out=indptr[1:])
            indices = matrix.indices[self.mask]
        self.indptr = np.ascontiguousarray(indptr, dtype=np.int32)
        self.indices = np.ascontiguousarray(indices, dtype=np.int32)
        rows = np.repeat(np.arange(matrix.shape[0]), np.diff(self.indptr))
        self.diagonal = np.flatnonzero(self.indices == rows)
        if len(self.diagonal) != matrix.shape[0]:
            raise ValueError("the stiffness pattern must contain every diagonal entry")

    def matches(self, matrix: sp.csr_matrix) -> bool:
        if matrix.shape != self.shape:
            return False
        if matrix.indptr is self.full_indptr and matrix.indices is self.full_indices:
            return True
        return np.array_equal(matrix.indptr, self.full_indptr) and np.array_equal(
            matrix.indices, self.full_indices
        )

    def upper_data(self, matrix: sp.csr_matrix) -> np.ndarray:
        data = matrix.data if self.mask is None else matrix.data[self.mask]
        return np.ascontiguousarray(data, dtype=np.float64)


_MKL: ctypes.CDLL | None = None


def _load_mkl() -> ctypes.CDLL:
    """The MKL runtime that the pypardiso wheel installs under the environment's lib/; loaded once.
    (pypardiso's own search globs the whole prefix, which takes seconds.)"""
    global _MKL
    if _MKL is None:
        candidates = [os.environ.get("PYPARDISO_MKL_RT"), find_library("mkl_rt")]
        candidates += sorted(glob.glob(os.path.join(sys.prefix, "lib", "libmkl_rt.so*")))
        for candidate in filter(None, candidates):
            try:
                _MKL = ctypes.CDLL(candidate)
                break
            except OSError:
                continue
        else:
            import pypardiso  # last resort: its slow but thorough search

            _MKL = pypardiso.PyPardisoSolver().libmkl
    return _MKL


class _Pardiso:
    """MKL PARDISO, mtype=2, via ctypes. One instance holds one pattern's analysis."""

    name = "pardiso (MKL, mtype=2 SPD Cholesky)"
    MTYPE_SPD = 2

    def __init__(self) -> None:
        self._call = _load_mkl().pardiso
        int_p = ctypes.POINTER(ctypes.c_int32)
        self._call.argtypes = [
            ctypes.POINTER(ctypes.c_int64),
            int_p,
            int_p,
            int_p,
            int_p,
            int_p,
            ctypes.POINTER(ctypes.c_double),
            int_p,
            int_p,
            int_p,
            int_p,
            int_p,
            int_p,
            ctypes.POINTER(ctypes.c_double),
            ctypes.POINTER(ctypes.c_double),
            int_p,
        ]
        self._call.restype = None
        self._pt = np.zeros(64, dtype=np.int64)
        self._iparm = np.zeros(64, dtype=np.int32)
        self._iparm[0] = 1  # we set the parameters below (others 0 = default)
        self._iparm[1] = 2  # METIS nested dissection ordering
        self._iparm[7] = 0  # no iterative refinement: the Cholesky solve is accurate for SPD
        self._iparm[9] = 8  # pivot perturbation 1e-8 (not used for mtype=2)
        self._iparm[17] = -1  # report nonzeros in the factor
        self._iparm[34] = 1  # zero-based indexing
        self._analysed = False
        self._n = 0
        self._data = np.zeros(0)
        self._indptr = np.zeros(0, dtype=np.int32)
        self._indices = np.zeros(0, dtype=np.int32)

    def _run(self, phase: int, b: np.ndarray | None = None) -> tuple[int, np.ndarray]:
        one = ctypes.c_int32(1)
        nrhs = ctypes.c_int32(1 if b is None or b.ndim == 1 else b.shape[1])
        rhs = np.zeros(1) if b is None else np.asfortranarray(b, dtype=np.float64)
        out = np.zeros_like(rhs)
        error = ctypes.c_int32(0)
        perm = np.zeros(1, dtype=np.int32)

        def ip(a: np.ndarray) -> ctypes._Pointer:
            return a.ctypes.data_as(ctypes.POINTER(ctypes.c_int32))

        def dp(a: np.ndarray) -> ctypes._Pointer:
            return a.ctypes.data_as(ctypes.POINTER(ctypes.c_double))

        self._call(
            self._pt.ctypes.data_as(ctypes.POINTER(ctypes.c_int64)),
            ctypes.byref(one),
            ctypes.byref(one),
            ctypes.byref(ctypes.c_int32(self.MTYPE_SPD)),
            ctypes.byref(ctypes.c_int32(phase)),
            ctypes.byref(ctypes.c_int32(self._n)),
            dp(self._data),
            ip(self._indptr),
            ip(self._indices),
            ip(perm),
            ctypes.byref(nrhs),
            ip(self._iparm),
            ctypes.byref(ctypes.c_int32(0)),
            dp(rhs),
            dp(out),
            ctypes.byref(error),
        )
        return error.value, out

    def analyse(self, pattern: _Pattern, data: np.ndarray) -> None:
        self.release()
        self._n = pattern.shape[0]
        self._indptr, self._indices, self._data = pattern.indptr, pattern.indices, data
        error, _ = self._run(11)
        if error != 0:
            raise RuntimeError(f"PARDISO analysis failed with error {error}")
        self._analysed = True

    def factor(self, data: np.ndarray) -> None:
        self._data = data
        error, _ = self._run(22)
        if error == -4 or error == -3:
            raise NotPositiveDefinite(f"PARDISO Cholesky met a non-positive pivot (error {error})")
        if error != 0:
            raise RuntimeError(f"PARDISO factorization failed with error {error}")

    def solve(self, b: np.ndarray) -> np.ndarray:
        error, x = self._run(33, b)
        if error != 0:
            raise RuntimeError(f"PARDISO solve failed with error {error}")
        return x

    def release(self) -> None:
        if self._analysed:
            self._run(-1)
            self._analysed = False

    def __del__(self) -> None:
        try:
            self.release()
        except Exception:  # interpreter shutdown: MKL may already be gone
            pass


class _Cholmod:
    """CHOLMOD supernodal Cholesky via scikit-sparse (used only when it imports)."""

    name = "cholmod (scikit-sparse supernodal Cholesky)"

    def __init__(self) -> None:
        from sksparse import cholmod  # optional: the project does not install scikit-sparse

        self._cholmod = cholmod
        self._factor = None
        self._pattern: _Pattern | None = None

    def _csc(self, data: np.ndarray) -> sp.csc_matrix:
        # CHOLMOD reads the lower triangle of a CSC matrix: the upper CSR arrays are exactly that
        n = self._pattern.shape[0]
        return sp.csc_matrix((data, self._pattern.indices, self._pattern.indptr), shape=(n, n))

    def analyse(self, pattern: _Pattern, data: np.ndarray) -> None:
        self._pattern = pattern
        self._factor = self._cholmod.analyze(self._csc(data), mode="supernodal")

    def factor(self, data: np.ndarray) -> None:
        try:
            self._factor.cholesky_inplace(self._csc(data))
        except self._cholmod.CholmodNotPositiveDefiniteError as error:
            raise NotPositiveDefinite(str(error)) from error

    def solve(self, b: np.ndarray) -> np.ndarray:
        return self._factor(b)

    def release(self) -> None:
        self._factor = None


class _SuperLU:
    """SciPy SuperLU in symmetric mode with diagonal pivots, so U's diagonal carries the LDLᵀ pivots
    and reveals whether the matrix is positive definite."""

    name = "superlu (scipy splu, symmetric mode)"

    def __init__(self) -> None:
        self._lu = None
        self._pattern: _Pattern | None = None

    def analyse(self, pattern: _Pattern, data: np.ndarray) -> None:
        self._pattern = pattern

    def factor(self, data: np.ndarray) -> None:
        n = self._pattern.shape[0]
        upper = sp.csr_matrix((data, self._pattern.indices, self._pattern.indptr), shape=(n, n))
        full = (upper + sp.triu(upper, k=1).T).tocsc()
        try:
            lu = splu(
                full, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0, options={"SymmetricMode": True}
            )
        except RuntimeError as error:  # "Factor is exactly singular"
            raise NotPositiveDefinite(str(error)) from error
        if not np.all(lu.U.diagonal() > 0):
            raise NotPositiveDefinite("SuperLU met a non-positive pivot")
        self._lu = lu

    def solve(self, b: np.ndarray) -> np.ndarray:
        return self._lu.solve(b)

    def release(self) -> None:
        self._lu = None


BACKENDS = {"pardiso": _Pardiso, "cholmod": _Cholmod, "superlu": _SuperLU}


def _create_backend(prefer: str | None):
    order = [prefer] if prefer else ["pardiso", "cholmod", "superlu"]
    for name in order:
        try:
            backend = BACKENDS[name]()
        except (ImportError, OSError, AttributeError) as error:
            log.info("sparse solver %s unavailable: %s", name, error)
            continue
        return backend
    raise RuntimeError(f"no sparse direct solver available (tried {', '.join(order)})")


class SparseSPDSolver:
    """Direct solver for a symmetric positive definite CSR matrix; the symbolic analysis is done once
    per sparsity pattern and reused while the pattern stays the same.

    factor(K, upper=False): K full symmetric CSR (or only its upper triangle with upper=True);
    raises NotPositiveDefinite. solve(b) -> x for the last factored matrix. `name` says which
    backend runs; `analyses` counts symbolic analyses (tests check the reuse).
    """

    def __init__(self, prefer: str | None = None) -> None:
        self._backend = _create_backend(prefer)
        self.name: str = self._backend.name
        self._pattern: _Pattern | None = None
        self.analyses = 0
        log.info("sparse direct solver: %s", self.name)

    def factor(self, K: sp.csr_matrix, upper: bool = False) -> None:
        if not sp.isspmatrix_csr(K):
            raise TypeError("SparseSPDSolver.factor expects a CSR matrix")
        if self._pattern is None or not self._pattern.matches(K):
            self._pattern = _Pattern(K, upper)
            self._backend.analyse(self._pattern, self._pattern.upper_data(K))
            self.analyses += 1
        self._backend.factor(self._pattern.upper_data(K))

    def solve(self, b: np.ndarray) -> np.ndarray:
        return self._backend.solve(np.ascontiguousarray(b, dtype=np.float64))
