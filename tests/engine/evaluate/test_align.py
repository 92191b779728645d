"""ICP must recover a known rigid misalignment of a noisy, partial, outlier-laden copy of the face."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from worker.engine.errors import InputError
from worker.engine.evaluate import kabsch, rigid_align, rotation_angle_deg, transform_points


def scan_of(face: trimesh.Trimesh, rotation_deg: float, axis, translation_mm, seed: int = 0):
    """A 'scan': the face's vertices with x > -35 mm (about 70 %), 0.2 mm noise, 5 % outliers, moved."""
    rng = np.random.default_rng(seed)
    vertices = np.asarray(face.vertices)
    points = vertices[vertices[:, 0] > -35.0]
    points = points + rng.normal(0.0, 0.2, points.shape)
    outliers = rng.choice(len(points), len(points) // 20, replace=False)
    points[outliers] += rng.normal(0.0, 10.0, (len(outliers), 3))
    truth = np.eye(4)
    unit_axis = np.asarray(axis) / np.linalg.norm(axis)
    truth[:3, :3] = Rotation.from_rotvec(np.radians(rotation_deg) * unit_axis).as_matrix()
    truth[:3, 3] = translation_mm
    return transform_points(points, truth), truth


def test_icp_recovers_misalignment_to_hundredths(neutral):
    scan, truth = scan_of(neutral, 20.0, [0.3, 0.9, 0.2], [25.0, -12.0, 8.0])
    result = rigid_align(scan, neutral)
    error = result.matrix @ truth  # identity if the alignment undoes the misalignment exactly
    assert rotation_angle_deg(error) < 0.05
    # Translation error where it matters: the largest displacement over the face itself.
    moved = transform_points(neutral.vertices, error)
    assert np.linalg.norm(moved - neutral.vertices, axis=1).max() < 0.05
    assert result.converged and result.initial == "pca"


def test_icp_with_landmarks_from_a_large_rotation(neutral):
    rng = np.random.default_rng(3)
    truth = np.eye(4)
    truth[:3, :3] = Rotation.from_rotvec(np.radians(150.0) * np.array([0.0, 0.6, 0.8])).as_matrix()
    truth[:3, 3] = [-40.0, 5.0, 60.0]
    vertices = np.asarray(neutral.vertices)
    scan = transform_points(vertices + rng.normal(0, 0.2, vertices.shape), truth)
    landmarks = np.array([3000, 100, 5000, 1500, 4200])
    result = rigid_align(scan, neutral, scan[landmarks], vertices[landmarks])
    error = result.matrix @ truth
    assert rotation_angle_deg(error) < 0.05
    assert np.linalg.norm(transform_points(vertices, error) - vertices, axis=1).max() < 0.05
    assert result.initial == "landmarks"


def test_kabsch_is_exact_on_corresponding_points():
    rng = np.random.default_rng(1)
    points = rng.normal(size=(50, 3)) * 30
    truth = np.eye(4)
    truth[:3, :3] = Rotation.from_rotvec([0.4, -1.1, 0.3]).as_matrix()
    truth[:3, 3] = [3.0, -2.0, 7.0]
    assert np.allclose(kabsch(points, transform_points(points, truth)), truth, atol=1e-10)


def test_no_overlap_after_alignment_is_refused(neutral):
    # A flat plate three times the face's size: whatever the pose, most of it lies off the face.
    u = np.linspace(-300, 300, 60)
    plate = np.array([[x, y, -500.0] for x in u for y in u])
    with pytest.raises(InputError, match="no overlap after alignment"):
        rigid_align(plate, neutral)
