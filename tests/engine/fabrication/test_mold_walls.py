"""Walls of the mold around a pocket the front part cannot see into: no fin of the core through the
front part, and what stays thin is where the skin's own gap is."""

from __future__ import annotations

import manifold3d as m3d
import numpy as np
from fabrication_shells import cap_shell

from worker.engine.fabrication import MoldParameters, SkinSurface, build_mold, check_parts
from worker.engine.fabrication.skin import INNER, OUTER, RIM
from worker.engine.fabrication.solids import to_arrays, to_manifold
from worker.engine.fabrication.walls import wall_figures


def _slotted_cap() -> SkinSurface:
    """The cap (outer radius 40 mm, 5 mm thick) with a slot 20 mm long across its pole, 0.6 mm wide at
    the surface and widening 5 degrees each side down to 2.5 mm deep: both walls overhang, so no face
    in it sees the front whole, and the swept patch has a hole 0.6 mm wide there."""
    cap = cap_shell(rings=40, segments=96)
    lean = np.tan(np.radians(5.0))
    top, floor = 41.0, 37.5
    section = m3d.CrossSection(
        [
            [
                (-0.3 - (40 - floor) * lean, floor),
                (0.3 + (40 - floor) * lean, floor),
                (0.3 - (top - 40) * lean, top),
                (-0.3 + (top - 40) * lean, top),
            ]
        ]
    )
    slot = m3d.Manifold.extrude(section, 20.0).rotate([90.0, 0.0, 0.0]).translate([0.0, 10.0, 0.0])
    vertices, faces = to_arrays(to_manifold(cap.vertices_mm, cap.faces) - slot)
    centers = vertices[faces].mean(axis=1)
    radius = np.linalg.norm(centers, axis=1)
    polar = np.degrees(np.arccos(np.clip(centers[:, 2] / radius, -1.0, 1.0)))
    labels = np.full(len(faces), OUTER, dtype=np.int8)
    labels[radius < 36.0] = INNER
    labels[(polar > 59.9) & (radius > 35.01) & (radius < 39.99)] = RIM
    return SkinSurface(vertices, faces, labels)


def test_pocket_the_front_cannot_reach_sends_no_core_fin_through_the_front_part():
    skin = _slotted_cap()
    mold = build_mold(skin, MoldParameters())
    check_parts(mold.parts, mold.cavity, mold.cavity_tags, 1.0)
    cavity = to_arrays(mold.cavity)
    core, front = mold.parts[0], mold.parts[1]
    walls = wall_figures(core.solid, 2.0, skin=cavity)
    # Before: the column over the slot was the core's, a fin 0.6 mm wide up to the block's face
    # (339 mm2 of the core's walls under 2 mm away from any skin gap, the thinnest 8 mm over the skin).
    # Now the front part holds it; the core keeps the slot's insert, as narrow as the slot.
    assert walls["thin_area_mm2"] > 0 and walls["thin_where_skin_gap_mm2"] > 0.9 * walls["thin_area_mm2"]
    assert walls["thin_elsewhere_mm2"] < 2.0  # the insert's ends, where the slot is under 2 mm deep
    assert walls["thinnest_at_mm"][2] < 40.0  # in the slot, not over the skin
    vertices, faces = to_arrays(core.solid)
    assert vertices[:, 2].max() < mold.block.bounding_box()[5] - 1.0  # no core reaches the block's face
    front_walls = wall_figures(front.solid, 2.0, skin=cavity)
    assert front_walls["ok"] and front_walls["min_wall_mm"] > 4.0
    for part in mold.parts[1:]:
        assert part.check["demoldable"] and part.check["undercut_faces"] == 0
        assert len(part.solid.decompose()) == 1
    # Parts and cavity reassemble the block.
    total = sum(part.solid.volume() for part in mold.parts) + mold.voids.volume()
    assert abs(total - mold.block.volume()) < 1e-6 * mold.block.volume()
