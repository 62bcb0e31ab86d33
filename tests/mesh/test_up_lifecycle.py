"""`hilmesh up` and `hilmesh demo` under the signals a lab sends, and a station lost mid-run.

Real processes: the rig's children are found in /proc by a marker in their environment (each
inherits it from the launcher), so a test can tell that none outlived its launcher. Whatever a
test leaves, its teardown kills (the marked processes are this test's own).
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import signal
import uuid
from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.conftest import Spawner, wait_until
from tests.mesh.test_up import COMPOSED, _last_apply_then_safe, up, write_rig

MARK = "HILMESH_TEST_RIG_MARK"


def marked(mark: str) -> dict[int, str]:
    """pid -> command line of every live process whose environment carries `mark`."""
    out = {}
    needle = f"{MARK}={mark}".encode()
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            env = (entry / "environ").read_bytes().split(b"\0")
            cmdline = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode()
        except OSError:
            continue
        if needle in env:
            out[int(entry.name)] = cmdline
    return out


@pytest.fixture
def mark() -> Iterator[str]:
    """A marker for one test's processes; any still alive at teardown are killed."""
    value = uuid.uuid4().hex
    yield value
    for pid in marked(value):
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGCONT)
            os.kill(pid, signal.SIGKILL)


def pids_of(mark: str, needle: str) -> list[int]:
    return [pid for pid, cmd in marked(mark).items() if needle in cmd]


def _running(spawn: Spawner, tmp_path: Path, mark: str, name: str, mode: str = "peer"):  # type: ignore[no-untyped-def]
    marker = tmp_path / "marker"
    rig = write_rig(
        tmp_path, name, COMPOSED, sync="realtime", duration=120, marker=marker, mode=mode
    )
    proc = up(spawn, rig, tmp_path / "out", env={MARK: mark})
    proc.wait_line(r"every node ready", timeout=60, stream="stderr")
    wait_until(lambda: marker.exists() and "apply" in marker.read_text(), 30, 0.05, "commands")
    children = set(marked(mark)) - {proc.pid}
    assert pids_of(mark, "station:cycler") and pids_of(mark, "simhost"), marked(mark)
    return proc, rig, marker, children


@pytest.mark.slow
@pytest.mark.timeout(120)
@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGHUP])
def test_sigterm_and_sighup_stop_the_rig_in_order(spawn, tmp_path, mark, signum) -> None:  # type: ignore[no-untyped-def]
    proc, _rig, marker, _children = _running(spawn, tmp_path, mark, f"up-sig{int(signum)}")
    proc.signal(signum)
    assert proc.wait(timeout=60) == 0, proc.stderr_text()
    assert marked(mark) == {}, "every process of the rig ended with its launcher"
    assert _last_apply_then_safe(marker), marker.read_text()[-400:]
    assert json.loads(proc.lines()[-1])["recordings"]


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_nothing_outlives_a_killed_launcher(spawn, tmp_path, mark) -> None:  # type: ignore[no-untyped-def]
    proc, _rig, marker, children = _running(spawn, tmp_path, mark, "up-kill")
    assert children
    proc.kill()
    proc.wait(timeout=10)
    wait_until(lambda: not marked(mark), 60, 0.05, lambda: f"the rig to end: {marked(mark)}")
    # The kernel's SIGTERM stopped the station in order: its instrument is safe.
    assert _last_apply_then_safe(marker), marker.read_text()[-400:]


@pytest.mark.slow
@pytest.mark.timeout(180)
def test_sigterm_brings_the_demo_down(spawn, tmp_path, mark) -> None:  # type: ignore[no-untyped-def]
    args = ("demo", "--driver", "sim", "--plant", "1rc", "--parallel", "1")
    proc = spawn.hilmesh(*args, "--out", str(tmp_path / "demo"), env={MARK: mark})
    proc.wait_line(r"\d+%", timeout=120, stream="stderr")  # a run is under way
    assert pids_of(mark, "station:cycler") and pids_of(mark, "router"), marked(mark)
    proc.terminate()
    assert proc.wait(timeout=90) == 128 + signal.SIGTERM, proc.stderr_text()
    assert marked(mark) == {}, "every process of the demo ended with it"
    assert "stopped by a signal" in proc.stderr_text()


@pytest.mark.slow
@pytest.mark.timeout(180)
def test_a_station_lost_mid_run_is_reported_and_brought_back(spawn, tmp_path, mark) -> None:  # type: ignore[no-untyped-def]
    proc, rig, marker, _children = _running(spawn, tmp_path, mark, "up-lost", "client")
    endpoint = re.search(r"listening on (\S+)", proc.stderr_text())
    assert endpoint, proc.stderr_text()
    (station,) = pids_of(mark, "station:cycler")
    os.kill(station, signal.SIGKILL)
    lost = r"station-cycler \(station:cycler\) ended with signal SIGKILL"
    proc.wait_line(lost, timeout=30, stream="stderr")
    at = len(proc.lines("stderr"))
    proc.wait_line(r"step \d+ of", timeout=30, stream="stderr", start=at)  # the run goes on
    assert proc.alive()
    assert "--only station:cycler" in proc.stderr_text()

    again = spawn.hilmesh(
        "up", str(rig), "--only", "station:cycler", "--out", str(tmp_path / "out"), env={MARK: mark}
    )
    again.wait_line(r"station:cycler of rig up-lost ready", timeout=60, stream="stderr")
    for verb in ("reset", "online"):
        ctl = spawn.hilmesh(
            "ctl",
            "--rig",
            str(rig),
            "--connect",
            endpoint.group(1),
            "--timeout",
            "20",
            verb,
            "battery",
        )
        assert ctl.wait(timeout=30) == 0, ctl.stderr_text() + "\n".join(ctl.lines())
    proc.wait_line(r"battery: online at k=", timeout=30, stream="stderr", start=at)

    proc.signal(signal.SIGINT)
    assert proc.wait(timeout=60) == 1, proc.stderr_text()  # a node was lost: not clean
    assert again.wait(timeout=60) == 0, again.stderr_text()  # the coordinator left: it stops
    result = json.loads(proc.lines()[-1])
    assert result["nodes"]["station:cycler"]["lost"], result["nodes"]
    counts = result["bindings"]["battery"]
    assert counts["hardware"] > 0 and counts["model"] > 1 and counts["local"] == 0, counts
    assert _last_apply_then_safe(marker), marker.read_text()[-400:]
    assert marked(mark) == {}


@pytest.mark.timeout(60)
def test_only_refuses_when_the_rig_is_not_up(spawn, tmp_path) -> None:  # type: ignore[no-untyped-def]
    from tests.conftest import free_port

    rig = write_rig(tmp_path, "up-none", COMPOSED)
    proc = spawn.hilmesh(
        "up", str(rig), "--only", "station:cycler", "--router", f"tcp/127.0.0.1:{free_port()}"
    )
    assert proc.wait(timeout=30) == 2
    lines = [line for line in proc.stderr_text().splitlines() if line.strip()]
    assert len(lines) == 1 and "rig 'up-none' is not up" in lines[0], lines


@pytest.mark.timeout(90)
def test_a_node_that_fails_at_start_is_named_with_its_whole_error(spawn, tmp_path) -> None:  # type: ignore[no-untyped-def]
    marker = tmp_path / ("m" * 200)  # the error line names the driver URL twice: over 400 chars
    rig = write_rig(tmp_path, "up-long", COMPOSED, marker=marker, driver_extra="&fail_open=1")
    proc = up(spawn, rig, tmp_path / "out")
    assert proc.wait(timeout=60) == 2
    err = proc.stderr_text()
    line = next(line for line in err.splitlines() if line.startswith("hilmesh up: error:"))
    assert "station-cycler" in line and line.endswith("injected failure on open"), line


@pytest.mark.timeout(120)
def test_a_death_while_another_starts_is_reported_at_once(spawn, tmp_path, mark) -> None:  # type: ignore[no-untyped-def]
    """The station dies while the sim host's process is starting (held stopped here): `up`
    names the station at once, not after the others' start-up waits."""
    rig = write_rig(tmp_path, "up-early", COMPOSED)
    proc = up(spawn, rig, tmp_path / "out", env={MARK: mark})
    host = wait_until(lambda: pids_of(mark, "simhost"), 60, 0.002, "the host's process")[0]
    os.kill(host, signal.SIGSTOP)
    try:
        proc.wait_line(r"station cycler: ready", timeout=60, stream="stderr")
        (station,) = pids_of(mark, "station:cycler")
        os.kill(station, signal.SIGKILL)
        line = proc.wait_line(r"hilmesh up: error:", timeout=30, stream="stderr")
        assert "station-cycler exited with signal SIGKILL while the rig was starting" in line
    finally:
        os.kill(host, signal.SIGCONT)
    assert proc.wait(timeout=60) == 2
    assert marked(mark) == {}
