"""Three hosts in network namespaces: the rig in real time across links, a link cut, an impostor.

    router host (R) ── 169.254.77.0/30 ── sim host (S): simhost + coordinator (+ operator ctl)
          └────────── 169.254.78.0/30 ── battery lab (B): station `cycler`, behind a relay
                                          that delays that lab's link by 20 ms each way

Link-local addresses exist only inside the namespaces made here; nothing leaves the machine.
Every daemon runs as a real `hilmesh` child via `ip netns exec`, through a router with mutual
TLS, passwords and the rig's access control. Needs root and iproute2; skipped otherwise.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
import uuid
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

from hilmesh.mesh.security import certs
from tests.conftest import READY_TIMEOUT, Proc, Spawner, wait_until
from tests.coordinator.rigs import battery_rig

pytestmark = pytest.mark.xdist_group("netns")  # one set of namespaces and keys, one worker
DELAY_MS = 20
PORT = 7447
RELAY_PORT = 7448
LINKS = {"s": ("169.254.77.1", "169.254.77.2"), "b": ("169.254.78.1", "169.254.78.2")}
DAEMONS = ("router", "cycler", "ucap", "coordinator", "simhost", "operator")
# A long-lived operator client in the sim host: one session, one status query per stdin line.
# (`hilmesh ctl` imports every sub-command; on a loaded machine that alone takes seconds.)
PROBE = """
import json, sys
from hilmesh.mesh.codec import decode_obj, encode_obj
from hilmesh.mesh.config import session_config
from hilmesh.mesh.keys import Keys
from hilmesh.mesh.session import open_session
rig, endpoint = sys.argv[1], sys.argv[2]
with open_session(session_config("client", connect=[endpoint])) as session:
    print("probe ready", flush=True)
    for _ in sys.stdin:
        got = [decode_obj(r.ok.payload.to_bytes()) for r in session.get(
            Keys(rig).ctl(), payload=encode_obj({"op": "status"}), timeout=3.0) if r.ok]
        print("status " + json.dumps(got[0] if got else None), flush=True)
"""


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess[str]:
    return subprocess.run(["ip", *args], capture_output=True, text=True, timeout=20, check=check)


def _netns_unavailable() -> str | None:
    if shutil.which("ip") is None:
        return "iproute2 (`ip`) is not installed"
    if os.geteuid() != 0:
        return "network namespaces need root"
    probe = f"hmprobe{uuid.uuid4().hex[:6]}"
    done = _ip("netns", "add", probe, check=False)
    if done.returncode != 0:
        return f"`ip netns add` does not work here: {done.stderr.strip()}"
    _ip("netns", "del", probe, check=False)
    return None


@dataclass
class Hosts:
    """The namespaces' names and the addresses daemons use."""

    r: str
    s: str
    b: str
    veth: dict[str, tuple[str, str]]  # link -> (router side, host side) interface names

    def router_ip(self, link: str) -> str:
        return LINKS[link][0]


@pytest.fixture(scope="module")
def hosts() -> Iterator[Hosts]:
    reason = _netns_unavailable()
    if reason:
        pytest.skip(reason)
    tag = uuid.uuid4().hex[:5]
    made: list[str] = []
    h = Hosts(f"hm{tag}r", f"hm{tag}s", f"hm{tag}b", {})
    try:
        for ns in (h.r, h.s, h.b):
            _ip("netns", "add", ns)
            made.append(ns)
            _ip("-n", ns, "link", "set", "lo", "up")
        for link, ns in (("s", h.s), ("b", h.b)):
            r_if, h_if = f"hm{tag}{link}r", f"hm{tag}{link}h"
            _ip("link", "add", r_if, "type", "veth", "peer", "name", h_if)
            _ip("link", "set", r_if, "netns", h.r)
            _ip("link", "set", h_if, "netns", ns)
            r_addr, h_addr = LINKS[link]
            _ip("-n", h.r, "addr", "add", f"{r_addr}/30", "dev", r_if)
            _ip("-n", ns, "addr", "add", f"{h_addr}/30", "dev", h_if)
            _ip("-n", h.r, "link", "set", r_if, "up")
            _ip("-n", ns, "link", "set", h_if, "up")
            h.veth[link] = (r_if, h_if)
        yield h
    finally:
        for ns in made:  # deleting a namespace deletes its veth ends too
            _ip("netns", "del", ns, check=False)
        left = _ip("netns", "list", check=False).stdout
        assert tag not in left, f"namespaces left behind: {left}"


@pytest.fixture(scope="module")
def pki(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("netns-pki")
    certs.init_ca(folder)
    for name in DAEMONS:
        sans = [LINKS["s"][0], LINKS["b"][0]] if name == "router" else []
        certs.issue(name, folder, sans=sans, password=name != "router")
    return folder


class Lab:
    """Starts hilmesh children inside the namespaces with a daemon's credentials."""

    def __init__(self, spawn: Spawner, hosts: Hosts, pki: Path, rig: Path) -> None:
        self.spawn, self.hosts, self.pki, self.rig = spawn, hosts, pki, rig

    def run(self, ns: str, who: str | None, *args: str) -> Proc:
        env = {"HILMESH_ZENOH_CONFIG": str(self.pki / f"{who}-client.json5")} if who else {}
        argv = ["ip", "netns", "exec", ns, sys.executable, "-m", "hilmesh", *args]
        return self.spawn(argv, env=env)

    def router(self) -> Proc:
        listen = [f"--listen=tls/{self.hosts.router_ip(link)}:{PORT}" for link in ("s", "b")]
        proc = self.run(
            self.hosts.r, None, "router", "--secure", str(self.pki), "--rig", str(self.rig), *listen
        )
        proc.wait_line(r"^hilmesh router: listening on ", timeout=READY_TIMEOUT)
        return proc

    def relay(self) -> Proc:
        """In the battery lab: its link to the router, 20 ms longer each way."""
        proc = self.run(
            self.hosts.b,
            None,
            "relay",
            "--listen",
            f"127.0.0.1:{RELAY_PORT}",
            "--to",
            f"{self.hosts.router_ip('b')}:{PORT}",
            "--delay-ms",
            str(DELAY_MS),
        )
        proc.wait_line(r"^hilmesh relay: listening on ", timeout=READY_TIMEOUT)
        return proc

    def station(self, who: str) -> Proc:
        connect = f"tls/127.0.0.1:{RELAY_PORT}"
        return self.run(
            self.hosts.b, who, "station", "cycler", "--rig", str(self.rig), "--connect", connect
        )

    def ctl_status(self) -> Proc:
        """`hilmesh ctl status --json` from the sim host, as the operator."""
        return self.run(self.hosts.s, "operator", "ctl", "--rig", str(self.rig), "status", "--json")

    def probe(self, rig_name: str) -> Probe:
        env = {"HILMESH_ZENOH_CONFIG": str(self.pki / "operator-client.json5")}
        argv = ["ip", "netns", "exec", self.hosts.s, sys.executable, "-c", PROBE, rig_name]
        proc = self.spawn([*argv, f"tls/{LINKS['s'][0]}:{PORT}"], env=env, stdin=subprocess.PIPE)
        proc.wait_line("^probe ready$", timeout=READY_TIMEOUT)
        return Probe(proc)


class Probe:
    """Asks the coordinator for its status through the PROBE child."""

    def __init__(self, proc: Proc) -> None:
        self.proc = proc

    def status(self) -> dict[str, Any] | None:
        stdin = self.proc.popen.stdin
        assert stdin is not None
        start = len(self.proc.lines())
        stdin.write("status\n")
        stdin.flush()
        line = self.proc.wait_line("^status ", timeout=10, start=start)
        return json.loads(line.removeprefix("status "))


def _rig(tmp_path: Path, duration: float) -> Path:
    # 20 misses of 10 ms: the 40 ms round trip through the relay is not a fault, a cut link is.
    return battery_rig(
        tmp_path,
        f"tls/{LINKS['s'][0]}:{PORT}",
        name="lab",
        sync="realtime",
        duration=duration,
        miss_limit=20,
    )


@pytest.mark.timeout(60)
def test_rig_across_three_hosts_reports_link_latency_and_survives_a_cut(
    spawn: Spawner, hosts: Hosts, pki: Path, tmp_path: Path
) -> None:
    rig = _rig(tmp_path, duration=40.0)
    lab = Lab(spawn, hosts, pki, rig)
    lab.router()
    lab.relay()
    station = lab.station("cycler")
    coord = lab.run(hosts.s, "coordinator", "coordinator", "--rig", str(rig))
    sim = lab.run(hosts.s, "simhost", "simhost", "--rig", str(rig))
    probe = lab.probe("lab")
    station.wait_line("ready", timeout=30)
    coord.wait_line("ready", timeout=30)
    sim.wait_line("ready", timeout=30)

    def measured() -> dict[str, Any] | None:
        st = probe.status()
        return st if st and st["links"].get("cycler", {}).get("count", 0) >= 100 else None

    status = wait_until(measured, timeout=25, interval=0.1, message="100 measurements")
    battery, link = status["bindings"]["battery"], status["links"]["cycler"]
    print(f"\nbattery lab link (relay {DELAY_MS} ms): {link}; binding: {battery['counters']}")
    assert battery["source"] == "hardware" and battery["fault"] is None
    # station -> relay (+20 ms) -> router -> coordinator, stamped by the station's clock.
    assert DELAY_MS * 1000 <= link["p50_us"] < (DELAY_MS + 15) * 1000

    r_if, _ = hosts.veth["b"]
    cut = time.monotonic()
    _ip("-n", hosts.r, "link", "set", r_if, "down")
    try:

        def fell_back() -> dict[str, Any] | None:
            b = probe.status()["bindings"]["battery"]
            return b if b["source"] == "model" else None

        battery = wait_until(fell_back, timeout=10, interval=0.05, message="fall-back to the model")
        took = time.monotonic() - cut
        print(f"fell back {took * 1000:.0f} ms after the cut: {battery['fault']}")
        assert battery["fault"] and ("stale" in battery["fault"] or "lost" in battery["fault"])
        assert battery["state"] == "fault" and battery["counters"]["faults"] == 1
        assert took < 3.0  # 20 missed steps of 10 ms, not the 10 s Zenoh lease
        ctl = lab.ctl_status()  # the operator's own view, while the fault holds
        # With the link back the hardware stays out of the loop (no auto_return): the stale
        # fault is a communication fault, cleared to standby once the station has answered for
        # the binding's return_hold, never back on the hardware by itself.
        _ip("-n", hosts.r, "link", "set", r_if, "up")
        until = time.monotonic() + 2.0
        while time.monotonic() < until:
            again = probe.status()["bindings"]["battery"]
            assert again["source"] == "model", again
            assert again["fault"] in (None, battery["fault"]), again
        assert ctl.wait(timeout=30) == 0, ctl.stderr_text()
        seen = json.loads("\n".join(ctl.lines()))
        assert seen["bindings"]["battery"]["source"] == "model"
        assert seen["links"]["cycler"]["count"] >= 100
        assert seen["links"]["cycler"]["p50_us"] >= DELAY_MS * 1000
        assert sim.alive(), "the sim host runs on through the fault"
    finally:
        _ip("-n", hosts.r, "link", "set", r_if, "up", check=False)


@pytest.mark.timeout(60)
def test_station_host_with_another_stations_credentials_is_refused(
    spawn: Spawner, hosts: Hosts, pki: Path, tmp_path: Path
) -> None:
    rig = _rig(tmp_path, duration=5.0)
    lab = Lab(spawn, hosts, pki, rig)
    lab.router()
    lab.relay()
    # The battery lab runs `cycler` with the ultracapacitor bench's certificate and password:
    # it connects (they are valid), but nothing it declares as cycler reaches anyone.
    impostor = lab.station("ucap")
    impostor.wait_line("ready", timeout=30)
    coord = lab.run(hosts.s, "coordinator", "coordinator", "--rig", str(rig), "--wait", "4")
    # A host without any credentials gets the reason, not just "Unable to connect".
    relay = f"tls/127.0.0.1:{RELAY_PORT}"
    anon = lab.run(hosts.b, None, "station", "cycler", "--rig", str(rig), "--connect", relay)
    assert coord.wait(timeout=40) == 2
    assert "station 'cycler' did not answer" in coord.stderr_text()
    assert anon.wait(timeout=30) == 2
    assert "not signed by" in anon.stderr_text(), anon.stderr_text()
