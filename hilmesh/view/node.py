"""The Foxglove bridge of one rig as a node: a subscriber on the mesh, a WebSocket server.

The SDK's server listens on a private loopback port behind `front.Front`, which takes both
Foxglove subprotocol names on the view's port. Every message sits on Foxglove's timeline at
its prototype time (`schemas.sim_ns`); what has no step (status, events without k) at the
prototype time last seen, and carries its wall time in its own fields.

A watched key is subscribed with a Zenoh ring channel that keeps its latest sample in Rust, so
no Python runs per sample and the bridge cannot take the step path's time; the display thread
takes the latest sample of each key once a tick (`--rate`). Events, rare, come through a
callback into a bounded queue. One status thread asks the
coordinator and the stations once a period.
A node like every other (configure, activate, run, deactivate, close), so a rig's `[processes]`
may run it beside the coordinator (`host = [..., "view"]`) or `hilmesh view` on its own.
"""

from __future__ import annotations

import collections
import json
import os
import threading
import time
from collections.abc import Callable
from typing import Any

import zenoh

from hilmesh.display import eventlog, schemas
from hilmesh.mesh.codec import CodecError, decode, decode_obj
from hilmesh.mesh.keys import Keys
from hilmesh.mesh.node import Node
from hilmesh.rig import Rig
from hilmesh.view.ask import NoAnswer, ask, ask_many, elsewhere, rigs_seen
from hilmesh.view.channels import make_channels
from hilmesh.view.front import Front
from hilmesh.view.groupsub import GroupWatch
from hilmesh.view.sdk import SdkLog, ViewError, start_private_server
from hilmesh.view.services import make_services
from hilmesh.view.status import build_status
from hilmesh.view.throttle import Shown

DEFAULT_PORT = 8765
PORT_ENV = "HILMESH_VIEW_PORT"
"""Where the view listens when it is not told (`hilmesh up` runs it as one node of a rig)."""
EVENT_BACKLOG = 2048
"""Events waiting for the display beyond this are dropped (and counted)."""
ALL_RING = 1024
"""Samples kept per key between two display ticks when --rate 0 asks for every one."""

__all__ = ["DEFAULT_PORT", "PORT_ENV", "ViewError", "ViewNode"]


class ViewNode(Node):
    """Foxglove WebSocket server for one rig."""

    kind = "view"

    def __init__(
        self,
        rig: Rig,
        port: int | None = None,
        host: str = "127.0.0.1",
        rate: float = 30.0,
        status_period: float = 1.0,
        log: Callable[[str], None] | None = None,
    ) -> None:
        super().__init__("view")
        if log is not None:
            self.log = log
        if rate < 0:
            raise ViewError(f"--rate must be >= 0 (0: every message), got {rate:g}")
        if not status_period > 0:
            raise ViewError(f"status period must be > 0, got {status_period:g}")
        self.rig = rig
        self.port = _port(port)
        self.host = host
        self.rate = rate
        self.status_period = status_period
        self.keys = Keys(rig.name)
        self.shown = Shown()
        self._tick = 1.0 / rate if rate > 0 else 0.02
        self.counters = {"malformed": 0, "events": 0, "events_dropped": 0}
        self.counters.update(refused=0, calls=0, watched=0)
        self._events: collections.deque[bytes] = collections.deque()
        self._events_lock = threading.Lock()
        self._session: zenoh.Session | None = None
        self._server: Any = None
        self._front: Front | None = None
        self._sim_now = 0  # ns: the prototype time last seen, for what has no step
        self._ctx: Any = None
        self._channels: dict[str, Any] = {}  # topic -> foxglove Channel
        self._kinds: dict[str, tuple[str, str]] = {}  # key -> (key kind, binding or station)
        # Keys are subscribed only while a Foxglove client watches them: an unwatched key
        # costs the rig nothing (its publishers send it nowhere new).
        self._key_of: dict[str, str] = {}  # Foxglove topic -> the key it shows
        self._watching: dict[str, int] = {}  # key -> subscriptions of clients
        self._subs: dict[str, Any] = {}  # key -> Zenoh subscriber
        self._subs_lock = threading.Lock()
        self._batched: dict[str, tuple[str, str]] = {}  # station key -> (batch key, station)
        self._fox_log: SdkLog | None = None
        self.status: dict[str, Any] = {}
        self._told_absent = False

    # -- lifecycle ------------------------------------------------------------------------------
    def on_activate(self, session: zenoh.Session) -> None:
        """Start the WebSocket server and its front, advertise channels and services."""
        import foxglove

        self._session = session
        self._fox_log = SdkLog(self._note, self.counters).attach()
        # The context must outlive activate(): when it is collected, its channels vanish
        # from the server (clients see no `advertise`).
        self._ctx = ctx = foxglove.Context()
        self._make_channels(foxglove, ctx)
        services = make_services(
            self.rig.name, list(self.rig.bindings), self._call, self._note_operator
        )
        try:
            self._server = start_private_server(
                f"hilmesh {self.rig.name}", ctx, services, self._watch
            )
        except ViewError:
            self._detach_sdk_log()
            raise
        self._start_front()
        self.decls.subscriber(self.keys.events(), self._on_event)

    def _start_front(self) -> None:
        front = Front(self.host, self.port, int(self._server.port), self._note, self.counters)
        try:
            front.start()
        except OSError as exc:
            self._server.stop()
            self._server = None
            self._detach_sdk_log()
            if "in use" in str(exc):
                raise ViewError(
                    f"cannot listen on {self.host}:{self.port}: address already in use "
                    "(another `hilmesh view`? choose --port)"
                ) from None
            raise ViewError(f"cannot listen on {self.host}:{self.port}: {exc}") from None
        self._front = front

    def run(self, stop: threading.Event) -> None:
        """Display loop here, status loop on a thread, until `stop` is set."""
        status = threading.Thread(
            target=self._status_loop, args=(stop,), name="hilmesh-view-status", daemon=True
        )
        status.start()
        try:
            next_tick = time.monotonic()
            while not stop.wait(max(0.0, next_tick - time.monotonic())):
                next_tick = max(next_tick + self._tick, time.monotonic())
                self._show_frames()
                self._show_events()
        finally:
            status.join(timeout=self.status_period + 2.0)

    def _watch(self, topic: str, delta: int) -> None:
        """A client (un)subscribed `topic`: subscribe its key on the mesh, or let it go."""
        key = self._key_of.get(topic)
        session = self._session
        if key is None or session is None:
            return
        with self._subs_lock:
            n = self._watching.get(key, 0) + delta
            self._watching[key] = max(n, 0)
            try:
                if n > 0 and key not in self._subs:
                    ring: Any = zenoh.handlers.RingChannel(self._ring(key))
                    self._subs[key] = session.declare_subscriber(key, ring)
                    if key in self._batched:  # its station's process may batch its steps
                        batch_key, station = self._batched[key]
                        ring = zenoh.handlers.RingChannel(self._ring(key))
                        batch = session.declare_subscriber(batch_key, ring)
                        self._subs[key] = GroupWatch(self._subs[key], batch, station)
                elif n <= 0 and key in self._subs:
                    self._subs.pop(key).undeclare()
            except Exception as exc:  # a closing session: nothing to watch any more
                self._note(f"cannot (un)subscribe {key}: {exc}")
        self.counters["watched"] = len(self._subs)

    def on_close(self) -> list[str]:
        """Stop the front (its clients), the WebSocket server, then the subscribers."""
        errors = []
        if self._front is not None:
            try:
                self._front.stop()
            except Exception as exc:  # exit path
                errors.append(f"front.stop(): {exc}")
            self._front = None
        if self._server is not None:
            try:
                self._server.stop()
            except Exception as exc:  # exit path
                errors.append(f"server.stop(): {exc}")
            self._server = None
        with self._subs_lock:
            subs, self._subs = self._subs, {}
        for sub in subs.values():
            try:
                sub.undeclare()
            except Exception as exc:  # exit path
                errors.append(f"undeclare: {exc}")
        self._detach_sdk_log()
        return errors

    def summary(self) -> dict[str, Any]:
        return {**self.shown.counters(), **self.counters}

    @property
    def bound_port(self) -> int:
        return self._front.bound_port if self._front is not None else self.port

    def ready_line(self) -> str:
        return (
            f"hilmesh view: ready on ws://{self.host}:{self.bound_port} "
            f"({len(self._channels)} channels, rig {self.rig.name})"
        )

    # -- set-up ---------------------------------------------------------------------------------
    def _make_channels(self, foxglove: Any, ctx: Any) -> None:
        made = make_channels(foxglove, ctx, self.rig)
        self._channels, self._kinds = made.by_topic, made.kinds
        self._key_of, self._batched = made.key_of, made.batched

    def _detach_sdk_log(self) -> None:
        if self._fox_log is not None:
            self._fox_log.detach()
            self._fox_log = None

    # -- Zenoh: ring channels for steps (no Python per sample), a callback for events ----------
    def _ring(self, key: str) -> int:
        return 1 if self.rate > 0 else ALL_RING

    def _on_event(self, sample: zenoh.Sample) -> None:
        payload = sample.payload.to_bytes()
        with self._events_lock:
            if len(self._events) >= EVENT_BACKLOG:
                self.counters["events_dropped"] += 1
                return
            self._events.append(payload)

    # -- display ----------------------------------------------------------------------------------
    def _show_frames(self) -> None:
        """Once a tick: the latest sample of each watched key (every one with --rate 0), decoded
        and logged."""
        with self._subs_lock:
            subs = list(self._subs.items())
        for key, sub in subs:
            samples = []
            try:
                while (got := sub.try_recv()) is not None:
                    samples.append(got)
                    if self.rate > 0:
                        break  # a ring of one: the latest
            except Exception:  # undeclared meanwhile (the client went away)
                continue
            topic = schemas.topic(key)
            kind = self._kinds.get(key, ("", ""))[0]
            if kind == "stats":
                self._show_stats(topic, samples)
                continue
            msgs = []
            for sample in samples:
                try:
                    msgs.append(decode(sample.payload.to_bytes()))
                except CodecError:
                    self.counters["malformed"] += 1
            for msg in msgs:
                self.shown.show(key, msg.k)
                ns = schemas.sim_ns(kind, msg.k, msg.t, self.rig.step, self.rig.time_scaling)
                self._sim_now = ns
                self._log(topic, schemas.step_message(msg.k, msg.t, msg.signals, msg.source), ns)

    def _show_stats(self, topic: str, samples: list[Any]) -> None:
        """The sim host's blocks of step statistics, one message per step at its sim time, so
        TET and lateness plot against the run like any signal."""
        for sample in samples:
            try:
                block = decode_obj(sample.payload.to_bytes())
                rows = schemas.stats_rows(block)
            except (CodecError, ValueError, TypeError):
                self.counters["malformed"] += 1
                continue
            for row in rows:
                t = row["k"] * self.rig.step
                self._log(topic, row, schemas.sim_ns("stats", row["k"], t, self.rig.step, False))

    def _show_events(self) -> None:
        with self._events_lock:
            batch, self._events = self._events, collections.deque()
        topic = schemas.events_topic(self.rig.name)
        for payload in batch:
            try:
                event = decode_obj(payload)
            except CodecError:
                self.counters["malformed"] += 1
                continue
            self.counters["events"] += 1
            k = event.get("k")
            at = round(k * self.rig.step * 1e9) if type(k) is int and k >= 0 else self._sim_now
            self._log(topic, eventlog.placed(eventlog.event_to_log(event, time.time_ns()), at), at)

    def _log(self, topic: str, message: dict[str, Any], sim_ns: int | None = None) -> None:
        """Log `message` on `topic` at `sim_ns` on the timeline (the time last seen if None)."""
        ch = self._channels.get(topic)
        if ch is None or not ch.has_sinks():
            return
        at = self._sim_now if sim_ns is None else sim_ns
        try:
            ch.log(json.dumps(message, allow_nan=False, default=str).encode(), log_time=at)
        except (ValueError, TypeError, OverflowError):
            self.counters["malformed"] += 1

    def _note(self, line: str) -> None:
        self.log(f"hilmesh view: {line}")

    def _note_operator(self, line: str) -> None:
        self._note(line)
        event = {"kind": "operator", "source": "view", "wall": time.time(), "action": line}
        entry = eventlog.placed(eventlog.event_to_log(event, time.time_ns()), self._sim_now)
        self._log(schemas.events_topic(self.rig.name), entry)

    # -- status and control ---------------------------------------------------------------------
    def _status_loop(self, stop: threading.Event) -> None:
        while not stop.is_set():
            started = time.monotonic()
            try:
                self._poll_status()
            except Exception as exc:  # a bad reply must not end the status channel
                self._note(f"status: {type(exc).__name__}: {exc}")
            stop.wait(max(0.05, self.status_period - (time.monotonic() - started)))

    def _poll_status(self) -> None:
        session = self._session
        if session is None:
            return
        timeout = min(0.8, self.status_period)
        requests = {"": (self.keys.ctl(), {"op": "status"})}
        for name in self.rig.stations:
            requests[name] = (self.keys.info(name), {})
        replies = ask_many(session, requests, timeout)
        ctl = replies.pop("", None)
        view = {**self.shown.counters(), **self.counters}
        status = build_status(self.rig, ctl if ctl and ctl.get("ok") else None, replies, view)
        self.status = {**status, "wall": time.time()}
        ks = [b["k"] for b in status["bindings"].values() if b["k"] >= 0]
        if ks:  # the run's step, also when no client watches a step key
            self._sim_now = round(max(ks) * self.rig.step * 1e9)
        self._log(schemas.status_topic(self.rig.name), self.status)
        answered = bool(ctl) or any(replies.values())
        if not answered and not self._told_absent:  # once, until the rig answers again
            self._told_absent = True
            where = elsewhere(self.rig.name, rigs_seen(session))
            self._note(f"no answer from rig {self.rig.name}: {where}")
        elif answered and self._told_absent:
            self._told_absent = False
            self._note(f"rig {self.rig.name} answers")

    def _call(self, req: dict[str, Any]) -> dict[str, Any]:
        session = self._session
        if session is None:
            raise ViewError("the view is not active")
        self.counters["calls"] += 1
        try:
            return ask(session, self.keys.ctl(), req, timeout=3.0)
        except NoAnswer as exc:
            raise ViewError(f"coordinator: {exc}") from None


def _port(port: int | None) -> int:
    if port is not None:
        return port
    text = os.environ.get(PORT_ENV, "")
    if not text:
        return DEFAULT_PORT
    if not text.isdigit() or not 0 <= int(text) <= 65535:
        raise ViewError(f"${PORT_ENV} must be a port 0..65535, got {text!r}")
    return int(text)
