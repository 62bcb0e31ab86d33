"""The station's own limits as tunables, on a StationCore with a real sim:// driver and a
hand-driven clock: units checked by pint, inward only, each change a `tuned` event, the new
envelope in force at the next command, anything else refused with the list."""

from __future__ import annotations

import math
from typing import Any

import pytest

from hilmesh.errors import ConfigError
from hilmesh.mesh.codec import encode_obj
from hilmesh.stations.daemon.core import ARMED, FAULT
from hilmesh.stations.daemon.tunables import catalogue, check_declared
from tests.stations.test_station_core import Rig

DECLARED = ("limits.I", "limits.V", "rate_limits.I", "cmd_timeout")


def _rig() -> Rig:
    r = Rig(rates={"I": 1000.0})
    r.core.tunable = DECLARED
    return r


def _ctl(r: Rig, **body: Any) -> dict[str, Any]:
    return r.core.ctl(encode_obj(body))


def test_the_catalogue_and_a_rig_naming_another() -> None:
    known = catalogue({"I": "A", "V": "V"}, ("I",))
    assert known == {
        "limits.I": "A",
        "limits.V": "V",
        "rate_limits.I": "(A)/s",
        "cmd_timeout": "s",
    }
    with pytest.raises(ConfigError, match=r"unknown tunable 'limits.T' \(tunables: limits.I, "):
        check_declared(["limits.T"], known, "rig.toml", "stations.cycler.tunable")


def test_a_tightened_current_window_clamps_the_next_command_and_is_an_event() -> None:
    r = _rig()
    assert _ctl(r, op="arm")["state"] == ARMED
    r.cmd(0, 0.0)
    reply = _ctl(r, op="set", name="limits.I", value="[-50 A, 5000 mA]")
    assert reply["ok"] and reply["old"] == [-150.0, 150.0] and reply["new"] == [-50.0, 5.0]
    assert reply["unit"] == "A" and reply["name"] == "cycler.limits.I"
    for k in range(1, 5):
        r.cmd(k, 8.0)
    assert r.meas[-1].signals["I"] == 5.0  # clamped to the tuned window
    tuned = [e for e in r.events if e["kind"] == "tuned"]
    assert [(e["name"], e["old"], e["new"], e["unit"]) for e in tuned] == [
        ("cycler.limits.I", [-150.0, 150.0], [-50.0, 5.0], "A")
    ]
    # ... and back to the rig's window, never beyond it.
    assert _ctl(r, op="set", name="limits.I", value="[-150 A, 150 A]")["ok"]
    wider = _ctl(r, op="set", name="limits.I", value="[-150 A, 151 A]")
    assert not wider["ok"] and "a limit may only move inward" in wider["error"]


def test_a_tightened_voltage_window_latches_on_the_next_measurement() -> None:
    r = _rig()
    _ctl(r, op="arm")
    r.cmd(0, 0.0)
    v = r.meas[-1].signals["V"]
    assert _ctl(r, op="set", name="limits.V", value=f"[7.2 V, {v - 0.1} V]")["ok"]
    r.cmd(1, 0.0)
    assert r.core.state == FAULT and "outside" in (r.core.fault or "")


def test_rate_limit_and_command_timeout_inward_with_units() -> None:
    r = _rig()
    reply = _ctl(r, op="set", name="rate_limits.I", value="100 A/s")
    assert reply["ok"] and reply["old"] == 1000.0 and reply["new"] == 100.0
    _ctl(r, op="arm")
    r.cmd(0, 0.0)
    r.cmd(1, 50.0)
    assert r.meas[-1].signals["I"] == pytest.approx(1.0)  # 100 A/s x 10 ms
    assert not _ctl(r, op="set", name="rate_limits.I", value="2000 A/s")["ok"]
    bad = _ctl(r, op="set", name="rate_limits.I", value="3 V")
    assert not bad["ok"] and "rate_limits.I" in bad["error"]
    reply = _ctl(r, op="set", name="cmd_timeout", value="250 ms")
    assert reply["ok"] and reply["old"] == 1.0 and reply["new"] == 0.25
    r.now = 0.3
    r.core.tick()
    assert r.core.state != ARMED  # the tuned timeout fired
    assert not _ctl(r, op="set", name="cmd_timeout", value="5 s")["ok"]


def test_anything_else_is_refused_with_the_list_and_get_answers_every_one() -> None:
    r = _rig()
    reply = _ctl(r, op="set", name="miss_limit", value="3")
    assert not reply["ok"]
    assert reply["error"] == (
        "cycler.miss_limit is not tunable (tunables: cycler.limits.I, cycler.limits.V, "
        "cycler.rate_limits.I, cycler.cmd_timeout)"
    )
    r.core.tunable = ("limits.I",)  # declared by the rig: only that one
    assert not _ctl(r, op="set", name="cmd_timeout", value="1 s")["ok"]
    got = _ctl(r, op="get")["tunables"]
    assert got == {"cycler.limits.I": {"value": [-150.0, 150.0], "unit": "A"}}
    assert not any(e["kind"] == "tuned" for e in r.events)
    assert math.isinf(catalogue({}, ()).get("x", math.inf))
