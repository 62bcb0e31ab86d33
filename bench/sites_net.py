"""The processes of `bench.sites` besides the rigs: a site's router and the raw round trip's two
ends, each its own process (`python -m bench.sites router|pong|ping ...`), at the rigs'
real-time priority, as on the step path.
"""

from __future__ import annotations

import json
import os
import time

from bench.baseline import percentile

PING, PONG = "bench/sites/ping", "bench/sites/pong"


def _realtime() -> int:
    """SCHED_FIFO at the rigs' priority (50, under HILMESH_RT_PRIORITY_MAX), set before Zenoh
    opens so its threads inherit it; 0 where the OS refuses."""
    from hilmesh.realtime.config import RealtimeConfig
    from hilmesh.realtime.grant import priority

    prio = priority(RealtimeConfig(enabled=True))
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio))
    except (OSError, AttributeError):
        return 0
    return prio


def router(rig_file: str, site: str) -> int:
    """A site's router as `hilmesh up --site` makes it (id, links, fast link retry), at the
    rigs' real-time priority: every step passes it twice."""
    from hilmesh.launch.site_router import site_router_config
    from hilmesh.mesh.session import open_session, stop_on_signals
    from hilmesh.rig import load_rig

    _realtime()  # on the step path, as the site's own host would run it
    conf = site_router_config(load_rig(rig_file), site)
    with stop_on_signals() as stop, open_session(conf):
        print("ready", flush=True)
        stop.wait()
    return 0


def pong(endpoint: str) -> int:
    from hilmesh.mesh.config import session_config
    from hilmesh.mesh.session import open_session, stop_on_signals

    _realtime()
    conf = session_config("client", connect=[endpoint], timestamping=False)
    with stop_on_signals() as stop, open_session(conf) as session:
        pub = session.declare_publisher(PONG)
        session.declare_subscriber(PING, lambda s: pub.put(s.payload))
        print("ready", flush=True)
        stop.wait()
    return 0


def ping(endpoint: str, seconds: float, rate: float) -> int:
    """Paced round trips to the pong, each given one step: late when its echo is not back by
    the end of its slot (as a step is late when its answer is not)."""
    import queue

    from hilmesh.mesh.config import session_config
    from hilmesh.mesh.session import open_session
    from hilmesh.realtime.pacing import wait_until

    prio = _realtime()
    dt = 1.0 / rate
    got: queue.SimpleQueue[int] = queue.SimpleQueue()
    conf = session_config("client", connect=[endpoint], timestamping=False)
    samples: list[float] = []
    late, worst = 0, 0.0
    with open_session(conf) as session:
        pub = session.declare_publisher(PING)
        session.declare_subscriber(PONG, lambda s: got.put(int.from_bytes(s.payload.to_bytes())))
        end = time.monotonic() + 30
        while time.monotonic() < end:  # until the routers have linked and the echo comes
            pub.put((0).to_bytes(4, "big"))
            try:
                if got.get(timeout=0.2) == 0:
                    break
            except queue.Empty:
                continue
        time.sleep(0.5)
        while not got.empty():
            got.get()
        n = max(1, round(seconds * rate))
        t0 = time.monotonic() + dt
        for i in range(1, n + 1):
            slot = t0 + (i - 1) * dt
            wait_until(slot)
            sent = time.monotonic()
            pub.put(i.to_bytes(4, "big"))
            j = 0
            while j < i:  # the echo of i (a late earlier one is skipped)
                try:
                    j = got.get(timeout=max(0.0, slot + 1.0 - time.monotonic()))
                except queue.Empty:
                    break
            now = time.monotonic()
            if j == i:
                samples.append((now - sent) * 1e6)
            if now > slot + dt or j != i:
                late += 1
                worst = max(worst, now - slot - dt)
    v = sorted(samples) or [float("nan")]
    print(
        json.dumps(
            {
                "n": n,
                "late": late,
                "late_max_ms": round(worst * 1e3, 3),
                "priority": prio,
                "p50_us": percentile(v, 50),
                "p99_us": percentile(v, 99),
                "p999_us": percentile(v, 99.9),
                "max_us": v[-1],
            }
        ),
        flush=True,
    )
    return 0
