"""A small local launcher: start hilmesh daemons as child processes and always stop them.

Used by `hilmesh up` and `hilmesh demo` to run a whole rig on one machine. Children get their
own process group (a terminal's Ctrl-C reaches the launcher only, which stops them in order);
leaving the `Launcher` (normally, on an exception or on a signal) sends SIGTERM, waits, then
SIGKILLs whatever is left. On Linux each child also gets SIGTERM from the kernel when its
launcher dies, even by SIGKILL, so no daemon outlives the run that started it. (The kernel's
"parent" is the thread that forked: start children from a thread that outlives them, as `up` and
`demo` do from their main thread.)

Every line a child prints (stdout and stderr) goes to its log file, and, when the launcher is
given a `forward` function, out through it prefixed with the child's name: whole lines only.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import re
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from types import TracebackType
from typing import IO

from hilmesh.errors import HilmeshError

Forward = Callable[[str], None]
PR_SET_PDEATHSIG = 1


def _parent_death_signal(priority: int | None = None) -> Callable[[], None] | None:
    """A `preexec_fn` asking the kernel to SIGTERM the child when its parent dies (Linux), and
    with `priority` to run it at SCHED_FIFO (an instrument simulator standing in for hardware
    with a real-time controller of its own; refused quietly: the child runs as it would).

    The libc function is looked up here, before any fork: the child only makes the call.
    """
    if not sys.platform.startswith("linux"):
        return None
    try:
        prctl = ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):
        return None
    parent = os.getpid()

    def preexec() -> None:
        prctl(PR_SET_PDEATHSIG, signal.SIGTERM)
        if os.getppid() != parent:  # the launcher died before the call: stop at once
            os.kill(os.getpid(), signal.SIGTERM)
        if priority is not None:
            with contextlib.suppress(OSError):
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))

    return preexec


class Child:
    """One daemon; its stdout lines are kept for `wait_line`, every line goes to its log file."""

    def __init__(
        self,
        name: str,
        args: Sequence[str],
        log_dir: Path,
        env: dict[str, str] | None = None,
        forward: Forward | None = None,
        label: str | None = None,
        priority: int | None = None,
    ) -> None:
        self.name = name
        self.label = label or name
        self.args = list(args)
        self.log_path = log_dir / f"{name}.log"
        self._log = open(self.log_path, "w", encoding="utf-8")  # noqa: SIM115 - closed in stop()
        self._forward = forward
        self.lines: list[str] = []
        self.errors: list[str] = []
        self._cond = threading.Condition()
        self.proc = subprocess.Popen(
            self.args,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            start_new_session=True,
            preexec_fn=_parent_death_signal(priority),  # syscalls in the child, no lock taken
            env=env,
            text=True,
            encoding="utf-8",
            errors="replace",
            bufsize=1,
        )
        assert self.proc.stdout is not None and self.proc.stderr is not None
        self._readers = [
            threading.Thread(target=self._read, args=(pipe, store), daemon=True, name=f"{n}-{name}")
            for n, pipe, store in (
                ("out", self.proc.stdout, self.lines),
                ("err", self.proc.stderr, self.errors),
            )
        ]
        for reader in self._readers:
            reader.start()

    @property
    def pid(self) -> int:
        return self.proc.pid

    def _read(self, pipe: IO[str], store: list[str]) -> None:
        for raw in pipe:
            line = raw.rstrip("\n")
            with self._cond:
                store.append(line)
                with contextlib.suppress(ValueError):  # the log closed by a stop that gave up
                    self._log.write(line + "\n")
                    self._log.flush()
                self._cond.notify_all()
            if self._forward is not None and not line.startswith("{"):  # JSON: for the launcher
                self._forward(f"[{self.label}] {line}")
        with self._cond:
            self._cond.notify_all()

    def _done(self) -> bool:
        return self.proc.poll() is not None and not any(r.is_alive() for r in self._readers)

    def wait_line(
        self,
        pattern: str,
        timeout: float,
        abort: Callable[[], str | None] | None = None,
    ) -> re.Match[str]:
        """Wait for a stdout line matching `pattern`; one clear error if the child dies, or if
        `abort()` (asked every 0.1 s) returns a reason to give up."""
        rx = re.compile(pattern)
        deadline = time.monotonic() + timeout
        seen = 0
        while True:
            with self._cond:
                for line in self.lines[seen:]:
                    m = rx.search(line)
                    if m:
                        return m
                seen = len(self.lines)
                if self._done():
                    raise HilmeshError(
                        f"{self.name} exited with {self.proc.returncode} before "
                        f"it was ready: {self.tail()}"
                    )
                left = deadline - time.monotonic()
                if left <= 0:
                    raise HilmeshError(
                        f"{self.name} not ready within {timeout:.0f} s: {self.tail()}"
                    )
                self._cond.wait(min(left, 0.1))
            why = abort() if abort is not None else None
            if why:
                raise HilmeshError(why)

    def tail(self) -> str:
        """The child's last error line (else its last line on stderr), whole."""
        with self._cond:
            errors = [line for line in self.errors if "error" in line.lower()]
            return (errors or self.errors or ["(nothing on stderr)"])[-1]

    def wait(self, timeout: float | None = None) -> int:
        return self.proc.wait(timeout)

    def signal(self, signum: int) -> None:
        if self.proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(self.proc.pid, signum)

    def stop(self, grace: float = 5.0) -> int | None:
        """SIGTERM, SIGKILL after `grace` s; every line it printed is out before this returns."""
        self.signal(signal.SIGTERM)
        try:
            self.proc.wait(grace)
        except subprocess.TimeoutExpired:
            self.signal(signal.SIGKILL)
            self.proc.wait(5.0)
        for reader in self._readers:
            reader.join(5.0)
        with self._cond:
            self._log.close()
        return self.proc.returncode


class Launcher:
    """Starts `python -m hilmesh ...` children and stops every one of them on exit."""

    def __init__(self, log_dir: Path, forward: Forward | None = None) -> None:
        self.log_dir = log_dir
        self.forward = forward
        log_dir.mkdir(parents=True, exist_ok=True)
        self.children: list[Child] = []

    def hilmesh(
        self,
        name: str,
        *args: str,
        label: str | None = None,
        priority: int | None = None,
        env: dict[str, str] | None = None,
    ) -> Child:
        return self.python(name, "-m", "hilmesh", *args, label=label, priority=priority, env=env)

    def python(
        self,
        name: str,
        *args: str,
        label: str | None = None,
        priority: int | None = None,
        env: dict[str, str] | None = None,
    ) -> Child:
        """A `python ARGS...` child (e.g. `-m hilmesh.emulators.modbus`); `priority`: at
        SCHED_FIFO, where the OS grants it; `env`: set for this child only, over the
        launcher's own environment (a node's own credentials, say)."""
        env = dict(os.environ, **(env or {}), PYTHONUNBUFFERED="1")
        args_ = [sys.executable, *args]
        child = Child(name, args_, self.log_dir, env, self.forward, label, priority)
        self.children.append(child)
        return child

    def stop(self, child: Child, grace: float = 5.0) -> int | None:
        if child in self.children:
            self.children.remove(child)
        return child.stop(grace)

    def close(self) -> None:
        for child in reversed(self.children):
            child.signal(signal.SIGTERM)
        for child in reversed(self.children):
            child.stop(grace=5.0)
        self.children.clear()

    def __enter__(self) -> Launcher:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()
