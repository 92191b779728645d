"""W(x, X) for the design optimizers: the FEM package's neo-Hookean body at whichever rest shape X a
call names.

Thickness optimization moves the *rest* positions X, so the optimizers ask for the energy and its
derivatives at a deformed x and a rest X, and for the mixed derivative d(dW/dx)/dX — the force
sensitivity of the adjoint gradient and of the penalty method's Hessian. Every one of them comes from
`worker.engine.fem.ElasticBody` (the one neo-Hookean element, its kernels in `fem/kernels.py`, the
mixed derivative included); this class keeps one body per mesh and moves it to the rest shape asked
for. The regularizer's reference shape and the current design alternate, and moving costs one pass
of 3x3 inverses: far less than the solves between the moves. Units: mm, N; energies in N mm.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from worker.engine.errors import InputError
from worker.engine.fem import ElasticBody, NeoHookean, TetMesh


class ElasticModel:
    """W(x, X) of one tetrahedral mesh and its derivatives in x and X.

    tets: (m, 4) int, positively oriented in the rest shape; material: the skin's `NeoHookean`.
    Positions are (n, 3) float arrays in mm; vectors are flat (3n,) in N; matrices are CSR (3n x 3n)
    with the body's fixed sparsity pattern, so factorizations and products can be reused. A rest shape
    with an inverted or flat element (a warp too strong) has infinite energy and no derivatives.
    """

    def __init__(self, tets: np.ndarray, n_nodes: int, material: NeoHookean):
        self.tets = np.ascontiguousarray(tets, dtype=np.int64)
        self.n_nodes = int(n_nodes)
        self.material = material
        self._body: ElasticBody | None = None

    def __getstate__(self) -> dict:
        # Sent to worker processes: the mesh and the material, not the body's per-element buffers
        # (a 12x12 per tet); each process builds its own body on first use.
        return {"tets": self.tets, "n_nodes": self.n_nodes, "material": self.material, "_body": None}

    def body_at(self, rest_mm: np.ndarray) -> ElasticBody:
        """The body with rest shape `rest_mm` (n, 3); InputError when that shape has an inverted or
        degenerate element."""
        rest = np.asarray(rest_mm, dtype=np.float64).reshape(-1, 3)
        if self._body is not None and np.array_equal(self._body.rest_points_mm, rest):
            return self._body
        # A copy: the body keeps the array it is given, and a caller may reuse its buffer for the next
        # shape, which the comparison above would then take for the body's own.
        rest = rest.copy()
        if self._body is None:
            self._body = ElasticBody(TetMesh(rest, self.tets), self.material)
        else:
            self._body.set_rest_points(rest)
        return self._body

    def energy_nmm(self, x: np.ndarray, rest: np.ndarray) -> float:
        """W(x, X) in N mm; inf when any element of x or of X is inverted or flat."""
        try:
            body = self.body_at(rest)
        except InputError:
            return float("inf")
        return body.energy_nmm(x)

    def gradient_n(self, x: np.ndarray, rest: np.ndarray) -> np.ndarray:
        """dW/dx: (3n,) in N."""
        return self.body_at(rest).gradient_n(x)

    def hessian(self, x: np.ndarray, rest: np.ndarray, project_psd: bool = False) -> sp.csr_matrix:
        """d2W/dx2 (3n x 3n) in N/mm; with project_psd each element block is clamped to PSD."""
        return self.body_at(rest).hessian(x, project_psd=project_psd)

    def mixed(self, x: np.ndarray, rest: np.ndarray) -> sp.csr_matrix:
        """d2W/dx dX (3n x 3n) in N/mm: row i = force component i, column j = rest coordinate j."""
        return self.body_at(rest).rest_derivative(x)
