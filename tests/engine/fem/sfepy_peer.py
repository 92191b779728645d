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
    from sfepy.base.base import IndexedStruct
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
    from sfepy.solvers import Solver

    n = len(points_mm)
    mesh = Mesh.from_data(
        "body",
        points_mm,
        np.zeros(n, dtype=np.int32),
        [tets.astype(np.int32)],
        [np.zeros(len(tets), dtype=np.int32)],
        ["3_4"],
    )
    domain = FEDomain("domain", mesh)
    omega = domain.create_region("Omega", "all")
    field = Field.from_args("displacement", np.float64, "vector", omega, approx_order=1)
    u = FieldVariable("u", "unknown", field)
    v = FieldVariable("v", "test", field, primary_var_name="u")
    material = Material("m", mu=shear_modulus_mpa, K=bulk_modulus_mpa)
    integral = Integral("i", order=1)  # F is constant per linear tet: one point is exact
    from sfepy.terms import Term

    terms = Term.new("dw_tl_he_neohook(m.mu, v, u)", integral, omega, m=material, v=v, u=u) + Term.new(
        "dw_tl_bulk_penalty(m.K, v, u)", integral, omega, m=material, v=v, u=u
    )
    problem = Problem("peer", equations=Equations([Equation("balance", terms)]))
    regions = {}
    for name, (nodes, _) in constrained.items():
        selector = Function(f"select_{name}", lambda coors, domain=None, nodes=nodes: np.asarray(nodes))
        problem.functions = Functions([selector]) if problem.functions is None else problem.functions
        regions[name] = domain.create_region(
            name, f"vertices by select_{name}", "vertex", functions=Functions([selector])
        )
    status = IndexedStruct()
    newton = Solver.any_from_conf(
        _conf(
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
            }
        ),
        lin_solver=Solver.any_from_conf(_conf({"name": "ls", "kind": linear_solver})),
        status=status,
    )
    problem.set_solver(newton)

    def conditions_at(t: float, tag: str) -> Conditions:
        conditions = []
        for name, (_nodes, displacement_at) in constrained.items():
            value = Function(
                f"value_{name}_{tag}", lambda ts, coors, t=t, f=displacement_at, **kwargs: f(t, coors)
            )
            conditions.append(EssentialBC(f"bc_{name}", regions[name], {"u.all": value}))
        return Conditions(conditions)

    linear = None
    if continuation:
        lam = bulk_modulus_mpa - 2.0 * shear_modulus_mpa / 3.0
        from sfepy.mechanics.matcoefs import stiffness_from_lame

        elastic = Material("e", D=stiffness_from_lame(3, lam=lam, mu=shear_modulus_mpa))
        linear = Problem(
            "peer_linear",
            equations=Equations(
                [
                    Equation(
                        "small_strain",
                        Term.new("dw_lin_elastic(e.D, v, u)", integral, omega, e=elastic, v=v, u=u),
                    )
                ]
            ),
        )
        linear.set_solver(
            Solver.any_from_conf(
                _conf(
                    {
                        "name": "newton_linear",
                        "kind": "nls.newton",
                        "i_max": 1,
                        "eps_a": 1e-30,
                        "is_linear": True,
                    }
                ),
                lin_solver=Solver.any_from_conf(_conf({"name": "ls_linear", "kind": linear_solver})),
                status=IndexedStruct(),
            )
        )
    state, previous = None, None
    iterations = 0
    for step in range(1, load_steps + 1):
        t = step / load_steps
        start = state
        if linear is not None and state is None:
            linear.set_bcs(ebcs=conditions_at(t, f"lin{step}"))
            start = linear.solve(save_results=False, verbose=False)()
        elif linear is not None and previous is not None:
            start = 2.0 * state - previous
        elif linear is not None:
            start = 2.0 * state  # the equilibrium before the first step is the rest state, u = 0
        problem.set_bcs(ebcs=conditions_at(t, str(step)))
        variables = problem.solve(state0=start, save_results=False, verbose=False)
        iterations += int(status.nls_status.n_iter if hasattr(status, "nls_status") else status.n_iter)
        previous, state = state, variables()
    displacement = variables.get_state_parts()["u"].reshape(-1, 3)
    order = _dof_node_order(field, points_mm)
    out = np.empty_like(displacement)
    out[order] = displacement
    return out, {"newton_iterations": iterations, "load_steps": load_steps}


def _conf(entries: dict):
    from sfepy.base.base import Struct

    return Struct(**entries)


def _dof_node_order(field, points_mm: np.ndarray) -> np.ndarray:
    """Mesh node of each field dof (P1: the identity unless sfepy reorders vertices)."""
    coordinates = field.get_coor()
    if coordinates.shape == points_mm.shape and np.allclose(coordinates, points_mm):
        return np.arange(len(points_mm))
    from scipy.spatial import cKDTree

    return cKDTree(points_mm).query(coordinates)[1]
