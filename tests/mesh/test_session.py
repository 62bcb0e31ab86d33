"""Session lifecycle: clear error when the router is unreachable, no hang at exit, clean stops."""

from __future__ import annotations

import os
import signal
import subprocess
import threading
import time

import pytest

from hilmesh.errors import HilmeshError
from hilmesh.mesh.config import session_config
from hilmesh.mesh.session import MeshError, open_session, stop_on_signals
from tests.conftest import Spawner, client_session, free_port, wait_until

CHILD = ("-m", "tests.mesh.child")


@pytest.fixture(scope="module")
def router(module_router: str) -> str:
    """One router for the module: no test stops it; each child goes with its test."""
    return module_router


def test_unreachable_router_is_a_clear_error() -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    start = time.monotonic()
    with pytest.raises(MeshError) as info, client_session(endpoint):
        pass
    message = str(info.value)
    assert isinstance(info.value, HilmeshError)
    assert endpoint in message and "hilmesh router" in message
    assert "\n" not in message and ".rs:" not in message
    assert time.monotonic() - start < 5


def test_port_in_use_is_a_clear_error(router: str) -> None:
    with (
        pytest.raises(MeshError, match="address already in use"),
        open_session(session_config("router", listen=[router])),
    ):
        pass


def test_session_is_closed_when_the_body_raises(router: str) -> None:
    with pytest.raises(RuntimeError), client_session(router) as session:
        session.declare_subscriber("hil/test/**", lambda sample: None)
        kept = session
        raise RuntimeError("body failed")
    assert kept.is_closed()


@pytest.mark.timeout(30)
def test_child_raising_inside_session_exits_promptly(spawn: Spawner, router: str) -> None:
    proc = spawn.python(*CHILD, "raise", router)
    proc.wait_line("^ready$", timeout=20)
    start = time.monotonic()
    code = proc.wait(timeout=10)
    took = time.monotonic() - start
    print(f"\nchild exited {took * 1000:.0f} ms after raising inside its session")
    assert code == 1
    assert "failure inside the session" in proc.stderr_text()
    assert took < 5


@pytest.mark.timeout(30)
def test_control_unclosed_session_hangs_at_exit(spawn: Spawner, router: str) -> None:
    """Without open_session the same child never exits: what the test above guards against."""
    proc = spawn.python(*CHILD, "raise-raw", router)
    proc.wait_line("^ready$", timeout=20)
    proc.wait_line("failure with an unclosed session", timeout=10, stream="stderr")
    with pytest.raises(subprocess.TimeoutExpired):
        proc.popen.wait(timeout=1.5)  # proving a hang needs a bounded wait
    assert proc.alive()


@pytest.mark.timeout(30)
@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT])
@pytest.mark.parametrize("masked", ["", "masked"])
def test_signal_ends_a_serving_child_cleanly(
    spawn: Spawner, router: str, signum: int, masked: str
) -> None:
    """Also when the signal lands on one of Zenoh's threads instead of the waiting main thread."""
    proc = spawn.python(*CHILD, "serve", router, "demo", "cycler", masked)
    proc.wait_line("^ready$", timeout=20)
    proc.signal(signum)
    assert proc.wait(timeout=5) == 0
    assert f"stopping on signal {int(signum)}" in proc.lines()
    assert "Traceback" not in proc.stderr_text()


def test_stop_on_signals_sets_event_and_restores_handlers() -> None:
    before = signal.getsignal(signal.SIGUSR1)
    with stop_on_signals((signal.SIGUSR1,)) as stop:
        assert signal.getsignal(signal.SIGUSR1) != before
        os.kill(os.getpid(), signal.SIGUSR1)
        wait_until(stop.is_set, timeout=5, message="stop event")
        assert stop.signum == signal.SIGUSR1
        os.kill(os.getpid(), signal.SIGUSR1)  # a second signal is harmless
    assert signal.getsignal(signal.SIGUSR1) == before


def test_stop_on_signals_needs_the_main_thread() -> None:
    errors: list[BaseException] = []

    def attempt() -> None:
        try:
            stop_on_signals((signal.SIGUSR2,))
        except MeshError as exc:
            errors.append(exc)

    thread = threading.Thread(target=attempt)
    thread.start()
    thread.join(5)
    assert errors and "main thread" in str(errors[0])
