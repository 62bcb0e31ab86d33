"""Scenarios on a live rig: bring it up as `hilmesh up` does, drive the steps from a client
session, bring it down in order, and hand back the recording.

Conditions read the latest value of each signal from subscriptions to its keys; sim time is the
latest step's `t`. Every step is marked (`ctl mark`) before its verb, so the checks find its
window in the recording. A condition that never comes true ends the run safely (the stations go
to their safe state as at any end of a run) and keeps the recording.

Several scenarios run one after another on one rig (a group: `fresh = false`): each starts at
the sum of the durations before it, is marked `scenario NAME`, and its steps `NAME: step N: ...`.
`kill STATION` is carried out here, on the station's process the run launched (SIGKILL: a crash,
no safe state of its own; the coordinator's fall-back is what the scenario then looks at), and
`start STATION` brings it back as `hilmesh up RIG --only station:NAME` does: the same process
again on the same instrument simulator (its pty or port), waited for until it says it is ready;
its bindings stay on their models until the scenario's `reset` and `online`.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from hilmesh.errors import HilmeshError
from hilmesh.rig import Rig
from hilmesh.scenario import actions
from hilmesh.scenario.checks import Verdict
from hilmesh.scenario.file import RUNNER_VERBS, Scenario, Step

Log = Callable[[str], None]
ASK_S = 5.0


class _Live:
    """The latest value of the signals a scenario's conditions read, and the sim time."""

    def __init__(self) -> None:
        self.values: dict[tuple[str, str], float] = {}
        self.t = -1.0
        self.changed = threading.Condition()
        self.recording: str | None = None

    def on_sample(self, prefix: str) -> Callable[[Any], None]:
        from hilmesh.mesh.codec import CodecError, decode

        def cb(sample: Any) -> None:
            key = str(sample.key_expr)[len(prefix) :]
            try:
                msg = decode(sample.payload.to_bytes())
            except CodecError:
                return
            with self.changed:
                for name, v in msg.signals.items():
                    self.values[(key, name)] = v
                if key.startswith("sim/") and key.endswith("/in"):
                    self.t = max(self.t, msg.t)
                self.changed.notify_all()

        return cb

    def on_event(self, sample: Any) -> None:
        from hilmesh.mesh.codec import CodecError, decode_obj

        try:
            ev = decode_obj(sample.payload.to_bytes())
        except CodecError:
            return
        if ev.get("kind") == "recording" and isinstance(ev.get("path"), str):
            self.recording = ev["path"]

    def env(self, key: str, name: str) -> float:
        return self.values.get((key, name), float("nan"))


def tag(scenario: Scenario, shared: bool) -> str:
    """The prefix of a scenario's step markers: its name on a shared rig, none alone."""
    return f"{scenario.name}: " if shared else ""


def start_marker(scenario: Scenario) -> str:
    return f"scenario {scenario.name}"


def starts(scenarios: list[Scenario]) -> list[float]:
    """The sim time each scenario of a group starts at: the sum of the durations before it."""
    out, t = [], 0.0
    for sc in scenarios:
        out.append(t)
        t += sc.duration or 0.0
    return out


def _wait(live: _Live, step: Step, t0: float, stop: threading.Event) -> str | None:
    """Until the step is due; why not, when it never came (None: it is due)."""
    deadline = time.monotonic() + step.timeout
    with live.changed:
        while not stop.is_set():
            if step.at is not None and live.t >= t0 + step.at - 1e-9:
                return None
            if step.when is not None and bool(step.when.eval(live.env)):
                return None
            if step.when is not None and time.monotonic() > deadline:
                return f"condition {step.when_text!r} not true within {step.timeout:g} s"
            live.changed.wait(0.1)
    return "the run ended first"


def _until(live: _Live, t: float, stop: threading.Event) -> bool:
    with live.changed:
        while not stop.is_set() and live.t < t - 1e-9:
            live.changed.wait(0.1)
    return not stop.is_set()


def _kill(up: Any, station: str) -> str | None:
    """SIGKILL the process of a station; why not, when it cannot be (None: killed)."""
    import signal

    node = f"station:{station}"
    for g in up.groups:
        if node in g.nodes and g.child is not None:
            if len(g.nodes) > 1:
                return f"{station} shares its process with {', '.join(g.nodes)}"
            g.child.signal(signal.SIGKILL)
            return None
    return f"no process of {node} was launched"


def _start(up: Any, station: str) -> str | None:
    """Start a station's lost process again; why not, when it cannot be (None: ready)."""
    try:
        up.restart(f"station:{station}")
    except HilmeshError as exc:
        return str(exc)
    return None


class _Driver:
    """Drives a group's steps against the coordinator; collects what the run itself says."""

    def __init__(self, session: Any, rig: Rig, up: Any, log: Log) -> None:
        from hilmesh.mesh.keys import Keys

        self.session, self.up, self.log, self.rig = session, up, log, rig
        self.key = Keys(rig.name).ctl()
        self.failures: dict[str, list[Verdict]] = {}
        self.started = False  # a station was started again from this thread
        self.released = threading.Event()  # the rig is down: this thread may end

    def ask(self, req: dict[str, Any]) -> dict[str, Any]:
        from hilmesh.view.ask import ask

        return ask(self.session, self.key, req, ASK_S)

    def run(self, group: list[Scenario], live: _Live, stop: threading.Event) -> None:
        try:
            self._run(group, live, stop)
        finally:
            if self.started:  # a child started here dies with this thread (PDEATHSIG): wait
                self.released.wait()

    def _run(self, group: list[Scenario], live: _Live, stop: threading.Event) -> None:
        shared = len(group) > 1
        for sc, t0 in zip(group, starts(group), strict=True):
            bad = self.failures.setdefault(sc.name, [])
            if shared and not _until(live, t0, stop):
                bad.append(Verdict(start_marker(sc), False, "never ran: the run ended first", "-"))
                continue
            if shared:
                self._mark(start_marker(sc), bad)
            if not self._steps(sc, t0, tag(sc, shared), live, stop, bad):
                stop.set()
                return

    def _steps(
        self, sc: Scenario, t0: float, prefix: str, live: _Live, stop: threading.Event, bad: list
    ) -> bool:
        for step in sc.steps:
            label = prefix + step.label
            why = _wait(live, step, t0, stop)
            if why is not None:
                bad.append(Verdict(step.label, False, f"never ran: {why}", "-"))
                self.log(f"hilmesh test: {label}: {why}; stopping the rig")
                return False
            self.log(f"hilmesh test: t={live.t:.2f} s {label}")
            if self._mark(label, bad) and step.do:
                self._act(step, bad)
        return True

    def _mark(self, text: str, bad: list[Verdict]) -> bool:
        from hilmesh.view.ask import NoAnswer

        try:
            self.ask({"op": "mark", "text": text})
        except NoAnswer as exc:
            bad.append(Verdict(text, False, f"the coordinator: {exc}", "an answer"))
            return False
        return True

    def _act(self, step: Step, bad: list[Verdict]) -> None:
        from hilmesh.view.ask import NoAnswer

        verb, target, *_ = step.do
        if verb in RUNNER_VERBS:
            self.started = self.started or verb == "start"
            why = (_kill if verb == "kill" else _start)(self.up, target)
            if why is not None:
                bad.append(
                    Verdict(step.label, False, why, f"{verb}ed" if verb == "kill" else "ready")
                )
            return
        _, act = actions.request(self.rig, step.do)
        try:
            reply = self.ask(act)
        except NoAnswer as exc:
            bad.append(Verdict(step.label, False, f"the coordinator: {exc}", "an answer"))
            return
        if not reply.get("ok"):
            bad.append(Verdict(step.label, False, str(reply.get("error")), "ok"))


def run_steps(group: list[Scenario], rig: Rig) -> int | None:
    """How many steps a group's run takes: its durations' sum when each has one (else the
    rig's own duration: None)."""
    if not group or any(sc.duration is None for sc in group) or rig.step <= 0:
        return None
    return max(1, round(sum(sc.duration or 0.0 for sc in group) / rig.step))


def run_live(
    group: list[Scenario], rig: Rig, out: Path, log: Log
) -> tuple[Path | None, dict[str, list[Verdict]]]:
    """Run the scenarios one after another on a fresh rig with a router of its own; the
    recording and, per scenario, the verdicts of the run itself (steps that never ran, verbs
    refused)."""
    from hilmesh.launch.children import Launcher
    from hilmesh.launch.up import Up
    from hilmesh.mesh.config import resolve_port_zero, session_config
    from hilmesh.mesh.keys import Keys
    from hilmesh.mesh.session import open_session, stop_on_signals

    endpoint = resolve_port_zero("tcp/127.0.0.1:0")
    live = _Live()
    prefix = f"hil/{rig.name}/"
    with stop_on_signals() as stop, open_session(session_config("router", listen=[endpoint])) as s:
        s.declare_subscriber(f"{prefix}sim/*/*", live.on_sample(prefix))
        s.declare_subscriber(f"{prefix}station/*/*", live.on_sample(prefix))
        s.declare_subscriber(Keys(rig.name).events(), live.on_event)
        with Launcher(out / "logs", forward=log) as launcher:
            up = Up(rig, endpoint, launcher, out, log, run_steps(group, rig), None, stop)
            drive = _Driver(s, rig, up, log)
            thread: threading.Thread | None = None
            try:
                up.start()
                thread = threading.Thread(target=drive.run, args=(group, live, stop), daemon=True)
                thread.start()
                up.wait(stop)
            except HilmeshError as exc:
                first = drive.failures.setdefault(group[0].name, [])
                first.append(Verdict("rig up", False, str(exc), "every node ready"))
            finally:
                stop.set()
                up.stop()
                drive.released.set()
                if thread is not None:
                    thread.join(ASK_S * 2)
    path = Path(live.recording) if live.recording else None
    if path is None or not path.exists():
        found = sorted(out.glob(f"{rig.name}-*.mcap"), key=lambda p: p.stat().st_mtime)
        path = found[-1] if found else None
    return path, drive.failures
