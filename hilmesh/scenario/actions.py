"""What a scenario step's `do` sends to the coordinator, as `hilmesh ctl` sends it: switch,
online, offline, reset, set, and inject and clear, which it passes on to the station.

    do = "switch battery model"
    do = "inject cycler offset value='5 V' for=3s"     # for=: cleared after that long
    do = "clear cycler offset"                         # or every fault: "clear cycler"
    do = "set battery.T_b '1 s'"
    do = "set cycler.limits.V '[7.5 V, 14 V]'"          # a station's own (it declares it)
"""

from __future__ import annotations

from typing import Any

from hilmesh.mesh.keys import Keys
from hilmesh.rig import Rig

STATION_VERBS = ("inject", "clear")


def check(rig: Rig, do: tuple[str, ...]) -> str | None:
    """Why a station verb or `set` cannot run on this rig, or None (other verbs: see names)."""
    verb, *rest = do
    if verb in STATION_VERBS:
        if not rest:
            return f"{verb} needs a station (stations: {', '.join(rig.stations) or 'none'})"
        if rest[0] not in rig.stations:
            return f"unknown station {rest[0]!r} (stations: {', '.join(rig.stations) or 'none'})"
        if verb == "inject" and len(rest) < 2:
            return "inject needs a station and a fault"
        if verb == "clear" and len(rest) > 2:
            return "clear takes a station and, optionally, a fault"
        try:
            request(rig, do)
        except Exception as exc:  # a bad PARAM=VALUE or for=
            return str(exc)
        return None
    if verb == "set":
        names = [f"{b.name}.{n}" for b in rig.bindings.values() for n in b.tunable]
        names += [f"{s.name}.{n}" for s in rig.stations.values() for n in s.tunable]
        if len(rest) != 2:
            return "set takes BINDING.NAME (or STATION.NAME) and a value"
        if rest[0] not in names:
            return f"{rest[0]!r} is not tunable (tunables: {', '.join(names) or 'none'})"
    return None


def request(rig: Rig, do: tuple[str, ...]) -> tuple[str, dict[str, Any]]:
    """The key and request of a step's `do`."""
    keys = Keys(rig.name)
    verb, *rest = do
    if verb in STATION_VERBS:
        from hilmesh.stations.daemon.faults import fault_request

        words = [w for w in rest[2:] if not w.startswith("for=")]
        for_s = next((w[4:] for w in rest[2:] if w.startswith("for=")), None)
        fault = rest[1] if len(rest) > 1 else None
        req = fault_request(verb, fault, words, for_s)
        return keys.ctl(), {**req, "station": rest[0]}
    if verb == "set":
        return keys.ctl(), {"op": "set", "name": rest[0], "value": rest[1]}
    act: dict[str, Any] = {"op": verb, "binding": rest[0]}
    if len(rest) > 1:
        act["to"] = rest[1]
    return keys.ctl(), act
