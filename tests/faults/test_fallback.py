"""Fail-safe in separate processes: each way a station can fail moves its binding to the model.

Latencies are measured from the moment the test acts on the station to the `wall` time stamped on
the coordinator's fault event (both this machine's clock), and printed.
"""

from __future__ import annotations

import json
import signal
import time

import pytest

from hilmesh.mesh.codec import decode, decode_obj
from hilmesh.mesh.keys import Keys
from hilmesh.record.reader import iter_messages
from tests.conftest import Inbox, client_session, start_router, wait_until
from tests.coordinator.rigs import battery_rig, start_battery

STEP = 0.01
MISS = 5


def _events(inbox: Inbox, kind: str) -> list[dict]:
    out = []
    for _, payload, _ in list(inbox.samples):
        ev = decode_obj(payload)
        if ev.get("kind") == kind:
            out.append(ev)
    return out


def _hardware_flowing(outs: Inbox, n: int = 50) -> bool:
    return sum(1 for _, p, _ in list(outs.samples) if decode(p).source == "hardware") >= n


@pytest.mark.alone  # the fall-back latency is measured against a bound of a few steps
@pytest.mark.timeout(60)
@pytest.mark.parametrize("how", ["kill", "stop"])
def test_station_lost_or_frozen_falls_back_to_model(spawn, router, tmp_path, how) -> None:  # type: ignore[no-untyped-def]
    marker = tmp_path / "driver.log"
    rig = battery_rig(
        tmp_path,
        router,
        sync="realtime",
        duration=20.0,
        miss_limit=MISS,
        driver_extra=f"&marker={marker}",
    )
    keys = Keys("t")
    with client_session(router) as s:
        events, outs = Inbox(), Inbox()
        s.declare_subscriber(keys.event("coordinator"), events)
        s.declare_subscriber(keys.sim_out("battery"), outs)
        station, _coord, host = start_battery(spawn, rig)
        wait_until(lambda: _hardware_flowing(outs), 20, message="hardware outputs")
        t_act = time.time()
        station.signal(signal.SIGKILL if how == "kill" else signal.SIGSTOP)
        wait_until(lambda: _events(events, "fault"), 5, message="a fault event")
        fault = _events(events, "fault")[0]
        latency = fault["wall"] - t_act
        # The run goes on, answered by the model.
        n0 = len(outs.samples)
        wait_until(lambda: len(outs.samples) > n0 + 20, 5, message="outputs after the fault")
        after = [decode(p) for _, p, _ in list(outs.samples)[n0:]]
        if how == "stop":
            station.signal(signal.SIGCONT)
    print(
        f"\n{how}: binding on model {latency * 1000:.1f} ms after the station was "
        f"{'killed' if how == 'kill' else 'frozen'} ({fault['reason']})"
    )
    assert all(m.source == "model" for m in after)
    # Within the staleness bound either way (a few ms after a kill, by the station's token,
    # unloaded), never the session's lease (1 s or more).
    if how == "kill":
        assert "liveliness" in fault["reason"] or "stale" in fault["reason"]
    else:
        assert "stale" in fault["reason"]
    assert latency < (MISS + 1) * STEP + 0.010
    host.terminate()
    assert host.wait(10) == 0
    _driver_saw_only_limited_commands_and_ended_safe(marker, ended_safe=how == "stop")


def _driver_saw_only_limited_commands_and_ended_safe(marker, ended_safe: bool) -> None:  # type: ignore[no-untyped-def]
    """What reached the instrument: every current inside the Deka's envelope, and (where the
    station could still be reached) its safe state after the last command."""
    lines = marker.read_text().splitlines()
    applied = [float(line.split("I=")[1].split()[0]) for line in lines if line.startswith("apply")]
    assert applied, "the station commanded the driver"
    assert all(-200.0 <= i <= 400.0 for i in applied), max(applied, key=abs)  # deka-6tagm I
    if ended_safe:
        last_apply = max(i for i, line in enumerate(lines) if line.startswith("apply"))
        assert any(line.startswith("safe") for line in lines[last_apply + 1 :]), lines[-5:]


@pytest.mark.timeout(60)
def test_driver_error_faults_within_a_step_and_latches(spawn, router, tmp_path) -> None:  # type: ignore[no-untyped-def]
    marker = tmp_path / "driver.log"
    rig = battery_rig(
        tmp_path,
        router,
        sync="realtime",
        duration=20.0,
        driver_extra=f"&fail_after=200&marker={marker}",
        miss_limit=50,  # this test is about driver errors, not about staleness
    )
    keys = Keys("t")
    with client_session(router) as s:
        events = Inbox()
        s.declare_subscriber(keys.event("coordinator"), events)
        _station, _coord, host = start_battery(spawn, rig)
        wait_until(lambda: _events(events, "fault"), 20, message="a fault event")
        fault = _events(events, "fault")[0]
        status = spawn.hilmesh("ctl", "--rig", str(rig), "status", "--json")
        assert status.wait(20) == 0
        b = json.loads("\n".join(status.lines()))["bindings"]["battery"]
    print(f"\ndriver error -> fault at k={fault['k']}: {fault['reason']}")
    assert "station fault" in fault["reason"] or "stale" in fault["reason"]
    assert 195 <= fault["k"] <= 201, "within one step of the failing command"
    assert b["source"] == "model" and b["fault"] is not None
    host.terminate()
    host.wait(10)
    _driver_saw_only_limited_commands_and_ended_safe(marker, ended_safe=True)


@pytest.mark.timeout(200)
def test_router_restart_mid_run(spawn, tmp_path) -> None:  # type: ignore[no-untyped-def]
    endpoint, router = start_router(spawn)
    # Real time at 10 ms: the run's 12 s outlast the router's restart however busy the machine
    # is, and cost little CPU (a lockstep run as long would keep both cores busy).
    rig = battery_rig(tmp_path, endpoint, sync="realtime", lease="1 s")
    station = spawn.hilmesh("station", "cycler", "--rig", str(rig))
    coord = spawn.hilmesh("coordinator", "--rig", str(rig))
    recorder = spawn.hilmesh("record", "--rig", str(rig), "-o", str(tmp_path / "rec"))
    station.wait_line("ready", timeout=30)
    coord.wait_line("ready", timeout=30)
    recorder.wait_line("writing", timeout=30)
    host = spawn.hilmesh("simhost", "--rig", str(rig), "--steps", "1200")
    host.wait_line("ready", timeout=30)
    with client_session(endpoint) as s:
        outs = Inbox()
        s.declare_subscriber(Keys("t").sim_out("battery"), outs)
        wait_until(lambda: len(outs.samples) > 100, 20, message="the run to be under way")
    router.signal(signal.SIGKILL)
    router.wait(5)
    port = endpoint.rsplit(":", 1)[1]
    again = spawn.hilmesh("router", "--listen", f"tcp/127.0.0.1:{port}")
    again.wait_line("listening", timeout=20)
    assert host.wait(timeout=60) == 0, host.stderr_text()
    summary = json.loads(host.lines()[-1])
    print(f"\nrouter restart: {summary}")
    assert summary["steps"] == 1200
    assert summary["outages"] >= 1 and summary["local_steps"] > 0
    status = spawn.hilmesh("ctl", "--rig", str(rig), "status", "--json")
    assert status.wait(20) == 0, status.stderr_text()
    b = json.loads("\n".join(status.lines()))["bindings"]["battery"]
    # The station's token went with the router: a communication fault, cleared once the
    # station answered again; without auto_return the binding waits on the model (standby).
    assert b["source"] == "model" and b["state"] == "standby" and b["fault"] is None, b
    assert station.popen.poll() is None and coord.popen.poll() is None, "no daemon raised"
    # The log shows the outage with its gap and, once the recorder was back, the fault.
    recorder.terminate()
    assert recorder.wait(30) == 0, recorder.stderr_text()
    (log,) = (tmp_path / "rec").glob("*.mcap")
    evs = [m.data for m in iter_messages(log) if "/event/" in m.topic]
    gaps = [e for e in evs if e.get("kind") in ("mesh_back", "outage")]
    assert gaps and gaps[0]["gap_steps"] > 0
    kinds = [e["kind"] for e in evs]
    assert any(k in ("fault", "fault_latched", "fault_cleared") for k in kinds), kinds
