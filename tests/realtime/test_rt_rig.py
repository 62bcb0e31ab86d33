"""Real time in real processes: a rig with [realtime] on and off, pinned to one CPU, overrunning,
and `hilmesh rt check`. Every run is `hilmesh up` with its own router on a free port."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from hilmesh.realtime import grant
from hilmesh.realtime.config import RealtimeConfig
from hilmesh.record.info import log_info
from hilmesh.record.reader import iter_messages
from tests.conftest import Spawner

RIG = """\
[rig]
name = "{name}"
step = "{step}"
sync = "realtime"
cycle = "us06"
vehicle = "ev1"

[mesh]
connect = ["tcp/127.0.0.1:7447"]
mode = "peer"

[stations.cycler]
component = "battery"
driver = "sim://battery?rating=deka-6tagm&SOC=0.6"
rating = "deka-6tagm"
miss_limit = 50

[bindings.battery]
component = "battery"
prototype = "deka-6tagm-pack30"
station = "cycler"
initial = {{ SOC = 0.6 }}

[processes]
host = ["simhost", "coordinator", "recorder"]

[realtime]
{realtime}
"""

FIFO_OK = os.geteuid() == 0


def run_rig(  # type: ignore[no-untyped-def]
    spawn: Spawner, tmp_path: Path, name: str, step: str, realtime: str, steps: int, miss: int = 50
):
    rig = tmp_path / f"{name}.toml"
    text = RIG.format(name=name, step=step, realtime=realtime)
    rig.write_text(text.replace("miss_limit = 50", f"miss_limit = {miss}"))
    out = tmp_path / name
    proc = spawn.hilmesh(
        "up", str(rig), "--router", "tcp/127.0.0.1:0", "--out", str(out), "--json",
        "--steps", str(steps),
    )  # fmt: skip
    assert proc.wait(timeout=150) == 0, proc.stderr_text()
    result = json.loads(proc.lines()[-1])
    (recording,) = result["recordings"]
    return result, recording, proc.stderr_text()


def answered_steps(recording: str) -> list[int]:
    return sorted(
        m.data["k"] for m in iter_messages(recording) if m.topic.endswith("/sim/battery/out")
    )


def stats_blocks(recording: str) -> list[dict]:  # type: ignore[type-arg]
    return [m.data for m in iter_messages(recording) if m.topic.endswith("/stats/simhost")]


@pytest.mark.slow
@pytest.mark.timeout(320)
@pytest.mark.skipif(not FIFO_OK, reason="SCHED_FIFO needs root or CAP_SYS_NICE here")
def test_a_rig_records_the_same_steps_with_real_time_on_and_off(spawn, tmp_path) -> None:  # type: ignore[no-untyped-def]
    runs = {}
    for name, table in (("rt-on", "enabled = true"), ("rt-off", "enabled = false")):
        result, recording, _ = run_rig(spawn, tmp_path, name, "5 ms", table, 400)
        assert result["steps"] == 400, result
        if name == "rt-on":
            assert result["realtime"]["fifo"] is True, result
            assert result["realtime"]["priority"] == grant.priority(RealtimeConfig(enabled=True))
            assert not result["realtime"]["refused"]
            # Only the step path keeps the priority: the sim host's pacer and Zenoh's threads.
            host = result["nodes"]["simhost"]["realtime"]
            station = result["nodes"]["station:cycler"]["realtime"]
            assert host["threads"] == {
                "node-simhost": "fifo",
                "node-coordinator": "other",
                "node-recorder": "other",
            }, host
            assert station["threads"] == {"node-cycler": "other"}, station
            assert station["fifo_threads"] >= 1 and host["fifo_threads"] >= 2, (host, station)
        else:
            assert result["realtime"] is None, result
        assert answered_steps(recording) == list(range(400)), name
        blocks = stats_blocks(recording)
        per_step = [v for b in blocks for v in b["tet_us"]]
        assert len(per_step) == 400 and blocks[0]["k0"] == 0, blocks[:1]
        assert blocks[-1]["late"] == result["late"], (blocks[-1], result)
        run = log_info(recording).run  # `hilmesh log info`: the same counters, same names
        assert run["steps"] == 400 and run["late"] == result["late"], run
        assert run["late_by_binding"] == {"battery": result["bindings"]["battery"]["late"]}
        runs[name] = result
    for r in runs.values():
        assert r["tet_p50_us"] is not None and r["tet_p50_us"] < r["tet_max_us"], r


@pytest.mark.slow
@pytest.mark.alone  # 1 kHz on one CPU: at least half the steps in time
@pytest.mark.timeout(200)
@pytest.mark.skipif(not FIFO_OK, reason="SCHED_FIFO needs root or CAP_SYS_NICE here")
def test_pinned_to_one_cpu_under_fifo_the_rig_answers_its_steps(spawn, tmp_path) -> None:  # type: ignore[no-untyped-def]
    """Sim host, coordinator, recorder and station on CPU 0 at SCHED_FIFO, 1 kHz: the thread that
    carries each measurement must get the CPU before the deadline (a waiting step that polls
    without yielding starves it, and not one step is answered in time)."""
    table = "enabled = true\n[realtime.cpus]\nhost = [0]\nstation-cycler = [0]\n"
    result, _, _ = run_rig(spawn, tmp_path, "pinned", "1 ms", table, 1000)
    assert result["realtime"]["fifo"] and result["realtime"]["cpus"] == [0], result
    counts = result["bindings"]["battery"]
    # A wait that polls without yielding answers none in time (1000 of 1000 late). One CPU at
    # 1 kHz for four processes leaves no room for the VM's stalls (its own 1 kHz wake-ups were
    # over budget 12 % of the time at worst; the rig then ran 83-93 % late on the tree before
    # and after), so the bound is a twentieth, not a share a lab would run with.
    assert counts["hardware"] >= 50, result  # answered in time, from the station
    assert result["late"] <= 950, result


@pytest.mark.slow
@pytest.mark.timeout(200)
def test_a_binding_that_keeps_missing_its_deadline_falls_back_to_its_model(spawn, tmp_path) -> None:  # type: ignore[no-untyped-def]
    """A 100 us step: no round trip through a station process fits, so every answer is late;
    after max_overruns in a row the coordinator trips the binding, and the model answers."""
    table = 'enabled = false\nmax_overruns = 20\ngrace = "0 s"'
    # Staleness at 0.5 s (5000 steps): the overruns, 2 ms in, are what trips the binding.
    result, recording, _ = run_rig(spawn, tmp_path, "overrun", "100 us", table, 3000, miss=5000)
    counts = result["bindings"]["battery"]
    assert counts["model"] > 0 and result["late"] >= 20, result
    events = [m.data for m in iter_messages(recording) if "/event/" in m.topic]
    overruns = [e for e in events if e.get("kind") == "overrun"]
    faults = [e for e in events if e.get("kind") == "fault"]
    assert overruns and overruns[0]["binding"] == "battery", events[-5:]
    assert any("overrun: 20 deadlines missed in a row" in f["reason"] for f in faults), faults
    assert all(f["fault_kind"] == "communication" for f in faults), faults  # only late


@pytest.mark.timeout(120)
def test_rt_check_reports_the_floor_with_a_verdict(spawn) -> None:  # type: ignore[no-untyped-def]
    proc = spawn.hilmesh("rt", "check", "--rate", "500", "--seconds", "1", "--json")
    assert proc.wait(timeout=90) in (0, 1), proc.stderr_text()
    report = json.loads(proc.lines()[-1])
    assert report["budget_us"] == 2000.0 and report["machine"]["cpus"] == os.cpu_count()
    whats = [f["what"] for f in report["floors"]]
    assert whats[0].startswith("wake-up latency") and any("Zenoh" in w for w in whats), whats
    for f in report["floors"]:
        if f["p50_us"] is not None:
            assert 0 <= f["p50_us"] <= f["p99_us"] <= f["max_us"], f
    assert report["ok"] == (not report["advice"]), report


SPINNER = """
import os, threading, time
from hilmesh.realtime import grant
from hilmesh.realtime.config import RealtimeConfig
from hilmesh.realtime.watchdog import SpinWatchdog
g = grant.apply(RealtimeConfig(enabled=True, lock_memory=False), "spin-test")
assert g.fifo, g.lines
stop = threading.Event()
dog = SpinWatchdog(stop, print)
dog.start()
ids = []
def spin():
    ids.append(threading.get_native_id())
    end = time.monotonic() + 5.0  # bounded: the test machine is never held longer
    while not stop.is_set() and time.monotonic() < end:
        pass
t0 = time.monotonic()
worker = threading.Thread(target=spin)
worker.start()
worker.join()
print("stopped after", round(time.monotonic() - t0, 3), "tripped", dog.tripped == ids)
"""


@pytest.mark.alone  # a SCHED_FIFO thread that spins: it would starve a neighbour's CPU
@pytest.mark.timeout(60)
@pytest.mark.skipif(not FIFO_OK, reason="SCHED_FIFO needs root or CAP_SYS_NICE here")
def test_a_real_time_thread_that_never_yields_is_demoted_and_the_rig_stopped(spawn) -> None:  # type: ignore[no-untyped-def]
    proc = spawn.python("-c", SPINNER)
    assert proc.wait(timeout=30) == 0, proc.stderr_text()
    out = "\n".join(proc.lines())
    assert "without yielding; put back to normal priority" in out, out
    assert "tripped True" in out, out
    took = float(out.split("stopped after ")[1].split()[0])
    assert took < 5.0, out  # stopped by the watchdog, not by the spinner's own bound


def _policies(pid: int) -> dict[int, int]:
    out = {}
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            out[int(task.name)] = os.sched_getscheduler(int(task.name))
        except OSError:
            continue
    return out


@pytest.mark.timeout(120)
@pytest.mark.skipif(not FIFO_OK, reason="SCHED_FIFO needs root or CAP_SYS_NICE here")
def test_the_router_up_starts_carries_the_steps_at_the_rigs_priority(spawn, tmp_path) -> None:  # type: ignore[no-untyped-def]
    """In client mode every step passes the router twice: its Zenoh threads run at the rig's
    priority, the launching thread of `hilmesh up` at normal priority."""
    text = RIG.format(name="routed", step="10 ms", realtime="enabled = true").replace(
        'mode = "peer"\n', ""
    )
    rig = tmp_path / "routed.toml"
    rig.write_text(text)
    proc = spawn.hilmesh(
        "up", str(rig), "--router", "tcp/127.0.0.1:0", "--out", str(tmp_path / "o"),
        "--steps", "100000",
    )  # fmt: skip
    line = proc.wait_line(r"hilmesh router: real time", timeout=60, stream="stderr")
    assert "SCHED_FIFO 10" in line, line  # the suite's cap (HILMESH_RT_PRIORITY_MAX)
    proc.wait_line(r"router listening", timeout=60, stream="stderr")
    policies = _policies(proc.pid)
    assert policies[proc.pid] == os.SCHED_OTHER, policies
    assert sum(p == os.SCHED_FIFO for p in policies.values()) >= 1, policies
    proc.stop()
