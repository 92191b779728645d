"""Splitting the core where the skin cannot be peeled off it: rigid pieces cut at the failing undercuts.

The core is pulled out of the cast skin while the skin stretches over its undercuts (peel.py). Where an
undercut region needs more strain than the silicone's elongation at break allows, the core material
in front of that region is cut off as a piece of its own that comes out rigidly along a direction of
its own, after the outer parts are off (it is then held by the skin alone):

1. Directions: the region's mean outward skin normal (it points into the core there), then rings tilted
   from it by `CORE_SPLIT_TILTS_DEG`, each at `CORE_SPLIT_AZIMUTHS` azimuths. Along a direction d the
   piece can take the region's faces that face d (by more than the draft tolerance) and see out along it
   (no skin ahead of them); the directions are tried by the share of the region's area they take.
2. The piece: the core within those faces swept along d (the sweep's base sunk `CORE_SPLIT_SINK_MM`
   into the skin along the normals, so that it cuts the core's faces across instead of lying on them);
   each connected
   piece of that which holds faces of the region is a part. The column over faces that see out along d
   holds no skin, so the piece's only cavity faces are those: it has no undercut by construction.
3. The test, the one the outer parts pass (`demolding.py`): no cavity face of the piece opposes its
   pull and its rays along the pull hit neither the skin nor the pieces removed after it; and no part
   removed before it (the core, the outer parts, earlier pieces) has a ray that hits it.

The peel is judged again on the core that is left: a curved region may need a second cut for the part a
first one left. Each piece then gets a registration pin (`seat_pieces`), so that it seats in one place
when the mold is assembled. A region no direction frees stays on the core and is reported (`split:
false`, with the reason): it needs a silicone that stretches further.
"""

from __future__ import annotations

from typing import Any

import manifold3d as m3d
import numpy as np

from . import tolerances
from .demolding import check_parts, rays_blocked_by
from .mold import (
    Mold,
    MoldParameters,
    MoldPart,
    _mesh_of,
    _relieve_pinches,
    _sweep_cell,
    _unobstructed,
    _without_bowties,
    _without_slivers,
    interface_samples,
    pinched_edges,
    place_pin,
)
from .peel import core_skin_faces, judged_regions
from .skin import SkinSurface, vertex_normals


def split_core(mold: Mold, skin: SkinSurface, params: MoldParameters) -> list[dict[str, Any]]:
    """Cut pieces off the core until the skin peels over every undercut region left on it, or no
    straight pull frees more (module docstring).

    Changes `mold.parts` (the core less the pieces; the pieces appended, removed last) and `mold.voids`
    (pinch reliefs of the cuts); returns one record per cut (the region's figures when it was cut, the
    limit, the pieces' names and pull direction, the share of the region they took) and one per region
    left that does not peel (`split: false` and the reason).
    """
    allowed = params.elongation_at_break / tolerances.PEEL_SAFETY_FACTOR
    normals, areas = skin.face_normals()
    reach = 2.0 * float(np.linalg.norm(np.subtract(*np.reshape(mold.block.bounding_box(), (2, 3))[::-1])))
    records: list[dict[str, Any]] = []
    core_clean = None  # whether the core read back closed before the first cut
    given_up: list[np.ndarray] = []  # regions (face rows) no direction frees any of
    for _ in range(tolerances.CORE_SPLIT_MAX_PIECES):
        failing = [
            (region, rows)
            for region, rows in _regions_on_core(mold, skin, params)
            if not region["peels"] and not any(np.array_equal(rows, seen) for seen in given_up)
        ]
        if not failing:
            break
        region, rows = failing[0]
        found = _free_piece(mold, skin, rows, normals, areas, reach, params)
        if found is None:
            given_up.append(rows)
            continue
        direction, pieces, rest, share = found
        if core_clean is None:
            core_clean = len(pinched_edges(mold.parts[0].solid)) == 0
        mold.parts[0].solid = rest
        names = []
        for piece in pieces:
            name = f"core_piece_{sum(part.role == 'core_piece' for part in mold.parts) + 1}"
            mold.parts.append(
                MoldPart(
                    name=name, solid=piece, pull_direction=direction, role="core_piece", order=len(mold.parts)
                )
            )
            names.append(name)
        records.append(
            {
                **_record(region, allowed),
                "split": True,
                "pieces": names,
                "pull_direction": direction.tolist(),
                "share_of_region": share,
            }
        )
    for region, _ in _regions_on_core(mold, skin, params):
        if not region["peels"]:
            records.append(
                {
                    **_record(region, allowed),
                    "split": False,
                    "pieces": [],
                    "reason": "no straight pull frees a piece of the core there that leaves every "
                    "other part free (a pocket the skin closes round it)",
                }
            )
    if any(record["split"] for record in records):
        # The pieces' edges, and the core's where it was clean before the cuts: pinches left on it when
        # the mold was built (a skin that crosses itself) were relieved as far as they can be, and
        # relieving them again cuts it up (291 pieces on a test face that crosses itself).
        judged = [
            k for k, part in enumerate(mold.parts) if part.role == "core_piece" or (k == 0 and core_clean)
        ]
        solids, reliefs = _relieve_pinches([part.solid for part in mold.parts], mold.repairs, judged)
        for part, solid in zip(mold.parts, solids, strict=True):
            part.solid = solid
        mold.voids = mold.voids + reliefs
        if params.keys:
            pinned = seat_pieces(mold, params)
            for record in records:
                if record["split"]:
                    record["pinned_to"] = {name: pinned[name] for name in record["pieces"]}
    return records


def seat_pieces(mold: Mold, params: MoldParameters) -> dict[str, str | None]:
    """One registration pin per core piece, so that it seats in one place: across its interface with
    the core, else with the first outer part it touches whose interface faces that part's pull (the
    pin's axis is that part's pull, it is fixed in the piece, removed after it, and the hole slides off
    it: `mold.place_pin`). Pieces are small, so the pin is the largest of `CORE_PIECE_KEY_RADII_MM`
    (length twice the radius) that fits wholly inside both.

    Adds the pins to the parts, their clearances to `mold.voids` and their records to `mold.keys`;
    returns each piece's name -> the part it is pinned to (None: no pin fits: where every interface with
    the parts removed before it runs along their pulls, as round the funnel's ring of the peel test, a
    pin that releases cannot stop it sliding along them; it sits in its seat and is held there by hand
    or a clamp until the silicone sets).
    """
    keep_mesh = _mesh_of(mold.voids)
    rng = np.random.default_rng(1)
    pinned: dict[str, str | None] = {}
    for j, piece in enumerate(mold.parts):
        if piece.role != "core_piece":
            continue
        pinned[piece.name] = None
        order = [i for i, part in enumerate(mold.parts) if part.role == "core"] + [
            i for i, part in enumerate(mold.parts) if part.role == "outer"
        ]
        for i in order:
            if not _touching(mold.parts[i].solid, piece.solid):
                continue
            direction = np.asarray(mold.parts[i].pull_direction, dtype=float)
            placed = None
            for radius in tolerances.CORE_PIECE_KEY_RADII_MM:
                # Sampled on the piece's faces that face the part (the part lies on their +d side), not
                # over the whole part's: the interface is a small share of the core's surface.
                samples = interface_samples(
                    piece.solid, -direction, keep_mesh, radius + params.clearance_mm, rng
                )
                if samples is not None and len(samples):
                    placed = place_pin(
                        mold.parts[i].solid,
                        piece.solid,
                        samples,
                        direction,
                        radius,
                        2.0 * radius,
                        params.clearance_mm,
                    )
                if placed is not None:
                    break
            if placed is None:
                continue
            mold.parts[i].solid, piece.solid, clearance, center = placed
            mold.voids = mold.voids + clearance
            mold.keys.append(
                {
                    "between": [i, j],
                    "center_mm": center.tolist(),
                    "axis": direction.tolist(),
                    "radius_mm": radius,
                    "length_mm": 2.0 * radius,
                    "parts": [mold.parts[i].name, piece.name],
                }
            )
            pinned[piece.name] = mold.parts[i].name
            break
    return pinned


def _touching(a: m3d.Manifold, b: m3d.Manifold) -> bool:
    """Whether two solids cut from one block share surface (their bounding boxes grown by 0.1 mm meet
    and they lie within 0.1 mm of each other)."""
    return a.min_gap(b, 0.1) < 0.1


def _regions_on_core(
    mold: Mold, skin: SkinSurface, params: MoldParameters
) -> list[tuple[dict[str, Any], np.ndarray]]:
    core = mold.parts[0]
    on_core = core_skin_faces(core.solid, mold.cavity_tags["cavity"], len(skin.faces), skin.face_normals()[1])
    return judged_regions(
        skin.vertices_mm,
        skin.faces,
        on_core,
        core.pull_direction,
        params.elongation_at_break,
        params.draft_tolerance_deg,
    )[0]


def _record(region: dict[str, Any], allowed: float) -> dict[str, Any]:
    return {
        "region": {
            key: region[key] for key in ("centroid_mm", "area_mm2", "depth_mm", "closed_lip", "faces")
        },
        "strain": region["strain"],
        "allowed_strain": allowed,
    }


def _directions(mean_normal: np.ndarray) -> list[np.ndarray]:
    """The region's mean normal, then rings tilted from it (least tilt first)."""
    helper = np.array([1.0, 0.0, 0.0]) if abs(mean_normal[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    a = np.cross(mean_normal, helper)
    a /= np.linalg.norm(a)
    b = np.cross(mean_normal, a)
    directions = [mean_normal]
    for tilt in np.radians(tolerances.CORE_SPLIT_TILTS_DEG):
        for azimuth in np.linspace(0.0, 2 * np.pi, tolerances.CORE_SPLIT_AZIMUTHS, endpoint=False):
            directions.append(
                np.cos(tilt) * mean_normal + np.sin(tilt) * (np.cos(azimuth) * a + np.sin(azimuth) * b)
            )
    return directions


def _free_piece(
    mold: Mold,
    skin: SkinSurface,
    rows: np.ndarray,
    normals: np.ndarray,
    areas: np.ndarray,
    reach: float,
    params: MoldParameters,
) -> tuple[np.ndarray, list[m3d.Manifold], m3d.Manifold, float] | None:
    """(direction, pieces, the core less them, the share of the region's area they take) for the
    direction whose piece takes the most of the region and comes out, or None.

    Along a direction d the piece is cut from the region's faces that face d and see out along it
    (nothing of the skin ahead of them): the column over them holds core and no skin, so the piece's
    only cavity faces are those. A curved region may need several pieces, cut one after the other.
    """
    core = mold.parts[0].solid
    mean = (normals[rows] * areas[rows, None]).sum(axis=0)
    if np.linalg.norm(mean) < 1e-12:
        return None
    minimum = np.sin(np.radians(params.draft_tolerance_deg))
    in_region = np.zeros(len(skin.faces), dtype=bool)
    in_region[rows] = True
    options = []
    for direction in _directions(mean / np.linalg.norm(mean)):
        facing = in_region & (normals @ direction > minimum)
        patch = _without_bowties(skin.faces, facing & _unobstructed(skin, normals, facing, direction), areas)
        if patch.any():
            options.append((float(areas[patch].sum() / areas[rows].sum()), direction, patch))
    options.sort(key=lambda option: -option[0])  # stable: the least tilted first among equals
    # The sweep's base sunk into the skin along the vertex normals: sunk along d, its walls would slide
    # down the skin's faces that are parallel to d at the region's edge (a throat's wall) and lie on them.
    sunk = skin.vertices_mm - tolerances.CORE_SPLIT_SINK_MM * vertex_normals(skin.vertices_mm, skin.faces)
    for share, direction, patch in options:
        cell, _ = _sweep_cell(sunk, skin.faces[patch], direction, reach)
        pieces = [
            piece
            for piece in (core ^ cell).decompose()
            if piece.volume() > tolerances.SLIVER_VOLUME_MM3
            and _holds_faces(piece, mold.cavity_tags["cavity"], patch)
        ]
        if not pieces:
            continue
        rest = _without_slivers(core - m3d.Manifold.compose(pieces))
        if rest.is_empty():
            continue
        if _removable(mold, pieces, rest, direction, params):
            return direction, pieces, rest, share
    return None


def _holds_faces(piece: m3d.Manifold, cavity_id: int, in_region: np.ndarray) -> bool:
    """Whether the piece carries (parts of) skin faces of the region, by provenance."""
    mesh = piece.to_mesh64()
    run_index = np.asarray(mesh.run_index).astype(np.int64) // 3
    face_id = np.asarray(mesh.face_id).astype(np.int64)
    for run, original in enumerate(np.asarray(mesh.run_original_id)):
        if original == cavity_id and in_region[face_id[run_index[run] : run_index[run + 1]]].any():
            return True
    return False


def _removable(
    mold: Mold, pieces: list[m3d.Manifold], rest: m3d.Manifold, direction: np.ndarray, params: MoldParameters
) -> bool:
    """The pieces pass the outer parts' demolding test, removed last, and block no part removed before."""
    for k, piece in enumerate(pieces):
        part = MoldPart(name="candidate", solid=piece, pull_direction=direction, role="core_piece", order=0)
        later = [
            MoldPart(name="later", solid=other, pull_direction=direction, role="core_piece", order=0)
            for other in pieces[k + 1 :]
        ]
        if not check_parts([part, *later], mold.cavity, mold.cavity_tags, params.draft_tolerance_deg)[0][
            "demoldable"
        ]:
            return False
    together = m3d.Manifold.compose(pieces)
    # The core's body (its largest piece) is pulled back with the piece still in place: a ray of it that
    # meets the skin first is where the skin is peeled over it, one that meets the piece first is stopped.
    # Its loose inserts in front of the skin (pockets the front sweep does not reach) are lifted out by
    # hand with the pieces cut from them, not pulled back through the skin, and are not judged.
    body = max(rest.decompose(), key=lambda solid: solid.volume())
    core = MoldPart(
        name="core", solid=body, pull_direction=mold.parts[0].pull_direction, role="core", order=0
    )
    # Seeded as `check_parts` seeds each part's sample of rays: the same rays.
    return rays_blocked_by(core, together, mold.cavity_tags, already=mold.cavity, seed=0) == 0 and all(
        rays_blocked_by(part, together, mold.cavity_tags, seed=k) == 0
        for k, part in enumerate(mold.parts[1:], start=1)
    )


__all__ = ["split_core"]
