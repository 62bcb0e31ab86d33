"""Shared fixtures: free ports, condition waits, child processes, a real Zenoh router.

Built for a loaded 2-core machine running several test suites at once: nothing sleeps for a fixed
time, every wait has a deadline and a message, and every child process is stopped (SIGTERM, then
SIGKILL after 3 s) and reaped at teardown whatever the test did. A child's stderr is printed when
its test failed.

Import the plain helpers with `from tests.conftest import free_port, wait_until, client_session`.
"""

from __future__ import annotations

import contextlib
import fcntl
import functools
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Generator, Iterator, Sequence
from pathlib import Path
from typing import Any, TypeVar

import pytest
import zenoh
from hypothesis import settings

from hilmesh.mesh.config import session_config
from hilmesh.mesh.session import open_session

REPO = Path(__file__).resolve().parent.parent
pytest_plugins = ["tests.cputime"]  # each test's CPU, and the costliest printed at the end

# The suite starts hundreds of daemons from this tree: where the environment says not to write
# bytecode, each of them would compile every module it imports again (about 0.15 s a start), and
# every worker would rewrite every test module's asserts again. Let the tree keep its bytecode.
os.environ.pop("PYTHONDONTWRITEBYTECODE", None)
sys.dont_write_bytecode = False
STOP_GRACE = 3.0  # seconds between SIGTERM and SIGKILL at teardown
READY_TIMEOUT = 20.0  # generous: Python + zenoh start-up on a busy 2-core machine

# Hypothesis' per-example deadline trips on a loaded machine without saying anything about the
# code under test; example counts stay at the default.
settings.register_profile("hilmesh", deadline=None)
settings.load_profile("hilmesh")

T = TypeVar("T")


# -- plain helpers ---------------------------------------------------------------------------------
def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago (bind to port 0, read it, close)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def wait_until(
    pred: Callable[[], T],
    timeout: float,
    interval: float = 0.005,
    message: str | Callable[[], str] = "",
) -> T:
    """Poll `pred` until it returns something truthy and return that; AssertionError at deadline.

    `message` (or a callable producing it, evaluated at the deadline) explains what was awaited.
    """
    deadline = time.monotonic() + timeout
    while True:
        value = pred()
        if value:
            return value
        if time.monotonic() >= deadline:
            text = message() if callable(message) else message
            name = getattr(pred, "__name__", "condition")
            raise AssertionError(f"timed out after {timeout:.1f} s waiting for {text or name}")
        time.sleep(interval)


@contextlib.contextmanager
def client_session(endpoint: str, **config: Any) -> Iterator[zenoh.Session]:
    """An in-test Zenoh client session connected to `endpoint`, closed however the test ends.

    Extra keywords go to `session_config` (lease_ms, extra, ...).
    """
    with open_session(session_config("client", connect=[endpoint], **config)) as session:
        yield session


class Inbox:
    """Subscriber callback that keeps every sample (key, payload bytes, Zenoh timestamp or None).

    >>> inbox = Inbox(); session.declare_subscriber(key, inbox)
    >>> inbox.wait_count(3, timeout=5)
    """

    def __init__(self) -> None:
        self.samples: list[tuple[str, bytes, Any]] = []
        self._cond = threading.Condition()

    def __call__(self, sample: zenoh.Sample) -> None:
        item = (str(sample.key_expr), sample.payload.to_bytes(), sample.timestamp)
        with self._cond:
            self.samples.append(item)
            self._cond.notify_all()

    def payloads(self) -> list[bytes]:
        with self._cond:
            return [payload for _, payload, _ in self.samples]

    def wait_count(self, n: int, timeout: float) -> list[tuple[str, bytes, Any]]:
        with self._cond:
            if not self._cond.wait_for(lambda: len(self.samples) >= n, timeout):
                raise AssertionError(
                    f"timed out after {timeout:.1f} s: {len(self.samples)} of {n} samples arrived"
                )
            return list(self.samples)


def matching(publisher: zenoh.Publisher) -> bool:
    """Whether a publisher has a matching subscriber (`matching_status` is an object in 1.x)."""
    return bool(getattr(publisher.matching_status, "matching", False))


# -- child processes -------------------------------------------------------------------------------
def _default_sighup() -> None:
    signal.signal(signal.SIGHUP, signal.SIG_DFL)


class Proc:
    """A child process whose stdout and stderr are read into line lists by background threads."""

    def __init__(self, args: Sequence[str], **popen_kw: Any) -> None:
        self.args = list(args)
        env = dict(os.environ)
        env["PYTHONUNBUFFERED"] = "1"  # children that print without flush still show up at once
        env.update(popen_kw.pop("env", None) or {})
        popen_kw.setdefault("cwd", str(REPO))
        popen_kw.setdefault("stdin", subprocess.DEVNULL)
        # Own process group: teardown signals reach grandchildren too.
        popen_kw.setdefault("start_new_session", True)
        if signal.getsignal(signal.SIGHUP) is signal.SIG_IGN:
            # A runner under nohup hands its ignored SIGHUP down, and a daemon started so leaves
            # it ignored on purpose; the children of a test start as from a shell or systemd.
            popen_kw.setdefault("preexec_fn", _default_sighup)
        self.started = time.monotonic()
        self.popen = subprocess.Popen(
            self.args,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            encoding="utf-8",
            errors="replace",
            bufsize=1,
            env=env,
            **popen_kw,
        )
        self._cond = threading.Condition()
        self._out: list[str] = []
        self._err: list[str] = []
        self._open = 2
        self._readers = [
            threading.Thread(target=self._read, args=(self.popen.stdout, self._out), daemon=True),
            threading.Thread(target=self._read, args=(self.popen.stderr, self._err), daemon=True),
        ]
        for reader in self._readers:
            reader.start()

    def __repr__(self) -> str:
        return f"Proc(pid={self.pid}, args={' '.join(self.args)[:80]!r})"

    def _read(self, pipe: Any, lines: list[str]) -> None:
        try:
            for line in iter(pipe.readline, ""):
                with self._cond:
                    lines.append(line.rstrip("\n"))
                    self._cond.notify_all()
        except (OSError, ValueError):
            pass
        finally:
            with self._cond:
                self._open -= 1
                self._cond.notify_all()

    @property
    def pid(self) -> int:
        return self.popen.pid

    @property
    def returncode(self) -> int | None:
        return self.popen.poll()

    def alive(self) -> bool:
        return self.popen.poll() is None

    def lines(self, stream: str = "stdout") -> list[str]:
        """Lines read so far from `stream` ("stdout" or "stderr"), without newlines."""
        with self._cond:
            return list(self._out if stream == "stdout" else self._err)

    def stderr_text(self) -> str:
        return "\n".join(self.lines("stderr"))

    def wait_line(
        self,
        pattern: str | re.Pattern[str],
        timeout: float = 10.0,
        stream: str = "stdout",
        start: int = 0,
    ) -> str:
        """The first line (from index `start`) that `re.search`-matches `pattern`.

        Fails at once, with the child's stderr, if the child exits without printing it.
        """
        regex = re.compile(pattern) if isinstance(pattern, str) else pattern
        lines = self._out if stream == "stdout" else self._err
        deadline = time.monotonic() + timeout
        seen = start
        with self._cond:
            while True:
                for line in lines[seen:]:
                    if regex.search(line):
                        return line
                seen = max(seen, len(lines))
                if self._open == 0 and self.popen.poll() is not None:
                    raise AssertionError(
                        f"{self!r} exited with {self.popen.returncode} before printing a line "
                        f"matching {regex.pattern!r} on {stream}; stderr:\n{self._tail()}"
                    )
                left = deadline - time.monotonic()
                if left <= 0:
                    raise AssertionError(
                        f"timed out after {timeout:.1f} s waiting for {regex.pattern!r} on "
                        f"{stream} of {self!r}; stdout:\n{self._tail(self._out)}\n"
                        f"stderr:\n{self._tail()}"
                    )
                # Wake up now and then even without output, to notice an exit.
                self._cond.wait(min(left, 0.05))

    def _tail(self, lines: list[str] | None = None, n: int = 30) -> str:
        chosen = self._err if lines is None else lines
        return "\n".join(chosen[-n:]) or "(empty)"

    def signal(self, signum: int) -> None:
        """Send `signum` to the child only (not its process group)."""
        if self.popen.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                self.popen.send_signal(signum)

    def terminate(self) -> None:
        self.signal(signal.SIGTERM)

    def kill(self) -> None:
        self.signal(signal.SIGKILL)

    def wait(self, timeout: float = 10.0) -> int:
        """Wait for the child to exit and for its output to be read; return its exit code."""
        code = self.popen.wait(timeout)
        for reader in self._readers:
            reader.join(timeout=1.0)
        return code

    def _signal_group(self, signum: int) -> None:
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(self.popen.pid, signum)

    def stop(self, grace: float = STOP_GRACE) -> None:
        """SIGTERM (the whole group), SIGKILL after `grace` s, reap. Idempotent."""
        stop_all([self], grace)


def stop_all(procs: Sequence[Proc], grace: float = STOP_GRACE) -> None:
    """Stop many children in parallel: one shared grace period, not one per child."""
    for proc in procs:
        if proc.popen.poll() is None:
            proc._signal_group(signal.SIGTERM)
        else:  # the leader is gone; its group may not be
            proc._signal_group(signal.SIGKILL)
    deadline = time.monotonic() + grace
    for proc in procs:
        try:
            proc.popen.wait(max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            print(f"\n{proc!r} still running {grace:.0f} s after SIGTERM: SIGKILL", file=sys.stderr)
            proc._signal_group(signal.SIGKILL)
            proc.popen.kill()
            proc.popen.wait()
        proc._signal_group(signal.SIGKILL)  # leftover grandchildren
    for proc in procs:
        for reader in proc._readers:
            reader.join(timeout=1.0)
        for pipe in (proc.popen.stdout, proc.popen.stderr):
            if pipe is not None:
                with contextlib.suppress(OSError):
                    pipe.close()


class Spawner:
    """The `spawn` fixture: `spawn(args, **popen_kw) -> Proc`.

    `args[0] == "hilmesh"` runs `sys.executable -m hilmesh`; `spawn.python(script, *argv)` runs a
    Python file or `-c` code with this interpreter. Children start in the repository root.
    """

    def __init__(self) -> None:
        self.procs: list[Proc] = []

    def __call__(self, args: Sequence[str], **popen_kw: Any) -> Proc:
        argv = [str(a) for a in args]
        if argv and argv[0] == "hilmesh":
            argv = [sys.executable, "-m", "hilmesh", *argv[1:]]
        proc = Proc(argv, **popen_kw)
        self.procs.append(proc)
        return proc

    def hilmesh(self, *args: str, **popen_kw: Any) -> Proc:
        return self(["hilmesh", *args], **popen_kw)

    def python(self, *args: str, **popen_kw: Any) -> Proc:
        return self([sys.executable, *args], **popen_kw)

    def close(self) -> None:
        stop_all(self.procs)


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(
    item: pytest.Item, call: pytest.CallInfo[None]
) -> Generator[None, Any, None]:
    """Keep each phase's report on the item so fixtures can tell whether their test failed."""
    outcome = yield
    report = outcome.get_result()
    setattr(item, f"rep_{report.when}", report)


# -- parallel workers ------------------------------------------------------------------------------
class Neighbours:
    """Who may run beside whom when pytest-xdist runs tests in parallel workers.

    Every test that starts processes holds a shared lock while it runs (setup, call, teardown);
    a test marked `alone` holds it exclusively, so it starts once the process tests running in
    the other workers have ended and no other starts before it ends. A test that starts no
    process (`in_process`) takes no lock: it runs at normal priority in the pytest worker, so
    the real-time rigs of an `alone` test (SCHED_FIFO) preempt it, and it may run beside one.
    A turnstile taken before either lock keeps a waiting `alone` test from being starved by the
    other workers' stream of shared holders.
    The lock files live in the run's base temporary directory (one pair per `pytest` run, none
    shared with other suites running on the machine); the kernel releases a dead worker's locks.
    """

    def __init__(self, folder: Path) -> None:
        self._turn, self._lock = (
            os.open(folder / name, os.O_RDWR | os.O_CREAT, 0o600)
            for name in ("neighbours.turn", "neighbours.lock")
        )

    @contextlib.contextmanager
    def hold(self, alone: bool) -> Iterator[None]:
        fcntl.flock(self._turn, fcntl.LOCK_EX)
        try:
            fcntl.flock(self._lock, fcntl.LOCK_EX if alone else fcntl.LOCK_SH)
        finally:
            if not alone:
                fcntl.flock(self._turn, fcntl.LOCK_UN)
        try:
            yield
        finally:
            fcntl.flock(self._lock, fcntl.LOCK_UN)
            if alone:
                fcntl.flock(self._turn, fcntl.LOCK_UN)


_NEIGHBOURS: Neighbours | None = None


def pytest_configure(config: pytest.Config) -> None:
    """In an xdist worker, open the run's `Neighbours` locks (its basetemp is RUN/gwN).

    The rigs a test starts run real time at SCHED_FIFO 10 at most, below the shipped 50: a test
    run beside a benchmark or a bench's rig does not compete with it at its own priority."""
    global _NEIGHBOURS
    os.environ.setdefault("HILMESH_RT_PRIORITY_MAX", "10")
    basetemp = config.option.basetemp
    if hasattr(config, "workerinput") and basetemp:
        _NEIGHBOURS = Neighbours(Path(basetemp).parent)


PROCESS_FIXTURES = frozenset({"spawn", "router", "router_proc", "module_router"})
_STARTS = re.compile(r"\b(spawn|subprocess|Popen|router|multiprocessing|fork|installed)\b")


@functools.cache
def _module_starts_processes(path: str) -> bool:
    """Whether a test module may start a process: it names a way to (a word test, erring on the
    side of yes: a module that only mentions a router in a comment counts)."""
    return bool(_STARTS.search(Path(path).read_text(encoding="utf-8")))


def in_process(item: pytest.Item) -> bool:
    """A test that starts no process: no process fixture, and a module that names no way to."""
    return not PROCESS_FIXTURES & set(getattr(item, "fixturenames", ())) and not (
        _module_starts_processes(str(item.path))
    )


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Two big work units for the parallel workers, each going to one worker from the start
    (xdist hands out the largest groups first): the `in-process` tests, and the `alone` tests
    with the network-namespace tests (one worker builds the namespaces, and the cut tests
    among them are `alone`; an `alone` test of another group stays with its group). So one
    worker runs the in-process tests beside the `alone` ones instead of both waiting on each
    `alone` test; every other test is handed out one by one."""
    for item in items:
        groups = {str(m.args[0]) for m in item.iter_markers("xdist_group") if m.args}
        alone = item.get_closest_marker("alone") is not None
        if groups <= {"netns"} and (alone or groups):
            item.add_marker(pytest.mark.xdist_group("alone"))
            if not groups:
                item.add_marker(pytest.mark.xdist_group("netns"))
        elif not groups and in_process(item):
            item.add_marker(pytest.mark.xdist_group("in-process"))


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item: pytest.Item, nextitem: pytest.Item | None) -> Generator[None]:
    """In a parallel worker, run a test that starts processes under the `Neighbours` lock
    (exclusive if `alone`); an in-process test runs at once."""
    alone = item.get_closest_marker("alone") is not None
    if _NEIGHBOURS is None or (not alone and in_process(item)):
        yield
        return
    with _NEIGHBOURS.hold(alone=alone):
        yield


def _failed(request: pytest.FixtureRequest) -> bool:
    return any(
        getattr(getattr(request.node, f"rep_{when}", None), "failed", False)
        for when in ("setup", "call")
    )


@pytest.fixture
def spawn(request: pytest.FixtureRequest) -> Iterator[Spawner]:
    spawner = Spawner()
    try:
        yield spawner
    finally:
        spawner.close()
        if _failed(request):
            for proc in spawner.procs:
                print(
                    f"\n--- {proc!r} exit {proc.popen.returncode}; stderr:\n{proc._tail(n=200)}",
                    file=sys.stderr,
                )


def start_router(spawn: Spawner, *extra: str, attempts: int = 3) -> tuple[str, Proc]:
    """Start `hilmesh router` on a free loopback port; retry if the port was taken meanwhile."""
    for attempt in range(attempts):
        endpoint = f"tcp/127.0.0.1:{free_port()}"
        proc = spawn.hilmesh("router", "--listen", endpoint, *extra)
        try:
            proc.wait_line(r"^hilmesh router: listening on ", timeout=READY_TIMEOUT)
        except AssertionError:
            in_use = "address already in use" in proc.stderr_text()
            proc.stop()
            if in_use and attempt + 1 < attempts:
                continue
            raise
        return endpoint, proc
    raise AssertionError("unreachable")


@pytest.fixture(scope="module")
def module_router() -> Iterator[str]:
    """The endpoint of one `hilmesh router` child for a module's tests, stopped after the last.

    A module whose tests stop no router, and leave on it only what their own children (stopped
    at each test's teardown) declared, overrides `router` with a module-scoped fixture that
    returns this one: a router start saved per test.
    """
    spawner = Spawner()
    try:
        yield start_router(spawner)[0]
    finally:
        spawner.close()


@pytest.fixture
def router_proc(spawn: Spawner) -> tuple[str, Proc]:
    """(endpoint, Proc) of a real `hilmesh router` child, stopped at teardown."""
    return start_router(spawn)


@pytest.fixture
def router(router_proc: tuple[str, Proc]) -> str:
    """The endpoint (`tcp/127.0.0.1:PORT`) of a real `hilmesh router` child."""
    return router_proc[0]
