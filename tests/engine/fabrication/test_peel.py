"""The core's peel table: a knob on a neck, whose skin must widen from the neck to the knob to come off."""

from __future__ import annotations

import json

import manifold3d as m3d
import numpy as np
import pytest

from worker.engine.fabrication import INNER, OUTER, RIM, MoldParameters, SkinSurface, mold_from_skin
from worker.engine.fabrication.solids import to_arrays

NECK_MM, KNOB_MM = 4.0, 7.0


@pytest.fixture(scope="module")
def knob_skin() -> SkinSurface:
    """A 20 mm slab of skin facing +z with a pocket in its back: a neck (radius 4 mm) opening into a ball
    (radius 7 mm). The core fills the pocket; pulled back out of it, the skin round the neck must widen to
    the ball's equator: an annulus 3 mm wide across the pull, strain 7/4 - 1 = 0.75."""
    slab = m3d.Manifold.cube([60.0, 60.0, 20.0]).translate([-30.0, -30.0, 0.0])
    pocket = m3d.Manifold.cylinder(10.0, NECK_MM, NECK_MM, 96).translate([0.0, 0.0, -1.0]) + (
        m3d.Manifold.sphere(KNOB_MM, 96).translate([0.0, 0.0, 9.0]))
    vertices, faces = to_arrays(slab - pocket)
    tri = vertices[faces]
    front = (tri[:, :, 2] > 20.0 - 1e-9).all(axis=1)
    side = (np.abs(np.abs(tri[:, :, 0]) - 30.0) < 1e-9).all(axis=1) | (
        np.abs(np.abs(tri[:, :, 1]) - 30.0) < 1e-9).all(axis=1)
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


def test_open_lip_bulges():
    from worker.engine.fabrication.peel import _measure

    # A strip 20 mm long and 2 mm wide across the pull: an open lip that bulges 2 mm over 18 mm.
    vertices = np.array([[0, 0, 0], [20, 0, 0], [20, 2, 0], [0, 2, 0]], dtype=float)
    measured = _measure(vertices, np.array([[0, 1, 2], [0, 2, 3]]), np.array([0.0, 0.0, 1.0]))
    width = 2 * 40 / 44  # 2 A / P
    assert not measured["closed_lip"] and measured["depth_mm"] == pytest.approx(width)
    assert measured["strain"] == pytest.approx(np.sqrt(1 + (2 * width / (22 - width)) ** 2) - 1)
