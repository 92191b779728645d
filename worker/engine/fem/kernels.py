"""Numba kernels: neo-Hookean element energy, nodal forces and 12×12 stiffness, and their assembly.

The element quantities are closed form (no automatic differentiation, no 9×9 intermediates except
for the optional PSD check). With F = Ds·Dm⁻¹, B_a = ∂N_a/∂X (the rows of Dm⁻¹, B_0 = −ΣB_a),
G = ∂J/∂F = cof F, u_a = F·B_a, v_a = G·B_a and I1 = tr C:

    W     = V [μ/2 (J^(-2/3) I1 − 3) + κ/2 (J−1)²]
    f_a   = V [μ J^(-2/3) u_a + c v_a],                 c  = κ(J−1) − μ I1 J^(-5/3)/3
    K_ab  = V [a1 (B_a·B_b) I + a2 (u_a v_bᵀ + v_a u_bᵀ) + a3 v_a v_bᵀ + c M(F (B_a × B_b))]
            a1 = μ J^(-2/3),  a2 = −2/3 μ J^(-5/3),  a3 = 5/9 μ I1 J^(-8/3) + κ,
            M(w)_ik = ε_ikm w_m  (the second derivative of det contracted with B_a, B_b).

Assembly is a gather, not a scatter: for every 3×3 node block of the CSR pattern we keep the list of
(element, local block) contributions, so the parallel loop over node rows never writes the same
entry twice (no atomics, deterministic sums) and the pattern — explicit zeros included — never
changes. All kernels run in parallel over elements or node rows with `prange`.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

# mode flags of element_kernel (REST_DERIVATIVE: ∂f/∂X in place of the stiffness, see `_rest_derivative`)
ENERGY, GRADIENT, HESSIAN, REST_DERIVATIVE = 0, 1, 2, 3


@njit(cache=True, inline="always")
def _cholesky_ok(a: np.ndarray, n: int) -> bool:
    """In-place Cholesky of the leading n×n block; False at the first non-positive pivot."""
    for j in range(n):
        s = a[j, j]
        for k in range(j):
            s -= a[j, k] * a[j, k]
        if s <= 0.0:
            return False
        d = np.sqrt(s)
        a[j, j] = d
        for i in range(j + 1, n):
            t = a[i, j]
            for k in range(j):
                t -= a[i, k] * a[j, k]
            a[i, j] = t / d
    return True


@njit(cache=True)
def _stress_derivative_is_psd(F, G, J, I1, a1, a2, a3, c, rel_shift) -> bool:
    """Is the 9×9 ∂²Ψ/∂F² PSD? K_e = Dᵀ A D with D = ∂F/∂x of full row rank, so K_e is PSD iff A is;
    this Cholesky is ~10× cheaper than the 12×12 eigen-decomposition it lets us skip."""
    A = np.zeros((9, 9))
    f = np.empty(9)
    g = np.empty(9)
    for i in range(3):
        for j in range(3):
            f[3 * i + j] = F[i, j]
            g[3 * i + j] = G[i, j]
    for p in range(9):
        for q in range(9):
            A[p, q] = a2 * (f[p] * g[q] + g[p] * f[q]) + a3 * g[p] * g[q]
        A[p, p] += a1
    # c · ∂²J/∂F_ij∂F_kl = c ε_ikm ε_jln F_mn
    for i in range(3):
        for k in range(3):
            if i == k:
                continue
            m = 3 - i - k
            sik = 1.0 if (k - i) % 3 == 1 else -1.0
            for j in range(3):
                for l in range(3):
                    if j == l:
                        continue
                    n = 3 - j - l
                    sjl = 1.0 if (l - j) % 3 == 1 else -1.0
                    A[3 * i + j, 3 * k + l] += c * sik * sjl * F[m, n]
    scale = 0.0
    for p in range(9):
        scale = max(scale, abs(A[p, p]))
    for p in range(9):
        A[p, p] += rel_shift * scale
    return _cholesky_ok(A, 9)


CHUNK = 512  # elements per parallel task: scratch arrays are allocated per chunk, not per element


@njit(cache=True, parallel=True)
def element_kernel(
    x, tets, dm_inv, volumes, mu, kappa, mode, project_psd, psd_shift, energies, forces, stiffness
):
    """Per-element energy (m,), forces (m,4,3) and stiffness (m,12,12), in N·mm, N, N/mm.

    x: (n,3) mm. energies[e] = inf for J ≤ 0 (forces/stiffness of such an element are left zero).
    mode: ENERGY / GRADIENT / HESSIAN / REST_DERIVATIVE (the last writes ∂f/∂X, N/mm, where the
    stiffness goes). Returns the number of elements whose stiffness was projected.
    """
    m = tets.shape[0]
    n_chunks = (m + CHUNK - 1) // CHUNK
    projected = np.zeros(n_chunks, dtype=np.int64)
    for chunk in prange(n_chunks):
        F = np.empty((3, 3))
        G = np.empty((3, 3))
        B = np.empty((4, 3))
        u = np.empty((4, 3))
        v = np.empty((4, 3))
        row = np.empty(3)
        element_mode = HESSIAN if mode == REST_DERIVATIVE else mode
        for e in range(chunk * CHUNK, min(m, (chunk + 1) * CHUNK)):
            projected[chunk] += _element(
                e,
                x,
                tets,
                dm_inv,
                volumes,
                mu,
                kappa,
                element_mode,
                project_psd and mode != REST_DERIVATIVE,
                psd_shift,
                energies,
                forces,
                stiffness,
                F,
                G,
                B,
                u,
                v,
            )
            if mode == REST_DERIVATIVE and energies[e] < np.inf:
                _rest_derivative(stiffness[e], forces[e], F, B, row)
    return projected.sum()


@njit(cache=True, inline="always")
def _rest_derivative(K, f, F, B, row) -> None:
    """Turn an element's stiffness K = ∂f/∂x (12×12, unprojected) into ∂f/∂X in place.

    f_b = V P B_b; moving rest node n along c changes V by V B_nc, B_b by −B_bc B_n and F by
    −F e_c B_nᵀ, so ∂f_bd/∂X_nc = B_nc f_bd − B_bc f_nd − Σ_k F_kc K[(b,d),(n,k)] (docs/design.md).
    Not called for an inverted element (its K and f stay zero).
    """
    for b in range(4):
        for d in range(3):
            p = 3 * b + d
            for n in range(4):
                for c in range(3):
                    s = B[n, c] * f[b, d] - B[b, c] * f[n, d]
                    for k in range(3):
                        s -= F[k, c] * K[p, 3 * n + k]
                    row[c] = s
                for c in range(3):
                    K[p, 3 * n + c] = row[c]


@njit(cache=True, inline="always")
def _element(
    e,
    x,
    tets,
    dm_inv,
    volumes,
    mu,
    kappa,
    mode,
    project_psd,
    psd_shift,
    energies,
    forces,
    stiffness,
    F,
    G,
    B,
    u,
    v,
) -> int:
    i0, i1, i2, i3 = tets[e, 0], tets[e, 1], tets[e, 2], tets[e, 3]
    Dm = dm_inv[e]
    for r in range(3):
        d1 = x[i1, r] - x[i0, r]
        d2 = x[i2, r] - x[i0, r]
        d3 = x[i3, r] - x[i0, r]
        for s in range(3):
            F[r, s] = d1 * Dm[0, s] + d2 * Dm[1, s] + d3 * Dm[2, s]
    # G = cof F: column j is the cross product of the other two columns of F
    for s in range(3):
        s1 = (s + 1) % 3
        s2 = (s + 2) % 3
        G[0, s] = F[1, s1] * F[2, s2] - F[2, s1] * F[1, s2]
        G[1, s] = F[2, s1] * F[0, s2] - F[0, s1] * F[2, s2]
        G[2, s] = F[0, s1] * F[1, s2] - F[1, s1] * F[0, s2]
    J = F[0, 0] * G[0, 0] + F[1, 0] * G[1, 0] + F[2, 0] * G[2, 0]
    V = volumes[e]
    if J <= 0.0:
        energies[e] = np.inf
        if mode >= GRADIENT:
            for a in range(4):
                for r in range(3):
                    forces[e, a, r] = 0.0
        if mode == HESSIAN:
            for p in range(12):
                for q in range(12):
                    stiffness[e, p, q] = 0.0
        return 0
    I1 = 0.0
    for r in range(3):
        for s in range(3):
            I1 += F[r, s] * F[r, s]
    Jm23 = J ** (-2.0 / 3.0)
    energies[e] = V * (0.5 * mu * (Jm23 * I1 - 3.0) + 0.5 * kappa * (J - 1.0) ** 2)
    if mode == ENERGY:
        return 0
    for s in range(3):
        B[1, s] = Dm[0, s]
        B[2, s] = Dm[1, s]
        B[3, s] = Dm[2, s]
        B[0, s] = -(Dm[0, s] + Dm[1, s] + Dm[2, s])
    for a in range(4):
        for r in range(3):
            u[a, r] = F[r, 0] * B[a, 0] + F[r, 1] * B[a, 1] + F[r, 2] * B[a, 2]
            v[a, r] = G[r, 0] * B[a, 0] + G[r, 1] * B[a, 1] + G[r, 2] * B[a, 2]
    a1 = mu * Jm23
    c = kappa * (J - 1.0) - mu * I1 * Jm23 / (3.0 * J)
    for a in range(4):
        for r in range(3):
            forces[e, a, r] = V * (a1 * u[a, r] + c * v[a, r])
    if mode != HESSIAN:
        return 0
    a2 = -2.0 / 3.0 * mu * Jm23 / J
    a3 = 5.0 / 9.0 * mu * I1 * Jm23 / (J * J) + kappa
    K = stiffness[e]
    for a in range(4):
        for b in range(a, 4):
            bb = B[a, 0] * B[b, 0] + B[a, 1] * B[b, 1] + B[a, 2] * B[b, 2]
            # n = B_a × B_b, w = c F n
            n0 = B[a, 1] * B[b, 2] - B[a, 2] * B[b, 1]
            n1 = B[a, 2] * B[b, 0] - B[a, 0] * B[b, 2]
            n2 = B[a, 0] * B[b, 1] - B[a, 1] * B[b, 0]
            w0 = c * (F[0, 0] * n0 + F[0, 1] * n1 + F[0, 2] * n2)
            w1 = c * (F[1, 0] * n0 + F[1, 1] * n1 + F[1, 2] * n2)
            w2 = c * (F[2, 0] * n0 + F[2, 1] * n1 + F[2, 2] * n2)
            for i in range(3):
                for k in range(3):
                    val = a2 * (u[a, i] * v[b, k] + v[a, i] * u[b, k]) + a3 * v[a, i] * v[b, k]
                    if i == k:
                        val += a1 * bb
                    K[3 * a + i, 3 * b + k] = V * val
            # + ε_ikm w_m
            K[3 * a + 0, 3 * b + 1] += V * w2
            K[3 * a + 1, 3 * b + 0] -= V * w2
            K[3 * a + 2, 3 * b + 0] += V * w1
            K[3 * a + 0, 3 * b + 2] -= V * w1
            K[3 * a + 1, 3 * b + 2] += V * w0
            K[3 * a + 2, 3 * b + 1] -= V * w0
            if b != a:
                for i in range(3):
                    for k in range(3):
                        K[3 * b + k, 3 * a + i] = K[3 * a + i, 3 * b + k]
    if project_psd and not _stress_derivative_is_psd(F, G, J, I1, a1, a2, a3, c, psd_shift):
        values, vectors = np.linalg.eigh(K.copy())
        for p in range(12):
            for q in range(12):
                s = 0.0
                for t in range(12):
                    if values[t] > 0.0:
                        s += vectors[p, t] * values[t] * vectors[q, t]
                K[p, q] = s
        return 1
    return 0


@njit(cache=True, parallel=True)
def assemble_forces(forces, block_ptr, contributions, diagonal_block, out):
    """out (3n,) = Σ element forces per node, gathered through the diagonal node blocks' lists."""
    n = diagonal_block.shape[0]
    for node in prange(n):
        p = diagonal_block[node]
        s0 = 0.0
        s1 = 0.0
        s2 = 0.0
        for c in range(block_ptr[p], block_ptr[p + 1]):
            code = contributions[c]
            e = code // 16
            a = (code % 16) // 4
            s0 += forces[e, a, 0]
            s1 += forces[e, a, 1]
            s2 += forces[e, a, 2]
        out[3 * node] = s0
        out[3 * node + 1] = s1
        out[3 * node + 2] = s2


@njit(cache=True, parallel=True)
def assemble_stiffness(stiffness, node_ptr, block_ptr, contributions, data):
    """CSR data of the (3n×3n) stiffness: for each node row, each 3×3 block, the sum of its
    element contributions. Scalar row 3a+i holds blocks in node-column order, 3 entries each."""
    n = node_ptr.shape[0] - 1
    for a in prange(n):
        start = node_ptr[a]
        degree = node_ptr[a + 1] - start
        base = 9 * start
        for q in range(degree):
            p = start + q
            for i in range(3):
                row = base + 3 * i * degree + 3 * q
                for k in range(3):
                    data[row + k] = 0.0
            for c in range(block_ptr[p], block_ptr[p + 1]):
                code = contributions[c]
                e = code // 16
                la = (code % 16) // 4
                lb = code % 4
                for i in range(3):
                    row = base + 3 * i * degree + 3 * q
                    for k in range(3):
                        data[row + k] += stiffness[e, 3 * la + i, 3 * lb + k]
