"""The rig as a state machine, against running daemons: hostile input, operator mistakes, faults.

Each test starts a real router, station (sim:// driver with a marker file that records what
reached the instrument), coordinator and sim host, then does what a hostile client or a careless
operator would, and checks what the vehicle, the instrument and the log saw.
"""

from __future__ import annotations

import math
import signal
import time
from pathlib import Path
from typing import Any

import pytest

from hilmesh.mesh.codec import Message, decode, decode_obj, encode, encode_obj
from hilmesh.mesh.keys import Keys
from tests.conftest import Inbox, client_session, wait_until
from tests.coordinator.rigs import battery_rig, start_battery, start_pair

KEYS = Keys("t")


def ctl(session: Any, timeout: float = 5.0, **req: Any) -> dict[str, Any]:
    for reply in session.get(KEYS.ctl(), payload=encode_obj(req), timeout=timeout):
        if reply.ok is not None:
            return dict(decode_obj(reply.ok.payload.to_bytes()))
    raise AssertionError(f"no answer to {req}")


def events(inbox: Inbox, kind: str) -> list[dict[str, Any]]:
    return [e for e in (decode_obj(p) for _, p, _ in list(inbox.samples)) if e.get("kind") == kind]


def sources(outs: Inbox, since: int = 0) -> list[str]:
    return [decode(p).source for _, p, _ in list(outs.samples)[since:]]


def applied(marker: Path) -> list[float]:
    out = []
    for line in marker.read_text().splitlines() if marker.exists() else []:
        if line.startswith("apply"):
            out += [float(part.split("=", 1)[1]) for part in line.split()[1:-1] if "=" in part]
    return out


@pytest.mark.timeout(90)
def test_hostile_steps_never_reach_the_shadow_the_station_or_the_vehicle(
    spawn, router, tmp_path
) -> None:  # type: ignore[no-untyped-def]
    marker = tmp_path / "driver.log"
    rig = battery_rig(  # miss_limit: about hostile steps, not staleness on a loaded machine
        tmp_path,
        router,
        sync="realtime",
        duration=8.0,
        driver_extra=f"&marker={marker}",
        miss_limit=50,
    )
    with client_session(router) as s:
        outs, models, evs = Inbox(), Inbox(), Inbox()
        s.declare_subscriber(KEYS.sim_out("battery"), outs)
        s.declare_subscriber(KEYS.sim_model("battery"), models)
        s.declare_subscriber(KEYS.event("coordinator"), evs)
        _, _, host = start_battery(spawn, rig)
        wait_until(lambda: sources(outs).count("hardware") > 50, 30, message="hardware outputs")
        pub = s.declare_publisher(KEYS.sim_in("battery"))
        hostile = [
            Message(1, 0.01, {"I": 1e308}, "x"),
            Message(10**6, 10**4, {"I": 1.0}, "x"),
            Message(2**53 - 1, 0.0, {"I": 1.0}, "x"),
            Message(5, 0.05, {"I": 10.0}, "x"),
        ]
        for msg in hostile:
            pub.put(encode(msg))
        pub.put(b"\x81\xa1k\xa3bad")  # not a message at all
        wait_until(lambda: events(evs, "refused"), 10, message="a refused event")
        assert host.wait(timeout=60) == 0, host.stderr_text()
        wait_until(lambda: events(evs, "run_end"), 10, message="the end of the run")
        status = ctl(s, op="status")
    b = status["bindings"]["battery"]
    assert b["counters"]["refused"] >= 3 and b["fault"] is None, b
    for _, payload, _ in models.samples:
        v = decode(payload).signals["V"]
        assert math.isfinite(v) and 200.0 < v < 450.0, v
    for _, payload, _ in outs.samples:
        m = decode(payload)
        assert m.k < 1000 and 200.0 < m.signals["V"] < 450.0, m
    currents = applied(marker)
    assert currents and max(abs(i) for i in currents) < 200.0, max(currents)


@pytest.mark.timeout(90)
def test_operator_verbs_keep_state_and_source_in_agreement(spawn, router, tmp_path) -> None:  # type: ignore[no-untyped-def]
    rig = battery_rig(tmp_path, router, sync="realtime", duration=30.0)
    with client_session(router) as s:
        outs = Inbox()
        s.declare_subscriber(KEYS.sim_out("battery"), outs)
        start_battery(spawn, rig)
        wait_until(lambda: sources(outs).count("hardware") > 20, 30, message="hardware outputs")
        # reset on a healthy binding changes nothing
        r = ctl(s, op="reset", binding="battery")
        assert r["ok"] and r["state"] == "online" and r["source"] == "hardware", r
        # unknown and missing ops are named as such
        r = ctl(s, op="bogus")
        assert not r["ok"] and "unknown op 'bogus'" in r["error"] and "switch" in r["error"]
        r = ctl(s)
        assert not r["ok"] and "no op" in r["error"], r
        r = ctl(s, op="switch", binding="nope", to="model")
        assert not r["ok"] and "unknown binding 'nope'" in r["error"], r
        # to the model, then wait past the station's command timeout (2 s), then back
        r = ctl(s, op="switch", binding="battery", to="model")
        assert r["ok"] and r["state"] == "standby" and r["source"] == "model", r
        n = len(outs.samples)
        wait_until(lambda: len(outs.samples) > n + 300, 20, message="3 s on the model")
        assert set(sources(outs, n + 5)) == {"model"}
        r = ctl(s, op="switch", binding="battery", to="hardware")
        assert r["ok"], r
        n = len(outs.samples)
        wait_until(
            lambda: sources(outs, n).count("hardware") > 50, 10, message="back on the hardware"
        )
        st = ctl(s, op="status")["bindings"]["battery"]
        assert st["state"] == "online" and st["source"] == "hardware" and st["fault"] is None


@pytest.mark.timeout(90)
def test_a_station_that_faults_while_going_on_line_latches_it_does_not_hang(
    spawn, router, tmp_path
) -> None:  # type: ignore[no-untyped-def]
    # The instrument fails at its 3rd apply: the on-line sequence's rest command or the first
    # hardware steps. The binding must end faulted (never stuck in preconditioning), and a
    # repeated `online` must say why it cannot.
    rig = battery_rig(
        tmp_path, router, sync="realtime", duration=30.0, online=False, driver_extra="&fail_after=3"
    )
    with client_session(router) as s:
        evs = Inbox()
        s.declare_subscriber(KEYS.event("coordinator"), evs)
        start_battery(spawn, rig)
        wait_until(lambda: ctl(s, op="status")["bindings"]["battery"]["k"] > 10, 30, 0.1)
        for _ in range(3):
            r = ctl(s, op="online", binding="battery")
            if not r["ok"]:
                break
            wait_until(
                lambda: ctl(s, op="status")["bindings"]["battery"]["state"] in ("online", "fault"),
                10,
                0.05,
                "the on-line sequence to end",
            )
            if ctl(s, op="status")["bindings"]["battery"]["state"] == "fault":
                break
        b = wait_until(
            lambda: (x := ctl(s, op="status")["bindings"]["battery"])["state"] == "fault" and x,
            10,
            0.05,
            "a latched fault",
        )
        assert b["source"] == "model" and b["fault"], b
        r = ctl(s, op="online", binding="battery")
        assert not r["ok"] and "reset first" in r["error"], r


@pytest.mark.timeout(90)
def test_a_second_coordinator_refuses_and_the_first_reports_it(spawn, router, tmp_path) -> None:  # type: ignore[no-untyped-def]
    rig = battery_rig(tmp_path, router, sync="realtime", duration=30.0)
    with client_session(router) as s:
        evs = Inbox()
        s.declare_subscriber(KEYS.event("coordinator"), evs)
        start_pair(spawn, rig)
        second = spawn.hilmesh("coordinator", "--rig", str(rig))
        assert second.wait(timeout=30) == 2
        err = [line for line in second.stderr_text().splitlines() if "error" in line]
        assert len(err) == 1 and "already running" in err[0], second.stderr_text()
        wait_until(lambda: events(evs, "intruder_seen"), 10, message="the intruder reported")


@pytest.mark.timeout(120)
@pytest.mark.parametrize("sync", ["lockstep", "realtime"])
def test_the_sim_host_answers_from_its_model_when_the_coordinator_dies(
    spawn, router, tmp_path, sync
) -> None:  # type: ignore[no-untyped-def]
    rig = battery_rig(tmp_path, router, sync=sync, duration=10.0)
    with client_session(router) as s:
        outs, host_events = Inbox(), Inbox()
        s.declare_subscriber(KEYS.sim_out("battery"), outs)
        s.declare_subscriber(KEYS.event("simhost"), host_events)
        _, coord, host = start_battery(spawn, rig)
        wait_until(lambda: len(outs.samples) > 100, 30, message="outputs")
        t_kill = time.time()
        coord.signal(signal.SIGKILL)
        assert host.wait(timeout=90) == 0, host.stderr_text()
    summary = __import__("json").loads(host.lines()[-1])
    assert summary["outages"] == 1 and summary["local_steps"] > 0, summary
    lost = [
        e for e in (decode_obj(p) for _, p, _ in host_events.samples) if e["kind"] == "mesh_lost"
    ]
    assert lost and "coordinator" in lost[0]["why"], lost
    print(f"\n{sync}: sim host on its local model {1000 * (lost[0]['wall'] - t_kill):.1f} ms after")
    if sync == "realtime":
        # the host did not sit on stale outputs: local answers, not deadline misses (waiting on
        # the dead coordinator would make every step after the kill late, about 900 of 1000)
        assert summary["late"] < 300, summary
