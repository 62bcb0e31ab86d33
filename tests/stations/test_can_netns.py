"""CAN across processes: python-can's udp_multicast inside a network namespace made here, whose
own loopback carries 224.0.0.0/4, so no frame can leave on the machine's interfaces.

- the driver in one process, `hilmesh instrument-sim --can udp_multicast` in another: lockstep
  steps answered by the inverter's model, then the device killed: a measurement timeout;
- the rig `deploy/rigs/motor-can.toml`, its bus made udp_multicast, end to end with real
  daemons (router, station, coordinator, recorder, sim host, all under `ip netns exec`), in
  lockstep and in real time, recorded to MCAP, read back and analysed.

Needs root and iproute2; skipped otherwise.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
import textwrap
import uuid
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

from hilmesh.components import registry
from hilmesh.record.reader import iter_messages
from tests.conftest import Proc, Spawner

pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("can-netns")]  # one namespace, one worker
REPO = Path(__file__).resolve().parents[2]
ROUTER = "tcp/127.0.0.1:7447"  # inside the namespace: its own loopback, its own ports


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess[str]:
    return subprocess.run(["ip", *args], capture_output=True, text=True, timeout=20, check=check)


def _unavailable() -> str | None:
    if shutil.which("ip") is None:
        return "iproute2 (`ip`) is not installed"
    if os.geteuid() != 0:
        return "network namespaces need root"
    probe = f"hmcan{uuid.uuid4().hex[:6]}"
    done = _ip("netns", "add", probe, check=False)
    if done.returncode != 0:
        return f"`ip netns add` does not work here: {done.stderr.strip()}"
    _ip("netns", "del", probe, check=False)
    return None


@dataclass
class Lab:
    ns: str
    port: int  # the udp_multicast port of this module's bus

    def argv(self, *args: str) -> list[str]:
        return ["ip", "netns", "exec", self.ns, sys.executable, *args]

    def hilmesh(self, spawn: Spawner, *args: str) -> Proc:
        return spawn(self.argv("-m", "hilmesh", *args))


@pytest.fixture(scope="module")
def lab() -> Iterator[Lab]:
    reason = _unavailable()
    if reason:
        pytest.skip(reason)
    ns = f"hmcan{uuid.uuid4().hex[:6]}"
    _ip("netns", "add", ns)
    try:
        _ip("-n", ns, "link", "set", "lo", "up", "multicast", "on")
        _ip("-n", ns, "route", "add", "224.0.0.0/4", "dev", "lo")
        yield Lab(ns, 43000 + int(uuid.uuid4().hex[:3], 16) % 1000)
    finally:
        _ip("netns", "del", ns, check=False)
        assert ns not in _ip("netns", "list", check=False).stdout


def inverter(lab: Lab, spawn: Spawner) -> Proc:
    # The device's own command timeout as generous as the station's (see `rig`): a 100 ms
    # stall of a busy machine is a load problem here, not a test of the path.
    proc = lab.hilmesh(
        spawn,
        "instrument-sim", "--model", "motor", "--rating", "induction-35kw",
        "--can", "udp_multicast", "--bus-option", f"port={lab.port}", "--trace",
        "--cmd-timeout", "0.5",
    )  # fmt: skip
    proc.wait_line(r"^hilmesh instrument-sim: can udp_multicast ", timeout=60)
    return proc


DRIVER = textwrap.dedent(
    """
    import json, sys, time
    from hilmesh.stations.drivers import DriverError, driver_for_url
    url, gone = sys.argv[1], sys.argv[2]
    driver = driver_for_url(url)
    driver.open()
    steps = []
    for k in range(40):
        inputs = {"theta": 0.1 + 0.02 * (k % 20), "Omega": 200.0 + k, "V": 300.0}
        steps.append([inputs, driver.exchange(inputs, 0.02 * k)])
    print("steps " + json.dumps(steps), flush=True)
    while not __import__("os").path.exists(gone):
        time.sleep(0.01)
    t0 = time.monotonic()
    try:
        driver.exchange({"theta": 0.1, "Omega": 200.0, "V": 300.0}, 1.0)
        print("after: no error", flush=True)
    except DriverError as exc:
        print(f"after {time.monotonic() - t0:.3f} s: {exc}", flush=True)
    driver.close()
    print("info " + json.dumps(driver.info()), flush=True)
    """
)


@pytest.mark.timeout(120)
def test_driver_and_device_in_two_processes(lab: Lab, spawn: Spawner, tmp_path: Path) -> None:
    device = inverter(lab, spawn)
    gone = tmp_path / "gone"
    url = (
        "can+udp_multicast://239.74.163.2?map=motor-inverter&wait=next"
        f"&bus_port={lab.port}&timeout=1"  # a loaded machine can hold a process for 0.25 s
    )
    client = spawn(lab.argv("-c", DRIVER, url, str(gone)))
    steps = json.loads(client.wait_line(r"^steps ", timeout=60)[6:])
    model = registry.model(registry.rating("induction-35kw"))
    for inputs, got in steps:
        want = model.step(None, inputs, 0.0)[1]
        assert got["T"] == pytest.approx(want["T"], abs=0.05, rel=1e-3), inputs
        assert got["I"] == pytest.approx(want["I"], abs=0.02, rel=1e-3), inputs
        assert got["V"] == pytest.approx(inputs["V"], abs=0.01)
    device.kill()
    device.wait()
    gone.touch()
    after = client.wait_line(r"^after ", timeout=30)
    assert re.search(r"no fresh INV_\w+ \(\w+\) within 1000 ms \(measurement timeout\)", after)
    info = json.loads(client.wait_line(r"^info ", timeout=30)[5:])
    assert info["counters"]["wrong checksum"] == 0 and info["counters"]["stale alive counter"] == 0
    assert info["safe_errors"]  # the standby read-back had nobody to answer it
    assert client.wait(30) == 0, client.stderr_text()


UDP_DRIVER = 'driver = "can+udp_multicast://239.74.163.2?map=motor-inverter&wait=latest"'


def rig(tmp_path: Path, lab: Lab, sync: str, step: str, wait: str) -> Path:
    text = (REPO / "deploy/rigs/motor-can.toml").read_text(encoding="utf-8")
    text = re.sub(r"(?m)^#.*\n", "", text)  # its comments name other drivers
    text = text.replace('sync = "realtime"', f'sync = "{sync}"\nstart = "30 s"')
    text = text.replace('step = "10 ms"', f'step = "{step}"')
    # A shared 2-core machine stalls processes for tens of ms: generous timeouts, so that this
    # test is about the path, not about the machine's load (bench.can measures the timing).
    # The shipped rig serves its simulated bus as socketcand on loopback TCP; here the bus is
    # udp_multicast inside the namespace, with its inverter and each daemon started by the test.
    text = re.sub(r'(?m)^driver = "can\+socketcand://[^"]*"$', UDP_DRIVER, text)
    text = re.sub(r"(?m)^simulator = .*\n", "", text)
    # [processes] starts daemons this test starts itself; a real-time run keeps the shipped
    # rig's [realtime] table (the step path at SCHED_FIFO), as `hilmesh up` would run it.
    kept = text[text.index("[realtime]") :] if sync == "realtime" else ""
    text = text[: text.index("[processes]")] + kept
    text = text.replace("wait=latest", f"wait={wait}&bus_port={lab.port}&timeout=0.25")
    text = text.replace("miss_limit = 5", "miss_limit = 25")
    text = text.replace('lease = "1 s"', 'lease = "1 s"\nmode = "peer"')
    assert f"bus_port={lab.port}" in text and 'start = "30 s"' in text
    assert "udp_multicast" in text and "simulator" not in text and "socketcand" not in text
    path = tmp_path / f"motor-can-{sync}.toml"
    path.write_text(text, encoding="utf-8")
    return path


def run_rig(lab: Lab, spawn: Spawner, rig_path: Path, out: Path, steps: int) -> dict[str, Any]:
    router = lab.hilmesh(spawn, "router", "--listen", ROUTER)
    router.wait_line(r"^hilmesh router: listening on ", timeout=60)
    device = inverter(lab, spawn)
    station = lab.hilmesh(spawn, "station", "motordyno", "--rig", str(rig_path))
    coord = lab.hilmesh(spawn, "coordinator", "--rig", str(rig_path))
    recorder = lab.hilmesh(spawn, "record", "--rig", str(rig_path), "-o", str(out))
    for proc in (station, coord):
        proc.wait_line("ready", timeout=90)
    recorder.wait_line("writing", timeout=90)
    host = lab.hilmesh(spawn, "simhost", "--rig", str(rig_path), "--steps", str(steps))
    assert host.wait(timeout=150) == 0, host.stderr_text()
    summary = json.loads(host.lines()[-1])
    for proc in (coord, station, recorder, device, router):
        proc.terminate()
        assert proc.wait(30) == 0, proc.stderr_text()
    assert "driver safe and closed" in station.lines()[-1]
    return summary


def recorded(out: Path, name: str) -> dict[int, dict[str, float]]:
    (mcap,) = out.glob("*.mcap")
    return {
        m.data["k"]: m.data["s"]
        for m in iter_messages(mcap, topics=[f"hil/motor-can/station/motordyno/{name}"])
    }


@pytest.mark.timeout(300)
def test_rig_through_can_in_lockstep_recorded_and_analysed(
    lab: Lab, spawn: Spawner, tmp_path: Path
) -> None:
    path = rig(tmp_path, lab, "lockstep", "20 ms", "next")  # wait=next: 2 cycles per step
    out = tmp_path / "rec"
    steps = 300
    summary = run_rig(lab, spawn, path, out, steps)
    assert summary["steps"] == steps and not summary["fell_back"], summary
    assert summary["bindings"]["motor"]["hardware"] >= steps - 1, summary
    cmd, meas = recorded(out, "cmd"), recorded(out, "meas")
    assert sorted(meas) == sorted(cmd) and len(meas) >= steps - 1
    model = registry.model(registry.rating("induction-35kw"))
    moving = 0
    for k, inputs in cmd.items():  # each answer is the inverter's model at that step's command
        want = model.step(None, inputs, 0.0)[1]
        assert meas[k]["T"] == pytest.approx(want["T"], abs=0.05, rel=2e-3), (k, inputs)
        moving += abs(want["T"]) > 1.0
    assert moving > steps / 4  # the cycle moves the motor: not a run of zeros
    analysis = subprocess.run(
        [sys.executable, "-m", "hilmesh", "analyze", str(next(out.glob("*.mcap"))), "--binding",
         "motor"],
        capture_output=True, text=True, timeout=120, cwd=REPO,
    )  # fmt: skip
    assert analysis.returncode == 0, analysis.stderr
    assert re.search(rf"motor\.T \(shaft torque, N\*m\): n={steps - 1} ", analysis.stdout)


@pytest.mark.alone  # most of the steps answered in time
@pytest.mark.timeout(300)
def test_rig_through_can_in_real_time(lab: Lab, spawn: Spawner, tmp_path: Path) -> None:
    path = rig(tmp_path, lab, "realtime", "10 ms", "latest")
    out = tmp_path / "rec"
    steps = 500
    summary = run_rig(lab, spawn, path, out, steps)
    print(f"CAN real time 100 Hz: {summary}")
    assert summary["steps"] == steps and not summary["fell_back"], summary
    # A step the hardware answers late is a deadline miss, not a fallback (a busy machine may
    # cause a few; their count is the benchmark's business, not this test's).
    hardware = summary["bindings"]["motor"]["hardware"]
    assert hardware + summary["late"] >= steps - 1, summary
    assert hardware >= 0.5 * steps, summary  # most (a VM losing a fifth to steal made 80 %)
    assert len(recorded(out, "meas")) >= steps - 1
