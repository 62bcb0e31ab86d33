"""CAN maps: the built-in ones load, and every mistake in a map or its DBC is one line naming
the file and the key, at start (when the driver is built)."""

from __future__ import annotations

from pathlib import Path

import pytest

from hilmesh.errors import ConfigError
from hilmesh.stations.drivers import driver_for_url
from hilmesh.stations.drivers.can.mapping import MAP_DIR, builtin_maps, load_map

MOTOR = (MAP_DIR / "motor-inverter.toml").read_text(encoding="utf-8")
DBC = (MAP_DIR.parent / "dbc" / "motor_inverter.dbc").resolve()


def test_builtin_maps_load_with_units_checked() -> None:
    assert set(builtin_maps()) >= {"motor-inverter", "bms-battery"}
    motor = load_map("motor-inverter")
    status = {s.name: s for s in motor.measurements["INV_Status"].signals}
    assert status["T"].unit == "N*m" and status["T"].factor == 1.0
    assert status["Omega"].factor == pytest.approx(2 * 3.141592653589793 / 60)
    torque = motor.command_of("theta")
    assert torque is not None and torque[1].factor == pytest.approx(0.01)  # percent
    assert motor.commands["INV_Command"].cycle == pytest.approx(0.01)  # GenMsgCycleTime
    assert motor.measurements["INV_Status"].timeout == pytest.approx(0.05)
    assert motor.measurements["INV_DcBus"].protection.checksum is None
    battery = load_map("bms-battery")
    assert battery.measurements["BMS_Pack"].multiplexed
    assert battery.handshake is not None and battery.handshake.name(2) == "CLOSED"


def write(tmp_path: Path, text: str, dbc: Path = DBC) -> str:
    path = tmp_path / "map.toml"
    path.write_text(text.replace('"../dbc/motor_inverter.dbc"', f'"{dbc}"'), encoding="utf-8")
    return str(path)


@pytest.mark.parametrize(
    ("old", "new", "what"),
    [
        ('theta = "INV_TorqueRequest"', 'theta = "INV_TorqueReq"', "no signal 'INV_TorqueReq'"),
        ("[commands.DYNO_Command]", "[commands.DYNO_Cmd]", "no message 'DYNO_Cmd'"),
        (
            'T = { signal = "INV_Torque", unit = "N*m" }',
            'T = "INV_Torque"',
            "'Nm', which does not carry T",
        ),
        ('I = "INV_DcCurrent", ', "", r"output\(s\) I in no measurement"),
        ('Omega = "DYNO_SpeedRequest", ', "", r"input\(s\) Omega carried by no command"),
        ('method = "xor"', 'method = "crc16"', "method must be one of crc8_j1850, xor"),
        ('signal = "DYNO_Checksum"', 'signal = "DYNO_SpeedRequest"', "byte-aligned byte"),
        ('counter = "DYNO_Counter"', 'counter = "SUP_VoltageRequest"', "unsigned, 1-8 bits"),
        ('"READY", "RUN"]', '"READY", "DRIVE"]', "no value 'DRIVE'"),
        ('until = "STANDBY"', 'until = "PARKED"', "no value 'PARKED'"),
        ("set = { theta = 0.0 }", "set = { torque = 0.0 }", "not a signal of a command"),
        ('component = "motor"', 'component = "jetpack"', "unknown component"),
        ('wait = "latest"', 'speed = "fast"', "unknown setting"),
        ('timeout = "50 ms"', 'timeout = "50 V"', "timeout"),
        ('{ theta = "INV_TorqueRequest" }', '{ Q = "INV_TorqueRequest" }', "no signal 'Q'"),
        (
            '{ theta = "INV_TorqueRequest" }',
            '{ theta = { signal = "INV_TorqueRequest", unit = "A" } }',
            "'A', which does not carry theta",
        ),
        (
            '{ theta = "INV_TorqueRequest" }',
            '{ theta = { signal = "INV_TorqueRequest", unit = "amps" } }',
            "unit",
        ),
    ],
)
def test_map_mistakes_are_one_line(tmp_path: Path, old: str, new: str, what: str) -> None:
    assert old in MOTOR, old
    path = write(tmp_path, MOTOR.replace(old, new, 1))
    with pytest.raises(ConfigError, match=what) as info:
        load_map(path)
    assert "\n" not in str(info.value)
    assert str(info.value).startswith(path) or str(info.value).startswith(str(DBC))


def test_dbc_problems(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="cannot read DBC"):
        load_map(write(tmp_path, MOTOR, tmp_path / "missing.dbc"))
    broken = tmp_path / "broken.dbc"
    broken.write_text(DBC.read_text().replace("BO_ 257 DYNO_Command: 8 HIL", "BO_ 257 :"))
    with pytest.raises(ConfigError, match="not a valid DBC"):
        load_map(write(tmp_path, MOTOR, broken))
    lacking = tmp_path / "lacking.dbc"  # the DBC of another firmware, without the speed signal
    lacking.write_text(DBC.read_text().replace("INV_Speed", "INV_Rpm"))
    with pytest.raises(ConfigError, match="no signal 'INV_Speed' in INV_Status"):
        driver_for_url(f"can+virtual://x?map=motor-inverter&dbc={lacking}")
    with pytest.raises(ConfigError, match="no packaged CAN map"):
        load_map("nosuch")


def test_driver_url_mistakes() -> None:
    for url, what in (
        ("can+virtual://x", "needs map="),
        ("can+virtual://x?map=motor-inverter&wait=soon", "latest or next"),
        ("can+virtual://x?map=motor-inverter&bad_limit=0", "bad_limit"),
        ("can+virtual://x?map=motor-inverter&colour=red", "unknown setting"),
        ("can+://x?map=motor-inverter", "unknown scheme|no python-can interface"),
    ):
        with pytest.raises(Exception, match=what) as info:
            driver_for_url(url)
        assert "\n" not in str(info.value)
