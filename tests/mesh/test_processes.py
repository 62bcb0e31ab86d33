"""Several real processes on one real router: messages through it, liveliness, bad input."""

from __future__ import annotations

import math
import threading
import time

import msgpack
import pytest
import zenoh

from hilmesh.mesh.codec import Message, decode, encode
from hilmesh.mesh.keys import Keys
from tests.conftest import Inbox, Spawner, client_session, matching, wait_until

CHILD = ("-m", "tests.mesh.child")
KEYS = Keys("demo")


@pytest.mark.timeout(30)
def test_two_clients_exchange_messages_through_the_router(spawn: Spawner, router: str) -> None:
    echo = spawn.python(*CHILD, "echo", router, "demo", "battery")
    echo.wait_line("^ready$", timeout=20)
    with client_session(router) as observer:
        seen = Inbox()
        observer.declare_subscriber(KEYS.everything(), seen)
        ping = spawn.python(*CHILD, "ping", router, "demo", "battery", "50")
        ping.wait_line("^ok 50$", timeout=25)
        assert ping.wait(timeout=10) == 0
        samples = seen.wait_count(100, timeout=10)
    ins = [decode(p) for key, p, _ in samples if key == KEYS.sim_in("battery")]
    outs = [decode(p) for key, p, _ in samples if key == KEYS.sim_out("battery")]
    assert [m.k for m in ins] == list(range(50)) == [m.k for m in outs]
    assert {m.source for m in outs} == {"echo"}
    # The router stamps what it forwards; clients here also stamp their own puts.
    assert all(ts is not None for _, _, ts in samples)


@pytest.mark.timeout(30)
def test_bad_input_is_counted_and_the_daemon_keeps_serving(spawn: Spawner, router: str) -> None:
    echo = spawn.python(*CHILD, "echo", router, "demo", "battery")
    echo.wait_line("^ready$", timeout=20)
    bad_payloads = [
        b"\xc1",
        msgpack.packb({"k": 1, "t": math.nan, "s": {}}),
        msgpack.packb({"k": 1, "t": 0.0, "s": {"X": 1.0}}),
        msgpack.packb({"k": True, "t": 0.0, "s": {}}),
    ]
    with client_session(router) as session:
        answers = Inbox()
        session.declare_subscriber(KEYS.sim_out("battery"), answers)
        pub = session.declare_publisher(KEYS.sim_in("battery"))
        wait_until(lambda: matching(pub), timeout=10, message="echo's subscriber")
        for payload in bad_payloads:
            pub.put(payload)
        echo.wait_line(r"^bad 4: ", timeout=10)
        pub.put(encode(Message(7, 0.07, {"I": 2.0})))
        _, payload, _ = answers.wait_count(1, timeout=10)[0]
    assert decode(payload) == Message(7, 0.07, {"I": 4.0}, "echo")
    assert answers.payloads() == [payload]  # nothing answered the bad ones
    bad_lines = [line for line in echo.lines() if line.startswith("bad ")]
    assert [line.split(":")[0] for line in bad_lines] == ["bad 1", "bad 2", "bad 3", "bad 4"]
    assert "not msgpack" in bad_lines[0] and "nan" in bad_lines[1]
    assert "unknown signal 'X'" in bad_lines[2] and "step k" in bad_lines[3]
    echo.terminate()
    assert echo.wait(timeout=10) == 0
    assert "stopping, bad=4" in echo.lines()


class Liveliness:
    """Liveliness changes seen by a subscriber, with the monotonic time each arrived."""

    def __init__(self) -> None:
        self.events: list[tuple[float, str, str]] = []
        self.cond = threading.Condition()

    def __call__(self, sample: zenoh.Sample) -> None:
        with self.cond:
            kind = "put" if sample.kind == zenoh.SampleKind.PUT else "delete"
            self.events.append((time.monotonic(), kind, str(sample.key_expr)))
            self.cond.notify_all()

    def wait(self, kind: str, key: str, timeout: float) -> float:
        with self.cond:
            found = self.cond.wait_for(
                lambda: [t for t, k, e in self.events if k == kind and e == key], timeout
            )
            if not found:
                raise AssertionError(f"no liveliness {kind} of {key} in {timeout} s: {self.events}")
            return found[0]


@pytest.mark.timeout(30)
@pytest.mark.parametrize("how", ["SIGKILL", "SIGTERM"])
def test_liveliness_token_seen_and_lost(spawn: Spawner, router: str, how: str) -> None:
    key = KEYS.alive("cycler")
    with client_session(router) as session:
        seen = Liveliness()
        session.liveliness().declare_subscriber(KEYS.alive_all(), seen, history=True)
        proc = spawn.python(*CHILD, "serve", router, "demo", "cycler")
        proc.wait_line("^ready$", timeout=20)
        seen.wait("put", key, timeout=10)

        def queried() -> list[str]:
            replies = session.liveliness().get(KEYS.alive_all(), timeout=5)
            return [str(r.ok.key_expr) for r in replies if r.ok is not None]

        # A query on a loaded machine can outlast its timeout once: ask again, never pass empty.
        assert wait_until(queried, timeout=20, interval=0.1) == [key]
        start = time.monotonic()
        if how == "SIGKILL":
            proc.kill()
        else:
            proc.terminate()
        lost = seen.wait("delete", key, timeout=10)
        latency_ms = (lost - start) * 1000
        print(f"\nliveliness loss seen {latency_ms:.1f} ms after {how}")
        proc.wait(timeout=10)
    assert latency_ms < 2000  # about 3-7 ms unloaded; the lease (10 s) would be far longer
