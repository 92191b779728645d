"""Command safety rules of the gateway, as pure functions of the register map's limits.

Every pose that reaches the head passes here: values are refused (never guessed) when a name is not
an actuator of the map, a value is not a finite number, a sequence frame has the wrong length or a
command is older than the stale timeout; accepted values are clamped to the actuator's limits, and
what is written each control tick moves at most `max_rate_per_s * dt` away from the previous command
(ros2_control's joint-limiter rule). No I/O here, so the rules are tested without a network.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from hardware_gateway.register_map import RegisterMap


class CommandRejected(ValueError):
    """A command the gateway refuses; `code` is the stable machine-readable reason."""

    def __init__(self, code: str, detail: str) -> None:
        super().__init__(detail)
        self.code = code
        self.detail = detail


@dataclass(frozen=True)
class ClampedPose:
    """A validated pose: `values` within limits, `clamped` names the actuators that were out of range."""

    values: dict[str, float]
    clamped: list[str]


def _finite_number(name: str, value: Any) -> float:
    # bool is an int in Python, but `true` is never a position.
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise CommandRejected("not_a_number", f"value of '{name}' is not a number: {value!r}")
    if not math.isfinite(value):
        raise CommandRejected("not_finite", f"value of '{name}' is not finite: {value!r}")
    return float(value)


def validate_pose(register_map: RegisterMap, values: Any) -> ClampedPose:
    """Check a {actuator name: value} pose and clamp it to the map's limits (units of the map)."""
    if not isinstance(values, dict) or not values:
        raise CommandRejected("empty_pose", "a pose needs 'values': a non-empty object of actuator: value")
    known = set(register_map.names)
    unknown = sorted(name for name in values if name not in known)
    if unknown:
        raise CommandRejected("unknown_actuator", f"unknown actuator(s): {', '.join(unknown)}")
    clamped_values: dict[str, float] = {}
    clamped: list[str] = []
    for name, raw in values.items():
        value = _finite_number(name, raw)
        actuator = register_map.actuator(name)
        clamped_values[name] = actuator.clamp(value)
        if clamped_values[name] != value:
            clamped.append(name)
    return ClampedPose(clamped_values, clamped)


def validate_frames(register_map: RegisterMap, names: list[str], frames: Any) -> list[ClampedPose]:
    """Check a sequence: every frame is a list with one value per name in `names`."""
    if not isinstance(frames, list) or not frames:
        raise CommandRejected("empty_sequence", "a sequence needs at least one frame")
    poses = []
    for index, frame in enumerate(frames):
        if not isinstance(frame, list) or len(frame) != len(names):
            length = len(frame) if isinstance(frame, list) else "no list"
            raise CommandRejected(
                "wrong_length",
                f"frame {index} has {length} values, expected {len(names)} ({len(names)} actuators)",
            )
        try:
            poses.append(validate_pose(register_map, dict(zip(names, frame, strict=True))))
        except CommandRejected as error:
            raise CommandRejected(error.code, f"frame {index}: {error.detail}") from error
    return poses


def check_fresh(issued_at_s: float | None, now_s: float, stale_after_s: float) -> None:
    """Refuse a command issued more than `stale_after_s` ago (both times Unix seconds)."""
    if issued_at_s is None:
        return
    age_s = now_s - _finite_number("issued_at", issued_at_s)
    if age_s > stale_after_s:
        raise CommandRejected("stale", f"command is {age_s:.3f} s old, older than {stale_after_s} s")


def slew_step(
    register_map: RegisterMap, previous: dict[str, float], target: dict[str, float], dt_s: float
) -> dict[str, float]:
    """The next command: each actuator moves from `previous` toward `target` by at most rate * dt."""
    step = {}
    for actuator in register_map.actuators:
        before = previous[actuator.name]
        limit = actuator.max_rate_per_s * dt_s
        goal = target[actuator.name]
        # Land exactly on the goal when it is within reach: before + (goal - before) may miss it by
        # one rounding, and readers compare the wire value with the pose they asked for.
        step[actuator.name] = (
            goal if abs(goal - before) <= limit else before + math.copysign(limit, goal - before)
        )
    return step
