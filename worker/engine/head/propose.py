"""The head-layout aid: `facecloning head propose BUNDLE_OR_FACE --expressions ... --actuators N --out DIR`.

From a neutral face and its expressions it proposes where a head should anchor the skin and how each
anchor must move: candidate pads over the moving skin with their rigid motions per expression
(`pads.py`); anchors, each moved along its principal directions, chosen greedily by the mean share of
the expressions' motion they reach and coupled into N actuators (`layout.py`; one actuator may drive
several anchors), with ranges over what the expressions ask. The result is a bundle whose `head`
section is that mechanism (links with their scan-vertex pads, actuators with ranges, calibration
samples generated from it) and whose targets carry the actuation the layout proposes for each
expression, plus `proposal.json` (scores, per-expression reach, every anchor's motion), `anchors.png`
(the anchors and their motions on the face) and `candidates.csv` (every candidate pad's score).

Each actuator is a screw joint: value x principal twist, a rotation about a fixed axis (a lever) or a
straight slide; a link with two actuators moves by the screw of their summed twists. The calibration
samples are that motion without noise; `QuadraticMap` fits a slide exactly and a lever's arc to its
quadratic (a few hundredths of a mm over a 15° swing).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from worker.engine.errors import InputError
from worker.engine.geometry import boundary_loops
from worker.engine.paths import recorded_path
from worker.engine.progress import ProgressCallback, report

from . import tolerances as tol
from .actuators import Actuator
from .layout import Drives, Grouping, Selection, build_drives, group_drives, influence_weights, select_drives
from .mapping import twist_to_pose
from .pads import FaceMotion, Pad, candidate_pads, candidate_seeds, geodesic_distances
from .propose_io import read_face_motion, render_anchors, write_candidates, write_proposed_bundle


@dataclass
class ProposedActuator:
    """One actuator: value in [min, max] (mm: the RMS travel of its most-moved anchor's pad, to first
    order), rest 0; values: (K,) the value each expression asks for; links: names of the anchors it
    drives."""

    name: str
    min: float
    max: float
    values: np.ndarray
    links: list[str]

    def as_actuator(self) -> Actuator:
        return Actuator(self.name, self.min, self.max, 0.0, "mm")


@dataclass
class ProposedLink:
    """One anchor: a pad of scan vertices, the pose origin (its centroid, mm) and, per actuator that
    drives it, the twist (6,) (v mm, ω rad) it moves by per unit: the link's pose is the screw motion of
    the summed twists x values, a lever about a fixed axis or a slide when ω = 0."""

    name: str
    pad: Pad
    twists: dict[str, np.ndarray]

    @property
    def origin_mm(self) -> np.ndarray:
        return self.pad.centroid_mm

    def poses(self, actuations: np.ndarray, names: list[str]) -> np.ndarray:
        """Poses (N, 6) for actuation rows (N, a) over the actuators `names`."""
        twist = np.zeros((len(names), 6))
        for name, value in self.twists.items():
            twist[names.index(name)] = value
        return twist_to_pose(np.atleast_2d(actuations) @ twist)


@dataclass
class Proposal:
    """A proposed layout: links (in the order they were chosen), actuators, the still rim vertices, the
    reach (K,) per expression, the mean reach after each added drive (before coupling) and with every
    drive on its own actuator, every candidate pad; fewer actuators than requested when more would add
    too little."""

    motion: FaceMotion
    links: list[ProposedLink]
    actuators: list[ProposedActuator]
    still_rim: np.ndarray
    reach: np.ndarray
    reach_by_drive: list[float]
    reach_uncoupled: np.ndarray
    candidates: list[Pad]
    requested: int
    pad_radius_mm: float

    @property
    def overall_reach(self) -> float:
        """Share of all the expressions' area-weighted squared motion the layout reaches."""
        energy = np.einsum("n,kni->k", self.motion.vertex_area_mm2, self.motion.displacements_mm**2)
        return float(1.0 - np.sum((1.0 - self.reach) * energy) / max(float(energy.sum()), 1e-300))

    def calibration(
        self, count: int = tol.PROPOSAL_CALIBRATION_SAMPLES, seed: int = 0
    ) -> tuple[np.ndarray, np.ndarray]:
        """Samples of the mechanism: actuations (N, a) — rest, each actuator alone at its limits, then
        uniform random combinations — and poses (N, L, 6)."""
        low = np.array([a.min for a in self.actuators])
        high = np.array([a.max for a in self.actuators])
        rows = [np.zeros(len(low))]
        for k in range(len(low)):
            for value in (low[k], high[k]):
                row = np.zeros(len(low))
                row[k] = value
                rows.append(row)
        rng = np.random.default_rng(seed)
        rows += list(rng.uniform(low, high, size=(max(count - len(rows), 0), len(low))))
        actuations = np.array(rows)
        names = [a.name for a in self.actuators]
        poses = np.stack([link.poses(actuations, names) for link in self.links], axis=1)
        return actuations, poses


def actuator_range(values: np.ndarray, margin: float = tol.RANGE_MARGIN) -> tuple[float, float]:
    """[min, max] covering 0 (rest) and the values (K,), widened by margin x span on the used sides and
    rounded outward to 0.01."""
    low, high = min(0.0, float(values.min())), max(0.0, float(values.max()))
    span = max(high - low, 1e-3)
    low = low - margin * span if low < 0.0 else 0.0
    high = high + margin * span if high > 0.0 or low == 0.0 else 0.0
    return float(np.floor(low * 100.0) / 100.0), float(np.ceil(high * 100.0) / 100.0)


def _mechanism(
    pads: list[Pad], drives: Drives, selection: Selection, grouping: Grouping
) -> tuple[list[ProposedLink], list[ProposedActuator]]:
    """Links (one per chosen pad) and actuators (one per group) of a grouped selection."""
    links: dict[int, ProposedLink] = {}
    for drive in selection.drives:
        pad = int(drives.pad_of[drive])
        links.setdefault(pad, ProposedLink(f"anchor_{len(links) + 1:02d}", pads[pad], {}))
    actuators = []
    for number, group in enumerate(grouping.groups, start=1):
        name = f"act_{number:02d}"
        driven = []
        for position in group:
            drive = selection.drives[position]
            link = links[int(drives.pad_of[drive])]
            twist = (
                grouping.ratio[position]
                * pads[int(drives.pad_of[drive])].directions[drives.direction_of[drive]]
            )
            link.twists[name] = link.twists.get(name, np.zeros(6)) + twist
            driven.append(link.name)
        low, high = actuator_range(grouping.values[number - 1])
        actuators.append(
            ProposedActuator(name, low, high, grouping.values[number - 1], list(dict.fromkeys(driven)))
        )
    return list(links.values()), actuators


def _still_rim(motion: FaceMotion, taken: np.ndarray, band_mm: float) -> np.ndarray:
    """Vertices within band_mm of the outer boundary loop that move less than STILL_MM in every
    expression and belong to no pad."""
    loops = boundary_loops(motion.faces)
    if not loops:
        return np.zeros(0, dtype=np.int64)
    distance = geodesic_distances(motion, loops[0], band_mm).min(axis=0)
    still = np.max(np.linalg.norm(motion.displacements_mm, axis=2), axis=0) < tol.STILL_MM
    rim = (distance <= band_mm) & still
    rim[taken] = False
    return np.flatnonzero(rim)


def propose_layout(
    motion: FaceMotion,
    n_actuators: int,
    callback: ProgressCallback | None = None,
    pad_radius_mm: float = tol.PAD_RADIUS_MM,
) -> Proposal:
    """The layout of n_actuators for a face's motion with pads of pad_radius_mm (see the module
    docstring)."""
    if n_actuators < 1:
        raise InputError(f"--actuators: need at least 1, got {n_actuators}")
    if not 0.0 < pad_radius_mm < tol.MIN_ANCHOR_SPACING_MM / 2.0:
        raise InputError(
            f"--pad-radius: must be in (0, {tol.MIN_ANCHOR_SPACING_MM / 2.0:g}) mm (anchors "
            f"keep {tol.MIN_ANCHOR_SPACING_MM:g} mm apart), got {pad_radius_mm:g}"
        )
    seeds = candidate_seeds(motion, tol.CANDIDATE_SPACING_MM, tol.MOVING_RMS_MM)
    if seeds.size == 0:
        raise InputError(f"the expressions move no vertex by {tol.MOVING_RMS_MM} mm RMS: nothing to drive")
    report(callback, "propose", message=f"{seeds.size} candidate pads")
    reach_mm = pad_radius_mm + 3.0 * tol.INFLUENCE_MM
    distances = geodesic_distances(motion, seeds, reach_mm)
    pads = candidate_pads(motion, distances, seeds, pad_radius_mm)
    drives = build_drives(motion, pads, influence_weights(distances, pad_radius_mm, tol.INFLUENCE_MM))
    report(callback, "propose", message=f"{len(drives.pad_of)} drives; choosing {n_actuators}")
    selection = select_drives(drives, pads, tol.DRIVES_PER_ACTUATOR * n_actuators)
    report(
        callback,
        "propose",
        message=f"{len(selection.drives)} anchor drives; coupling into {n_actuators} actuators",
    )
    grouping = group_drives(drives, selection, n_actuators)
    links, actuators = _mechanism(pads, drives, selection, grouping)
    taken = np.concatenate([link.pad.vertices for link in links])
    still = _still_rim(motion, taken, band_mm=tol.STILL_RIM_BAND_MM)
    return Proposal(
        motion,
        links,
        actuators,
        still,
        grouping.reach,
        list(np.cumsum(selection.gains)),
        selection.reach,
        pads,
        n_actuators,
        pad_radius_mm,
    )


def _link_summary(link: ProposedLink, actuators: dict[str, ProposedActuator]) -> dict[str, Any]:
    motions = []
    for name, twist in link.twists.items():
        actuator = actuators[name]
        motions.append(
            {
                "actuator": name,
                # The twist per actuator unit: the origin's velocity and the rotation.
                "anchor_motion_per_unit_mm": twist[:3].round(5).tolist(),
                "rotation_per_unit_deg": np.degrees(twist[3:]).round(5).tolist(),
                "origin_travel_at_min_max_mm": [
                    twist_to_pose(twist * value)[0, :3].round(3).tolist()
                    for value in (actuator.min, actuator.max)
                ],
            }
        )
    return {
        "name": link.name,
        "origin_mm": link.origin_mm.round(3).tolist(),
        "pad_vertices": int(link.pad.vertices.size),
        "rigid_share": round(link.pad.rigid_share, 5),
        "motions": motions,
    }


def proposal_summary(proposal: Proposal) -> dict[str, Any]:
    """The JSON summary (`proposal.json`): reach per expression and overall, every actuator and anchor."""
    motion = proposal.motion
    area = motion.vertex_area_mm2
    energy = np.einsum("n,kni->k", area, motion.displacements_mm**2)
    by_name = {a.name: a for a in proposal.actuators}
    names = motion.names

    def per_expression(values: np.ndarray, digits: int = 5) -> dict[str, float]:
        return dict(zip(names, np.round(values, digits).tolist(), strict=True))

    return {
        "actuators": [
            {
                "name": a.name,
                "unit": "mm",
                "min": a.min,
                "max": a.max,
                "links": a.links,
                "expression_values": per_expression(a.values, 4),
            }
            for a in proposal.actuators
        ],
        "links": [_link_summary(link, by_name) for link in proposal.links],
        "candidates": len(proposal.candidates),
        "actuators_requested": proposal.requested,
        "reach": {
            "overall": round(proposal.overall_reach, 5),
            "mean": round(float(proposal.reach.mean()), 5),
            "per_expression": per_expression(proposal.reach),
            "uncoupled_per_expression": per_expression(proposal.reach_uncoupled),
            "mean_by_drive_count": [round(float(v), 5) for v in proposal.reach_by_drive],
        },
        "expression_rms_mm": per_expression(np.sqrt(energy / area.sum()), 4),
        "still_rim_vertices": int(proposal.still_rim.size),
        "settings": {
            "pad_radius_mm": proposal.pad_radius_mm,
            "candidate_spacing_mm": tol.CANDIDATE_SPACING_MM,
            "min_anchor_spacing_mm": tol.MIN_ANCHOR_SPACING_MM,
            "influence_mm": tol.INFLUENCE_MM,
            "moving_rms_mm": tol.MOVING_RMS_MM,
            "range_margin": tol.RANGE_MARGIN,
            "drives_per_actuator": tol.DRIVES_PER_ACTUATOR,
        },
    }


def propose_head(
    source: str | Path,
    out_dir: str | Path,
    expressions: list[str] | None = None,
    n_actuators: int = 13,
    callback: ProgressCallback | None = None,
    pad_radius_mm: float = tol.PAD_RADIUS_MM,
) -> dict[str, Any]:
    """The `facecloning head propose` entry point: read the face (a bundle, or a folder with neutral.obj
    and expression OBJs), propose n_actuators, write the bundle, proposal.json and anchors.png under
    out_dir; return the summary. Raises InputError on bad input."""
    out = Path(out_dir)
    with read_face_motion(source, expressions) as (motion, origin):
        if out.resolve() == origin.root.resolve():
            raise InputError(f"--out: {recorded_path(out)} is the input itself; write the proposal elsewhere")
        proposal = propose_layout(motion, n_actuators, callback=callback, pad_radius_mm=pad_radius_mm)
        summary = proposal_summary(proposal)
        out.mkdir(parents=True, exist_ok=True)
        write_proposed_bundle(out, proposal, origin)
    render_anchors(out / "anchors.png", proposal)
    write_candidates(out / "candidates.csv", proposal.candidates, motion.names)
    summary["files"] = {"bundle": "project.json", "picture": "anchors.png", "candidates": "candidates.csv"}
    (out / "proposal.json").write_text(json.dumps(summary, indent=1))
    report(callback, "propose", message=f"reach {summary['reach']['overall']:.3f}")
    return summary
