"""From a bundle to its tagged skin tet mesh: the `facecloning mesh BUNDLE --out DIR` entry point.

The inner surface comes from the bundle's head surface (`skin.inner`: taken vertex-for-vertex when it has
the outer's vertex count, else found by casting each outer vertex's smoothed inward normal onto it), or from
the thickness field (`skin.thickness_mm`: inward offset), or the bundle already holds a mesh
(`skin.mesh`). `mesh_bundle` writes skin.vtu (node tags outer/inner/rim), embedding.npz (the matrix S of
eq. 11 for the outer scan), shell.ply (the closed surface that was meshed) and summary.json.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import numpy as np
import scipy.sparse as sp
import trimesh
from scipy.spatial import cKDTree

from worker.engine.errors import InputError
from worker.engine.geometry import (
    Shell,
    SkinMesh,
    build_shell,
    check_mesher_settings,
    check_tet_bound,
    embed_surface,
    load_surface,
    offset_inward,
    quality_report,
    read_skin_vtu,
    save_surface,
    smoothed_vertex_normals,
    tetrahedralize_shell,
    write_skin_vtu,
)
from worker.engine.geometry.bisection import refine_to_size
from worker.engine.geometry.tetmesh import tag_boundary_nodes
from worker.engine.paths import recorded_path
from worker.engine.progress import ProgressCallback, report

from .format import MIN_LINK_EDGE_MM, Bundle, open_bundle

# How far along the inward normal a head surface is searched for (mm); farther means "no head here".
MAX_HEAD_DEPTH_MM = 80.0
# Away from the links the wanted edge grows by this many mm per mm, up to the target edge.
LINK_EDGE_GRADE = 2.0


def inner_surface_vertices(bundle: Bundle) -> np.ndarray:
    """Inner (head-side) surface vertices (n, 3) mm in the outer's vertex order."""
    outer = bundle.outer
    if bundle.thickness_mm is not None:
        return offset_inward(outer, bundle.thickness_mm)
    if bundle.inner_path is None:
        raise InputError("project.json: skin: the bundle holds only a ready mesh; there is no inner surface")
    head = load_surface(bundle.inner_path)
    if head.n_vertices == outer.n_vertices:
        return head.vertices_mm
    return project_onto_head(outer, head.vertices_mm, head.faces)


def project_onto_head(outer: Any, head_vertices_mm: np.ndarray, head_faces: np.ndarray) -> np.ndarray:
    """Per outer vertex (outer: a Surface) the head-surface point along its smoothed inward normal
    (n, 3) mm; near the rim, where the head may end before the face does, the closest head point."""
    mesh = trimesh.Trimesh(head_vertices_mm, head_faces, process=False)
    inward = -smoothed_vertex_normals(outer.vertices_mm, outer.faces)
    locations, ray_ids, _ = mesh.ray.intersects_location(outer.vertices_mm, inward, multiple_hits=False)
    inner = np.full_like(outer.vertices_mm, np.nan)
    depth = np.einsum("ij,ij->i", locations - outer.vertices_mm[ray_ids], inward[ray_ids])
    good = (depth > 0) & (depth < MAX_HEAD_DEPTH_MM)
    inner[ray_ids[good]] = locations[good]
    missing = np.isnan(inner[:, 0])
    if missing.any():
        closest, _, _ = trimesh.proximity.closest_point(mesh, outer.vertices_mm[missing])
        inner[missing] = closest
    return inner


def bundle_shell(bundle: Bundle) -> Shell:
    """The closed skin shell of a bundle (outer + inner + walls, trimmed and cored where the simple shell
    would cross itself; the same builder for a head surface and for `thickness_mm`)."""
    return build_shell(bundle.outer, inner_surface_vertices(bundle))


def skin_mesh_for(
    bundle: Bundle,
    target_edge_mm: float | None = None,
    callback: ProgressCallback | None = None,
    epsilon_rel: float | None = None,
    num_opt_iter: int | None = None,
    shell: Shell | None = None,
    seed: int = 0,
    link_edge_mm: float | None = None,
) -> SkinMesh:
    """The bundle's tet mesh: read from `skin.mesh`, or meshed now at target_edge_mm (default: the
    bundle's `skin.target_edge_mm`) with fTetWild's envelope epsilon_rel (default: geometry's), from
    `shell` when the caller already built the bundle's shell, then refined at the links to
    link_edge_mm (default: the bundle's `skin.link_edge_mm`; None: not refined). The same inputs and
    `seed` give the same mesh; another seed gives an independent mesh of the same skin."""
    if bundle.skin_kind == "mesh":
        return read_skin_vtu(bundle.mesh_path)
    report(callback, "shell", message="building the skin shell")
    shell = shell or bundle_shell(bundle)
    options: dict[str, Any] = {"seed": seed}
    if epsilon_rel is not None:
        options["epsilon_rel"] = epsilon_rel
    if num_opt_iter is not None:
        options["num_opt_iter"] = num_opt_iter
    mesh = tetrahedralize_shell(shell, target_edge_mm or bundle.target_edge_mm, callback=callback, **options)
    link_edge_mm = link_edge_mm if link_edge_mm is not None else bundle.link_edge_mm
    if link_edge_mm is not None:
        report(callback, "refine", message=f"refining at the links to {link_edge_mm:g} mm edges")
        mesh = refine_at_links(mesh, bundle, shell, link_edge_mm)
    mesh.info.update(
        {
            "shell_crossing_pairs": shell.crossing_pairs,
            "shell_folded_triangles": shell.folded_triangles,
            "shell_triangles": int(len(shell.faces)),
            "shell_trimmed_inner_triangles": shell.trimmed_inner_triangles,
            "shell_cores": shell.cores,
            "thickness_min_mm": float(shell.thickness_mm().min()),
            "thickness_max_mm": float(shell.thickness_mm().max()),
            "thickness_mean_mm": float(shell.thickness_mm().mean()),
        }
    )
    return mesh


def check_link_edge(link_edge_mm: float | None) -> None:
    """InputError unless link_edge_mm is None or a finite number of at least MIN_LINK_EDGE_MM."""
    if link_edge_mm is None:
        return
    if not np.isfinite(link_edge_mm) or link_edge_mm < MIN_LINK_EDGE_MM:
        raise InputError(
            f"link edge {link_edge_mm:g} mm: must be at least {MIN_LINK_EDGE_MM:g} mm "
            "(finer, the refinement at the links would make millions of tets)"
        )


def refine_at_links(mesh: SkinMesh, bundle: Bundle, shell: Shell, link_edge_mm: float) -> SkinMesh:
    """The mesh bisected (geometry/bisection.py) until its edges are at most link_edge_mm at the links'
    regions on the head side (those given as scan vertices; node-id and surface regions are left),
    growing by LINK_EDGE_GRADE mm per mm away from them up to the mesh's own; nodes re-tagged from
    the shell.

    A link holds the nodes that lie under its scan vertices. At a 7.5 mm edge a 9 mm pad held 3-7
    nodes, and the area their faces cover changed from mesh to mesh by 2x: each mesh dragged a
    different patch of skin, the largest difference between two meshes of the same skin after the
    lips'. With the links' outlines resolved, the pad holds the same area on every mesh."""
    inner = inner_surface_vertices(bundle)
    regions = [
        inner[np.asarray(link.region["scan_vertices"])]
        for link in bundle.links
        if "scan_vertices" in link.region
    ]
    if not regions:
        return mesh
    tree = cKDTree(np.concatenate(regions))

    def wanted(centroids_mm: np.ndarray) -> np.ndarray:
        distance, _ = tree.query(centroids_mm)
        return link_edge_mm + LINK_EDGE_GRADE * distance

    points, tets = refine_to_size(mesh.points_mm, mesh.tets, wanted)
    outer, inner_mask, rim = tag_boundary_nodes(points, tets, shell, mesh.info.get("target_edge_mm", 0.0))
    info = dict(mesh.info, link_edge_mm=float(link_edge_mm), tets_before_link_refinement=int(len(mesh.tets)))
    return SkinMesh(points, tets, outer, inner_mask, rim, info=info)


def save_embedding(path: Path, S: sp.csr_matrix) -> None:
    sp.save_npz(path, S.tocsr())


def mesh_bundle(
    bundle_path: str | Path,
    out_dir: str | Path,
    callback: ProgressCallback | None = None,
    target_edge_mm: float | None = None,
    epsilon_rel: float | None = None,
    num_opt_iter: int | None = None,
    seed: int = 0,
    max_tets: int | None = None,
    link_edge_mm: float | None = None,
) -> dict[str, Any]:
    """Mesh a bundle's skin (fTetWild seeded by `seed`: reproducible) and write skin.vtu, embedding.npz,
    shell.ply (with shell_labels.npy: outer / inner / rim per face) and summary.json under out_dir.
    With `max_tets`, a target edge that must give more tets is refused before fTetWild runs, and a
    mesh that came out larger (or a ready skin.mesh that is) before skin.vtu is written.

    Returns the summary: mesh quality (tets, nodes, min dihedral angle, inverted/degenerate tets, Hausdorff
    distance meshed outer boundary ↔ scan), shell figures and the embedding error at rest.
    """
    started = time.perf_counter()
    out = Path(out_dir)
    with open_bundle(bundle_path) as bundle:
        if bundle.skin_kind != "mesh":  # bad settings refused before anything is written
            check_mesher_settings(target_edge_mm or bundle.target_edge_mm, epsilon_rel, num_opt_iter, seed)
            check_link_edge(link_edge_mm)
        shell = None if bundle.skin_kind == "mesh" else bundle_shell(bundle)
        if shell is not None:
            check_tet_bound(shell.enclosed_volume_mm3(), target_edge_mm or bundle.target_edge_mm, max_tets)
        out.mkdir(parents=True, exist_ok=True)
        if shell is not None:
            save_surface(out / "shell.ply", shell.vertices_mm, shell.faces)
            # Outer / inner / rim per shell face: the mold casts the shell itself, whose outer side is
            # the scan at its own resolution (the tet mesh's boundary lies up to a few mm off it).
            np.save(out / "shell_labels.npy", np.asarray(shell.labels, dtype=np.int8))
        mesh = skin_mesh_for(
            bundle,
            target_edge_mm,
            callback,
            epsilon_rel,
            num_opt_iter,
            shell=shell,
            seed=seed,
            link_edge_mm=link_edge_mm,
        )
        if max_tets is not None and len(mesh.tets) > max_tets:
            raise InputError(
                f"the skin mesh has {len(mesh.tets)} tetrahedra; at most {max_tets} allowed "
                "(a larger target_edge_mm gives fewer)"
            )
        report(callback, "quality", message="mesh quality and embedding")
        quality = quality_report(mesh, bundle.outer.vertices_mm, bundle.outer.faces)
        embedding = embed_surface(mesh.points_mm, mesh.tets, bundle.outer.vertices_mm, bundle.outer.faces)
        write_skin_vtu(out / "skin.vtu", mesh)
        save_embedding(out / "embedding.npz", embedding.S)
        summary = {
            "bundle": recorded_path(bundle_path, out),
            "mesh": quality,
            "embedding": embedding.summary(),
            "files": {
                "mesh": "skin.vtu",
                "embedding": "embedding.npz",
                "shell": None if shell is None else "shell.ply",
                "shell_labels": None if shell is None else "shell_labels.npy",
            },
            "wall_s": time.perf_counter() - started,
        }
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    return summary
