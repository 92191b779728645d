"""The same static neo-Hookean problem solved by sfepy, an established FEM code (test/bench peer).

sfepy's total-Lagrangian `dw_tl_he_neohook` (effective stress S = μ J^(-2/3)(I − tr C/3 C⁻¹),
i.e. W = μ/2 (J^(-2/3) tr C − 3)) plus `dw_tl_bulk_penalty` (S = K (J−1) J C⁻¹, i.e. W = K/2 (J−1)²)
is exactly our energy with sfepy's mu = μ and K = κ (MPa with mm geometry). Dirichlet values are
given per node as a function of the load fraction and ramped over the same load steps, each step
starting from the previous solution, with sfepy's Newton to a tight absolute tolerance.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from scipy.spatial import cKDTree
from sfepy.base.base import IndexedStruct, Struct
from sfepy.discrete import (
    Equation,
    Equations,
    FieldVariable,
    Function,
    Functions,
    Integral,
    Material,
    Problem,
)
from sfepy.discrete.conditions import Conditions, EssentialBC
from sfepy.discrete.fem import FEDomain, Field, Mesh
from sfepy.mechanics.matcoefs import stiffness_from_lame
from sfepy.solvers import Solver
from sfepy.terms import Term


def solve_with_sfepy(
    points_mm: np.ndarray,
    tets: np.ndarray,
    shear_modulus_mpa: float,
    bulk_modulus_mpa: float,
    constrained: dict[str, tuple[np.ndarray, Callable[[float, np.ndarray], np.ndarray]]],
    load_steps: int,
    linear_solver: str = "ls.scipy_direct",
    eps_a: float = 1e-11,
    eps_r: float | None = None,
    continuation: bool = False,
) -> tuple[np.ndarray, dict]:
    """Displacements (n, 3) mm. constrained: name -> (node indices, f(t, rest_coords (k,3)) -> (k,3)
    displacements). eps_r: also stop at this residual relative to each step's first (sfepy's
    eps_mode "or", the rule solve_static uses). continuation: start each load step from a
    predicted state instead of the last equilibrium with only the constrained nodes moved — the
    first from sfepy's own small-strain linear-elastic solution of that step (`dw_lin_elastic`, the
    neo-Hookean tangent at rest), later ones by linear extrapolation of the last two equilibria.
    Without it a step whose constrained nodes jump across thin elements starts Newton in a
    boundary layer that sfepy's residual line search crawls out of (at 60k tets it ends in "warp
    violation!"). Returns (u, {"newton_iterations": int, "load_steps": int})."""
    peer = _Peer(points_mm, tets, shear_modulus_mpa, bulk_modulus_mpa, constrained)
    status = IndexedStruct()
    problem = peer.problem(
        Term.new(
            "dw_tl_he_neohook(m.mu, v, u)", peer.integral, peer.omega, m=peer.material, v=peer.v, u=peer.u
        )
        + Term.new(
            "dw_tl_bulk_penalty(m.K, v, u)", peer.integral, peer.omega, m=peer.material, v=peer.v, u=peer.u
        ),
        "peer",
        {
            "name": "newton",
            "kind": "nls.newton",
            "i_max": 30,
            "eps_a": eps_a,
            "eps_r": 1e-10 if eps_r is None else eps_r,
            "eps_mode": "and" if eps_r is None else "or",
            "ls_on": 1.0,
            "ls_red": 0.5,
            "ls_red_warp": 0.5,  # on an inverted trial state halve the step (default 1e-3 stalls)
            "ls_min": 1e-8,
            "is_linear": False,
        },
        linear_solver,
        status,
    )
    linear = peer.linear_problem(linear_solver) if continuation else None
    state, previous = None, None
    iterations = 0
    for step in range(1, load_steps + 1):
        t = step / load_steps
        start = state
        if linear is not None and state is None:
            linear.set_bcs(ebcs=peer.conditions_at(t, f"lin{step}"))
            start = linear.solve(save_results=False, verbose=False)()
        elif linear is not None and previous is not None:
            start = 2.0 * state - previous
        elif linear is not None:
            start = 2.0 * state  # the equilibrium before the first step is the rest state, u = 0
        problem.set_bcs(ebcs=peer.conditions_at(t, str(step)))
        variables = problem.solve(state0=start, save_results=False, verbose=False)
        iterations += int(status.nls_status.n_iter if hasattr(status, "nls_status") else status.n_iter)
        previous, state = state, variables()
    displacement = variables.get_state_parts()["u"].reshape(-1, 3)
    order = _dof_node_order(peer.field, points_mm)
    out = np.empty_like(displacement)
    out[order] = displacement
    return out, {"newton_iterations": iterations, "load_steps": load_steps}


class _Peer:
    """sfepy's side of the problem: the mesh, the P1 displacement field, the material, the constrained
    node regions, and problems built on them."""

    def __init__(self, points_mm, tets, shear_modulus_mpa, bulk_modulus_mpa, constrained) -> None:
        n = len(points_mm)
        mesh = Mesh.from_data(
            "body",
            points_mm,
            np.zeros(n, dtype=np.int32),
            [tets.astype(np.int32)],
            [np.zeros(len(tets), dtype=np.int32)],
            ["3_4"],
        )
        self.domain = FEDomain("domain", mesh)
        self.omega = self.domain.create_region("Omega", "all")
        self.field = Field.from_args("displacement", np.float64, "vector", self.omega, approx_order=1)
        self.u = FieldVariable("u", "unknown", self.field)
        self.v = FieldVariable("v", "test", self.field, primary_var_name="u")
        self.shear_modulus_mpa, self.bulk_modulus_mpa = shear_modulus_mpa, bulk_modulus_mpa
        self.material = Material("m", mu=shear_modulus_mpa, K=bulk_modulus_mpa)
        self.integral = Integral("i", order=1)  # F is constant per linear tet: one point is exact
        self.constrained = constrained
        self.regions = {}
        for name, (nodes, _) in constrained.items():
            selector = Function(f"select_{name}", lambda coors, domain=None, nodes=nodes: np.asarray(nodes))
            self.regions[name] = self.domain.create_region(
                name, f"vertices by select_{name}", "vertex", functions=Functions([selector])
            )

    def problem(self, terms, name: str, newton: dict, linear_solver: str, status) -> Problem:
        problem = Problem(name, equations=Equations([Equation("balance", terms)]))
        problem.set_solver(
            Solver.any_from_conf(
                _conf(newton),
                lin_solver=Solver.any_from_conf(_conf({"name": f"ls_{name}", "kind": linear_solver})),
                status=status,
            )
        )
        return problem

    def linear_problem(self, linear_solver: str) -> Problem:
        """Small-strain linear elasticity with the neo-Hookean tangent at rest (the continuation's
        first predictor)."""
        lam = self.bulk_modulus_mpa - 2.0 * self.shear_modulus_mpa / 3.0
        elastic = Material("e", D=stiffness_from_lame(3, lam=lam, mu=self.shear_modulus_mpa))
        terms = Term.new(
            "dw_lin_elastic(e.D, v, u)", self.integral, self.omega, e=elastic, v=self.v, u=self.u
        )
        newton = {
            "name": "newton_linear",
            "kind": "nls.newton",
            "i_max": 1,
            "eps_a": 1e-30,
            "is_linear": True,
        }
        return self.problem(terms, "peer_linear", newton, linear_solver, IndexedStruct())

    def conditions_at(self, t: float, tag: str) -> Conditions:
        conditions = []
        for name, (_nodes, displacement_at) in self.constrained.items():
            value = Function(
                f"value_{name}_{tag}", lambda ts, coors, t=t, f=displacement_at, **kwargs: f(t, coors)
            )
            conditions.append(EssentialBC(f"bc_{name}", self.regions[name], {"u.all": value}))
        return Conditions(conditions)


def _conf(entries: dict):
    return Struct(**entries)


def _dof_node_order(field, points_mm: np.ndarray) -> np.ndarray:
    """Mesh node of each field dof (P1: the identity unless sfepy reorders vertices)."""
    coordinates = field.get_coor()
    if coordinates.shape == points_mm.shape and np.allclose(coordinates, points_mm):
        return np.arange(len(points_mm))
    return cKDTree(points_mm).query(coordinates)[1]
