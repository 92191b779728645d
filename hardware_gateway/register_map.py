"""The one register map shared by the gateway and the simulated head.

A register map says, for one head controller, where every actuator's command (holding registers) and
actual position (input registers) live on the Modbus wire, how a value is encoded there (float32 over
two registers with a word order, or int16 with a scale), its unit and limits, its slew limit, and the
addresses of the enable / e-stop / fault-reset coils, the e-stop discrete input, the heartbeat holding
register and the status and fault input registers. Maps are TOML files (see
`default_register_map.toml`, the demo head's 18 actuators); limits are data, never code. Encoding
goes through pymodbus' own `convert_to_registers` / `convert_from_registers`, so what we write is what
any Modbus tool (e.g. `mbpoll -0 -B -t 4:float`) reads.
"""

from __future__ import annotations

import math
import struct
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from pymodbus.client import AsyncModbusTcpClient

from hardware_gateway.errors import ConfigError

DEFAULT_REGISTER_MAP_PATH = Path(__file__).with_name("default_register_map.toml")

# convert_to_registers / convert_from_registers are classmethods of the client mixin; any client
# class gives access to them without opening a connection.
_CODEC = AsyncModbusTcpClient
_DATATYPES = {"float32": _CODEC.DATATYPE.FLOAT32, "int16": _CODEC.DATATYPE.INT16}
REGISTER_COUNT = {"float32": 2, "int16": 1}
_INT16_RANGE = (-32768, 32767)

# Bits of the controller's status input register.
STATUS_ENABLED = 1 << 0
STATUS_SAFE_STATE = 1 << 1
STATUS_ESTOP = 1 << 2
STATUS_WATCHDOG_TRIPPED = 1 << 3
STATUS_HEARTBEAT_ALIVE = 1 << 4
# Bits of the controller's latched fault input register.
FAULT_WATCHDOG = 1 << 0
FAULT_ESTOP = 1 << 1
FAULT_COMMAND_LIMIT = 1 << 2
FAULT_COMMAND_NOT_FINITE = 1 << 3
FAULT_NAMES = {
    FAULT_WATCHDOG: "head_watchdog_tripped",
    FAULT_ESTOP: "head_estop",
    FAULT_COMMAND_LIMIT: "head_command_outside_limits",
    FAULT_COMMAND_NOT_FINITE: "head_command_not_finite",
}


@dataclass(frozen=True)
class Actuator:
    """One actuator: where its command and actual position live, how they are encoded, its limits.

    `min`/`max`/`rest` are in `unit`; `max_rate_per_s` is the slew limit in `unit` per second.
    On the wire a value is `value / scale`, as float32 (2 registers) or int16 (1 register).
    """

    name: str
    unit: str
    min: float
    max: float
    rest: float
    max_rate_per_s: float
    address: int
    actual_address: int
    type: Literal["float32", "int16"] = "float32"
    word_order: Literal["big", "little"] = "big"
    scale: float = 1.0

    @property
    def register_count(self) -> int:
        return REGISTER_COUNT[self.type]

    def clamp(self, value: float) -> float:
        return min(max(value, self.min), self.max)

    def encode(self, value: float) -> list[int]:
        """Registers carrying `value` (in `unit`), as written to the holding/input registers."""
        wire = value / self.scale
        if self.type == "int16":
            wire = int(min(max(round(wire), _INT16_RANGE[0]), _INT16_RANGE[1]))
        return _CODEC.convert_to_registers(wire, _DATATYPES[self.type], word_order=self.word_order)

    def decode(self, registers: list[int]) -> float:
        """The value (in `unit`) carried by `registers` (exactly `register_count` of them)."""
        wire = _CODEC.convert_from_registers(registers, _DATATYPES[self.type], word_order=self.word_order)
        return float(wire) * self.scale  # type: ignore[arg-type]

    def on_wire(self, value: float) -> float:
        """`value` rounded as the wire carries it (float32 or int16 steps): what a reader gets back."""
        if self.type == "float32":
            # Same result as decode(encode(value)) (tested), without pymodbus' per-call overhead:
            # status and responses round 13 values each time.
            return struct.unpack(">f", struct.pack(">f", value / self.scale))[0] * self.scale
        return self.decode(self.encode(value))

    def as_json(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "unit": self.unit,
            "address": self.address,
            "actual_address": self.actual_address,
            "type": self.type,
            "word_order": self.word_order,
            "scale": self.scale,
            "min": self.min,
            "max": self.max,
            "rest": self.rest,
            "max_rate_per_s": self.max_rate_per_s,
        }


def encode_block(actuators: list[Actuator], values: list[float]) -> list[int]:
    """Registers of adjacent actuators in address order; one pymodbus call when they share a format."""
    first = actuators[0]
    if first.type == "float32" and all(
        (a.type, a.word_order, a.scale) == (first.type, first.word_order, first.scale) for a in actuators
    ):
        wire = [v / first.scale for v in values]
        return _CODEC.convert_to_registers(wire, _DATATYPES["float32"], word_order=first.word_order)
    return [register for a, v in zip(actuators, values, strict=True) for register in a.encode(v)]


def decode_block(actuators: list[Actuator], registers: list[int]) -> list[float]:
    """Inverse of `encode_block`."""
    first = actuators[0]
    if (
        len(actuators) > 1
        and first.type == "float32"
        and all(
            (a.type, a.word_order, a.scale) == (first.type, first.word_order, first.scale) for a in actuators
        )
    ):
        wire = _CODEC.convert_from_registers(registers, _DATATYPES["float32"], word_order=first.word_order)
        return [float(w) * first.scale for w in wire]  # type: ignore[union-attr]
    values, offset = [], 0
    for actuator in actuators:
        values.append(actuator.decode(registers[offset : offset + actuator.register_count]))
        offset += actuator.register_count
    return values


@dataclass(frozen=True)
class RegisterMap:
    """A head controller's complete register layout (0-based Modbus addresses)."""

    device_id: int
    actuators: tuple[Actuator, ...]
    enable_coil: int
    estop_coil: int
    fault_reset_coil: int
    estop_input: int
    heartbeat_register: int
    heartbeat_period_s: float
    watchdog_timeout_s: float
    status_register: int
    fault_register: int
    source: str = "<memory>"

    @property
    def names(self) -> list[str]:
        return [actuator.name for actuator in self.actuators]

    def actuator(self, name: str) -> Actuator:
        for actuator in self.actuators:
            if actuator.name == name:
                return actuator
        raise KeyError(name)

    @property
    def rest_pose(self) -> dict[str, float]:
        return {a.name: a.rest for a in self.actuators}

    def as_json(self) -> dict[str, Any]:
        return {
            "device_id": self.device_id,
            "source": self.source,
            "actuators": [a.as_json() for a in self.actuators],
            "coils": {
                "enable": self.enable_coil,
                "estop": self.estop_coil,
                "fault_reset": self.fault_reset_coil,
            },
            "discrete_inputs": {"estop_active": self.estop_input},
            "heartbeat": {
                "register": self.heartbeat_register,
                "period_s": self.heartbeat_period_s,
                "watchdog_timeout_s": self.watchdog_timeout_s,
            },
            "input_registers": {"status": self.status_register, "fault": self.fault_register},
        }


def contiguous_spans(blocks: list[tuple[int, int]]) -> list[tuple[int, int]]:
    """Merge (address, count) blocks into the fewest (address, count) spans without gaps.

    Only touching blocks merge: a real controller may answer ILLEGAL ADDRESS for registers in a gap,
    and a write spanning a gap would overwrite whatever lives there.
    """
    spans: list[list[int]] = []
    for address, count in sorted(blocks):
        if spans and spans[-1][0] + spans[-1][1] == address and spans[-1][1] + count <= 120:
            spans[-1][1] += count
        else:
            spans.append([address, count])
    return [(a, c) for a, c in spans]


def _require(table: dict[str, Any], key: str, kind: type | tuple[type, ...], where: str) -> Any:
    if key not in table:
        raise ConfigError(f"register map: {where} is missing '{key}'")
    value = table[key]
    if isinstance(value, bool) or not isinstance(value, kind):
        raise ConfigError(f"register map: {where}.{key} must be {getattr(kind, '__name__', 'a number')}")
    return value


def _number(table: dict[str, Any], key: str, where: str, default: float | None = None) -> float:
    if key not in table and default is not None:
        return float(default)
    value = float(_require(table, key, (int, float), where))
    if not math.isfinite(value):
        raise ConfigError(f"register map: {where}.{key} is not finite")
    return value


def _address(table: dict[str, Any], key: str, where: str) -> int:
    value = _require(table, key, int, where)
    if not 0 <= value <= 65535:
        raise ConfigError(f"register map: {where}.{key}={value} is outside 0..65535")
    return value


def _parse_actuator(entry: dict[str, Any], defaults: dict[str, Any], index: int) -> Actuator:
    where = f"actuators[{index}]"
    name = _require(entry, "name", str, where)
    where = f"actuator '{name}'"
    kind = entry.get("type", defaults.get("type", "float32"))
    if kind not in _DATATYPES:
        raise ConfigError(f"register map: {where} has type '{kind}', expected float32 or int16")
    word_order = entry.get("word_order", defaults.get("word_order", "big"))
    if word_order not in ("big", "little"):
        raise ConfigError(f"register map: {where} has word_order '{word_order}', expected big or little")
    scale = _number(entry, "scale", where, default=defaults.get("scale", 1.0))
    low, high = _number(entry, "min", where), _number(entry, "max", where)
    rest = _number(entry, "rest", where, default=0.0)
    rate = _number(entry, "max_rate_per_s", where)
    if not low < high:
        raise ConfigError(f"register map: {where} has min {low} not below max {high}")
    if not low <= rest <= high:
        raise ConfigError(f"register map: {where} has rest {rest} outside [{low}, {high}]")
    if rate <= 0 or scale <= 0:
        raise ConfigError(f"register map: {where} needs a positive max_rate_per_s and scale")
    if kind == "int16" and not (_INT16_RANGE[0] <= low / scale and high / scale <= _INT16_RANGE[1]):
        raise ConfigError(f"register map: {where} limits do not fit int16 with scale {scale}")
    return Actuator(
        name=name,
        unit=_require(entry, "unit", str, where),
        min=low,
        max=high,
        rest=rest,
        max_rate_per_s=rate,
        address=_address(entry, "address", where),
        actual_address=_address(entry, "actual_address", where),
        type=kind,
        word_order=word_order,
        scale=scale,
    )


def _check_overlaps(blocks: list[tuple[int, int, str]], table: str) -> None:
    taken: dict[int, str] = {}
    for address, count, owner in blocks:
        for register in range(address, address + count):
            if register in taken:
                raise ConfigError(
                    f"register map: {table} {register} is used by both {taken[register]} and {owner}"
                )
            taken[register] = owner


def parse_register_map(data: dict[str, Any], source: str = "<memory>") -> RegisterMap:
    """Validate a register map given as the parsed TOML tables; raises ConfigError naming the problem."""
    actuators_raw = data.get("actuators")
    if not isinstance(actuators_raw, list) or not actuators_raw:
        raise ConfigError("register map: needs at least one [[actuators]] entry")
    defaults = data.get("defaults", {})
    actuators = tuple(_parse_actuator(entry, defaults, i) for i, entry in enumerate(actuators_raw))
    names = [a.name for a in actuators]
    duplicates = sorted({n for n in names if names.count(n) > 1})
    if duplicates:
        raise ConfigError(f"register map: actuator names repeated: {', '.join(duplicates)}")
    coils = data.get("coils", {})
    inputs = data.get("discrete_inputs", {})
    heartbeat = data.get("heartbeat", {})
    input_registers = data.get("input_registers", {})
    register_map = RegisterMap(
        device_id=int(_require(data, "device_id", int, "top level")),
        actuators=actuators,
        enable_coil=_address(coils, "enable", "[coils]"),
        estop_coil=_address(coils, "estop", "[coils]"),
        fault_reset_coil=_address(coils, "fault_reset", "[coils]"),
        estop_input=_address(inputs, "estop_active", "[discrete_inputs]"),
        heartbeat_register=_address(heartbeat, "register", "[heartbeat]"),
        heartbeat_period_s=_number(heartbeat, "period_s", "[heartbeat]"),
        watchdog_timeout_s=_number(heartbeat, "watchdog_timeout_s", "[heartbeat]"),
        status_register=_address(input_registers, "status", "[input_registers]"),
        fault_register=_address(input_registers, "fault", "[input_registers]"),
        source=source,
    )
    if not 0 <= register_map.device_id <= 247:
        raise ConfigError(f"register map: device_id {register_map.device_id} is outside 0..247")
    if not 0 < 2 * register_map.heartbeat_period_s <= register_map.watchdog_timeout_s:
        # Two beats per watchdog window, so one late beat never trips the head.
        raise ConfigError(
            "register map: heartbeat period_s must be positive and at most half watchdog_timeout_s"
        )
    _check_overlaps(
        [(a.address, a.register_count, a.name) for a in actuators]
        + [(register_map.heartbeat_register, 1, "heartbeat")],
        "holding register",
    )
    _check_overlaps(
        [(a.actual_address, a.register_count, a.name) for a in actuators]
        + [(register_map.status_register, 1, "status"), (register_map.fault_register, 1, "fault")],
        "input register",
    )
    _check_overlaps(
        [
            (register_map.enable_coil, 1, "enable"),
            (register_map.estop_coil, 1, "estop"),
            (register_map.fault_reset_coil, 1, "fault_reset"),
        ],
        "coil",
    )
    return register_map


def load_register_map(path: str | Path | None = None) -> RegisterMap:
    """Read and validate a TOML register map; None means the demo head's default map."""
    path = Path(path) if path is not None else DEFAULT_REGISTER_MAP_PATH
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError as error:
        raise ConfigError(f"register map {path} does not exist") from error
    except tomllib.TOMLDecodeError as error:
        raise ConfigError(f"register map {path} is not valid TOML: {error}") from error
    return parse_register_map(data, source=str(path))
