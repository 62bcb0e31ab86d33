"""Physical faults in the instrument emulators, on the shipped rigs as `hilmesh up` runs them:
the SCPI cycler on a pty (battery), the fuel-cell bench's SCPI load and Modbus sub-device
(fuelcell), the CAN inverter behind socketcand (motor-can). Each fault goes in by `hilmesh ctl
RIG inject ...` through the coordinator and the station to the emulator, in the emulator's own
protocol; what it did is read back from the MCAP recording."""

from __future__ import annotations

import signal
from pathlib import Path
from typing import Any

import pytest

from hilmesh.mesh.codec import decode_obj
from hilmesh.mesh.keys import Keys
from hilmesh.record.reader import iter_messages
from tests.conftest import Inbox, Spawner, client_session, wait_until

RIGS = Path(__file__).resolve().parents[2] / "deploy" / "rigs"
pytestmark = [pytest.mark.slow, pytest.mark.timeout(300)]


def _ctl(spawn: Spawner, rig: Path, router: str, *args: str) -> tuple[int, str, str]:
    proc = spawn.hilmesh("ctl", str(rig), *args, "--connect", router, "--timeout", "10")
    code = proc.wait(60)
    return code, "\n".join(proc.lines()), proc.stderr_text()


def _up(spawn: Spawner, name: str, out: Path) -> tuple[Any, str]:
    """The shipped rig on a router of its own (a free port); the router's endpoint."""
    rig = str(RIGS / f"{name}.toml")
    up = spawn.hilmesh("up", rig, "--router", "tcp/127.0.0.1:0", "--out", str(out))
    line = up.wait_line(r"router listening on tcp/", timeout=60, stream="stderr")
    up.wait_line(r"every node ready", timeout=120, stream="stderr")
    up.wait_line(r": online at k=", timeout=60, stream="stderr")
    return up, line.split()[-1]


def _cleared(router: str, rig: str, station: str, fault: str, timeout: float = 30) -> None:
    """Wait for the station's event that `fault` was cleared (its `for` elapsed)."""
    with client_session(router) as s:
        inbox = Inbox()
        s.declare_subscriber(Keys(rig).event(station), inbox)

        def seen() -> bool:
            evs = [decode_obj(p) for p in inbox.payloads()]
            return any(e.get("kind") == "fault_cleared" and e.get("fault") == fault for e in evs)

        wait_until(seen, timeout, message=f"{fault} cleared")


def _more(router: str, rig: str, station: str, n: int = 50) -> None:
    """Wait for n more measurements of the station."""
    with client_session(router) as s:
        inbox = Inbox()
        s.declare_subscriber(Keys(rig).meas(station), inbox)
        inbox.wait_count(n, 30)


def _turning(router: str, rig: str, station: str, timeout: float = 60) -> None:
    """Wait until the dyno's shaft turns (the cycle asks for speed a few seconds in)."""
    from hilmesh.mesh.codec import decode

    with client_session(router) as s:
        inbox = Inbox()
        s.declare_subscriber(Keys(rig).meas(station), inbox)
        wait_until(
            lambda: any(abs(decode(p).signals.get("Omega", 0.0)) > 10 for p in inbox.payloads()),
            timeout,
            message="the shaft turning",
        )


Timed = list[tuple[float, dict]]


def _recorded(out: Path, name: str, what: str = "meas") -> tuple[list[dict[str, Any]], Timed]:
    """The events, and each station measurement (or command) with its log time (s)."""
    (recording,) = out.glob(f"{name}-*.mcap")
    events, meas = [], []
    for m in iter_messages(recording):
        if "/event/" in m.topic and isinstance(m.data, dict):
            events.append(m.data)
        elif m.topic.endswith(f"/{what}") and "/station/" in m.topic:
            meas.append((m.log_time / 1e9, m.data["s"]))
    return events, meas


def _between(meas: list[tuple[float, dict]], a: dict, b: dict, margin: float = 0.1) -> list[dict]:
    return [s for t, s in meas if a["wall"] + margin < t < b["wall"] - margin]


def _fault_events(events: list[dict[str, Any]], station: str) -> list[tuple[str, str | None]]:
    return [
        (e["kind"], e.get("fault"))
        for e in events
        if e.get("source") == station and e["kind"].startswith("fault_")
    ]


def test_scpi_cycler_shorted_cell_and_open_circuit(spawn: Spawner, tmp_path: Path) -> None:
    rig, out = RIGS / "battery.toml", tmp_path / "out"
    up, router = _up(spawn, "battery", out)
    # The instrument says what it takes; a dyno's stall is not among them.
    code, _, err = _ctl(spawn, rig, router, "inject", "cycler", "stall")
    assert code == 2 and "open, short, sensor" in err and "stall" in err, err
    code, _, err = _ctl(spawn, rig, router, "inject", "cycler", "short", "cells=6")
    assert code == 2 and "whole number of cells from 1 to 5" in err, err  # the emulator refuses
    code, said, err = _ctl(spawn, rig, router, "inject", "cycler", "short", "cells=1")
    assert code == 0 and "short (cells=1)" in said, err
    _more(router, "battery", "cycler")  # measured with the short in, before it is cleared
    code, said, err = _ctl(spawn, rig, router, "clear", "cycler", "short")
    assert code == 0, err
    code, said, err = _ctl(spawn, rig, router, "inject", "cycler", "open", "--for", "2 s")
    assert code == 0 and "open for 2 s" in said, err
    _cleared(router, "battery", "cycler", "open")
    _more(router, "battery", "cycler")
    up.signal(signal.SIGINT)
    assert up.wait(120) == 0, up.stderr_text()[-3000:]

    events, meas = _recorded(out, "battery")
    assert _fault_events(events, "cycler") == [
        ("fault_inserted", "short"),
        ("fault_cleared", "short"),
        ("fault_inserted", "open"),
        ("fault_cleared", "open"),
    ], events
    short_in, short_out, open_in, open_out = (
        e for e in events if e.get("source") == "cycler" and e["kind"].startswith("fault_")
    )
    before = [s["V"] for t, s in meas if t < short_in["wall"]][-20:]
    during = [s["V"] for s in _between(meas, short_in, short_out)]
    # One of six cells gone: a sixth of the voltage (a current step moves it by far less).
    assert during and max(during) < min(before) * (1 - 1 / 6) + 0.3, (before, during[:5])
    # The open circuit: no current, whatever the cycler was asked for; then it flows again.
    _, cmds = _recorded(out, "battery", "cmd")
    asked = [s["I"] for s in _between(cmds, open_in, open_out)]
    opened = _between(meas, open_in, open_out)
    assert opened and all(s["I"] == 0.0 for s in opened), opened[:5]
    # a current was asked (the cycle's, small when the vehicle stands still), and none flowed
    assert any(abs(i) > 0.05 for i in asked), asked[:10]
    after = [s["I"] for t, s in meas if t > open_out["wall"] + 0.1]
    assert any(abs(i) > 0.05 for i in after), after[:10]  # the circuit closed again by itself


@pytest.mark.alone  # real-time rigs whose faults must be seen within a few steps
def test_fuelcell_load_sensor_and_a_starved_stack(spawn: Spawner, tmp_path: Path) -> None:
    rig, out = RIGS / "fuelcell.toml", tmp_path / "out"
    up, router = _up(spawn, "fuelcell", out)
    # The load's power sensor fails (its emulator over SCPI), then the H2 supply (the Modbus
    # sub-device's test block): the driver refuses power from a starved stack, the station
    # latches, the binding falls back to its model.
    code, said, err = _ctl(
        spawn, rig, router, "inject", "fcbench", "sensor", "signal=P", "value=1234 W"
    )
    assert code == 0 and "sensor on P" in said, err
    assert _ctl(spawn, rig, router, "clear", "fcbench", "sensor")[0] == 0
    code, said, err = _ctl(spawn, rig, router, "inject", "fcbench", "starve")
    assert code == 0 and "starve" in said, err
    up.wait_line(r"fuelcell: fault at k=", timeout=30, stream="stderr")
    up.signal(signal.SIGINT)
    assert up.wait(120) == 0, up.stderr_text()[-3000:]

    events, meas = _recorded(out, "fuelcell")
    faults = _fault_events(events, "fcbench")
    assert faults[:3] == [
        ("fault_inserted", "sensor"),
        ("fault_cleared", "sensor"),
        ("fault_inserted", "starve"),
    ], faults
    s_in, s_out = [
        e for e in events if e.get("source") == "fcbench" and e["kind"].startswith("fault_")
    ][:2]
    read = _between(meas, s_in, s_out, margin=0.05)
    assert read and all(s["P"] == pytest.approx(1234.0, abs=1.0) for s in read), read[:3]
    latched = [e for e in events if e.get("source") == "fcbench" and e["kind"] == "fault"]
    assert latched and "H2 valve" in latched[0]["reason"], latched
    fell = [e for e in events if e["kind"] == "fault" and e.get("binding") == "fuelcell"]
    assert fell, [e["kind"] for e in events]


@pytest.mark.alone  # real-time rigs whose faults must be seen within a few steps
def test_can_inverter_stalled_dyno(spawn: Spawner, tmp_path: Path) -> None:
    rig, out = RIGS / "motor-can.toml", tmp_path / "out"
    up, router = _up(spawn, "motor-can", out)
    code, _, err = _ctl(spawn, rig, router, "inject", "motordyno", "open")
    assert code == 2 and "sensor, stall" in err, err  # what the inverter announced it takes
    _turning(router, "motor-can", "motordyno")
    code, said, err = _ctl(spawn, rig, router, "inject", "motordyno", "stall", "--for", "1.5 s")
    assert code == 0 and "stall for 1.5 s" in said, err
    _cleared(router, "motor-can", "motordyno", "stall")
    _more(router, "motor-can", "motordyno")
    up.signal(signal.SIGINT)
    assert up.wait(120) == 0, up.stderr_text()[-3000:]

    events, meas = _recorded(out, "motor-can")
    assert _fault_events(events, "motordyno") == [
        ("fault_inserted", "stall"),
        ("fault_cleared", "stall"),
    ], events
    s_in, s_out = (
        e for e in events if e.get("source") == "motordyno" and e["kind"].startswith("fault_")
    )
    # A frame cycle or two after the command frame, the shaft stands: speed 0, no shaft power.
    stalled = _between(meas, s_in, s_out, margin=0.1)
    assert stalled and all(abs(s["Omega"]) < 1e-9 for s in stalled), stalled[:3]
    turning = [s["Omega"] for t, s in meas if t < s_in["wall"]][-20:]
    assert any(abs(w) > 1.0 for w in turning), turning
