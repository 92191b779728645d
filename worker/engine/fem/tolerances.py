"""Every numerical tolerance of the FEM package, named and in one place.

Newton stops on the force residual of the free degrees of freedom relative to the first residual of
its load step, with an absolute floor so that a step whose first residual is already at round-off
level does not chase noise. The floor is expressed relative to a force scale of the mesh
(modulus × mean element face area), because round-off in an assembled nodal force is a fixed
fraction of the stresses that produced it.
"""

from __future__ import annotations

from dataclasses import dataclass

# A rest tet whose volume is below this fraction of (mean edge length)^3 / 6√2 (a regular tet's
# volume) is degenerate: its Dm is numerically singular and its stiffness meaningless.
DEGENERATE_VOLUME_FRACTION = 1e-8

# Per-element PSD check: the 9x9 stress derivative A is treated as PSD when A + this × (its
# largest diagonal) · I has a Cholesky factor; at rest A has exact zero eigenvalues along
# infinitesimal rotations, which round-off makes ±1e-16, and those must not trigger an eigen-solve.
PSD_CHECK_RELATIVE_SHIFT = 1e-10


@dataclass(frozen=True)
class NewtonTolerances:
    """Stopping rules of `solve_static` (defaults are the contract: 1e-8 relative per load step)."""

    relative_residual: float = 1e-8
    # absolute floor = this × modulus × (mean rest edge length)^2 × sqrt(number of free dofs), in N
    absolute_residual_factor: float = 1e-13
    max_iterations_per_step: int = 30
    # a load step whose residual fell less than `stagnation_factor` over the last
    # `stagnation_window` iterations is abandoned and halved (cheaper than grinding on)
    stagnation_window: int = 10
    stagnation_factor: float = 10.0
    # below this residual (relative to the step's first) Newton may take chord steps that reuse the
    # last factorization (0 disables them: pure Newton, e.g. to measure its quadratic rate); a chord
    # step must cut the residual by `chord_min_reduction` or Newton refactors
    chord_below: float = 1e-4
    chord_min_reduction: float = 10.0
    # line search: Armijo sufficient decrease, halving, at most this many halvings
    armijo: float = 1e-4
    max_halvings: int = 30
    # below this change, relative to the larger of the two energies and the body's energy scale
    # (shear modulus × rest volume), the energy difference is round-off and the line search
    # compares residual norms instead (near the solution energy is flat to machine precision)
    energy_roundoff_relative: float = 1e-12
    # how often a failing load step may be halved before solve_static gives up
    max_step_cuts: int = 8


DEFAULT_NEWTON = NewtonTolerances()
