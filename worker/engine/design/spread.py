"""Spreading per-pose work beyond this process.

An optimization's per-pose work (each pose's equilibrium and sensitivities at a trial point, each
expression's forward simulation and error maps for the report) is independent from pose to pose.
Given a `Spread`, the design code hands such a batch to it instead of running it here; the service's
workers implement one (worker/tasks/spread.py) so that idle workers, on this machine or others, take
a share. Without one, the batch runs here (or in the optimizer's own `workers` processes), as it
always did.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Protocol, TypeVar

T = TypeVar("T")


class Spread(Protocol):
    """`map(function, shared, items)` returns `[function(shared, *item) for item in items]`, in order,
    computed wherever the implementation likes, this process included. `function` is a module-level
    function (sent by reference), `shared` an object many calls share (sent once, however many batches
    name it), each item a tuple of picklable values; an exception is raised here, as a local call
    would raise it."""

    def map(self, function: Callable[..., T], shared: Any, items: list[tuple]) -> list[T]: ...
