"""What a log says about itself: channel metadata and metadata records (all string maps).

A log outlives the rig file and the software that wrote it, so each file carries what is needed
to interpret it: per channel the station, component, domain ("P" prototype / "H" hardware),
signals, units and rate; per file the rig, each binding's ScalingLaw, the stations' ratings and
driver URLs, software versions and the host's clocks.
"""

from __future__ import annotations

import json
import os
import platform
import socket
import sys
import time
from collections.abc import Callable, Mapping
from importlib import metadata as importlib_metadata
from typing import Any

from hilmesh import __version__
from hilmesh.mesh.keys import InvalidKey, parse_key
from hilmesh.rig import Rig

# key kind -> (domain, which signals of the component spec the payload carries)
_KINDS: dict[str, tuple[str, str]] = {
    "sim_in": ("P", "inputs"),
    "sim_out": ("P", "outputs"),
    "sim_model": ("P", "outputs"),
    "cmd": ("H", "inputs"),
    "meas": ("H", "outputs"),
}


def _json(value: Any) -> str:
    return json.dumps(value, sort_keys=True, default=str)


def _version(dist: str) -> str:
    try:
        return importlib_metadata.version(dist)
    except importlib_metadata.PackageNotFoundError:
        return "not installed"


def software_versions() -> dict[str, str]:
    return {
        "hilmesh": __version__,
        "zenoh": _version("eclipse-zenoh"),
        "mcap": _version("mcap"),
        "msgpack": _version("msgpack"),
        "numpy": _version("numpy"),
        "python": sys.version.split()[0],
        "python_implementation": platform.python_implementation(),
    }


def host_info() -> dict[str, str]:
    """Host and clocks, so log times (Unix ns of this host's wall clock) can be judged later."""
    wall = time.get_clock_info("time")
    mono = time.get_clock_info("monotonic")
    return {
        "hostname": socket.gethostname(),
        "platform": platform.platform(),
        "machine": platform.machine(),
        "cpus": str(os.cpu_count() or 0),
        "pid": str(os.getpid()),
        "log_time": "receive time, Unix ns, wall clock of this host",
        "publish_time": "sender's Zenoh timestamp (Unix ns), receive time when absent",
        "sequence": "step k of the message (0 when it has none)",
        "wall_clock": f"{wall.implementation}, resolution {wall.resolution:g} s, "
        f"adjustable {wall.adjustable}",
        "monotonic_clock": f"{mono.implementation}, resolution {mono.resolution:g} s",
        "wall_ns_at_start": str(time.time_ns()),
        "monotonic_ns_at_start": str(time.monotonic_ns()),
        "utc_offset_s": str(-time.timezone if not time.localtime().tm_isdst else -time.altzone),
        "timezone": "/".join(time.tzname),
    }


def rig_metadata(rig: Rig) -> dict[str, dict[str, str]]:
    """Metadata records of a rig: the rig itself, each station, each binding's ScalingLaw."""
    records: dict[str, dict[str, str]] = {
        "hilmesh.rig": {
            "name": rig.name,
            "path": rig.path,
            "step_s": repr(rig.step),
            "sync": rig.sync,
            "time_scaling": str(rig.time_scaling),
            "cycle": rig.cycle,
            "vehicle": rig.vehicle,
            "duration_s": "" if rig.duration is None else repr(rig.duration),
            "connect": _json(list(rig.connect)),
            "stations": _json(sorted(rig.stations)),
            "bindings": _json(sorted(rig.bindings)),
        }
    }
    for name in rig.stations:
        records[f"hilmesh.station.{name}"] = station_metadata(rig, name)
    for name in rig.bindings:
        records[f"hilmesh.binding.{name}"] = binding_metadata(rig, name)
    return records


def station_metadata(rig: Rig, name: str) -> dict[str, str]:
    st = rig.stations[name]
    out = {
        "component": st.component,
        "driver": st.driver,
        "rating": st.rating or "",
        "limits": _json({k: list(v) for k, v in st.limits.items()}),
        "rate_limits": _json(dict(st.rate_limits)),
        "miss_limit": str(st.miss_limit),
    }
    if st.rating:
        out.update(_rating_values(st.rating, st.component))
    return out


def binding_metadata(rig: Rig, name: str) -> dict[str, str]:
    """A binding and, when its station has a rating, its ScalingLaw (gains, groups, similarity)."""
    b = rig.bindings[name]
    out = {
        "component": b.component,
        "prototype": b.prototype,
        "station": b.station or "",
        "initial": _json(dict(b.initial)),
        "transfer_method": b.transfer_method,
        "T_b_s": repr(b.T_b),
        "auto_return": str(b.auto_return),
        "online": str(b.online),
        "from_model": _json(list(b.from_model)),
    }
    out.update({f"prototype.{k}": v for k, v in _rating_values(b.prototype, b.component).items()})
    st = rig.stations.get(b.station) if b.station else None
    if st is not None and st.rating:
        out.update(scaling_law_metadata(b.component, b.prototype, st.rating))
    return out


def scaling_law_metadata(component: str, prototype: str, hardware: str) -> dict[str, str]:
    """The ScalingLaw of prototype -> hardware as `law.<field>` JSON strings (`scale --json`)."""
    try:
        from hilmesh.components import registry
        from hilmesh.similitude.law import ScalingLaw

        spec = registry.spec(component)
        law = ScalingLaw(
            spec, registry.rating(prototype, component), registry.rating(hardware, component)
        )
        return {f"law.{key}": _json(value) for key, value in law.to_dict().items()}
    except Exception as exc:  # the log must still be written if the law cannot be derived
        return {"law.error": f"{type(exc).__name__}: {exc}"[:300]}


def _rating_values(name: str, component: str) -> dict[str, str]:
    try:
        from hilmesh.components import registry

        r = registry.rating(name, component)
        return {
            "rating.name": r.name,
            "rating.source": r.source,
            "rating.values": _json(dict(r.values)),
            "rating.limits": _json(dict(r.limits)),
        }
    except Exception as exc:  # an unknown rating is the rig's problem, reported elsewhere
        return {"rating.error": f"{type(exc).__name__}: {exc}"[:300]}


def _signals(component: str, which: str) -> tuple[list[str], list[str]]:
    try:
        from hilmesh.components import registry

        spec = registry.spec(component)
    except Exception:  # unknown kind: the channel is still recorded, without signal names
        return [], []
    names = list(spec.inputs if which == "inputs" else spec.outputs)
    return names, [spec.variable(n).unit for n in names]


def channel_describer(rig: Rig) -> Callable[[str], Mapping[str, str]]:
    """A function topic -> channel metadata for the recorder, from the rig."""
    cache: dict[str, dict[str, str]] = {}

    def describe(topic: str) -> Mapping[str, str]:
        meta = cache.get(topic)
        if meta is None:
            meta = cache[topic] = channel_metadata(rig, topic)
        return meta

    return describe


def channel_metadata(rig: Rig, topic: str) -> dict[str, str]:
    """Station, component, domain, signals, units and rate of one key of the rig."""
    try:
        info = parse_key(topic)
    except InvalidKey:
        return {"kind": "unknown"}
    meta = {"kind": info.kind, "rig": info.rig, "name": info.name}
    if info.kind == "event":
        meta["source"] = info.name
        return meta
    domain_which = _KINDS.get(info.kind)
    if domain_which is None:
        return meta
    domain, which = domain_which
    component = station = binding = ""
    if info.kind.startswith("sim_"):
        b = rig.bindings.get(info.name)
        binding = info.name
        if b is not None:
            component, station = b.component, b.station or ""
    else:
        station = info.name
        st = rig.stations.get(info.name)
        if st is not None:
            component = st.component
        binding = next((b.name for b in rig.bindings.values() if b.station == station), "")
    names, units = _signals(component, which) if component else ([], [])
    meta.update(
        domain=domain,
        component=component,
        station=station,
        binding=binding,
        signals=",".join(names),
        units=",".join(units),
        rate_hz=repr(1.0 / rig.step) if rig.step > 0 else "",
        step_s=repr(rig.step),
    )
    return meta
