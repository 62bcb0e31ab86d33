"""cmd -> meas turnaround of a station through the router, against a raw Zenoh echo in the same run.

Both sides are separate processes behind the same router and are pinged the same way (one
message in flight), so the ratio is what the station's decode, clamp, sim step, measure and
encode cost on top of the transport.
"""

from __future__ import annotations

import statistics
import threading
import time
from collections.abc import Callable
from pathlib import Path

import pytest
import zenoh

from hilmesh.mesh.codec import Message, decode, encode, encode_obj
from hilmesh.mesh.keys import Keys
from tests.conftest import READY_TIMEOUT, Spawner, client_session, wait_until
from tests.stations.test_station import NAME, ask, start_station, write_rig

pytestmark = pytest.mark.timeout(60)
KEYS = Keys("demo")
WARMUP, N = 50, 500

ECHO = """
import sys
from hilmesh.mesh.config import session_config
from hilmesh.mesh.session import open_session, stop_on_signals
with stop_on_signals() as stop, open_session(session_config("client", connect=[sys.argv[1]])) as s:
    pub = s.declare_publisher("hil/demo/echo/out")
    sub = s.declare_subscriber("hil/demo/echo/in", lambda smp: pub.put(smp.payload.to_bytes()))
    print("echo: ready", flush=True)
    stop.wait()
"""


def ping_pong(
    session: zenoh.Session, out_key: str, in_key: str, payload: Callable[[int], bytes]
) -> list[float]:
    """Round trips in microseconds, one message in flight."""
    got = threading.Event()
    sub = session.declare_subscriber(in_key, lambda _: got.set())
    pub = session.declare_publisher(out_key)
    wait_until(lambda: pub.matching_status.matching, 10.0, message=f"a subscriber on {out_key}")
    times: list[float] = []
    try:
        for i in range(WARMUP + N):
            got.clear()
            t0 = time.perf_counter()
            pub.put(payload(i))
            if not got.wait(5.0):
                raise AssertionError(f"no answer to message {i} on {in_key}")
            if i >= WARMUP:
                times.append((time.perf_counter() - t0) * 1e6)
    finally:
        sub.undeclare()
        pub.undeclare()
    return times


def pct(values: list[float], q: float) -> float:
    return (
        statistics.quantiles(values, n=100, method="inclusive")[q - 1] if q < 100 else max(values)
    )


def test_cmd_meas_turnaround_vs_raw_echo(router: str, spawn: Spawner, tmp_path: Path) -> None:
    echo = spawn.python("-c", ECHO, router)
    echo.wait_line("^echo: ready$", timeout=READY_TIMEOUT)
    start_station(spawn, write_rig(tmp_path, router), "--arm")
    cmd = [encode(Message(i, i * 0.01, {"I": 10.0})) for i in range(WARMUP + N)]  # rig step 10 ms
    with client_session(router) as session:
        raw = ping_pong(session, "hil/demo/echo/in", "hil/demo/echo/out", lambda i: cmd[i])
        station = ping_pong(session, KEYS.cmd(NAME), KEYS.meas(NAME), lambda i: cmd[i])
        info = ask(session, KEYS.info(NAME))
        last = session.get(KEYS.station_ctl(NAME), payload=encode_obj({"op": "status"}))
        assert all(r.ok is not None for r in last)
    assert info["counters"]["applied"] == WARMUP + N and info["state"] == "armed"
    p50r, p99r = pct(raw, 50), pct(raw, 99)
    p50s, p99s = pct(station, 50), pct(station, 99)
    print(
        f"\nround trip via router, {N} samples, us: raw echo p50 {p50r:.0f} p99 {p99r:.0f}; "
        f"station cmd->meas p50 {p50s:.0f} p99 {p99s:.0f}; ratio p50 {p50s / p50r:.2f} "
        f"p99 {p99s / p99r:.2f}; station overhead p50 {p50s - p50r:.0f} us"
    )
    assert decode(cmd[-1]).k == WARMUP + N - 1
