"""`hilmesh up RIG --site NAME`: two sites on loopback, each with its own router, linked; a run
across them recorded at both; a site's router unreachable is one line and exit 2."""

from __future__ import annotations

import json
import signal
from pathlib import Path

import pytest

from hilmesh.record.merge import merge
from hilmesh.record.reader import iter_messages
from tests.conftest import Spawner, free_port
from tests.sites.rigs import sites_rig


def _site(spawn: Spawner, rig: Path, site: str, out: Path, *extra: str):  # type: ignore[no-untyped-def]
    return spawn.hilmesh("up", str(rig), "--site", site, "--out", str(out), *extra)


def _keys(recording: str) -> dict[str, int]:
    out: dict[str, int] = {}
    for m in iter_messages(recording, topics=None):
        out[m.topic] = out.get(m.topic, 0) + 1
    return out


@pytest.mark.slow
@pytest.mark.timeout(240)
def test_a_run_across_two_sites_is_recorded_at_both(spawn: Spawner, tmp_path: Path) -> None:
    rig = sites_rig(tmp_path, duration=3.0)
    lab = _site(spawn, rig, "lab", tmp_path / "lab")
    lab.wait_line(r"site lab ready", timeout=120, stream="stderr")
    assert any("site office's router" in line for line in lab.lines("stderr"))  # not up yet
    office = _site(spawn, rig, "office", tmp_path / "office", "--json")
    assert office.wait(timeout=150) == 0, office.stderr_text()
    result = json.loads(office.lines()[-1])
    assert result["site"] == "office" and result["steps"] == 300, result
    assert result["bindings"]["battery"]["hardware"] == 299, result["bindings"]
    lab.signal(signal.SIGTERM)
    assert lab.wait(timeout=60) == 0, lab.stderr_text()
    (at_office,) = result["recordings"]
    (at_lab,) = sorted((tmp_path / "lab").glob("sites-*.mcap"))
    office_keys, lab_keys = _keys(at_office), _keys(str(at_lab))
    # Each site records what it sees: the step's exchange at both, the commands at the lab only.
    for keys in (office_keys, lab_keys):
        assert keys["hil/sites/sim/battery/in"] == 300, keys
        assert keys["hil/sites/sim/battery/out"] == 300, keys
    assert lab_keys["hil/sites/station/cycler/cmd"] >= 299
    err = office.stderr_text()
    assert "recorder-lab joined" in err and "Traceback" not in err, err
    # Both recordings on one timeline: every step once, the lab's commands in too.
    merged = tmp_path / "merged.mcap"
    report = merge([at_office, at_lab], merged)
    assert report.offsets[1].method == "exchange", report.offsets
    assert abs(report.offsets[1].offset_ns) < 50_000_000  # one host: one clock, give or take
    keys = _keys(str(merged))
    assert keys["hil/sites/sim/battery/in"] == 300 and keys["hil/sites/sim/battery/out"] == 300
    assert keys["hil/sites/station/cycler/cmd"] == lab_keys["hil/sites/station/cycler/cmd"]


@pytest.mark.timeout(60)
def test_a_site_router_unreachable_is_one_line(spawn: Spawner, tmp_path: Path) -> None:
    rig = sites_rig(tmp_path)
    proc = _site(spawn, rig, "lab", tmp_path / "out", "--no-router")
    assert proc.wait(timeout=50) == 2
    err = proc.stderr_text().strip().splitlines()
    assert len(err) == 1, err
    assert "site lab" in err[0] and "unreachable" in err[0], err


@pytest.mark.timeout(60)
def test_a_site_router_that_cannot_listen_is_one_line(spawn: Spawner, tmp_path: Path) -> None:
    rig = sites_rig(tmp_path, host="192.0.2.1", ports=(free_port(), free_port()))
    proc = _site(spawn, rig, "lab", tmp_path / "out")
    assert proc.wait(timeout=50) == 2
    err = proc.stderr_text().strip().splitlines()
    assert len(err) == 1, err
    assert "site lab" in err[0] and "tcp/192.0.2.1:" in err[0], err


@pytest.mark.timeout(60)
def test_an_unknown_site_is_one_line(spawn: Spawner, tmp_path: Path) -> None:
    proc = _site(spawn, sites_rig(tmp_path), "moon", tmp_path / "out")
    assert proc.wait(timeout=50) == 2
    (line,) = proc.stderr_text().strip().splitlines()
    assert "--site moon: no such site (sites: lab, office)" in line
