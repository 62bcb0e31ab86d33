"""`hilmesh ctl` against a real rig (router, station, coordinator, sim host): each verb answers
with its outcome, the rig is named first or with --rig after the verb, and the counter of late
measurements is not shown as late steps."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from tests.conftest import Proc, Spawner, wait_until
from tests.coordinator.rigs import battery_rig


def _done(proc: Proc, timeout: float = 60.0) -> tuple[int, list[str], list[str]]:
    code = proc.wait(timeout)
    return code, proc.lines(), proc.lines("stderr")


def _state(spawn: Spawner, rig: str) -> dict:
    code, out, err = _done(spawn.hilmesh("ctl", rig, "status", "--json"))
    assert code == 0, err
    return json.loads("\n".join(out))["bindings"]["battery"]


@pytest.mark.timeout(240)
def test_ctl_verbs_answer_with_their_outcome(spawn: Spawner, router: str, tmp_path: Path) -> None:
    # Off line at start, and no sim host yet: nothing steps.
    rig = battery_rig(
        tmp_path, router, name="octl", sync="realtime", duration=300.0, miss_limit=50, online=False
    )
    r = str(rig)
    spawn.hilmesh("station", r, "cycler").wait_line("ready", timeout=60)  # RIG first
    spawn.hilmesh("coordinator", r).wait_line("ready", timeout=60)

    # No run: the station arms and the binding joins at the first step of the next run.
    code, out, err = _done(spawn.hilmesh("ctl", r, "switch", "battery", "hardware"))
    assert code == 0, err
    assert out == [
        "switch battery: armed; joins the hardware at the first step of the next run (no run "
        "now) (source model, state standby, fault -)"
    ], out

    spawn.hilmesh("simhost", "--rig", r).wait_line("ready", timeout=60)
    wait_until(lambda: _state(spawn, r)["state"] == "online", 60, 0.2, "the binding on line")

    # To the model: done when the reply comes.
    code, out, err = _done(spawn.hilmesh("ctl", r, "switch", "battery", "model"))
    assert code == 0, err
    assert out == [
        "switch battery: on the model, station commanded safe (source model, state standby, "
        "fault -)"
    ], out

    # To the hardware: the reply waits for the on-line sequence (arm, rest step, join).
    code, out, err = _done(spawn.hilmesh("ctl", "switch", "battery", "hardware", "--rig", r))
    assert code == 0, err
    assert out == ["switch battery: on the hardware (source hardware, state online, fault -)"], out

    # offline / online say the same, --json carries the outcome.
    code, out, err = _done(spawn.hilmesh("ctl", r, "offline", "battery"))
    assert code == 0 and "source model, state standby" in out[0], (out, err)
    code, out, err = _done(spawn.hilmesh("ctl", r, "online", "battery", "--json"))
    assert code == 0, err
    reply = json.loads("\n".join(out))
    assert reply["done"] and reply["outcome"] == "on the hardware" and reply["state"] == "online"
    code, out, err = _done(spawn.hilmesh("ctl", r, "online", "battery"))
    assert code == 0 and out[0].startswith("online battery: already on the hardware"), out
    code, out, err = _done(spawn.hilmesh("ctl", r, "arm", "battery"))
    assert code == 0 and out[0].startswith("arm battery: station armed ("), out
    code, out, err = _done(spawn.hilmesh("ctl", r, "reset", "battery"))
    assert code == 0 and out[0].startswith("reset battery: no latched fault ("), out

    # --no-wait: the coordinator has taken the verb, the sequence goes on behind.
    code, out, err = _done(spawn.hilmesh("ctl", r, "offline", "battery"))
    assert code == 0, err
    code, out, err = _done(
        spawn.hilmesh("ctl", r, "--timeout", "5", "online", "battery", "--no-wait")
    )
    assert code == 0, err
    # (a loaded machine may step twice before the reply is built: then it is on line already)
    started = "online battery: on-line sequence started; joins the hardware at the next step ("
    assert out[0].startswith((started, "online battery: on the hardware (")), out
    wait_until(lambda: _state(spawn, r)["state"] == "online", 30, 0.2, "the binding on line")

    # status, with --rig after the verb: late steps (the sim host's) and stray measurements
    # under their own names.
    code, out, err = _done(spawn.hilmesh("ctl", "status", "--rig", r))
    assert code == 0, err
    counters = [line for line in out if line.strip().startswith("steps ")]
    assert counters and re.search(r"unmatched_meas \d+", counters[0]), out
    assert re.search(r"(^|, )late \d", counters[0]), counters
    code, out, err = _done(spawn.hilmesh("ctl", r, "status", "--json"))
    assert code == 0, err
    shown = json.loads("\n".join(out))["bindings"]["battery"]["counters"]
    assert "unmatched_meas" in shown and isinstance(shown["late"], int), shown

    # Refusals are one line, exit 2; a verb with no rig says how to name one.
    code, _out, err = _done(spawn.hilmesh("ctl", r, "switch", "batery", "model"))
    assert code == 2 and len(err) == 1 and "did you mean 'battery'" in err[0], err
    code, _out, err = _done(spawn.hilmesh("ctl", "status"))
    assert code == 2 and err == [
        "hilmesh ctl: error: no rig given: name the rig file (RIG or --rig FILE)"
    ]
