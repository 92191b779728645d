"""Virtual tension and compression experiments run with the engine FEM (worker.engine.fem).

Why one sweep per Poisson's ratio suffices: the grips prescribe displacements only, and the
neo-Hookean energy (paper eq. 1) is mu times a function of F and kappa/mu. The equilibrium shape at
every grip displacement therefore depends on nu alone (kappa/mu = 2(1+nu) / (3(1-2nu))), and every
reaction force is proportional to mu, i.e. to E at fixed nu. So a sweep computed once at E = 1 MPa
gives force / E along the whole curve; fitting E is then linear least squares and the global search
runs over nu only. Sweeps are cached per nu (rounded, see tolerances), and stepped in strain with the
previous equilibrium as the Newton start (continuation), one FEM solve per strain sample.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numba
import numpy as np
from scipy.interpolate import CubicSpline

from worker.engine.errors import InputError
from worker.engine.fem import Dirichlet, ElasticBody, NeoHookean, SparseSPDSolver, TetMesh, solve_static

from . import tolerances
from .specimens import Specimen, SpecimenMesh, mesh_specimen


class SweepFailed(RuntimeError):
    """A virtual experiment's Newton solve did not converge (the run failed; the input was fine)."""


# Sweeps run at this Young's modulus; force per Pa of E = force / REFERENCE_MODULUS_PA.
REFERENCE_MODULUS_PA = 1e6


@dataclass
class Sweep:
    """FEM response of one specimen at one nu along a grid of strains (0 included).

    strains: (s,) engineering strain of the grips; force_per_pa: (s,) specimen force in N per Pa of E;
    displacements_mm: (s, n, 3) nodal displacements of the eighth model (independent of E).
    """

    poisson_ratio: float
    strains: np.ndarray
    force_per_pa: np.ndarray
    displacements_mm: np.ndarray
    newton_iterations: int
    wall_seconds: float

    def __post_init__(self) -> None:
        order = np.argsort(self.strains)
        self._force = CubicSpline(self.strains[order], self.force_per_pa[order])
        self._displacement = CubicSpline(self.strains[order], self.displacements_mm[order], axis=0)

    def force_per_pa_at(self, strain: np.ndarray) -> np.ndarray:
        """Specimen force in N per Pa of E at the given grip strains (cubic spline between samples)."""
        return self._force(np.asarray(strain, dtype=float))

    def displacements_at(self, strain: float) -> np.ndarray:
        """(n, 3) nodal displacements of the eighth model at grip strain `strain`."""
        return self._displacement(float(strain))

    def strain_at_force_per_pa(self, force_per_pa: float) -> float:
        """Grip strain at which the specimen force per Pa of E equals the value (force-controlled loads)."""
        f = self.force_per_pa
        order = np.argsort(self.strains)
        s, f = self.strains[order], f[order]
        if not (min(f) <= force_per_pa <= max(f)):
            raise InputError("a displacement field's load lies beyond the strain range of the fit")
        roots = self._force.solve(force_per_pa, extrapolate=False)
        roots = roots[(roots >= s[0] - 1e-12) & (roots <= s[-1] + 1e-12)]
        return float(roots[0])


class VirtualExperiment:
    """One specimen, meshed once, with its FEM sweeps cached per Poisson's ratio."""

    def __init__(
        self,
        specimen: Specimen,
        strain_limit: float,
        element_size_mm: float | None = None,
        extra_strains: tuple[float, ...] = (),
    ) -> None:
        """strain_limit: the farthest grip strain needed (> 0 for the bar, < 0 for the cylinder);
        extra_strains: strains sampled exactly (e.g. those of displacement fields)."""
        sign = 1.0 if specimen.kind == "bar" else -1.0
        if strain_limit * sign <= 0:
            raise InputError(
                f"{specimen.describe()}: strain limit {strain_limit} has the wrong sign for a {specimen.test}"
            )
        self.specimen = specimen
        self.mesh: SpecimenMesh = mesh_specimen(specimen, element_size_mm)
        count = int(np.ceil(abs(strain_limit) / tolerances.SWEEP_STRAIN_STEP - 1e-9))
        grid = sign * tolerances.SWEEP_STRAIN_STEP * np.arange(count + 1)
        # (the grid may overshoot the limit by less than a step: the spline then covers every point)
        extra = np.unique(np.round(np.abs(np.asarray(extra_strains, dtype=float)).ravel(), 12))
        # a grid sample closer than half a step to an exact sample would make the spline oscillate
        near = np.any(
            np.abs(np.abs(grid)[:, None] - extra[None, :]) < 0.5 * tolerances.SWEEP_STRAIN_STEP, axis=1
        )
        near[0] = False  # keep the rest state
        strains = np.unique(np.round(np.concatenate([np.abs(grid)[~near], extra]), 12)) * sign
        self.strains = strains[np.argsort(np.abs(strains))]
        self._cache: dict[float, Sweep] = {}
        self._fem_mesh = None
        self._solver = None

    @property
    def sweeps_run(self) -> int:
        return len(self._cache)

    @property
    def fem_seconds(self) -> float:
        return float(sum(s.wall_seconds for s in self._cache.values()))

    def sweep(self, poisson_ratio: float) -> Sweep:
        """The cached sweep at nu (rounded to tolerances.POISSON_RATIO_CACHE_DECIMALS)."""
        key = round(float(poisson_ratio), tolerances.POISSON_RATIO_CACHE_DECIMALS)
        if key not in self._cache:
            self._cache[key] = self._run(key)
        return self._cache[key]

    def constraints_at(self, grip_displacement_mm: float) -> list:
        """Dirichlet constraints of the eighth model at a full-specimen grip displacement.

        Every node gets one constraint at most (nodes are grouped by the set of components they fix),
        so symmetry planes and grips never prescribe the same component twice.
        """
        mesh, axis = self.mesh, self.specimen.axis
        n = mesh.n_nodes
        fixed = np.zeros((n, 3), dtype=bool)
        value = np.zeros((n, 3))
        for a in range(3):
            fixed[mesh.symmetry_nodes[a], a] = True
        loaded = mesh.loaded_nodes
        fixed[loaded, axis] = True
        value[loaded, axis] = grip_displacement_mm / 2.0  # half model: each grip moves half the stroke
        if self.specimen.condition in ("clamped", "bonded"):
            fixed[loaded] = True
        is_loaded = np.zeros(n, dtype=bool)
        is_loaded[loaded] = True
        groups: dict[tuple, list[int]] = {}
        for node in np.flatnonzero(fixed.any(axis=1)):
            groups.setdefault((tuple(fixed[node]), bool(is_loaded[node])), []).append(int(node))
        constraints = []
        for (mask, _on_grip), nodes in groups.items():
            component = [None, None, None]
            for a in range(3):
                if mask[a]:
                    component[a] = float(value[nodes[0], a])
            constraints.append(Dirichlet.displacement(np.array(nodes, dtype=np.int64), component))
        return constraints

    def _run(self, poisson_ratio: float) -> Sweep:
        # Specimen meshes have a few thousand tets: the kernels' thread start-up costs more than it
        # saves (5x slower on a loaded 2-core machine), so sweeps run the kernels on this thread only.
        # numba's thread count is per calling thread, so nothing else is affected.
        threads = numba.get_num_threads()
        numba.set_num_threads(1)
        try:
            return self._run_sweep(poisson_ratio)
        finally:
            numba.set_num_threads(threads)

    def _run_sweep(self, poisson_ratio: float) -> Sweep:
        started = time.perf_counter()
        if self._fem_mesh is None:
            self._fem_mesh = TetMesh(self.mesh.points_mm, self.mesh.tets)
        body = ElasticBody(self._fem_mesh, NeoHookean(REFERENCE_MODULUS_PA, poisson_ratio))
        rest = self.mesh.points_mm
        x = rest.copy()
        forces = np.zeros(len(self.strains))
        displacements = np.zeros((len(self.strains),) + rest.shape)
        iterations = 0
        axis = self.specimen.axis
        if self._solver is None:  # same constraint layout at every step and nu: reuse the symbolic analysis
            # Specimen systems are small (a few thousand dofs): SciPy's SuperLU needs no thread pool and
            # ran a sweep in 5.3 s against PARDISO's 9.2 s on the loaded 2-core machine (docs/materials.md).
            small = 3 * self.mesh.n_nodes < tolerances.SMALL_SYSTEM_DOFS
            self._solver = SparseSPDSolver(prefer="superlu" if small else None)
        solver = self._solver
        for step, strain in enumerate(self.strains):
            if strain == 0.0:
                continue
            constraints = self.constraints_at(strain * self.specimen.gauge_length_mm)
            result = solve_static(body, constraints, load_steps=1, x0=x, solver=solver)
            if not result.converged:
                raise SweepFailed(
                    f"virtual {self.specimen.test} of {self.specimen.describe()} at nu={poisson_ratio}, "
                    f"strain {strain:.3f} did not converge (residual {result.residual_norm_n:.3g} N)"
                )
            x = np.asarray(result.x_mm).reshape(-1, 3)
            iterations += int(result.newton_iterations)
            # Internal nodal forces dE/dx on the grip nodes = force the grip exerts on the body.
            gradient = np.asarray(body.gradient_n(x.ravel())).reshape(-1, 3)
            forces[step] = gradient[self.mesh.loaded_nodes, axis].sum() * self.mesh.force_multiplier
            displacements[step] = x - rest
        return Sweep(
            poisson_ratio,
            self.strains.copy(),
            forces / REFERENCE_MODULUS_PA,
            displacements,
            iterations,
            time.perf_counter() - started,
        )


def refinement_study(
    specimen: Specimen, poisson_ratio: float, element_sizes_mm: list[float], strain: float | None = None
) -> dict:
    """Specimen force at `strain` (default: 0.5 tension, -0.2 compression) on successively halved meshes.

    Returns the forces per Pa of E, the observed convergence order from the last three sizes, the
    Richardson-extrapolated force and each mesh's relative error against it. element_sizes_mm must
    halve from one to the next.
    """
    if len(element_sizes_mm) < 3:
        raise InputError("a refinement study needs at least three element sizes")
    target = strain if strain is not None else (0.5 if specimen.kind == "bar" else -0.2)
    forces, nodes, seconds = [], [], []
    for size in element_sizes_mm:
        experiment = VirtualExperiment(specimen, target, size)
        sweep = experiment.sweep(poisson_ratio)
        forces.append(float(sweep.force_per_pa_at(np.array([target]))[0]))
        nodes.append(experiment.mesh.n_nodes)
        seconds.append(sweep.wall_seconds)
    f = np.array(forces)
    d1, d2 = f[-2] - f[-3], f[-1] - f[-2]
    if d2 == 0 or d1 == 0 or d1 / d2 <= 1:
        order, extrapolated = float("inf"), float(f[-1])  # converged to round-off / exact (homogeneous)
    else:
        ratio = d1 / d2
        order = float(np.log2(ratio))
        extrapolated = float(f[-1] + d2 / (ratio - 1))
    return {
        "specimen": specimen.describe(),
        "poisson_ratio": poisson_ratio,
        "strain": target,
        "element_sizes_mm": list(element_sizes_mm),
        "nodes": nodes,
        "force_per_pa": forces,
        "sweep_seconds": seconds,
        "observed_order": order,
        "extrapolated_force_per_pa": extrapolated,
        "relative_error": [abs(v / extrapolated - 1) for v in forces],
    }
