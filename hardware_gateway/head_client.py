"""Typed Modbus TCP access to the head controller, through the register map (pymodbus 3.16 async client).

This is the only module that talks Modbus for the gateway. It turns actuator values into register
writes (one request per contiguous span) and the controller's registers back into a `HeadReading`.
Two kinds of failure stay apart, as pymodbus keeps them apart: a `ModbusException` (no connection,
timeout, broken frame) means the link is gone and the caller reconnects; a device reply with
`isError()` (the controller refused, e.g. ILLEGAL ADDRESS) raises `HeadReplyError` and the link stays.
pymodbus' own reconnect is switched off (`reconnect_delay=0`): the gateway reconnects with its own
backoff so it can stop a sequence and report the loss first.
"""

from __future__ import annotations

from dataclasses import dataclass

from pymodbus.client import AsyncModbusTcpClient
from pymodbus.exceptions import ConnectionException

from hardware_gateway import register_map as rm


class HeadReplyError(Exception):
    """The controller answered a request with a Modbus exception response."""


@dataclass(frozen=True)
class HeadReading:
    """One poll of the controller: positions in each actuator's unit, raw status and fault words."""

    actual: dict[str, float]
    readback: dict[str, float]  # the command registers as the controller holds them now
    status: int
    faults: int
    estop_active: bool
    enable_coil: bool


class HeadClient:
    """Reads and writes the head controller's registers as named actuator values."""

    def __init__(self, register_map: rm.RegisterMap, host: str, port: int, timeout_s: float = 0.5) -> None:
        self.map = register_map
        self.host, self.port, self.timeout_s = host, port, timeout_s
        self._client: AsyncModbusTcpClient | None = None
        self.generation = 0  # counts connections, so a failure can be traced to the one it came from
        # Actuators whose registers touch, grouped so that each group is one request and one codec call.
        self._command_groups = _groups(register_map.actuators, "address")
        self._actual_groups = _groups(register_map.actuators, "actual_address")
        self._input_spans = rm.contiguous_spans(
            [(a.actual_address, a.register_count) for a in register_map.actuators]
            + [(register_map.status_register, 1), (register_map.fault_register, 1)]
        )
        coils = [register_map.enable_coil, register_map.estop_coil, register_map.fault_reset_coil]
        self._coil_span = (min(coils), max(coils) - min(coils) + 1)

    @property
    def connected(self) -> bool:
        return self._client is not None and self._client.connected

    async def connect(self) -> bool:
        """Open a fresh connection (a closed pymodbus client is not reused); False if refused."""
        self.close()
        self.generation += 1
        self._client = AsyncModbusTcpClient(
            self.host,
            port=self.port,
            timeout=self.timeout_s,
            retries=0,
            reconnect_delay=0,
            trace_connect=self._connection_changed,
        )
        return bool(await self._client.connect())

    def _connection_changed(self, connected: bool) -> None:
        # pymodbus 3.16 leaves a request in flight waiting for its full timeout when the connection
        # drops; fail it now, so a dead head is reported at once rather than after the timeout.
        if connected or self._client is None:
            return
        future = getattr(self._client.ctx, "response_future", None)
        if future is not None and not future.done():
            future.set_exception(ConnectionException(f"connection to {self.host}:{self.port} lost"))

    def close(self) -> None:
        if self._client is not None:
            self._client.close()
            self._client = None

    def _live(self) -> AsyncModbusTcpClient:
        if self._client is None or not self._client.connected:
            raise ConnectionException(f"not connected to the head at {self.host}:{self.port}")
        return self._client

    @staticmethod
    def _checked(reply, what: str):
        if reply.isError():
            raise HeadReplyError(f"head refused {what}: {reply}")
        return reply

    async def _read_span(self, kind: str, address: int, count: int) -> list[int]:
        client, device = self._live(), self.map.device_id
        read = client.read_input_registers if kind == "input" else client.read_holding_registers
        reply = self._checked(
            await read(address, count=count, device_id=device), f"reading {kind} {address}+{count}"
        )
        return list(reply.registers)

    async def write_commands(self, values: dict[str, float]) -> None:
        """Write every actuator's command register; `values` must name every actuator of the map."""
        client = self._live()
        for address, actuators in self._command_groups:
            registers = rm.encode_block(actuators, [values[a.name] for a in actuators])
            self._checked(
                await client.write_registers(address, registers, device_id=self.map.device_id),
                f"command write at {address}",
            )

    async def write_heartbeat(self, counter: int) -> None:
        reply = await self._live().write_register(
            self.map.heartbeat_register, counter & 0xFFFF, device_id=self.map.device_id
        )
        self._checked(reply, "heartbeat")

    async def write_coil(self, address: int, value: bool) -> None:
        reply = await self._live().write_coil(address, value, device_id=self.map.device_id)
        self._checked(reply, f"coil {address}")

    async def read_coils(self) -> dict[str, bool]:
        start, count = self._coil_span
        reply = self._checked(
            await self._live().read_coils(start, count=count, device_id=self.map.device_id), "coils"
        )
        bits = reply.bits
        return {
            "enable": bool(bits[self.map.enable_coil - start]),
            "estop": bool(bits[self.map.estop_coil - start]),
            "fault_reset": bool(bits[self.map.fault_reset_coil - start]),
        }

    async def read(self) -> HeadReading:
        """Poll positions, command read-back, status, faults, the e-stop input and the enable coil."""
        inputs: dict[int, int] = {}
        for address, count in self._input_spans:
            inputs.update(
                zip(
                    range(address, address + count),
                    await self._read_span("input", address, count),
                    strict=True,
                )
            )
        readback: dict[str, float] = {}
        for address, actuators in self._command_groups:
            count = sum(a.register_count for a in actuators)
            registers = await self._read_span("holding", address, count)
            readback.update(
                zip([a.name for a in actuators], rm.decode_block(actuators, registers), strict=True)
            )
        client, device = self._live(), self.map.device_id
        estop = self._checked(
            await client.read_discrete_inputs(self.map.estop_input, count=1, device_id=device), "e-stop input"
        )
        coils = await self.read_coils()

        actual: dict[str, float] = {}
        for address, actuators in self._actual_groups:
            registers = [inputs[address + i] for i in range(sum(a.register_count for a in actuators))]
            actual.update(
                zip([a.name for a in actuators], rm.decode_block(actuators, registers), strict=True)
            )
        return HeadReading(
            actual={a.name: actual[a.name] for a in self.map.actuators},
            readback={a.name: readback[a.name] for a in self.map.actuators},
            status=inputs[self.map.status_register],
            faults=inputs[self.map.fault_register],
            estop_active=bool(estop.bits[0]),
            enable_coil=coils["enable"],
        )


def _groups(actuators: tuple[rm.Actuator, ...], field: str) -> list[tuple[int, list[rm.Actuator]]]:
    """(start address, actuators) runs of actuators whose `field` registers follow without a gap."""
    groups: list[tuple[int, list[rm.Actuator]]] = []
    end = None
    for actuator in sorted(actuators, key=lambda a: getattr(a, field)):
        start = getattr(actuator, field)
        if groups and start == end and sum(a.register_count for a in groups[-1][1]) < 120:
            groups[-1][1].append(actuator)
        else:
            groups.append((start, [actuator]))
        end = start + actuator.register_count
    return groups
