"""A rig brought up for a test: a real `hilmesh up` child on a router of its own (a free port),
a client session to act on it (`ctl` verbs, markers) and to wait on its live signals, and its
recording afterwards. `stop()` always brings it down (SIGTERM: in order, instruments safe)."""

from __future__ import annotations

import contextlib
import time
from pathlib import Path
from typing import Any

from hilmesh.errors import HilmeshError
from hilmesh.testing.recorded import RunRecord

START_S = 90.0
"""How long a rig may take to start on a busy machine before the test fails."""


class LiveRig:
    def __init__(self, rig_file: str | Path, out: Path, duration: str | float | None = None):
        from hilmesh.configfile.check import quantity
        from hilmesh.rig import load_rig

        self.rig = load_rig(rig_file)
        self.out = out
        self.steps: int | None = None
        if duration is not None:
            seconds = quantity(duration, "s", "hil_rig", "duration")
            self.steps = max(1, round(seconds / self.rig.step))
        self.child: Any = None
        self.recording: Path | None = None
        self._stack: Any = None
        self._live: Any = None
        self._session: Any = None

    # -- up and down ----------------------------------------------------------------------------
    def start(self) -> LiveRig:
        """Bring the rig up; return once its first step is seen."""
        from hilmesh.launch.children import Launcher
        from hilmesh.launch.up import listening
        from hilmesh.mesh.config import resolve_port_zero, session_config
        from hilmesh.mesh.keys import Keys
        from hilmesh.mesh.session import open_session
        from hilmesh.scenario.runner import _Live

        endpoint = resolve_port_zero("tcp/127.0.0.1:0")
        self._stack = contextlib.ExitStack()
        launcher = self._stack.enter_context(Launcher(self.out / "logs"))
        args = ["up", str(self.rig.path), "--router", endpoint, "--out", str(self.out)]
        if self.steps is not None:
            args += ["--steps", str(self.steps)]
        self.child = launcher.hilmesh(f"up-{self.rig.name}", *args)
        deadline = time.monotonic() + START_S
        while not listening(endpoint):
            self._alive_or_raise(deadline, "its router to listen")
            time.sleep(0.05)
        self._session = self._stack.enter_context(
            open_session(session_config("client", connect=[endpoint]))
        )
        self._live = live = _Live()
        prefix = f"hil/{self.rig.name}/"
        for key in ("sim/*/*", "station/*/*"):
            self._session.declare_subscriber(prefix + key, live.on_sample(prefix))
        self._session.declare_subscriber(Keys(self.rig.name).events(), live.on_event)
        while live.t < 0:
            self._alive_or_raise(deadline, "its first step")
            with live.changed:
                live.changed.wait(0.1)
        return self

    def _alive_or_raise(self, deadline: float, what: str) -> None:
        if self.child.proc.poll() is not None:
            raise HilmeshError(
                f"hilmesh up ended ({self.child.proc.returncode}) before {what}: "
                f"{self.child.tail()}"
            )
        if time.monotonic() > deadline:
            raise HilmeshError(f"rig {self.rig.name}: no {what} within {START_S:g} s")

    def stop(self) -> Path | None:
        """Bring the rig down (if still up); the recording, if one was written."""
        if self._stack is not None:
            if self.child is not None:
                self.child.stop(grace=40.0)
            self._stack.close()
            self._stack = None
        if self.recording is None:
            self.recording = self._find_recording()
        return self.recording

    def _find_recording(self) -> Path | None:
        said = self._live.recording if self._live is not None else None
        if said and Path(said).exists():
            return Path(said)
        found = sorted(self.out.glob(f"{self.rig.name}-*.mcap"), key=lambda p: p.stat().st_mtime)
        return found[-1] if found else None

    # -- act and wait ---------------------------------------------------------------------------
    @property
    def t(self) -> float:
        """The sim time of the latest step seen (s)."""
        return float(self._live.t)

    def value(self, signal: str) -> float:
        """The latest value of `KEY.NAME` (`sim/battery/out.V`); NaN before the first."""
        key, _, name = signal.rpartition(".")
        return float(self._live.env(key, name))

    def ctl(self, command: str, timeout: float = 5.0) -> dict[str, Any]:
        """A `ctl` verb as a scenario writes it: `switch battery model`, `reset battery`; or
        `mark TEXT`. AssertionError when the coordinator refuses it."""
        from hilmesh.mesh.keys import Keys
        from hilmesh.view.ask import ask

        verb, _, rest = command.strip().partition(" ")
        if verb == "mark":
            req: dict[str, Any] = {"op": "mark", "text": rest}
        else:
            target, *more = rest.split()
            req = {"op": verb, "binding": target, **({"to": more[0]} if more else {})}
        reply = ask(self._session, Keys(self.rig.name).ctl(), req, timeout)
        if not reply.get("ok"):
            raise AssertionError(f"ctl {command!r} refused: {reply.get('error')}")
        return reply

    def wait_for(self, condition: str, timeout: float = 30.0) -> float:
        """Until the condition (`hilmesh.scenario.expr`: `sim/battery/state.SOC < 0.45`, or
        `t >= 2` on sim time) holds on the live signals; the sim time then. AssertionError
        (saying the latest values) when it does not within `timeout` s or the run ends."""
        from hilmesh.scenario.expr import parse

        text = condition.strip()
        at = float(text[4:]) if text.startswith("t >= ") else None
        node = parse(text) if at is None else None
        deadline = time.monotonic() + timeout
        live = self._live
        with live.changed:
            while True:
                if at is not None and live.t >= at - 1e-9:
                    return self.t
                if node is not None and bool(node.eval(live.env)):
                    return self.t
                ended = self.child.proc.poll() is not None
                if ended or time.monotonic() > deadline:
                    refs = node.refs() if node is not None else []
                    now = ", ".join(f"{k}.{n}={live.env(k, n):.6g}" for k, n in refs)
                    why = "the run ended" if ended else f"{timeout:g} s passed"
                    raise AssertionError(
                        f"{condition!r} never held ({why}; t={live.t:.3f} s"
                        f"{'; ' + now if now else ''})"
                    )
                live.changed.wait(0.1)

    def finish(self, timeout: float = 120.0) -> RunRecord:
        """Wait for the run to end by itself (its duration), bring the rig down, and return
        its recording to assert on."""
        if self.child is not None:
            import subprocess

            with contextlib.suppress(subprocess.TimeoutExpired):  # still up: stop() ends it
                self.child.proc.wait(timeout)
        path = self.stop()
        if path is None:
            raise AssertionError(f"rig {self.rig.name}: no recording in {self.out}")
        return RunRecord(path)
