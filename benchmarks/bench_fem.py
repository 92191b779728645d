"""FEM speed: assembly, factorization, Newton iterations and total solve time, against sfepy.

Builds a 100 × 80 × 10 mm slab (stretched 25 % along x, both end faces clamped) and a curved shell
(radius 80 mm, 90°, 80 mm high, 5 mm wall; one arc end clamped, the other turned 15° about the
cylinder axis) at about 15k, 60k and 160k tets, and prints per size: best assembly (energy +
gradient + Hessian, assembled CSR) time, best numeric factorization of the free stiffness, Newton
iterations, factorizations, total solve_static time, the floor (best assembly + best factorization,
per Newton iteration), time per iteration over the floor, and the same problem solved by sfepy
(`dw_tl_he_neohook` + `dw_tl_bulk_penalty`, its Newton, PARDISO through `ls.pypardiso`) in the same
run, with the ratio and the agreement of the two displacement fields.

Usage: .venv/bin/python benchmarks/bench_fem.py [--sizes 15k,60k,160k] [--shapes slab,shell]
       [--peer-max-tets 70000] [--json benchmarks/results/fem.json]
Numba compilation is excluded (a warm-up solve runs first). Timings on a shared machine are noisy.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import platform
import time
from pathlib import Path

import numpy as np

from worker.engine.fem import Dirichlet, ElasticBody, NeoHookean, SparseSPDSolver, solve_static
from worker.engine.fem.static import _constraint_layout, _ReducedSystem
from worker.engine.fem.structured import box_tet_mesh, curved_shell_tet_mesh

ROOT = Path(__file__).resolve().parents[1]
MATERIAL = NeoHookean(78_000.0, 0.47)
LOAD_STEPS = 5
# the definiteness comparison takes large load steps so that tangents do go indefinite
FIX_LOAD_STEPS = 2
SLAB_DIVISIONS = {"15k": (25, 20, 5), "60k": (50, 40, 5), "160k": (82, 65, 5)}
SHELL_DIVISIONS = {"15k": (50, 50, 1), "60k": (100, 50, 2), "160k": (160, 84, 2)}


def slab_problem(size: str):
    mesh = box_tet_mesh((100.0, 80.0, 10.0), SLAB_DIVISIONS[size])
    X = mesh.points_mm
    left, right = np.flatnonzero(np.isclose(X[:, 0], 0.0)), np.flatnonzero(np.isclose(X[:, 0], 100.0))
    constraints = [Dirichlet.displacement(left, [0, 0, 0]), Dirichlet.displacement(right, [25.0, 0, 0])]
    return mesh, constraints


def shell_problem(size: str):
    mesh = curved_shell_tet_mesh(80.0, 90.0, 80.0, 5.0, SHELL_DIVISIONS[size])
    X = mesh.points_mm
    angle = np.arctan2(X[:, 0], X[:, 1])
    first, last = (
        np.flatnonzero(np.isclose(angle, angle.min())),
        np.flatnonzero(np.isclose(angle, angle.max())),
    )
    turn = np.deg2rad(15.0)
    matrix = np.eye(4)
    matrix[:3, :3] = [[np.cos(turn), np.sin(turn), 0], [-np.sin(turn), np.cos(turn), 0], [0, 0, 1]]
    constraints = [Dirichlet.displacement(first, [0, 0, 0]), Dirichlet.transform(last, matrix)]
    return mesh, constraints


PROBLEMS = {"slab": slab_problem, "shell": shell_problem}


def best_of(function, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        started = time.perf_counter()
        function()
        times.append(time.perf_counter() - started)
    return min(times)


def sfepy_peer():
    path = ROOT / "tests" / "engine" / "fem" / "sfepy_peer.py"
    spec = importlib.util.spec_from_file_location("fem_sfepy_peer", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def run_case(shape: str, size: str, peer_max_tets: int) -> dict:
    mesh, constraints = PROBLEMS[shape](size)
    body = ElasticBody(mesh, MATERIAL)
    solver = SparseSPDSolver()
    started = time.perf_counter()
    result = solve_static(body, constraints, load_steps=LOAD_STEPS, solver=solver)
    total = time.perf_counter() - started
    x = result.x_mm
    assembly = best_of(lambda: body.energy_gradient_hessian(x), 5)
    free = ~_constraint_layout(body, constraints)
    reduced = _ReducedSystem(body, free)
    K_free = reduced.upper(body.hessian(x))
    factorization = best_of(lambda: solver.factor(K_free, upper=True), 3)
    solve = best_of(lambda: solver.solve(np.ones(reduced.n)), 3)
    floor = assembly + factorization
    per_iteration = total / max(result.newton_iterations, 1)
    row = {
        "shape": shape,
        "size": size,
        "tets": mesh.n_tets,
        "nodes": mesh.n_nodes,
        "free_dofs": reduced.n,
        "converged": result.converged,
        "newton_iterations": result.newton_iterations,
        "factorizations": result.factorizations,
        "definiteness_fixes": result.definiteness_fixes,
        "assembly_s": assembly,
        "factorization_s": factorization,
        "solve_s": solve,
        "total_s": total,
        "floor_per_iteration_s": floor,
        "per_iteration_s": per_iteration,
        "per_iteration_over_floor": per_iteration / floor,
        "linear_solver": result.linear_solver,
    }
    if mesh.n_tets <= peer_max_tets:
        from sfepy.base.base import output

        output.set_output(quiet=True)
        X = mesh.points_mm
        peer = {
            f"c{i}": (c.nodes, lambda t, coors, c=c: np.nan_to_num(c.targets_at(t, X) - X[c.nodes]))
            for i, c in enumerate(constraints)
        }
        started = time.perf_counter()
        try:
            u_peer, info = sfepy_peer().solve_with_sfepy(
                X,
                mesh.tets,
                MATERIAL.shear_modulus_mpa,
                MATERIAL.bulk_modulus_mpa,
                peer,
                LOAD_STEPS,
                linear_solver="ls.pypardiso",
                eps_a=1e-10,
                eps_r=1e-8,
                continuation=True,
            )
        except ValueError as error:  # sfepy's "warp violation!": its line search inverted an element
            row["sfepy_failed"] = str(error)
            print(f"{shape} {size}: sfepy failed: {error}")
            return row
        row["sfepy_total_s"] = time.perf_counter() - started
        row["sfepy_newton_iterations"] = info["newton_iterations"]
        row["sfepy_over_ours"] = row["sfepy_total_s"] / total
        u = x - X
        row["displacement_agreement_rel"] = float(np.abs(u_peer - u).max() / np.abs(u).max())
    return row


def compare_definiteness_fixes() -> list[dict]:
    """Problems whose Newton tangents go indefinite, solved with each definiteness fix: per-element
    PSD projection vs the paper's identity shift (K + σI, σ ×10 until Cholesky succeeds)."""
    cases = []
    bar = box_tet_mesh((12.0, 3.0, 3.0), (8, 2, 2))
    X = bar.points_mm
    left, right = np.flatnonzero(np.isclose(X[:, 0], 0.0)), np.flatnonzero(np.isclose(X[:, 0], 12.0))
    for compression in (0.4,):
        constraints = [
            Dirichlet.displacement(left, [0, 0, 0]),
            Dirichlet.displacement(right, [-12.0 * compression, 0, 0]),
        ]
        cases.append(
            (f"bar 12x3x3 clamped, compressed {compression:.0%}", ElasticBody(bar, MATERIAL), constraints)
        )
    block = box_tet_mesh((6.0, 5.0, 4.0), (3, 2, 2))
    Y = block.points_mm
    face = np.isclose(Y[:, 0], 0.0)
    origin = np.flatnonzero(face & (Y[:, 1] == 0) & (Y[:, 2] == 0))
    spin = np.flatnonzero(face & np.isclose(Y[:, 1], 5.0) & (Y[:, 2] == 0))
    constraints = [  # uniaxial: x=0 face sliding (two nodes hold the rigid modes), far face pulled
        Dirichlet.displacement(np.setdiff1d(np.flatnonzero(face), np.r_[origin, spin]), [0, None, None]),
        Dirichlet.displacement(origin, [0, 0, 0]),
        Dirichlet.displacement(spin, [0, None, 0]),
        Dirichlet.displacement(np.flatnonzero(np.isclose(Y[:, 0], 6.0)), [3.0, None, None]),
    ]
    cases.append(("block nu=0.49 stretched 50%", ElasticBody(block, NeoHookean(78_000.0, 0.49)), constraints))
    rows = []
    for name, body, constraints in cases:
        results = {}
        for fix in ("project", "shift"):
            started = time.perf_counter()
            result = solve_static(body, constraints, load_steps=FIX_LOAD_STEPS, definiteness_fix=fix)
            results[fix] = result
            rows.append(
                {
                    "case": name,
                    "fix": fix,
                    "converged": result.converged,
                    "newton_iterations": result.newton_iterations,
                    "factorizations": result.factorizations,
                    "fixes": result.definiteness_fixes,
                    "seconds": time.perf_counter() - started,
                }
            )
            print(
                f"  {name:38} {fix:8} converged={result.converged} its={result.newton_iterations:3d} "
                f"factorizations={result.factorizations:3d} fixes={result.definiteness_fixes:3d} "
                f"{rows[-1]['seconds']:.2f} s",
                flush=True,
            )
        difference = np.abs(results["project"].x_mm - results["shift"].x_mm).max()
        print(f"  {'':38} same equilibrium: max |x_project - x_shift| = {difference:.1e} mm")
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", default="15k,60k,160k")
    parser.add_argument("--shapes", default="slab,shell")
    parser.add_argument("--peer-max-tets", type=int, default=70_000, help="run sfepy up to this size")
    parser.add_argument("--json", type=Path, default=ROOT / "benchmarks" / "results" / "fem.json")
    parser.add_argument("--fixes", action="store_true", help="only compare the definiteness fixes")
    args = parser.parse_args()
    if args.fixes:
        compare_definiteness_fixes()
        return
    # warm-up: compile the numba kernels on a tiny problem so no timing below includes JIT
    mesh = box_tet_mesh((2.0, 1.0, 1.0), (2, 1, 1))
    solve_static(ElasticBody(mesh, MATERIAL), [Dirichlet.displacement([0, 1, 2, 3], [0, 0, 0])], 1)
    machine = {
        "cpu": platform.processor() or platform.machine(),
        "cores": os.cpu_count(),
        "load_average_at_start": os.getloadavg(),
        "python": platform.python_version(),
    }
    print(f"machine: {machine}")
    header = (
        f"{'case':12} {'tets':>7} {'asm s':>7} {'fact s':>7} {'its':>4} {'facts':>5} {'total s':>8} "
        f"{'floor s':>7} {'it/floor':>8} {'sfepy s':>8} {'ratio':>6} {'agree':>8}"
    )
    print(header)
    rows = []
    for shape in args.shapes.split(","):
        for size in args.sizes.split(","):
            row = run_case(shape, size, args.peer_max_tets)
            rows.append(row)
            nan = float("nan")
            print(
                f"{shape + ' ' + size:12} {row['tets']:7d} {row['assembly_s']:7.3f} "
                f"{row['factorization_s']:7.3f} {row['newton_iterations']:4d} {row['factorizations']:5d} "
                f"{row['total_s']:8.2f} {row['floor_per_iteration_s']:7.3f} "
                f"{row['per_iteration_over_floor']:8.2f} {row.get('sfepy_total_s', nan):8.2f} "
                f"{row.get('sfepy_over_ours', nan):6.2f} {row.get('displacement_agreement_rel', nan):8.1e}",
                flush=True,
            )
    machine["load_average_at_end"] = os.getloadavg()
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps({"machine": machine, "rows": rows}, indent=2) + "\n")
    print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
