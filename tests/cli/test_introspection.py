"""Terminal introspection of a running rig (router, station, coordinator, recorder, sim host):
topic list/echo/hz, ctl events/watch, station-info, and the ctl lines."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from tests.conftest import Proc, Spawner
from tests.coordinator.rigs import battery_rig


def _done(proc: Proc, timeout: float = 30.0) -> tuple[int, list[str], list[str]]:
    code = proc.wait(timeout)
    return code, proc.lines(), proc.lines("stderr")


@pytest.mark.timeout(180)
def test_introspection_of_a_running_rig(spawn: Spawner, router: str, tmp_path: Path) -> None:
    rig = battery_rig(
        tmp_path, router, name="intro", sync="realtime", duration=120.0, miss_limit=50
    )
    r = str(rig)
    station = spawn.hilmesh("station", "cycler", "--rig", r)
    coord = spawn.hilmesh("coordinator", "--rig", r)
    station.wait_line("ready", timeout=30)
    coord.wait_line("ready", timeout=30)
    rec_dir = tmp_path / "rec"
    recorder = spawn.hilmesh("record", "--rig", r, "-o", str(rec_dir))
    recorder.wait_line(r"^hilmesh record: (ready, )?writing ", timeout=30)
    host = spawn.hilmesh("simhost", "--rig", r)
    host.wait_line("ready", timeout=30)

    # topic echo: three step messages as JSON lines; a queryable is asked once.
    echo = spawn.hilmesh("topic", "echo", r, "sim/battery/out", "-n", "3", "--json")
    code, out, err = _done(echo)
    assert code == 0, err
    rows = [json.loads(line) for line in out]
    assert len(rows) == 3 and all(set(row) >= {"k", "t", "s", "src"} for row in rows)
    assert rows[0]["key"] == "hil/intro/sim/battery/out" and "V" in rows[0]["s"]
    code, out, err = _done(spawn.hilmesh("topic", "echo", r, "station/cycler/info"))
    assert code == 0, err
    assert json.loads("\n".join(out))["rating"]["name"] == "deka-6tagm"
    code, out, err = _done(spawn.hilmesh("topic", "echo", r, "sim/battery/in", "-n", "2"))
    assert code == 0 and re.match(r"k \d+  t [\d.]+ s  I -?[\d.e+-]+ A  src simhost", out[0]), out

    # topic list: live rates and who is up.
    code, out, err = _done(spawn.hilmesh("topic", "list", r, "--json", "--wait", "1.5"))
    assert code == 0, err
    keys = {row["key"]: row for row in json.loads("\n".join(out))}
    assert keys["hil/intro/sim/battery/in"]["rate_hz"] > 0, keys
    assert keys["hil/intro/station/cycler/meas"]["rate_hz"] > 0
    assert keys["hil/intro/alive/cycler"]["live"] == "up"
    assert keys["hil/intro/alive/coordinator"]["live"] == "up"
    assert keys["hil/intro/station/cycler/info"]["live"] == "owner up"

    # topic hz: the measurement rate of a 100 Hz real-time rig, in that order of magnitude.
    code, out, err = _done(spawn.hilmesh("topic", "hz", r, "station/cycler/meas", "--for", "2"))
    assert code == 0, err
    rates = [float(m.group(1)) for line in out if (m := re.search(r"rate ([\d.]+) Hz", line))]
    assert rates and 5 < rates[-1] < 1000, out  # 100 Hz, on a loaded machine
    assert "missing" in out[-1]

    # station-info: rating with units, state, link latency.
    code, out, err = _done(spawn.hilmesh("station", "info", r, "cycler"))
    assert code == 0, err
    text = "\n".join(out)
    assert "station cycler (battery): state armed, fault -" in text
    assert re.search(r"R_int = [\d.e-]+ ohm", text) and "link to the coordinator" in text
    code, _out, err = _done(spawn.hilmesh("station-info", r, "cyclr"))
    assert code == 2 and "did you mean 'cycler'" in err[0] and len(err) == 1

    # ctl watch: a table, refreshed.
    code, out, err = _done(spawn.hilmesh("ctl", "--rig", r, "watch", "--count", "2"))
    assert code == 0, err
    tables = [line for line in out if line.startswith("rig intro")]
    assert len(tables) == 2
    battery = [line for line in out if line.startswith("battery ")]
    assert battery and "hardware" in battery[-1] and "cycler" in battery[-1]

    # ctl lines: '-' for no fault; a typo is one line with a suggestion.
    code, out, err = _done(spawn.hilmesh("ctl", "--rig", r, "switch", "battery", "model"))
    assert code == 0, err
    assert out == [
        "switch battery: on the model, station commanded safe (source model, state standby, "
        "fault -)"
    ]
    code, _out, err = _done(spawn.hilmesh("ctl", "--rig", r, "reset", "batery"))
    assert code == 2 and len(err) == 1 and "did you mean 'battery'" in err[0]

    # ctl events: recorded ones first (on line, the transfer just made), then live.
    events = ("events", "--log", str(rec_dir), "-n", "200", "--follow", "--for", "2")
    code, out, err = _done(spawn.hilmesh("ctl", "--rig", r, *events))
    assert code == 0, err
    assert any(re.search(r"coordinator: online at k=\d+", line) for line in out), "\n".join(out)
    assert any("coordinator: transfer" in line and "operator" in line for line in out)
    assert any("simhost: progress" in line for line in out)  # live, every 0.5 s
    code, out, err = _done(spawn.hilmesh("ctl", "--rig", r, "events", "--log", str(tmp_path)))
    assert code == 1 and f"no recording of rig intro in {tmp_path}" in err[0], err

    code, out, err = _done(spawn.hilmesh("ctl", "--rig", r, "stop"))
    assert code == 0 and out and "stopping" in out[0] and "None" not in out[0], (out, err)
    coord.wait(20)
