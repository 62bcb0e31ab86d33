"""The station's step path and lifecycle, without the mesh: payload in, measurement out.

Lifecycle (explicit, like a ros2_control hardware component; one table of transitions):
- `standby`: driver open and in its safe state; commands are decoded, counted and ignored;
- `armed`: commands are checked, clamped to the envelope and go to the driver, each answered
  by a measurement carrying the same k; once commands flow, a gap longer than `cmd_timeout`
  puts the driver in its safe state and the station back in standby (armed before the first
  command, the driver still holds its safe setpoints, so waiting for a sim host is no hazard);
- `fault`: latched by a driver error, a failed instrument check (`LinkDown`) or a measurement
  outside the envelope; the driver is put in its safe state and only `reset` leaves it (to
  standby), after closing and re-opening the driver so an instrument back on its URL is used.

Everything that arrives is checked before the driver sees it: a payload that does not decode,
names an unknown signal or carries a non-finite value is counted and reported as a
"malformed" event; a k that does not advance or a t off the station's own clock is counted
and reported as "k_refused" / "t_refused" (hilmesh.stations.daemon.stream). While no commands flow
the instrument is checked at least every CHECK_S, so an unplugged instrument is a fault within
a second, not at the next arm. The caller serialises every call (one lock), so the driver is
used by one thread at a time.
"""

from __future__ import annotations

import contextlib
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from hilmesh.errors import HilmeshError
from hilmesh.mesh.codec import CodecError, Message, decode, encode
from hilmesh.mesh.events import EventStream
from hilmesh.realtime import steptrace
from hilmesh.similitude.spec import Rating
from hilmesh.stations.daemon import ctl, tunables
from hilmesh.stations.daemon.faults import FAULT_COUNTERS, FaultTable, signal_units
from hilmesh.stations.daemon.limits import (
    CommandLimiter,
    Envelope,
    clamp_detail,
    first_non_finite,
    outside,
)
from hilmesh.stations.daemon.state import ARMED, FAULT, STANDBY, TRANSITIONS, StationState
from hilmesh.stations.daemon.stream import MAX_GAP, CommandStream, Refused
from hilmesh.stations.drivers import Driver, DriverError

__all__ = ["ARMED", "FAULT", "STANDBY", "StationCore", "StationState"]

PAUSE_S = 0.2
"""No command for this long (station clock) and the stream is paused: see CommandStream."""
CHECK_S = 0.5
"""The instrument is talked to at least this often: commands, or `check()` while idle (s)."""

COUNTERS = (
    "commands",
    "applied",
    "clamped",
    "malformed",
    "ignored",
    "k_refused",
    "t_refused",
    "faults",
    "cmd_timeouts",
    "checks",
    "reopens",
    "intruders",
)


@dataclass(frozen=True)
class Loaded:
    """The envelope and command timeout the station started with, from the rig."""

    envelope: Envelope
    cmd_timeout: float


class StationCore:
    """One station's state machine, counters and step path around one opened Driver.

    `step` is the station's hardware step dt_H (s): the rig's step, times the time factor of
    the binding that uses the station when the rig scales time.
    """

    def __init__(
        self,
        name: str,
        component: str,
        rating: Rating,
        inputs: Sequence[str],
        outputs: Sequence[str],
        driver: Driver,
        envelope: Envelope,
        cmd_timeout: float,
        put_meas: Callable[[bytes], None],
        events: EventStream,
        *,
        step: float,
        max_gap: int = MAX_GAP,
        clock: Callable[[], float] = time.monotonic,
        tunable: Sequence[str] = (),
    ) -> None:
        self.name = name
        self.component = component
        self.rating = rating
        self.inputs = tuple(inputs)
        self.outputs = tuple(outputs)
        self.driver = driver
        self.envelope = envelope
        self.cmd_timeout = cmd_timeout
        self.loaded = Loaded(envelope, cmd_timeout)  # what a tunable may never go beyond
        self.tunable = tuple(tunable)
        self.step = step
        self._put_meas = put_meas
        self._clock = clock
        self._allowed = frozenset(self.inputs)
        self._limiter = CommandLimiter(envelope)
        self._limiter.reset(dict.fromkeys(self.inputs, 0.0))
        self.stream = CommandStream(step, max_gap)
        self.events = events  # its thread puts them; a flood of one kind is rate-limited
        events.on_error = self._event_lost
        self.state = STANDBY
        self.fault: str | None = None
        self.counters: dict[str, int] = dict.fromkeys((*COUNTERS, *FAULT_COUNTERS), 0)
        self._last_cmd: float | None = None  # station time of the last command applied since arm
        self._last_io = clock()  # station time the instrument was last talked to
        self.faults = FaultTable(driver, signal_units(component), self.outputs, self._event)
        self._trace = steptrace.tracer()
        self._points = tuple(
            self._trace.point(f"station.{name}.{p}") for p in ("cmd", "driver", "sent")
        )

    # -- step path ------------------------------------------------------------------------------
    def on_cmd(self, payload: bytes) -> None:
        """Handle one command payload: decode, check k and t, clamp, exchange, publish."""
        counters = self.counters
        counters["commands"] += 1
        trace = self._trace
        arrived = trace.now()
        try:
            msg = decode(payload, signals=self._allowed)
        except CodecError as exc:
            counters["malformed"] += 1
            self._limited("malformed", None, error=str(exc), bytes=len(payload))
            return
        if self.state != ARMED:
            counters["ignored"] += 1
            return
        now = self._clock()
        if self.faults.cut_off(now, self._put_meas, counters):  # held answers out; cut: no I/O
            return
        last = self._last_cmd
        if last is not None and now - last >= PAUSE_S:
            self.stream.pause()
        verdict = self.stream.admit(msg.k, msg.t)
        if isinstance(verdict, Refused):
            self._refuse(msg, verdict)
            return
        self._last_cmd = now
        setpoints, clamps = self._limiter(msg.signals, verdict.elapsed)
        if clamps:
            counters["clamped"] += 1
            self._limited("clamp", msg.k, signals=clamp_detail(clamps, self.envelope))
        trace.mark(msg.k, self._points[0], arrived)
        trace.mark(msg.k, self._points[1])
        try:
            measured = self.driver.exchange(setpoints, verdict.t)
        except Exception as exc:  # any driver failure latches a fault, whatever its type
            self.latch(f"driver: {type(exc).__name__}: {exc}", msg.k)
            return
        self._last_io = now
        try:
            broken = first_non_finite(measured)
        except (TypeError, AttributeError) as exc:
            broken = (f"{exc}", math.nan)
        if broken is not None:
            self.latch(f"driver measured {broken[0]} = {broken[1]!r}", msg.k)
            return
        faults = self.faults  # inserted faults act on what is published (dropped: delay inf)
        shown, delay = faults.corrupt(measured, now, msg.k) if faults.active else (measured, 0.0)
        try:
            payload = encode(Message(msg.k, msg.t, shown, self.name))
        except CodecError as exc:
            self.latch(f"driver measurement not encodable: {exc}", msg.k)
            return
        trace.mark(msg.k, self._points[2])
        if delay:
            faults.hold(now + delay, payload, counters)
        else:
            self._put_meas(payload)
        counters["applied"] += 1
        bad = outside(measured, self.envelope.limits, self.outputs, also=shown)
        if bad is not None:
            sig, value, window = bad
            where = f"outside [{window[0]:g}, {window[1]:g}]" if window else "not finite"
            self.latch(f"measured {sig} = {value:.6g} {where}", msg.k)

    def tick(self) -> None:
        """Time-driven work between commands: command timeout, instrument check, held events."""
        now = self._clock()
        last = self._last_cmd
        if self.state == ARMED and last is not None and now - last > self.cmd_timeout:
            self.counters["cmd_timeouts"] += 1
            error = self._to_safe()
            self._to(STANDBY)
            self._event(
                "cmd_timeout", None, after_s=round(now - last, 6), cmd_timeout=self.cmd_timeout
            )
            if error:
                self.latch(f"safe() failed after the command timeout: {error}", None)
        if self.state != FAULT and now - self._last_io >= CHECK_S:
            self._check(now)
        self.faults.tick(now, self._put_meas)
        self.events.flush()

    # -- lifecycle ------------------------------------------------------------------------------
    def arm(self) -> dict[str, Any]:
        if self.state == FAULT:
            return self.reply(False, "fault latched; reset first")
        self.stream.restart()  # a new run may start k from 0; the instrument holds its setpoint
        if self.state == STANDBY:
            self._last_cmd = None  # the timeout watches a command stream, once it has started
            self._to(ARMED)
            self._event("armed", None)
        return self.reply(True)

    def safe(self, why: str = "ctl safe") -> dict[str, Any]:
        error = self._to_safe()
        if self.state == ARMED:
            self._to(STANDBY)
            self._event("standby", None, why=why)
        if error:
            self.latch(f"safe() failed: {error}", None)
            return self.reply(False, self.fault)
        return self.reply(True)

    def reset(self) -> dict[str, Any]:
        """Leave a latched fault: close the driver, clear the instrument's own latch, open it
        again, then standby; else nothing."""
        if self.state != FAULT:
            return self.reply(True)
        error = self._reopen()
        if error:
            self._event("reset_failed", None, error=error, fault=self.fault)
            return self.reply(False, f"re-open failed, fault stays latched: {error}")
        cleared, self.fault = self.fault, None
        self._to(STANDBY)
        self._event("reset", None, cleared=cleared, reopened=True)
        return self.reply(True)

    def latch(self, reason: str, k: int | None, **detail: Any) -> None:
        """Latch a fault: safe state now, no more commands until reset."""
        error = self._to_safe()
        if error:
            reason += f"; safe() failed too: {error}"
        if self.state != FAULT:
            self._to(FAULT)
            self.fault = reason
            self.counters["faults"] += 1
            self._event("fault", k, reason=reason, **detail)

    def ctl(self, payload: object) -> dict[str, Any]:
        """Answer a ctl query payload (hilmesh.stations.daemon.ctl)."""
        return ctl.answer(self, payload)

    # -- what the ctl verbs and the tunables use ------------------------------------------------
    def now(self) -> float:
        return self._clock()

    def tunable_units(self) -> dict[str, str]:
        """The tunables this station declares -> their unit."""
        known = tunables.catalogue(signal_units(self.component), self.inputs)
        return {n: known[n] for n in self.tunable if n in known}

    def set_envelope(self, envelope: Envelope) -> None:
        """A tuned envelope, in force from the next command and measurement."""
        self.envelope = envelope
        self._limiter.envelope = envelope

    def info(self, driver_url: str) -> dict[str, Any]:
        try:
            driver_info = dict(self.driver.info())
        except Exception as exc:  # info is diagnostics; it must not take the station down
            driver_info = {"error": f"{type(exc).__name__}: {exc}"}
        r = self.rating
        return {
            "name": self.name,
            "component": self.component,
            "rating": {
                "name": r.name,
                "component": r.component,
                "source": r.source,
                "values": {k: float(v) for k, v in r.values.items()},
            },
            **self.envelope.to_dict(),
            "inputs": list(self.inputs),
            "outputs": list(self.outputs),
            "cmd_timeout": self.cmd_timeout,
            "step": self.step,
            "max_gap": self.stream.max_gap,
            "driver": driver_url,
            "driver_info": driver_info,
            "state": self.state.value,
            "fault": self.fault,
            "counters": dict(self.counters),
            **self.faults.summary(),
        }

    def intruder(self, event: Mapping[str, Any]) -> bool:
        """Another station of this name tried to start (its `intruder` event); reported as an
        `intruder_seen` event, rate-limited. True when reported now (the caller logs a line)."""
        self.counters["intruders"] += 1
        pid, host = event.get("pid"), event.get("host")
        return self.events.limited(
            "intruder_seen",
            None,
            state=self.state.value,
            pid=pid if type(pid) is int else None,
            host=host[:64] if type(host) is str else None,
        )

    def final_safe(self) -> list[str]:
        """Safe state at the end of the station's life (before the driver is closed)."""
        error = self._to_safe()
        return [f"safe(): {error}"] if error else []

    # -- internals ------------------------------------------------------------------------------
    def _to(self, new: StationState) -> None:
        if new not in TRANSITIONS[self.state]:
            raise HilmeshError(f"station {self.name}: cannot go from {self.state} to {new}")
        self.state = new

    def _check(self, now: float) -> None:
        self._last_io = now
        self.counters["checks"] += 1
        try:
            self.driver.check()
        except DriverError as exc:
            self.latch(f"LinkDown: {exc}", None, cause="LinkDown")
        except Exception as exc:  # a driver bug is a fault too, never a dead station
            self.latch(f"driver check: {type(exc).__name__}: {exc}", None, cause="check")

    def _reopen(self) -> str | None:
        """An operator's reset: close the driver, clear the instrument's own latched
        protection (which `open()` would refuse), open it again."""
        self.counters["reopens"] += 1
        with contextlib.suppress(Exception):  # a dead link may not close; opening is what counts
            self.driver.close()
        try:
            self.driver.reset_fault()
            self.driver.open()
        except Exception as exc:  # reported to the operator; the fault stays latched
            what = str(exc) if isinstance(exc, DriverError) else f"{type(exc).__name__}: {exc}"
            return f"{self.driver.url or 'driver'}: {what}"
        self._last_io = self._clock()
        return self._to_safe()

    def _to_safe(self) -> str | None:
        self._limiter.reset(dict.fromkeys(self.inputs, 0.0))
        self.stream.restart()
        try:
            self.driver.safe()
        except Exception as exc:  # reported by the caller; the station keeps running
            return f"{type(exc).__name__}: {exc}"
        return None

    def _refuse(self, msg: Message, verdict: Refused) -> None:
        kind = f"{verdict.what}_refused"
        self.counters[kind] += 1
        self._limited(kind, msg.k, reason=verdict.reason, t=msg.t, last_k=self.stream.last_k)

    def reply(self, ok: bool, error: str | None = None) -> dict[str, Any]:
        reply: dict[str, Any] = {"ok": ok, "state": self.state.value, "fault": self.fault}
        if error is not None:
            reply["error"] = error
        return reply

    def _event(self, kind: str, k: int | None, **detail: Any) -> None:
        self.events.emit(kind, k, state=self.state.value, **detail)

    def _limited(self, kind: str, k: int | None, **detail: Any) -> None:
        self.events.limited(kind, k, state=self.state.value, **detail)

    def _event_lost(self) -> None:
        """Events are reports; one lost (never encodable, or its put failed) is counted."""
        self.counters["event_errors"] = self.counters.get("event_errors", 0) + 1
