"""Wall check (walls.py): thin plates are found with their area and thickness, thick parts and corners
pass."""

from __future__ import annotations

import manifold3d as m3d
import numpy as np
import pytest

from worker.engine.fabrication import tolerances
from worker.engine.fabrication.walls import wall_figures


def _prism(outline: list[tuple[float, float]], height: float, refine: int) -> m3d.Manifold:
    """The outline (counter-clockwise, mm) extruded along z, every edge split `refine` times: many small
    faces, some of them right beside each edge."""
    return m3d.Manifold.extrude(m3d.CrossSection([outline]), height).refine(refine)


def test_plate_thinner_than_the_minimum_is_found():
    plate = m3d.Manifold.cube([40.0, 30.0, 1.2]).refine(6)
    walls = wall_figures(plate, 2.0)
    assert not walls["ok"]
    assert walls["min_wall_mm"] == pytest.approx(1.2, abs=1e-6)
    # Both broad faces (2 x 40 x 30 mm2) are thin; the rim faces look across 30 or 40 mm.
    assert walls["thin_area_mm2"] == pytest.approx(2400.0, rel=1e-6)
    assert walls["thinnest_at_mm"][2] in (pytest.approx(0.0, abs=1e-9), pytest.approx(1.2, abs=1e-9))
    assert walls["thin_faces"] > 0 and walls["required_mm"] == 2.0


def test_sampled_probes_estimate_the_thin_area(monkeypatch):
    plate = m3d.Manifold.cube([40.0, 30.0, 1.2]).refine(8)  # 768 faces, 512 of them thin
    monkeypatch.setattr(tolerances, "MAX_WALL_PROBES", 300)
    walls = wall_figures(plate, 2.0)
    assert walls["faces_probed"] == 300 and not walls["ok"]
    assert walls["thin_area_mm2"] == pytest.approx(2400.0, rel=0.15)


def test_thick_block_passes():
    slab = m3d.Manifold.cube([40.0, 30.0, 5.0]).refine(6)
    walls = wall_figures(slab, 2.0)
    assert walls["ok"] and walls["thin_area_mm2"] == 0.0
    assert walls["min_wall_mm"] == pytest.approx(5.0, abs=1e-6)
    cube = m3d.Manifold.cube([30.0, 30.0, 30.0]).refine(6)
    walls = wall_figures(cube, 2.0)
    # Walls are read up to 5 x the minimum; the cube's are thicker than that.
    assert walls["ok"] and walls["min_wall_mm"] is None and walls["measured_to_mm"] == 10.0


def test_corners_are_not_thin_walls(monkeypatch):
    # An L of 10 mm arms (convex and concave right angles) and a block whose edge is 80 degrees: a ray
    # from a face beside that edge leaves through the adjacent face a hair away, a corner, not a wall.
    ell = _prism([(0, 0), (30, 0), (30, 10), (10, 10), (10, 30), (0, 30)], 20.0, 12)
    side = (np.cos(np.radians(100.0)), np.sin(np.radians(100.0)))
    acute = _prism([(0, 0), (20, 0), (20 + 10 * side[0] / side[1], 10), (0, 10)], 20.0, 12)
    for solid in (ell, acute):
        walls = wall_figures(solid, 2.0)
        assert walls["ok"], walls
        assert walls["min_wall_mm"] == pytest.approx(10.0, abs=1e-6)
    # Taking any face turned away as the other side would read the 80 degree edge as a wall.
    monkeypatch.setattr(tolerances, "WALL_OPPOSITE_DEG", 90.0)
    walls = wall_figures(acute, 2.0)
    assert not walls["ok"] and walls["min_wall_mm"] < 2.0


def test_sharp_wedge_is_a_thin_wall():
    # A 30 degree knife edge: near its tip the part is thinner than 2 mm over a strip of about
    # 2 mm / tan(30°) = 3.5 mm on each face.
    tip = (40 * np.cos(np.radians(30.0)), 40 * np.sin(np.radians(30.0)))
    wedge = _prism([(0, 0), (40, 0), tip], 20.0, 16)
    walls = wall_figures(wedge, 2.0)
    assert not walls["ok"] and walls["min_wall_mm"] < 1.0
    assert 0.5 * 2 * 20 * 3.5 < walls["thin_area_mm2"] < 2 * 2 * 20 * 3.5
