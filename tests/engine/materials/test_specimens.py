"""Specimen parsing, eighth-symmetry meshes (exact volume, orientation) and point location."""

import math

import numpy as np
import pytest

from worker.engine.errors import InputError
from worker.engine.materials import mesh_specimen, parse_specimen
from worker.engine.materials.specimens import locate_points


def _volumes(mesh):
    p = mesh.points_mm[mesh.tets]
    return np.einsum("ij,ij->i", np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), p[:, 3] - p[:, 0]) / 6


@pytest.mark.parametrize(
    "text, volume",
    [
        ("bar:55x5x2:clamped", 55 * 5 * 2),
        ("bar:40x6x3:sliding", 40 * 6 * 3),
        ("cylinder:50x12", math.pi * 25**2 * 12),
        ("cylinder:20x10:bonded", math.pi * 10**2 * 10),
    ],
)
def test_meshes_are_positive_and_have_the_specimen_volume(text, volume):
    spec = parse_specimen(text)
    for size in (None, 1.5):
        mesh = mesh_specimen(spec, size)
        v = _volumes(mesh)
        assert v.min() > 0
        # eighth model x 8; the cylinder's polygon is scaled to the disk's exact area
        assert 8 * v.sum() == pytest.approx(volume, rel=1e-12)
        assert mesh.points_mm.min() == 0.0
        axis = spec.axis
        assert np.allclose(mesh.points_mm[mesh.loaded_nodes, axis], spec.gauge_length_mm / 2)


def test_parse_defaults_and_refusals():
    assert parse_specimen("bar:55x5x2").condition == "clamped"
    assert parse_specimen("cylinder:50x12").condition == "frictionless"
    for bad in ("bar:55x5", "cylinder:50x12:clamped", "sphere:3", "bar:55x0x2", "bar:axbxc"):
        with pytest.raises(InputError):
            parse_specimen(bad)


def test_locate_points_interpolates_linear_fields_and_folds_octants():
    mesh = mesh_specimen(parse_specimen("cylinder:50x12"), 3.0)
    rng = np.random.default_rng(1)
    r, phi = 24 * np.sqrt(rng.random(50)), rng.uniform(0, 2 * np.pi, 50)
    query = np.stack([r * np.cos(phi), r * np.sin(phi), rng.uniform(-6, 6, 50)], axis=1)
    tets, weights, sign = locate_points(mesh, query)
    assert np.all(weights > -1e-9) and np.allclose(weights.sum(axis=1), 1)
    rebuilt = np.einsum("kj,kjc->kc", weights, mesh.points_mm[mesh.tets[tets]]) * sign
    assert np.allclose(rebuilt, query, atol=1e-9)
    with pytest.raises(InputError, match="outside"):
        locate_points(mesh, np.array([[30.0, 0.0, 0.0]]))
