"""Register map: the demo map matches the engine contract, and values encode to IEEE-754 / int16 bits."""

from __future__ import annotations

import re
import struct
from pathlib import Path

import numpy as np
import pytest

from hardware_gateway.errors import ConfigError
from hardware_gateway.register_map import (
    DEFAULT_REGISTER_MAP_PATH,
    decode_block,
    encode_block,
    load_register_map,
)

ENGINE_API = Path(__file__).resolve().parents[2] / "docs" / "engine-api.md"


def contract_actuators() -> list[tuple[str, str, float, float, float]]:
    """The 18-actuator table of docs/engine-api.md: (name, unit, min, max, rest), in order."""
    section = ENGINE_API.read_text().split("## The demo head's 18 actuators")[1]
    rows = re.findall(
        r"^\| (\w+) \| (\w+) \| (-?[\d.]+) \| (-?[\d.]+) \| (-?[\d.]+) \|$", section, re.MULTILINE
    )
    return [(n, u, float(lo), float(hi), float(r)) for n, u, lo, hi, r in rows]


def test_default_map_is_the_contract_table_and_the_demo_head():
    table = contract_actuators()
    assert len(table) == 18
    register_map = load_register_map()
    assert [(a.name, a.unit, a.min, a.max, a.rest) for a in register_map.actuators] == table
    # The demo bundle's head (what `facecloning demo build` writes) is the head this map drives: a pose
    # of the demo bundle sent through the gateway is never refused for a name or range it lacks.
    from worker.engine.demo.mechanism import ACTUATORS

    assert [(a.name, a.unit, a.min, a.max, a.rest) for a in ACTUATORS] == table


def test_float32_big_endian_words_are_ieee754():
    jaw = load_register_map().actuator("jaw_open")
    for value in (1.0, -6.0, 3.25, 12.0, 0.1):
        high, low = struct.unpack(">HH", struct.pack(">f", value))
        assert jaw.encode(value) == [high, low]
        assert jaw.decode([high, low]) == struct.unpack(">f", struct.pack(">f", value))[0]
    assert jaw.encode(1.0) == [0x3F80, 0x0000]


def test_block_codec_and_wire_rounding_agree_with_per_value_pymodbus_conversion():
    register_map = load_register_map()
    rng = np.random.default_rng(7)
    actuators = list(register_map.actuators)
    values = [float(v) for v in rng.uniform(-6, 12, size=len(actuators))]
    per_value = [register for a, v in zip(actuators, values, strict=True) for register in a.encode(v)]
    assert encode_block(actuators, values) == per_value
    assert decode_block(actuators, per_value) == [
        a.decode(a.encode(v)) for a, v in zip(actuators, values, strict=True)
    ]
    assert [a.on_wire(v) for a, v in zip(actuators, values, strict=True)] == decode_block(
        actuators, per_value
    )


def _edited_map(tmp_path, old: str, new: str) -> Path:
    text = DEFAULT_REGISTER_MAP_PATH.read_text()
    assert text.count(old) == 1, old
    path = tmp_path / "map.toml"
    path.write_text(text.replace(old, new))
    return path


def test_little_word_order_and_int16_scale(tmp_path):
    jaw_name = 'name = "jaw_open"'
    jaw = load_register_map(_edited_map(tmp_path, jaw_name, jaw_name + '\nword_order = "little"')).actuator(
        "jaw_open"
    )
    assert jaw.encode(1.0) == [0x0000, 0x3F80]
    assert jaw.decode([0x0000, 0x3F80]) == 1.0
    jaw = load_register_map(
        _edited_map(tmp_path, jaw_name, jaw_name + '\ntype = "int16"\nscale = 0.01')
    ).actuator("jaw_open")
    assert jaw.encode(3.25) == [325]
    assert jaw.encode(-4.0) == [65536 - 400]  # two's complement on the wire
    assert jaw.decode([65536 - 400]) == pytest.approx(-4.0)
    assert jaw.on_wire(3.254) == pytest.approx(3.25)


@pytest.mark.parametrize(
    ("old", "new", "message"),
    [
        ("address = 12\nactual_address = 12", "address = 10\nactual_address = 12", "used by both"),
        ("min = 0.0\nmax = 25.0", "min = 30.0\nmax = 25.0", "not below max"),
        ('name = "jaw_open"', 'name = "jaw_open"\ntype = "float64"', "expected float32 or int16"),
        ("period_s = 0.1 ", "period_s = 0.3 ", "at most half"),
        ("device_id = 1", "device_id = 300", "outside 0..247"),
    ],
)
def test_bad_maps_are_refused_with_a_reason(tmp_path, old, new, message):
    with pytest.raises(ConfigError, match=message):
        load_register_map(_edited_map(tmp_path, old, new))


def test_missing_map_file_is_an_input_error(tmp_path):
    with pytest.raises(ConfigError, match="does not exist"):
        load_register_map(tmp_path / "nope.toml")
