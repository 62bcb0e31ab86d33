"""The shared fixtures themselves: a real router, child processes, teardown."""

from __future__ import annotations

import signal
import threading
import time
from pathlib import Path

import pytest

from tests.conftest import (
    Inbox,
    Neighbours,
    client_session,
    free_port,
    matching,
    stop_all,
    wait_until,
)


def test_free_port_is_bindable() -> None:
    import socket

    port = free_port()
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", port))


def test_wait_until_returns_value_and_times_out() -> None:
    calls = []

    def pred() -> int:
        calls.append(1)
        return len(calls) if len(calls) >= 3 else 0

    assert wait_until(pred, timeout=5) == 3
    with pytest.raises(AssertionError, match="never"):
        wait_until(lambda: False, timeout=0.05, message="never")


def test_wait_line_fails_fast_when_child_exits(spawn) -> None:
    proc = spawn.python("-c", "import sys; print('hello'); sys.exit(3)")
    assert proc.wait_line("hel+o", timeout=10) == "hello"
    start = time.monotonic()
    with pytest.raises(AssertionError, match="exited with 3"):
        proc.wait_line("never printed", timeout=20)
    assert time.monotonic() - start < 10


def test_teardown_kills_a_child_that_ignores_sigterm(spawn) -> None:
    code = (
        "import signal, time; signal.signal(signal.SIGTERM, signal.SIG_IGN); "
        "print('up'); time.sleep(60)"
    )
    proc = spawn.python("-c", code)
    proc.wait_line("up")
    start = time.monotonic()
    stop_all([proc], grace=0.5)
    assert proc.returncode == -signal.SIGKILL
    assert time.monotonic() - start < 5


def test_router_fixture_routes_between_two_clients(router: str) -> None:
    with client_session(router) as a, client_session(router) as b:
        inbox = Inbox()
        b.declare_subscriber("hil/test/**", inbox)
        pub = a.declare_publisher("hil/test/x")
        wait_until(lambda: matching(pub), timeout=10, message="subscriber match")
        pub.put(b"ping")
        assert inbox.wait_count(1, timeout=10)[0][:2] == ("hil/test/x", b"ping")


def _blocked_on(path: Path) -> bool:
    """Whether some flock on `path` is waiting (a `->` line for its inode in /proc/locks)."""
    inode = f":{path.stat().st_ino} "
    text = Path("/proc/locks").read_text()
    return any("->" in line and inode in line for line in text.splitlines())


def test_an_alone_test_waits_for_its_neighbours_and_holds_off_the_next(tmp_path: Path) -> None:
    running, alone, later = (Neighbours(tmp_path) for _ in range(3))
    order: list[str] = []

    def hold(neighbours: Neighbours, name: str, exclusive: bool) -> None:
        with neighbours.hold(alone=exclusive):
            order.append(f"{name} in")
            order.append(f"{name} out")

    threads = [
        threading.Thread(target=hold, args=(alone, "alone", True)),
        threading.Thread(target=hold, args=(later, "later", False)),
    ]
    with running.hold(alone=False):
        threads[0].start()  # takes the turnstile, waits for the running test's shared lock
        wait_until(lambda: _blocked_on(tmp_path / "neighbours.lock"), timeout=10)
        threads[1].start()  # would share the lock with the running test but for the turnstile
        wait_until(lambda: _blocked_on(tmp_path / "neighbours.turn"), timeout=10)
        assert order == []
    for thread in threads:
        thread.join(timeout=10)
    assert order == ["alone in", "alone out", "later in", "later out"]
