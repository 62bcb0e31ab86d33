"""One WAN round trip per step: a two-site rig's steps, traced in every process, each cross
between the sites exactly once each way (the sim host's inputs out, the outputs back)."""

from __future__ import annotations

import json
import signal
from pathlib import Path

import pytest

from bench.sites_trace import crossing_summary, rig_sites, step_crossings, trace_crossings
from hilmesh.realtime import steptrace
from hilmesh.rig import load_rig
from tests.conftest import Spawner
from tests.sites.rigs import sites_rig

PATH = steptrace.step_path("battery", "cycler")


def _points(steps: int = 3) -> dict[str, dict[int, int]]:
    """A step path marked 1 us apart per point, every step 1 ms after the last."""
    return {p: {k: k * 1_000_000 + i * 1000 for k in range(steps)} for i, p in enumerate(PATH)}


def test_the_coordinator_at_the_hardware_crosses_once_each_way() -> None:
    sites = {"simhost": "office", "coordinator": "lab", "station:cycler": "lab"}
    crossings = step_crossings(_points(), sites)
    assert set(crossings.values()) == {(("office", "lab"), ("lab", "office"))}
    assert crossing_summary(crossings)["once_each_way"] == 3


def test_a_coordinator_at_a_third_site_crosses_twice_each_way() -> None:
    sites = {"simhost": "office", "coordinator": "hq", "station:cycler": "lab"}
    summary = crossing_summary(step_crossings(_points(), sites))
    assert summary["once_each_way"] == 0
    assert summary["patterns"] == {"office->hq hq->lab lab->hq hq->office": 3}


def test_points_of_unknown_nodes_are_left_out() -> None:
    points = {"simhost.start": {0: 1}, "recorder.wrote": {0: 2}, "station.x.cmd": {0: 3}}
    assert step_crossings(points, {"simhost": "a"}) == {0: ()}


@pytest.mark.slow
@pytest.mark.timeout(240)
def test_each_step_of_a_two_site_rig_crosses_once_each_way(spawn: Spawner, tmp_path: Path) -> None:
    rig_path = sites_rig(tmp_path, duration=2.0)
    trace = tmp_path / "trace"
    env = {steptrace.ENV: str(trace)}
    up = ("up", str(rig_path), "--site")
    lab = spawn.hilmesh(*up, "lab", "--out", str(tmp_path / "lab"), env=env)
    lab.wait_line(r"site lab ready", timeout=120, stream="stderr")
    office = spawn.hilmesh(*up, "office", "--out", str(tmp_path / "office"), "--json", env=env)
    assert office.wait(timeout=150) == 0, office.stderr_text()
    result = json.loads(office.lines()[-1])
    lab.signal(signal.SIGTERM)
    assert lab.wait(timeout=60) == 0, lab.stderr_text()
    rig = load_rig(rig_path)
    assert rig_sites(rig)["station:cycler"] == "lab" and rig_sites(rig)["simhost"] == "office"
    # Every process wrote its trace: the sim host's, the coordinator's, the station's points.
    points = steptrace.load(trace)
    assert {"simhost.sent", "coordinator.battery.cmd", "station.cycler.driver"} <= set(points)
    summary = trace_crossings(trace, rig)
    assert summary["steps"] == result["steps"] == 200, summary
    assert summary["once_each_way"] == summary["steps"], summary
    assert summary["patterns"] == {"office->lab lab->office": 200}, summary
