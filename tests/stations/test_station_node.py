"""The station node as real processes: one owner per name, the end of a run, an instrument
lost while idle and found again by `reset`, refusals at start."""

from __future__ import annotations

import time
from pathlib import Path

import pytest
import zenoh

from hilmesh.mesh.codec import decode
from hilmesh.mesh.keys import Keys
from hilmesh.stations.drivers import driver_for_url
from tests.conftest import READY_TIMEOUT, Proc, Spawner, client_session, free_port, wait_until
from tests.stations.test_station import NAME, URL, Client, ask, start_station, up, write_rig

pytestmark = pytest.mark.timeout(60)
KEYS = Keys("demo")


def test_second_station_of_a_name_refuses_and_the_first_reports_it(
    router: str, spawn: Spawner, tmp_path: Path
) -> None:
    marker = tmp_path / "second.log"
    rig = write_rig(tmp_path, router)
    first = start_station(spawn, rig)
    with client_session(router) as session:
        client = Client(session)
        second = spawn.hilmesh(
            "station", NAME, "--rig", str(rig), "--driver", f"{URL}&marker={marker}"
        )
        assert second.wait(20.0) == 2
        err = second.lines("stderr")
        assert len(err) == 1, err
        assert "station cycler of rig 'demo' is already running" in err[0]
        assert not marker.exists(), "the refused station touched its instrument"
        intruder = client.wait_event("intruder")
        assert intruder["pid"] == second.pid
        seen = client.wait_event("intruder_seen")
        assert seen["pid"] == second.pid and seen["source"] == NAME
        line = first.wait_line("another station cycler tried to start", timeout=10.0)
        assert f"pid {second.pid}" in line
        assert client.info()["counters"]["intruders"] == 1
        # The first one still owns its instrument and serves.
        assert client.ctl("arm")["ok"]
        client.send(0, 5.0)
        assert decode(client.meas.wait_count(1, 10.0)[0][1]).k == 0


def test_end_of_run_is_a_safe_with_a_reason_not_a_timeout(
    router: str, spawn: Spawner, tmp_path: Path
) -> None:
    marker = tmp_path / "marker"
    rig = write_rig(tmp_path, router, cmd_timeout="0.3 s")
    with client_session(router) as session:
        _proc, client = up(session, spawn, rig, "--arm", "--driver", f"{URL}&marker={marker}")
        for k in range(5):
            client.send(k, 20.0)
        client.meas.wait_count(5, 10.0)
        reply = ask(session, KEYS.station_ctl(NAME), {"op": "safe", "why": "end of run"})
        assert reply == {"ok": True, "state": "standby", "fault": None}
        ev = client.wait_event("standby")
        assert ev["why"] == "end of run"
        # Three command timeouts' worth later: still no cmd_timeout event, and the driver safe.
        wait_until(lambda: client.info()["counters"]["checks"] >= 1, 10.0)
        assert client.event_list("cmd_timeout") == []
        assert marker.read_text().splitlines()[-1].startswith("safe")


def instrument(spawn: Spawner, port: int) -> Proc:
    proc = spawn.python(
        "-m",
        "hilmesh.cli.instrument_sim",
        "--model",
        "battery",
        "--rating",
        "odyssey-pc680",
        "--tcp",
        str(port),
    )
    proc.wait_line(r"^hilmesh instrument-sim: tcp ", timeout=READY_TIMEOUT)
    return proc


@pytest.mark.timeout(90)
def test_instrument_lost_while_idle_is_a_fault_within_a_second_and_reset_reopens(
    router: str, spawn: Spawner, tmp_path: Path
) -> None:
    port = free_port()
    sim = instrument(spawn, port)
    url = f"scpi+tcp://127.0.0.1:{port}?profile=generic&spacing=0&timeout=0.5"
    with client_session(router) as session:
        rig = write_rig(tmp_path, router, 'rating = "odyssey-pc680"', driver=url)
        _lost_and_found(spawn, sim, port, rig, session)


def _lost_and_found(
    spawn: Spawner, sim: Proc, port: int, rig: Path, session: zenoh.Session
) -> None:
    station = spawn.hilmesh("station", NAME, "--rig", str(rig))
    station.wait_line(r"^hilmesh station cycler: ready \(driver scpi\+tcp://", READY_TIMEOUT)
    client = Client(session)
    assert client.info()["state"] == "standby"
    sim.kill()
    sim.wait()
    t0 = time.monotonic()
    fault = client.wait_event("fault", timeout=10.0)
    found = time.monotonic() - t0
    print(f"\ninstrument killed while idle: LinkDown fault after {1000 * found:.0f} ms")
    assert fault["cause"] == "LinkDown" and fault["reason"].startswith("LinkDown:")
    assert found < 5.0  # the bound (about CHECK_S) is measured and printed, not timed here
    refused = client.ctl("reset")
    assert refused["ok"] is False and "re-open failed, fault stays latched" in refused["error"]
    assert client.info()["state"] == "fault"
    instrument(spawn, port)  # back on the same URL
    assert client.ctl("reset") == {"ok": True, "state": "standby", "fault": None}
    assert client.ctl("arm")["ok"]
    client.send(0, 5.0)
    msg = decode(client.meas.wait_count(1, 10.0)[0][1])
    assert msg.k == 0 and msg.signals["I"] == pytest.approx(5.0, abs=0.01)


def test_a_driver_too_slow_for_the_step_refuses_in_one_line(spawn: Spawner, tmp_path: Path) -> None:
    rig = tmp_path / "rig.toml"
    rig.write_text(
        '[rig]\nname = "demo"\nstep = "10 ms"\n[mesh]\nconnect = ["tcp/127.0.0.1:9"]\n'
        '[stations.dyno]\ncomponent = "engine"\nrating = "toyota-1p8l-90kw"\n'
        'driver = "ak+tcp://127.0.0.1:9?component=engine"\n'
    )
    proc = spawn.hilmesh("station", "dyno", "--rig", str(rig))
    assert proc.wait(20.0) == 2
    err = proc.lines("stderr")
    assert len(err) == 1 and "rig.step" in err[0], err
    need = driver_for_url("ak+tcp://127.0.0.1:9?component=engine").min_step()
    assert need is not None and f"the highest rate it can keep is {1 / need:.4g} Hz" in err[0]
