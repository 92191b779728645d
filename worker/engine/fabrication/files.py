"""The `facecloning mold` entry point: from a skin tet mesh (result folder, bundle, or file) to STL parts.

`make_mold(source, out_dir, parts)` finds the skin's tetrahedral mesh, takes its boundary as the
watertight skin (`skin.stl`; a refine result's region merged into it first, `refined.py`; with the
scan given, the scan on the face side and that boundary's inner side inside, `scan_face.py`; beside an
unoptimized mesh, the mesher's shell), builds the
mold (`mold.py`), splits the core where the skin would tear peeling off it (`core_split.py`), checks
every part (`demolding.py`) and writes one STL per part and `mold.json`: volumes, the silicone to mix
(ml), each part's pull direction, demoldability and print bounding box, the pour (up, port, one vent
per high point: `vents.py`), the core's peel table and splits (`peel.py`), and the checks (parts +
cavity + channels reassemble the block; the parts leave exactly the cavity and every channel is open,
`validate.py`; the cast holds the skin's volume).

Node tags: the skin mesh's point data names them, either as arrays `outer` / `inner` (non-zero =
member) or one integer array `tag` / `node_tag` (0 outer, 1 inner, 2 rim); a folder may instead hold
`skin_tags.json` ({"outer": [ids], "inner": [ids]}).
"""

from __future__ import annotations

import json
import tempfile
import zipfile
from pathlib import Path
from typing import Any

import meshio
import numpy as np
import trimesh

from worker.engine.bundle import mesh_bundle
from worker.engine.bundle.format import open_bundle
from worker.engine.bundle.meshing import inner_surface_vertices
from worker.engine.errors import InputError
from worker.engine.evaluate.render import Marker, Panel, render_panels
from worker.engine.geometry import Surface, load_surface
from worker.engine.paths import error_reason, recorded_path
from worker.engine.progress import ProgressCallback, report

from . import tolerances
from .core_split import split_core
from .demolding import check_parts
from .mold import MoldParameters, build_mold
from .peel import core_skin_faces, peel_table
from .refined import merge_refined_region
from .scan_face import scan_face_skin
from .skin import SkinSurface, check_watertight, skin_surface_from_tets, tet_volumes_mm3, write_stl
from .solids import to_arrays
from .validate import cavity_check, channel_length_mm, channel_open
from .walls import wall_figures

MESH_SUFFIXES = (".vtu", ".vtk", ".msh", ".mesh", ".xdmf", ".med", ".inp")
# What `facecloning refine` writes: the optimized local skin and a copy of the coarse one it refines.
REFINED_MESH, COARSE_MESH = "refined_skin.vtu", "coarse_skin.vtu"


def make_mold(
    source: str | Path,
    out_dir: str | Path,
    parts: int = tolerances.DEFAULT_PARTS,
    callback: ProgressCallback | None = None,
    parameters: MoldParameters | None = None,
    refined: str | Path | None = None,
    scan: str | Path | None = None,
) -> dict[str, Any]:
    """Mold for the skin in `source`; writes skin.stl, one STL per part and mold.json; returns the summary.

    A `facecloning refine` result (`refined`: its folder or refined_skin.vtu) is merged into the skin
    first (refined.py); a refine folder given as `source` is merged into the coarse skin it holds.
    `scan` (the bundle the skin was designed from, or the neutral face scan as a surface file) puts the
    scan on the face side of the cavity at its own resolution, the skin's (optimized, refined) inner
    side inside (scan_face.py); without it an optimize or refine result casts its tet boundary.
    """
    params = parameters or MoldParameters()
    params.parts = parts
    params.validate()
    source, refined_path = _mold_source(Path(source), refined)
    # mold.json names the skin mesh by its name: wherever it was read from (the caller's folder, a
    # zip extracted to scratch, a mesh made here) is no path a reader of the results can open.
    mesh_path, (points, tets, tags), shell = _read_skin(source, params, refined_path, callback)
    report(callback, "mold", message=f"skin mesh {mesh_path.name}: {len(tets)} tets")
    skin_volume = float(np.abs(tet_volumes_mm3(points, tets)).sum())
    with_scan = scan is not None and params.face_from_scan
    if shell is not None and not with_scan:
        # The designed skin itself: the scan on the face side; the tets approximate it (their volume is
        # reported beside the shell's). Their boundary is not needed (nor must it be a manifold).
        return mold_from_skin(
            shell,
            out_dir,
            params,
            skin_volume_mm3=shell.volume_mm3(),
            callback=callback,
            source=mesh_path.name,
            face_side="scan",
            tet_volume_mm3=skin_volume,
        )
    skin = skin_surface_from_tets(points, tets, tags)
    refined_figures = None
    if refined_path is not None:
        region = skin_surface_from_tets(*_read_tet_mesh(refined_path, refined_path.parent))
        skin, figures = merge_refined_region(skin, region)
        refined_figures = {"source": refined_path.name, **figures}
        report(
            callback,
            "mold",
            message=f"refined region merged: {figures['vertices_moved']} inner vertices "
            f"moved, up to {figures['max_offset_mm']:.2f} mm",
        )
    designed = "optim" in mesh_path.name.lower() or refined_path is not None
    common = {
        "callback": callback,
        "source": mesh_path.name,
        "tet_volume_mm3": skin_volume,
        "refined": refined_figures,
    }
    if with_scan:
        # The scan on the face side, the designed skin's inner side inside (scan_face.py): the cast
        # skin's own volume is the silicone's reference, the tets' beside it.
        report(callback, "mold", message="the scan on the face side, the designed inner side inside")
        face, head = _scan_surface(Path(scan))
        cast, figures = scan_face_skin(face, skin, head)
        side = (
            "scan, refined region merged"
            if refined_path is not None
            else ("scan, optimized inner side" if designed else "scan, tet mesh's inner side")
        )
        return mold_from_skin(
            cast,
            out_dir,
            params,
            skin_volume_mm3=cast.volume_mm3(),
            face_side=side,
            scan_face={"source": Path(scan).name, **figures},
            **common,
        )
    if refined_path is not None:
        return mold_from_skin(
            skin,
            out_dir,
            params,
            skin_volume_mm3=skin.volume_mm3(),
            face_side="skin surface, refined region merged",
            **common,
        )
    return mold_from_skin(skin, out_dir, params, skin_volume_mm3=skin_volume, **common)


def _mold_source(source: Path, refined: str | Path | None) -> tuple[Path, Path | None]:
    """The skin to cast and the refined region to merge into it: a refine folder given as the source
    holds the coarse skin its region belongs to, and molds on its own."""
    if not source.exists():
        raise InputError(f"mold source {recorded_path(source)}: no such file or folder")
    refined_path = _refined_mesh(Path(refined)) if refined is not None else None
    if refined_path is None and source.is_dir() and (source / REFINED_MESH).is_file():
        refined_path = source / REFINED_MESH
        if not (source / COARSE_MESH).is_file():
            raise InputError(
                f"{source.name}: a refine result without {COARSE_MESH}; give the optimize "
                f"result folder as the source and this folder with --refined"
            )
        source = source / COARSE_MESH
    return source, refined_path


def _read_skin(source: Path, params: MoldParameters, refined_path: Path | None, callback):
    """(mesh path, (points, tets, tags), the mesher's shell or None) of a mesh file, a result or bundle
    folder, or a zip bundle; a bundle without a mesh is meshed first, with its meshing settings."""
    with tempfile.TemporaryDirectory() as scratch:
        if source.is_file() and source.suffix.lower() == ".zip":
            try:
                with zipfile.ZipFile(source) as archive:
                    archive.extractall(scratch)
            except zipfile.BadZipFile:
                raise InputError(f"mold source {source.name}: not a readable zip bundle") from None
            source_dir: Path | None = Path(scratch)
        else:
            source_dir = source if source.is_dir() else None
        mesh_path = _find_skin_mesh(source_dir) if source_dir is not None else source
        if mesh_path is None and source_dir is not None and _bundle_root(source_dir) is not None:
            report(callback, "mold", message="meshing the bundle's skin")
            mesh_bundle(_bundle_root(source_dir), Path(scratch) / "mesh")
            mesh_path = Path(scratch) / "mesh" / "skin.vtu"
        if mesh_path is None:
            raise InputError(
                f"mold source {recorded_path(source)}: no tetrahedral skin mesh "
                f"({', '.join(MESH_SUFFIXES)}) and no project.json to mesh one from"
            )
        arrays = _read_tet_mesh(mesh_path, source_dir)
        shell = _scan_shell(mesh_path) if params.face_from_scan and refined_path is None else None
    return mesh_path, arrays, shell


def _scan_surface(path: Path) -> tuple[Surface, np.ndarray | None]:
    """The neutral face scan and the head under each of its vertices ((n, 3) mm, as the mesher took it;
    None without one): a bundle's outer surface and inner side (a folder or zip with project.json), or a
    surface file (OBJ, PLY, STL, OFF) read in its vertex order and no head."""
    if path.is_dir() or path.suffix.lower() == ".zip":
        with open_bundle(path) as bundle:
            scan = Surface(np.array(bundle.outer.vertices_mm, dtype=float), np.array(bundle.outer.faces))
            has_head = bundle.thickness_mm is not None or bundle.inner_path is not None
            return scan, inner_surface_vertices(bundle) if has_head else None
    return load_surface(path), None


def _scan_shell(mesh_path: Path) -> SkinSurface | None:
    """The mesher's shell beside an unoptimized tet mesh (shell.ply + shell_labels.npy), else None.

    Its outer side is the scan, vertex for vertex; an optimized skin's inner side is not the shell's.
    """
    folder = mesh_path.parent
    if (
        "optim" in mesh_path.name.lower()
        or not (folder / "shell.ply").is_file()
        or not (folder / "shell_labels.npy").is_file()
    ):
        return None

    mesh = trimesh.load(folder / "shell.ply", process=False)
    labels = np.load(folder / "shell_labels.npy")
    if len(labels) != len(mesh.faces):
        raise InputError(
            f"{folder.name}: shell_labels.npy has {len(labels)} labels for {len(mesh.faces)} shell faces"
        )
    return SkinSurface(
        np.asarray(mesh.vertices, dtype=float), np.asarray(mesh.faces, dtype=np.int64), labels.astype(np.int8)
    )


def mold_from_skin(
    skin: SkinSurface,
    out_dir: str | Path,
    parameters: MoldParameters | None = None,
    skin_volume_mm3: float | None = None,
    callback: ProgressCallback | None = None,
    source: str = "",
    render: bool = True,
    face_side: str = "skin surface",
    tet_volume_mm3: float | None = None,
    refined: dict[str, Any] | None = None,
    scan_face: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Build, check and write the mold of a closed labelled skin surface (see `make_mold`).

    source: the skin's name as mold.json records it (a file name, not a path). With `render`, also
    `mold.png`: the parts pulled apart along their directions (exploded view).
    """
    params = parameters or MoldParameters()
    check_watertight(skin)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    write_stl(out / "skin.stl", skin.vertices_mm, skin.faces)
    mold = build_mold(skin, params, callback=callback)
    report(callback, "mold", message="splitting the core where the skin does not peel off")
    splits = split_core(mold, skin, params)
    report(callback, "mold", message="checking demolding")
    check_parts(mold.parts, mold.cavity, mold.cavity_tags, params.draft_tolerance_deg)
    report(callback, "mold", message=f"checking every wall against {params.min_wall_mm:g} mm")
    part_rows = _write_parts(mold, out, params)
    reference = skin_volume_mm3 if skin_volume_mm3 is not None else skin.volume_mm3()
    summary = {
        "source": source,
        # "scan": the mesher's shell (the scan on the face side, at its resolution); "scan, optimized
        # inner side" / "scan, refined region merged": the scan given with the designed inner side
        # (scan_face.py); "skin surface": the tet mesh's boundary or the surface given.
        "face_side": face_side,
        "tet_mesh_volume_mm3": tet_volume_mm3,
        # The refine result merged into the skin (refined.py), its figures; None when there was none.
        "refined_region": refined,
        # The scan cast on the face side of a designed skin (scan_face.py), its figures; None otherwise.
        "scan_face": scan_face,
        "parts": part_rows,
        "n_outer_parts": params.parts,
        **_volume_figures(mold, part_rows, reference),
        "all_parts_watertight": all(row["watertight"] for row in part_rows),
        # No wall of any part under parameters.min_wall_mm (walls.py); each part's figures in its `walls`.
        "all_walls_ok": all(row["walls"]["ok"] for row in part_rows),
        # Every wall under the minimum lies where the skin's own gap is narrower than it.
        "walls_thin_only_at_skin_gaps": all(row["walls"]["ok_but_skin_gaps"] for row in part_rows),
        "walls_thin_where_skin_gap_mm2": sum(row["walls"]["thin_where_skin_gap_mm2"] for row in part_rows),
        "outer_parts_demoldable": all(
            row["demolding"]["demoldable"] for row in part_rows if row["role"] == "outer"
        ),
        "core_pieces_demoldable": all(
            row["demolding"]["demoldable"] for row in part_rows if row["role"] == "core_piece"
        ),
        # Every core piece has a registration pin (core_split.seat_pieces; peel.splits[].pinned_to).
        "core_pieces_pinned": all(
            target is not None
            for split in splits
            if split["split"]
            for target in split.get("pinned_to", {}).values()
        ),
        "core_note": "the skin is flexible and is peeled off the core; the core's undercuts are where "
        "it stretches (see `peel`); where it would stretch past the silicone's limit the core "
        "is split (`peel.splits`) and the pieces (role core_piece) come out last, rigidly",
        "peel": _core_peel(mold, skin, params, splits),
        **_air_figures(mold, skin),
        "front_axis": [float(x) for x in mold.front],
        "up": [float(x) for x in mold.up],
        "keys": mold.keys,
        "repairs": mold.repairs,
        "parameters": {k: v for k, v in vars(params).items()},
        "skin_file": "skin.stl",
    }
    if render:
        render_exploded(out / "mold.png", mold)
        summary["picture"] = "mold.png"
    (out / "mold.json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary


def _write_parts(mold: Any, out: Path, params: MoldParameters) -> list[dict[str, Any]]:
    """Each part's STL, and its row: volume, pull, pieces, demolding check, walls."""
    rows = []
    skin_arrays = to_arrays(mold.cavity)  # in the parts' frame: where the skin's own gap makes walls thin
    for index, part in enumerate(mold.parts):
        vertices, faces = to_arrays(part.solid)
        file_name = f"{part.name}.stl"
        write_stl(out / file_name, vertices, faces)
        rows.append(
            {
                "name": part.name,
                "role": part.role,
                "removal_order": part.order,
                "pull_direction": [float(x) for x in part.pull_direction],
                "volume_mm3": float(part.solid.volume()),
                "watertight": _is_watertight(vertices, faces),
                "manifold_status": part.solid.status().name,
                "pieces": len(part.solid.decompose()),
                "bounding_box_mm": _bounding_box(vertices),
                "demolding": part.check,
                "walls": wall_figures(part.solid, params.min_wall_mm, seed=index, skin=skin_arrays),
                "file": file_name,
            }
        )
    return rows


def _core_peel(mold: Any, skin: SkinSurface, params: MoldParameters, splits: list[dict[str, Any]]) -> dict:
    """The peel table of the core as it is cast: a region cut off with a piece is no longer on it."""
    core = mold.parts[0]
    peel = peel_table(
        skin.vertices_mm,
        skin.faces,
        core_skin_faces(core.solid, mold.cavity_tags["cavity"], len(skin.faces), skin.face_normals()[1]),
        core.pull_direction,
        params.elongation_at_break,
        params.draft_tolerance_deg,
    )
    peel["core_split"] = any(split["split"] for split in splits)
    peel["splits"] = splits
    return peel


def _volume_figures(mold: Any, part_rows: list[dict[str, Any]], reference_mm3: float) -> dict[str, Any]:
    """The block, parts, cavity and silicone volumes, their checks, and the boolean cavity check."""
    block_volume = float(mold.block.volume())
    parts_volume = sum(row["volume_mm3"] for row in part_rows)
    voids_volume = float(mold.voids.volume())
    cavity_volume = float(mold.cavity.volume())
    # The silicone the mold takes is what the parts leave of the block, less the channels and key gaps.
    channels_and_gaps = voids_volume - cavity_volume
    silicone_mm3 = block_volume - parts_volume - channels_and_gaps
    reassembly_error = abs(parts_volume + voids_volume - block_volume) / block_volume
    silicone_error = abs(silicone_mm3 - reference_mm3) / reference_mm3
    return {
        "block_volume_mm3": block_volume,
        "parts_volume_mm3": parts_volume,
        "cavity_volume_mm3": cavity_volume,
        "channels_and_key_gaps_volume_mm3": channels_and_gaps,
        "reassembly_relative_error": reassembly_error,
        "reassembly_ok": reassembly_error <= tolerances.VOLUME_RELATIVE_TOLERANCE,
        "skin_volume_mm3": reference_mm3,
        "silicone_volume_ml": silicone_mm3 / 1000.0,
        "silicone_vs_skin_relative_error": silicone_error,
        "silicone_ok": silicone_error <= tolerances.SILICONE_RELATIVE_TOLERANCE,
        "cavity_check": cavity_check(
            [part.solid for part in mold.parts], mold.block, mold.voids, mold.cavity, reference_mm3
        ),
    }


def _air_figures(mold: Any, skin: SkinSurface) -> dict[str, Any]:
    """The pour, the injection port and the vents, each channel checked open on the finished parts."""
    solids = [part.solid for part in mold.parts]
    port_channel = channel_open(solids, mold.block, mold.port_mm, -mold.pour_up, None)
    vents = [
        {
            **_json_vent(vent),
            "channel": channel_open(
                solids,
                mold.block,
                np.asarray(vent["point_mm"]),
                np.asarray(vent["direction"]),
                vent["into_cavity_after_mm"],
            ),
        }
        for vent in mold.vents
    ]
    return {
        "pour": _pour(mold),
        "injection_port_mm": [float(x) for x in mold.port_mm],
        "injection_port_opening_mm2": float(mold.port_opening_mm2),
        # Above the cavity's lowest point where the port was moved onto a parting plane (vents.py).
        "injection_port_above_lowest_mm": float(
            mold.port_mm @ mold.pour_up - (skin.vertices_mm @ mold.pour_up).min()
        ),
        "injection_port_channel": port_channel,
        "vent_mm": [float(x) for x in mold.vent_mm],
        "vents": vents,
        # Every channel opens onto the cavity and its axis runs free of the parts to the outside (or, for
        # a vent that ends in the cavity above, to there): validate.channel_open on the finished parts.
        "air_channels_open": bool(
            port_channel["open"]
            and mold.port_opening_mm2 > 0
            and all(vent["channel"]["open"] and vent["opening_mm2"] > 0 for vent in vents)
        ),
    }


def render_exploded(path: Path, mold: Any) -> Path:
    """PNG of the parts, each moved out along its pull direction, coloured by part (front-left view),
    and the cavity as poured, from the side and from the front, with the port, the vents (each with its
    channel's axis to where it leaves the block) and the keys."""
    size = float(np.linalg.norm(np.subtract(*np.reshape(mold.block.bounding_box(), (2, 3))[::-1])))
    vertices, faces, values, offset = [], [], [], 0
    for index, part in enumerate(mold.parts):
        v, f = to_arrays(part.solid)
        vertices.append(v + 0.35 * size * np.asarray(part.pull_direction))
        faces.append(f + offset)
        values.append(np.full(len(v), index + 0.5))
        offset += len(v)
    view = tuple(float(x) for x in mold.front + 0.8 * np.cross(mold.up, mold.front) + 0.5 * mold.up)
    panels = [
        Panel(
            np.vstack(vertices),
            np.vstack(faces),
            "mold parts, pulled apart (core: blue)",
            np.concatenate(values),
            view_direction=view,
            up=tuple(float(x) for x in mold.up),
        )
    ]
    cavity_vertices, cavity_faces = to_arrays(mold.cavity)
    markers = [
        Marker(
            np.array([mold.port_mm]),
            "injection port (lowest point) and its channel",
            "tab:blue",
            "v",
            segments_mm=_channel_axis(mold.block, mold.port_mm, -mold.pour_up, None)[None],
        ),
        Marker(
            np.array([vent["point_mm"] for vent in mold.vents]),
            f"vents ({len(mold.vents)}: high points) and their channels",
            "red",
            "^",
            segments_mm=np.array(
                [
                    _channel_axis(
                        mold.block, vent["point_mm"], vent["direction"], vent["into_cavity_after_mm"]
                    )
                    for vent in mold.vents
                ]
            ),
        ),
    ]
    if mold.keys:
        markers.append(
            Marker(
                np.array([key["center_mm"] for key in mold.keys]),
                f"registration keys ({len(mold.keys)})",
                "tab:green",
                "s",
            )
        )
    # Seen across the pour's up (it points up on screen), from the side and from the front or, poured
    # face-up, from below the chin.
    standing = abs(float(mold.front @ mold.pour_up)) < 0.9
    across = mold.front if standing else -mold.up
    side = np.cross(mold.pour_up, across)
    for title, direction in (
        (f"cavity as poured (up {_fmt3(mold.pour_up)} is up), side", side),
        ("cavity as poured, " + ("front" if standing else "from the chin"), across),
    ):
        panels.append(
            Panel(
                cavity_vertices,
                cavity_faces,
                title,
                markers=markers,
                view_direction=tuple(float(x) for x in direction),
            )
        )
    return render_panels(
        path,
        panels,
        up=tuple(float(x) for x in mold.pour_up),
        vmin_mm=0.0,
        vmax_mm=10.0,
        colormap="tab10",
        colorbar_label="part",
        panel_size_in=6.0,
    )


def _channel_axis(block: Any, point: Any, direction: Any, length_mm: float | None) -> np.ndarray:
    """(2, 3) mm: a channel's axis from its cavity point to its end (validate.channel_length_mm)."""
    point, direction = np.asarray(point, dtype=float), np.asarray(direction, dtype=float)
    return np.array([point, point + channel_length_mm(block, point, direction, length_mm) * direction])


def _fmt3(vector: np.ndarray) -> str:
    return "(" + ", ".join(f"{x:+.2f}" for x in vector) + ")"


def _pour(mold: Any) -> dict[str, Any]:
    return {
        "up": [float(x) for x in mold.pour_up],
        "note": "stand the assembled mold with `up` pointing up (unless set, the mold's up: +y made "
        "perpendicular to the front axis, the block on its bottom face), inject at the port "
        "(the cavity's lowest point) until silicone rises in every vent",
    }


def _json_vent(vent: dict[str, Any]) -> dict[str, Any]:
    return {
        "point_mm": [float(x) for x in vent["point_mm"]],
        "direction": [float(x) for x in vent["direction"]],
        "prominence_mm": float(vent["prominence_mm"]),
        "surface": vent["surface"],
        "opening_mm2": float(vent["opening_mm2"]),
        "into_cavity_after_mm": None
        if vent["into_cavity_after_mm"] is None
        else float(vent["into_cavity_after_mm"]),
    }


def _is_watertight(vertices: np.ndarray, faces: np.ndarray) -> bool:
    """Closed and manifold as a slicer sees the STL: after merging vertices that share a position."""
    merged = trimesh.Trimesh(vertices, faces, process=True)
    try:
        check_watertight(
            SkinSurface(
                np.asarray(merged.vertices),
                np.asarray(merged.faces),
                np.zeros(len(merged.faces), dtype=np.int8),
            ),
            "part",
        )
    except InputError:
        return False
    return True


def _bounding_box(vertices: np.ndarray) -> dict[str, list[float]]:
    low, high = vertices.min(axis=0), vertices.max(axis=0)
    return {"min": low.tolist(), "max": high.tolist(), "size": (high - low).tolist()}


def _refined_mesh(path: Path) -> Path:
    """The refined local skin of a refine result folder, or the mesh file given."""
    mesh = path / REFINED_MESH if path.is_dir() else path
    if not mesh.is_file():
        raise InputError(
            f"refined region {path.name}: no such file"
            if not path.is_dir()
            else f"refined region {path.name}: no {REFINED_MESH} (not a refine result folder)"
        )
    return mesh


def _bundle_root(folder: Path) -> Path | None:
    """The folder holding project.json (the bundle itself, or its one top folder in a zip)."""
    if (folder / "project.json").is_file():
        return folder
    inner = [p for p in folder.iterdir() if p.is_dir()]
    if len(inner) == 1 and (inner[0] / "project.json").is_file():
        return inner[0]
    return None


def _find_skin_mesh(folder: Path) -> Path | None:
    """The skin tet mesh in a result folder or bundle: prefer 'optimized', then 'skin' in the name."""
    candidates = [p for p in sorted(folder.rglob("*")) if p.is_file() and p.suffix.lower() in MESH_SUFFIXES]
    if not candidates:
        return None

    def rank(path: Path) -> tuple[int, int, str]:
        name = path.name.lower()
        return ("optim" not in name, "skin" not in name, str(path))

    return min(candidates, key=rank)


def _read_tet_mesh(path: Path, folder: Path | None) -> tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]:
    try:
        mesh = meshio.read(path)
    except Exception as error:  # meshio raises many types for unreadable files
        raise InputError(f"skin mesh {path.name}: cannot read ({error_reason(error, path)})") from None
    tets = [block.data for block in mesh.cells if block.type == "tetra"]
    if not tets:
        raise InputError(f"skin mesh {path.name}: contains no tetrahedra")
    points = np.asarray(mesh.points, dtype=float)[:, :3]
    tags: dict[str, np.ndarray] = {}
    data = mesh.point_data
    for name in ("outer", "inner"):
        if name in data:
            tags[name] = np.flatnonzero(np.asarray(data[name]).ravel() != 0)
    for name in ("tag", "node_tag", "tags"):
        if not tags and name in data:
            values = np.asarray(data[name]).ravel()
            tags = {"outer": np.flatnonzero(values == 0), "inner": np.flatnonzero(values == 1)}
    tag_file = folder / "skin_tags.json" if folder is not None else path.with_name("skin_tags.json")
    if not tags and tag_file.is_file():
        loaded = json.loads(tag_file.read_text())
        tags = {name: np.asarray(loaded.get(name, []), dtype=np.int64) for name in ("outer", "inner")}
    return points, np.vstack(tets).astype(np.int64), tags
