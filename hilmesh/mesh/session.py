"""Session lifecycle: open with a clear error, always close, stop on SIGTERM/SIGINT/SIGHUP.

A plain Python function given to Zenoh as a subscriber, queryable or liveliness handler runs on a
non-daemon thread; if the session is not closed the interpreter hangs at exit, and `atexit` comes
too late. `open_session` closes on every path, so a daemon that raises still exits.
"""

from __future__ import annotations

import re
import signal
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from types import FrameType
from typing import Any

import zenoh

from hilmesh.errors import HilmeshError
from hilmesh.mesh.config import configured_endpoints


class MeshError(HilmeshError):
    """A Zenoh session could not be opened or used; the message says what to check."""


def _zmsg(exc: BaseException) -> str:
    text = re.sub(r"\s+at /\S+\.rs:\d+\.?", "", str(exc)).strip()
    return " ".join(text.split())


def _mode(conf: zenoh.Config) -> str:
    try:
        return str(conf.get_json("mode")).strip('"')
    except zenoh.ZError:
        return "peer"


def _open_error(conf: zenoh.Config, exc: zenoh.ZError) -> MeshError:
    text = _zmsg(exc)
    if "Unable to connect" in text:
        from hilmesh.mesh.security.refusal import (
            explain_refusal,  # probes the link to say which refusal
        )

        try:
            return MeshError(explain_refusal(conf))
        except Exception:  # a failed probe must not hide the refusal itself
            pass
        endpoints = ", ".join(configured_endpoints(conf, "connect")) or "(no connect endpoint)"
        tls = any(e.startswith(("tls/", "quic/")) for e in endpoints.split(", "))
        checks = "is `hilmesh router` running and listening there, is the port right"
        if tls:
            checks += ", do the CA and certificates match the router's"
        checks += ", are the user/password (if any) accepted by the router?"
        return MeshError(f"cannot reach the Zenoh router at {endpoints}: {checks}")
    if "Address already in use" in text:
        listen = ", ".join(configured_endpoints(conf, "listen"))
        return MeshError(f"cannot listen on {listen}: address already in use")
    return MeshError(f"cannot open a Zenoh {_mode(conf)} session: {text}")


@contextmanager
def open_session(conf: zenoh.Config) -> Iterator[zenoh.Session]:
    """Open a Zenoh session and close it however the body ends.

    Raises MeshError (a HilmeshError) when the session cannot be opened, e.g. the router is not
    reachable ("Unable to connect", probed to tell which refusal it is) or a listen port is taken.
    A client or peer takes TLS and user/password settings from `$HILMESH_ZENOH_CONFIG` if set.
    """
    from hilmesh.mesh.security.client import (
        with_client_file,  # $HILMESH_ZENOH_CONFIG: TLS, password
    )

    conf = with_client_file(conf)
    try:
        session = zenoh.open(conf)
    except zenoh.ZError as exc:
        raise _open_error(conf, exc) from None
    try:
        yield session
    finally:
        close_session(session)


def close_session(session: zenoh.Session) -> None:
    """Close a session, ignoring errors: it runs on exit paths where another error is in flight."""
    try:
        if not session.is_closed():
            session.close()
    except Exception:  # closing must never mask the error that brought us here
        pass


_WAKE = 0.05  # s; how late a signal may be noticed while the main thread waits


class StopEvent(threading.Event):
    """Set by SIGTERM, SIGINT or SIGHUP. `restore()` (or leaving a `with` block) puts the old
    handlers back.

    A second signal sets `urgent` as well: the process then skips every orderly wait but still
    puts its instruments in their safe state (raising or dying there could cut short a
    station's safe-state ramp). `signum` tells which signal came first.
    """

    def __init__(self) -> None:
        super().__init__()
        self.signum: int | None = None
        self.urgent = threading.Event()
        self._previous: dict[int, Any] = {}

    def _handle(self, signum: int, frame: FrameType | None) -> None:
        if self.signum is None:
            self.signum = signum
        elif self.is_set():
            threading.Thread(target=self.urgent.set, name="hilmesh-urgent", daemon=True).start()
        # Event.set() takes a lock the interrupted main thread may be holding (inside wait());
        # setting it from another thread cannot deadlock.
        threading.Thread(target=self.set, name="hilmesh-stop", daemon=True).start()

    def wait(self, timeout: float | None = None) -> bool:
        """Like Event.wait, but the main thread wakes every 50 ms to run pending signal handlers.

        The kernel may deliver SIGTERM to one of Zenoh's threads; CPython then only flags it and
        runs the handler when the main thread next executes bytecode, which a thread blocked in
        a plain Event.wait() never does: the daemon would ignore SIGTERM.
        """
        if threading.current_thread() is not threading.main_thread():
            return super().wait(timeout)
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            step = _WAKE if deadline is None else min(_WAKE, deadline - time.monotonic())
            if step <= 0:
                return self.is_set()
            if super().wait(step):
                return True

    def install(self, signals: tuple[int, ...]) -> StopEvent:
        if threading.current_thread() is not threading.main_thread():
            raise MeshError("stop_on_signals() must be called from the main thread")
        for signum in signals:
            if signum == signal.SIGHUP and signal.getsignal(signum) is signal.SIG_IGN:
                continue  # started under nohup: the hang-up is meant to pass unnoticed
            self._previous[signum] = signal.signal(signum, self._handle)
        return self

    def restore(self) -> None:
        for signum, handler in self._previous.items():
            signal.signal(signum, handler if handler is not None else signal.SIG_DFL)
        self._previous.clear()

    def __enter__(self) -> StopEvent:
        return self

    def __exit__(self, *exc: object) -> None:
        self.restore()


STOP_SIGNALS = (signal.SIGTERM, signal.SIGINT, signal.SIGHUP)
"""What stops a daemon in order: Ctrl-C, `kill`/systemd/CI/`timeout`, and a closed terminal."""


def stop_on_signals(signals: tuple[int, ...] = STOP_SIGNALS) -> StopEvent:
    """An Event set by SIGTERM/SIGINT/SIGHUP, for daemons that loop `while not stop.is_set()`."""
    return StopEvent().install(signals)
