"""A scenario on a live rig: bring it up as `hilmesh up` does, drive the steps from a client
session, bring it down in order, and hand back the recording.

Conditions read the latest value of each signal from subscriptions to its keys; sim time is the
latest step's `t`. Every step is marked (`ctl mark`) before its verb, so the checks find its
window in the recording. A condition that never comes true ends the run safely (the stations go
to their safe state as at any end of a run) and keeps the recording.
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
from hilmesh.scenario.file import Scenario, Step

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


def _wait(live: _Live, step: Step, stop: threading.Event) -> str | None:
    """Until the step is due; why not, when it never came (None: it is due)."""
    deadline = time.monotonic() + step.timeout
    with live.changed:
        while not stop.is_set():
            if step.at is not None and live.t >= step.at - 1e-9:
                return None
            if step.when is not None and bool(step.when.eval(live.env)):
                return None
            if step.when is not None and time.monotonic() > deadline:
                return f"condition {step.when_text!r} not true within {step.timeout:g} s"
            live.changed.wait(0.1)
    return "the run ended first"


def _drive(
    scenario: Scenario,
    live: _Live,
    session: Any,
    rig: Rig,
    stop: threading.Event,
    failures: list[Verdict],
    log: Log,
) -> None:
    from hilmesh.mesh.keys import Keys
    from hilmesh.view.ask import NoAnswer, ask

    key = Keys(rig.name).ctl()
    for step in scenario.steps:
        why = _wait(live, step, stop)
        if why is not None:
            failures.append(Verdict(step.label, False, f"never ran: {why}", "-"))
            log(f"hilmesh test: {step.label}: {why}; stopping the rig")
            stop.set()
            return
        log(f"hilmesh test: t={live.t:.2f} s {step.label}")
        req: dict[str, Any] = {"op": "mark", "text": step.label}
        try:
            ask(session, key, req, ASK_S)
            if step.do:
                to, act = actions.request(rig, step.do)
                reply = ask(session, to, act, ASK_S)
                if not reply.get("ok"):
                    failures.append(Verdict(step.label, False, str(reply.get("error")), "ok"))
        except NoAnswer as exc:
            failures.append(Verdict(step.label, False, f"the coordinator: {exc}", "an answer"))


def run_live(
    scenario: Scenario, rig: Rig, out: Path, log: Log
) -> tuple[Path | None, list[Verdict]]:
    """Run the scenario on a fresh rig with a router of its own; the recording and the
    verdicts of the run itself (steps that never ran, verbs refused)."""
    from hilmesh.launch import Launcher
    from hilmesh.mesh.config import resolve_port_zero, session_config
    from hilmesh.mesh.keys import Keys
    from hilmesh.mesh.session import open_session, stop_on_signals
    from hilmesh.up import Up

    endpoint = resolve_port_zero("tcp/127.0.0.1:0")
    live, failures = _Live(), []  # type: ignore[var-annotated]
    prefix = f"hil/{rig.name}/"
    with stop_on_signals() as stop, open_session(session_config("router", listen=[endpoint])) as s:
        s.declare_subscriber(f"{prefix}sim/*/*", live.on_sample(prefix))
        s.declare_subscriber(f"{prefix}station/*/*", live.on_sample(prefix))
        s.declare_subscriber(Keys(rig.name).events(), live.on_event)
        with Launcher(out / "logs", forward=log) as launcher:
            up = Up(rig, endpoint, launcher, out, log, None, None, stop)
            driver: threading.Thread | None = None
            try:
                up.start()
                driver = threading.Thread(
                    target=_drive, args=(scenario, live, s, rig, stop, failures, log), daemon=True
                )
                driver.start()
                up.wait(stop)
            except HilmeshError as exc:
                failures.append(Verdict("rig up", False, str(exc), "every node ready"))
            finally:
                stop.set()
                up.stop()
                if driver is not None:
                    driver.join(ASK_S * 2)
    path = Path(live.recording) if live.recording else None
    if path is None or not path.exists():
        found = sorted(out.glob(f"{rig.name}-*.mcap"), key=lambda p: p.stat().st_mtime)
        path = found[-1] if found else None
    return path, failures
