"""StationCore with a real sim:// driver and a hand-driven clock: lifecycle, counters, events."""

from __future__ import annotations

import math
import weakref
from typing import Any

import msgpack
import pytest

from hilmesh.components import registry
from hilmesh.mesh.codec import Message, decode, decode_obj, encode, encode_obj
from hilmesh.mesh.events import INTERVAL_S, EventStream
from hilmesh.stations.daemon.core import ARMED, FAULT, STANDBY, StationCore
from hilmesh.stations.daemon.limits import Envelope
from hilmesh.stations.drivers import driver_for_url

URL = "sim://battery?rating=odyssey-pc680"


class Rig:
    """A core wired to lists instead of the mesh (its events through a real EventStream)."""

    def __init__(
        self, url: str = URL, limits: Any = None, rates: Any = None, timeout: float = 1.0
    ) -> None:
        self.now = 0.0
        self.meas: list[Message] = []
        self._events: list[dict[str, Any]] = []
        self.stream = EventStream("cycler", clock=lambda: self.now)
        self.stream.start(lambda b: self._events.append(decode_obj(b)))
        weakref.finalize(self, self.stream.close, 1.0)  # its thread ends with the test
        self.driver = driver_for_url(url)
        self.driver.open()
        self.core = StationCore(
            name="cycler",
            component="battery",
            rating=registry.rating("odyssey-pc680"),
            inputs=("I",),
            outputs=("V",),
            driver=self.driver,
            envelope=Envelope(
                limits if limits is not None else {"I": (-150.0, 150.0), "V": (7.2, 14.7)},
                rates or {},
            ),
            cmd_timeout=timeout,
            put_meas=lambda b: self.meas.append(decode(b)),
            events=self.stream,
            step=0.01,
            clock=lambda: self.now,
        )

    def cmd(self, k: int, current: float, t: float | None = None) -> None:
        self.core.on_cmd(encode(Message(k, k * 0.01 if t is None else t, {"I": current})))

    @property
    def events(self) -> list[dict[str, Any]]:
        """What the stream has put so far, once everything queued is out."""
        assert self.stream.sync()
        return self._events

    def kinds(self) -> list[str]:
        return [e["kind"] for e in self.events]


def test_standby_ignores_armed_answers_with_same_k() -> None:
    r = Rig()
    r.cmd(0, 10.0)
    assert r.meas == [] and r.core.counters["ignored"] == 1
    assert r.core.ctl(encode_obj({"op": "arm"})) == {"ok": True, "state": ARMED, "fault": None}
    for k in range(1, 5):
        r.cmd(k, 10.0)
    assert [m.k for m in r.meas] == [1, 2, 3, 4]
    assert all(m.signals["I"] == 10.0 and m.source == "cycler" for m in r.meas)
    assert r.meas[-1].t == pytest.approx(0.04)
    assert r.core.counters["applied"] == 4 and r.core.counters["commands"] == 5


@pytest.mark.parametrize(
    "payload",
    [
        b"\xc1garbage",
        b"",
        msgpack.packb({"k": 1, "t": 0.0, "s": {"I": math.nan}}),
        msgpack.packb({"k": 1, "t": 0.0, "s": {"I": math.inf}}),
        msgpack.packb({"k": 1, "t": 0.0, "s": {"X": 1.0}}),
        msgpack.packb({"k": 1, "t": 0.0, "s": {"V": 1.0}}),  # an output is not a command
        msgpack.packb({"k": -1, "t": 0.0, "s": {"I": 1.0}}),
        msgpack.packb({"k": True, "t": 0.0, "s": {"I": 1.0}}),
        msgpack.packb({"k": 1, "t": "now", "s": {"I": 1.0}}),
        msgpack.packb([1, 0.0, {"I": 1.0}]),
        b"\x00" * 100_000,
    ],
)
def test_malformed_never_reaches_driver(payload: bytes) -> None:
    r = Rig()
    r.core.arm()
    r.core.on_cmd(payload)
    assert r.meas == []
    assert r.driver.applies == 0  # type: ignore[attr-defined]
    assert r.core.counters["malformed"] == 1
    assert r.kinds() == ["armed", "malformed"]
    assert r.core.state == ARMED


def test_clamp_before_driver_and_event() -> None:
    r = Rig()
    r.core.arm()
    r.cmd(0, 500.0)
    assert r.meas[-1].signals["I"] == 150.0
    assert r.core.counters["clamped"] == 1
    ev = r.events[-1]
    assert ev["kind"] == "clamp" and ev["k"] == 0
    assert ev["signals"]["I"] == {
        "requested": 500.0,
        "applied": 150.0,
        "reason": "limit",
        "limit": [-150.0, 150.0],
        "rate": None,
    }


def test_clamp_events_rate_limited_with_count() -> None:
    r = Rig()
    r.core.arm()
    for k in range(50):
        r.cmd(k, 999.0)
        r.now += 0.001
    clamps = [e for e in r.events if e["kind"] == "clamp"]
    assert 1 <= len(clamps) <= 1 + 50 * 0.001 / INTERVAL_S + 1
    r.now += INTERVAL_S
    r.core.tick()  # the held-back last one goes out
    clamps = [e for e in r.events if e["kind"] == "clamp"]
    assert sum(1 + e["suppressed"] for e in clamps) == 50 == r.core.counters["clamped"]
    assert clamps[-1]["k"] == 49


def test_driver_error_latches_until_reset() -> None:
    r = Rig(URL + "&fail_after=3")
    r.core.arm()
    r.cmd(0, 1.0)
    r.cmd(1, 1.0)
    r.cmd(2, 1.0)  # third apply fails
    assert r.core.state == FAULT and "injected failure" in (r.core.fault or "")
    assert [m.k for m in r.meas] == [0, 1]
    assert r.events[-1]["kind"] == "fault" and r.events[-1]["k"] == 2
    r.cmd(3, 1.0)
    assert r.core.counters["ignored"] == 1 and len(r.meas) == 2
    assert r.core.arm()["ok"] is False
    assert r.core.ctl(encode_obj({"op": "safe"}))["state"] == FAULT  # safe keeps the latch
    assert r.core.reset() == {"ok": True, "state": STANDBY, "fault": None}
    assert r.core.arm()["ok"] is True
    r.cmd(4, 1.0)
    assert [m.k for m in r.meas] == [0, 1, 4]
    assert r.core.counters["faults"] == 1


def test_measurement_outside_envelope_faults() -> None:
    r = Rig(limits={"I": (-150.0, 150.0), "V": (12.0, 14.7)})
    r.core.arm()
    r.cmd(0, 10.0)  # V about 12.2: fine
    r.cmd(1, 150.0)  # V about 8.9: below the window
    assert r.core.state == FAULT and "measured V" in (r.core.fault or "")
    assert [m.k for m in r.meas] == [0, 1]  # the out-of-window measurement is still reported
    assert r.driver.measure()["I"] == 0.0  # driver put in its safe state


def test_input_echo_noise_does_not_fault() -> None:
    r = Rig(URL + "&noise_I=0.5&seed=2")
    r.core.arm()
    for k in range(200):
        r.cmd(k, 150.0)  # at the limit: the echo is sometimes above it
    assert r.core.state == ARMED
    assert max(m.signals["I"] for m in r.meas) > 150.0


def test_cmd_timeout_goes_to_standby() -> None:
    r = Rig(timeout=0.5)
    r.core.arm()
    r.cmd(0, 50.0)
    r.now = 0.4
    r.core.tick()
    assert r.core.state == ARMED
    r.now = 0.6
    r.core.tick()
    assert r.core.state == STANDBY and r.kinds()[-1] == "cmd_timeout"
    assert r.driver.measure()["I"] == 0.0
    assert r.core.counters["cmd_timeouts"] == 1


def test_cmd_timeout_waits_for_the_first_command() -> None:
    r = Rig(timeout=0.5)
    r.core.arm()
    r.now = 100.0
    r.core.tick()
    assert r.core.state == ARMED  # nothing commanded yet: the driver holds its safe setpoints
    r.cmd(0, 5.0)
    r.now = 100.6
    r.core.tick()
    assert r.core.state == STANDBY
    r.core.arm()
    r.now = 200.0
    r.core.tick()
    assert r.core.state == ARMED  # re-arming restarts the wait


def test_rate_limit_ramps_from_safe_state() -> None:
    r = Rig(rates={"I": 1000.0})
    r.cmd(0, 0.0, t=0.0)  # seen in standby: sets the reference time
    r.core.arm()
    r.cmd(1, 100.0, t=0.01)
    r.cmd(2, 100.0, t=0.02)
    assert [m.signals["I"] for m in r.meas] == pytest.approx([10.0, 20.0])


def test_ctl_bad_payloads() -> None:
    r = Rig()
    assert r.core.ctl(b"\xc1")["ok"] is False
    assert "unknown op" in r.core.ctl(encode_obj({"op": "launch"}))["error"]
    status = r.core.ctl(encode_obj({"op": "status"}))
    assert status["ok"] and status["counters"]["commands"] == 0


def test_info_and_final_safe() -> None:
    r = Rig()
    info = r.core.info(URL)
    assert info["rating"]["values"]["Q"] == 13.6 * 3600
    assert info["limits"] == {"I": [-150.0, 150.0], "V": [7.2, 14.7]}
    assert info["driver_info"]["rating"] == "odyssey-pc680"
    assert r.core.final_safe() == [] and r.core.final_safe() == []
