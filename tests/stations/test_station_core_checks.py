"""StationCore's guards with a real sim:// driver and a hand-driven clock: k and t games, the
idle instrument check, reset re-opening the driver, the end of a run, intruders."""

from __future__ import annotations

import itertools
from typing import Any

import pytest

from hilmesh.mesh.codec import Message, encode, encode_obj
from hilmesh.mesh.events import INTERVAL_S
from hilmesh.stations.daemon.core import ARMED, CHECK_S, FAULT, PAUSE_S, STANDBY
from hilmesh.stations.daemon.stream import MAX_GAP
from hilmesh.stations.drivers import DriverError
from tests.stations.test_station_core import URL, Rig

RATE = 1000.0  # A/s: 10 A per 10 ms step


def armed(rates: Any = None, url: str = URL, timeout: float = 1.0) -> Rig:
    r = Rig(url, rates=rates, timeout=timeout)
    r.core.arm()
    return r


def applied(r: Rig) -> list[float]:
    return [m.signals["I"] for m in r.meas]


def test_a_wire_t_cannot_stretch_the_rate_limit() -> None:
    """The adversarial case: t = 1e9 in one command used to move 1 A to 140 A at once."""
    r = armed({"I": RATE})
    for k in range(3):
        r.cmd(k, 140.0)
    assert applied(r) == pytest.approx([10.0, 20.0, 30.0])
    r.cmd(3, 140.0, t=1e9)
    assert r.core.counters["t_refused"] == 1 and len(r.meas) == 3
    assert r.driver.applies == 3  # type: ignore[attr-defined]
    ev = r.events[-1]
    assert ev["kind"] == "t_refused" and ev["k"] == 3 and ev["t"] == 1e9
    r.cmd(3, 140.0)  # the same step with its own time goes on, one step further
    assert applied(r)[-1] == pytest.approx(40.0)


def test_far_future_and_old_k_are_refused_and_counted() -> None:
    r = armed({"I": RATE})
    r.cmd(0, 140.0)
    r.cmd(1, 140.0)
    r.cmd(1 + MAX_GAP + 1, 140.0)  # consistent t, but a jump while streaming
    r.cmd(2**64 - 1, 140.0)
    r.cmd(1, 140.0)  # already applied
    r.cmd(0, 140.0)  # backwards
    c = r.core.counters
    assert c["k_refused"] == 4 and c["t_refused"] == 0 and c["applied"] == 2
    assert r.driver.applies == 2  # type: ignore[attr-defined]
    r.now += INTERVAL_S
    r.core.tick()  # the held-back one goes out with the count
    refused = [e for e in r.events if e["kind"] == "k_refused"]
    assert sum(1 + e["suppressed"] for e in refused) == 4
    assert "does not advance" in refused[-1]["reason"]


def test_a_gap_within_max_gap_is_granted_its_steps() -> None:
    r = armed({"I": RATE})
    r.cmd(0, 0.0)
    r.cmd(5, 140.0)  # four commands lost: 5 steps of hardware time passed
    assert applied(r) == pytest.approx([0.0, 50.0])


def test_after_a_pause_k_may_skip_but_the_ramp_restarts_from_one_step() -> None:
    r = armed({"I": RATE}, timeout=5.0)
    r.cmd(0, 10.0)
    r.now += PAUSE_S + 0.1  # e.g. the binding ran on its model meanwhile
    r.cmd(400, 140.0)
    assert applied(r) == pytest.approx([10.0, 20.0])
    assert r.core.counters["k_refused"] == 0


def test_a_new_baseline_after_arm_and_after_cmd_timeout() -> None:
    r = armed(timeout=0.5)
    r.cmd(1000, 1.0)
    r.now = 0.6
    r.core.tick()
    assert r.core.state == STANDBY and r.kinds()[-1] == "cmd_timeout"
    r.core.arm()
    r.cmd(0, 1.0, t=7.0)  # a new run: k from 0 again, any time origin
    r.cmd(1, 1.0, t=7.01)
    assert [m.k for m in r.meas] == [1000, 0, 1]
    assert r.core.counters["k_refused"] == r.core.counters["t_refused"] == 0


def test_standby_commands_touch_nothing() -> None:
    r = Rig()
    for k in (5, 3, 2**63):
        r.cmd(k, 100.0, t=1e9)
    assert r.core.counters["ignored"] == 3 and r.driver.applies == 0  # type: ignore[attr-defined]
    assert r.core.counters["k_refused"] == r.core.counters["t_refused"] == 0


def test_idle_check_latches_link_down_within_a_second() -> None:
    r = Rig()
    calls: list[float] = []

    def check() -> None:
        calls.append(r.now)
        if r.now >= 2.0:
            raise DriverError("instrument unreachable: connection reset")

    r.driver.check = check  # type: ignore[method-assign]
    t = 0.0
    while r.core.state != FAULT and t < 5.0:
        t = round(t + 0.02, 6)  # the node's idle loop ticks every 20 ms
        r.now = t
        r.core.tick()
    assert r.core.state == FAULT and 2.0 <= t <= 2.0 + CHECK_S
    assert all(b - a <= CHECK_S + 0.021 for a, b in itertools.pairwise(calls))
    ev = r.events[-1]
    assert ev["kind"] == "fault" and ev["cause"] == "LinkDown"
    assert ev["reason"].startswith("LinkDown: instrument unreachable")
    assert r.core.counters["checks"] == len(calls)


def test_no_check_while_commands_flow() -> None:
    r = armed()
    r.driver.check = lambda: pytest.fail("check() while commands flow")  # type: ignore[method-assign]
    for k in range(300):  # 3 s of commands every 10 ms
        r.now = k * 0.01
        r.cmd(k, 5.0)
        r.core.tick()
    assert r.core.counters["checks"] == 0 and r.core.state == ARMED


def test_reset_reopens_the_driver_and_says_why_when_it_cannot() -> None:
    r = Rig(URL + "&fail_after=2")
    r.core.arm()
    r.cmd(0, 1.0)
    r.cmd(1, 1.0)  # injected failure: fault
    assert r.core.state == FAULT
    r.driver.fail_open = True  # type: ignore[attr-defined]  # the instrument is still gone
    reply = r.core.reset()
    assert reply["ok"] is False and reply["state"] == "fault"
    assert "re-open failed, fault stays latched" in reply["error"]
    assert "injected failure on open" in reply["error"]
    assert r.kinds()[-1] == "reset_failed"
    r.driver.fail_open = False  # type: ignore[attr-defined]  # back on the same URL
    assert r.core.reset() == {"ok": True, "state": "standby", "fault": None}
    assert r.events[-1]["reopened"] is True and r.core.counters["reopens"] == 2
    r.core.arm()
    r.cmd(0, 1.0)
    assert [m.k for m in r.meas] == [0, 0]  # the re-opened driver answers


def test_safe_with_why_ends_the_run_without_a_timeout() -> None:
    r = armed(timeout=0.5)
    r.cmd(0, 20.0)
    reply = r.core.ctl(encode_obj({"op": "safe", "why": "end of run"}))
    assert reply == {"ok": True, "state": "standby", "fault": None}
    assert r.events[-1]["kind"] == "standby" and r.events[-1]["why"] == "end of run"
    r.now = 10.0
    r.core.tick()
    assert "cmd_timeout" not in r.kinds()
    assert r.driver.measure()["I"] == 0.0


@pytest.mark.parametrize(
    ("body", "error"),
    [
        ({}, "no op given (ops: arm, safe, reset, status, inject, clear, faults, set, get)"),
        ({"op": 3}, "unknown op 3"),
        ({"op": "fly"}, "unknown op 'fly'"),
    ],
)
def test_ctl_names_the_ops(body: dict[str, Any], error: str) -> None:
    reply = Rig().core.ctl(encode_obj(body))
    assert reply["ok"] is False and error in reply["error"]


def test_safe_with_a_bad_why_still_goes_safe() -> None:
    r = armed()
    r.cmd(0, 20.0)
    reply = r.core.ctl(encode_obj({"op": "safe", "why": ["x"] * 3}))
    assert reply["state"] == "standby" and "why must be a non-empty string" in reply["error"]
    assert r.events[-1]["why"] == "ctl safe"
    long = r.core
    long.arm()
    long.ctl(encode_obj({"op": "safe", "why": "x" * 10_000}))
    assert len(r.events[-1]["why"]) <= 120


def test_intruder_reported_rate_limited() -> None:
    r = Rig()
    sent = [r.core.intruder({"pid": 4242, "host": "lab-2", "kind": "intruder"}) for _ in range(5)]
    assert sent == [True, False, False, False, False]
    assert r.core.counters["intruders"] == 5
    ev = r.events[-1]
    assert ev["kind"] == "intruder_seen" and ev["pid"] == 4242 and ev["host"] == "lab-2"
    r.now += INTERVAL_S
    r.core.tick()
    assert r.events[-1]["suppressed"] == 3
    r.core.intruder({"pid": "nine", "host": 7})  # from the wire: anything at all
    assert r.core.counters["intruders"] == 6


def test_refusal_events_carry_what_was_refused() -> None:
    r = armed()
    r.cmd(0, 1.0)
    r.core.on_cmd(encode(Message(1, 5.0, {"I": 1.0})))
    ev = r.events[-1]
    assert ev["kind"] == "t_refused" and ev["last_k"] == 0 and "off k x step" in ev["reason"]


def test_arm_while_armed_starts_a_new_stream_but_keeps_the_timeout() -> None:
    r = armed({"I": RATE}, timeout=0.5)
    for k in range(5):
        r.cmd(1000 + k, 100.0)
    assert applied(r)[-1] == pytest.approx(50.0)
    r.core.arm()  # e.g. a new run on a station that stayed armed: k starts again from 0
    r.cmd(0, 100.0)
    assert applied(r)[-1] == pytest.approx(60.0)  # one step on from the held setpoint
    r.now = 0.6
    r.core.tick()  # the instrument held 60 A: the timeout still runs across the re-arm
    assert r.core.state == STANDBY
