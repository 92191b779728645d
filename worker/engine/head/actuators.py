"""Actuators of an animatronic head: names, ranges, rest values; checking and clamping actuation vectors.

The head has `a` actuation parameters p_act (paper Sec. 7: a = 13 on the demo head). Every vector of values
entering the engine from a user is checked here (length, finiteness, range) with a message naming the
actuator; inside optimization loops values are clamped instead.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from worker.engine.errors import InputError

from . import tolerances as tol


@dataclass(frozen=True)
class Actuator:
    """One actuation parameter: name, [min, max] range and rest value in `unit` (mm or deg)."""

    name: str
    min: float
    max: float
    rest: float
    unit: str = ""


def rest_actuation(actuators: Sequence[Actuator]) -> np.ndarray:
    return np.array([a.rest for a in actuators], dtype=np.float64)


def clamp_actuation(values: np.ndarray, actuators: Sequence[Actuator]) -> np.ndarray:
    """Values clamped to each actuator's [min, max]."""
    low = np.array([a.min for a in actuators])
    high = np.array([a.max for a in actuators])
    return np.clip(np.asarray(values, dtype=np.float64), low, high)


def check_actuation(
    values: Sequence[float] | np.ndarray, actuators: Sequence[Actuator], where: str = "actuation"
) -> np.ndarray:
    """Return values as a float array, or raise InputError naming the wrong length, a non-finite value or
    the first actuator out of range."""
    array = np.asarray(values, dtype=np.float64).ravel()
    if array.size != len(actuators):
        raise InputError(
            f"{where}: {array.size} values given, the head has {len(actuators)} actuators "
            f"({', '.join(a.name for a in actuators)})"
        )
    for value, actuator in zip(array, actuators, strict=True):
        span = max(abs(actuator.max - actuator.min), 1.0)
        if not np.isfinite(value):
            raise InputError(f"{where}: {actuator.name} is not a finite number")
        if value < actuator.min - tol.RANGE_SLACK * span or value > actuator.max + tol.RANGE_SLACK * span:
            raise InputError(
                f"{where}: {actuator.name} = {value:g} is outside its range "
                f"[{actuator.min:g}, {actuator.max:g}] {actuator.unit}".rstrip()
            )
    return array


def parse_actuation(text: str, actuators: Sequence[Actuator], where: str = "--actuation") -> np.ndarray:
    """Parse 'v1,v2,...' (commas or whitespace) and check it."""
    parts = [p for p in text.replace(",", " ").split() if p]
    try:
        values = [float(p) for p in parts]
    except ValueError as error:
        raise InputError(f"{where}: not a list of numbers ({error})") from error
    return check_actuation(values, actuators, where)
