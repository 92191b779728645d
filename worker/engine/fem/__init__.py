"""Neo-Hookean tetrahedral FEM (paper Sec. 5): meshes, the elastic body, constraints, solvers.

The public names below are the contract in docs/engine-api.md; other engine packages import only
these. Heavy work runs in numba kernels (`kernels`) and a sparse direct solver (`linear_solver`).
"""

from .body import ElasticBody
from .constraints import Dirichlet, PathConstraint
from .linear_solver import NotPositiveDefinite, SparseSPDSolver
from .material import NeoHookean
from .mesh import TetMesh, orient_positive, read_tet_mesh, validate_rest_mesh
from .static import StaticResult, solve_static

__all__ = [
    "Dirichlet",
    "PathConstraint",
    "ElasticBody",
    "NeoHookean",
    "NotPositiveDefinite",
    "SparseSPDSolver",
    "StaticResult",
    "TetMesh",
    "orient_positive",
    "read_tet_mesh",
    "solve_static",
    "validate_rest_mesh",
]
