"""The machine's floor for a step link: a raw paced Zenoh round trip between two processes.

What `hilmesh rt check` and the benchmarks set beside a rig's late steps: the same pacing and
the same two hops, without any of hilmesh's work. `python -m hilmesh.mesh.roundtrip ENDPOINT`
is the echo side.
"""

from __future__ import annotations

import os
import queue
import subprocess
import sys
import time
from typing import Any

from hilmesh.mesh.config import session_config
from hilmesh.mesh.session import open_session, stop_on_signals
from hilmesh.realtime.floor import Floor
from hilmesh.realtime.pacing import wait_until

PING, PONG = "hil/_floor/ping", "hil/_floor/pong"


def _free_port() -> int:
    import socket

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def pong(listen: str) -> int:
    """The echo side of the raw round trip (its own process): every ping put straight back."""
    parent = os.getppid()
    conf = session_config("peer", listen=[listen], timestamping=False)
    with stop_on_signals() as stop, open_session(conf) as session:
        pub = session.declare_publisher(PONG)
        session.declare_subscriber(PING, lambda s: pub.put(s.payload))
        print("pong ready", flush=True)
        while not stop.wait(0.2):
            if os.getppid() != parent:  # the measuring process is gone: so is this one
                break
    return 0


def round_trips(rate: float, seconds: float) -> Floor:
    """A raw paced Zenoh round trip (peer, loopback) to a pong in another process."""
    dt = 1.0 / rate
    f = Floor("Zenoh round trip, paced, two processes (peer, loopback)", budget_us=dt * 1e6)
    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    child = subprocess.Popen(
        [sys.executable, "-m", "hilmesh.mesh.roundtrip", endpoint],
        stdout=subprocess.PIPE,
        stdin=subprocess.DEVNULL,
        text=True,
    )
    try:
        assert child.stdout is not None
        if "pong ready" not in (child.stdout.readline() or ""):
            f.note = "the echo process did not start"
            return f
        got: queue.SimpleQueue[int] = queue.SimpleQueue()
        conf = session_config("peer", connect=[endpoint], timestamping=False)
        with open_session(conf) as session:
            pub = session.declare_publisher(PING)
            session.declare_subscriber(
                PONG, lambda s: got.put(int.from_bytes(s.payload.to_bytes()))
            )
            _settle(pub, got)
            n = max(1, round(seconds * rate))
            t0 = time.monotonic() + dt
            for i in range(n):
                slot = t0 + i * dt
                wait_until(slot)
                sent = time.monotonic()
                pub.put((i + 1).to_bytes(4, "big"))
                deadline = slot + dt
                while True:
                    left = deadline - time.monotonic()
                    try:
                        j = got.get(timeout=left) if left > 0 else got.get(block=False)
                    except queue.Empty:
                        f.missed += 1
                        break
                    if j == i + 1:
                        f.samples_us.append((time.monotonic() - sent) * 1e6)
                        break
    finally:
        child.terminate()
        try:
            child.wait(5)
        except subprocess.TimeoutExpired:
            child.kill()
            child.wait()
    return f


def _settle(pub: Any, got: queue.SimpleQueue[int], wait: float = 5.0) -> None:
    """Until the first echo comes back (the peers have found each other)."""
    end = time.monotonic() + wait
    while time.monotonic() < end:
        pub.put((0).to_bytes(4, "big"))
        try:
            if got.get(timeout=0.1) == 0:
                break
        except queue.Empty:
            continue
    while True:
        try:
            got.get(block=False)
        except queue.Empty:
            return


if __name__ == "__main__":
    raise SystemExit(pong(sys.argv[1]))
