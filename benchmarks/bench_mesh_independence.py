"""Mesh independence of the demo's simulated expressions: the same bundle meshed with several
mesher seeds (each an equally valid mesh), every target simulated at its hand-set actuation, and the
simulated faces compared per scan vertex over the vertices the expression moves by more than 1 mm.

  python benchmarks/bench_mesh_independence.py [--seeds 0,1,2] [--edge 7.5] [--epsilon 5e-3]
         [--iterations 10] [--link-edge MM] [--out DIR]

Prints, per expression and pair of meshes, the mean / max distance (mm) and the scan vertex of the max;
writes DIR/independence.json. Defaults are the test settings (~10k tets); the ~60k mesh is --edge 4.2
--epsilon 1e-3 --iterations 20. Goal: mean <= 0.2 and max <= 2 mm at the test settings,
mean <= 0.1 and max <= 1 mm at ~60k.
"""

from __future__ import annotations

import argparse
import itertools
import json
import shutil
from pathlib import Path

import numpy as np

MOVING_MM = 1.0


def _meshed_bundle(bundle: Path, mesh_dir: Path, out: Path) -> Path:
    """A copy of the bundle whose skin is the given mesh."""
    shutil.copytree(bundle, out, dirs_exist_ok=True)
    shutil.copyfile(mesh_dir / "skin.vtu", out / "skin.vtu")
    project = json.loads((out / "project.json").read_text())
    project["skin"]["mesh"] = "skin.vtu"
    (out / "project.json").write_text(json.dumps(project))
    return out


def _simulate_targets(bundle_dir: Path) -> tuple[dict[str, np.ndarray], np.ndarray, int]:
    from worker.engine.bundle.format import open_bundle
    from worker.engine.head import build_pose_model

    with open_bundle(bundle_dir) as bundle:
        model = build_pose_model(bundle)
        faces = {}
        for target in bundle.targets:
            result, scan = model.solve(target.actuation)
            if not result.converged:  # reported, and left out of the comparison
                print(
                    f"{bundle_dir.name}: {target.name}: the forward simulation did not converge", flush=True
                )
                continue
            faces[target.name] = np.asarray(scan)
        return faces, bundle.outer.vertices_mm, model.mesh.n_tets


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--seeds", default="0,1,2")
    parser.add_argument("--edge", type=float, default=7.5)
    parser.add_argument("--epsilon", type=float, default=5e-3)
    parser.add_argument("--iterations", type=int, default=10)
    parser.add_argument(
        "--link-edge",
        type=float,
        default=None,
        help="refine at the links to this edge (default: the bundle's)",
    )
    parser.add_argument("--out", default="bench-mesh-independence")
    args = parser.parse_args()
    from worker.engine.bundle import mesh_bundle
    from worker.engine.demo import build_demo_bundle

    out = Path(args.out)
    seeds = [int(s) for s in args.seeds.split(",")]
    bundle = out / "bundle"
    if not (bundle / "project.json").is_file():
        build_demo_bundle(bundle)
    faces, tets = {}, {}
    for seed in seeds:
        mesh_dir = out / f"mesh-seed{seed}"
        if not (mesh_dir / "summary.json").is_file():
            mesh_bundle(
                bundle,
                mesh_dir,
                target_edge_mm=args.edge,
                epsilon_rel=args.epsilon,
                num_opt_iter=args.iterations,
                seed=seed,
                link_edge_mm=args.link_edge,
            )
        meshed = _meshed_bundle(bundle, mesh_dir, out / f"b{seed}")
        faces[seed], neutral, tets[seed] = _simulate_targets(meshed)
    print("tets:", tets)
    report = {"settings": vars(args), "n_tets": tets, "expressions": {}}
    names = list(dict.fromkeys(name for seed in seeds for name in faces[seed]))
    for name in names:
        if not all(name in faces[seed] for seed in seeds):
            report["expressions"][name] = {"not_converged_on": [s for s in seeds if name not in faces[s]]}
            continue
        moving = np.linalg.norm(faces[seeds[0]][name] - neutral, axis=1) > MOVING_MM
        rows = {}
        for a, b in itertools.combinations(seeds, 2):
            d = np.linalg.norm(faces[a][name] - faces[b][name], axis=1)
            worst = int(np.flatnonzero(moving)[np.argmax(d[moving])]) if moving.any() else -1
            rows[f"{a}-{b}"] = {
                "mean_mm": float(d[moving].mean()) if moving.any() else 0.0,
                "max_mm": float(d[moving].max()) if moving.any() else 0.0,
                "worst_vertex": worst,
                "worst_at_mm": neutral[worst].round(1).tolist(),
            }
        report["expressions"][name] = {"moving_vertices": int(moving.sum()), "pairs": rows}
        print(
            f"{name:16s} {int(moving.sum()):5d} moving  "
            + "  ".join(
                f"{k}: {v['mean_mm']:.3f}/{v['max_mm']:.2f} (v{v['worst_vertex']})" for k, v in rows.items()
            ),
            flush=True,
        )
    (out / "independence.json").write_text(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
