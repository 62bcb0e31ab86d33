"""A stall is a communication fault that clears; a station's own fault latches, auto_return or not.

Real processes on a real router: the station frozen (SIGSTOP) past the staleness bound, or the
whole host (station, coordinator and sim host at once, as a hypervisor's steal freezes them),
then let go. The binding falls back to the model with a `communication` fault, the fault clears
once the station has answered for the rig's `return_hold`, and with `auto_return` the binding
comes back to the hardware through the on-line sequence, without a bump. A driver error is the
station's own fault: `latched`, and the binding stays on the model.
"""

from __future__ import annotations

import signal
import time
from pathlib import Path

import pytest

from hilmesh.mesh.codec import decode, decode_obj
from hilmesh.mesh.keys import Keys
from tests.conftest import Inbox, client_session, wait_until
from tests.coordinator.rigs import battery_rig, start_battery

HOLD_S = 0.3


def _events(inbox: Inbox, kind: str) -> list[dict]:
    return [ev for _, p, _ in list(inbox.samples) if (ev := decode_obj(p)).get("kind") == kind]


def _sources(outs: Inbox) -> list[tuple[int, str, float]]:
    return [(m.k, m.source, m.signals["V"]) for m in (decode(p) for _, p, _ in list(outs.samples))]


def _rig(tmp_path: Path, router: str, **extra: object) -> Path:
    rig = battery_rig(tmp_path, router, sync="realtime", duration=30.0, auto_return=True, **extra)  # type: ignore[arg-type]
    text = rig.read_text().replace(
        "auto_return = true", f'auto_return = true\nreturn_hold = "{HOLD_S} s"'
    )
    rig.write_text(text)
    return rig


def _on_hardware(outs: Inbox, after_k: int, n: int) -> bool:
    return sum(1 for k, src, _ in _sources(outs) if k > after_k and src == "hardware") >= n


@pytest.mark.alone  # a freeze past the staleness bound, against a busy machine's own stalls
@pytest.mark.timeout(90)
@pytest.mark.parametrize("frozen", ["station", "host"])
def test_a_stall_clears_and_auto_return_brings_the_hardware_back(
    spawn, router, tmp_path, frozen
) -> None:  # type: ignore[no-untyped-def]
    rig = _rig(tmp_path, router, miss_limit=5)  # stale after 50 ms
    keys = Keys("t")
    with client_session(router) as s:
        events, outs = Inbox(), Inbox()
        s.declare_subscriber(keys.event("coordinator"), events)
        s.declare_subscriber(keys.sim_out("battery"), outs)
        procs = start_battery(spawn, rig)
        wait_until(lambda: _on_hardware(outs, -1, 100), 30, message="hardware outputs")
        procs[0].signal(signal.SIGSTOP)
        if frozen == "host":  # the steal catches a step in flight at the station
            time.sleep(0.02)
            for p in procs[1:]:
                p.signal(signal.SIGSTOP)
        time.sleep(0.3)  # six staleness bounds: a stall, not a lost station
        for p in procs[1:] if frozen == "host" else ():
            p.signal(signal.SIGCONT)
        procs[0].signal(signal.SIGCONT)
        wait_until(lambda: _events(events, "fault"), 10, message="a fault event")
        fault = _events(events, "fault")[0]
        wait_until(lambda: _events(events, "fault_cleared"), 10, message="the fault cleared")

        def returned() -> list[dict]:
            return [e for e in _events(events, "online") if e["k"] > fault["k"]]

        wait_until(returned, 10, message="back on the hardware")
        back = returned()[0]["k"]
        wait_until(lambda: _on_hardware(outs, back, 50), 10, message="hardware after return")
        cleared = _events(events, "fault_cleared")[0]
        procs[2].terminate()
        procs[2].wait(10)
    print(
        f"\n{frozen} frozen: {fault['reason']} ({fault['fault_kind']}); "
        f"cleared after {cleared['held_s']} s, back on the hardware at k={back}"
    )
    assert fault["fault_kind"] == "communication" and "stale" in fault["reason"], fault
    assert cleared["fault_kind"] == "communication" and cleared["held_s"] >= HOLD_S, cleared
    assert not [e for e in _events(events, "fault") if e.get("fault_kind") != "communication"]
    # Bumpless: no step of the return moves the vehicle's V more than the run's own steps do.
    seq = sorted({k: (src, v) for k, src, v in _sources(outs)}.items())
    jumps = {k: abs(v - seq[i - 1][1][1]) for i, (k, (_, v)) in enumerate(seq) if i}
    before = max(j for k, j in jumps.items() if k < fault["k"])
    around = max(j for k, j in jumps.items() if back - 5 <= k <= back + 20)
    assert around <= max(1.0, 1.5 * before), (around, before)


@pytest.mark.timeout(60)
def test_a_station_fault_latches_with_auto_return(spawn, router, tmp_path) -> None:  # type: ignore[no-untyped-def]
    rig = _rig(tmp_path, router, miss_limit=50, driver_extra="&fail_after=200")
    keys = Keys("t")
    with client_session(router) as s:
        events = Inbox()
        s.declare_subscriber(keys.event("coordinator"), events)
        _station, _coord, host = start_battery(spawn, rig)
        wait_until(lambda: _events(events, "fault"), 30, message="a fault event")
        time.sleep(HOLD_S * 5)  # long past the hold: a latched fault does not clear
        fault = _events(events, "fault")[0]
        assert not _events(events, "fault_cleared")
        assert not [e for e in _events(events, "online") if e["k"] > fault["k"]]
        status = spawn.hilmesh("ctl", "--rig", str(rig), "status")
        assert status.wait(30) == 0, status.stderr_text()
        host.terminate()
        host.wait(10)
    assert fault["fault_kind"] == "latched" and "station fault" in fault["reason"], fault
    (line,) = [x for x in status.lines() if x.startswith("  battery: ")]
    assert "state fault, fault station fault" in line and "(latched), station cycler" in line, line
