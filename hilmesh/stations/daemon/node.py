"""StationNode: one instrument on the mesh, with the lifecycle every node shares.

The step path runs in the Zenoh callback of `station/<name>/cmd` itself, under one lock:
decode, check k and t, clamp, driver exchange, publish the measurement; no hand-off to another
thread on the way. `run` is the idle loop: it answers info and ctl queries and runs the
command timeout, the instrument check and held-back events, under the same lock, so the
driver is used by one thread at a time.

Before anything is declared (or the instrument touched), the node asks the mesh whether a
station of its name is already alive on the rig; if so it reports itself as the intruder and
refuses to start. Every exit path ends with the instrument safe: `deactivate` makes it safe,
`close` closes the driver; a driver call still blocked EXIT_GRACE_S after the stop is
overridden (safe state from another thread, then the process ends).
"""

from __future__ import annotations

import contextlib
import os
import queue
import sys
import threading
from collections.abc import Callable
from typing import Any

import zenoh

from hilmesh.errors import HilmeshError
from hilmesh.mesh import presence
from hilmesh.mesh.codec import encode_obj
from hilmesh.mesh.events import CONGESTION, EventStream
from hilmesh.mesh.keys import Keys
from hilmesh.mesh.node import Node
from hilmesh.rig import Rig
from hilmesh.stations.daemon.core import StationCore
from hilmesh.stations.daemon.plan import Plan
from hilmesh.stations.daemon.plan import plan as make_plan
from hilmesh.stations.drivers import DriverError

POLL_S = 0.02
"""How often the idle loop looks at the stop flag, the command timeout and the check (s)."""
EXIT_GRACE_S = 3.0
"""After a stop, how long a driver call may block before the instrument is forced safe."""
MAX_QUERIES = 64
"""Queries waiting beyond this are answered at once with 'busy' (a flood must not pile up)."""

Answer = Callable[[], dict[str, Any]]


class StationNode(Node):
    """A station configured from the rig, no I/O: `StationNode(rig, "cycler")`, or from a plan
    already made, `StationNode(rig, plan(rig, "cycler", url))`. `arm`: start armed."""

    kind = "station"

    def __init__(
        self,
        rig: Rig,
        station: str | Plan,
        *,
        driver_url: str | None = None,
        arm: bool = False,
    ) -> None:
        p = station if isinstance(station, Plan) else make_plan(rig, station, driver_url)
        super().__init__(p.config.name)
        self.rig = rig
        self.plan = p
        self.keys = Keys(rig.name)
        self.arm_at_start = arm
        self.core: StationCore | None = None
        self._lock = threading.Lock()
        self._queries: queue.SimpleQueue[tuple[Answer, zenoh.Query]] = queue.SimpleQueue()
        self._serving = False  # commands and queries reach the core
        self._driver_open = False
        self._released = threading.Event()  # the instrument is safe for the last time
        self._final_errors: list[str] = []
        self.events = EventStream(self.name)
        self._meas_put: Callable[[bytes], Any] | None = None
        self._sink: list[bytes] | None = None  # a batch's measurements, while it is handled

    # -- lifecycle ------------------------------------------------------------------------------
    def on_activate(self, session: zenoh.Session) -> None:
        p, keys, name = self.plan, self.keys, self.name
        presence.claim(session, keys, name, f"station {name}")
        self._open_driver()
        try:
            d = self.decls
            meas_pub = d.publisher(keys.meas(name))
            self.events.start(d.publisher(keys.event(name), congestion_control=CONGESTION).put)
            self._meas_put = meas_pub.put
            self.core = StationCore(
                name=name,
                component=p.config.component,
                rating=p.rating,
                inputs=p.spec.inputs,
                outputs=p.spec.outputs,
                driver=p.driver,
                envelope=p.envelope,
                cmd_timeout=p.config.cmd_timeout,
                put_meas=self._put_meas,
                events=self.events,
                step=p.step,
                tunable=p.config.tunable,
            )
            self._serving = True
            d.subscriber(keys.event(name), presence.intruder_watch(name, self._on_intruder))
            d.queryable(keys.info(name), self._on_info)
            d.queryable(keys.station_ctl(name), self._on_ctl)
            d.subscriber(keys.cmd(name), self._on_cmd)
            if self.arm_at_start:
                with self._lock:
                    self.core.arm()
            d.token(keys.alive(name))  # last: whoever sees it may query and command at once
        except BaseException:
            with self._lock:
                self._serving = False
                self._final_errors = self._safe_and_close()
            raise

    def run(self, stop: threading.Event) -> None:
        """Answer queries and run the timeouts and checks until `stop` is set."""
        threading.Thread(
            target=self._exit_guard, args=(stop,), name=f"{self.name}-exit-guard", daemon=True
        ).start()
        core = self.core
        if core is None:
            raise HilmeshError(f"station {self.name}: run() before activate()")
        get = self._queries.get
        lock = self._lock
        pending: tuple[Answer, zenoh.Query] | None = None
        while not stop.is_set():
            if pending is None:
                with contextlib.suppress(queue.Empty):
                    pending = get(timeout=POLL_S)
            if not lock.acquire(timeout=POLL_S):
                continue  # a driver call is in progress (the exit guard watches for a block)
            try:
                body = pending[0]() if pending is not None else None
                core.tick()
            except Exception as exc:  # a bug must not end the station; report and carry on
                body = {"ok": False, "state": core.state.value, "error": f"station error: {exc}"}
                self._internal_error("idle loop", exc)
            finally:
                lock.release()
            if pending is not None:
                _reply(pending[1], body or {})
                pending = None

    def on_deactivate(self) -> None:
        if not self._lock.acquire(timeout=EXIT_GRACE_S):
            self._force_exit()
        try:
            self._serving = False
            if self._driver_open:
                core = self.core
                self._final_errors = (
                    core.final_safe() if core is not None else _guard(self.plan.driver.safe)
                )
        finally:
            self._lock.release()
        self._released.set()
        self._drain("station stopping")

    def on_close(self) -> list[str]:
        if not self._lock.acquire(timeout=EXIT_GRACE_S):
            self._force_exit()
        try:
            errors = self._final_errors
            if self._driver_open:
                errors = errors + _guard(self.plan.driver.close)
                self._driver_open = False
        finally:
            self._lock.release()
        self._released.set()
        self._drain("station stopped")
        core = self.core
        counters = dict(core.counters) if core is not None else {}
        if core is not None:
            self.events.emit("stopped", state=core.state.value, counters=counters)
        self.events.close()  # the last events out before the publisher is undeclared
        if errors:
            self.exit_status = 1
            self.error = "; ".join(errors)
        elif core is not None:
            text = " ".join(f"{k}={v}" for k, v in counters.items())
            self.log(f"hilmesh station {self.name}: stopped (driver safe and closed; {text})")
        return errors

    def ready_line(self) -> str:
        state = self.core.state.value if self.core is not None else "closed"
        return f"hilmesh station {self.name}: ready (driver {self.plan.driver_url}, state {state})"

    def summary(self) -> dict[str, Any]:
        core = self.core
        if core is None:
            return {"station": self.name, "state": None}
        return {
            "station": self.name,
            "state": core.state.value,
            "fault": core.fault,
            "step": core.step,
            "counters": dict(core.counters),
        }

    # -- callbacks ------------------------------------------------------------------------------
    def _on_cmd(self, sample: zenoh.Sample) -> None:
        self.command(sample.payload.to_bytes())

    def command(self, payload: bytes, sink: list[bytes] | None = None) -> None:
        """One command, as from `station/<name>/cmd`; with `sink`, the measurement is appended
        to it instead of being published (a batch of the process's stations answers as one)."""
        with self._lock:
            core = self.core
            if not self._serving or core is None:
                return
            self._sink = sink
            try:
                core.on_cmd(payload)
            except Exception as exc:  # a bug on the step path: the instrument goes safe
                self._internal_error("command", exc)
            finally:
                self._sink = None

    def _put_meas(self, payload: bytes) -> None:
        sink = self._sink
        if sink is not None:
            sink.append(payload)
        elif self._meas_put is not None:
            self._meas_put(payload)

    def _on_info(self, query: zenoh.Query) -> None:
        self._enqueue(self._info, query)

    def _on_ctl(self, query: zenoh.Query) -> None:
        payload = query.payload
        data = payload.to_bytes() if payload is not None else b""
        self._enqueue(lambda: self._ctl(data), query)

    def _on_intruder(self, event: dict[str, Any]) -> None:
        with self._lock:
            core = self.core
            if not self._serving or core is None:
                return
            now = core.intruder(event)
        if now:
            pid, host = event.get("pid"), event.get("host")
            self.log(
                f"hilmesh station {self.name}: another station {self.name} tried to start "
                f"(pid {pid!r:.20} on host {host!r:.70}) and was refused"
            )

    def _enqueue(self, answer: Answer, query: zenoh.Query) -> None:
        if not self._serving or self._queries.qsize() >= MAX_QUERIES:
            _reply(query, {"ok": False, "state": None, "error": "station busy or stopping"})
            return
        self._queries.put((answer, query))

    def _info(self) -> dict[str, Any]:
        assert self.core is not None
        return self.core.info(self.plan.driver_url)

    def _ctl(self, data: bytes) -> dict[str, Any]:
        assert self.core is not None
        return self.core.ctl(data)

    # -- internals ------------------------------------------------------------------------------
    def _open_driver(self) -> None:
        p = self.plan
        try:
            p.driver.open()
        except Exception as exc:  # an instrument that cannot be opened is a clear one-line stop
            _guard(p.driver.close)
            what = str(exc) if isinstance(exc, DriverError) else f"{type(exc).__name__}: {exc}"
            raise HilmeshError(f"station {self.name}: cannot open {p.driver_url}: {what}") from None
        self._driver_open = True

    def _safe_and_close(self) -> list[str]:
        if not self._driver_open:
            return []
        self._driver_open = False
        return _guard(self.plan.driver.safe) + _guard(self.plan.driver.close)

    def _drain(self, why: str) -> None:
        while True:
            try:
                _, query = self._queries.get_nowait()
            except queue.Empty:
                return
            _reply(query, {"ok": False, "state": None, "error": why})

    def _internal_error(self, where: str, exc: Exception) -> None:
        """Called with the lock held: latch a fault (instrument safe) and say so, once."""
        core = self.core
        text = f"{type(exc).__name__}: {exc}"
        self.log(f"hilmesh station {self.name}: internal error in the {where} path: {text}")
        if core is not None:
            try:
                core.latch(f"station error in the {where} path: {text}", None)
            except Exception:  # the latch itself failed: the driver's safe state, directly
                _guard(self.plan.driver.safe)

    def _exit_guard(self, stop: threading.Event) -> None:
        """After a stop, if a driver call holds the lock EXIT_GRACE_S, make the instrument safe
        anyway: a last resort for a driver whose own timeouts failed."""
        stop.wait()
        while not self._released.is_set():
            if self._lock.acquire(timeout=EXIT_GRACE_S):
                self._lock.release()
                self._released.wait(0.05)
            elif not self._released.is_set():
                self._force_exit()

    def _force_exit(self) -> None:
        print(
            f"hilmesh station {self.name}: driver blocked {EXIT_GRACE_S:g} s after stop; "
            "forcing safe state and exit",
            file=sys.stderr,
            flush=True,
        )
        for line in _guard(self.plan.driver.safe):
            print(f"hilmesh station {self.name}: {line}", file=sys.stderr, flush=True)
        os._exit(1)


def _reply(query: zenoh.Query, body: dict[str, Any]) -> None:
    try:
        query.reply(query.key_expr, encode_obj(body))
    except Exception as exc:  # the asker may be gone, or the body not encodable
        print(f"station: reply failed: {exc}", file=sys.stderr, flush=True)
    finally:
        with contextlib.suppress(Exception):  # already dropped
            query.drop()


def _guard(step: Callable[[], Any]) -> list[str]:
    try:
        step()
    except Exception as exc:  # exit paths try every step
        return [f"{getattr(step, '__name__', 'step')}(): {type(exc).__name__}: {exc}"]
    return []
