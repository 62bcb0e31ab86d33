"""Fault insertion and live tunables on a running rig: `hilmesh up` (real station, coordinator,
recorder and sim host processes on a real router), driven by `hilmesh ctl` processes as an
operator drives it, and every insertion, clearing and change read back from the MCAP recording."""

from __future__ import annotations

import json
import signal
from pathlib import Path
from typing import Any

import pytest

from hilmesh.mesh.codec import decode
from hilmesh.mesh.keys import Keys
from hilmesh.record.reader import iter_messages
from tests.conftest import Inbox, Spawner, client_session, wait_until

RIG = """\
[rig]
name = "flt"
step = "10 ms"
sync = "realtime"
cycle = "us06"
vehicle = "insight"
duration = "120 s"

[mesh]
connect = ["{endpoint}"]

[stations.cycler]
component = "battery"
driver = "sim://battery?rating=odyssey-pc680&SOC=0.5"
miss_limit = 25

[bindings.battery]
component = "battery"
prototype = "deka-6tagm-pack30"
station = "cycler"
initial = {{ SOC = 0.5 }}
tunable = ["limits.I", "T_b", "staleness", "model.R_int"]

[processes]
host = ["simhost", "coordinator", "recorder"]
"""


def _ctl(spawn: Spawner, rig: Path, *args: str) -> tuple[int, str, str]:
    proc = spawn.hilmesh("ctl", str(rig), *args, "--timeout", "10")
    code = proc.wait(60)
    return code, "\n".join(proc.lines()), proc.stderr_text()


def _meas(inbox: Inbox, n0: int) -> list[dict[str, float]]:
    return [decode(p).signals for _, p, _ in inbox.samples[n0:]]


@pytest.mark.timeout(300)
def test_inject_clear_and_set_on_a_running_rig_are_recorded(
    spawn: Spawner, router: str, tmp_path: Path
) -> None:
    rig = tmp_path / "flt.toml"
    rig.write_text(RIG.format(endpoint=router))
    out = tmp_path / "out"
    up = spawn.hilmesh("up", str(rig), "--out", str(out), "--no-rt")
    up.wait_line(r"every node ready", timeout=90, stream="stderr")
    keys = Keys("flt")
    with client_session(router) as s:
        meas, outs = Inbox(), Inbox()
        s.declare_subscriber(keys.meas("cycler"), meas)
        s.declare_subscriber(keys.sim_out("battery"), outs)
        wait_until(
            lambda: sum(decode(p).source == "hardware" for p in outs.payloads()) > 20,
            60,
            message="hardware outputs",
        )

        # A fault the station does not take: one line naming those it does.
        code, _, err = _ctl(spawn, rig, "inject", "cycler", "explode")
        assert code == 2, err
        assert len(err.strip().splitlines()) == 1
        assert "no fault 'explode' at this station (faults: offset, drift, noise, stuck" in err
        assert "open, short, sensor" in err

        # Physical fault 1, an open circuit in the emulated unit: no current, whatever is asked.
        code, said, err = _ctl(spawn, rig, "inject", "cycler", "open")
        assert code == 0 and "faults now: open" in said, err
        n0 = len(meas.samples)
        wait_until(lambda: len(meas.samples) > n0 + 30, 20, message="measurements")
        assert all(m["I"] == 0.0 for m in _meas(meas, n0 + 5))
        assert _ctl(spawn, rig, "clear", "cycler", "open")[0] == 0
        n1 = len(meas.samples)
        wait_until(lambda: any(m["I"] != 0.0 for m in _meas(meas, n1)), 20, message="current")

        # Physical fault 2, one of six cells shorted, for half a second: the voltage drops by
        # a sixth (a current step changes it by far less), then comes back by itself.
        before = _meas(meas, len(meas.samples) - 1)[0]["V"]
        code, said, err = _ctl(spawn, rig, "inject", "cycler", "short", "cells=1", "--for", "0.5 s")
        assert code == 0 and "short (cells=1) for 0.5 s" in said, err

        # Tunables: units checked, inward only, unknown ones refused with the list.
        code, said, err = _ctl(spawn, rig, "set", "battery.T_b", "1500 ms")
        assert code == 0 and "set battery.T_b: 0.5 -> 1.5 s" in said, err
        code, _, err = _ctl(spawn, rig, "set", "battery.T_b", "2 A")
        assert code == 2 and "battery.T_b" in err and "dimension" in err, err
        code, said, err = _ctl(spawn, rig, "set", "battery.limits.I", "[-150 A, 300 A]")
        assert code == 0 and "-> [-150, 300] A" in said, err
        code, _, err = _ctl(spawn, rig, "set", "battery.limits.I", "[-150 A, 1000 A]")
        assert code == 2 and "a limit may only move inward" in err, err
        code, _, err = _ctl(spawn, rig, "set", "battery.colour", "red")
        assert code == 2, err
        assert "'battery.colour' is not tunable (tunables: battery.limits.I, battery.T_b, " in err
        code, said, err = _ctl(spawn, rig, "get", "--json")
        got: dict[str, Any] = json.loads(said)
        assert got["battery.T_b"] == {"value": 1.5, "unit": "s"}, got
        assert got["battery.limits.I"]["value"] == [-150.0, 300.0]
    up.signal(signal.SIGINT)
    assert up.wait(90) == 0, up.stderr_text()[-3000:]

    (recording,) = out.glob("flt-*.mcap")
    events = [
        m.data
        for m in iter_messages(recording)
        if "/event/" in m.topic and isinstance(m.data, dict)
    ]
    station = [(e["kind"], e.get("fault"), e.get("why")) for e in events if e["source"] == "cycler"]
    faults = [x for x in station if x[0].startswith("fault_")]
    assert faults == [
        ("fault_inserted", "open", None),
        ("fault_cleared", "open", "operator"),
        ("fault_inserted", "short", None),
        ("fault_cleared", "short", "for elapsed"),
    ], station
    tuned = [(e["name"], e["old"], e["new"]) for e in events if e["kind"] == "tuned"]
    assert tuned == [
        ("battery.T_b", 0.5, 1.5),
        ("battery.limits.I", tuned[1][1], [-150.0, 300.0]),
    ], tuned
    # The short, seen in the recorded measurements: the voltage a sixth lower while it lasted.
    short = next(e for e in events if e["kind"] == "fault_inserted" and e["fault"] == "short")
    cleared = next(e for e in events if e.get("why") == "for elapsed")
    during = [
        m.data["s"]["V"]
        for m in iter_messages(recording)
        if m.topic.endswith("/station/cycler/meas")
        and short["wall"] + 0.05 < m.log_time / 1e9 < cleared["wall"] - 0.05
    ]
    assert during and max(during) < before * (1 - 1 / 6) + 0.3, (before, during[:5])
