"""An injection mold for the skin: one core against the inner surface, N outer parts, all printable.

Construction (paper Sec. 8: a core resembling the skin's inner surface and six outer parts), in a
frame where z is the front axis f (the area-weighted mean normal of the skin's outer surface) and y
points up:

1. Front region. Every outer or rim triangle that faces +z (by at least the draft) and sees the front
   unobstructed is swept along +z out of the block (one fan per vertex, near-vertical faces peeled off
   its outline), and so is the room over each hole of that patch down to the skin (`_hole_columns`:
   else a fin of core runs from the hole to the block's face); outside that patch's outline the front
   region starts at a shelf plane at the skin's back, except in the column under rim faces that see
   the back. Everything else that is in the block and not skin is the core, pulled back along -z: it
   holds the inner surface, the eye and mouth openings and the shelf on which the outer parts sit.
2. Outer parts. The front region is cut by a cylinder around the front axis and by planes through it:
   inside the cylinder one part pulls along +z; around it N-1 sectors each pull along their bisector
   tilted from z by `side_tilt_deg`. The cylinder is just wide enough that every cavity face outside it
   releases along its sector's direction (the nose, lips and eyes stay in the front part).
3. Channels and keys. The mold is poured with `pour_up` up (`up`, +y, unless set): an injection port from the
   cavity's lowest point down out of the block, a vent from every local high point of the cavity's
   ceiling up (`vents.py`); tapered registration pins across the interfaces that
   face the earlier-removed part's pull direction, with `clearance_mm` around them.
4. Removal order: the core first, then the front part, then the sectors; each moves away from the
   parts still in place. `demolding.py` checks that on the finished solids, per part.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import manifold3d as m3d
import numpy as np
import trimesh

from worker.engine.errors import InputError
from worker.engine.progress import ProgressCallback, report

from . import tolerances
from .skin import INNER, OUTER, RIM, SkinSurface, check_watertight
from .solids import box, cylinder_between, frustum, prism_union, run_id, sweep, to_arrays, to_manifold
from .vents import air_channels
from .visibility import blocked


@dataclass
class MoldParameters:
    """Mold settings; lengths in mm, angles in degrees."""

    parts: int = tolerances.DEFAULT_PARTS
    wall_mm: float = tolerances.WALL_MM
    clearance_mm: float = tolerances.CLEARANCE_MM
    draft_tolerance_deg: float = tolerances.DRAFT_TOLERANCE_DEG
    side_tilt_deg: float = tolerances.SIDE_TILT_DEG
    port_diameter_mm: float = tolerances.PORT_DIAMETER_MM
    vent_diameter_mm: float = tolerances.VENT_DIAMETER_MM
    vent_min_prominence_mm: float = tolerances.VENT_MIN_PROMINENCE_MM
    key_radius_mm: float = tolerances.KEY_RADIUS_MM
    key_length_mm: float = tolerances.KEY_LENGTH_MM
    keys: bool = True
    min_wall_mm: float = tolerances.MIN_WALL_MM  # every part's walls are checked against it (walls.py)
    # The silicone's elongation at break (engineering strain; 3.0 = 300 %): peel.py checks the core's
    # undercuts against it. Examples from the shared tensile tests are in docs/fabrication.md.
    elongation_at_break: float = tolerances.ELONGATION_AT_BREAK
    # Cast the mesher's shell (shell.ply beside an unoptimized tet mesh: its outer side is the scan at
    # the scan's resolution) rather than the tet mesh's boundary, which lies up to a few mm off the scan.
    face_from_scan: bool = True
    front: tuple[float, float, float] | None = None
    up: tuple[float, float, float] = (0.0, 1.0, 0.0)
    # Up as the mold is poured (vents at the high points, the port at the lowest); None: `up` made
    # perpendicular to the front axis (the block standing on its bottom face). The front axis pours
    # face-up (the block on its back).
    pour_up: tuple[float, float, float] | None = None

    def validate(self) -> None:
        if not 1 <= self.parts <= 16:
            raise InputError(f"parts: {self.parts} outer parts requested, need 1 to 16")
        for name in (
            "wall_mm",
            "port_diameter_mm",
            "vent_diameter_mm",
            "key_radius_mm",
            "key_length_mm",
            "elongation_at_break",
            "min_wall_mm",
        ):
            if not getattr(self, name) > 0:
                raise InputError(f"{name} must be positive, got {getattr(self, name)}")
        if self.clearance_mm < 0 or not 0 <= self.draft_tolerance_deg < 45:
            raise InputError("clearance_mm must be >= 0 and draft_tolerance_deg in [0, 45)")
        if not 0 < self.side_tilt_deg < 90:
            raise InputError(f"side_tilt_deg must lie in (0, 90), got {self.side_tilt_deg}")


@dataclass
class MoldPart:
    """One printable part: its solid, pull direction, role ("outer" / "core") and removal order."""

    name: str
    solid: m3d.Manifold
    pull_direction: np.ndarray
    role: str
    order: int
    check: dict[str, Any] = field(default_factory=dict)


@dataclass
class Mold:
    """The parts in removal order, the block they (with the cavity and channels) fill, and the cavity."""

    parts: list[MoldPart]
    block: m3d.Manifold
    cavity: m3d.Manifold
    voids: m3d.Manifold  # cavity + port + vent + key clearances: everything in the block not a part
    front: np.ndarray
    up: np.ndarray
    pour_up: np.ndarray  # up as poured
    port_mm: np.ndarray  # the cavity's lowest point as poured: silicone goes in there
    vent_mm: np.ndarray  # its highest point
    keys: list[dict[str, Any]]
    # Provenance of cavity faces in the parts: the skin's run id, and (run id, base size) of the sweep
    # whose first triangles are copies of skin faces.
    cavity_tags: dict[str, Any]
    # What the construction had to mend on this mesh: stray pieces of outer parts moved to the core,
    # pinched edges opened (see _outer_parts_in_one_piece, _relieve_pinches).
    repairs: dict[str, int] = field(default_factory=dict)
    # One per high point of the cavity as poured (`pour_up` up), highest first (vents.py): point_mm,
    # direction, prominence_mm, surface, opening_mm2, into_cavity_after_mm. `vent_mm` is the first's
    # point; the port's opening onto the cavity, mm².
    vents: list[dict[str, Any]] = field(default_factory=list)
    port_opening_mm2: float = 0.0


def front_axis(skin: SkinSurface) -> np.ndarray:
    """Area-weighted mean outward normal of the outer surface (the way the face looks)."""
    normals, areas = skin.face_normals()
    outer = skin.labels == OUTER
    if not outer.any():
        raise InputError("skin has no outer-surface triangles (node tags missing?)")
    mean = (normals[outer] * areas[outer, None]).sum(axis=0)
    if np.linalg.norm(mean) < 1e-9 * areas[outer].sum():
        raise InputError("skin's outer surface has no dominant direction; give the front axis")
    return mean / np.linalg.norm(mean)


def sector_directions(parts: int, tilt_deg: float) -> list[np.ndarray]:
    """Local-frame pull directions: +z for the front part, then parts-1 sectors starting straight up."""
    tilt = np.radians(tilt_deg)
    directions = [np.array([0.0, 0.0, 1.0])]
    for k in range(parts - 1):
        angle = np.pi / 2 + 2 * np.pi * k / (parts - 1)
        directions.append(
            np.array([np.sin(tilt) * np.cos(angle), np.sin(tilt) * np.sin(angle), np.cos(tilt)])
        )
    return directions


def _sector_of(points_xy: np.ndarray, parts: int) -> np.ndarray:
    """Index 1..parts-1 of the angular sector each local (x, y) point lies in."""
    if parts <= 1:
        return np.zeros(len(points_xy), dtype=int)
    width = 2 * np.pi / (parts - 1)
    angle = np.arctan2(points_xy[:, 1], points_xy[:, 0]) - np.pi / 2 + width / 2
    return 1 + (np.floor(np.mod(angle, 2 * np.pi) / width).astype(int) % (parts - 1))


def build_mold(
    skin: SkinSurface, parameters: MoldParameters | None = None, callback: ProgressCallback | None = None
) -> Mold:
    """Core + outer parts for the skin (see the module docstring for the construction)."""
    params = parameters or MoldParameters()
    params.validate()
    check_watertight(skin)
    front = np.asarray(params.front, dtype=float) if params.front is not None else front_axis(skin)
    front = front / np.linalg.norm(front)
    up = np.asarray(params.up, dtype=float)
    up = up - front * (front @ up)
    if np.linalg.norm(up) < 1e-6:
        raise InputError("mold: the up direction is parallel to the front axis")
    up /= np.linalg.norm(up)
    rotation = np.array([np.cross(up, front), up, front])  # rows: local x, y, z in world coordinates
    origin = skin.vertices_mm[np.unique(skin.faces[skin.labels == OUTER])].mean(axis=0)
    local = SkinSurface((skin.vertices_mm - origin) @ rotation.T, skin.faces, skin.labels)
    report(callback, "mold", message="front region")
    pour_up = up if params.pour_up is None else np.asarray(params.pour_up, dtype=float)
    pour_up = pour_up / np.linalg.norm(pour_up)
    solids, keys, voids, cavity, block, air, directions, cavity_tags = _build_local(
        local, params, rotation @ pour_up
    )
    to_world = np.hstack([rotation.T, origin[:, None]]).tolist()
    repairs = cavity_tags.pop("repairs")
    # In the frame the STL files are written in: a pinch is judged at their float32 positions.
    world, reliefs = _relieve_pinches([solid.transform(to_world) for solid in solids], repairs)
    parts = []
    for k, solid in enumerate(world):
        direction = rotation.T @ (np.array([0.0, 0.0, -1.0]) if k == 0 else directions[k - 1])
        parts.append(
            MoldPart(
                name="core" if k == 0 else ("outer_1_front" if k == 1 else f"outer_{k}"),
                solid=solid,
                pull_direction=direction,
                role="core" if k == 0 else "outer",
                order=k,
            )
        )
    for key in keys:
        key["center_mm"] = (rotation.T @ np.asarray(key["center_mm"]) + origin).tolist()
        key["axis"] = (rotation.T @ np.asarray(key["axis"])).tolist()
    vents = [
        {
            **vent,
            "point_mm": (rotation.T @ vent["point_mm"] + origin).tolist(),
            "direction": (rotation.T @ vent["direction"]).tolist(),
        }
        for vent in air.vents
    ]
    return Mold(
        parts,
        block.transform(to_world),
        cavity.transform(to_world),
        voids.transform(to_world) + reliefs,
        front,
        up,
        pour_up,
        rotation.T @ air.port_mm + origin,
        np.asarray(vents[0]["point_mm"]),
        keys,
        cavity_tags,
        repairs,
        vents,
        air.port_opening_mm2,
    )


def _build_local(skin: SkinSurface, params: MoldParameters, pour_up: np.ndarray):
    """The mold in the local frame (front +z, up +y; `pour_up` the pour's up there); returns solids in
    removal order and the rest."""
    # Its triangles keep their provenance (run id) in every part: that is how checks find cavity faces.
    cavity = to_manifold(skin.vertices_mm, skin.faces, "skin")
    low = skin.vertices_mm.min(axis=0) - params.wall_mm
    high = skin.vertices_mm.max(axis=0) + params.wall_mm
    block = box(low, high)
    reach = 2.0 * float(np.linalg.norm(high - low))
    normals, areas = skin.face_normals()
    centers = skin.vertices_mm[skin.faces].mean(axis=1)
    minimum = np.sin(np.radians(params.draft_tolerance_deg))
    z = np.array([0.0, 0.0, 1.0])
    facing = (normals @ z >= minimum) & (skin.labels != INNER)
    visible = _without_bowties(skin.faces, facing & _unobstructed(skin, normals, facing, z), areas)
    visible = _without_steep_edge(skin.faces, visible, normals @ z, areas, skin.vertices_mm)
    if not visible.any():
        raise InputError("mold: no part of the skin faces its front axis")
    # The sweep's base coincides with the skin, so a Boolean may take a cavity face from either solid;
    # the sweep's base triangles are tagged (face ids below the patch size) so the checks find both.
    front_region, one_piece = _sweep_cell(skin.vertices_mm, skin.faces[visible], z, reach)
    # Prisms (the fallback) carry no such tags; then the cavity faces are the skin's alone.
    base_tag = (run_id(front_region), int(visible.sum())) if one_piece else (None, 0)
    # Shelf: outside the swept patch's outline the outer parts reach down to a plane at the skin's
    # back. The outline is the patch's own border loop (the outer surface's border would leave, over
    # a band of near-vertical faces too steep to sweep, a hair-thin column rising to the block's top),
    # inset by OUTLINE_INSET_MM: a shelf wall on the loop itself would coincide with the front sweep's
    # walls and, below the loop, with the rim carve's, and Booleans over coincident faces leave
    # zero-thickness flaps in the core (manifold3d's symbolic perturbation, elalish/manifold#1430).
    # Inset, the wall cuts the skin's faces transversally and lies inside the front sweep.
    outline = _largest_loop(skin.faces[visible], skin.vertices_mm)
    # A margin below the skin's back: a shelf through its lowest point would pinch the outer region
    # to nothing there, and the core would touch itself (non-manifold once the STL is merged).
    shelf_z = float(skin.vertices_mm[:, 2].min()) - tolerances.SHELF_MARGIN_MM
    shelf = _shelf_sweep(skin.vertices_mm[outline, :2], shelf_z, low - 1.0, high + 1.0, reach)
    # Under the rim (the closing surface at the skin's edge, facing back) the shelf would hold the
    # skin from behind: that column is the core's, swept back from the rim faces that see the back.
    backing = (skin.labels == RIM) & (normals @ z <= -minimum)
    backing = _without_bowties(skin.faces, backing & _unobstructed(skin, normals, backing, -z), areas)
    # Where the patch has holes (the closed mouth, eye slits, pockets beside the nose: skin the front
    # cannot see whole), the column over the hole would be the core's, a fin a fraction of a mm wide
    # running through the front part to the block's face, and the front part thin beside it. The
    # column belongs to the front part down to the skin's upper envelope (it still pulls along +z); the
    # core keeps what lies under the skin or below the hole's border there.
    columns = _hole_columns(skin, visible, outline, reach)
    ahead = front_region + shelf + columns
    if backing.any():
        # Carved from the union: carved from the shelf alone, the carve's walls (where they lie on
        # the shelf's) leave a sheet of no thickness between the shelf and the front sweep.
        ahead = ahead - _sweep_cell(skin.vertices_mm, skin.faces[backing], -z, reach)[0]
    outside = (ahead ^ block) - cavity
    # The core from one subtraction of the union: subtracting the skin and the sweep one after the
    # other leaves zero-thickness sheets where the sweep's base lies on the skin. Pockets the front
    # sweep does not reach (under an overhang that opens sideways, slits between steep faces) stay
    # separate pieces of the core: loose inserts, counted in the core's `pieces`.
    core = block - (ahead + cavity)

    directions = sector_directions(params.parts, params.side_tilt_deg)
    radius = _front_radius(skin, normals, centers, visible, directions, params)
    cylinder = m3d.Manifold.cylinder(reach, radius, radius, 96).translate([0.0, 0.0, low[2] - 1.0])
    solids = [core, outside ^ cylinder]
    ring = outside - cylinder
    for k in range(1, params.parts):
        solids.append(ring ^ _sector_prism(k, params.parts, reach, low[2] - 1.0))
    for k, solid in enumerate(solids):
        if solid.is_empty() or solid.volume() <= 0:
            raise InputError(f"mold: part {k} came out empty; use fewer parts")

    air = air_channels(
        skin.vertices_mm,
        skin.faces,
        skin.labels,
        pour_up,
        block,
        cavity,
        run_id(cavity),
        reach,
        params.port_diameter_mm / 2,
        params.vent_diameter_mm / 2,
        params.vent_min_prominence_mm,
        _parting_planes(params.parts),
        params.min_wall_mm,
    )
    channels = air.solid
    solids = [_without_slivers(solid - channels) for solid in solids]
    repairs = {"stray_pieces_to_core": 0, "pinch_reliefs": 0}
    solids = _outer_parts_in_one_piece(solids, repairs)
    pulls = [-z, *directions]
    keys: list[dict[str, Any]] = []
    clearances = m3d.Manifold()
    if params.keys:
        solids, keys, clearances = _add_keys(solids, pulls, cavity + channels, params)
    # Degenerate debris: where the skin's faces meet a cut at a vertex, a Boolean may leave a fold of
    # zero-area triangles (a pair back to back), an edge of four triangles once an STL reader merges
    # vertices. Simplifying at manifold3d's own precision removes exactly those and moves nothing.
    solids = _outer_parts_in_one_piece([solid.simplify() for solid in solids], repairs)
    voids = cavity + channels + clearances
    cavity_tags = {"cavity": run_id(cavity), "sweep": base_tag, "repairs": repairs}
    return solids, keys, voids, cavity, block, air, directions, cavity_tags


def _outer_parts_in_one_piece(solids: list[m3d.Manifold], repairs: dict[str, int]) -> list[m3d.Manifold]:
    """Each outer part reduced to its largest piece; the strays join the core.

    On some meshes the front region leaves a pocket of itself cut off from the rest (in a nostril,
    between core inserts): a loose piece that cannot be printed and assembled with its part. The core
    is peeled out of the flexible skin, and loose inserts of it are removed with it, so a stray
    belongs there. `solids[0]` is the core.
    """
    solids = list(solids)
    for k in range(1, len(solids)):
        pieces = solids[k].decompose()
        if len(pieces) <= 1:
            continue
        pieces.sort(key=lambda piece: piece.volume(), reverse=True)
        solids[k] = pieces[0]
        solids[0] = solids[0] + m3d.Manifold.compose(pieces[1:])
        repairs["stray_pieces_to_core"] += len(pieces) - 1
    return solids


def pinched_edges(solid: m3d.Manifold) -> np.ndarray:
    """(k, 2, 3) mm: edges not shared by exactly two triangles once the solid is read from an STL.

    A slicer reads float32 positions and merges vertices that coincide; where a part touches itself
    along an edge (two lobes meeting, each manifold on its own) that edge then has four triangles.
    """
    vertices, faces = to_arrays(solid)
    positions, merged = np.unique(vertices.astype(np.float32), axis=0, return_inverse=True)
    merged_faces = merged.ravel()[faces]
    # A sliver whose corners merge at float32 has no area and no edges as a slicer reads it (the
    # spherical cap's parts hold some of ~4e-10 mm² where a cut passes by its regular mesh's vertices);
    # counted, its edges look pinched, and a relief around them only cuts more slivers.
    merged_faces = merged_faces[(merged_faces[:, [0, 1, 2]] != merged_faces[:, [1, 2, 0]]).all(axis=1)]
    edges = np.sort(merged_faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    unique, counts = np.unique(edges, axis=0, return_counts=True)
    return positions[unique[counts != 2]].astype(np.float64)


def _relieve_pinches(
    solids: list[m3d.Manifold], repairs: dict[str, int], only: list[int] | None = None
) -> tuple[list[m3d.Manifold], m3d.Manifold]:
    """Open every pinched edge of every part (or of the parts `only` names) by a thin relief (a void of
    PINCH_RELIEF_MM radius around it, taken from all parts), so each part reads back as a closed
    2-manifold. Returns the parts and the reliefs (voids: the reassembly check counts them; a few
    hundredths of a mm³ each)."""
    radius = tolerances.PINCH_RELIEF_MM
    reliefs = m3d.Manifold()
    judged = range(len(solids)) if only is None else only
    for _ in range(3):  # a relief's own walls could in principle pinch again; measured: one pass
        edges = [edge for k in judged for edge in pinched_edges(solids[k])]
        if not edges:
            break
        for a, b in edges:
            axis = b - a
            length = float(np.linalg.norm(axis))
            if length < 1e-9:
                reliefs = reliefs + m3d.Manifold.sphere(radius, 16).translate(list(map(float, a)))
                continue
            axis /= length
            reliefs = reliefs + cylinder_between(a - radius * axis, b + radius * axis, radius, 12)
        repairs["pinch_reliefs"] += len(edges)
        solids = [solid - reliefs for solid in solids]
    return solids, reliefs


def _unobstructed(
    skin: SkinSurface, normals: np.ndarray, mask: np.ndarray, direction: np.ndarray
) -> np.ndarray:
    """(m,) bool: the whole triangle (centroid and points near its corners) sees out along direction."""
    result = np.zeros(len(skin.faces), dtype=bool)
    rows = np.flatnonzero(mask)
    if len(rows) == 0:
        return result
    tri = skin.vertices_mm[skin.faces[rows]]
    center = tri.mean(axis=1)
    # Centroid, corners and edge midpoints (pulled in a hair): a triangle half under an overhang
    # would put a sliver of mold under it.
    samples = (
        [center]
        + [center + 0.999 * (tri[:, k] - center) for k in range(3)]
        + [center + 0.999 * (0.5 * (tri[:, k] + tri[:, (k + 1) % 3]) - center) for k in range(3)]
    )
    free = np.ones(len(rows), dtype=bool)
    for points in samples:
        free &= ~blocked(
            points + tolerances.RAY_OFFSET_MM * normals[rows],
            direction,
            skin.vertices_mm,
            skin.faces,
            tolerances.RAY_OFFSET_MM,
        )
    result[rows] = free
    return result


def _without_bowties(faces: np.ndarray, mask: np.ndarray, areas: np.ndarray) -> np.ndarray:
    """The patch `mask` less the smaller fans at every vertex where the patch touches itself.

    Visibility is judged per triangle, so two swept fans may meet at a single vertex with unswept
    skin between them. Their sweeps then touch along a line through that vertex, and so do the core
    pieces between them: every solid there is pinched (non-manifold once an STL reader merges
    vertices). Keeping one fan per vertex leaves the line to one front wedge and one core wedge.
    """
    mask = mask.copy()
    for _ in range(100):  # each pass removes triangles; a handful of passes settle any patch
        rows = np.flatnonzero(mask)
        patch = faces[rows]
        directed = patch[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
        undirected = np.sort(directed, axis=1)
        _, inverse, counts = np.unique(undirected, axis=0, return_inverse=True, return_counts=True)
        border = directed[counts[inverse.ravel()] == 1]
        starts, outgoing = np.unique(border[:, 0], return_counts=True)
        pinched = starts[outgoing > 1]
        if len(pinched) == 0:
            return mask
        for vertex in pinched:
            around = rows[(patch == vertex).any(axis=1)]
            fans = _fans_at(faces, around, int(vertex))
            keep = max(fans, key=lambda fan: float(areas[fan].sum()))
            for fan in fans:
                if fan is not keep:
                    mask[fan] = False
    raise InputError("mold: the visible part of the skin could not be made a manifold patch")


def _without_steep_edge(
    faces: np.ndarray, mask: np.ndarray, facing: np.ndarray, areas: np.ndarray, vertices_mm: np.ndarray
) -> np.ndarray:
    """The patch less the near-vertical faces along its outline, peeled until its outline is clear.

    The shelf's wall rises vertically from the patch's outline; a swept face there that is nearly
    vertical meets it (and the front sweep's own wall) in a wedge of a degree or so, and Booleans
    over such wedges leave shards of no thickness. Peeled faces fall to the shelf, whose sector parts
    release them sideways.
    """
    mask = mask.copy()
    steep = facing < np.sin(np.radians(tolerances.OUTLINE_MIN_FACING_DEG))
    for _ in range(1000):  # each pass peels one ring of faces off a steep band
        if not mask.any():
            return mask
        on_outline = np.isin(faces, _largest_loop(faces[mask], vertices_mm)).any(axis=1)
        peel = mask & steep & on_outline
        if not peel.any():
            return mask
        mask = _without_bowties(faces, mask & ~peel, areas)
    raise InputError("mold: could not clear the swept patch's outline of near-vertical faces")


def _fans_at(faces: np.ndarray, around: np.ndarray, vertex: int) -> list[np.ndarray]:
    """Triangles `around` a vertex grouped into fans (joined through edges at that vertex)."""
    group = {int(t): int(t) for t in around}

    def root(t: int) -> int:
        while group[t] != t:
            t = group[t]
        return t

    seen: dict[int, int] = {}
    for t in around:
        for other in faces[t]:
            if other == vertex:
                continue
            if int(other) in seen:
                group[root(int(t))] = root(seen[int(other)])
            else:
                seen[int(other)] = int(t)
    fans: dict[int, list[int]] = {}
    for t in around:
        fans.setdefault(root(int(t)), []).append(int(t))
    return [np.array(fan) for fan in fans.values()]


def _without_slivers(solid: m3d.Manifold) -> m3d.Manifold:
    """Drop zero-volume pieces: where two cutting surfaces coincide with the skin, Booleans may leave
    sheets of no thickness behind (symbolic perturbation keeps them); nothing can be printed there."""
    pieces = solid.decompose()
    if len(pieces) <= 1:
        return solid
    keep = [piece for piece in pieces if piece.volume() > tolerances.SLIVER_VOLUME_MM3]
    return m3d.Manifold.compose(keep) if keep else solid


def _largest_loop(faces: np.ndarray, vertices_mm: np.ndarray) -> np.ndarray:
    """Vertex indices of the patch's border loop enclosing the largest area seen along z."""
    loops = _border_loops(faces, vertices_mm)
    areas = [abs(_signed_area(vertices_mm[loop, :2])) for loop in loops]
    return loops[int(np.argmax(areas))]


def _border_loops(faces: np.ndarray, vertices_mm: np.ndarray) -> list[np.ndarray]:
    """Vertex indices of each of the patch's border loops."""
    directed = faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
    undirected = np.sort(directed, axis=1)
    _, inverse, counts = np.unique(undirected, axis=0, return_inverse=True, return_counts=True)
    border = directed[counts[inverse.ravel()] == 1]
    if len(border) == 0:
        raise InputError("mold: the swept part of the skin has no border")
    following = dict(zip(border[:, 0].tolist(), border[:, 1].tolist(), strict=False))
    loops, seen = [], set()
    for start in following:
        if start in seen:
            continue
        loop, vertex = [], start
        while vertex not in seen and vertex in following:
            seen.add(vertex)
            loop.append(vertex)
            vertex = following[vertex]
        loops.append(np.array(loop))
    return loops


def _hole_columns(skin: SkinSurface, visible: np.ndarray, outline: np.ndarray, reach: float) -> m3d.Manifold:
    """The room above the skin (every point whose ray along +z meets no skin) over each hole of the
    swept patch, above the upper hull of the hole's own border. The hole's outline is grown by
    OUTLINE_INSET_MM so that the column's walls lie inside the front sweep rather than on its walls
    (coincident walls leave flaps of no thickness)."""
    vertices = skin.vertices_mm
    tri = vertices[skin.faces]
    low_xy, high_xy = tri[:, :, :2].min(axis=1), tri[:, :, :2].max(axis=1)
    outline_set = set(outline.tolist())
    columns = []
    for loop in _border_loops(skin.faces[visible], vertices):
        if set(loop.tolist()) == outline_set:
            continue
        loop = loop if _signed_area(vertices[loop, :2]) > 0 else loop[::-1]
        contour = vertices[loop, :2]
        section = m3d.CrossSection([contour]).offset(tolerances.OUTLINE_INSET_MM, m3d.JoinType.Miter)
        if section.area() <= 0:
            continue
        (x0, y0), (x1, y1) = section.bounds()[:2], section.bounds()[2:]
        under = np.flatnonzero(
            (high_xy[:, 0] >= x0) & (low_xy[:, 0] <= x1) & (high_xy[:, 1] >= y0) & (low_xy[:, 1] <= y1)
        )
        floor = float(tri[under, :, 2].min()) - 1.0
        column = m3d.Manifold.extrude(section, reach).translate([0.0, 0.0, floor])
        shadow = prism_union(vertices, skin.faces[under], np.array([0.0, 0.0, -1.0]), reach)
        # Above the upper hull of the hole's border, not down through the skin: where the hole is an
        # opening of it (a mouth open behind the lips) nothing lies under it, and the column would run
        # on through the core to the block's back as a plate as thin as the opening; a bound at the
        # border's lowest vertex still left a blade along the upper lip's underside. Below the hull
        # the core fills the opening.
        ring = vertices[loop]
        below_border = m3d.Manifold.hull_points(np.vstack([ring, ring - [0.0, 0.0, reach]]).tolist())
        columns.append(column - below_border - shadow)
    return m3d.Manifold.batch_boolean(columns, m3d.OpType.Add) if columns else m3d.Manifold()


def _shelf_sweep(
    outline_xy: np.ndarray, z: float, low: np.ndarray, high: np.ndarray, reach: float
) -> m3d.Manifold:
    """Prism along +z, from height z, over the block's rectangle less the outline inset by
    OUTLINE_INSET_MM (the inset may split a narrow outline into several holes)."""
    contour = outline_xy if _signed_area(outline_xy) > 0 else outline_xy[::-1]  # outer contours wind CCW
    hole = m3d.CrossSection([contour]).offset(-tolerances.OUTLINE_INSET_MM, m3d.JoinType.Miter)
    rectangle = m3d.CrossSection.square([high[0] - low[0], high[1] - low[1]]).translate([low[0], low[1]])
    return m3d.Manifold.extrude(rectangle - hole, reach).translate([0.0, 0.0, z])


def _signed_area(contour: np.ndarray) -> float:
    x, y = contour[:, 0], contour[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y))


def _front_radius(
    skin: SkinSurface,
    normals: np.ndarray,
    centers: np.ndarray,
    visible: np.ndarray,
    directions: list[np.ndarray],
    params: MoldParameters,
) -> float:
    """Radius of the front part's cylinder: enclose every cavity face no sector can release."""
    if params.parts == 1:
        return 1e6
    minimum = np.sin(np.radians(params.draft_tolerance_deg))
    sector = _sector_of(centers[:, :2], params.parts)
    failing = np.zeros(len(centers), dtype=bool)
    candidates = visible | ((skin.labels != INNER) & (normals[:, 2] > minimum))
    for k in range(1, params.parts):
        mine = candidates & (sector == k)
        d = directions[k]
        bad = mine & (normals @ d < minimum)
        bad |= mine & ~_unobstructed(skin, normals, mine & ~bad, d)
        failing |= bad
    radial = np.linalg.norm(skin.vertices_mm[skin.faces][:, :, :2], axis=2).max(axis=1)
    # Whole triangles must fall inside: take their farthest corner, plus a little margin.
    return float(max(radial[failing].max() + 2.0 if failing.any() else 0.0, 10.0))


def _sector_prism(k: int, parts: int, length: float, z0: float) -> m3d.Manifold:
    """Prism (along z) over angular sector k of parts-1 sectors, centred on the bisector angle."""
    if parts == 2:
        return m3d.Manifold.cube([4 * length, 4 * length, length]).translate([-2 * length, -2 * length, z0])
    width = 2 * np.pi / (parts - 1)
    middle = np.pi / 2 + width * (k - 1)
    arc = np.linspace(middle - width / 2, middle + width / 2, 17)
    far = 4 * length
    outline = [(0.0, 0.0)] + [(far * np.cos(a), far * np.sin(a)) for a in arc]
    return m3d.Manifold.extrude(m3d.CrossSection([outline]), length).translate([0.0, 0.0, z0])


def _parting_planes(parts: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """The half-planes between neighbouring sectors (`_sector_prism`), through the front axis: (unit
    normal, unit direction away from the axis) each; none with one sector or none."""
    if parts <= 2:
        return []
    width = 2 * np.pi / (parts - 1)
    angles = np.pi / 2 - width / 2 + width * np.arange(parts - 1)
    return [(np.array([-np.sin(a), np.cos(a), 0.0]), np.array([np.cos(a), np.sin(a), 0.0])) for a in angles]


def _sweep_cell(
    vertices: np.ndarray, faces: np.ndarray, direction: np.ndarray, reach: float
) -> tuple[m3d.Manifold, bool]:
    """Sweep of a patch along a direction (and True), or per-triangle prisms (and False) where the
    one-piece sweep is invalid."""
    try:
        cell = sweep(vertices, faces, direction, reach)
        # A valid sweep's volume is the patch's projected area times the reach; a patch that folds
        # over itself along the direction gives an overlapping mesh, and the volume says so.
        tri = vertices[faces]
        projected = float((0.5 * np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]) @ direction).sum())
        if abs(cell.volume() - projected * reach) <= 1e-6 * abs(projected * reach):
            return cell, True
    except InputError:
        pass
    return prism_union(vertices, faces, direction, reach), False


def _add_keys(
    solids: list[m3d.Manifold], directions: list[np.ndarray], keep_out: m3d.Manifold, params: MoldParameters
) -> tuple[list[m3d.Manifold], list[dict[str, Any]], m3d.Manifold]:
    """One tapered pin per pair of touching parts where their interface faces the earlier part's pull.

    The pin's axis is the earlier part's pull direction d and it narrows along d, so when that part
    lifts off along d its hole slides off the pin, which stays in the later part. The hole is the pin
    grown by the clearance (the print tolerance), a void the volume check accounts for. A pin goes
    where the interface is farthest from the cavity and the channels, among points whose pin and hole
    lie wholly inside the two parts.
    """
    keys: list[dict[str, Any]] = []
    clearances = m3d.Manifold()
    radius, length = params.key_radius_mm, params.key_length_mm
    keep_mesh = _mesh_of(keep_out)
    rng = np.random.default_rng(0)
    for i in range(len(solids) - 1):
        direction = directions[i]
        samples = interface_samples(solids[i], direction, keep_mesh, radius + params.clearance_mm, rng)
        if samples is None:
            continue
        for j in range(i + 1, len(solids)):
            placed = place_pin(solids[i], solids[j], samples, direction, radius, length, params.clearance_mm)
            if placed is None:
                continue
            solids[i], solids[j], clearance, center = placed
            clearances = clearances + clearance
            keys.append(
                {
                    "between": [i, j],
                    "center_mm": center.tolist(),
                    "axis": direction.tolist(),
                    "radius_mm": radius,
                    "length_mm": length,
                }
            )
    return solids, keys, clearances


def _mesh_of(solid: m3d.Manifold) -> Any:
    vertices, faces = to_arrays(solid)
    return trimesh.Trimesh(vertices, faces, process=False)


def interface_samples(
    solid: m3d.Manifold, direction: np.ndarray, keep_mesh: Any, reach_mm: float, rng: np.random.Generator
) -> np.ndarray | None:
    """(k, 3) mm: up to 400 points on the faces of `solid` whose outward normal points against
    `direction` (the solid lies on its +d side there), farther than `reach_mm` + 1 mm from
    `keep_mesh` (the cavity and channels); None when no face faces so."""
    vertices, faces = to_arrays(solid)
    tri = vertices[faces]
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area = 0.5 * np.linalg.norm(cross, axis=1)
    unit = cross / np.maximum(2 * area, 1e-300)[:, None]
    facing = (unit @ direction) < -np.cos(np.radians(60.0))
    if not facing.any():
        return None
    weights = area * facing
    picks = rng.choice(len(tri), size=400, p=weights / weights.sum())
    u, v = rng.random((2, len(picks)))
    flip = u + v > 1
    u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
    samples = (
        tri[picks, 0]
        + u[:, None] * (tri[picks, 1] - tri[picks, 0])
        + v[:, None] * (tri[picks, 2] - tri[picks, 0])
    )
    _, clearance_to_cavity, _ = trimesh.proximity.closest_point(keep_mesh, samples)
    return samples[clearance_to_cavity > reach_mm + 1.0]


def place_pin(
    solid_i: m3d.Manifold,
    solid_j: m3d.Manifold,
    samples: np.ndarray,
    direction: np.ndarray,
    radius: float,
    length: float,
    clearance_mm: float,
) -> tuple[m3d.Manifold, m3d.Manifold, m3d.Manifold, np.ndarray] | None:
    """A pin fixed in `solid_j` whose hole is in `solid_i` (removed first, along `direction`), at the
    first of `samples` where both lie wholly inside the two parts and the pin straddles their interface:
    (solid_i with the hole, solid_j with the pin, the clearance void, the pin's centre), or None."""
    tip = max(radius - np.tan(np.radians(tolerances.KEY_DRAFT_DEG)) * length, 0.5 * radius)
    vertices_j, faces_j = to_arrays(solid_j)
    with np.errstate(divide="ignore", invalid="ignore"):  # degenerate slivers in contains()
        part_j = trimesh.Trimesh(vertices_j, faces_j, process=False)
        inside_j = part_j.contains(samples - direction * 0.5) if len(samples) else np.zeros(0, dtype=bool)
    if not inside_j.any():
        return None
    both = solid_i + solid_j
    for center in samples[inside_j][:25]:
        pin = frustum(center, direction, length, radius, tip)
        hole = frustum(
            center, direction, length + 2 * clearance_mm, radius + clearance_mm, tip + clearance_mm
        )
        if (hole - both).volume() > 1e-6 * hole.volume():
            continue
        # The pin must straddle a face of the interface: lower half in part j, upper in part i,
        # or part i would hold on under the pin's shoulder.
        above, below = hole.split_by_plane(list(map(float, direction)), float(center @ direction))
        if (below - solid_j).volume() > 1e-6 * hole.volume() or (
            above - solid_i
        ).volume() > 1e-6 * hole.volume():
            continue
        hole_in_i = hole ^ solid_i
        return solid_i - hole, solid_j + pin, hole_in_i - pin, center
    return None
