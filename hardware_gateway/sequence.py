"""Timed pose sequences: checking a request into a playable plan, and playing it in real time.

A sequence is a list of frames (poses of some actuators) with a time each, from a rate or explicit
times, started now or at a Unix time. `plan_sequence` refuses what cannot be played safely — unknown or
repeated actuators, too many frames, too long, starting too far ahead or already stale — before any
frame reaches the head. `play` sends each frame when it is due through the controller's slew-limited
step, skips frames a slow write has superseded (real time, never a slowed-down replay), and gives up
on a frame that is stale. The controller owns when a sequence may start and what ends one (a stop,
the e-stop, a lost link); the player only watches `Sequence.state`.
"""

from __future__ import annotations

import asyncio
import bisect
import contextlib
import itertools
import math
import time
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field
from typing import Any

from hardware_gateway import register_map as rm
from hardware_gateway.limits import SequenceLimits
from hardware_gateway.safety import ClampedPose, CommandRejected, check_fresh, validate_frames

LIVE_STATES = ("scheduled", "playing")  # a sequence in one of these has not ended


@dataclass
class Sequence:
    """A timed pose sequence being played: frame i is due at `start_s + times_s[i]` (monotonic)."""

    id: int
    names: list[str]
    poses: list[ClampedPose]
    times_s: list[float]
    start_s: float
    state: str = "scheduled"  # scheduled -> playing -> finished | stopped | aborted
    frame: int = 0  # the last frame sent
    written: int = 0  # frames sent to the head
    skipped: int = 0  # frames superseded by a later due frame while a write was in flight
    reason: str = ""
    task: asyncio.Task[None] | None = None
    # Set when the sequence ends early. The player waits on it between frames instead of being
    # cancelled: cancelling a pymodbus request mid-flight would leave its reply to confuse the next.
    ended: asyncio.Event = field(default_factory=asyncio.Event)

    @property
    def live(self) -> bool:
        return self.state in LIVE_STATES

    def end(self, state: str, reason: str) -> None:
        """Stop or abort it: the player returns before its next frame."""
        self.state, self.reason = state, reason
        self.ended.set()

    def as_json(self) -> dict[str, Any]:
        return {
            "id": self.id,
            "state": self.state,
            "frame": self.frame,
            "frames": len(self.poses),
            "written": self.written,
            "skipped": self.skipped,
            "duration_s": self.times_s[-1],
            "reason": self.reason,
        }


@dataclass(frozen=True)
class SequencePlan:
    """A checked request: the actuators named, their clamped frames, each frame's time from the start
    (s) and the start on the monotonic clock."""

    names: list[str]
    poses: list[ClampedPose]
    times_s: list[float]
    start_s: float


def plan_sequence(
    register_map: rm.RegisterMap,
    limits: SequenceLimits,
    stale_after_s: float,
    names: list[str] | None,
    frames: Any,
    rate_hz: float | None,
    times_s: list[float] | None,
    start_at_s: float | None,
) -> SequencePlan:
    """The plan of a sequence request, or CommandRejected saying what is wrong with it."""
    names = list(names) if names is not None else register_map.names
    unknown = sorted(set(names) - set(register_map.names))
    if unknown:
        raise CommandRejected("unknown_actuator", f"unknown actuator(s): {', '.join(unknown)}")
    if len(set(names)) != len(names):
        raise CommandRejected("duplicate_actuator", "an actuator is named twice in 'actuators'")
    # Counted before any frame is validated: the count alone decides a hopeless request.
    if isinstance(frames, list) and len(frames) > limits.max_frames:
        raise CommandRejected(
            "too_many_frames",
            f"{len(frames)} frames, more than the {limits.max_frames} one sequence may hold",
        )
    poses = validate_frames(register_map, names, frames)
    times = frame_times(len(poses), rate_hz, times_s)
    if times and times[-1] > limits.max_duration_s:
        raise CommandRejected(
            "too_long", f"the sequence lasts {times[-1]:g} s, longer than {limits.max_duration_s:g} s"
        )
    start_s = time.monotonic() + ((start_at_s - time.time()) if start_at_s is not None else 0.0)
    check_fresh(start_at_s, time.time(), stale_after_s)
    if start_at_s is not None and start_at_s - time.time() > limits.max_start_ahead_s:
        ahead_s = start_at_s - time.time()
        most_s = limits.max_start_ahead_s
        raise CommandRejected(
            "too_far_ahead", f"start_at_s lies {ahead_s:.0f} s ahead, more than {most_s:g} s"
        )
    return SequencePlan(names, poses, times, start_s)


def frame_times(count: int, rate_hz: float | None, times_s: list[float] | None) -> list[float]:
    """Each frame's time from the start (s): from exactly one of a rate and explicit times."""
    if (rate_hz is None) == (times_s is None):
        raise CommandRejected("bad_timing", "give exactly one of 'rate_hz' and 'times_s'")
    if times_s is not None:
        if len(times_s) != count:
            raise CommandRejected("wrong_length", f"'times_s' has {len(times_s)} entries for {count} frames")
        if not all(math.isfinite(t) for t in times_s):
            raise CommandRejected("not_finite", "'times_s' holds a value that is not finite")
        if any(b <= a for a, b in itertools.pairwise(times_s)) or times_s[0] < 0:
            raise CommandRejected("bad_timing", "'times_s' must start at >= 0 and increase strictly")
        return [float(t) for t in times_s]
    assert rate_hz is not None
    if not 0 < rate_hz <= 1000:
        raise CommandRejected("bad_timing", f"rate_hz {rate_hz} is outside (0, 1000]")
    return [i / rate_hz for i in range(count)]


async def play(
    sequence: Sequence,
    send: Callable[[ClampedPose], Awaitable[None]],
    abort: Callable[[str], None],
    stale_after_s: float,
) -> None:
    """Send each frame of `sequence` through `send` when it is due; `abort(reason)` on a stale frame.
    Returns when the sequence is finished or has been ended (its state no longer live)."""
    index, count = 0, len(sequence.poses)
    while index < count:
        due_s = sequence.start_s + sequence.times_s[index]
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(sequence.ended.wait(), max(0.0, due_s - time.monotonic()))
        if not sequence.live:
            return
        sequence.state = "playing"
        now_s = time.monotonic()
        # Real-time playback: when the writes fell behind, send the latest frame that is due and
        # skip the ones it supersedes, rather than replaying the past slower than it was captured.
        latest = bisect.bisect_right(sequence.times_s, now_s - sequence.start_s) - 1
        if latest > index:
            sequence.skipped += latest - index
            index = latest
        late_s = now_s - (sequence.start_s + sequence.times_s[index])
        if late_s > stale_after_s:
            abort(f"frame {index} is stale: {late_s:.3f} s late")
            return
        sequence.frame = index
        await send(sequence.poses[index])
        if sequence.state != "playing":  # ended while writing (link lost, e-stop)
            return
        sequence.written += 1
        index += 1
    sequence.state = "finished"
