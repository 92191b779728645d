"""The assembled parts leave exactly the skin's cavity (a Boolean check); the cast holds the skin's volume."""

from __future__ import annotations

import json

import manifold3d as m3d
import pytest

from worker.engine.fabrication import MoldParameters, build_mold, mold_from_skin
from worker.engine.fabrication.solids import to_arrays
from worker.engine.fabrication.validate import cavity_check


def test_cap_mold_leaves_exactly_the_cavity(cap_skin, tmp_path):
    summary = mold_from_skin(cap_skin, tmp_path, render=False)
    check = json.loads((tmp_path / "mold.json").read_text())["cavity_check"]
    assert check == summary["cavity_check"] and check["ok"]
    cavity_mm3 = summary["cavity_volume_mm3"]
    assert check["symmetric_difference_mm3"] < 1e-9 * cavity_mm3
    assert abs(check["parts_overlap_mm3"]) < 1e-9 * cavity_mm3
    # The cast volume against the skin's own (the closed surface's, by the divergence theorem) to 0.1 %.
    assert check["cast_volume_mm3"] == pytest.approx(cap_skin.volume_mm3(), rel=1e-3)
    assert summary["silicone_ok"] and summary["silicone_vs_skin_relative_error"] < 1e-3


@pytest.fixture(scope="module")
def cap_mold(cap_skin):
    return build_mold(cap_skin, MoldParameters(keys=False))


def test_a_part_with_a_gap_is_caught(cap_mold, cap_skin):
    # A notch cut out of a sector at one of its corners: the Boolean check finds exactly its volume.
    parts = [part.solid for part in cap_mold.parts]
    corner = to_arrays(parts[2])[0][0]
    cube = m3d.Manifold.cube([2.0, 2.0, 2.0], center=True).translate(list(map(float, corner)))
    notch = parts[2] ^ cube
    parts[2] = parts[2] - cube
    check = cavity_check(parts, cap_mold.block, cap_mold.voids, cap_mold.cavity, cap_skin.volume_mm3())
    assert notch.volume() > 0.1 and not check["ok"]
    assert check["symmetric_difference_mm3"] == pytest.approx(notch.volume(), rel=1e-6)


def test_overlapping_parts_are_caught(cap_mold, cap_skin):
    parts = [part.solid for part in cap_mold.parts]
    parts[1] = parts[1] + parts[2]  # the front part given a copy of a sector
    check = cavity_check(parts, cap_mold.block, cap_mold.voids, cap_mold.cavity, cap_skin.volume_mm3())
    assert not check["ok"] and check["parts_overlap_mm3"] > 1.0
    assert check["symmetric_difference_mm3"] < 1e-6  # the union is unchanged: only the overlap shows it
