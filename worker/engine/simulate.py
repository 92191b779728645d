"""`simulate_problem`: the `facecloning simulate PROBLEM.json --out DIR` contract as a function.

PROBLEM.json names a tetrahedral mesh (relative to the JSON file, inside its folder), a neo-Hookean
material, optional gravity and a list of Dirichlet constraints; we solve the static equilibrium and write
`DIR/result.vtu` (rest mesh with point data `displacement_mm` and cell data `J`) and
`DIR/summary.json`. Every way the file can be wrong raises `InputError` with one line naming the
problem (unknown key, missing file, no tetrahedra, node out of range, node in two constraints, NaN,
ν ≥ 0.5 or ≤ −1, E ≤ 0, ...). A run that does not converge still writes both files, with
`"converged": false`.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path, PurePath
from typing import Any

import meshio
import numpy as np

from worker.engine.errors import InputError
from worker.engine.fem import Dirichlet, ElasticBody, NeoHookean, read_tet_mesh, solve_static
from worker.engine.fem.material import check_poisson_ratio
from worker.engine.progress import ProgressCallback

TOP_KEYS = {"mesh", "material", "density_kg_m3", "gravity_m_s2", "constraints", "load_steps"}
MATERIAL_KEYS = {"youngs_modulus_pa", "poisson_ratio"}
CONSTRAINT_KINDS = {"transform": "transform", "displacement_mm": "displacement", "positions_mm": "positions"}


def _reject_constant(name: str) -> None:
    raise InputError(f"PROBLEM.json contains {name}, which is not a number")


def _number(value: Any, what: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise InputError(f"{what} must be a number, got {value!r}")
    if not math.isfinite(value):
        raise InputError(f"{what} must be finite, got {value!r}")
    return float(value)


def _load_problem(problem_path: Path) -> dict[str, Any]:
    if not problem_path.is_file():
        raise InputError(f"problem file not found: {problem_path.name}")
    try:
        problem = json.loads(problem_path.read_text(), parse_constant=_reject_constant)
    except json.JSONDecodeError as error:
        raise InputError(f"{problem_path.name} is not valid JSON: {error}") from error
    except UnicodeDecodeError as error:
        raise InputError(f"{problem_path.name} is not a UTF-8 text file") from error
    if not isinstance(problem, dict):
        raise InputError(f"{problem_path.name} must hold a JSON object")
    unknown = sorted(set(problem) - TOP_KEYS)
    if unknown:
        raise InputError(
            f"unknown key {unknown[0]!r} in {problem_path.name} (allowed: {', '.join(sorted(TOP_KEYS))})"
        )
    for key in ("mesh", "material", "constraints"):
        if key not in problem:
            raise InputError(f"{problem_path.name} lacks the required key {key!r}")
    return problem


def _mesh_path(problem_path: Path, mesh: Any) -> Path:
    """The mesh file a problem names: relative to the problem's folder and inside it (no absolute
    path, no `..` part, no link out), so that a problem read by a service opens no other file.
    Errors name the mesh as the problem wrote it, never where the folder is."""
    if not isinstance(mesh, str) or not mesh:
        raise InputError("mesh must be a file name (relative to the problem file)")
    relative = PurePath(mesh.replace("\\", "/"))
    if relative.is_absolute() or relative.drive or mesh.startswith(("/", "\\")):
        raise InputError("mesh must be a path relative to the problem file, not an absolute path")
    if ".." in relative.parts:
        raise InputError(f"mesh {mesh!r} must be a path inside the problem's folder, with no '..' part")
    folder = problem_path.parent.resolve()
    path = problem_path.parent / relative
    if not path.resolve().is_relative_to(folder):
        raise InputError(f"mesh {mesh!r} leads out of the problem's folder")
    if not path.is_file():
        raise InputError(f"mesh file not found: {mesh!r} (relative to {problem_path.name})")
    return path


def _material(spec: Any):
    if not isinstance(spec, dict):
        raise InputError("material must be an object {youngs_modulus_pa, poisson_ratio}")
    unknown = sorted(set(spec) - MATERIAL_KEYS)
    if unknown:
        raise InputError(f"unknown key {unknown[0]!r} in material")
    missing = sorted(MATERIAL_KEYS - set(spec))
    if missing:
        raise InputError(f"material lacks {missing[0]!r}")
    youngs_modulus_pa = _number(spec["youngs_modulus_pa"], "youngs_modulus_pa")
    poisson_ratio = _number(spec["poisson_ratio"], "poisson_ratio")
    # The law refuses bad values in its own words; the user needs the key of the problem file too.
    if not youngs_modulus_pa > 0:
        raise InputError(f"material.youngs_modulus_pa must be positive (Pa), got {youngs_modulus_pa}")
    try:
        check_poisson_ratio(poisson_ratio)
    except InputError as error:
        raise InputError(f"material.poisson_ratio: {error}") from None
    return NeoHookean(youngs_modulus_pa, poisson_ratio)


def _constraints(spec: Any) -> list:
    if not isinstance(spec, list) or not spec:
        raise InputError("constraints must be a non-empty list (an unconstrained body can move rigidly)")
    constraints = []
    for index, item in enumerate(spec):
        if not isinstance(item, dict):
            raise InputError(f"constraint {index} must be an object")
        unknown = sorted(set(item) - {"nodes", *CONSTRAINT_KINDS})
        if unknown:
            raise InputError(f"unknown key {unknown[0]!r} in constraint {index}")
        kinds = [key for key in CONSTRAINT_KINDS if key in item]
        if "nodes" not in item or len(kinds) != 1:
            raise InputError(
                f"constraint {index} needs 'nodes' and exactly one of "
                "transform, displacement_mm, positions_mm"
            )
        try:
            constraints.append(getattr(Dirichlet, CONSTRAINT_KINDS[kinds[0]])(item["nodes"], item[kinds[0]]))
        except InputError as error:
            raise InputError(f"constraint {index}: {error}") from error
    return constraints


def simulate_problem(
    problem_json_path: str | Path,
    out_dir: str | Path,
    callback: ProgressCallback | None = None,
    max_tets: int | None = None,
) -> dict[str, Any]:
    """Solve PROBLEM.json, write result.vtu and summary.json under out_dir, return the summary.
    A mesh of more than `max_tets` tetrahedra (when given) is refused before anything is solved."""
    started = time.perf_counter()
    problem_path = Path(problem_json_path)
    problem = _load_problem(problem_path)
    mesh_path = _mesh_path(problem_path, problem["mesh"])
    material = _material(problem["material"])
    has_density, has_gravity = "density_kg_m3" in problem, "gravity_m_s2" in problem
    if has_density != has_gravity:
        raise InputError("density_kg_m3 and gravity_m_s2 must be given together or not at all")
    density = gravity = None
    if has_density:
        density = _number(problem["density_kg_m3"], "density_kg_m3")
        if not isinstance(problem["gravity_m_s2"], list) or len(problem["gravity_m_s2"]) != 3:
            raise InputError("gravity_m_s2 must be a list of three numbers")
        gravity = [_number(v, "gravity_m_s2 component") for v in problem["gravity_m_s2"]]
    load_steps = problem.get("load_steps", 10)
    if isinstance(load_steps, bool) or not isinstance(load_steps, int) or load_steps < 1:
        raise InputError(f"load_steps must be a positive integer, got {load_steps!r}")
    constraints = _constraints(problem["constraints"])
    mesh = read_tet_mesh(mesh_path, max_tets=max_tets)
    body = ElasticBody(mesh, material, density_kg_m3=density, gravity_m_s2=gravity)

    result = solve_static(body, constraints, load_steps=load_steps, callback=callback)

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    displacement = result.x_mm - mesh.points_mm
    meshio.write(
        out / "result.vtu",
        meshio.Mesh(
            mesh.points_mm,
            [("tetra", mesh.tets)],
            point_data={"displacement_mm": displacement},
            cell_data={"J": [body.element_J(result.x_mm)]},
        ),
    )
    summary = {
        "converged": bool(result.converged),
        "newton_iterations": int(result.newton_iterations),
        "load_steps": int(result.load_steps),
        "load_steps_requested": int(load_steps),
        "residual_norm_n": float(result.residual_norm_n),
        "energy_j": float(result.energy_j),
        "reaction_forces_n": [[float(v) for v in row] for row in result.reaction_forces_n],
        "wall_seconds": time.perf_counter() - started,
        "tetrahedra": int(mesh.n_tets),
        "nodes": int(mesh.n_nodes),
        "linear_solver": result.linear_solver,
        "max_displacement_mm": float(np.linalg.norm(displacement, axis=1).max()),
        "factorizations": int(result.factorizations),
        "definiteness_fixes": int(result.definiteness_fixes),
        "step_cuts": int(result.step_cuts),
        "message": result.message,
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary
