"""Fault insertion at the station, between the driver and the mesh: a test of what the rest of
the rig does when a sensor lies, an answer is lost or late, or the link is cut, with any
instrument (a real one included), because the driver is left as it is.

The station's kinds, each on one measured signal unless said otherwise:

    offset  value     the measurement reads `value` more (the signal's unit)
    drift   rate      it reads `rate` x (time since insertion) more (the signal's unit per s)
    noise   std seed  gaussian noise of `std`, repeatable from `seed` and the step k
    stuck   value     it reads `value` for ever (default: the first value after insertion)
    drop    share     that share of the answers is never published (1: every one), spread evenly
    delay   by        every answer is published `by` seconds late (station clock)
    link              the link is cut: no command reaches the driver, no answer leaves

A driver may declare physical faults of its own (an emulator's open circuit, a cell short, a
stalled dyno: `Driver.fault_kinds`); the station passes those on and refuses any other kind
with one line naming the ones it takes. Nothing here weakens the limits: the station checks
both the true and the published measurement against its envelope, and the coordinator checks
what it receives. `corrupt` is pure: (active faults, measurement, now, k) -> what to publish.
"""

from __future__ import annotations

import math
import random
from collections import deque
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

from hilmesh.errors import HilmeshError

SIGNAL = "@"
"""A parameter's unit written as "@" is the unit of the fault's signal ("@/s": per second)."""

STATION_KINDS: dict[str, dict[str, str]] = {
    "offset": {"signal": "", "value": SIGNAL},
    "drift": {"signal": "", "rate": f"{SIGNAL}/s"},
    "noise": {"signal": "", "std": SIGNAL, "seed": "1"},
    "stuck": {"signal": "", "value": SIGNAL},
    "drop": {"share": "1"},
    "delay": {"by": "s"},
    "link": {},
}
"""Kind -> parameter -> unit, for the kinds the station inserts itself; a `signal` entry says
the kind acts on one signal (named by `signal=`, or the component's only output)."""
DEFAULTS: dict[str, dict[str, float]] = {"noise": {"seed": 0.0}, "drop": {"share": 1.0}}
MAX_DELAY_S = 10.0
FAULT_COUNTERS = ("dropped", "delayed", "cut")
"""The station's counters of what its faults did: answers dropped, answers delayed, commands
lost to a cut link."""
MAX_HELD = 10_000
"""Delayed answers held at most (a long delay at a fast step): older ones are dropped."""


class FaultError(HilmeshError):
    """A fault request the station refuses; one line saying why."""


@dataclass(frozen=True)
class Fault:
    """One active fault: its kind, the signal it acts on, SI parameters, when it began and ends."""

    kind: str
    signal: str | None = None
    params: Mapping[str, float] = field(default_factory=dict)
    since: float = 0.0
    until: float = math.inf

    def describe(self) -> dict[str, Any]:
        out: dict[str, Any] = {"fault": self.kind, "params": dict(self.params)}
        if self.signal is not None:
            out["signal"] = self.signal
        if math.isfinite(self.until):
            out["for_s"] = round(self.until - self.since, 6)
        return out


def corrupt(
    faults: Iterable[Fault], measured: Mapping[str, float], now: float, k: int
) -> tuple[dict[str, float], float]:
    """The measurement to publish under the active station faults, and its delay (s): inf when
    the answer is dropped (or the link cut), never published. Faults past their end act no more."""
    out = dict(measured)
    delay = 0.0
    for f in faults:
        if now >= f.until:
            continue
        p, sig = f.params, f.signal
        if f.kind == "link":
            delay = math.inf
        elif f.kind == "drop":
            share = p["share"]
            if math.floor((k + 1) * share) > math.floor(k * share):
                delay = math.inf
        elif f.kind == "delay":
            delay = max(delay, p["by"])
        elif sig is None or sig not in out:
            continue
        elif f.kind == "offset":
            out[sig] += p["value"]
        elif f.kind == "drift":
            out[sig] += p["rate"] * max(0.0, now - f.since)
        elif f.kind == "noise":
            out[sig] += random.Random(int(p["seed"]) * 1_000_003 + k).gauss(0.0, p["std"])
        elif f.kind == "stuck" and "value" in p:
            out[sig] = p["value"]
    return out, delay


def signal_units(component: str) -> dict[str, str]:
    """Input and output signal -> unit of a component kind (empty for an unknown kind)."""
    from hilmesh.components import registry

    try:
        spec = registry.spec(component)
    except Exception:  # a test's made-up kind: no signals to act on
        return {}
    return {v.name: v.unit for v in spec.variables if v.role in ("input", "output")}


def parse_params(
    kind: str,
    units: Mapping[str, str],
    given: Mapping[str, Any],
    signal_unit: str | None,
) -> dict[str, float]:
    """The SI parameters of a fault from what the operator gave (numbers in SI, or strings with
    units, checked by pint against each parameter's unit); FaultError on a wrong one."""
    from hilmesh.similitude.units import UnitError, to_si

    unknown = sorted(set(given) - set(units))
    if unknown:
        known = ", ".join(units) or "none"
        raise FaultError(f"fault {kind} takes no parameter {unknown[0]!r} (parameters: {known})")
    out: dict[str, float] = {}
    for name, unit in units.items():
        if name not in given or name == "signal":
            continue
        if SIGNAL in unit:
            if signal_unit is None:
                raise FaultError(f"fault {kind}: {name} needs a signal")
            unit = unit.replace(SIGNAL, f"({signal_unit})")
        try:
            value = to_si(given[name], unit)
        except UnitError as exc:
            raise FaultError(f"fault {kind}: {name}: {exc}") from None
        out[name] = value
    return out


def check_station_params(kind: str, params: Mapping[str, float]) -> None:
    """Ranges of the station's own kinds (the units were checked already)."""
    if kind == "noise" and not params.get("std", -1.0) >= 0.0:
        raise FaultError('fault noise needs std >= 0 (e.g. std="0.05 V")')
    if kind == "noise" and params.get("seed", 0.0) != int(params.get("seed", 0.0)):
        raise FaultError("fault noise: seed must be a whole number")
    if kind == "offset" and "value" not in params:
        raise FaultError('fault offset needs value (e.g. value="2 V")')
    if kind == "drift" and "rate" not in params:
        raise FaultError('fault drift needs rate (e.g. rate="0.1 V/s")')
    if kind == "drop" and not 0.0 < params.get("share", 1.0) <= 1.0:
        raise FaultError("fault drop needs 0 < share <= 1")
    if kind == "delay" and not 0.0 < params.get("by", -1.0) <= MAX_DELAY_S:
        raise FaultError(f'fault delay needs 0 < by <= {MAX_DELAY_S:g} s (e.g. by="50 ms")')


Event = Callable[..., None]
"""The station's event function: event(kind, k, **detail)."""


class FaultTable:
    """The faults active at one station: insertion, clearing, expiry (`for`), held answers.

    Station kinds act in `corrupt`; a driver's physical kinds go to the driver. Every insertion
    and every clearing is an event of the station (recorded like every event)."""

    def __init__(
        self,
        driver: Any,
        units: Mapping[str, str],
        outputs: Iterable[str],
        event: Event,
    ) -> None:
        self.driver = driver
        self.units = dict(units)  # signal -> unit of the component
        self.outputs = tuple(outputs)
        self._event = event
        self.active: dict[str, Fault] = {}  # station kinds
        self.physical: dict[str, Fault] = {}  # the driver's kinds
        self.held: deque[tuple[float, bytes]] = deque()
        self.cut = False

    def kinds(self) -> dict[str, Mapping[str, str]]:
        """Every kind this station takes: its own, then its driver's."""
        try:
            theirs = dict(self.driver.fault_kinds())
        except Exception:  # a driver bug must not hide the station's own kinds
            theirs = {}
        return {**STATION_KINDS, **{k: v for k, v in theirs.items() if k not in STATION_KINDS}}

    def _signal(self, kind: str, given: Any) -> str:
        if given is None:
            if len(self.outputs) == 1:
                return self.outputs[0]
            raise FaultError(f"fault {kind} needs signal= (signals: {', '.join(self.units)})")
        if not isinstance(given, str) or given not in self.units:
            raise FaultError(
                f"fault {kind}: unknown signal {given!r:.40} (signals: {', '.join(self.units)})"
            )
        return given

    def inject(self, kind: Any, given: Any, for_s: Any, now: float) -> Fault:
        """Insert (or replace) a fault; FaultError (one line) for anything not declared."""
        kinds = self.kinds()
        if not isinstance(kind, str) or kind not in kinds:
            raise FaultError(f"no fault {kind!r:.40} at this station (faults: {', '.join(kinds)})")
        if not isinstance(given, Mapping):
            raise FaultError("fault parameters must be a map of name = value")
        units = kinds[kind]
        signal = self._signal(kind, given.get("signal")) if "signal" in units else None
        params = parse_params(kind, units, given, self.units.get(signal) if signal else None)
        params = {**DEFAULTS.get(kind, {}), **params}
        until = math.inf
        if for_s is not None:
            if isinstance(for_s, bool) or not isinstance(for_s, int | float) or not for_s > 0:
                raise FaultError(f"for must be a positive number of seconds, got {for_s!r:.40}")
            until = now + float(for_s)
        if kind in STATION_KINDS:
            check_station_params(kind, params)
        fault = Fault(kind, signal, params, now, until)
        if kind in STATION_KINDS:
            self.active[kind] = fault
        else:
            try:
                self.driver.inject(kind, signal, params)
            except Exception as exc:  # the instrument refused it: said in one line
                raise FaultError(f"fault {kind}: the driver refused it: {exc}") from None
            self.physical[kind] = fault
        self.cut = "link" in self.active
        self._event("fault_inserted", None, **fault.describe())
        return fault

    def clear(self, kind: Any, why: str = "operator") -> list[str]:
        """Clear one kind, or every fault (kind None); the kinds cleared."""
        if kind is not None and (
            not isinstance(kind, str) or (kind not in self.active and kind not in self.physical)
        ):
            on = ", ".join([*self.active, *self.physical]) or "none"
            raise FaultError(f"no fault {kind!r:.40} is inserted (inserted: {on})")
        names = [kind] if kind is not None else [*self.active, *self.physical]
        for name in names:
            self._drop(name, why)
        return names

    def expire(self, now: float) -> None:
        """Clear the faults whose `for` is over."""
        for name, f in [*self.active.items(), *self.physical.items()]:
            if now >= f.until:
                self._drop(name, "for elapsed")

    def _drop(self, name: str, why: str) -> None:
        f = self.active.pop(name, None)
        if f is None:
            f = self.physical.pop(name)
            try:
                self.driver.clear(name)
            except Exception as exc:  # reported; the station goes on
                self._event("fault_clear_failed", None, fault=name, error=str(exc)[:200])
        self.cut = "link" in self.active
        self._event("fault_cleared", None, fault=name, why=why)

    def corrupt(
        self, measured: Mapping[str, float], now: float, k: int
    ) -> tuple[dict[str, float], float]:
        """`corrupt` over the active faults; a stuck fault given no value holds the first
        measurement it sees."""
        stuck = self.active.get("stuck")
        sig = stuck.signal if stuck is not None else None
        if (
            stuck is not None
            and sig is not None
            and "value" not in stuck.params
            and sig in measured
        ):
            value = float(measured[str(sig)])
            self.active["stuck"] = replace(stuck, params={**stuck.params, "value": value})
        return corrupt(self.active.values(), measured, now, k)

    def hold(self, due: float, payload: bytes, counters: dict[str, int]) -> None:
        """Keep an answer until `due` (station clock); never published when due is inf."""
        if math.isinf(due):
            counters["dropped"] += 1
            return
        counters["delayed"] += 1
        if len(self.held) >= MAX_HELD:
            self.held.popleft()
        self.held.append((due, payload))

    def release(self, now: float, put: Callable[[bytes], None]) -> None:
        """Publish the held answers that are due."""
        if self.held:
            for payload in self.due(now):
                put(payload)

    def cut_off(self, now: float, put: Callable[[bytes], None], counters: dict[str, int]) -> bool:
        """Before a command: held answers that are due go out; True (counted) when the link is
        cut, so the command goes no further."""
        self.release(now, put)
        if self.cut:
            counters["cut"] += 1
        return self.cut

    def tick(self, now: float, put: Callable[[bytes], None]) -> None:
        """Time-driven work: faults whose `for` is over are cleared, held answers released."""
        if self.active or self.physical:
            self.expire(now)
        self.release(now, put)

    def due(self, now: float) -> list[bytes]:
        """Held answers whose delay is over, oldest first (all of them once no delay is on)."""
        out: list[bytes] = []
        held = self.held
        flush = "delay" not in self.active
        while held and (flush or held[0][0] <= now):
            out.append(held.popleft()[1])
        return out

    def describe(self) -> list[dict[str, Any]]:
        return [f.describe() for f in (*self.active.values(), *self.physical.values())]

    def summary(self) -> dict[str, Any]:
        """What a station's info and fault replies carry: the inserted faults and the kinds."""
        return {"faults": self.describe(), "fault_kinds": list(self.kinds())}

    def answer(self, op: str, body: Mapping[str, Any], now: float) -> dict[str, Any]:
        """A station ctl request: inject {fault, params, for}, clear {fault?} or faults; the
        inserted faults after it, and `ok` false with the reason when it is refused."""
        try:
            if op == "inject":
                self.inject(body.get("fault"), body.get("params", {}), body.get("for"), now)
            elif op == "clear":
                self.clear(body.get("fault"), why="operator")
        except FaultError as exc:
            return {"ok": False, "error": str(exc), **self.summary()}
        return self.summary()


def fault_request(verb: str, fault: str | None, words: Sequence[str], for_s: Any) -> dict:
    """The station ctl request of `inject FAULT PARAM=VALUE ... [for]` or `clear [FAULT]`."""
    req: dict[str, Any] = {"op": verb}
    if fault is not None:
        req["fault"] = fault
    if verb == "inject":
        params: dict[str, str] = {}
        for word in words:
            name, eq, value = word.partition("=")
            if not eq or not name:
                raise FaultError(f"a fault parameter is PARAM=VALUE, got {word!r}")
            params[name] = value
        req["params"] = params
        if for_s is not None:
            from hilmesh.configfile.check import quantity

            req["for"] = quantity(for_s, "s", "--for", "for")
    return req
