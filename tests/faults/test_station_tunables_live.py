"""The station's own limits changed on a running rig: `hilmesh ctl RIG set STATION.NAME VALUE`
goes through the coordinator to the station, which checks the units (pint), keeps its window
inside the one it loaded and the rating's, answers with the old and new value and puts a
`tuned` event; the tightened window clamps the very next commands, read back from the MCAP."""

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
from tests.faults.test_insertion import RIG

STATION_TUNABLE = RIG.replace(
    "miss_limit = 25\n", 'miss_limit = 25\ntunable = ["limits.I", "rate_limits.I", "cmd_timeout"]\n'
)


def _ctl(spawn: Spawner, rig: Path, *args: str) -> tuple[int, str, str]:
    proc = spawn.hilmesh("ctl", str(rig), *args, "--timeout", "10")
    code = proc.wait(60)
    return code, "\n".join(proc.lines()), proc.stderr_text()


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_set_a_station_limit_on_a_running_rig(spawn: Spawner, router: str, tmp_path: Path) -> None:
    rig = tmp_path / "flt.toml"
    rig.write_text(STATION_TUNABLE.format(endpoint=router))
    out = tmp_path / "out"
    up = spawn.hilmesh("up", str(rig), "--out", str(out), "--no-rt")
    up.wait_line(r"every node ready", timeout=90, stream="stderr")
    with client_session(router) as s:
        meas = Inbox()
        s.declare_subscriber(Keys("flt").meas("cycler"), meas)
        wait_until(  # the car drives off: the pack's current goes past the window set below
            lambda: any(abs(decode(p).signals["I"]) > 4 for p in meas.payloads()),
            60,
            message="a current above 4 A",
        )

        code, said, err = _ctl(spawn, rig, "set", "cycler.limits.I", "[-2 A, 2000 mA]")
        assert code == 0, err
        assert said.startswith("set cycler.limits.I: [") and "-> [-2, 2] A" in said, said
        n0 = len(meas.samples)
        wait_until(lambda: len(meas.samples) > n0 + 50, 30, message="measurements")
        currents = [decode(p).signals["I"] for _, p, _ in meas.samples[n0 + 5 :]]
        assert all(-2.0 <= i <= 2.0 for i in currents), max(map(abs, currents))

        code, _, err = _ctl(spawn, rig, "set", "cycler.limits.I", "[-2 A, 1 MA]")
        assert code == 2 and "a limit may only move inward" in err, err
        code, _, err = _ctl(spawn, rig, "set", "cycler.cmd_timeout", "3 V")
        assert code == 2 and "cycler.cmd_timeout" in err, err
        code, said, err = _ctl(spawn, rig, "set", "cycler.cmd_timeout", "500 ms")
        assert code == 0 and "set cycler.cmd_timeout: 2 -> 0.5 s" in said, err
        code, _, err = _ctl(spawn, rig, "set", "cycler.miss_limit", "3")
        assert code == 2, err
        assert "'cycler.miss_limit' is not tunable (tunables: battery.limits.I, " in err, err
        assert "cycler.limits.I, cycler.rate_limits.I, cycler.cmd_timeout)" in err, err
        code, said, err = _ctl(spawn, rig, "get", "--json")
        got: dict[str, Any] = json.loads(said)
        assert got["cycler.limits.I"] == {"value": [-2.0, 2.0], "unit": "A"}, got
        assert got["cycler.cmd_timeout"] == {"value": 0.5, "unit": "s"}, got
        assert "battery.T_b" in got
    up.signal(signal.SIGINT)
    assert up.wait(90) == 0, up.stderr_text()[-3000:]

    (recording,) = out.glob("flt-*.mcap")
    events = [
        m.data
        for m in iter_messages(recording)
        if "/event/" in m.topic and isinstance(m.data, dict)
    ]
    tuned = [(e["source"], e["name"], e["new"], e["unit"]) for e in events if e["kind"] == "tuned"]
    assert tuned == [
        ("cycler", "cycler.limits.I", [-2.0, 2.0], "A"),
        ("cycler", "cycler.cmd_timeout", 0.5, "s"),
    ], tuned
    clamps = [e for e in events if e["kind"] == "clamp" and e["source"] == "cycler"]
    assert clamps and clamps[0]["signals"]["I"]["limit"] == [-2.0, 2.0], clamps[:1]
