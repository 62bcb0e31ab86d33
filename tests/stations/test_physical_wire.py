"""Physical faults on each emulator's wire, in one process: the SCPI instrument's `SIM:FAULt`
subsystem, the Modbus bench's test block, the CAN vendor frames; and what travels is what
physical.py's pure functions say (drive and sense, the same as in a `sim://` plant)."""

from __future__ import annotations

import struct

import pytest

from hilmesh.emulators.modbus import BenchSim
from hilmesh.stations.drivers import fcbench_map as regmap
from hilmesh.stations.drivers import physical_wire as wire
from tests.stations.test_instrument import drain, make, num


def test_scpi_lines_round_trip_in_the_order_of_the_kinds() -> None:
    line = wire.scpi_insert("sensor", "V", {"value": 3.5})
    assert line == "SIM:FAUL:INS sensor,V,3.5"
    assert wire.scpi_parse(line.split(" ", 1)[1].split(",")) == (
        "sensor",
        {"signal": "V", "value": 3.5},
    )
    assert wire.scpi_insert("short", None, {}) == "SIM:FAUL:INS short,1"
    with pytest.raises(ValueError, match="no physical fault 'melt'"):
        wire.scpi_parse(["melt"])
    assert wire.kinds_from("open,short,bogus") == ("open", "short")
    assert wire.kinds_text(()) == "NONE"


def test_the_instrument_takes_open_short_and_sensor_and_refuses_the_rest() -> None:
    inst, _ = make()
    assert inst.handle("SIM:FAUL:CAT?") == "open,short,sensor"
    inst.handle("OUTP ON;:SINK:CURR 10")
    v0, i0 = num(inst.handle("MEAS:VOLT?")), num(inst.handle("MEAS:CURR?"))
    assert i0 == pytest.approx(-10.0)  # source_positive: a sink reads negative
    inst.handle("SIM:FAUL:INS short,1")
    assert num(inst.handle("MEAS:VOLT?")) == pytest.approx(v0 * 5 / 6, rel=1e-6)
    inst.handle("SIM:FAUL:INS open")
    assert num(inst.handle("MEAS:CURR?")) == 0.0
    assert inst.handle("SIM:FAUL?") == "short,open"
    inst.handle("SIM:FAUL:CLE")
    inst.handle("SIM:FAUL:INS sensor,I,0")
    assert num(inst.handle("MEAS:CURR?")) == 0.0 and num(inst.handle("MEAS:VOLT?")) > 10
    inst.handle("SIM:FAUL:INS stall")
    inst.handle("SIM:FAUL:INS short,6")
    errors = drain(inst)
    assert len(errors) == 2 and all(e.startswith("-222,") for e in errors), errors
    assert "whole number of cells from 1 to 5" in errors[1]


def _write(bench: BenchSim, address: int, value: int) -> bytes:
    return bench.handle(1, struct.pack(">BHH", 6, address, value))


def test_the_bench_starves_through_its_test_block() -> None:
    bench = BenchSim()
    kinds = bench.handle(1, struct.pack(">BHH", 3, regmap.FAULT_KINDS.address, 2))
    assert wire.unmask(kinds[2] << 8 | kinds[3]) == ("starve",)
    bench.handle(1, struct.pack(">BHH", 5, regmap.VALVE.address, 0xFF00))
    bench.feed_power(2000.0)
    assert bench.valve_open() and bench.registers[regmap.PRESSURE.address] > 0
    starve = wire.mask(["starve"])
    assert _write(bench, regmap.FAULT_ACTIVE.address, starve)[0] == 6
    coils = bench.handle(1, struct.pack(">BHH", 1, regmap.VALVE.address, 1))
    assert coils[2] == 0  # the valve reads closed whatever was written
    assert bench.registers[regmap.PRESSURE.address] == 0
    refused = _write(bench, regmap.FAULT_ACTIVE.address, wire.mask(["open"]))
    assert refused == bytes((0x86, 0x03))  # a fault this bench cannot have
    _write(bench, regmap.FAULT_ACTIVE.address, 0)
    assert bench.valve_open()


def test_can_frames_round_trip() -> None:
    data = wire.can_command(wire.INSERT, "motor", "sensor", "T", 7.0)
    assert wire.can_parse_command("motor", data) == (
        wire.INSERT,
        "sensor",
        {"signal": "T", "value": 7.0},
    )
    clear = wire.can_command(wire.CLEAR, "motor", "sensor")
    assert wire.can_parse_command("motor", clear) == (wire.CLEAR, "sensor", {})
    assert wire.can_parse_status(wire.can_status(["stall", "sensor"], ["stall"])) == (
        ("sensor", "stall"),
        ("stall",),
    )
    with pytest.raises(ValueError):
        wire.can_parse_command("motor", b"\x09\x00\x00\x00\x00\x00\x00\x00")
