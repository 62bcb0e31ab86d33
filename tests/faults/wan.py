"""Two sites in two network namespaces, their routers linked through a `hilmesh relay`.

    lab (L): router 169.254.81.1, station cycler, coordinator, recorder-lab
      └── veth 169.254.81.0/30 ── office (O): router 127.0.0.1, simhost, recorder-office,
                                   and the relay (127.0.0.1:7448 -> 169.254.81.1:7447) that
                                   carries the office router's one link to the lab's

The lab's router connects to nobody (`links = []`); the office's connects through the relay,
so the one router-to-router link crosses the relay both ways. Everything is made and removed
here, namespaces included, whatever the test does. Link-local addresses exist only inside the
namespaces; nothing leaves the machine.
"""

from __future__ import annotations

import signal
import sys
import uuid
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

from hilmesh.record.reader import iter_messages
from tests.conftest import Proc, Spawner
from tests.faults.test_netns import _ip, _netns_unavailable
from tests.sites.rigs import sites_rig

LAB_IP, OFFICE_IP = "169.254.81.1", "169.254.81.2"
PORT, RELAY_PORT = 7447, 7448


@dataclass
class Namespaces:
    lab: str
    office: str


def make_namespaces() -> Iterator[Namespaces]:
    """Two namespaces joined by a veth pair; deleted (with their veth ends) on the way out."""
    reason = _netns_unavailable()
    if reason:
        pytest.skip(reason)
    tag = uuid.uuid4().hex[:5]
    ns = Namespaces(f"hm{tag}lab", f"hm{tag}off")
    made: list[str] = []
    try:
        for name in (ns.lab, ns.office):
            _ip("netns", "add", name)
            made.append(name)
            _ip("-n", name, "link", "set", "lo", "up")
        a, b = f"hm{tag}l", f"hm{tag}o"
        _ip("link", "add", a, "type", "veth", "peer", "name", b)
        _ip("link", "set", a, "netns", ns.lab)
        _ip("link", "set", b, "netns", ns.office)
        _ip("-n", ns.lab, "addr", "add", f"{LAB_IP}/30", "dev", a)
        _ip("-n", ns.office, "addr", "add", f"{OFFICE_IP}/30", "dev", b)
        _ip("-n", ns.lab, "link", "set", a, "up")
        _ip("-n", ns.office, "link", "set", b, "up")
        yield ns
    finally:
        for name in made:
            _ip("netns", "del", name, check=False)
        left = _ip("netns", "list", check=False).stdout
        assert tag not in left, f"namespaces left behind: {left}"


def wan_rig(tmp: Path, name: str, duration: float, step: str = "50 ms", **kw: Any) -> Path:
    return sites_rig(
        tmp,
        name,
        routers=(f"tcp/{LAB_IP}:{PORT}", f"tcp/127.0.0.1:{PORT}"),
        lab_links=[],
        office_links=[f"tcp/127.0.0.1:{RELAY_PORT}"],
        duration=duration,
        step=step,
        **kw,
    )


class Wan:
    """Starts the relay and the two sites' `hilmesh up --site` inside the namespaces."""

    def __init__(self, spawn: Spawner, ns: Namespaces, rig: Path, tmp: Path) -> None:
        self.spawn, self.ns, self.rig, self.tmp = spawn, ns, rig, tmp

    def run(self, ns: str, *args: str, env: dict[str, str] | None = None) -> Proc:
        argv = ["ip", "netns", "exec", ns, sys.executable, "-m", "hilmesh", *args]
        return self.spawn(argv, env=env)

    def relay(self, *faults: str) -> Proc:
        proc = self.run(
            self.ns.office, "relay", "--listen", f"127.0.0.1:{RELAY_PORT}",
            "--to", f"{LAB_IP}:{PORT}", *faults,
        )  # fmt: skip
        proc.wait_line(r"^hilmesh relay: listening on ", timeout=60)
        return proc

    def site(self, site: str, *extra: str, env: dict[str, str] | None = None) -> Proc:
        ns = self.ns.lab if site == "lab" else self.ns.office
        out = self.tmp / site
        return self.run(ns, "up", str(self.rig), "--site", site, "--out", str(out), *extra, env=env)

    def recording(self, site: str) -> str:
        (found,) = sorted((self.tmp / site).glob("*.mcap"))
        return str(found)


def cut(relay: Proc) -> float:
    """Cut the relay's link now; the wall-clock time it says it went down."""
    start = len(relay.lines())
    relay.signal(signal.SIGUSR1)
    return float(relay.wait_line(r"link cut at", timeout=10, start=start).split()[-1])


def restore(relay: Proc) -> float:
    start = len(relay.lines())
    relay.signal(signal.SIGUSR2)
    return float(relay.wait_line(r"link back at", timeout=10, start=start).split()[5])


def events(recording: str) -> list[dict[str, Any]]:
    """Every event of a recording, in order, with its topic's source."""
    out = []
    for m in iter_messages(recording, topics=None):
        if "/event/" in m.topic:
            out.append(m.data)
    return out
