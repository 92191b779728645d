"""m(p_act): exact recovery of a known quadratic map, actuator screening, rigid-transform algebra,
clamping, and noise-limited leave-out validation on the demo head's mechanism."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from worker.engine.errors import InputError
from worker.engine.head import (
    Actuator,
    QuadraticMap,
    check_actuation,
    matrix_to_pose,
    parse_actuation,
    pose_to_matrix,
)

ACTUATORS = [Actuator(f"a{i}", -2.0 + i, 5.0 + 2 * i, 0.0) for i in range(5)]


def _samples(count: int, seed: int = 1) -> np.ndarray:
    rng = np.random.default_rng(seed)
    low = np.array([a.min for a in ACTUATORS])
    high = np.array([a.max for a in ACTUATORS])
    return rng.uniform(low, high, size=(count, len(ACTUATORS)))


def _truth(u: np.ndarray) -> np.ndarray:
    """Two links: link 0 driven by a0, a3 (with a cross term); link 1 by a2 alone."""
    poses = np.zeros((len(u), 2, 6))
    poses[:, 0, 0] = 1.5 * u[:, 0] + 0.05 * u[:, 0] * u[:, 3] - 0.3
    poses[:, 0, 1] = -0.2 * u[:, 3] ** 2 + 0.7 * u[:, 3]
    poses[:, 0, 5] = 0.01 * u[:, 0]
    poses[:, 1, 2] = 2.0 * u[:, 2] - 0.04 * u[:, 2] ** 2
    poses[:, 1, 3] = 0.02 * u[:, 2]
    return poses


def test_noiseless_quadratic_map_is_recovered_exactly_with_its_actuators():
    u = _samples(80)
    head_map = QuadraticMap.fit(ACTUATORS, ["lip", "brow"], np.zeros((2, 3)), u, _truth(u))
    assert head_map.fit_report["links"] == {"lip": {"actuators": ["a0", "a3"]}, "brow": {"actuators": ["a2"]}}
    fresh = _samples(20, seed=7)
    assert np.allclose(head_map.poses_batch(fresh), _truth(fresh), atol=1e-10)
    assert head_map.fit_report["validation"]["translation_max_mm"] < 1e-9


def test_declared_actuators_override_screening():
    u = _samples(80)
    head_map = QuadraticMap.fit(
        ACTUATORS, ["lip", "brow"], np.zeros((2, 3)), u, _truth(u), declared={"brow": ["a2", "a4"]}
    )
    assert head_map.fit_report["links"]["brow"]["actuators"] == ["a2", "a4"]
    with pytest.raises(InputError, match="unknown actuator"):
        QuadraticMap.fit(
            ACTUATORS, ["lip", "brow"], np.zeros((2, 3)), u, _truth(u), declared={"brow": ["nope"]}
        )


def test_too_few_samples_is_an_input_error():
    u = _samples(8)
    with pytest.raises(InputError, match="samples"):
        QuadraticMap.fit(ACTUATORS, ["lip", "brow"], np.zeros((2, 3)), u, _truth(u))


def test_pose_is_a_rigid_motion_about_the_link_origin():
    origin = np.array([10.0, -5.0, 80.0])
    pose = np.array([1.0, 2.0, -3.0, 0.1, -0.2, 0.3])
    matrix = pose_to_matrix(pose, origin)
    rotation = Rotation.from_rotvec(pose[3:]).as_matrix()
    assert np.allclose(matrix[:3, :3], rotation)
    assert np.allclose(matrix[:3, :3] @ origin + matrix[:3, 3], origin + pose[:3])  # origin moves by t
    point = np.array([12.0, 1.0, 70.0])
    moved = matrix[:3, :3] @ point + matrix[:3, 3]
    assert np.allclose(moved, origin + rotation @ (point - origin) + pose[:3])
    assert np.allclose(matrix_to_pose(matrix, origin), pose)


def test_map_clamps_actuation_to_range():
    u = _samples(80)
    head_map = QuadraticMap.fit(ACTUATORS, ["lip", "brow"], np.zeros((2, 3)), u, _truth(u))
    high = np.array([a.max for a in ACTUATORS])
    assert np.allclose(head_map.poses(high + 10.0), head_map.poses(high))


def test_actuation_checks_name_the_problem():
    with pytest.raises(InputError, match="3 values given, the head has 5"):
        check_actuation([0, 0, 0], ACTUATORS)
    with pytest.raises(InputError, match=r"a1 = 9 is outside its range \[-1, 7\]"):
        check_actuation([0, 9, 0, 0, 0], ACTUATORS)
    with pytest.raises(InputError, match="not a list of numbers"):
        parse_actuation("1,2,x,4,5", ACTUATORS)
    assert parse_actuation("0, 1, 2, 3, 4", ACTUATORS).tolist() == [0, 1, 2, 3, 4]


def test_demo_mechanism_is_reproduced_within_tracking_noise(ict_face_dir):
    from worker.engine.demo import mechanism
    from worker.engine.demo.build import build_demo_head
    from worker.engine.geometry import load_surface

    head, _ = build_demo_head(ict_face_dir, load_surface(ict_face_dir / "neutral.obj"))
    names = [design.name for design in mechanism.PADS]
    origins = np.array([head.origins[n] for n in names])
    u, noisy = head.calibration_samples(names, 240, seed=3)
    head_map = QuadraticMap.fit(mechanism.ACTUATORS, names, origins, u, noisy)
    held_out = head_map.fit_report["validation"]
    # Per-axis RMS of held-out residuals: the 0.1 mm noise itself, plus a little fit variance.
    assert 0.085 < held_out["translation_component_rms_mm"] < 0.125
    # Against the noiseless mechanism at fresh actuations the map is better than one noisy sample.
    fresh, _ = head.calibration_samples(names, 300, seed=11)
    exact = np.array([[head.link_pose(n, row) for n in names] for row in fresh])
    error = head_map.poses_batch(fresh)[:, :, :3] - exact[:, :, :3]
    assert np.sqrt(np.mean(error**2)) < mechanism.TRACKING_NOISE_MM
    # Each link is found to depend on exactly the actuators that drive it (the jaw's for those it carries).
    order = [a.name for a in mechanism.ACTUATORS].index
    for name in names:
        drives = set(head.twists.get(name, {}))
        if name in head.jaw_links:
            drives.add(mechanism.JAW_ACTUATOR)
        assert head_map.fit_report["links"][name]["actuators"] == sorted(drives, key=order), name


def test_screw_motion_of_a_twist_is_the_exact_rotation_about_its_axis():
    """A twist about origin o whose linear part is the velocity of o rotating about a hinge h moves o
    along the arc: o -> h + R (o - h) (analytic oracle); pose_to_twist inverts it."""
    from worker.engine.head.mapping import pose_to_twist, twist_to_pose

    origin, hinge = np.array([0.0, -45.0, 110.0]), np.array([0.0, -10.0, 50.0])
    for angle in (1e-8, 0.05, 0.3, 1.2):
        omega = np.array([angle, 0.0, 0.0])
        twist = np.concatenate([np.cross(omega, origin - hinge), omega])
        pose = twist_to_pose(twist)[0]
        rotation = Rotation.from_rotvec(omega).as_matrix()
        assert np.allclose(origin + pose[:3], hinge + rotation @ (origin - hinge), atol=1e-9)
        assert np.allclose(pose_to_twist(pose)[0], twist, atol=1e-9)
    slide = np.array([1.0, -2.0, 0.5, 0.0, 0.0, 0.0])
    assert np.allclose(twist_to_pose(slide)[0], slide)
