"""The station's own limits as live tunables: what a rig lets an operator tighten while the
station runs, and nothing else. A station declares them, `tunable = ["limits.V",
"rate_limits.I", "cmd_timeout"]`:

    limits.<signal>       a command or measured signal's window [lo, hi], inside the window the
                          station loaded (the rig's, inside the rating's): inward only, and back
    rate_limits.<input>   a command's rate limit (the input's unit per s), > 0 and at most the
                          rig's (any, where the rig sets none)
    cmd_timeout           the command timeout (s), > 0 and at most the rig's

Values come as strings with units (checked by pint, "[7.5 V, 14 V]", "2000 A/s", "500 ms") or
numbers in SI. Each change is a `tuned` event of the station with the old and new value; a
tightened window is in force from the next command and measurement (a measurement outside it
latches, as at any time). Pure functions of (spec, loaded envelope) plus `apply` on the core.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import replace
from typing import TYPE_CHECKING, Any

from hilmesh.rig.tunables import check_declared
from hilmesh.rig.tunables import station_catalogue as catalogue
from hilmesh.similitude.tuning import TuneError, inward, quantity

if TYPE_CHECKING:
    from hilmesh.stations.daemon.core import StationCore

__all__ = ["answer", "apply", "catalogue", "check_declared", "current", "parse"]


def current(core: StationCore, name: str) -> Any:
    """The value in force (SI; a window as [lo, hi], none: [-inf, inf])."""
    if name == "cmd_timeout":
        return core.cmd_timeout
    kind, sig = name.split(".", 1)
    if kind == "limits":
        lo, hi = core.envelope.limits.get(sig, (-math.inf, math.inf))
        return [lo, hi]
    return core.envelope.rate_limits.get(sig, math.inf)


def parse(core: StationCore, name: str, value: Any, unit: str) -> Any:
    """The SI value of `value` for tunable `name`, checked against what the station loaded."""
    what = f"{core.name}.{name}"
    loaded = core.loaded
    if name == "cmd_timeout":
        number = quantity(value, unit, what)
        if not 0 < number <= loaded.cmd_timeout:
            raise TuneError(
                f"{what}: must be above 0 and at most the rig's {loaded.cmd_timeout:g} s"
            )
        return number
    kind, sig = name.split(".", 1)
    if kind == "rate_limits":
        number = quantity(value, unit, what)
        edge = loaded.envelope.rate_limits.get(sig, math.inf)
        if not 0 < number <= edge:
            raise TuneError(f"{what}: must be above 0 and at most the rig's {edge:g} {unit}")
        return number
    window = loaded.envelope.limits.get(sig, (-math.inf, math.inf))
    return inward(value, unit, what, window, "the station's window")


def apply(core: StationCore, name: str, value: Any) -> None:
    """Put a checked SI value in force (the caller holds the station's lock)."""
    if name == "cmd_timeout":
        core.cmd_timeout = float(value)
        return
    kind, sig = name.split(".", 1)
    env = core.envelope
    if kind == "limits":
        envelope = replace(env, limits={**env.limits, sig: (float(value[0]), float(value[1]))})
    else:
        envelope = replace(env, rate_limits={**env.rate_limits, sig: float(value)})
    core.set_envelope(envelope)


def answer(core: StationCore, op: str, body: Mapping[str, Any]) -> dict[str, Any]:
    """A station ctl `set` {name, value} or `get` {name?}; refusals say why, with the list."""
    known = core.tunable_units()
    shown = ", ".join(f"{core.name}.{n}" for n in known) or "none"
    name = body.get("name")
    if op == "get" and name is None:
        values = {
            f"{core.name}.{n}": {"value": current(core, n), "unit": u} for n, u in known.items()
        }
        return {"ok": True, "tunables": values}
    if not isinstance(name, str) or name not in known:
        raise TuneError(f"{core.name}.{name!s:.60} is not tunable (tunables: {shown})")
    unit = known[name]
    if op == "get":
        return {
            "ok": True,
            "tunables": {f"{core.name}.{name}": {"value": current(core, name), "unit": unit}},
        }
    new = parse(core, name, body.get("value"), unit)
    old = current(core, name)
    apply(core, name, new)
    full = f"{core.name}.{name}"
    core._event("tuned", None, name=full, old=old, new=new, unit=unit)
    return {"ok": True, "name": full, "old": old, "new": new, "unit": unit}
