"""Safety rules as pure functions: refusals, clamping, slew limit, staleness."""

from __future__ import annotations

import math

import pytest

from hardware_gateway.register_map import load_register_map
from hardware_gateway.safety import CommandRejected, check_fresh, slew_step, validate_frames, validate_pose

MAP = load_register_map()


@pytest.mark.parametrize(
    ("values", "code"),
    [
        ({"jaw_open": math.nan}, "not_finite"),
        ({"jaw_open": math.inf}, "not_finite"),
        ({"jaw_open": None}, "not_a_number"),
        ({"jaw_open": True}, "not_a_number"),
        ({"jaw_open": "3"}, "not_a_number"),
        ({"nose_wiggle": 1.0}, "unknown_actuator"),
        ({}, "empty_pose"),
    ],
)
def test_bad_values_are_refused(values, code):
    with pytest.raises(CommandRejected) as caught:
        validate_pose(MAP, values)
    assert caught.value.code == code


def test_out_of_range_values_are_clamped_to_the_map_limits():
    pose = validate_pose(MAP, {"jaw_open": 100, "mouth_corner_left_raise": -50.5, "cheek_left_raise": 3.0})
    assert pose.values == {"jaw_open": 25.0, "mouth_corner_left_raise": -14.0, "cheek_left_raise": 3.0}
    assert sorted(pose.clamped) == ["jaw_open", "mouth_corner_left_raise"]


def test_frames_of_the_wrong_length_are_refused():
    with pytest.raises(CommandRejected) as caught:
        validate_frames(MAP, ["jaw_open", "cheek_left_raise"], [[1.0, 2.0], [1.0]])
    assert caught.value.code == "wrong_length" and "frame 1" in caught.value.detail


def test_slew_step_moves_rate_times_dt_and_lands_on_the_goal():
    rest = MAP.rest_pose
    target = {**rest, "jaw_open": 25.0, "cheek_left_raise": -1.0}
    step = slew_step(MAP, rest, target, dt_s=0.01)
    assert step["jaw_open"] == pytest.approx(120.0 * 0.01)  # jaw: 120 deg/s
    assert step["cheek_left_raise"] == pytest.approx(-60.0 * 0.01)
    assert step["upper_lip_raise"] == 0.0
    # Iterating reaches the goal exactly after ceil(25 / 1.2) steps, not one step later or earlier.
    command, steps = rest, 0
    while command["jaw_open"] != 25.0:
        command, steps = slew_step(MAP, command, target, dt_s=0.01), steps + 1
    assert steps == math.ceil(25.0 / 1.2)


def test_commands_older_than_the_timeout_are_stale():
    check_fresh(None, 100.0, 0.25)
    check_fresh(99.9, 100.0, 0.25)
    with pytest.raises(CommandRejected) as caught:
        check_fresh(99.0, 100.0, 0.25)
    assert caught.value.code == "stale"
