"""What `hilmesh up` prints while a rig runs: one readable line per event, whole lines only.

Events arrive as maps (`{"kind", "source", "k", ...}`); a small formatter per kind says what
happened in words (`battery: online at k=0 (station cycler), shadow SOC 0.6`), every other kind
falls back to `key=value` pairs. Lines come from several threads (Zenoh callbacks, the readers
of each child's output, the main thread): `Lines` writes each in one call under one lock, so two
never glue together.
"""

from __future__ import annotations

import sys
import threading
from collections.abc import Callable, Mapping
from typing import IO, Any

SHOWN = (
    "online",
    "fault",
    "fault_latched",
    "fault_cleared",
    "transfer",
    "station_lost",
    "station_seen",
    "reset",
    "arm_refused",
    "auto_return_failed",
    "mesh_lost",
    "mesh_back",
    "outage",
    "intruder_seen",
    "shadow_aligned",
    "overrun",
)
"""The event kinds `up` prints as they come (progress is shown apart, every 2 s)."""
_HIDDEN = {"kind", "wall", "source", "k", "binding"}


class Lines:
    """Writes whole lines to a stream from any thread."""

    def __init__(self, stream: IO[str] | None = None) -> None:
        self._stream = stream
        self._lock = threading.Lock()

    def __call__(self, line: str) -> None:
        stream = self._stream or sys.stderr
        with self._lock:
            stream.write(line + "\n")
            stream.flush()


def number(value: float) -> str:
    """A float with sensible precision: 4 significant digits, no trailing noise."""
    if value == 0:
        return "0"
    return f"{value:.4g}"


def value(v: Any) -> str:
    """A field's value in words: floats rounded, maps as `key value` lists, lists joined."""
    if isinstance(v, bool) or v is None:
        return str(v).lower()
    if isinstance(v, float):
        return number(v)
    if isinstance(v, Mapping):
        return ", ".join(f"{k} {value(x)}" for k, x in v.items()) or "none"
    if isinstance(v, list | tuple):
        return ", ".join(value(x) for x in v) or "none"
    return str(v)


def pairs(ev: Mapping[str, Any], skip: set[str] | None = None) -> str:
    """The generic `key=value` rest of an event."""
    hidden = _HIDDEN | (skip or set())
    return " ".join(f"{k}={value(v)}" for k, v in ev.items() if k not in hidden)


def _at(ev: Mapping[str, Any]) -> str:
    return f" at k={ev['k']}" if ev.get("k") is not None else ""


def _online(ev: Mapping[str, Any]) -> str:
    shadow = {
        k: v for k, v in (ev.get("shadow") or {}).items() if not (k.endswith("_clamped") and not v)
    }
    offset = _offset(ev)
    line = f"online{_at(ev)} (station {ev.get('station')})"
    if shadow:
        line += f", shadow {value(shadow)}"
    return line + (f", offset {offset}" if offset else "")


def _fault(ev: Mapping[str, Any]) -> str:
    said = [f"station {ev['station']}"] if ev.get("station") and ev.get("binding") else []
    said += [str(ev["fault_kind"])] if ev.get("fault_kind") else []  # communication | latched
    where = f" ({', '.join(said)})" if said else ""
    return f"{ev['kind'].replace('_', ' ')}{_at(ev)}{where}: {ev.get('reason')}"


def _cleared(ev: Mapping[str, Any]) -> str:
    held = ev.get("held_s")
    after = f" answered for {value(held)} s" if isinstance(held, float | int) else ""
    return f"fault cleared{_at(ev)} (station {ev.get('station')}{after}): {ev.get('reason')}"


def _offset(ev: Mapping[str, Any]) -> str:
    """The hardware - model offsets of a transfer, signed: `V +0.12`."""
    return ", ".join(
        f"{k} {v:+.3g}" if isinstance(v, float | int) else f"{k} {v}"
        for k, v in (ev.get("offset") or {}).items()
    )


def _transfer(ev: Mapping[str, Any]) -> str:
    offset = _offset(ev)
    line = f"on the {ev.get('to')}{_at(ev)} ({ev.get('reason')})"
    return line + (f", offset {offset}" if offset else "")


def _mesh(ev: Mapping[str, Any]) -> str:
    rest = pairs(ev)
    return f"{ev['kind'].replace('_', ' ')}{_at(ev)}" + (f": {rest}" if rest else "")


FORMATS: dict[str, Callable[[Mapping[str, Any]], str]] = {
    "online": _online,
    "fault": _fault,
    "fault_latched": _fault,
    "fault_cleared": _cleared,
    "arm_refused": _fault,
    "auto_return_failed": _fault,
    "transfer": _transfer,
    "station_lost": lambda ev: f"station {ev.get('station')} lost: on the model",
    "station_seen": lambda ev: f"station {ev.get('station')} back (reset, then online, to use it)",
    "mesh_lost": _mesh,
    "mesh_back": _mesh,
}


def format_event(ev: Mapping[str, Any]) -> str:
    """One line for one event: who (the binding, else the source), then what."""
    kind = str(ev.get("kind"))
    who = ev.get("binding") or ev.get("source") or "?"
    fmt = FORMATS.get(kind)
    if fmt is not None:
        return f"{who}: {fmt(ev)}"
    rest = pairs(ev)
    return f"{who}: {kind.replace('_', ' ')}{_at(ev)}" + (f" {rest}" if rest else "")


class Watch:
    """Follows a rig's events for `up`: prints them, keeps the faults and on-line steps.

    Once `ending` is set (the rig is stopping) only faults are still printed, so the lines of
    the stop come in their fixed order."""

    def __init__(self, rig: str, say: Callable[[str], None], progress_s: float = 2.0) -> None:
        self.rig = rig
        self.say = say
        self.progress_s = progress_s
        self.faults: dict[str, int] = {}
        self.online: dict[str, int] = {}
        self.ending = False
        self._lost: set[str] = set()
        self._shown = -progress_s
        self._late = 0  # late steps at the last progress line
        self._lock = threading.Lock()

    def event(self, ev: Mapping[str, Any], now: float) -> None:
        kind = ev.get("kind")
        binding = ev.get("binding")
        with self._lock:
            if kind == "fault" and isinstance(binding, str):
                self.faults[binding] = self.faults.get(binding, 0) + 1
            if kind == "online" and isinstance(binding, str) and isinstance(ev.get("k"), int):
                self.online.setdefault(binding, int(ev["k"]))
            if kind == "station_lost":
                self._lost.add(str(ev.get("station")))
            elif kind == "station_seen" and str(ev.get("station")) not in self._lost:
                return  # a station joining at the start: its ready line said it
            if kind == "progress":
                if self.ending or now - self._shown < self.progress_s:
                    return
                self._shown = now
        if kind == "progress":
            k, n = int(ev.get("k") or 0), max(1, int(ev.get("n") or 1))
            self.say(f"hilmesh up: {self.rig}: step {k} of {n} ({100 * k / n:.0f} %)")
            late, steps = ev.get("late"), ev.get("steps")
            if isinstance(late, int) and isinstance(steps, int) and late > self._late:
                self.say(
                    f"hilmesh up: {self.rig}: warning: {late - self._late} steps late since the "
                    f"last report ({late} of {steps}, {100 * late / max(1, steps):.2f} %, worst "
                    f"{value(ev.get('late_max_ms'))} ms past its deadline)"
                )
                self._late = late
        elif kind in SHOWN and (not self.ending or "fault" in str(kind)):
            self.say(f"hilmesh up: {self.rig}: {format_event(ev)}")
