"""Neo-Hookean element kernels with the derivatives design optimization needs.

The FEM package (`worker.engine.fem`) gives the energy, its gradient and its Hessian with respect to the
*deformed* positions x. Thickness optimization moves the *rest* positions X, so it also needs the mixed
second derivative d(dW/dx)/dX (a 12x12 block per element): it is the "force sensitivity" of the adjoint
gradient and of the penalty method's Hessian. This module computes W(x, X), dW/dx, d2W/dx2 and
d2W/dx dX for linear tetrahedra with the compressible neo-Hookean density of the paper's eq. (1)
(with the +kappa/2 (J-1)^2 sign), all in numba, assembled into SciPy CSR matrices through a scatter
map precomputed once per mesh. Units: mm, N, MPa (N/mm^2); energies in N mm.
"""

from __future__ import annotations

import numba as nb
import numpy as np
import scipy.sparse as sp

from worker.engine.errors import InputError


@nb.njit(cache=True, inline="always")
def _inv3(a: np.ndarray) -> tuple[np.ndarray, float]:
    det = (
        a[0, 0] * (a[1, 1] * a[2, 2] - a[1, 2] * a[2, 1])
        - a[0, 1] * (a[1, 0] * a[2, 2] - a[1, 2] * a[2, 0])
        + a[0, 2] * (a[1, 0] * a[2, 1] - a[1, 1] * a[2, 0])
    )
    inv = np.empty((3, 3))
    inv[0, 0] = (a[1, 1] * a[2, 2] - a[1, 2] * a[2, 1]) / det
    inv[0, 1] = (a[0, 2] * a[2, 1] - a[0, 1] * a[2, 2]) / det
    inv[0, 2] = (a[0, 1] * a[1, 2] - a[0, 2] * a[1, 1]) / det
    inv[1, 0] = (a[1, 2] * a[2, 0] - a[1, 0] * a[2, 2]) / det
    inv[1, 1] = (a[0, 0] * a[2, 2] - a[0, 2] * a[2, 0]) / det
    inv[1, 2] = (a[0, 2] * a[1, 0] - a[0, 0] * a[1, 2]) / det
    inv[2, 0] = (a[1, 0] * a[2, 1] - a[1, 1] * a[2, 0]) / det
    inv[2, 1] = (a[0, 1] * a[2, 0] - a[0, 0] * a[2, 1]) / det
    inv[2, 2] = (a[0, 0] * a[1, 1] - a[0, 1] * a[1, 0]) / det
    return inv, det


@nb.njit(cache=True, inline="always")
def _edges(p: np.ndarray, tet: np.ndarray) -> np.ndarray:
    d = np.empty((3, 3))
    for j in range(3):
        for c in range(3):
            d[c, j] = p[tet[j + 1], c] - p[tet[0], c]
    return d


@nb.njit(cache=True, inline="always")
def _stress(f: np.ndarray, mu: float, kappa: float) -> tuple[np.ndarray, float, float]:
    """First Piola stress P, energy density psi and J of the neo-Hookean density."""
    finv, j = _inv3(f)
    fit = finv.T.copy()
    i1 = np.sum(f * f)
    jm23 = j ** (-2.0 / 3.0)
    psi = 0.5 * mu * (jm23 * i1 - 3.0) + 0.5 * kappa * (j - 1.0) ** 2
    p = mu * jm23 * (f - i1 / 3.0 * fit) + kappa * (j - 1.0) * j * fit
    return p, psi, j


@nb.njit(cache=True, inline="always")
def _node_forces(hm: np.ndarray) -> np.ndarray:
    """Columns of V P G^T are the forces on nodes 1..3; node 0 takes minus their sum (12-vector)."""
    out = np.empty(12)
    for c in range(3):
        out[c] = -(hm[c, 0] + hm[c, 1] + hm[c, 2])
        for a in range(1, 4):
            out[3 * a + c] = hm[c, a - 1]
    return out


@nb.njit(cache=True, parallel=True)
def _energy_kernel(x, rest, tets, mu, kappa):
    m = tets.shape[0]
    e = np.zeros(m)
    bad = np.zeros(m, dtype=np.bool_)
    for k in nb.prange(m):
        g, detm = _inv3(_edges(rest, tets[k]))
        f = _edges(x, tets[k]) @ g
        _, jf = _inv3(f)
        if jf <= 0.0 or detm <= 0.0:
            bad[k] = True
            continue
        _, psi, _ = _stress(f, mu, kappa)
        e[k] = psi * detm / 6.0
    if np.any(bad):
        return np.inf
    return np.sum(e)


@nb.njit(cache=True, parallel=True)
def _gradient_kernel(x, rest, tets, mu, kappa):
    m = tets.shape[0]
    out = np.empty((m, 12))
    for k in nb.prange(m):
        g, detm = _inv3(_edges(rest, tets[k]))
        f = _edges(x, tets[k]) @ g
        p, _, _ = _stress(f, mu, kappa)
        out[k] = _node_forces(detm / 6.0 * p @ g.T)
    return out


@nb.njit(cache=True, inline="always")
def _tangent(f: np.ndarray, mu: float, kappa: float) -> np.ndarray:
    """dP/dF as a 9x9 matrix A[3i+j, 3k+l] = dP_ij / dF_kl (derivation in docs/design.md)."""
    finv, j = _inv3(f)
    fit = finv.T.copy()
    i1 = np.sum(f * f)
    c = mu * j ** (-2.0 / 3.0)
    c4 = c * i1 / 3.0 - kappa * (j - 1.0) * j
    c5 = kappa * (2.0 * j - 1.0) * j
    dev = f - i1 / 3.0 * fit
    a = np.empty((9, 9))
    for i in range(3):
        for jj in range(3):
            for k in range(3):
                for l in range(3):
                    v = fit[i, jj] * (c5 * fit[k, l] - 2.0 / 3.0 * c * f[k, l])
                    v += -2.0 / 3.0 * c * dev[i, jj] * fit[k, l] + c4 * fit[i, l] * fit[k, jj]
                    if i == k and jj == l:
                        v += c
                    a[3 * i + jj, 3 * k + l] = v
    return a


@nb.njit(cache=True, inline="always")
def _shape_gradients(g: np.ndarray) -> np.ndarray:
    """Gt (4, 3): row a = gradient of node a's shape function (rows of Dm^-1; row 0 minus their sum)."""
    gt = np.empty((4, 3))
    for l in range(3):
        gt[0, l] = -(g[0, l] + g[1, l] + g[2, l])
        for a in range(1, 4):
            gt[a, l] = g[a - 1, l]
    return gt


@nb.njit(cache=True)
def _project_psd(ke: np.ndarray) -> np.ndarray:
    w, v = np.linalg.eigh(0.5 * (ke + ke.T))
    for i in range(12):
        if w[i] < 0.0:
            w[i] = 0.0
    return (v * w) @ v.T


@nb.njit(cache=True, parallel=True)
def _hessian_kernel(x, rest, tets, mu, kappa, project):
    """Ke[(b,d),(a,c)] = V sum_{l,l'} Gt[b,l] A[dl, cl'] Gt[a,l']."""
    m = tets.shape[0]
    out = np.empty((m, 12, 12))
    for e in nb.prange(m):
        g, detm = _inv3(_edges(rest, tets[e]))
        vol = detm / 6.0
        gt = _shape_gradients(g)
        f = _edges(x, tets[e]) @ g
        a = _tangent(f, mu, kappa)
        ag = np.zeros((9, 3, 4))
        for dl in range(9):
            for c in range(3):
                for n in range(4):
                    s = 0.0
                    for lp in range(3):
                        s += a[dl, 3 * c + lp] * gt[n, lp]
                    ag[dl, c, n] = s
        ke = np.empty((12, 12))
        for b in range(4):
            for d in range(3):
                for n in range(4):
                    for c in range(3):
                        s = 0.0
                        for l in range(3):
                            s += gt[b, l] * ag[3 * d + l, c, n]
                        ke[3 * b + d, 3 * n + c] = vol * s
        out[e] = _project_psd(ke) if project else 0.5 * (ke + ke.T)
    return out


@nb.njit(cache=True, parallel=True)
def _mixed_kernel(x, rest, tets, mu, kappa):
    """d(dW/dx)/dX per element: column (a, c) is how the 12 nodal forces change with rest X_a,c.

    With f_bd = V sum_l P_dl Gt_bl and a rest perturbation of X_ac: dV = V Gt_ac,
    dGt_bj = -Gt_bc Gt_aj, dF_kl = -F_kc Gt_al (docs/design.md).
    """
    m = tets.shape[0]
    out = np.empty((m, 12, 12))
    for e in nb.prange(m):
        g, detm = _inv3(_edges(rest, tets[e]))
        vol = detm / 6.0
        gt = _shape_gradients(g)
        f = _edges(x, tets[e]) @ g
        p, _, _ = _stress(f, mu, kappa)
        a = _tangent(f, mu, kappa)
        pg = p @ gt.T  # (3, 4): pg[d, b] = sum_l P_dl Gt_bl
        af = np.zeros((9, 3, 3))  # af[dl, c, l'] = sum_k A[dl, k l'] F_kc
        for dl in range(9):
            for c in range(3):
                for lp in range(3):
                    s = 0.0
                    for k in range(3):
                        s += a[dl, 3 * k + lp] * f[k, c]
                    af[dl, c, lp] = s
        ke = np.empty((12, 12))
        dp = np.empty(9)
        for n in range(4):
            for c in range(3):
                for dl in range(9):
                    s = 0.0
                    for lp in range(3):
                        s += af[dl, c, lp] * gt[n, lp]
                    dp[dl] = -s
                for b in range(4):
                    for d in range(3):
                        s = 0.0
                        for l in range(3):
                            s += dp[3 * d + l] * gt[b, l]
                        ke[3 * b + d, 3 * n + c] = vol * (gt[n, c] * pg[d, b] + s - gt[b, c] * pg[d, n])
        out[e] = ke
    return out


# Below this many tets the kernels run on one thread: waking numba's workers costs more than the work
# on a shared 2-core machine (the FEM package measured the same).
PARALLEL_MIN_TETS = 5000


class _Threads:
    """Context: numba parallel regions on `count` threads, then the previous count again."""

    def __init__(self, count: int) -> None:
        self.count = count

    def __enter__(self) -> None:
        self.previous = nb.get_num_threads()
        nb.set_num_threads(max(1, min(self.count, nb.config.NUMBA_NUM_THREADS)))

    def __exit__(self, *exc: object) -> None:
        nb.set_num_threads(self.previous)


class ElasticModel:
    """W(x, X) of one tetrahedral mesh and its derivatives in x and X.

    tets: (m, 4) int, positively oriented in the rest shape; shear_modulus_mpa and bulk_modulus_mpa in
    N/mm^2. Positions are (n, 3) float arrays in mm; vectors are flat (3n,) in N; matrices are CSR
    (3n x 3n) with one fixed sparsity pattern, so factorizations and products can be reused.
    """

    def __init__(self, tets: np.ndarray, n_nodes: int, shear_modulus_mpa: float, bulk_modulus_mpa: float):
        self.tets = np.ascontiguousarray(tets, dtype=np.int64)
        self.n_nodes = int(n_nodes)
        self.mu = float(shear_modulus_mpa)
        self.kappa = float(bulk_modulus_mpa)
        if self.mu <= 0 or self.kappa <= 0:
            raise InputError("shear and bulk modulus must be positive")
        dofs = (3 * self.tets[:, :, None] + np.arange(3)[None, None, :]).reshape(-1, 12)
        self._dofs = dofs
        rows = np.repeat(dofs, 12, axis=1).ravel()
        cols = np.tile(dofs, (1, 12)).ravel()
        n = 3 * self.n_nodes
        keys = rows * n + cols
        unique, self._scatter = np.unique(keys, return_inverse=True)
        self._pattern_rows = unique // n
        self._pattern_cols = unique % n
        indptr = np.zeros(n + 1, dtype=np.int64)
        np.add.at(indptr, self._pattern_rows + 1, 1)
        self._indptr = np.cumsum(indptr)
        self._nnz = unique.size
        self._threads = nb.config.NUMBA_NUM_THREADS if len(self.tets) >= PARALLEL_MIN_TETS else 1

    def _assemble(self, blocks: np.ndarray) -> sp.csr_matrix:
        data = np.bincount(self._scatter, weights=blocks.ravel(), minlength=self._nnz)
        n = 3 * self.n_nodes
        return sp.csr_matrix((data, self._pattern_cols.copy(), self._indptr.copy()), shape=(n, n))

    def _args(self, x, rest):
        return self._pts(x), self._pts(rest), self.tets, self.mu, self.kappa

    @staticmethod
    def _pts(p: np.ndarray) -> np.ndarray:
        return np.ascontiguousarray(np.asarray(p, dtype=np.float64).reshape(-1, 3))

    def energy_nmm(self, x: np.ndarray, rest: np.ndarray) -> float:
        """W(x, X) in N mm; inf when any element of x or of X is inverted or flat."""
        return float(_run(_energy_kernel, self._threads, *self._args(x, rest)))

    def gradient_n(self, x: np.ndarray, rest: np.ndarray) -> np.ndarray:
        """dW/dx: (3n,) in N."""
        blocks = _run(_gradient_kernel, self._threads, *self._args(x, rest))
        return np.bincount(self._dofs.ravel(), weights=blocks.ravel(), minlength=3 * self.n_nodes)

    def hessian(self, x: np.ndarray, rest: np.ndarray, project_psd: bool = False) -> sp.csr_matrix:
        """d2W/dx2 (3n x 3n) in N/mm; with project_psd each element block is clamped to PSD."""
        blocks = _run(_hessian_kernel, self._threads, *self._args(x, rest), project_psd)
        return self._assemble(blocks)

    def mixed(self, x: np.ndarray, rest: np.ndarray) -> sp.csr_matrix:
        """d2W/dx dX (3n x 3n) in N/mm: row i = force component i, column j = rest coordinate j."""
        blocks = _run(_mixed_kernel, self._threads, *self._args(x, rest))
        return self._assemble(blocks)


def _run(kernel, threads, *args):
    with _Threads(threads):
        return kernel(*args)


def orient_positive(points: np.ndarray, tets: np.ndarray) -> np.ndarray:
    """Swap two vertices of every negatively oriented tetrahedron (so rest volumes are positive)."""
    tets = np.array(tets, dtype=np.int64)
    p = np.asarray(points, dtype=np.float64)
    a, b, c, d = (p[tets[:, i]] for i in range(4))
    neg = np.einsum("ij,ij->i", np.cross(b - a, c - a), d - a) < 0
    tets[neg, 1], tets[neg, 2] = tets[neg, 2].copy(), tets[neg, 1].copy()
    return tets
