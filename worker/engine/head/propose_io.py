"""Inputs and outputs of the head-layout aid: reading a face and its expressions (a bundle's dense targets,
or a folder of OBJs in correspondence), writing the proposed head as a bundle, and the anchors picture.

A face folder holds `neutral.obj` and one OBJ per expression; an expression is named by its file stem,
with a leading `expr_NN_` dropped (`expr_01_smile.obj` is `smile`). From a bundle the output keeps every
file and setting and replaces the `head` section, the targets' actuations and the frozen design regions;
from a face folder it is a new bundle on a placeholder skull (`PLACEHOLDER_SKIN_MM` deep everywhere: the
aid knows no head surface) with the demo's silicone, both to be replaced by the real ones.
"""

from __future__ import annotations

import contextlib
import copy
import csv
import json
import re
import shutil
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib import colormaps
from matplotlib.cm import ScalarMappable
from matplotlib.colors import Normalize

from worker.engine.bundle.format import PROJECT_FILE, open_bundle, write_calibration
from worker.engine.errors import InputError
from worker.engine.evaluate.render import Panel, draw_panel, view_basis
from worker.engine.geometry import load_surface
from worker.engine.paths import recorded_path

from .mapping import twist_to_pose
from .pads import FaceMotion, Pad

PLACEHOLDER_SKIN_MM = 10.0
PLACEHOLDER_MATERIAL = {"youngs_modulus_pa": 78000.0, "poisson_ratio": 0.47, "density_kg_m3": 1070.0}
EXPRESSION_PREFIX = re.compile(r"^expr_\d+_")


@dataclass
class FaceSource:
    """Where the face came from: root folder, kind ("bundle" | "face"), the bundle's project data (None
    for a face folder), the neutral's file and each chosen expression's file by name."""

    root: Path
    kind: str
    data: dict[str, Any] | None
    neutral_path: Path
    expression_paths: dict[str, Path]


def _choose(available: dict[str, Path], requested: list[str] | None, where: str) -> dict[str, Path]:
    """The requested expressions (all when None), by name; InputError naming an unknown one."""
    if requested is None:
        chosen = list(available)
    else:
        chosen = [name.strip() for name in requested if name.strip()]
        unknown = [name for name in chosen if name not in available]
        if unknown:
            raise InputError(
                f"--expressions: no expression named {', '.join(repr(n) for n in unknown)} in "
                f"{where} (have: {', '.join(available) or 'none'})"
            )
    if not chosen:
        raise InputError(f"--expressions: no expression to propose a head for in {where}")
    return {name: available[name] for name in chosen}


def _motion(neutral: Any, chosen: dict[str, Path], surfaces: dict[str, Any]) -> FaceMotion:
    for name, surface in surfaces.items():
        if surface.n_vertices != neutral.n_vertices:
            raise InputError(
                f"{chosen[name].name}: {surface.n_vertices} vertices, the neutral has "
                f"{neutral.n_vertices}; expressions must be in vertex correspondence"
            )
    displacements = np.array([surfaces[name].vertices_mm - neutral.vertices_mm for name in chosen])
    return FaceMotion(neutral.vertices_mm, neutral.faces, displacements, list(chosen))


@contextlib.contextmanager
def read_face_motion(
    source: str | Path, expressions: list[str] | None
) -> Iterator[tuple[FaceMotion, FaceSource]]:
    """(FaceMotion, FaceSource) of a bundle (folder or .zip; its dense targets) or a face folder, for
    the `with` block (a zipped bundle lives in a temporary folder until it ends)."""
    path = Path(source)
    if not path.exists():
        raise InputError(
            f"{recorded_path(path)}: not found (give a bundle, or a folder with neutral.obj and expressions)"
        )
    if path.is_file() or (path / PROJECT_FILE).is_file():
        with open_bundle(path) as bundle:
            dense = {t.name: t.path for t in bundle.targets if t.dense}
            chosen = _choose(dense, expressions, f"the bundle's dense targets ({path.name})")
            surfaces = {t.name: t.surface for t in bundle.targets if t.name in chosen}
            yield (
                _motion(bundle.outer, chosen, surfaces),
                FaceSource(
                    bundle.root, "bundle", bundle.data, bundle.root / bundle.data["skin"]["outer"], chosen
                ),
            )
        return
    neutral_path = path / "neutral.obj"
    if not neutral_path.is_file():
        raise InputError(
            f"{recorded_path(path)}: neither a bundle (no {PROJECT_FILE}) nor a face folder (no neutral.obj)"
        )
    available = {
        EXPRESSION_PREFIX.sub("", p.stem): p for p in sorted(path.glob("*.obj")) if p != neutral_path
    }
    chosen = _choose(available, expressions, str(path))
    neutral = load_surface(neutral_path)
    surfaces = {name: load_surface(p) for name, p in chosen.items()}
    yield _motion(neutral, chosen, surfaces), FaceSource(path, "face", None, neutral_path, chosen)


def head_section(proposal: Any) -> dict[str, Any]:
    """The bundle's `head` object for a proposal (propose.Proposal)."""
    links: list[dict[str, Any]] = [
        {
            "name": link.name,
            "kind": "moving",
            "origin_mm": link.origin_mm.round(4).tolist(),
            "actuators": list(link.twists),
            "region": {"scan_vertices": link.pad.vertices.tolist()},
        }
        for link in proposal.links
    ]
    if proposal.still_rim.size:
        links.append(
            {
                "name": "still_rim",
                "kind": "static",
                "region": {"scan_vertices": proposal.still_rim.tolist(), "include_rim": True},
            }
        )
    return {
        "actuators": [
            {"name": a.name, "unit": "mm", "min": a.min, "max": a.max, "rest": 0.0}
            for a in proposal.actuators
        ],
        "links": links,
        "calibration": "calibration.csv",
    }


def _actuation(proposal: Any, index: int) -> list[float]:
    """Actuator values (a,) the layout proposes for expression `index`, rounded and inside the ranges."""
    return [float(np.clip(round(float(a.values[index]), 4), a.min, a.max)) for a in proposal.actuators]


def _project_for_face(out: Path, proposal: Any, source: FaceSource) -> dict[str, Any]:
    (out / "expressions").mkdir(parents=True, exist_ok=True)
    shutil.copyfile(source.neutral_path, out / "neutral.obj")
    for licence in source.root.glob("LICEN[CS]E*"):
        shutil.copyfile(licence, out / licence.name)
    targets = []
    for index, (name, path) in enumerate(source.expression_paths.items()):
        shutil.copyfile(path, out / "expressions" / f"{name}.obj")
        targets.append(
            {"name": name, "mesh": f"expressions/{name}.obj", "actuation": _actuation(proposal, index)}
        )
    return {
        "format": 1,
        "units": "mm",
        "name": f"head proposed for {source.root.name}",
        "skin": {"outer": "neutral.obj", "thickness_mm": PLACEHOLDER_SKIN_MM},
        "material": dict(PLACEHOLDER_MATERIAL),
        "head": head_section(proposal),
        "targets": targets,
    }


def _project_for_bundle(out: Path, proposal: Any, source: FaceSource) -> dict[str, Any]:
    old_calibration = source.data["head"].get("calibration")

    def skipped(folder: str, names: list[str]) -> list[str]:
        # The old project and calibration, and `out` itself when it lies inside the bundle.
        return [
            n
            for n in names
            if n in (PROJECT_FILE, old_calibration) or (Path(folder) / n).resolve() == out.resolve()
        ]

    shutil.copytree(source.root, out, dirs_exist_ok=True, ignore=skipped)
    data = copy.deepcopy(source.data)
    data["head"] = head_section(proposal)
    order = list(source.expression_paths)
    for target in data.get("targets", []):
        if target["name"] in order:
            target["actuation"] = _actuation(proposal, order.index(target["name"]))
        else:
            target.pop("actuation", None)  # it was for the old head's actuators
    if "frozen_regions" in data.get("design", {}):
        data["design"]["frozen_regions"] = [link["name"] for link in data["head"]["links"]]
    return data


def write_proposed_bundle(out: Path, proposal: Any, source: FaceSource) -> None:
    """Write the proposal as a bundle in out (project.json, calibration.csv and the face files)."""
    make = _project_for_bundle if source.kind == "bundle" else _project_for_face
    project = make(out, proposal, source)
    actuations, poses = proposal.calibration()
    write_calibration(
        out / "calibration.csv",
        [a.as_actuator() for a in proposal.actuators],
        [link.name for link in proposal.links],
        actuations,
        poses,
    )
    (out / PROJECT_FILE).write_text(json.dumps(project, indent=1))


def write_candidates(path: Path, pads: list[Pad], names: list[str]) -> None:
    """candidates.csv, one row per candidate pad: seed vertex, centroid mm, pad size, RMS motion mm over
    the pad and the expressions, the share of it the pad's rigid fits explain, the shares of its rigid
    motion along its first two principal directions."""
    with path.open("w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(
            [
                "seed_vertex",
                "x_mm",
                "y_mm",
                "z_mm",
                "pad_vertices",
                "motion_rms_mm",
                "rigid_share",
                "direction_1_share",
                "direction_2_share",
            ]
        )
        for pad in pads:
            shares = list(pad.direction_shares) + [0.0] * (2 - len(pad.direction_shares))
            writer.writerow(
                [
                    pad.seed,
                    *np.round(pad.centroid_mm, 3),
                    pad.vertices.size,
                    round(float(np.sqrt(pad.motion_mm2 / pad.area_mm2 / len(names))), 4),
                    round(pad.rigid_share, 5),
                    *np.round(shares[:2], 5),
                ]
            )


VIEWS = {"front": ((0.0, 0.0, 1.0), (0.0, 1.0, 0.0)), "side (from +x)": ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0))}


def _draw_link(
    axis, basis: np.ndarray, pad_mm: np.ndarray, link: Any, number: int, actuators: dict[str, tuple[Any, Any]]
) -> None:
    """One anchor: its pad (coloured by its first actuator), its number, and per actuator an arrow from
    the origin to where it travels at the actuator's larger range end."""
    pad = pad_mm @ basis.T
    first = next(iter(actuators.values()))[0]
    axis.scatter(pad[:, 0], pad[:, 1], s=4, color=first, edgecolors="black", linewidths=0.2, zorder=3)
    origin = link.origin_mm @ basis.T
    for name, (colour, actuator) in actuators.items():
        extent = actuator.max if actuator.max >= -actuator.min else actuator.min
        travel = twist_to_pose(link.twists[name] * extent)[0, :3] @ basis.T
        axis.annotate(
            "",
            xy=(origin[0] + travel[0], origin[1] + travel[1]),
            xytext=(origin[0], origin[1]),
            arrowprops={"arrowstyle": "->", "color": colour, "lw": 1.6},
            zorder=4,
        )
    axis.annotate(
        str(number), (origin[0], origin[1]), xytext=(4, 4), textcoords="offset points", fontsize=7, zorder=5
    )


def render_anchors(path: Path, proposal: Any) -> None:
    """anchors.png: the face shaded by its RMS motion over the expressions; the still rim; each anchor's
    pad and number; per actuator that drives it an arrow of its origin's travel (colour: the actuator,
    listed)."""
    # Here, not at the top: only this picture pays for matplotlib's drawing modules (0.3 s to import).
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D

    motion = proposal.motion
    rms = motion.rms_motion_mm
    vmax = float(max(np.percentile(rms, 99.0), 1e-3))
    figure = Figure(figsize=(11.5, 6.4), dpi=110)
    axes = figure.subplots(1, len(VIEWS), squeeze=False)[0]
    names = [a.name for a in proposal.actuators]
    colours = colormaps["tab20"](np.arange(len(names)) % 20)
    for axis, (title, (direction, up)) in zip(axes, VIEWS.items(), strict=True):
        basis = view_basis(np.asarray(direction), np.asarray(up))
        draw_panel(axis, Panel(motion.neutral_mm, motion.faces, title, rms), basis, 0.0, vmax, "Greys")
        still = motion.neutral_mm[proposal.still_rim] @ basis.T
        axis.scatter(still[:, 0], still[:, 1], s=2, marker="s", color="tab:cyan", zorder=2)
        for number, link in enumerate(proposal.links, start=1):
            _draw_link(
                axis,
                basis,
                motion.neutral_mm[link.pad.vertices],
                link,
                number,
                {
                    name: (colours[names.index(name)], proposal.actuators[names.index(name)])
                    for name in link.twists
                },
            )
    handles = [Line2D([], [], color=c, lw=2, label=n) for n, c in zip(names, colours, strict=True)]
    handles.append(Line2D([], [], color="tab:cyan", marker="s", lw=0, label="still rim"))
    axes[0].legend(handles=handles, loc="lower left", fontsize=6, ncol=2, framealpha=0.8)
    mappable = ScalarMappable(Normalize(0.0, vmax), colormaps["Greys"])
    figure.colorbar(
        mappable, ax=list(axes), fraction=0.03, pad=0.02, label="RMS motion over the expressions (mm)"
    )
    figure.suptitle(
        f"{len(proposal.links)} anchors, {len(proposal.actuators)} actuators (arrows: each "
        f"actuator's travel); reach {proposal.overall_reach:.0%} of "
        f"{len(motion.names)} expressions"
    )
    figure.savefig(path)
