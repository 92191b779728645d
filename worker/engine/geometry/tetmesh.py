"""Tetrahedralization of the skin shell, node tagging and the mesh quality report.

The closed shell from `shell.build_shell` is meshed with fTetWild (pytetwild 0.2.3, pinned: 0.4.x imports
pyvista at module import; 0.2.3 has the same `tetrahedralize(..., vtk_ordering=)` core and no such
dependency). fTetWild shuffles its input triangles from std::random_device; the child process it runs in
preloads `_seeded_random` (a seeded replacement, see its source), so the same shell, settings and `seed`
give the same mesh on every run and thread count, and another seed an independent mesh of the same shape.
fTetWild does not keep input vertices, so the mesh is described only through geometry: boundary nodes
are tagged `outer` / `inner` / `rim` by the shell triangle nearest to the
boundary face they lie on, and the report gives tets, nodes, minimum dihedral angle and the Hausdorff
distance from the meshed outer boundary to the scan.
"""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import meshio
import numpy as np
import scipy.sparse as sp
import trimesh

from worker.engine.errors import InputError
from worker.engine.paths import error_reason
from worker.engine.progress import ProgressCallback, report

from . import tolerances as tol
from .shell import INNER, OUTER, RIM, Shell
from .slits import slit_report


@dataclass
class SkinMesh:
    """A tetrahedral skin with node tags.

    points_mm: (n, 3) float64; tets: (m, 4) int64, positively oriented;
    outer / inner / rim: (n,) bool masks of boundary nodes on the face, on the head, on the walls along
    the boundary loops (a node on an edge between two kinds carries both tags).
    """

    points_mm: np.ndarray
    tets: np.ndarray
    outer: np.ndarray
    inner: np.ndarray
    rim: np.ndarray
    info: dict[str, Any] = field(default_factory=dict)

    @property
    def n_nodes(self) -> int:
        return int(self.points_mm.shape[0])

    @property
    def n_tets(self) -> int:
        return int(self.tets.shape[0])

    def boundary_faces(self) -> np.ndarray:
        return boundary_faces(self.tets)


def boundary_faces(tets: np.ndarray) -> np.ndarray:
    """Faces (k, 3) used by exactly one tet, oriented outward for positively oriented tets."""
    local = np.array([[1, 2, 3], [0, 3, 2], [0, 1, 3], [0, 2, 1]])
    faces = tets[:, local].reshape(-1, 3)
    key = np.sort(faces, axis=1)
    _, inverse, counts = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    return faces[counts[inverse.ravel()] == 1]


def tet_volumes_mm3(points_mm: np.ndarray, tets: np.ndarray) -> np.ndarray:
    """Signed volumes (m,) mm³; positive for positively oriented tets."""
    p = points_mm[tets]
    return np.einsum("ij,ij->i", p[:, 1] - p[:, 0], np.cross(p[:, 2] - p[:, 0], p[:, 3] - p[:, 0])) / 6.0


def min_dihedral_angles_deg(points_mm: np.ndarray, tets: np.ndarray) -> np.ndarray:
    """Smallest interior dihedral angle of each tet (m,) in degrees (70.53° for a regular tet)."""
    p = points_mm[tets]
    local = np.array([[1, 2, 3], [0, 3, 2], [0, 1, 3], [0, 2, 1]])
    normals = []
    for face in local:
        n = np.cross(p[:, face[1]] - p[:, face[0]], p[:, face[2]] - p[:, face[0]])
        normals.append(n / np.maximum(np.linalg.norm(n, axis=1), 1e-300)[:, None])
    smallest = np.full(len(tets), np.pi)
    for i in range(4):
        for j in range(i + 1, 4):
            # Interior dihedral angle = pi - angle between the two outward face normals.
            cosine = np.clip(np.einsum("ij,ij->i", normals[i], normals[j]), -1.0, 1.0)
            smallest = np.minimum(smallest, np.pi - np.arccos(cosine))
    return np.degrees(smallest)


def tetrahedralize_shell(
    shell: Shell,
    target_edge_mm: float,
    *,
    epsilon_rel: float = tol.TETWILD_EPSILON_REL,
    num_opt_iter: int = 20,
    stop_energy: float = 20.0,
    num_threads: int = 0,
    seed: int = 0,
    callback: ProgressCallback | None = None,
) -> SkinMesh:
    """Mesh the shell with fTetWild at `target_edge_mm` and tag the boundary nodes.

    fTetWild runs in a child process inside a private temporary directory (it writes
    `__tracked_surface.stl` into its working directory), with its random draws seeded by `seed`. The
    callback is polled every second and may cancel the run (the child is killed). Returns a SkinMesh
    with `info` holding the wall time, the seed and whether the seeding took effect (`deterministic`).
    """
    check_mesher_settings(target_edge_mm, epsilon_rel, num_opt_iter, seed)
    report(callback, "tetrahedralize", message=f"fTetWild at {target_edge_mm:g} mm edges")
    started = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="facecloning-tetwild-") as work:
        in_path, out_path = Path(work, "in.npz"), Path(work, "out.npz")
        # Only the vertices the shell's faces use: trimmed inner points stay on the Shell (one per face
        # vertex) but are no part of the surface fTetWild must mesh.
        used, faces = np.unique(shell.faces, return_inverse=True)
        np.savez(
            in_path,
            vertices=shell.vertices_mm[used],
            faces=faces.reshape(-1, 3),
            edge_mm=target_edge_mm,
            epsilon_rel=epsilon_rel,
            num_opt_iter=num_opt_iter,
            stop_energy=stop_energy,
            num_threads=num_threads,
        )
        env = dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path), **seeded_random_env(seed))
        process = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "worker.engine.geometry._tetwild_job",
                str(in_path),
                str(out_path),
                str(os.getpid()),
            ],
            cwd=work,
            env=env,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
        )
        try:
            while process.poll() is None:
                time.sleep(1.0)
                report(
                    callback,
                    "tetrahedralize",
                    message="fTetWild running",
                    extra={"elapsed_s": time.perf_counter() - started},
                )
        except BaseException:
            process.kill()
            process.wait()
            raise
        stderr = process.stderr.read().decode(errors="replace") if process.stderr else ""
        if process.returncode != 0 or not out_path.exists():
            raise RuntimeError(f"fTetWild failed (exit {process.returncode}): {stderr.strip()[-500:]}")
        data = np.load(out_path)
        points, tets = data["points"], data["tets"]
        deterministic = bool(data["seeded"])
    wall_s = time.perf_counter() - started
    tets, debris = without_debris(points, tets)
    points, tets = _drop_unused_nodes(points, tets)
    volumes = tet_volumes_mm3(points, tets)
    if np.any(volumes < 0):
        tets = tets.copy()
        tets[volumes < 0] = tets[volumes < 0][:, [0, 2, 1, 3]]
    outer, inner, rim = tag_boundary_nodes(points, tets, shell, target_edge_mm)
    report(callback, "tetrahedralize", message=f"{len(tets)} tets, {len(points)} nodes")
    # fTetWild's envelope is relative to the input's bounding-box diagonal; slits narrower than twice
    # it may be welded by this mesh (slits.py), so the summary says how much of the skin that is.
    used_mm = shell.vertices_mm[used]
    envelope_mm = epsilon_rel * float(np.linalg.norm(used_mm.max(axis=0) - used_mm.min(axis=0)))
    slits = slit_report(used_mm, faces.reshape(-1, 3), envelope_mm)
    return SkinMesh(
        points,
        tets,
        outer,
        inner,
        rim,
        info={
            "tetwild_wall_s": wall_s,
            "target_edge_mm": float(target_edge_mm),
            "epsilon_rel": float(epsilon_rel),
            "seed": int(seed),
            "deterministic": deterministic,
            "debris_tets_dropped": debris,
            **slits,
        },
    )


def seeded_random_library() -> Path | None:
    """Path of the built `_seeded_random` shared library, or None where it was not built."""
    spec = importlib.util.find_spec("worker.engine.geometry._seeded_random")
    return Path(spec.origin) if spec is not None and spec.origin else None


def seeded_random_env(seed: int) -> dict[str, str]:
    """Environment for the fTetWild child: the seeded random_device preloaded (Linux), and its seed."""
    library = seeded_random_library()
    env = {"FACECLONING_TETWILD_SEED": str(int(seed))}
    if library is not None and sys.platform.startswith("linux"):
        env["LD_PRELOAD"] = os.pathsep.join(filter(None, [str(library), os.environ.get("LD_PRELOAD")]))
    return env


def check_mesher_settings(
    target_edge_mm: float, epsilon_rel: float | None = None, num_opt_iter: int | None = None, seed: int = 0
) -> None:
    """Refuse settings fTetWild cannot use, with one InputError naming the first bad one (callers run
    this before they write anything); None: the default, which is valid."""
    if not target_edge_mm > 0:
        raise InputError(f"target_edge_mm must be positive, got {target_edge_mm}")
    if not 0 <= seed < 2**63:
        raise InputError(f"seed must be an integer in [0, 2^63), got {seed}")
    if epsilon_rel is not None and not 0 < epsilon_rel <= 0.1:
        raise InputError(f"epsilon_rel must lie in (0, 0.1], got {epsilon_rel}")
    if num_opt_iter is not None and not 0 <= num_opt_iter <= 1000:
        raise InputError(f"num_opt_iter must lie in 0..1000, got {num_opt_iter}")


# Tets per ideal (regular) tet of the target edge that fill a shell, measured with fTetWild on the demo
# shell (395,373 mm³): 1.26 at 7.5 mm / ε 5e-3, 1.52 at 10 mm / ε 5e-3, 1.32 at 4.2 mm, 2.56 at 7.8 mm,
# 3.99 at 9.5 mm (default ε: the envelope refines near the surface). Never below 1, so the ideal count
# is a lower bound: a mesh it puts over a tet bound would be over it whatever fTetWild does.
REGULAR_TET_VOLUME_PER_EDGE3 = 1.0 / (6.0 * 2.0**0.5)


def fewest_tets(volume_mm3: float, target_edge_mm: float) -> int:
    """A lower bound on the tets fTetWild makes of `volume_mm3` at `target_edge_mm`: the volume over
    a regular tet's of that edge."""
    return int(volume_mm3 / (REGULAR_TET_VOLUME_PER_EDGE3 * target_edge_mm**3))


def check_tet_bound(volume_mm3: float, target_edge_mm: float, max_tets: int | None) -> None:
    """Refuse (InputError), before any meshing, a target edge that must give more than `max_tets`."""
    if max_tets is None:
        return
    fewest = fewest_tets(volume_mm3, target_edge_mm)
    if fewest > max_tets:
        raise InputError(
            f"target_edge_mm {target_edge_mm:g} would mesh the skin ({volume_mm3 / 1000:.0f} cm³) into at "
            f"least {fewest} tetrahedra; at most {max_tets} allowed (a larger target_edge_mm gives fewer)"
        )


def without_debris(points_mm: np.ndarray, tets: np.ndarray) -> tuple[np.ndarray, int]:
    """The tets less the debris fTetWild may leave: groups of tets joined to the skin only along an
    edge or at a point (not through a face) whose volume is below DEBRIS_VOLUME_FRACTION of the whole.

    Measured: one seed of the demo skin at the test settings left a single 0.36 mm³ tet at the lips
    touching the rest along an edge; a skin in two pieces cannot be simulated as one body or cast.
    Returns (kept tets, number dropped); a second piece of real size is kept (and refused downstream).
    """
    local = np.array([[1, 2, 3], [0, 3, 2], [0, 1, 3], [0, 2, 1]])
    _, face_id = np.unique(np.sort(tets[:, local].reshape(-1, 3), axis=1), axis=0, return_inverse=True)
    face_id = face_id.ravel()
    owner = np.repeat(np.arange(len(tets)), 4)
    order = np.argsort(face_id, kind="stable")
    shared = face_id[order][1:] == face_id[order][:-1]
    a, b = owner[order][:-1][shared], owner[order][1:][shared]
    graph = sp.coo_matrix((np.ones(len(a)), (a, b)), shape=(len(tets), len(tets)))
    count, label = sp.csgraph.connected_components(graph, directed=False)
    if count == 1:
        return tets, 0
    volume = np.bincount(label, weights=np.abs(tet_volumes_mm3(points_mm, tets)), minlength=count)
    debris = volume < tol.DEBRIS_VOLUME_FRACTION * volume.sum()
    keep = ~debris[label]
    return tets[keep], int((~keep).sum())


def _drop_unused_nodes(points: np.ndarray, tets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    used = np.unique(tets)
    remap = np.full(len(points), -1, dtype=np.int64)
    remap[used] = np.arange(len(used))
    return points[used], remap[tets]


def tag_boundary_nodes(
    points_mm: np.ndarray, tets: np.ndarray, shell: Shell, target_edge_mm: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Classify boundary faces by the label of the shell triangle nearest to their centroid and tag the
    nodes of each class: returns (outer, inner, rim) boolean masks over the nodes."""
    faces = boundary_faces(tets)
    shell_mesh = trimesh.Trimesh(shell.vertices_mm, shell.faces, process=False)
    centroids = points_mm[faces].mean(axis=1)
    _, _, triangle = trimesh.proximity.closest_point(shell_mesh, centroids)
    labels = shell.labels[triangle]
    masks = []
    for label in (OUTER, INNER, RIM):
        mask = np.zeros(len(points_mm), dtype=bool)
        mask[faces[labels == label].ravel()] = True
        masks.append(mask)
    return masks[0], masks[1], masks[2]


def quality_report(mesh: SkinMesh, scan_vertices_mm: np.ndarray, scan_faces: np.ndarray) -> dict[str, Any]:
    """Mesh figures: tets, nodes, volume, dihedral angles, inverted/degenerate counts, node tag counts and
    the Hausdorff distance between the meshed outer boundary and the scan (both directions, mm)."""
    volumes = tet_volumes_mm3(mesh.points_mm, mesh.tets)
    dihedral = min_dihedral_angles_deg(mesh.points_mm, mesh.tets)
    faces = mesh.boundary_faces()
    outer_faces = faces[np.all(mesh.outer[faces], axis=1)]
    scan = trimesh.Trimesh(scan_vertices_mm, scan_faces, process=False)
    _, mesh_to_scan, _ = trimesh.proximity.closest_point(scan, mesh.points_mm[mesh.outer])
    meshed_outer = trimesh.Trimesh(mesh.points_mm, outer_faces, process=False)
    _, scan_to_mesh, _ = trimesh.proximity.closest_point(meshed_outer, scan_vertices_mm)
    return {
        "tets": mesh.n_tets,
        "nodes": mesh.n_nodes,
        "volume_mm3": float(volumes.sum()),
        "min_dihedral_deg": float(dihedral.min()),
        "dihedral_p01_deg": float(np.percentile(dihedral, 1)),
        "max_dihedral_min_deg": float(dihedral.max()),
        "inverted_tets": int(np.sum(volumes <= 0)),
        "degenerate_tets": int(np.sum(dihedral < tol.DEGENERATE_DIHEDRAL_DEG)),
        "min_tet_volume_mm3": float(volumes.min()),
        "outer_nodes": int(mesh.outer.sum()),
        "inner_nodes": int(mesh.inner.sum()),
        "rim_nodes": int(mesh.rim.sum()),
        "hausdorff_mesh_to_scan_mm": float(mesh_to_scan.max()),
        "hausdorff_scan_to_mesh_mm": float(scan_to_mesh.max()),
        "hausdorff_mm": float(max(mesh_to_scan.max(), scan_to_mesh.max())),
        "mean_scan_to_mesh_mm": float(scan_to_mesh.mean()),
        **{k: v for k, v in mesh.info.items()},
    }


def write_skin_vtu(path: str | Path, mesh: SkinMesh) -> None:
    """Write the tet mesh as VTU with point data `outer`, `inner`, `rim` (uint8 0/1)."""
    meshio.write(
        str(path),
        meshio.Mesh(
            mesh.points_mm,
            [("tetra", mesh.tets)],
            point_data={
                "outer": mesh.outer.astype(np.uint8),
                "inner": mesh.inner.astype(np.uint8),
                "rim": mesh.rim.astype(np.uint8),
            },
        ),
    )


def read_skin_vtu(path: str | Path) -> SkinMesh:
    """Read a tet mesh with node tags `outer`, `inner`, `rim`; raises InputError naming what is missing."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path.name}: file not found")
    try:
        data = meshio.read(str(path))
    except Exception as error:
        raise InputError(f"{path.name}: cannot read tet mesh ({error_reason(error, path)})") from error
    tets = [block.data for block in data.cells if block.type == "tetra"]
    if not tets:
        raise InputError(f"{path.name}: no tetra cells")
    tags = {}
    for name in ("outer", "inner", "rim"):
        if name not in data.point_data:
            raise InputError(f"{path.name}: point data '{name}' (node tag) is missing")
        tags[name] = np.asarray(data.point_data[name]).ravel() > 0
    tets_array = np.concatenate(tets).astype(np.int64)
    points = np.asarray(data.points, dtype=np.float64)
    if np.any(tet_volumes_mm3(points, tets_array) <= 0):
        raise InputError(
            f"{path.name}: {int(np.sum(tet_volumes_mm3(points, tets_array) <= 0))} "
            "inverted or degenerate tets"
        )
    return SkinMesh(points, tets_array, tags["outer"], tags["inner"], tags["rim"])
