"""The core's peel table and its split: a knob on a neck, whose skin must widen from the neck to the knob
to come off (no straight pull frees a piece of it), and a funnel behind a throat, whose core is cut where
the skin would tear and comes out in two pieces that each slide free of the skin."""

from __future__ import annotations

import json

import manifold3d as m3d
import numpy as np
import pytest
import trimesh

from worker.engine.fabrication import (
    INNER,
    OUTER,
    RIM,
    MoldParameters,
    SkinSurface,
    build_mold,
    mold_from_skin,
)
from worker.engine.fabrication.core_split import seat_pieces, split_core
from worker.engine.fabrication.mold import Mold, MoldPart
from worker.engine.fabrication.solids import to_arrays, to_manifold

NECK_MM, KNOB_MM = 4.0, 7.0


@pytest.fixture(scope="module")
def knob_skin() -> SkinSurface:
    """A 20 mm slab of skin facing +z with a pocket in its back: a neck (radius 4 mm) opening into a ball
    (radius 7 mm). The core fills the pocket; pulled back out of it, the skin round the neck must widen to
    the ball's equator: an annulus 3 mm wide across the pull, strain 7/4 - 1 = 0.75."""
    slab = m3d.Manifold.cube([60.0, 60.0, 20.0]).translate([-30.0, -30.0, 0.0])
    pocket = m3d.Manifold.cylinder(10.0, NECK_MM, NECK_MM, 96).translate([0.0, 0.0, -1.0]) + (
        m3d.Manifold.sphere(KNOB_MM, 96).translate([0.0, 0.0, 9.0])
    )
    vertices, faces = to_arrays(slab - pocket)
    tri = vertices[faces]
    front = (tri[:, :, 2] > 20.0 - 1e-9).all(axis=1)
    side = (np.abs(np.abs(tri[:, :, 0]) - 30.0) < 1e-9).all(axis=1) | (
        np.abs(np.abs(tri[:, :, 1]) - 30.0) < 1e-9
    ).all(axis=1)
    labels = np.where(front, OUTER, np.where(side, RIM, INNER)).astype(np.int8)
    return SkinSurface(vertices, faces, labels)


def test_knob_on_a_neck_needs_the_annulus_strain(knob_skin, tmp_path):
    summary = mold_from_skin(knob_skin, tmp_path, render=False)
    peel = json.loads((tmp_path / "mold.json").read_text())["peel"]
    assert peel == summary["peel"] and len(peel["regions"]) == 1
    region = peel["regions"][0]
    # The analytic figures, to the faceting of 96-gons.
    assert region["depth_mm"] == pytest.approx(KNOB_MM - NECK_MM, rel=1e-2)
    assert region["strain"] == pytest.approx(KNOB_MM / NECK_MM - 1, rel=1e-2)
    assert region["closed_lip"] and region["peels"] and peel["skin_peels_off"]
    assert np.allclose(region["centroid_mm"][:2], 0.0, atol=1e-6)
    assert peel["elongation_at_break"] == 3.0 and peel["allowed_strain"] == 1.5


def test_a_silicone_that_breaks_sooner_does_not_peel(knob_skin, tmp_path):
    summary = mold_from_skin(knob_skin, tmp_path, MoldParameters(elongation_at_break=1.0), render=False)
    peel = summary["peel"]
    assert peel["allowed_strain"] == 0.5 and not peel["regions"][0]["peels"]
    assert not peel["skin_peels_off"] and peel["core_split"] is False
    # A ball behind a narrower neck: no rigid piece of it passes the neck, so the core stays whole and
    # mold.json says why.
    (split,) = peel["splits"]
    assert split["split"] is False and split["pieces"] == [] and "no straight pull" in split["reason"]
    assert split["strain"] == pytest.approx(peel["regions"][0]["strain"]) and split["allowed_strain"] == 0.5
    assert [part["role"] for part in summary["parts"]].count("core_piece") == 0


def test_open_lip_bulges():
    from worker.engine.fabrication.peel import _measure

    # A strip 20 mm long and 2 mm wide across the pull: an open lip that bulges 2 mm over 18 mm.
    vertices = np.array([[0, 0, 0], [20, 0, 0], [20, 2, 0], [0, 2, 0]], dtype=float)
    measured = _measure(vertices, np.array([[0, 1, 2], [0, 2, 3]]), np.array([0.0, 0.0, 1.0]))
    width = 2 * 40 / 44  # 2 A / P
    assert not measured["closed_lip"] and measured["depth_mm"] == pytest.approx(width)
    assert measured["strain"] == pytest.approx(np.sqrt(1 + (2 * width / (22 - width)) ** 2) - 1)


THROAT_MM, FUNNEL_BOTTOM_MM, FUNNEL_TOP_MM = 4.0, 7.0, 7.5  # radii; the funnel widens from z = 10 to 20 mm


def _funnel_skin() -> SkinSurface:
    """The 20 mm slab with a hole through it: a throat (radius 4 mm) from the back to z = 10 mm, then a
    funnel widening from 7 to 7.5 mm to the front face. The core fills the hole; pulled back, the skin
    round the throat must widen to the funnel's mouth: strain 7.5/4 - 1 = 0.875 (a closed lip). Cut at
    the throat, the funnel's ring comes out forwards and the column inside it backwards."""
    slab = m3d.Manifold.cube([60.0, 60.0, 20.0]).translate([-30.0, -30.0, 0.0])
    throat = m3d.Manifold.cylinder(11.0, THROAT_MM, THROAT_MM, 64).translate([0.0, 0.0, -1.0])
    widening = (FUNNEL_TOP_MM - FUNNEL_BOTTOM_MM) / 10.0  # per mm of height
    funnel = m3d.Manifold.cylinder(12.0, FUNNEL_BOTTOM_MM, FUNNEL_BOTTOM_MM + 12.0 * widening, 64).translate(
        [0.0, 0.0, 10.0]
    )
    vertices, faces = to_arrays(slab - throat - funnel)
    tri = vertices[faces]
    front = (tri[:, :, 2] > 20.0 - 1e-9).all(axis=1)
    side = (np.abs(np.abs(tri[:, :, 0]) - 30.0) < 1e-9).all(axis=1) | (
        np.abs(np.abs(tri[:, :, 1]) - 30.0) < 1e-9
    ).all(axis=1)
    labels = np.where(front, OUTER, np.where(side, RIM, INNER)).astype(np.int8)
    return SkinSurface(vertices, faces, labels)


def _slides_free(solid: m3d.Manifold, direction, obstacle: m3d.Manifold, distance_mm: float) -> bool:
    """Whether the solid, moved along `direction` in 0.25 mm steps over `distance_mm`, never enters the
    obstacle (more than the Booleans' rounding): the demolding judged by moving it, not by rays."""
    steps = np.arange(0.25, distance_mm + 0.25, 0.25)
    return all(
        (solid.translate(list(map(float, t * np.asarray(direction)))) ^ obstacle).volume() < 1e-6
        for t in steps
    )


@pytest.fixture(scope="module")
def funnel_molds(tmp_path_factory):
    skin = _funnel_skin()
    out = tmp_path_factory.mktemp("funnel")
    # Elongation 1.0 allows a strain of 0.5: the funnel tears the skin; 3.0 allows 1.5: it peels.
    torn = mold_from_skin(skin, out / "torn", MoldParameters(elongation_at_break=1.0), render=False)
    peeled = mold_from_skin(skin, out / "peeled", MoldParameters(elongation_at_break=3.0), render=False)
    return skin, out, torn, peeled


def test_core_split_where_the_skin_would_tear(funnel_molds):
    _, out, torn, _ = funnel_molds
    assert json.loads((out / "torn" / "mold.json").read_text())["peel"] == torn["peel"]
    (split,) = torn["peel"]["splits"]
    assert split["split"] and split["allowed_strain"] == 0.5
    assert split["strain"] == pytest.approx(FUNNEL_TOP_MM / THROAT_MM - 1, rel=1e-3)
    assert np.allclose(split["region"]["centroid_mm"][:2], 0.0, atol=1e-6)
    pieces = [part for part in torn["parts"] if part["role"] == "core_piece"]
    assert [piece["name"] for piece in pieces] == split["pieces"] == ["core_piece_1"]
    piece = pieces[0]
    assert piece["pieces"] == 1 and piece["watertight"] and piece["demolding"]["demoldable"]
    assert piece["removal_order"] == len(torn["parts"]) - 1  # after the core and the outer parts
    assert np.allclose(piece["pull_direction"], [0.0, 0.0, 1.0], atol=1e-9)  # out of the funnel's mouth
    # The ring meets the core and the front part only along walls parallel to their pulls (the throat's
    # column, the front part's hole): no pin that releases holds it there, and mold.json says so.
    assert split["pinned_to"] == {"core_piece_1": None} and not torn["core_pieces_pinned"]
    # The core keeps no region the skin cannot peel over, and the mold still leaves exactly the cavity.
    assert torn["peel"]["skin_peels_off"] and torn["peel"]["core_split"] and torn["core_pieces_demoldable"]
    assert torn["cavity_check"]["ok"]
    # The piece as a slicer reads its STL: float32 corners merged by position, triangles that collapse to
    # a line or a point there dropped (the cut's strips 1e-4 mm wide on the neighbouring skin faces):
    # closed and manifold.
    mesh = trimesh.load(out / "torn" / "core_piece_1.stl", process=False)
    _, merged = np.unique(np.asarray(mesh.vertices, dtype=np.float32), axis=0, return_inverse=True)
    faces = merged.ravel()[np.asarray(mesh.faces)]
    faces = faces[(faces != np.roll(faces, 1, axis=1)).all(axis=1)]
    edges = np.sort(faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    assert (np.unique(edges, axis=0, return_counts=True)[1] == 2).all()


def test_core_pieces_slide_free(funnel_molds):
    # Judged independently of the rays, by moving the solids: the piece slides out of the skin along its
    # pull, and the core (removed first, the piece still in place) slides back past the piece; what of
    # the skin it still meets is peeled over (its peel table says the skin peels off it).
    skin = funnel_molds[0]
    params = MoldParameters(elongation_at_break=1.0)
    mold = build_mold(skin, params)
    split_core(mold, skin, params)
    core, piece = mold.parts[0].solid, mold.parts[-1].solid
    cavity = to_manifold(skin.vertices_mm, skin.faces)
    assert _slides_free(piece, mold.parts[-1].pull_direction, cavity, 30.0)
    assert _slides_free(core, [0.0, 0.0, -1.0], piece, 30.0)
    # Pulled back whole, the core would run into the skin; the piece, pulled back, into the skin too:
    # the test is not vacuous.
    assert not _slides_free(core + piece, [0.0, 0.0, -1.0], cavity, 30.0)
    assert not _slides_free(piece, [0.0, 0.0, -1.0], cavity, 30.0)


def test_a_core_piece_seats_in_one_place():
    # A piece resting on the core across a plane that faces the core's pull (the core pulls back, -z,
    # first; the piece forwards, +z, last), the cavity beside them: before it is pinned the piece slides
    # sideways over the core; pinned, it runs into the core whichever way it is moved sideways by twice
    # the pin's clearance, while the core still comes off it along -z and it off the core along +z.
    params = MoldParameters()
    core = m3d.Manifold.cube([40.0, 40.0, 20.0]).translate([-20.0, -20.0, -20.0])
    piece = m3d.Manifold.cube([12.0, 12.0, 10.0]).translate([-6.0, -6.0, 0.0])
    cavity = m3d.Manifold.cube([4.0, 4.0, 4.0]).translate([14.0, 14.0, 0.0])
    mold = Mold(
        parts=[
            MoldPart("core", core, np.array([0.0, 0.0, -1.0]), "core", 0),
            MoldPart("core_piece_1", piece, np.array([0.0, 0.0, 1.0]), "core_piece", 1),
        ],
        block=core + piece + cavity,
        cavity=cavity,
        voids=cavity,
        front=np.array([0.0, 0.0, 1.0]),
        up=np.array([0.0, 1.0, 0.0]),
        pour_up=np.array([0.0, 1.0, 0.0]),
        port_mm=np.zeros(3),
        vent_mm=np.zeros(3),
        keys=[],
        cavity_tags={},
    )
    shift = 2 * params.clearance_mm
    sideways = ([1.0, 0.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, -1.0, 0.0])

    def blocked_sideways(solid, other):
        return [(solid.translate([shift * x for x in d]) ^ other).volume() > 1e-3 for d in sideways]

    assert not any(blocked_sideways(piece, core))  # the test is not vacuous
    assert seat_pieces(mold, params) == {"core_piece_1": "core"}
    core, piece = mold.parts[0].solid, mold.parts[1].solid
    assert all(blocked_sideways(piece, core))
    assert _slides_free(core, [0.0, 0.0, -1.0], piece, 20.0)
    assert _slides_free(piece, [0.0, 0.0, 1.0], core, 20.0)
    (key,) = mold.keys
    assert key["parts"] == ["core", "core_piece_1"] and key["radius_mm"] == 3.0
    assert np.allclose(key["center_mm"][2], 0.0) and np.allclose(key["axis"], [0.0, 0.0, -1.0])
    # The pin's clearance is a void of the block, as the other keys' are.
    assert mold.voids.volume() > cavity.volume()


def test_core_not_split_where_the_skin_peels(funnel_molds):
    _, _, _, peeled = funnel_molds
    assert peeled["peel"]["splits"] == [] and not peeled["peel"]["core_split"]
    assert [part["role"] for part in peeled["parts"]] == ["core"] + ["outer"] * 6
    (region,) = peeled["peel"]["regions"]
    assert region["peels"] and region["strain"] == pytest.approx(FUNNEL_TOP_MM / THROAT_MM - 1, rel=1e-3)
