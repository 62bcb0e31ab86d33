"""Fault insertion: each kind on the pure function, then on a StationCore with a real sim://
driver and a hand-driven clock (refusals, events, the envelope still in force, physical faults)."""

from __future__ import annotations

import itertools
import math
from typing import Any

import pytest

from hilmesh.mesh.codec import encode_obj
from hilmesh.stations.daemon.core import ARMED, FAULT
from hilmesh.stations.daemon.faults import Fault, corrupt
from hilmesh.stations.drivers import physical
from tests.stations.test_station_core import Rig

M = {"V": 12.0, "I": 5.0}


def test_offset_drift_stuck_act_on_their_signal_only() -> None:
    out, delay = corrupt([Fault("offset", "V", {"value": 2.0})], M, 0.0, 0)
    assert out == {"V": 14.0, "I": 5.0} and delay == 0.0
    drift = Fault("drift", "V", {"rate": 0.5}, since=10.0)
    assert corrupt([drift], M, 14.0, 0)[0]["V"] == pytest.approx(14.0)
    assert corrupt([drift], M, 9.0, 0)[0]["V"] == 12.0  # before it began: nothing
    assert corrupt([Fault("stuck", "I", {"value": 0.0})], M, 0.0, 3)[0] == {"V": 12.0, "I": 0.0}
    assert M == {"V": 12.0, "I": 5.0}  # the input is never changed


def test_noise_repeats_from_seed_and_k_and_has_its_std() -> None:
    f = Fault("noise", "V", {"std": 0.1, "seed": 3.0})
    a = [corrupt([f], M, 0.0, k)[0]["V"] - 12.0 for k in range(4000)]
    b = [corrupt([f], M, 5.0, k)[0]["V"] - 12.0 for k in range(4000)]
    assert a == b
    mean = sum(a) / len(a)
    std = math.sqrt(sum((x - mean) ** 2 for x in a) / len(a))
    assert abs(mean) < 0.01 and std == pytest.approx(0.1, rel=0.1)


def test_drop_share_is_spread_evenly_and_link_drops_everything() -> None:
    half = Fault("drop", None, {"share": 0.25})
    dropped = [k for k in range(100) if corrupt([half], M, 0.0, k)[1] == math.inf]
    assert len(dropped) == 25 and all(b - a == 4 for a, b in itertools.pairwise(dropped))
    assert corrupt([Fault("link")], M, 0.0, 7)[1] == math.inf
    assert corrupt([Fault("delay", None, {"by": 0.05})], M, 0.0, 7) == (M, 0.05)


def test_a_fault_past_its_end_acts_no_more() -> None:
    f = Fault("offset", "V", {"value": 2.0}, since=0.0, until=1.0)
    assert corrupt([f], M, 0.5, 0)[0]["V"] == 14.0
    assert corrupt([f], M, 1.0, 0)[0]["V"] == 12.0


def _ctl(r: Rig, **body: Any) -> dict[str, Any]:
    return r.core.ctl(encode_obj(body))


def test_inserted_offset_is_published_and_caught_by_the_envelope() -> None:
    r = Rig()
    _ctl(r, op="arm")
    r.cmd(0, 1.0)
    v0 = r.meas[-1].signals["V"]
    reply = _ctl(r, op="inject", fault="offset", params={"value": "500 mV"})
    assert reply["ok"] and reply["faults"][0] == {
        "fault": "offset",
        "signal": "V",
        "params": {"value": 0.5},
    }
    r.now = 0.01
    r.cmd(1, 1.0)
    assert r.meas[-1].signals["V"] == pytest.approx(v0 + 0.5, abs=0.01)
    assert r.core.state is ARMED
    ins = [e for e in r.events if e["kind"] == "fault_inserted"]
    assert ins and ins[0]["fault"] == "offset" and ins[0]["params"] == {"value": 0.5}
    # Beyond the envelope (V in [7.2, 14.7]): published once, then the station latches.
    _ctl(r, op="inject", fault="offset", params={"value": "5 V"})
    r.now = 0.02
    r.cmd(2, 1.0)
    assert r.core.state is FAULT and "measured V" in (r.core.fault or "")
    assert _ctl(r, op="clear")["faults"] == []
    assert [e["fault"] for e in r.events if e["kind"] == "fault_cleared"] == ["offset"]


def test_a_stuck_sensor_does_not_hide_a_true_measurement_outside_the_envelope() -> None:
    r = Rig(limits={"I": (-150.0, 150.0), "V": (7.2, 12.9)})
    _ctl(r, op="arm")
    assert _ctl(r, op="inject", fault="stuck", params={"value": "12 V"})["ok"]
    r.cmd(0, -140.0)  # charging at 140 A lifts the true voltage past 12.9 V
    assert r.meas[-1].signals["V"] == 12.0
    assert r.core.state is FAULT, r.core.fault


@pytest.mark.parametrize(
    ("body", "said"),
    [
        ({"fault": "explode"}, "no fault 'explode' at this station (faults: offset, drift, noise"),
        ({"fault": "offset", "params": {"value": "3 A"}}, "has dimension"),
        ({"fault": "offset", "params": {"value": "3 V", "gain": 2}}, "no parameter 'gain'"),
        ({"fault": "offset", "params": {"signal": "Q", "value": 1}}, "unknown signal 'Q'"),
        ({"fault": "drop", "params": {"share": 2}}, "0 < share <= 1"),
        ({"fault": "delay", "params": {"by": "1 h"}}, "0 < by <= 10 s"),
        ({"fault": "offset", "params": {"value": "1 V"}, "for": -1}, "for must be a positive"),
        ({"fault": "short", "params": {"cells": 9}}, "short needs a whole number of cells"),
    ],
)
def test_bad_fault_is_one_line_and_inserts_nothing(body: dict[str, Any], said: str) -> None:
    r = Rig()
    reply = _ctl(r, op="inject", **body)
    assert reply["ok"] is False and said in reply["error"] and "\n" not in reply["error"]
    assert reply["faults"] == [] and not [e for e in r.events if e["kind"] == "fault_inserted"]


def test_the_driver_declares_its_physical_faults() -> None:
    r = Rig()
    kinds = _ctl(r, op="faults")["fault_kinds"]
    assert kinds == [
        "offset",
        "drift",
        "noise",
        "stuck",
        "drop",
        "delay",
        "link",
        "open",
        "short",
        "sensor",
    ]
    motor = Rig(url="sim://motor?rating=induction-35kw", limits={})
    assert "stall" in _ctl(motor, op="faults")["fault_kinds"]


def test_drop_delay_and_link_cut_at_the_station() -> None:
    r = Rig()
    _ctl(r, op="arm")
    _ctl(r, op="inject", fault="drop", params={"share": 0.5})
    for k in range(4):
        r.now = k * 0.01
        r.cmd(k, 1.0)
    assert len(r.meas) == 2 and r.core.counters["dropped"] == 2
    _ctl(r, op="clear", fault="drop")
    _ctl(r, op="inject", fault="delay", params={"by": "30 ms"})
    r.now = 0.04
    r.cmd(4, 1.0)
    assert len(r.meas) == 2
    r.now = 0.071
    r.core.tick()
    assert [m.k for m in r.meas[2:]] == [4]
    _ctl(r, op="clear")
    _ctl(r, op="inject", fault="link", **{"for": 0.5})
    applies = r.driver.applies
    r.now = 0.08
    r.cmd(5, 1.0)
    assert r.driver.applies == applies and r.core.counters["cut"] == 1
    r.now = 0.6
    r.core.tick()  # its `for` is over: cleared, with an event saying so
    assert r.events[-1]["kind"] == "fault_cleared" and r.events[-1]["why"] == "for elapsed"


def test_physical_faults_of_the_sim_plant() -> None:
    r = Rig()
    _ctl(r, op="arm")
    r.cmd(0, 50.0)
    loaded = r.meas[-1].signals
    assert _ctl(r, op="inject", fault="open")["ok"]
    r.now = 0.01
    r.cmd(1, 50.0)
    opened = r.meas[-1].signals
    assert opened["I"] == 0.0 and opened["V"] > loaded["V"]  # no current: no IR drop
    _ctl(r, op="clear", fault="open")
    assert _ctl(r, op="inject", fault="short", params={"cells": 1})["ok"]
    r.now = 0.02
    r.cmd(2, 0.0)
    assert r.meas[-1].signals["V"] == pytest.approx(opened["V"] * 5 / 6, rel=0.01)


def test_physical_pure_functions() -> None:
    assert physical.drive("motor", {"stall": {}}, {"V": 300.0, "Omega": 100.0}) == {
        "V": 300.0,
        "Omega": 0.0,
    }
    assert physical.sense({"sensor": {"signal": "T", "value": 0.0}}, {"T": 5.0, "I": 2.0}, 1) == {
        "T": 0.0,
        "I": 2.0,
    }
