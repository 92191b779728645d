"""The gateway's control core: what the head is commanded to do, and the loops that keep it safe.

`GatewayController` owns the requested target pose, the last command written (`output`), the e-stop
latch, the sequence being played (`sequence.py` checks and plays it) and four asyncio tasks: a
supervisor that connects to the head and reconnects with exponential backoff (never a busy loop), a
heartbeat writer at the register map's fixed period (the head's watchdog drops to its safe state when
it stops, e.g. when this process dies), a control loop that moves `output` toward `target` under the
slew limit at `control_period_s`, and a poller that reads actual positions, status and faults and
latches the e-stop when the head reports one. Every command passes `safety` and is written to the
audit log, accepted or refused. Losing the link stops any sequence; it is not resumed after the
reconnect.
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import logging
import time
from collections.abc import Awaitable, Callable
from dataclasses import dataclass
from typing import Any

from pymodbus.exceptions import ModbusException

from hardware_gateway import register_map as rm
from hardware_gateway.audit import AuditLog, jsonable
from hardware_gateway.head_client import HeadClient, HeadReading, HeadReplyError
from hardware_gateway.latch import PersistedLatch
from hardware_gateway.limits import SequenceLimits
from hardware_gateway.safety import ClampedPose, CommandRejected, check_fresh, slew_step, validate_pose
from hardware_gateway.sequence import Sequence, plan_sequence, play

log = logging.getLogger("hardware_gateway")


@dataclass(frozen=True)
class ControllerTiming:
    """The gateway's timing knobs (seconds); the heartbeat period comes from the register map."""

    control_period_s: float = 0.01
    poll_period_s: float = 0.05
    stale_after_s: float = 0.25
    reconnect_min_s: float = 0.1
    reconnect_max_s: float = 2.0
    reset_timeout_s: float = 1.0


class GatewayController:
    """Relays poses to one head controller; every public coroutine is one audited command."""

    def __init__(
        self,
        register_map: rm.RegisterMap,
        head: HeadClient,
        audit: AuditLog,
        timing: ControllerTiming,
        limits: SequenceLimits | None = None,
        latch: PersistedLatch | None = None,
    ) -> None:
        self.map, self.head, self.audit, self.timing = register_map, head, audit, timing
        self.limits = limits or SequenceLimits()
        rest = register_map.rest_pose
        self.target: dict[str, float] = dict(rest)
        self.output: dict[str, float] = dict(rest)
        self.connected = False
        self.ever_connected = False
        self.reconnects = 0
        self.link_error = ""  # the latest connect/IO error, while not connected
        self.lost_reason = ""  # why the link was last lost (kept after reconnecting)
        self.head_error = ""  # the last Modbus exception response from the head
        self.latch = latch or PersistedLatch(None)
        persisted = self.latch.load()
        # Latched before a restart: stays latched (the supervisor tells the head on connecting).
        self.estop_latched = persisted is not None
        self.estop_source = persisted or ""
        self.reading: HeadReading | None = None
        self.reading_time_s: float | None = None
        self.heartbeat_counter = 0
        self.sequence: Sequence | None = None
        self._sequence_ids = itertools.count(1)
        self._reset_epoch = 0  # counts resets, so a poll that straddles one is discarded
        self._step_lock = asyncio.Lock()
        self._last_step_s = time.monotonic()
        self._link_lost = asyncio.Event()
        self._tasks: list[asyncio.Task[None]] = []
        self._subscribers: set[asyncio.Queue[dict[str, Any]]] = set()

    # ---- lifecycle -------------------------------------------------------------------------------

    async def start(self) -> None:
        self._tasks = [
            asyncio.create_task(self._supervise(), name="gateway-supervisor"),
            asyncio.create_task(
                self._every(self.map.heartbeat_period_s, self._beat), name="gateway-heartbeat"
            ),
            asyncio.create_task(
                self._every(self.timing.control_period_s, self._control), name="gateway-control"
            ),
            asyncio.create_task(self._every(self.timing.poll_period_s, self._poll), name="gateway-poll"),
        ]

    async def stop(self) -> None:
        self._abort_sequence("gateway shutting down", state="stopped")
        for task in self._tasks:
            task.cancel()
        for task in self._tasks:
            with contextlib.suppress(asyncio.CancelledError):
                await task
        self.head.close()
        self.audit.close()

    async def _every(self, period_s: float, job: Callable[[], Awaitable[None]]) -> None:
        # Deadlines on a fixed grid, so a slow iteration does not shift the rate (no drift), and a
        # late one skips ahead instead of bursting.
        next_s = time.monotonic()
        while True:
            next_s += period_s
            delay = next_s - time.monotonic()
            if delay < 0:
                next_s = time.monotonic()
                delay = 0
            await asyncio.sleep(delay)
            await job()

    # ---- link supervision ------------------------------------------------------------------------

    async def _supervise(self) -> None:
        backoff_s = self.timing.reconnect_min_s
        while True:
            if self.connected:
                await self._link_lost.wait()
                self._link_lost.clear()
                continue
            if await self._connect():
                backoff_s = self.timing.reconnect_min_s
            else:
                await asyncio.sleep(backoff_s)
                backoff_s = min(2 * backoff_s, self.timing.reconnect_max_s)

    async def _connect(self) -> bool:
        try:
            if not await self.head.connect():
                self.link_error = f"cannot connect to the head at {self.head.host}:{self.head.port}"
                return False
            reading = await self.head.read()
            # Start from where the head is, so enabling never makes it jump to a stale command.
            async with self._step_lock:
                self.output = {a.name: a.clamp(reading.actual[a.name]) for a in self.map.actuators}
                self.target = dict(self.output)
                await self.head.write_commands(self.output)
                self._last_step_s = time.monotonic()
            if reading.estop_active and not self.estop_latched:
                self._latch("head")
            # Only ever assert the e-stop request here: clearing it is the operator's reset.
            if self.estop_latched:
                await self.head.write_coil(self.map.estop_coil, True)
            else:
                await self.head.write_coil(self.map.enable_coil, True)
            self.heartbeat_counter = (self.heartbeat_counter + 1) & 0xFFFF  # a change is a beat
            await self.head.write_heartbeat(self.heartbeat_counter)
        except (ModbusException, HeadReplyError) as error:
            self.head.close()
            self.link_error = f"head at {self.head.host}:{self.head.port} failed during connect: {error}"
            return False
        self._set_reading(reading)
        self.connected = True
        if self.ever_connected:
            self.reconnects += 1
        self.ever_connected = True
        self.link_error = self.head_error = ""
        self.audit.record("link_up", "gateway", True, head=f"{self.head.host}:{self.head.port}")
        log.info("connected to the head at %s:%s", self.head.host, self.head.port)
        return True

    def _lose_link(self, error: Exception | str, generation: int) -> None:
        # `generation` is the connection the failed request went out on: a late failure from an
        # earlier connection must not tear down the one the supervisor has just opened.
        if not self.connected or generation != self.head.generation:
            return
        self.connected = False
        self.link_error = self.lost_reason = f"lost the head at {self.head.host}:{self.head.port}: {error}"
        self.head.close()
        self._abort_sequence(self.link_error)
        self.audit.record("link_lost", "gateway", True, detail=self.link_error)
        log.warning("%s; reconnecting", self.link_error)
        self._link_lost.set()

    def _refused(self, error: HeadReplyError) -> None:
        """The head answered with a Modbus exception: the link is fine, the request (or map) is not."""
        if self.head_error != str(error):
            self.audit.record("head_refused", "gateway", True, detail=str(error))
            log.error("%s", error)
        self.head_error = str(error)
        self._abort_sequence(str(error))

    # ---- loops -----------------------------------------------------------------------------------

    async def _beat(self) -> None:
        if not self.connected:
            return
        self.heartbeat_counter = (self.heartbeat_counter + 1) & 0xFFFF
        generation = self.head.generation
        try:
            await self.head.write_heartbeat(self.heartbeat_counter)
        except ModbusException as error:
            self._lose_link(error, generation)
        except HeadReplyError as error:
            self._refused(error)

    async def _control(self) -> None:
        if self.connected and not self.estop_latched and self.output != self.target:
            await self._step()

    async def _step(self) -> None:
        """Write the next slew-limited command toward `target` (at most rate * dt from the last one)."""
        async with self._step_lock:
            now = time.monotonic()
            # An idle gap does not earn a big jump: dt is capped at two control periods.
            dt_s = min(now - self._last_step_s, 2 * self.timing.control_period_s)
            self._last_step_s = now
            command = slew_step(self.map, self.output, self.target, dt_s)
            if command == self.output:
                return
            generation = self.head.generation
            try:
                await self.head.write_commands(command)
            except ModbusException as error:
                self._lose_link(error, generation)
                return
            except HeadReplyError as error:
                self._refused(error)
                return
            self.output = command

    async def _poll(self) -> None:
        if not self.connected:
            self._publish()
            return
        epoch, generation = self._reset_epoch, self.head.generation
        try:
            reading = await self.head.read()
        except ModbusException as error:
            self._lose_link(error, generation)
            self._publish()
            return
        except HeadReplyError as error:
            self._refused(error)
            self._publish()
            return
        if epoch != self._reset_epoch:
            # A reset ran while this poll was reading: its e-stop/fault bits may predate the reset.
            return
        self._set_reading(reading)
        if reading.estop_active and not self.estop_latched:
            self._latch("head")
            self.audit.record("estop", "head", True, detail="the head reports its e-stop input active")
            log.warning("e-stop latched: the head reports its e-stop input active")
        self._publish()

    def _set_reading(self, reading: HeadReading) -> None:
        self.reading, self.reading_time_s = reading, time.time()

    # ---- commands --------------------------------------------------------------------------------

    def _refuse_unless_ready(self) -> None:
        if self.estop_latched:
            raise CommandRejected(
                "estop_latched", f"e-stop latched ({self.estop_source}); POST /api/reset first"
            )
        if not self.connected:
            raise CommandRejected("head_disconnected", self.link_error or "not connected to the head")
        if self.reading is not None and self.reading.faults & (rm.FAULT_WATCHDOG | rm.FAULT_ESTOP):
            # The head sits in its safe state and ignores commands until its faults are reset.
            faults = ", ".join(self.fault_names(self.reading))
            raise CommandRejected("head_fault", f"the head reports {faults}; POST /api/reset first")

    async def set_pose(self, values: Any, issued_at_s: float | None, source: str) -> dict[str, Any]:
        """Validate, clamp and command a pose; actuators not named keep their current target."""
        try:
            check_fresh(issued_at_s, time.time(), self.timing.stale_after_s)
            pose = validate_pose(self.map, values)
            self._refuse_unless_ready()
            if self.sequence is not None and self.sequence.live:
                raise CommandRejected("sequence_playing", "a sequence is playing; POST /api/stop first")
        except CommandRejected as error:
            self.audit.record("pose", source, False, code=error.code, detail=error.detail, requested=values)
            raise
        self.target.update(pose.values)
        await self._step()
        result = {
            "target": self.wire(self.target),
            "commanded": self.wire(self.output),
            "clamped": pose.clamped,
        }
        self.audit.record(
            "pose", source, True, requested=values, clamped=pose.clamped, commanded=result["commanded"]
        )
        return result

    async def play_sequence(
        self,
        names: list[str] | None,
        frames: Any,
        rate_hz: float | None,
        times_s: list[float] | None,
        start_at_s: float | None,
        source: str,
    ) -> dict[str, Any]:
        """Schedule a timed sequence: frames at `rate_hz` or at `times_s`, from `start_at_s` (Unix)."""
        try:
            plan = plan_sequence(
                self.map, self.limits, self.timing.stale_after_s, names, frames, rate_hz, times_s, start_at_s
            )
            self._refuse_unless_ready()
            if self.sequence is not None and self.sequence.live:
                raise CommandRejected(
                    "sequence_playing", "a sequence is already playing; POST /api/stop first"
                )
        except CommandRejected as error:
            self.audit.record("sequence", source, False, code=error.code, detail=error.detail)
            raise
        sequence = Sequence(next(self._sequence_ids), plan.names, plan.poses, plan.times_s, plan.start_s)
        sequence.task = asyncio.create_task(
            play(sequence, self._send_frame, self._abort_sequence, self.timing.stale_after_s),
            name=f"gateway-sequence-{sequence.id}",
        )
        self.sequence = sequence
        clamped = sorted({name for pose in plan.poses for name in pose.clamped})
        self.audit.record(
            "sequence",
            source,
            True,
            id=sequence.id,
            frames=len(plan.poses),
            actuators=plan.names,
            duration_s=plan.times_s[-1],
            clamped=clamped,
        )
        return {**sequence.as_json(), "clamped": clamped}

    async def _send_frame(self, pose: ClampedPose) -> None:
        self.target.update(pose.values)
        await self._step()

    def _abort_sequence(self, reason: str, state: str = "aborted") -> None:
        sequence = self.sequence
        if sequence is None or not sequence.live:
            return
        sequence.end(state, reason)
        # Hold where the head was last commanded instead of finishing the move to the last frame.
        self.target = dict(self.output)

    async def stop_sequence(self, source: str) -> dict[str, Any]:
        playing = self.sequence is not None and self.sequence.live
        async with self._step_lock:  # so a write in flight cannot move the head past the hold
            self._abort_sequence(f"stopped by {source}", state="stopped")
            self.target = dict(self.output)
        self.audit.record("stop", source, True, sequence_was_playing=playing)
        return self.status()

    def _latch(self, source: str) -> None:
        self.estop_latched, self.estop_source = True, source
        self.latch.set(source)
        self._abort_sequence(f"e-stop ({source})")
        self.target = dict(self.output)

    async def estop(self, source: str) -> dict[str, Any]:
        """Latch the e-stop: sequences stop, poses are refused, the head is told to stop, until reset."""
        self._latch(source)
        delivered = False
        if self.connected:
            generation = self.head.generation
            try:
                await self.head.write_coil(self.map.estop_coil, True)
                await self.head.write_coil(self.map.enable_coil, False)
                delivered = True
            except ModbusException as error:
                self._lose_link(error, generation)
            except HeadReplyError as error:
                self._refused(error)
        # Not delivered: the latch stays, and the reconnect writes the e-stop coil before anything else.
        self.audit.record("estop", source, True, delivered_to_head=delivered)
        log.warning("e-stop latched by %s (delivered to the head: %s)", source, delivered)
        return self.status()

    async def reset(self, source: str) -> dict[str, Any]:
        """Clear the e-stop latch and the head's latched faults, then re-enable from where it stands."""
        try:
            if not self.connected:
                raise CommandRejected("head_disconnected", self.link_error or "not connected to the head")
            generation = self.head.generation
            try:
                await self.head.write_coil(self.map.estop_coil, False)
                async with self._step_lock:
                    reading = await self.head.read()
                    self.output = {a.name: a.clamp(reading.actual[a.name]) for a in self.map.actuators}
                    self.target = dict(self.output)
                    await self.head.write_commands(self.output)
                await self.head.write_coil(self.map.fault_reset_coil, True)
                deadline_s = time.monotonic() + self.timing.reset_timeout_s
                while (await self.head.read_coils())["fault_reset"]:
                    if time.monotonic() > deadline_s:
                        raise CommandRejected("reset_failed", "the head did not acknowledge the fault reset")
                    await asyncio.sleep(0.005)
                reading = await self.head.read()
                if reading.estop_active or reading.faults & rm.FAULT_WATCHDOG:
                    raise CommandRejected(
                        "reset_failed",
                        f"the head still reports faults: {', '.join(self.fault_names(reading))}",
                    )
                self.estop_latched, self.estop_source, self.head_error = False, "", ""
                self.latch.clear()
                self._reset_epoch += 1
                await self.head.write_coil(self.map.enable_coil, True)
                self._set_reading(reading)
            except ModbusException as error:
                self._lose_link(error, generation)
                raise CommandRejected("head_disconnected", self.link_error or str(error)) from error
            except HeadReplyError as error:
                raise CommandRejected("reset_failed", str(error)) from error
        except CommandRejected as error:
            self.audit.record("reset", source, False, code=error.code, detail=error.detail)
            raise
        self.audit.record("reset", source, True)
        return self.status()

    # ---- status ----------------------------------------------------------------------------------

    def wire(self, values: dict[str, float]) -> dict[str, float]:
        """Values as the head receives them (float32 / int16 rounding)."""
        return {a.name: a.on_wire(values[a.name]) for a in self.map.actuators}

    @staticmethod
    def fault_names(reading: HeadReading) -> list[str]:
        return [name for bit, name in rm.FAULT_NAMES.items() if reading.faults & bit]

    def status(self) -> dict[str, Any]:
        reading = self.reading
        faults = [] if self.connected else ["head_disconnected"]
        if self.head_error:
            faults.append("head_refused")
        if self.estop_latched:
            faults.append("estop_latched")
        head: dict[str, Any] = {"address": f"{self.head.host}:{self.head.port}"}
        if reading is not None:
            faults += self.fault_names(reading)
            head.update(
                enabled=bool(reading.status & rm.STATUS_ENABLED),
                safe_state=bool(reading.status & rm.STATUS_SAFE_STATE),
                estop_active=reading.estop_active,
                watchdog_tripped=bool(reading.status & rm.STATUS_WATCHDOG_TRIPPED),
                heartbeat_alive=bool(reading.status & rm.STATUS_HEARTBEAT_ALIVE),
                status_word=reading.status,
                fault_word=reading.faults,
                read_at_s=self.reading_time_s,
            )
        # jsonable: a command register written by another Modbus client may hold NaN.
        return jsonable(
            {
                "connected": self.connected,
                "estop_latched": self.estop_latched,
                "estop_source": self.estop_source,
                "faults": faults,
                "link_error": self.link_error,
                "lost_reason": self.lost_reason,
                "head_error": self.head_error,
                "reconnects": self.reconnects,
                "heartbeat": self.heartbeat_counter,
                "commanded": self.wire(self.output),
                "target": self.wire(self.target),
                "actual": dict(reading.actual) if reading is not None else None,
                "readback": dict(reading.readback) if reading is not None else None,
                "head": head,
                "sequence": self.sequence.as_json() if self.sequence is not None else None,
            }
        )

    def subscribe(self) -> asyncio.Queue[dict[str, Any]]:
        queue: asyncio.Queue[dict[str, Any]] = asyncio.Queue(maxsize=4)
        self._subscribers.add(queue)
        return queue

    def unsubscribe(self, queue: asyncio.Queue[dict[str, Any]]) -> None:
        self._subscribers.discard(queue)

    def _publish(self) -> None:
        if not self._subscribers:
            return
        status = self.status()
        for queue in self._subscribers:
            if queue.full():  # a slow browser gets the newest status, not a backlog
                queue.get_nowait()
            queue.put_nowait(status)
