"""`ElasticBody`: the discretized neo-Hookean solid of paper Sec. 5.2 — energy, forces and stiffness.

It owns everything that is fixed per mesh: Dm⁻¹ and rest volumes, the CSR sparsity pattern of the
3n×3n stiffness (node blocks of every tet, explicit zeros kept so the pattern never changes and the
sparse factorization's symbolic analysis can be reused), and the gather map from element blocks to
CSR entries. Optional gravity is the external potential −Σ_a m_a g·x_a with lumped masses
m_a = Σ ρ V_e / 4 (exact for the linear elements' consistent load under constant g).

Units: positions mm, moduli MPa internally, so energies are N·mm, forces N and stiffness N/mm.
"""

from __future__ import annotations

import numba
import numpy as np
import scipy.sparse as sp

from worker.engine.errors import InputError

from . import kernels
from .material import NeoHookean
from .mesh import TetMesh, validate_rest_mesh
from .tolerances import PSD_CHECK_RELATIVE_SHIFT

# kg/m³ · m/s² = N/m³ = 1e-9 N/mm³
N_PER_MM3_PER_KG_M2S2 = 1e-9
# Below this many tets the kernels run on one thread: waking the worker threads costs more than the
# work (measured: 24 tets, 0.3 ms on one thread vs 8-60 ms with two on a loaded 2-core machine).
PARALLEL_MIN_TETS = 5000


class _threads:
    """Context: run numba parallel regions on `count` threads, then restore the previous count."""

    def __init__(self, count: int) -> None:
        self.count = count

    def __enter__(self) -> None:
        self.previous = numba.get_num_threads()
        numba.set_num_threads(min(self.count, numba.config.NUMBA_NUM_THREADS))

    def __exit__(self, *exc: object) -> None:
        numba.set_num_threads(self.previous)


class ElasticBody:
    """A neo-Hookean tet mesh with optional gravity. See docs/engine-api.md for the contract."""

    def __init__(
        self,
        mesh: TetMesh,
        material: NeoHookean,
        density_kg_m3: float | None = None,
        gravity_m_s2: np.ndarray | list[float] | None = None,
    ) -> None:
        if (density_kg_m3 is None) != (gravity_m_s2 is None):
            raise InputError("density_kg_m3 and gravity_m_s2 must be given together or not at all")
        validate_rest_mesh(mesh)
        self.mesh = mesh
        self.material = material
        self.density_kg_m3 = None if density_kg_m3 is None else float(density_kg_m3)
        self.gravity_m_s2 = None if gravity_m_s2 is None else np.asarray(gravity_m_s2, dtype=np.float64)
        if self.density_kg_m3 is not None:
            if not np.isfinite(self.density_kg_m3) or self.density_kg_m3 <= 0:
                raise InputError(f"density_kg_m3 must be positive, got {density_kg_m3}")
            if self.gravity_m_s2.shape != (3,) or not np.all(np.isfinite(self.gravity_m_s2)):
                raise InputError("gravity_m_s2 must be three finite numbers")
        self._mu = material.shear_modulus_mpa
        self._kappa = material.bulk_modulus_mpa
        self._build_pattern()
        self.set_rest_points(mesh.points_mm)

    # ------------------------------------------------------------------ set-up
    def _build_pattern(self) -> None:
        tets = self.mesh.tets
        n, m = self.mesh.n_nodes, self.mesh.n_tets
        rows = np.repeat(tets, 4, axis=1).ravel()  # (m*16,) local pair index = 4*a + b
        cols = np.tile(tets, (1, 4)).ravel()
        # every node gets its diagonal block, also nodes no tet references (they stay fixed)
        all_nodes = np.arange(n, dtype=np.int64)
        keys = np.unique(np.concatenate([rows * n + cols, all_nodes * n + all_nodes]))
        node_rows = keys // n
        node_cols = keys % n
        node_ptr = np.zeros(n + 1, dtype=np.int64)
        np.cumsum(np.bincount(node_rows, minlength=n), out=node_ptr[1:])
        block_of_pair = np.searchsorted(keys, rows * n + cols)
        order = np.argsort(block_of_pair, kind="stable")
        block_ptr = np.zeros(len(keys) + 1, dtype=np.int64)
        np.cumsum(np.bincount(block_of_pair, minlength=len(keys)), out=block_ptr[1:])
        self._node_ptr = node_ptr
        self._block_ptr = block_ptr
        self._contributions = order.astype(np.int64)  # = e*16 + 4a + b, sorted by node block
        self._diagonal_block = np.searchsorted(keys, all_nodes * n + all_nodes)
        # scalar CSR: row 3a+i lists, for each neighbour block b of a, columns 3b, 3b+1, 3b+2
        degree = np.diff(node_ptr)
        row_length = np.repeat(3 * degree, 3)
        indptr = np.zeros(3 * n + 1, dtype=np.int64)
        np.cumsum(row_length, out=indptr[1:])
        block_cols = 3 * node_cols
        indices = np.empty(9 * len(keys), dtype=np.int64)
        # per node row a: blocks node_ptr[a]:node_ptr[a+1]; scalar row 3a+i repeats them
        block_index_in_row = np.arange(len(keys)) - np.repeat(node_ptr[:-1], degree)
        for i in range(3):
            start = indptr[3 * node_rows + i] + 3 * block_index_in_row
            for k in range(3):
                indices[start + k] = block_cols + k
        self._indptr = indptr.astype(np.int32) if 9 * len(keys) < 2**31 else indptr
        self._indices = indices.astype(self._indptr.dtype)
        self.referenced_nodes = np.zeros(n, dtype=bool)
        self.referenced_nodes[tets.ravel()] = True
        self._energies = np.empty(m)
        self._forces = np.empty((m, 4, 3))
        self._stiffness: np.ndarray | None = None
        self.last_projected_elements = 0
        self._threads = 1 if m < PARALLEL_MIN_TETS else numba.config.NUMBA_NUM_THREADS

    def set_rest_points(self, rest_points_mm: np.ndarray) -> None:
        """Recompute Dm⁻¹, rest volumes and gravity loads for a new rest shape (same connectivity)."""
        X = np.ascontiguousarray(rest_points_mm, dtype=np.float64).reshape(-1, 3)
        if X.shape != self.mesh.points_mm.shape:
            raise InputError(f"rest points must have shape {self.mesh.points_mm.shape}, got {X.shape}")
        mesh = TetMesh(X, self.mesh.tets)
        validate_rest_mesh(mesh)
        self.mesh = mesh
        p = X[mesh.tets]
        Dm = np.stack([p[:, 1] - p[:, 0], p[:, 2] - p[:, 0], p[:, 3] - p[:, 0]], axis=2)
        self._dm_inv = np.ascontiguousarray(np.linalg.inv(Dm))
        self._volumes = np.linalg.det(Dm) / 6.0
        self.gravity_load_n = np.zeros(3 * mesh.n_nodes)
        if self.density_kg_m3 is not None:
            weight = self.density_kg_m3 * N_PER_MM3_PER_KG_M2S2 * self._volumes / 4.0  # N/(m/s²)
            nodal = np.bincount(mesh.tets.ravel(), weights=np.repeat(weight, 4), minlength=mesh.n_nodes)
            self.gravity_load_n = (nodal[:, None] * self.gravity_m_s2[None, :]).ravel()

    @property
    def rest_points_mm(self) -> np.ndarray:
        return self.mesh.points_mm

    @property
    def rest_volumes_mm3(self) -> np.ndarray:
        return self._volumes

    @property
    def n_dofs(self) -> int:
        return 3 * self.mesh.n_nodes

    def hessian_pattern(self) -> tuple[np.ndarray, np.ndarray]:
        """(indptr, indices) of the fixed CSR pattern (shared arrays; do not modify)."""
        return self._indptr, self._indices

    # ------------------------------------------------------------------ evaluation
    def _positions(self, x: np.ndarray) -> np.ndarray:
        x = np.ascontiguousarray(x, dtype=np.float64).reshape(-1, 3)
        if x.shape[0] != self.mesh.n_nodes:
            raise ValueError(f"positions have {x.shape[0]} nodes, mesh has {self.mesh.n_nodes}")
        return x

    def _run(self, x: np.ndarray, mode: int, project_psd: bool = False) -> None:
        full = mode in (kernels.HESSIAN, kernels.REST_DERIVATIVE)  # a 12×12 per element
        if full and self._stiffness is None:
            self._stiffness = np.empty((self.mesh.n_tets, 12, 12))
        stiffness = self._stiffness if full else np.empty((1, 12, 12))
        with _threads(self._threads):
            self.last_projected_elements = int(
                kernels.element_kernel(
                    x,
                    self.mesh.tets,
                    self._dm_inv,
                    self._volumes,
                    self._mu,
                    self._kappa,
                    mode,
                    bool(project_psd),
                    PSD_CHECK_RELATIVE_SHIFT,
                    self._energies,
                    self._forces,
                    stiffness,
                )
            )

    def _external_energy(self, x: np.ndarray, load_factor: float) -> float:
        if self.density_kg_m3 is None:
            return 0.0
        return -load_factor * float(self.gravity_load_n @ x.ravel())

    def energy_nmm(self, x: np.ndarray, load_factor: float = 1.0) -> float:
        """Total energy (elastic + load_factor × gravity potential), N·mm; inf if any J ≤ 0."""
        x = self._positions(x)
        self._run(x, kernels.ENERGY)
        elastic = float(self._energies.sum())
        return elastic if not np.isfinite(elastic) else elastic + self._external_energy(x, load_factor)

    def _assembled_gradient(self, load_factor: float) -> np.ndarray:
        g = np.empty(self.n_dofs)
        with _threads(self._threads):
            kernels.assemble_forces(
                self._forces, self._block_ptr, self._contributions, self._diagonal_block, g
            )
        if self.density_kg_m3 is not None:
            g -= load_factor * self.gravity_load_n
        return g

    def gradient_n(self, x: np.ndarray, load_factor: float = 1.0) -> np.ndarray:
        """(3n,) dE/dx in N: internal elastic forces minus (load_factor ×) gravity loads."""
        x = self._positions(x)
        self._run(x, kernels.GRADIENT)
        return self._assembled_gradient(load_factor)

    def energy_gradient(self, x: np.ndarray, load_factor: float = 1.0) -> tuple[float, np.ndarray]:
        """Energy (N·mm) and gradient (N) from one kernel pass, without the stiffness."""
        x = self._positions(x)
        self._run(x, kernels.GRADIENT)
        elastic = float(self._energies.sum())
        energy = elastic if not np.isfinite(elastic) else elastic + self._external_energy(x, load_factor)
        return energy, self._assembled_gradient(load_factor)

    def _assembled_hessian(self) -> sp.csr_matrix:
        data = np.empty(len(self._indices))
        with _threads(self._threads):
            kernels.assemble_stiffness(
                self._stiffness, self._node_ptr, self._block_ptr, self._contributions, data
            )
        n = self.n_dofs
        return sp.csr_matrix((data, self._indices, self._indptr), shape=(n, n))

    def hessian(self, x: np.ndarray, project_psd: bool = False) -> sp.csr_matrix:
        """(3n×3n) stiffness in N/mm, CSR with the fixed pattern (explicit zeros kept).
        project_psd: replace each element's 12×12 by its nearest PSD matrix (negative eigenvalues
        clamped to zero); `last_projected_elements` says how many needed it."""
        x = self._positions(x)
        self._run(x, kernels.HESSIAN, project_psd)
        return self._assembled_hessian()

    def rest_derivative(self, x: np.ndarray) -> sp.csr_matrix:
        """∂(dE/dx)/∂X (3n×3n) in N/mm at positions x: row i = force component i, column j = rest
        coordinate j — how the equilibrium's forces change when the rest shape moves (the design
        optimizers' force sensitivity). CSR with the stiffness's fixed pattern; for a body
        without gravity (whose load would move with the rest volumes)."""
        if self.density_kg_m3 is not None:
            raise ValueError(
                "rest_derivative: the gravity load's dependence on the rest shape is not modelled"
            )
        self._run(self._positions(x), kernels.REST_DERIVATIVE)
        return self._assembled_hessian()

    def energy_gradient_hessian(
        self, x: np.ndarray, project_psd: bool = False, load_factor: float = 1.0
    ) -> tuple[float, np.ndarray, sp.csr_matrix]:
        """Energy (N·mm), gradient (N) and stiffness (N/mm) from one kernel pass."""
        x = self._positions(x)
        self._run(x, kernels.HESSIAN, project_psd)
        elastic = float(self._energies.sum())
        energy = elastic if not np.isfinite(elastic) else elastic + self._external_energy(x, load_factor)
        return energy, self._assembled_gradient(load_factor), self._assembled_hessian()

    def element_J(self, x: np.ndarray) -> np.ndarray:
        """(m,) det F per element."""
        x = self._positions(x)
        p = x[self.mesh.tets]
        Ds = np.stack([p[:, 1] - p[:, 0], p[:, 2] - p[:, 0], p[:, 3] - p[:, 0]], axis=2)
        return np.linalg.det(Ds @ self._dm_inv)
