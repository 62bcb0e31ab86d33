"""Live tunables: what the rig lets an operator change while a run goes on, and nothing else.

A binding declares them, `tunable = ["limits.I", "T_b", "staleness", "model.R_int"]`:

    limits.<input>  the prototype input's window [lo, hi]; only inside the window the rig loaded
                    (itself inside the rating's): a limit may tighten and come back, never widen
    T_b             the transfer's blend time (s), >= 0
    method          the transfer's method: offset or crossfade
    compensate      delay compensation on or off (true / false)
    staleness       silence of the station taken for a lost one (s), > 0
    model.<param>   a scalar parameter of the shadow model (the prototype's rating), > 0

Values come as strings with units (checked by pint against the parameter, "2 s", "[-50 A, 80 A]")
or numbers in SI; inside everything is SI. Each change is a `tuned` event with the old and new
value. The coordinator's `set` and `get` verbs answer through here; a `STATION.NAME` a station
declares (its own limits, rate limits, command timeout) is passed on to that station, which
checks and applies it (hilmesh.coordinator.control).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

from hilmesh.errors import HilmeshError
from hilmesh.rig.tunables import binding_catalogue as catalogue
from hilmesh.similitude.tuning import TuneError, inward, quantity

if TYPE_CHECKING:
    from hilmesh.coordinator.binding import Binding
    from hilmesh.coordinator.node import CoordinatorNode

METHODS = ("offset", "crossfade")
MAX_STALENESS_S = 60.0


def _unit_of(b: Binding, name: str) -> str:
    return catalogue(b.spec, b.prototype)[name]


def declared(node: CoordinatorNode) -> list[str]:
    """Every `BINDING.NAME` and `STATION.NAME` the rig lets change."""
    own = [f"{b.name}.{n}" for b in node.bindings.values() for n in b.config.tunable]
    stations = node.rig.stations.items()
    return [*own, *(f"{s}.{n}" for s, cfg in stations for n in cfg.tunable)]


def station_target(node: CoordinatorNode, full: Any) -> tuple[str, str] | None:
    """(station, name) when `full` names a tunable a station of the rig declares (the station
    changes it itself: its own limits, hilmesh.stations.daemon.tunables); None otherwise."""
    if not isinstance(full, str) or "." not in full:
        return None
    station, name = full.split(".", 1)
    cfg = node.rig.stations.get(station)
    if station in node.bindings or cfg is None or name not in cfg.tunable:
        return None
    return station, name


def _find(node: CoordinatorNode, full: Any) -> tuple[Binding, str]:
    known = declared(node)
    if not isinstance(full, str) or "." not in full:
        raise TuneError(f"name a tunable as BINDING.NAME (tunables: {', '.join(known) or 'none'})")
    bname, name = full.split(".", 1)
    b = node.bindings.get(bname)
    if b is None or name not in b.config.tunable:
        raise TuneError(f"{full!r:.60} is not tunable (tunables: {', '.join(known) or 'none'})")
    return b, name


def current(node: CoordinatorNode, b: Binding, name: str) -> Any:
    """The value in force now (SI; a window as [lo, hi])."""
    if name.startswith("limits."):
        sig = name.split(".", 1)[1]
        for n, lo, hi in b._input_windows:
            if n == sig:
                return [lo, hi]
        return [-math.inf, math.inf]
    if name.startswith("model."):
        return float(getattr(b.model, "rating", b.prototype).values[name.split(".", 1)[1]])
    if name == "staleness":
        return node._timeouts.get(b.name)
    return {
        "T_b": b.config.T_b,
        "method": b.config.transfer_method,
        "compensate": b.config.compensate,
    }[name]


def bound(b: Binding, sig: str) -> tuple[float, float]:
    """The window a limit may never leave: the rig's, inside the rating's."""
    from hilmesh.similitude.envelope import rating_windows

    lo, hi = rating_windows(b.prototype.limits).get(sig, (-math.inf, math.inf))
    rig = b.config.limits.get(sig)
    if rig is not None:
        lo, hi = max(lo, rig[0]), min(hi, rig[1])
    return lo, hi


def parse(b: Binding, name: str, value: Any) -> Any:
    """The SI value of `value` for tunable `name`, checked; TuneError (one line) if not."""
    unit = _unit_of(b, name)
    what = f"{b.name}.{name}"
    if name.startswith("limits."):
        edge = bound(b, name.split(".", 1)[1])
        return inward(value, unit, what, edge, "the rig's window")
    if name == "method":
        if value not in METHODS:
            raise TuneError(f"{what}: must be {' or '.join(METHODS)}, got {value!r:.40}")
        return value
    if name == "compensate":
        flags = {"true": True, "on": True, "false": False, "off": False}
        got = value if isinstance(value, bool) else flags.get(str(value).strip().lower())
        if got is None:
            raise TuneError(f"{what}: must be true or false, got {value!r:.40}")
        return got
    number = quantity(value, unit, what)
    if name == "T_b" and number < 0:
        raise TuneError(f"{what}: must not be negative")
    if name == "staleness" and not 0 < number <= MAX_STALENESS_S:
        raise TuneError(f"{what}: must be above 0 and at most {MAX_STALENESS_S:g} s")
    if name.startswith("model.") and not number > 0:
        raise TuneError(f"{what}: a model parameter must be positive")
    return number


def apply(node: CoordinatorNode, b: Binding, name: str, value: Any) -> None:
    """Put a checked SI value in force (call under the node's lock)."""
    from hilmesh.components import registry

    if name.startswith("limits."):
        sig = name.split(".", 1)[1]
        rest = tuple(w for w in b._input_windows if w[0] != sig)
        b._input_windows = (*rest, (sig, float(value[0]), float(value[1])))
    elif name.startswith("model."):
        param = name.split(".", 1)[1]
        rating = getattr(b.model, "rating", b.prototype)
        new = dataclasses.replace(rating, values={**rating.values, param: float(value)})
        try:
            b.model = registry.model(new)
        except HilmeshError as exc:
            raise TuneError(f"{b.name}.{name}: the model refuses it: {exc}") from None
    elif name == "staleness":
        node._timeouts[b.name] = float(value)
    else:
        field = {"T_b": "T_b", "method": "transfer_method", "compensate": "compensate"}[name]
        b.config = dataclasses.replace(b.config, **{field: value})


def _shown(node: CoordinatorNode, b: Binding, name: str) -> dict[str, Any]:
    return {"value": current(node, b, name), "unit": _unit_of(b, name)}


def set_value(node: CoordinatorNode, req: Mapping[str, Any]) -> dict[str, Any]:
    """The `set` verb: {name: "BINDING.NAME", value}; the old and new value, and an event."""
    b, name = _find(node, req.get("name"))
    new = parse(b, name, req.get("value"))
    with node._lock:
        old = current(node, b, name)
        apply(node, b, name, new)
    full, unit = f"{b.name}.{name}", _unit_of(b, name)
    node.events.emit("tuned", binding=b.name, name=full, old=old, new=new, unit=unit, k=b.last_k)
    return {"ok": True, "name": full, "old": old, "new": new, "unit": unit}


def get_values(node: CoordinatorNode, req: Mapping[str, Any]) -> dict[str, Any]:
    """The `get` verb: one tunable (`name`) or every one, with its value in force and unit."""
    if req.get("name") is not None:
        pairs = [_find(node, req["name"])]
    else:
        pairs = [(b, n) for b in node.bindings.values() for n in b.config.tunable]
    with node._lock:
        values = {
            f"{b.name}.{n}": {"value": current(node, b, n), "unit": _unit_of(b, n)}
            for b, n in pairs
        }
    return {"ok": True, "tunables": values}
