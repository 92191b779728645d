"""A simulated animatronic head controller: a Modbus TCP server that behaves like the real one.

It serves the register map's coils, discrete inputs, holding and input registers (pymodbus 3.16
`SimDevice` with four separate blocks, so coil N is bit N) and runs a fixed-rate loop that gives the
head what the gateway must cope with: first-order actuator dynamics toward the commanded positions
(clamped to the map's limits at the controller too), a watchdog on the heartbeat register that drops
the head into its safe state (every actuator back to `rest`, enable cleared, fault latched) when the
heartbeat stops changing for `watchdog_timeout_s`, and an e-stop (the `estop` coil, as a wired panel
would) that latches until `fault_reset`. `facecloning simulated-head` runs it; tests run it in a
thread and read its `snapshot()` and write log as the head's own view of what arrived on the wire.
"""

from __future__ import annotations

import asyncio
import math
import threading
import time
from collections import deque
from dataclasses import dataclass, field

from pymodbus.server import ModbusTcpServer
from pymodbus.simulator import DataType, SimData, SimDevice

from hardware_gateway import register_map as rm

FC_READ_COILS, FC_READ_DISCRETE, FC_READ_HOLDING, FC_READ_INPUT = 1, 2, 3, 4
FC_WRITE_REGISTER, FC_WRITE_REGISTERS = 6, 16


@dataclass
class HeadState:
    """What the controller is doing now (positions in each actuator's unit)."""

    actual: dict[str, float]
    target: dict[str, float]
    enabled: bool = False
    estop: bool = False
    watchdog_tripped: bool = False
    heartbeat_alive: bool = False
    status: int = 0
    faults: int = 0
    time_s: float = field(default_factory=time.monotonic)

    @property
    def safe_state(self) -> bool:
        return bool(self.status & rm.STATUS_SAFE_STATE)


class SimulatedHead:
    """The controller model; `serve()` runs the Modbus server and the physics loop until cancelled."""

    def __init__(
        self,
        register_map: rm.RegisterMap,
        time_constant_s: float = 0.05,
        tick_s: float = 0.01,
        write_log_length: int = 20000,
    ) -> None:
        self.map = register_map
        self.time_constant_s = time_constant_s
        self.tick_s = tick_s
        rest = register_map.rest_pose
        self._state = HeadState(actual=dict(rest), target=dict(rest))
        self._last_beat_s: float | None = None
        self._last_beat_value: int | None = None
        self._was_alive = False
        # (monotonic time, decoded commands) for every write to the command registers: the head's
        # own record of what arrived, which the slew tests check against the limits.
        self.write_log: deque[tuple[float, dict[str, float]]] = deque(maxlen=write_log_length)
        self._holding_size = max(
            [a.address + a.register_count for a in register_map.actuators]
            + [register_map.heartbeat_register + 1]
        )
        self._input_size = max(
            [a.actual_address + a.register_count for a in register_map.actuators]
            + [register_map.status_register + 1, register_map.fault_register + 1]
        )
        self._command_registers = {
            a.address + i for a in register_map.actuators for i in range(a.register_count)
        }
        self._coil_count = (
            max(register_map.enable_coil, register_map.estop_coil, register_map.fault_reset_coil) + 1
        )
        self.server: ModbusTcpServer | None = None

    def snapshot(self) -> HeadState:
        """A copy of the current state (safe to call from another thread)."""
        state = self._state
        return HeadState(
            actual=dict(state.actual),
            target=dict(state.target),
            enabled=state.enabled,
            estop=state.estop,
            watchdog_tripped=state.watchdog_tripped,
            heartbeat_alive=state.heartbeat_alive,
            status=state.status,
            faults=state.faults,
            time_s=state.time_s,
        )

    def _device(self) -> SimDevice:
        def bits(count: int) -> list[SimData]:
            return [SimData(0, values=[False] * (16 * math.ceil(count / 16)), datatype=DataType.BITS)]

        return SimDevice(
            id=self.map.device_id,
            simdata=(
                bits(self._coil_count),
                bits(self.map.estop_input + 1),
                [SimData(0, count=self._holding_size, values=0, datatype=DataType.REGISTERS)],
                [SimData(0, count=self._input_size, values=0, datatype=DataType.REGISTERS)],
            ),
            action=self._on_access,
        )

    async def _on_access(
        self,
        function_code: int,
        start_address: int,
        address: int,
        count: int,
        registers: list[int],
        set_values: list[int] | list[bool] | None,
    ) -> None:
        """Called by pymodbus before every request: timestamps heartbeats and logs command writes."""
        if function_code not in (FC_WRITE_REGISTER, FC_WRITE_REGISTERS) or not set_values:
            return None
        after = list(registers)
        offset = address - start_address
        after[offset : offset + len(set_values)] = [int(v) for v in set_values]
        now = time.monotonic()
        beat = after[self.map.heartbeat_register - start_address]
        if (
            address <= self.map.heartbeat_register < address + len(set_values)
            and beat != self._last_beat_value
        ):
            self._last_beat_value, self._last_beat_s = beat, now
        if not self._command_registers.isdisjoint(range(address, address + len(set_values))):
            self.write_log.append((now, self._decode_commands(after, start_address)))
        return None

    def _decode_commands(self, holding: list[int], start_address: int) -> dict[str, float]:
        return {
            a.name: a.decode(
                holding[a.address - start_address : a.address - start_address + a.register_count]
            )
            for a in self.map.actuators
        }

    async def _tick(self, dt_s: float) -> None:
        server = self.server
        assert server is not None
        device, m, state = self.map.device_id, self.map, self._state
        now = time.monotonic()
        coils = await server.async_getValues(device, FC_READ_COILS, 0, self._coil_count)
        enable, estop_request, reset = coils[m.enable_coil], coils[m.estop_coil], coils[m.fault_reset_coil]
        alive = self._last_beat_s is not None and now - self._last_beat_s <= m.watchdog_timeout_s
        faults = state.faults
        if self._was_alive and not alive and not state.watchdog_tripped:
            state.watchdog_tripped = True
            faults |= rm.FAULT_WATCHDOG
        self._was_alive = alive
        if estop_request and not state.estop:
            state.estop = True
            faults |= rm.FAULT_ESTOP
        if reset:
            # A reset clears only what is no longer active: a dead heartbeat or a held e-stop stays.
            state.watchdog_tripped = state.watchdog_tripped and not alive
            state.estop = state.estop and bool(estop_request)
            faults = (rm.FAULT_WATCHDOG if state.watchdog_tripped else 0) | (
                rm.FAULT_ESTOP if state.estop else 0
            )
            await server.async_setValues(device, FC_READ_COILS, m.fault_reset_coil, [False])
        if enable and (state.watchdog_tripped or state.estop):
            # Tripping drops enable, so motion never resumes without the gateway asking again.
            enable = False
            await server.async_setValues(device, FC_READ_COILS, m.enable_coil, [False])
        motion = bool(enable) and alive and not state.watchdog_tripped and not state.estop
        if motion:
            holding = await server.async_getValues(device, FC_READ_HOLDING, 0, self._holding_size)
            for actuator, value in self._decode_commands(holding, 0).items():
                limits = m.actuator(actuator)
                if not math.isfinite(value):
                    faults |= rm.FAULT_COMMAND_NOT_FINITE
                    continue  # keep the previous target
                if limits.clamp(value) != value:
                    faults |= rm.FAULT_COMMAND_LIMIT
                state.target[actuator] = limits.clamp(value)
        else:
            state.target = dict(m.rest_pose)
        alpha = 1.0 - math.exp(-dt_s / self.time_constant_s)
        actual = {name: x + alpha * (state.target[name] - x) for name, x in state.actual.items()}
        status = (
            (rm.STATUS_ENABLED if motion else 0)
            | (0 if motion else rm.STATUS_SAFE_STATE)
            | (rm.STATUS_ESTOP if state.estop else 0)
            | (rm.STATUS_WATCHDOG_TRIPPED if state.watchdog_tripped else 0)
            | (rm.STATUS_HEARTBEAT_ALIVE if alive else 0)
        )
        inputs = [0] * self._input_size
        for actuator in m.actuators:
            inputs[actuator.actual_address : actuator.actual_address + actuator.register_count] = (
                actuator.encode(actual[actuator.name])
            )
        inputs[m.status_register], inputs[m.fault_register] = status, faults
        await server.async_setValues(device, FC_READ_INPUT, 0, inputs)
        await server.async_setValues(device, FC_READ_DISCRETE, m.estop_input, [state.estop])
        state.actual, state.enabled, state.heartbeat_alive = actual, motion, alive
        state.status, state.faults, state.time_s = status, faults, now

    async def serve(
        self, host: str = "127.0.0.1", port: int = 5020, ready: threading.Event | None = None
    ) -> None:
        """Listen on host:port and simulate until cancelled."""
        self.server = ModbusTcpServer(self._device(), address=(host, port))
        try:
            await self.server.serve_forever(background=True)
        except RuntimeError as error:  # pymodbus' way of saying the listen failed
            raise OSError(f"cannot listen on {host}:{port} (in use?)") from error
        if ready is not None:
            ready.set()
        try:
            last = time.monotonic()
            next_tick = last
            while True:
                next_tick += self.tick_s
                await asyncio.sleep(max(0.0, next_tick - time.monotonic()))
                now = time.monotonic()
                await self._tick(now - last)
                last = now
        finally:
            await self.server.shutdown()


class SimulatedHeadThread:
    """Runs a SimulatedHead on its own event loop in a daemon thread (tests, benchmarks)."""

    def __init__(self, head: SimulatedHead, host: str = "127.0.0.1", port: int = 5020) -> None:
        self.head, self.host, self.port = head, host, port
        self._loop = asyncio.new_event_loop()
        self._task: asyncio.Task[None] | None = None
        self._thread = threading.Thread(target=self._run, name="simulated-head", daemon=True)

    def _run(self) -> None:
        asyncio.set_event_loop(self._loop)
        self._task = self._loop.create_task(self.head.serve(self.host, self.port, self._ready))
        try:
            self._loop.run_until_complete(self._task)
        except asyncio.CancelledError:
            pass
        finally:
            self._loop.close()

    def start(self, timeout_s: float = 5.0) -> SimulatedHeadThread:
        self._ready = threading.Event()
        self._thread.start()
        if not self._ready.wait(timeout_s):
            raise RuntimeError(f"simulated head did not start listening on {self.host}:{self.port}")
        return self

    def stop(self) -> None:
        if self._task is not None:
            self._loop.call_soon_threadsafe(self._task.cancel)
        self._thread.join(timeout=5.0)
