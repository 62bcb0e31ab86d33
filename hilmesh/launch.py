"""A small local launcher: start hilmesh daemons as child processes and always stop them.

Used by `hilmesh demo` to run a whole rig on one machine. Children get their own process
group; leaving the `Launcher` (normally, on an exception or on Ctrl-C) sends SIGTERM, waits,
then SIGKILLs whatever is left, so no daemon outlives the run.
"""

from __future__ import annotations

import contextlib
import os
import re
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from types import TracebackType

from hilmesh.errors import HilmeshError


class Child:
    """One daemon; its stdout lines are collected by a thread, stderr goes to a log file."""

    def __init__(
        self, name: str, args: Sequence[str], log_dir: Path, env: dict[str, str] | None = None
    ) -> None:
        self.name = name
        self.args = list(args)
        self.log_path = log_dir / f"{name}.log"
        self._log = open(self.log_path, "wb")  # noqa: SIM115 - closed in stop()
        self.lines: list[str] = []
        self._cond = threading.Condition()
        self.proc = subprocess.Popen(
            self.args,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=self._log,
            start_new_session=True,
            env=env,
            text=True,
            bufsize=1,
        )
        self._reader = threading.Thread(target=self._read, daemon=True, name=f"out-{name}")
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            with self._cond:
                self.lines.append(line.rstrip("\n"))
                self._cond.notify_all()
        with self._cond:
            self._cond.notify_all()

    def wait_line(self, pattern: str, timeout: float) -> re.Match[str]:
        """Wait for a stdout line matching `pattern`; one clear error if the child dies."""
        rx = re.compile(pattern)
        deadline = time.monotonic() + timeout
        seen = 0
        with self._cond:
            while True:
                for line in self.lines[seen:]:
                    m = rx.search(line)
                    if m:
                        return m
                seen = len(self.lines)
                if self.proc.poll() is not None and not self._reader.is_alive():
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

    def tail(self) -> str:
        """The child's last error line (else its last line) from its log."""
        try:
            text = self.log_path.read_text(errors="replace").strip().splitlines()
        except OSError:
            text = []
        errors = [line for line in text if "error" in line.lower()]
        return ((errors or text or ["(no output)"])[-1])[:300]

    def wait(self, timeout: float | None = None) -> int:
        return self.proc.wait(timeout)

    def signal(self, signum: int) -> None:
        if self.proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(self.proc.pid, signum)

    def stop(self, grace: float = 5.0) -> int | None:
        self.signal(signal.SIGTERM)
        try:
            self.proc.wait(grace)
        except subprocess.TimeoutExpired:
            self.signal(signal.SIGKILL)
            self.proc.wait(5.0)
        self._reader.join(1.0)
        self._log.close()
        return self.proc.returncode


class Launcher:
    """Starts `python -m hilmesh ...` children and stops every one of them on exit."""

    def __init__(self, log_dir: Path) -> None:
        self.log_dir = log_dir
        log_dir.mkdir(parents=True, exist_ok=True)
        self.children: list[Child] = []

    def hilmesh(self, name: str, *args: str) -> Child:
        return self.python(name, "-m", "hilmesh", *args)

    def python(self, name: str, *args: str) -> Child:
        """A `python ARGS...` child (e.g. `-m hilmesh.stations.modbus_sim`)."""
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        child = Child(name, [sys.executable, *args], self.log_dir, env)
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
